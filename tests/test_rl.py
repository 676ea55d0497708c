"""Tests of momentctl.rl: the moment-latent environment, the batched VecEnv, PPO training and its controller."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

import momentctl
from momentctl import tasks
from momentctl.controls import ControlSignal
from momentctl.metrics import rkhs_error
from momentctl.moments import rkhs_sq_error, sample_moments
from momentctl.rl import ENV_IDS, MomentLatentEnv
from momentctl.simulate import unicycle_step

pytest.importorskip("stable_baselines3")


def _short(name="circle-to-circle", T=1.0):
    """The task on a shorter horizon (same tau), for fast tests."""
    return tasks.get(name).with_(T=T)


# ---------------------------------------------------------------------------- import and registration
def test_import_momentctl_does_not_import_torch_or_sb3():
    code = ("import sys, momentctl, gymnasium; "
            "assert 'momentctl/CircleToCircle-v0' in gymnasium.registry; "
            "bad = [m for m in ('torch', 'stable_baselines3') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_env_checkers_pass_without_warnings(env_id):
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id)
        gym_check(env.unwrapped)
        sb3_check(gym.make(env_id, n_tracked=12).unwrapped, warn=True)
    assert env.unwrapped.task.name == ENV_IDS[env_id]


def test_make_passes_kwargs():
    env = gym.make("momentctl/LineToCluster-v0", n_tracked=7, order=2, collision_penalty=0.5)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (6,)  # 5 moments of order <= 2, plus time
    assert env.unwrapped.tracked_positions.shape == (7, 2)
    assert env.unwrapped.collision_penalty == 0.5


@pytest.mark.parametrize("kwargs", [dict(n_tracked=0), dict(order=0), dict(reward_scale="bogus"),
                                    dict(reward_scale=-1.0), dict(collision_penalty=-0.1), dict(n_tracked=10, n_population=5)])
def test_bad_arguments_raise(kwargs):
    with pytest.raises((ValueError, TypeError)):
        MomentLatentEnv("circle-to-circle", **kwargs)


# ---------------------------------------------------------------------------- episodes
def test_reset_draws_fresh_tracked_sets():
    env = MomentLatentEnv("circle-to-circle")
    env.reset(seed=3)
    a = env.states.copy()
    env.reset(seed=3)
    assert np.array_equal(env.states, a)  # same seed, same set
    env.reset()
    assert not np.allclose(env.states[:, :2], a[:, :2])  # next episode: a fresh set
    env.reset(seed=4)
    assert not np.allclose(env.states[:, :2], a[:, :2])  # other seed, other set
    # The set is a draw from the swarm: on the initial circle, factors in [0.8, 1.2].
    r = np.linalg.norm(env.states[:, :2] - np.array([-1.0, 1.0]), axis=1)
    assert np.allclose(r, 1.0) and np.all((env.beta >= 0.8) & (env.beta <= 1.2))


def test_reward_equals_rkhs_error_and_observation_matches_moments():
    task = tasks.get("line-to-cluster")
    env = MomentLatentEnv(task, collision_penalty=0.0)
    env.reset(seed=0)
    e0 = rkhs_sq_error(task.initial_moments(), task.target_moments(), task.order)
    rng = np.random.default_rng(0)
    for _ in range(5):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        err = rkhs_error(env.tracked_positions, task.target_moments(), task.order)
        assert r == pytest.approx(-err / e0, rel=1e-12)
        assert info["rkhs_error"] == pytest.approx(err, rel=1e-12)
        m = sample_moments(env.tracked_positions, task.order)
        expected = np.clip((m - env.scaling.center) / env.scaling.scale, -10, 10)
        np.testing.assert_allclose(obs[:-1], expected, rtol=1e-5, atol=1e-6)
        assert not term and not trunc
    # The Remark-1 term: reward = -scale * (err - p * sum of raw second moments^2).
    env_p = MomentLatentEnv(task, collision_penalty=0.3, reward_scale=2.0)
    env_p.reset(seed=1)
    _, r, *_ = env_p.step(np.array([0.2, 0.5], dtype=np.float32))
    m = sample_moments(env_p.tracked_positions, task.order)
    second = m[2] ** 2 + m[3] ** 2 + m[4] ** 2  # (2,0), (1,1), (0,2)
    assert r == pytest.approx(-2.0 * (rkhs_error(env_p.tracked_positions, task.target_moments(), task.order) - 0.3 * second))


def test_actions_scaled_and_clipped_to_bounds():
    task = tasks.get("circle-to-circle")
    env = MomentLatentEnv(task)
    env.reset(seed=0)
    s0, b = env.states.copy(), env.beta.copy()
    _, _, _, _, info = env.step(np.array([5.0, -7.0], dtype=np.float32))
    assert (info["u"], info["v"]) == (task.u_max, -task.v_max)
    np.testing.assert_allclose(env.states, unicycle_step(s0, b, task.u_max, -task.v_max, task.tau))
    s1 = env.states.copy()
    _, _, _, _, info = env.step(np.array([0.5, 0.25], dtype=np.float32))
    assert info["u"] == pytest.approx(0.5 * task.u_max) and info["v"] == pytest.approx(0.25 * task.v_max)
    np.testing.assert_allclose(env.states, unicycle_step(s1, b, 0.5 * task.u_max, 0.25 * task.v_max, task.tau))


def test_truncation_at_horizon():
    env = MomentLatentEnv(_short(T=0.5))
    env.reset(seed=0)
    flags = [env.step(np.zeros(2, dtype=np.float32))[3] for _ in range(10)]
    assert flags == [False] * 9 + [True]
    with pytest.raises(RuntimeError):
        env.step(np.zeros(2, dtype=np.float32))


def test_population_reward_and_terminal_weight():
    task = _short(T=0.5)
    env = MomentLatentEnv(task, n_tracked=5, n_population=60, reward_on="population", terminal_weight=4.0, reward_scale=1.0)
    env.reset(seed=2)
    tf = task.target_moments()
    for step in range(task.n_steps):
        _, r, _, trunc, info = env.step(np.array([0.4, 0.6], dtype=np.float32))
        pop = rkhs_error(env.states[:, :2], tf, task.order)
        assert info["population_rkhs_error"] == pytest.approx(pop)
        assert r == pytest.approx(-(5.0 if trunc else 1.0) * pop)
    with pytest.raises(ValueError, match="n_population"):
        MomentLatentEnv(task, reward_on="population")


def test_swarm_reward_is_the_infinite_swarms_error():
    from momentctl.simulate import ensemble_moments

    task = _short("line-to-cluster", T=0.5)
    env = MomentLatentEnv(task, reward_on="swarm", reward_scale=1.0)
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    acts = rng.uniform(-1, 1, (task.n_steps, 2)).astype(np.float32)
    rewards = [env.step(a)[1] for a in acts]
    sig = ControlSignal(task.times, acts[:, 0] * task.u_max, acts[:, 1] * task.v_max)
    m = ensemble_moments(task.swarm, sig, task.order)  # independent reference: the foundation's infinite swarm
    np.testing.assert_allclose(rewards, -rkhs_sq_error(m[1:], task.target_moments(), task.order), rtol=1e-9)


def test_population_tracks_first_robots():
    env = MomentLatentEnv("circle-to-circle", n_tracked=5, n_population=50)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.3, 0.3], dtype=np.float32))
    assert env.states.shape == (50, 3)
    tf = tasks.get("circle-to-circle").target_moments()
    assert info["population_rkhs_error"] == pytest.approx(rkhs_error(env.states[:, :2], tf, 4))
    assert info["rkhs_error"] == pytest.approx(rkhs_error(env.states[:5, :2], tf, 4))


# ---------------------------------------------------------------------------- batched VecEnv
def test_vec_env_matches_single_envs_step_for_step():
    from momentctl.rl import MomentLatentVecEnv

    task = _short("cluster-to-two-clusters", T=0.5)  # 10 steps per episode
    n_envs, seed = 3, 11
    kw = dict(n_tracked=9, collision_penalty=0.1, n_population=40, reward_on="population", terminal_weight=3.0)
    venv = MomentLatentVecEnv(task, n_envs=n_envs, seed=seed, **kw)
    envs = [MomentLatentEnv(task, **kw) for _ in range(n_envs)]
    vobs = venv.reset()
    sobs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)])
    np.testing.assert_array_equal(vobs, sobs)
    rng = np.random.default_rng(0)
    for step in range(25):  # crosses two automatic resets
        acts = rng.uniform(-1.3, 1.3, (n_envs, 2)).astype(np.float32)
        vobs, vrew, vdone, vinfo = venv.step(acts)
        for i, e in enumerate(envs):
            o, r, term, trunc, info = e.step(acts[i])
            assert vdone[i] == (term or trunc)
            assert vrew[i] == pytest.approx(r, rel=1e-6)
            if trunc:
                np.testing.assert_array_equal(vinfo[i]["terminal_observation"], o)
                assert vinfo[i]["TimeLimit.truncated"]
                o, _ = e.reset()
            np.testing.assert_array_equal(vobs[i], o)


def test_vec_env_sb3_checks():
    from stable_baselines3.common.vec_env import VecEnv

    from momentctl.rl import MomentLatentVecEnv

    venv = MomentLatentVecEnv("circle-to-circle", n_envs=4, seed=0)
    assert isinstance(venv, VecEnv)
    obs = venv.reset()
    assert obs.shape == (4, 15) and obs.dtype == np.float32
    assert venv.observation_space.contains(obs[0])
    assert venv.get_attr("n_tracked") == [30] * 4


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


@pytest.mark.parametrize("warm_mode", [None, "normalized", "residual", "clone"])
def test_training_is_deterministic_and_resumes_bit_for_bit(tmp_path, warm_mode):
    import torch as th

    from momentctl.rl.train import train_ppo

    task = _short(T=0.5)  # 10 steps; 4 envs -> 40 steps per rollout
    kw = dict(seed=5, n_envs=4, progress_bar=False, eval_freq=1, eval_sets=4, batch_size=20, n_epochs=2)
    if warm_mode == "normalized":  # VecNormalize statistics travel in the checkpoint
        kw["config"] = "normalized"
    elif warm_mode is None:  # one cold run (the two-sided cold default: test below)
        kw["config"] = "moments"
    else:
        kw.update(warm_start=_smooth_signal(task), warm_mode=warm_mode, bc_n_sets=8, bc_epochs=2, bc_dagger=1)
    a = train_ppo(task, 120, log_dir=tmp_path / "a", checkpoint_freq=40, **kw)
    b = train_ppo(task, 120, **kw)
    pa, pb = a.policy.state_dict(), b.policy.state_dict()
    assert all(th.equal(pa[k], pb[k]) for k in pa)
    ckpts = sorted((tmp_path / "a" / "checkpoints").glob("step_*.zip"))
    assert [c.name for c in ckpts] == ["step_000000040.zip", "step_000000080.zip"]
    r = train_ppo(task, 120, resume=ckpts[0], **kw)
    pr = r.policy.state_dict()
    assert all(th.equal(pa[k], pr[k]) for k in pa)
    if warm_mode == "normalized":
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
    from momentctl.rl.train import _config

    ind = _config("default", tasks.get("circle-to-circle"))
    fun = _config("default", tasks.get("circle-to-circle", reading="functional"))
    assert ind["cold_env_kwargs"]["observe_state"] == "nodes+cv" and ind["cold_heading_curriculum"]["sign"] == "both"
    assert "observe_state" not in fun["cold_env_kwargs"] and fun["cold_heading_curriculum"] is None
    assert _config("moments", tasks.get("circle-to-circle"))["cold_env_kwargs"] == fun["cold_env_kwargs"]
    assert _config("paper", tasks.get("circle-to-circle"))["cold_env_kwargs"] == {}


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
        ctrl = train_ppo(_short(), 800, n_envs=4, n_steps=10, eval_freq=1, eval_sets=2, tensorboard=tmp_path / "tb",
                         progress_bar=False, config="moments")
        runs = sorted((tmp_path / "tb").glob("ppo_*"))
        assert len(runs) == 1
        acc = EventAccumulator(str(runs[0])).Reload()
        tags = acc.Tags()["scalars"]
        assert {"train/loss", "eval/swarm_final_ratio", "eval/final_ratio"} <= set(tags)
        # TensorBoard's reader gives back what the training recorded in its history.
        evals = ctrl.history["evals"]
        got = {e.step: e.value for e in acc.Scalars("eval/swarm_final_ratio")}
        # TensorBoard's step is SB3's count of decisions; the history counts simulator steps.
        assert got[evals[-1]["timesteps"] // ctrl.action_repeat] == pytest.approx(evals[-1]["swarm_final_ratio"], rel=1e-6)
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
    with pytest.raises(Exception):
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


def test_behaviour_cloning_reproduces_ocp_controls():
    from momentctl.rl.train import train_ppo

    task = tasks.get("circle-to-circle")
    ref = _smooth_signal(task)
    # One short rollout at a negligible learning rate after cloning: this measures the cloning itself.
    ctrl = train_ppo(task, 200, warm_start=ref, warm_mode="clone", n_envs=1, seed=0, progress_bar=False, eval_freq=0,
                     learning_rate=1e-12, bc_coef=0.0, bc_n_sets=64, bc_epochs=40, bc_dagger=2)
    h = ctrl.history
    assert h["bc_dagger_2"]["actor_mse"] < 1e-3 * h["bc"]["actor_mse_start"]
    for seed in (0, 1, 2):  # fresh tracked sets, closed loop on the policy's own rollouts
        sig = ctrl.to_control_signal(rng=np.random.default_rng(100 + seed))
        du, dv = (sig.u - ref.u) / task.u_max, (sig.v - ref.v) / task.v_max
        assert np.sqrt(np.mean(du**2)) < 0.02 and np.sqrt(np.mean(dv**2)) < 0.02
        assert np.max(np.abs(du)) < 0.05 and np.max(np.abs(dv)) < 0.05


def test_residual_warm_start_starts_at_the_ocp_and_round_trips(tmp_path):
    from momentctl.rl import PPOController
    from momentctl.rl.train import train_ppo

    task = _short(T=1.0)
    ref = _smooth_signal(task)
    ctrl = train_ppo(task, 20, warm_start=ref, warm_mode="residual", n_envs=1, seed=0, progress_bar=False, eval_freq=0,
                     learning_rate=1e-12, bc_n_sets=8, bc_epochs=2)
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


# ---------------------------------------------------------------------------- issue 11: normalization, randomization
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

    ctrl = train_ppo(_short(T=0.5), 40, seed=0, n_envs=4, progress_bar=False, eval_freq=0, batch_size=20, config="paper")
    assert ctrl.obs_normalizer is None and ctrl.history["config"]["normalize"] is False
    n = train_ppo(_short(T=0.5), 40, seed=0, n_envs=4, progress_bar=False, eval_freq=0, batch_size=20, config="normalized")
    assert n.obs_normalizer is not None and n.history["config"]["env_kwargs"] == {"reward_on": "swarm", "terminal_weight": 10.0}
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
            np.testing.assert_array_equal(np.stack([i["terminal_observation"] for i in infos]), np.stack([x[0] for x in res]))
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
    kw = dict(n_envs=4, progress_bar=False, eval_freq=1, eval_sets=4, batch_size=20, n_epochs=2, randomize=True,
              warm_start=_smooth_signal(task), bc_n_sets=8, bc_epochs=2, warm_correction=False)
    a, b, c = (train_ppo(task, 80, seed=s, **kw) for s in (3, 3, 4))
    pa, pb, pc = (x.policy.state_dict() for x in (a, b, c))
    assert all(th.equal(pa[k], pb[k]) for k in pa)
    assert not all(th.equal(pa[k], pc[k]) for k in pa)
    assert a.history["config"]["env_kwargs"]["randomize"]["half_width"] == [0.1, 0.4]


def test_robust_policy_acts_on_what_it_observes():
    """A residual policy trained with randomization changes its input when the tracked robots
    are not where the OCP's prediction puts them (an open-loop signal never does)."""
    from momentctl.rl.train import DEFAULTS, train_ppo

    task = _short(T=0.5)
    sig = _smooth_signal(task)
    ctrl = train_ppo(task, 160, seed=0, n_envs=4, progress_bar=False, eval_freq=0, batch_size=20, randomize=True,
                     warm_start=sig, bc_n_sets=8, bc_epochs=2, bc_coef=0.0, learning_rate=1e-3,
                     env_kwargs=dict(DEFAULTS["warm_env_kwargs"]))  # the moment-observing robust residual
    robots = task.swarm.sample(30, np.random.default_rng(0))
    pos = robots.positions
    u0 = ctrl.actions(pos, 3)
    moved = ctrl.actions(pos + np.array([0.3, -0.2]), 3)
    assert np.abs(moved - u0).max() > 1e-4 * task.v_max, (u0, moved)


