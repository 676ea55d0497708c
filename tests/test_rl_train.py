"""Tests of momentctl.rl's training: PPO from every start, checkpoints, the controller, randomization."""

from __future__ import annotations

import numpy as np
import pytest

from momentctl import tasks
from momentctl.controls import ControlSignal
from momentctl.rl import MomentLatentEnv

pytest.importorskip("stable_baselines3")


def _short(name="circle-to-circle", T=1.0):
    """The task on a shorter horizon (same tau), for fast tests."""
    return tasks.get(name).with_(T=T)


# ---------------------------------------------------------------------------- training
def _random_returns(task, n_sets, seed):
    from momentctl.rl import MomentLatentVecEnv

    venv = MomentLatentVecEnv(task, n_envs=n_sets, seed=seed)
    venv.reset()
    rng = np.random.default_rng(seed)
    ret = np.zeros(n_sets)
    for _ in range(task.n_steps):
        _, r, _, _ = venv.step(rng.uniform(-1, 1, (n_sets, 2)))
        ret += r
    return ret


def test_short_training_beats_random_policy():
    from momentctl.rl.train import evaluate_policy_batch, train_ppo

    task = tasks.get("circle-to-circle")
    # The paper's setting: its reward is the running error these returns measure.
    ctrl = train_ppo(task, 9600, seed=0, progress_bar=False, eval_freq=0, config="paper")
    n_sets = 64
    trained = np.array(evaluate_policy_batch(ctrl, n_sets=n_sets, seed=123)["returns"])
    rand = _random_returns(task, n_sets, 123)  # uniform actions on the same tracked sets
    # Returns of random actions are heavy-tailed; compare log-costs pairwise, set by set.
    gain = np.log(-rand) - np.log(-trained)
    noise = gain.std(ddof=1) / np.sqrt(n_sets)
    assert gain.mean() > 10 * noise and gain.mean() > np.log(3), (gain.mean(), noise)
    # Standing still costs about one unit per step (reward scale 1/||m0 - m_F||^2): -200.
    assert np.mean(trained) > 0.6 * -task.n_steps, np.mean(trained)


@pytest.mark.parametrize("start", [None, "normalized", "residual"])
def test_training_is_deterministic_and_resumes_bit_for_bit(tmp_path, start):
    import torch as th

    from momentctl.rl.train import train_ppo

    task = _short(T=0.5)  # 10 steps; 4 envs -> 40 steps per rollout
    kw = dict(seed=5, n_envs=4, progress_bar=False, eval_freq=1, eval_sets=4, batch_size=20, n_epochs=2)
    if start == "normalized":  # VecNormalize statistics travel in the checkpoint
        kw["config"] = "normalized"
    elif start is None:  # one cold run (the two-sided cold default: test below)
        kw["config"] = "moments"
    else:
        kw.update(warm_start=_smooth_signal(task), bc_n_sets=8, bc_epochs=2)
    a = train_ppo(task, 120, log_dir=tmp_path / "a", checkpoint_freq=40, **kw)
    b = train_ppo(task, 120, **kw)
    pa, pb = a.policy.state_dict(), b.policy.state_dict()
    assert all(th.equal(pa[k], pb[k]) for k in pa)
    ckpts = sorted((tmp_path / "a" / "checkpoints").glob("step_*.zip"))
    assert [c.name for c in ckpts] == ["step_000000040.zip", "step_000000080.zip"]
    r = train_ppo(task, 120, resume=ckpts[0], **kw)
    pr = r.policy.state_dict()
    assert all(th.equal(pa[k], pr[k]) for k in pa)
    if start == "normalized":
        np.testing.assert_array_equal(r.obs_normalizer.mean, a.obs_normalizer.mean)
        np.testing.assert_array_equal(r.obs_normalizer.var, a.obs_normalizer.var)
    assert (tmp_path / "a" / "final.zip").exists() and (tmp_path / "a" / "history.json").exists()


