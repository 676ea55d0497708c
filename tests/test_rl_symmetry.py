"""Mirror-symmetry reduction of cold PPO (momentctl.rl.symmetry; issue 11)."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from momentctl import tasks  # noqa: E402
from momentctl.controllers import run_closed_loop  # noqa: E402
from momentctl.moments import sample_moments  # noqa: E402
from momentctl.patterns import Circle  # noqa: E402
from momentctl.rl import MomentLatentEnv, PPOController  # noqa: E402
from momentctl.rl.symmetry import affine_moment_matrix, as_symmetry, detect_mirror  # noqa: E402
from momentctl.rl.vec_env import MomentLatentVecEnv  # noqa: E402

COLD = {"action_repeat": 10, "reward_on": "swarm", "reward_transform": "log", "potential_gamma": 1.0,
        "terminal_horizon": True}


def test_affine_moment_matrix_against_direct_moments():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(50, 2))
    A, b = rng.normal(size=(2, 2)), rng.normal(size=2)
    for order in (1, 3, 6):
        T = affine_moment_matrix(A, b, order)
        direct = sample_moments(pts @ A.T + b, order)
        mapped = T[1:, 0] + T[1:, 1:] @ sample_moments(pts, order)
        np.testing.assert_allclose(mapped, direct, rtol=1e-10, atol=1e-10)


def test_detect_mirror_on_the_paper_tasks_and_a_custom_one():
    for name in ("circle-to-circle", "line-to-cluster"):
        m = detect_mirror(tasks.get(name))
        assert m is not None and m.heading == 0.0
        np.testing.assert_allclose(m.origin, tasks.get(name).initial_moments(1))
    assert detect_mirror(tasks.get("cluster-to-two-clusters")) is None
    # The same circles, the target moved off the initial centroid's line: no mirror.
    t = tasks.get("circle-to-circle")
    assert detect_mirror(t.with_(target=Circle((0.0, 1.3), 1.0))) is None
    # ... and moved along it: still one.
    assert detect_mirror(t.with_(target=Circle((0.7, 1.0), 0.5))) is not None
    with pytest.raises(ValueError, match="not mirror symmetric"):
        as_symmetry(True, tasks.get("cluster-to-two-clusters"))
    assert as_symmetry("auto", tasks.get("cluster-to-two-clusters")) is None
    with pytest.raises(ValueError, match="threshold"):
        as_symmetry({"mode": True, "threshold": -1.0}, t)
    with pytest.raises(ValueError, match="cold"):
        from momentctl.controls import ControlSignal

        MomentLatentEnv(t, symmetry=True, base_controls=ControlSignal(t.times, np.zeros(t.n_steps), np.zeros(t.n_steps)))


def test_latched_sign_puts_the_policy_in_the_mirror_world_exactly():
    """Latched at s = -1, the symmetric env from robots R is the mirror of a plain env from M(R) under the same actions."""
    t = tasks.get("line-to-cluster")
    mirror = detect_mirror(t)
    sym = MomentLatentEnv(t, symmetry=True, **COLD)
    plain = MomentLatentEnv(t, **COLD)
    robots = t.swarm.sample(30, np.random.default_rng(1))
    mstates = robots.states.copy()
    mstates[:, :2] = mirror.apply(robots.states[:, :2])
    mstates[:, 2] = 2 * mirror.heading - robots.states[:, 2]
    obs_s = sym.set_robots(robots.states, robots.beta)
    plain.set_robots(mstates, robots.beta)
    # First decision: turn right hard (world frame, s = +1) in the symmetric env, left in the plain one.
    obs_s, *_ = sym.step(np.array([-1.0, 0.5]))
    obs_p, *_ = plain.step(np.array([1.0, 0.5]))
    assert sym.latch.s[0] == -1 and sym.latch.latched[0]
    rng = np.random.default_rng(2)
    for _ in range(sym.n_decisions - 1):
        np.testing.assert_allclose(obs_s, obs_p, atol=1e-5)  # the canonical observation is the mirror world's
        a = rng.uniform(-1, 1, 2)
        obs_s, _, _, _, info_s = sym.step(a)
        obs_p, _, _, _, info_p = plain.step(a)
        assert info_s["u"] == pytest.approx(-info_p["u"]) and info_s["v"] == pytest.approx(info_p["v"])
        np.testing.assert_allclose(sym.states[:, :2], mirror.apply(plain.states[:, :2]), atol=1e-10)
        np.testing.assert_allclose(sym.states[:, 2], 2 * mirror.heading - plain.states[:, 2], atol=1e-10)
    # Without the latch the same actions do NOT mirror (the test can fail).
    plain2 = MomentLatentEnv(t, **COLD)
    plain2.set_robots(robots.states, robots.beta)
    plain2.step(np.array([-1.0, 0.5]))
    for _ in range(3):
        plain2.step(np.array([0.5, 0.5]))
    plain.set_robots(mstates, robots.beta)
    plain.step(np.array([1.0, 0.5]))
    for _ in range(3):
        plain.step(np.array([0.5, 0.5]))
    assert np.max(np.abs(plain2.states[:, :2] - mirror.apply(plain.states[:, :2]))) > 1e-2


def _controller(task, bias: float, seed: int = 0, prediction: bool = False):
    """An untrained policy made observation dependent and turning (so that it latches)."""
    import torch as th

    from momentctl.rl.train import _ppo_class

    env = MomentLatentVecEnv(task, n_envs=2, seed=seed, symmetry=True, observe_prediction=prediction, **COLD)
    th.manual_seed(seed)
    model = _ppo_class()("MlpPolicy", env, n_steps=20, batch_size=20, seed=seed, device="cpu")
    with th.no_grad():
        model.policy.action_net.weight.mul_(20.0)
        model.policy.action_net.bias[0] = bias
    return PPOController(model, task, env.scaling, 30, action_repeat=10, symmetry=env.template.symmetry,
                         observe_prediction=prediction)


@pytest.mark.parametrize("bias,prediction", [(2.0, False), (-2.0, False), (-2.0, True)])
def test_controller_closed_loop_matches_the_env(bias, prediction):
    """The controller's latch (its own broadcast inputs) follows the env's exactly, for either first turn
    (and with the predicted design-swarm moments as observation, mirrored by the moment map)."""
    t = tasks.get("circle-to-circle")
    ctrl = _controller(t, bias, prediction=prediction)
    robots = t.swarm.sample(30, np.random.default_rng(3))
    res = run_closed_loop(t, robots, ctrl, np.random.default_rng(4), n_tracked=30)
    env = MomentLatentVecEnv(t, n_envs=1, seed=0, symmetry=True, observe_prediction=prediction, **COLD)
    env.reset()
    obs = env.set_robots(robots.states[None], robots.beta[None])
    us, signs = [], []
    for _ in range(env.template.n_decisions):
        obs, _, _, infos = env.step(ctrl.normalized_actions(obs))
        us.append(infos[0]["u"])
        signs.append(env.latch.s[0] if env.latch.latched[0] else 0.0)
    assert signs[0] == np.sign(bias)  # latched at the first decision (the last step resets the episode)
    np.testing.assert_allclose(res.controls.u[9::10], us, atol=1e-6)
    assert np.sign(res.controls.u[0]) == np.sign(bias)


def test_save_load_bit_identical_and_versions(tmp_path):
    t = tasks.get("circle-to-circle")
    ctrl = _controller(t, -0.3)
    path = ctrl.save(tmp_path / "sym.zip")
    with zipfile.ZipFile(path) as zf:
        meta = json.loads(zf.read("momentctl.json"))
    assert meta["format_version"] == 4 and meta["symmetry"]["threshold"] == ctrl.symmetry.threshold
    loaded = PPOController.load(path, t)
    assert loaded.symmetry.to_dict() == ctrl.symmetry.to_dict()
    robots = t.swarm.sample(500, np.random.default_rng(5))
    a = run_closed_loop(t, robots, ctrl, np.random.default_rng(6)).controls
    b = run_closed_loop(t, robots, loaded, np.random.default_rng(6)).controls
    assert np.array_equal(a.u, b.u) and np.array_equal(a.v, b.v)
    # A policy without a mirror is still written as version 3; the same weights without the latch act otherwise.
    plain = PPOController(ctrl.model, t, ctrl.scaling, 30, action_repeat=10)
    with zipfile.ZipFile(plain.save(tmp_path / "plain.zip")) as zf:
        assert json.loads(zf.read("momentctl.json"))["format_version"] == 3
    c = run_closed_loop(t, robots, plain, np.random.default_rng(6)).controls
    assert not np.allclose(a.u, c.u)


@pytest.mark.parametrize("extra", [{"symmetry": True}, {"increments": 0.25}])
def test_train_ppo_reproducible_per_seed(extra):
    from momentctl.rl import train_ppo

    t = tasks.get("circle-to-circle")
    kw = dict(env_kwargs={**COLD, "potential_gamma": "gamma", **extra}, n_envs=4, eval_freq=0,
              progress_bar=False)
    runs = [train_ppo(t, 1600, seed=s, **kw) for s in (0, 0, 1)]
    assert all((r.symmetry is not None) == ("symmetry" in extra) and (r.increments is not None) == ("increments" in extra) for r in runs)
    p = [np.concatenate([v.numpy().ravel() for v in r.policy.state_dict().values()]) for r in runs]
    assert np.array_equal(p[0], p[1]) and not np.array_equal(p[0], p[2])
    robots = t.swarm.sample(200, np.random.default_rng(7))
    u = [run_closed_loop(t, robots, r, np.random.default_rng(8)).controls.u for r in runs[:2]]
    assert np.array_equal(u[0], u[1])


def test_functional_reading_checks_the_joint_law():
    # Circle-to-circle's functional layout puts beta monotone around the circle: not mirror invariant.
    assert detect_mirror(tasks.get("circle-to-circle", reading="functional")) is None
    assert detect_mirror(tasks.get("line-to-cluster", reading="functional")) is not None


# ---------------------------------------------------------------- incremental inputs (momentctl.rl.exploration)
def test_increments_integrate_and_are_observed():
    t = tasks.get("circle-to-circle")
    env = MomentLatentEnv(t, increments=0.25, **COLD)
    plain = MomentLatentEnv(t, **COLD)
    assert env.observation_space.shape[0] == plain.observation_space.shape[0] + 2
    robots = t.swarm.sample(30, np.random.default_rng(0))
    obs = env.set_robots(robots.states, robots.beta)
    np.testing.assert_array_equal(obs[-3:-1], [0.0, 0.0])
    rng = np.random.default_rng(1)
    acts = rng.uniform(-1, 1, (env.n_decisions, 2)) * 3  # out of range: clipped to [-1, 1] first
    held = np.zeros(2)
    for a in acts:
        held = np.clip(held + 0.25 * np.clip(a, -1, 1), -1, 1)  # reference: clipped running sum
        obs, _, _, _, info = env.step(a)
        assert info["u"] == pytest.approx(held[0] * t.u_max) and info["v"] == pytest.approx(held[1] * t.v_max)
        np.testing.assert_allclose(obs[-3:-1], held, atol=1e-6)
    # The held inputs drive the robots exactly as absolute actions would.
    plain.set_robots(robots.states, robots.beta)
    env.set_robots(robots.states, robots.beta)
    held = np.zeros(2)
    for a in acts[:5]:
        held = np.clip(held + 0.25 * np.clip(a, -1, 1), -1, 1)
        env.step(a)
        plain.step(held)
    np.testing.assert_allclose(env.states, plain.states, atol=1e-12)
    with pytest.raises(ValueError, match="increments"):
        MomentLatentEnv(t, increments=0.0)


@pytest.mark.parametrize("symmetry", [None, True])
def test_increments_controller_matches_env_and_save_load(tmp_path, symmetry):
    import torch as th

    from momentctl.rl.train import _ppo_class

    t = tasks.get("circle-to-circle")
    venv = MomentLatentVecEnv(t, n_envs=2, seed=0, symmetry=symmetry, increments=0.25, **COLD)
    th.manual_seed(0)
    model = _ppo_class()("MlpPolicy", venv, n_steps=20, batch_size=20, seed=0, device="cpu")
    with th.no_grad():
        model.policy.action_net.weight.mul_(20.0)
        model.policy.action_net.bias[0] = -0.5
    ctrl = PPOController(model, t, venv.scaling, 30, action_repeat=10, symmetry=venv.template.symmetry,
                         increments=0.25)
    robots = t.swarm.sample(30, np.random.default_rng(3))
    res = run_closed_loop(t, robots, ctrl, np.random.default_rng(4), n_tracked=30)
    env = MomentLatentVecEnv(t, n_envs=1, seed=0, symmetry=symmetry, increments=0.25, **COLD)
    env.reset()
    obs = env.set_robots(robots.states[None], robots.beta[None])
    us = []
    for _ in range(env.template.n_decisions):
        obs, _, _, infos = env.step(ctrl.normalized_actions(obs))
        us.append(infos[0]["u"])
    np.testing.assert_allclose(res.controls.u[9::10], us, atol=1e-6)
    assert np.ptp(us) > 0.1 * t.u_max  # the inputs move (the comparison is not between two constants)
    loaded = PPOController.load(ctrl.save(tmp_path / "inc.zip"), t)
    assert loaded.increments == 0.25
    big = t.swarm.sample(300, np.random.default_rng(5))
    a = run_closed_loop(t, big, ctrl, np.random.default_rng(6)).controls
    b = run_closed_loop(t, big, loaded, np.random.default_rng(6)).controls
    assert np.array_equal(a.u, b.u) and np.array_equal(a.v, b.v)


# ---------------------------------------------------------------- target-distance curriculum (momentctl.rl.curriculum)
def test_translated_target_moments_are_the_translated_patterns():
    from momentctl.patterns import Disk
    from momentctl.rl.curriculum import check_curriculum, curriculum_alpha, translated_target_moments

    t = tasks.get("circle-to-circle")  # unit circle at (-1, 1) -> unit circle at (0, 1)
    np.testing.assert_allclose(translated_target_moments(t, 4, 1.0), t.target_moments(4), atol=1e-12)
    np.testing.assert_allclose(translated_target_moments(t, 4, 0.5), Circle((-0.5, 1.0), 1.0).moments(4), atol=1e-12)
    t = tasks.get("line-to-cluster")  # centroid (-1.5, 1) -> unit disk at (1, 1)
    np.testing.assert_allclose(translated_target_moments(t, 6, 0.0), Disk((-1.5, 1.0), 1.0).moments(6), atol=1e-10)
    spec = check_curriculum({"start": 0.2, "until": 0.5})
    assert [curriculum_alpha(spec, p) for p in (0.0, 0.25, 0.5, 0.9)] == pytest.approx([0.2, 0.6, 1.0, 1.0])
    for bad in ({"start": 1.0}, {"until": 0.0}, {"begin": 0.1}, "yes"):
        with pytest.raises(ValueError, match="target_curriculum"):
            check_curriculum(bad)


def test_train_ppo_target_curriculum_moves_the_training_target_only():
    from stable_baselines3.common.callbacks import BaseCallback

    from momentctl.rl import train_ppo

    t = tasks.get("circle-to-circle")
    seen = []

    class Record(BaseCallback):
        def _on_rollout_start(self):
            env = self.training_env
            seen.append((float(env.template.target_moments[0]), float(env.scaling.center[0])))

        def _on_step(self):
            return True

    ctrl = train_ppo(t, 4000, seed=0, n_envs=4, eval_freq=0, progress_bar=False, callback=Record(),
                     target_curriculum={"start": 0.0, "until": 0.5}, config="moments")
    xs = [x for x, _ in seen]
    # Target centroid x: -1 (the initial centroid) -> 0 (the task's) by half the budget, then the task's.
    assert xs == pytest.approx([-1.0, -0.6, -0.2, 0.0, 0.0])
    assert all(x == pytest.approx(c) for x, c in seen)  # observation and reward share the target
    np.testing.assert_array_equal(ctrl.scaling.center, t.target_moments())  # the policy acts toward the task's target
    with pytest.raises(ValueError, match="cold"):
        train_ppo(t, 100, warm_start=np.zeros((t.n_steps, 2)), target_curriculum=0.0)


def test_observe_prediction_is_open_loop_and_mirrors_exactly():
    """The predicted-moment observation ignores the tracked robots; its mirror is the mirrored ensemble's moments."""
    from momentctl.rl.symmetry import MirrorLatch

    t = tasks.get("line-to-cluster")
    ctrl = _controller(t, -2.0, prediction=True)
    a = run_closed_loop(t, t.swarm.sample(200, np.random.default_rng(1)), ctrl, np.random.default_rng(2)).controls
    b = run_closed_loop(t, t.swarm.sample(200, np.random.default_rng(3)), ctrl, np.random.default_rng(4)).controls
    assert np.array_equal(a.u, b.u) and np.array_equal(a.v, b.v) and np.ptp(a.u) > 0
    plain = _controller(t, -2.0)  # the same network observing the tracked robots: inputs differ per swarm
    c = run_closed_loop(t, t.swarm.sample(200, np.random.default_rng(1)), plain, np.random.default_rng(2)).controls
    d = run_closed_loop(t, t.swarm.sample(200, np.random.default_rng(3)), plain, np.random.default_rng(4)).controls
    assert not (np.allclose(c.u, d.u) and np.allclose(c.v, d.v))
    latch = MirrorLatch(detect_mirror(t), 2)
    latch.s[:] = [1.0, -1.0]
    pts = np.random.default_rng(5).normal(size=(40, 2))
    m = np.stack([sample_moments(pts, 6)] * 2)
    got = latch.canonical_moments(m, 6)
    np.testing.assert_array_equal(got[0], m[0])
    np.testing.assert_allclose(got[1], sample_moments(latch.mirror.apply(pts), 6), rtol=1e-10, atol=1e-10)