def test_reference_observation_is_the_deviation_from_the_predicted_moments():
    from momentctl.rl.env import ObservationScaling, predicted_moments

    task = _short("line-to-cluster", T=0.5)
    sig = _smooth_signal(task)
    env = MomentLatentEnv(task, base_controls=sig, observe_reference=True)
    ref = env.scaling.reference
    K = env.scaling.n_moments
    assert env.observation_space.shape == (2 * K + 1,) and ref.shape == (task.n_steps + 1, K)
    # Independent reference: Monte Carlo robots driven by the same signal.
    robots = task.swarm.sample(40_000, np.random.default_rng(3))
    s = robots.states
    for l in range(task.n_steps):
        s = unicycle_step(s, robots.beta, sig.u[l], sig.v[l], task.tau)
    mc = sample_moments(s[:, :2], env.order)
    np.testing.assert_allclose(ref[-1], mc, atol=0.02 * np.abs(mc).max())
    np.testing.assert_allclose(predicted_moments(env.ensemble, sig, task, env.order)[0], task.initial_moments(env.order),
                               atol=1e-10)
    # Robots exactly on the prediction observe zero deviation; a shift shows up.
    obs = env.scaling.observe_moments(ref[4], 4)
    np.testing.assert_allclose(obs[K:2 * K], 0.0, atol=1e-6)
    assert np.abs(env.scaling.observe_moments(ref[4] + 0.05, 4)[K:2 * K]).max() > 1e-3
    back = ObservationScaling.from_dict(env.scaling.to_dict())
    np.testing.assert_array_equal(back.reference, ref)
    with pytest.raises(ValueError, match="base_controls"):
        MomentLatentEnv(task, observe_reference=True)