def test_two_sided_cold_default_logs_each_side_and_resumes_bit_for_bit(tmp_path):
    """The cold default trains both heading-curriculum sides: each side logs and checkpoints in its own
    folder, the winner goes to log_dir/final.zip, and a resume from either side's checkpoint (with the
    other side finished, or not yet trained) gives the same two policies and the same choice."""
    import shutil

    import torch as th

    from momentctl.rl import PPOController
    from momentctl.rl.train import train_ppo

    task = _short(T=0.5)
    kw = dict(seed=5, n_envs=4, progress_bar=False, eval_freq=1, eval_sets=4, batch_size=20, n_epochs=2)
    a = train_ppo(task, 240, log_dir=tmp_path / "a", checkpoint_freq=40, **kw)
    b = train_ppo(task, 240, **kw)
    assert a.history["sides"]["chosen"] == b.history["sides"]["chosen"]
    assert a.history["sides"]["scores"] == b.history["sides"]["scores"]

    def same(x, y):
        px, py = x.policy.state_dict(), y.policy.state_dict()
        return all(th.equal(px[k], py[k]) for k in px)

    assert same(a, b)
    for side in ("side+1", "side-1"):
        names = [c.name for c in sorted((tmp_path / "a" / side / "checkpoints").glob("step_*.zip"))]
        assert names == ["step_000000040.zip", "step_000000080.zip"], (side, names)
        assert (tmp_path / "a" / side / "final.zip").exists()
    assert same(PPOController.load(tmp_path / "a" / "final.zip", task), a)
    # Interrupted in the second side: resume it, the first side's final.zip is reused.
    r = train_ppo(task, 240, resume=tmp_path / "a" / "side-1" / "checkpoints" / "step_000000040.zip", **kw)
    assert same(r, a) and all(r.history["sides"][k] == a.history["sides"][k] for k in ("scores", "chosen", "timesteps"))
    # Interrupted in the first side (the second never started): resume it, the second side is trained.
    shutil.rmtree(tmp_path / "a" / "side-1")
    r = train_ppo(task, 240, resume=tmp_path / "a" / "side+1" / "checkpoints" / "step_000000080.zip", **kw)
    assert same(r, a) and r.history["sides"]["scores"] == a.history["sides"]["scores"]
    # A checkpoint of a one-sided run is refused, naming the problem.
    train_ppo(task, 120, log_dir=tmp_path / "one", checkpoint_freq=40, config="moments", **kw)
    with pytest.raises(ValueError, match="two-sided"):
        train_ppo(task, 240, resume=tmp_path / "one" / "checkpoints" / "step_000000040.zip", **kw)


def test_cold_default_depends_on_the_reading():
    """Independent reading: state features + two-sided curriculum; functional: the moments-only default."""
    from momentctl.rl.config import get_config

    ind = get_config("default", "independent").cold
    fun = get_config("default", "functional").cold
    assert ind.env_kwargs["observe_state"] == "nodes+cv" and ind.heading_curriculum["sign"] == "both"
    assert "observe_state" not in fun.env_kwargs and fun.heading_curriculum is None
    assert get_config("moments").cold.env_kwargs == fun.env_kwargs
    assert get_config("paper").cold.env_kwargs == {}
    with pytest.raises(ValueError, match="config must be one of"):
        get_config("state")


def test_tensorboard_needs_package(tmp_path):
    from momentctl.rl.train import train_ppo

    try:
        import tensorboard  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="tensorboard"):
            train_ppo(_short(), 40, tensorboard=True, log_dir=tmp_path, progress_bar=False)
    else:
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

        # Two rollouts of 4 envs x 10 decisions (the cold default decides every 10 simulator steps).
        # One run (the two-sided cold default logs each side under tb/side+1, tb/side-1).
        ctrl = train_ppo(
            _short(),
            800,
            n_envs=4,
            n_steps=10,
            eval_freq=1,
            eval_sets=2,
            tensorboard=tmp_path / "tb",
            progress_bar=False,
            config="moments",
        )
        runs = sorted((tmp_path / "tb").glob("ppo_*"))
        assert len(runs) == 1
        acc = EventAccumulator(str(runs[0])).Reload()
        tags = acc.Tags()["scalars"]
        assert {"train/loss", "eval/swarm_final_ratio", "eval/final_ratio"} <= set(tags)
        # TensorBoard's reader gives back what the training recorded in its history.
        evals = ctrl.history["evals"]
        got = {e.step: e.value for e in acc.Scalars("eval/swarm_final_ratio")}
        # TensorBoard's step is SB3's count of decisions; the history counts simulator steps.
        assert got[evals[-1]["timesteps"] // ctrl.action_repeat] == pytest.approx(
            evals[-1]["swarm_final_ratio"], rel=1e-6
        )
        assert len(got) >= 2