def test_observe_prediction_both_is_closed_loop_and_matches_the_env():
    t = tasks.get("circle-to-circle")
    env = MomentLatentEnv(t, observe_prediction="both", **COLD)
    K = env.scaling.n_moments
    assert env.observation_space.shape[0] == MomentLatentEnv(t, **COLD).observation_space.shape[0] + K
    robots = t.swarm.sample(30, np.random.default_rng(0))
    obs = env.set_robots(robots.states, robots.beta)
    # Entries K..2K are the design swarm's exact initial moments, scaled.
    m0 = t.initial_moments()
    np.testing.assert_allclose(obs[K:2 * K], np.clip((m0 - env.scaling.center) / env.scaling.scale, -10, 10), atol=1e-5)
    np.testing.assert_allclose(obs[:K], env.scaling.observe(robots.positions, 0)[:K], atol=1e-6)
    ctrl = _controller(t, -2.0, prediction="both")
    res = run_closed_loop(t, robots, ctrl, np.random.default_rng(4), n_tracked=30)
    venv = MomentLatentVecEnv(t, n_envs=1, seed=0, symmetry=True, observe_prediction="both", **COLD)
    venv.reset()
    o = venv.set_robots(robots.states[None], robots.beta[None])
    us = []
    for _ in range(venv.template.n_decisions):
        o, _, _, infos = venv.step(ctrl.normalized_actions(o))
        us.append(infos[0]["u"])
    np.testing.assert_allclose(res.controls.u[9::10], us, atol=1e-6)
    # A feedback policy: another swarm, other inputs.
    other = run_closed_loop(t, t.swarm.sample(30, np.random.default_rng(9)), ctrl, np.random.default_rng(4), n_tracked=30)
    assert not (np.allclose(other.controls.u, res.controls.u) and np.allclose(other.controls.v, res.controls.v))