def test_gain_residual_scales_the_base_signal_and_round_trips(tmp_path):
    from momentctl.rl import PPOController
    from momentctl.rl.env import RESIDUAL_GAIN
    from momentctl.rl.train import train_ppo

    task = _short(T=0.5)
    sig = _smooth_signal(task)
    env = MomentLatentEnv(task, base_controls=sig, residual="gain")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.0, 0.0], dtype=np.float32))
    assert (info["u"], info["v"]) == pytest.approx((sig.u[0], sig.v[0]))
    _, _, _, _, info = env.step(np.array([-0.4, 0.6], dtype=np.float32))
    assert info["u"] == pytest.approx(sig.u[1] * (1 - 0.4 * RESIDUAL_GAIN))
    assert info["v"] == pytest.approx(sig.v[1] * (1 + 0.6 * RESIDUAL_GAIN))
    with pytest.raises(ValueError, match="residual"):
        MomentLatentEnv(task, base_controls=sig, residual="mul")
    ctrl = train_ppo(task, 40, warm_start=sig, n_envs=4, seed=0, progress_bar=False, eval_freq=0, batch_size=20,
                     bc_n_sets=8, bc_epochs=2, env_kwargs={"residual": "gain"})
    back = PPOController.load(ctrl.save(tmp_path / "g.zip"), task)
    assert back.residual == "gain"
    pos = task.swarm.sample(30, np.random.default_rng(1)).positions
    assert back.act(3, 0.15, pos) == ctrl.act(3, 0.15, pos)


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