def test_save_load_identical_actions(tmp_path):
    from momentctl._io import FormatError
    from momentctl.rl import PPOController
    from momentctl.rl.train import train_ppo

    task = _short(T=0.5)
    ctrl = train_ppo(task, 80, seed=1, n_envs=4, progress_bar=False, eval_freq=0, batch_size=20)
    path = ctrl.save(tmp_path / "ctrl.zip")
    back = PPOController.load(path, task)
    rng = np.random.default_rng(0)
    pos = task.swarm.sample(30, rng).positions + rng.normal(scale=0.3, size=(30, 2))
    for step in range(task.n_steps):
        assert back.act(step, step * task.tau, pos) == ctrl.act(step, step * task.tau, pos)
    np.testing.assert_array_equal(back.scaling.scale, ctrl.scaling.scale)
    # It refuses a task with another target (its observation would be meaningless there).
    other = task.with_(target=tasks.get("line-to-cluster").target, order=task.order)
    with pytest.raises(ValueError, match="trained on task"):
        back.reset(other, rng)
    # Registered task name + stored horizon is enough to rebuild the task.
    assert PPOController.load(path).task.T == 0.5
    # A signal file is not a controller archive.
    sig = ControlSignal.zeros(T=0.5).save(tmp_path / "sig.json")
    with pytest.raises(FormatError):
        PPOController.load(sig)
    import zipfile

    with zipfile.ZipFile(tmp_path / "bad.zip", "w") as zf:
        zf.writestr("x.txt", "x")
    with pytest.raises(FormatError):
        PPOController.load(tmp_path / "bad.zip")


def test_controller_policy_protocol_and_open_loop_signal():
    from momentctl.controllers import Policy, run_closed_loop
    from momentctl.rl.train import train_ppo

    task = _short(T=0.5)
    ctrl = train_ppo(task, 40, seed=2, n_envs=4, progress_bar=False, eval_freq=0, batch_size=20)
    assert isinstance(ctrl, Policy)
    sig = ctrl.to_control_signal(rng=np.random.default_rng(7))
    assert isinstance(sig, ControlSignal) and sig.n_steps == task.n_steps
    # Replaying on the same tracked set reproduces the closed-loop inputs exactly.
    rng = np.random.default_rng(7)
    robots = task.swarm.sample(30, rng)
    res = run_closed_loop(task, robots, ctrl, rng, n_tracked=30)
    np.testing.assert_allclose(res.controls.u, sig.u)
    np.testing.assert_allclose(res.controls.v, sig.v)
    assert np.all(np.abs(sig.u) <= task.u_max) and np.all(np.abs(sig.v) <= task.v_max)
    with pytest.raises(ValueError):
        ctrl.reset(tasks.get("circle-to-circle"), np.random.default_rng(0))  # other horizon


def _smooth_signal(task):
    """A hand-made stand-in for an OCP solution: a smooth turn-and-drive signal."""
    t = task.times[:-1] / task.T
    return ControlSignal(task.times, 0.8 * np.sin(2 * np.pi * t), 0.15 + 0.1 * np.cos(np.pi * t))


def test_residual_warm_start_starts_at_the_ocp_and_round_trips(tmp_path):
    from momentctl.rl import PPOController
    from momentctl.rl.train import train_ppo

    task = _short(T=1.0)
    ref = _smooth_signal(task)
    ctrl = train_ppo(
        task,
        20,
        warm_start=ref,
        n_envs=1,
        seed=0,
        progress_bar=False,
        eval_freq=0,
        learning_rate=1e-12,
        bc_n_sets=8,
        bc_epochs=2,
    )
    sig = ctrl.to_control_signal(rng=np.random.default_rng(0))
    np.testing.assert_allclose(sig.u, ref.u, atol=1e-6)
    np.testing.assert_allclose(sig.v, ref.v, atol=1e-6)
    back = PPOController.load(ctrl.save(tmp_path / "res.zip"), task)
    np.testing.assert_array_equal(back.base_controls.u, ctrl.base_controls.u)
    pos = task.swarm.sample(30, np.random.default_rng(1)).positions
    assert back.act(3, 0.15, pos) == ctrl.act(3, 0.15, pos)
    # The environment adds residual actions to the base signal and clips the sum to the bounds.
    env = MomentLatentEnv(task, base_controls=ref)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.1, 1.0], dtype=np.float32))
    assert info["u"] == pytest.approx(ref.u[0] + 0.1 * task.u_max)
    assert info["v"] == pytest.approx(min(ref.v[0] + task.v_max, task.v_max))
    with pytest.raises(ValueError, match="grid"):
        MomentLatentEnv(task, base_controls=ControlSignal.zeros(T=2.0))


def test_warm_start_accepts_solution_like_object():
    from momentctl.rl.warmstart import as_control_signal

    task = _short(T=0.5)
    sig = ControlSignal.constant(0.5, 1.0, T=0.5)

    class Sol:
        controls = sig

    assert as_control_signal(Sol(), task) is sig
    with pytest.raises(TypeError):
        as_control_signal(object(), task)
    # A signal on another grid is resampled onto the task's grid.
    fine = ControlSignal.constant(0.5, 1.0, T=0.5, tau=0.025)
    assert as_control_signal(fine, task).n_steps == task.n_steps


# ---------------------------------------------------------------------------- normalization, randomization
def test_observation_normalization_saved_and_restored_bit_identical(tmp_path):
    from momentctl.rl import PPOController
    from momentctl.rl.controller import ObsNormalizer
    from momentctl.rl.train import train_ppo

    task = _short(T=0.5)
    ctrl = train_ppo(task, 80, seed=1, n_envs=4, progress_bar=False, eval_freq=0, batch_size=20, normalize=True)
    live = ctrl.model.get_env().obs_rms  # the VecNormalize's statistics
    assert live.count > 1 and np.any(live.mean != 0)  # statistics were gathered
    # The returned controller holds a frozen copy of them (further env steps do not change it).
    assert isinstance(ctrl.obs_normalizer, ObsNormalizer)
    np.testing.assert_array_equal(ctrl.obs_normalizer.mean, live.mean)
    obs = np.random.default_rng(0).normal(size=(64, ctrl.model.observation_space.shape[0])).astype(np.float32)
    before = ctrl.normalized_actions(obs)
    back = PPOController.load(ctrl.save(tmp_path / "n.zip"), task)
    assert isinstance(back.obs_normalizer, ObsNormalizer)
    np.testing.assert_array_equal(back.obs_normalizer.mean, live.mean)
    np.testing.assert_array_equal(back.obs_normalizer.var, live.var)
    np.testing.assert_array_equal(back.normalized_actions(obs), before)
    # The statistics matter: the same network without them acts differently.
    back.obs_normalizer = None
    assert not np.array_equal(back.normalized_actions(obs), before)


def test_paper_config_has_no_normalization():
    from momentctl.rl.train import train_ppo

    ctrl = train_ppo(
        _short(T=0.5), 40, seed=0, n_envs=4, progress_bar=False, eval_freq=0, batch_size=20, config="paper"
    )
    assert ctrl.obs_normalizer is None and ctrl.history["config"]["normalize"] is False
    n = train_ppo(
        _short(T=0.5), 40, seed=0, n_envs=4, progress_bar=False, eval_freq=0, batch_size=20, config="normalized"
    )
    assert n.obs_normalizer is not None and n.history["config"]["env_kwargs"] == {
        "reward_on": "swarm",
        "terminal_weight": 10.0,
    }
    with pytest.raises(ValueError, match="config"):
        train_ppo(_short(T=0.5), 40, config="nope", progress_bar=False)


def test_scaled_beta_law_against_monte_carlo():
    from momentctl.rl.randomization import ScaledBeta

    law = ScaledBeta(1.05, 0.3, 2.0)
    x = law.sample(200_000, np.random.default_rng(0))
    assert x.min() >= 0.75 and x.max() <= 1.35
    # Beta(2, 2) on [-1, 1] has variance 1/5: std h / sqrt(5).
    assert abs(x.mean() - 1.05) < 4 * 0.3 / np.sqrt(5 * x.size)
    assert abs(x.std() - 0.3 / np.sqrt(5)) < 1e-3
    nodes, w = law.quadrature(16)
    assert np.isclose(w.sum(), 1.0) and abs(np.dot(w, nodes**2) - np.mean(x**2)) < 2e-3
    q = np.array([0.1, 0.5, 0.9])
    np.testing.assert_allclose(law.cdf(law.ppf(q)), q, atol=1e-12)
    np.testing.assert_allclose(np.quantile(x, q), law.ppf(q), atol=3e-3)


def test_randomization_family_is_validated_and_excludes_uniform():
    from momentctl.rl.randomization import DomainRandomization, as_randomization

    with pytest.raises(ValueError, match="shape"):
        DomainRandomization(shape=1.0)
    with pytest.raises(ValueError, match="beta > 0"):
        DomainRandomization(center=(0.3, 1.0), half_width=(0.1, 0.4))
    with pytest.raises(ValueError, match="measurement_noise"):
        DomainRandomization(measurement_noise=(0.2, 0.1))
    with pytest.raises(TypeError, match="randomize"):
        as_randomization("yes")
    r = DomainRandomization()
    assert as_randomization(r.to_dict()) == r and as_randomization(True) == r


def test_randomized_vec_env_matches_single_envs_and_draws_laws():
    from momentctl.rl.vec_env import MomentLatentVecEnv

    kw = dict(n_tracked=10, randomize=True, reward_on="swarm", terminal_weight=3.0)
    task = _short("line-to-cluster", T=0.5)
    ve = MomentLatentVecEnv(task, n_envs=3, seed=5, **kw)
    envs = [MomentLatentEnv(task, **kw) for _ in range(3)]
    obs = ve.reset()
    ref = np.stack([e.reset(seed=5 + i)[0] for i, e in enumerate(envs)])
    np.testing.assert_array_equal(obs, ref)
    rng = np.random.default_rng(0)
    for _ in range(25):  # 2.5 episodes of 10 steps
        a = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
        obs, r, done, infos = ve.step(a)
        res = [e.step(a[i]) for i, e in enumerate(envs)]
        np.testing.assert_allclose(r, [x[1] for x in res], rtol=1e-6)
        if done[0]:
            np.testing.assert_array_equal(
                np.stack([i["terminal_observation"] for i in infos]), np.stack([x[0] for x in res])
            )
            ref = np.stack([e.reset()[0] for e in envs])
        else:
            ref = np.stack([x[0] for x in res])
        np.testing.assert_array_equal(obs, ref)
    # Each environment drew its own law (node betas differ) and noise levels within the family's ranges.
    assert len({tuple(b) for b in ve.swarm_beta.round(12)}) == 3
    assert np.all((ve.measurement_noise >= 0) & (ve.measurement_noise <= 0.15))
    assert np.all((ve.actuation_noise >= 0) & (ve.actuation_noise <= 0.15))
    # The swarm reward scores the drawn law's infinite swarm: its exact mean beta is the law's mean.
    w = ve.ensemble.weights
    env0_law_mean = float(np.dot(w, ve.swarm_beta[0]))
    assert 0.9 - 1e-9 <= env0_law_mean <= 1.15 + 1e-9


def test_randomized_training_reproducible_per_seed():
    import torch as th

    from momentctl.rl.train import train_ppo

    task = _short(T=0.5)
    kw = dict(
        n_envs=4,
        progress_bar=False,
        eval_freq=1,
        eval_sets=4,
        batch_size=20,
        n_epochs=2,
        randomize=True,
        warm_start=_smooth_signal(task),
        bc_n_sets=8,
        bc_epochs=2,
        warm_correction=False,
    )
    a, b, c = (train_ppo(task, 80, seed=s, **kw) for s in (3, 3, 4))
    pa, pb, pc = (x.policy.state_dict() for x in (a, b, c))
    assert all(th.equal(pa[k], pb[k]) for k in pa)
    assert not all(th.equal(pa[k], pc[k]) for k in pa)
    assert a.history["config"]["env_kwargs"]["randomize"]["half_width"] == [0.1, 0.4]


def test_robust_policy_acts_on_what_it_observes():
    """A residual policy trained with randomization changes its input when the tracked robots
    are not where the OCP's prediction puts them (an open-loop signal never does)."""
    from momentctl.rl.config import get_config
    from momentctl.rl.train import train_ppo

    task = _short(T=0.5)
    sig = _smooth_signal(task)
    ctrl = train_ppo(
        task,
        160,
        seed=0,
        n_envs=4,
        progress_bar=False,
        eval_freq=0,
        batch_size=20,
        randomize=True,
        warm_start=sig,
        bc_n_sets=8,
        bc_epochs=2,
        bc_coef=0.0,
        learning_rate=1e-3,
        env_kwargs=dict(get_config("default").warm.env_kwargs),
    )  # the moment-observing robust residual
    robots = task.swarm.sample(30, np.random.default_rng(0))
    pos = robots.positions
    u0 = ctrl.actions(pos, 3)
    moved = ctrl.actions(pos + np.array([0.3, -0.2]), 3)
    assert np.abs(moved - u0).max() > 1e-4 * task.v_max, (u0, moved)


def test_removed_options_are_refused():
    """Options measured not to help (docs/experiments.md) are gone: the environment and the trainer refuse them."""
    from momentctl.rl.train import train_ppo

    task = _short(T=0.5)
    sig = _smooth_signal(task)
    with pytest.raises(ValueError, match="residual"):
        MomentLatentEnv(task, base_controls=sig, residual="gain")
    for kw in (
        {"observe_reference": True},
        {"time_features": 5},
        {"symmetry": True},
        {"increments": 0.1},
        {"observe_prediction": True},
        {"heading_action": 1.0},
        {"observe_turn": False},
    ):
        with pytest.raises(TypeError):
            MomentLatentEnv(task, **kw)
    for kw in ({"warm_mode": "clone"}, {"log_std_final": -3.0}, {"target_curriculum": 0.5}, {"bc_dagger": 2}):
        with pytest.raises(TypeError):
            train_ppo(task, 20, progress_bar=False, **kw)
    with pytest.raises(ValueError, match="warm_correction"):
        train_ppo(task, 20, warm_start=sig, randomize=True, warm_correction="speed", progress_bar=False)


def test_compare_ppo_robust_row_and_cli_word():
    from momentctl.compare import PPO, OCPController
    from momentctl.workflows import ReproduceConfig, _resolve_controller

    p = PPO(1000, warm_start=OCPController("quadrature"), randomize=True)
    assert p.name == "ppo-robust" and p.train_kwargs["randomize"] is True
    assert PPO(1000, warm_start=OCPController("quadrature")).name == "ppo-warm"
    assert PPO(1000, randomize=None).name == "ppo-cold" and "randomize" not in PPO(1000).train_kwargs
    shared: dict = {}
    r = _resolve_controller("ppo-robust", ReproduceConfig.quick(0), shared)
    assert r.name == "ppo-robust" and r.warm_start is shared["ocp-inf"] and r.train_kwargs["randomize"] is True
