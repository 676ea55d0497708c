"""Beta-resolved state features of the design swarm (momentctl.rl.state_features)."""

from __future__ import annotations

import json
import zipfile
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from momentctl import tasks  # noqa: E402
from momentctl.controllers import run_closed_loop  # noqa: E402
from momentctl.distributions import Uniform  # noqa: E402
from momentctl.moments import sample_moments  # noqa: E402
from momentctl.rl import MomentLatentEnv, PPOController  # noqa: E402
from momentctl.rl.state_features import StateSpec, StateTracker, as_state_spec  # noqa: E402
from momentctl.rl.vec_env import MomentLatentVecEnv  # noqa: E402

COLD = {
    "action_repeat": 10,
    "reward_on": "swarm",
    "reward_transform": "log",
    "potential_gamma": 1.0,
    "terminal_horizon": True,
}


def _inputs(task, seed=0):
    """Piecewise-constant turning inputs (blocks of 10 steps), shape (n_steps,) each."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-0.5, 0.5, task.n_steps // 10), 10) * task.u_max
    v = np.repeat(rng.uniform(-0.3, 0.6, task.n_steps // 10), 10) * task.v_max
    return u, v


def _integrate(beta, u, v, tau, theta0=0.0):
    """Displacement and heading of one unicycle with factor beta: scipy's RK45 per constant-input step."""
    from scipy.integrate import solve_ivp

    y = np.array([0.0, 0.0, theta0])
    for ul, vl in zip(u, v):  # time steps of one robot
        f = lambda t, s, ul=ul, vl=vl: [beta * vl * np.cos(s[2]), beta * vl * np.sin(s[2]), beta * ul]  # noqa: E731
        y = solve_ivp(f, (0.0, tau), y, rtol=1e-11, atol=1e-12).y[:, -1]
    return y


def test_node_state_equals_direct_integration():
    t = tasks.get("circle-to-circle")
    u, v = _inputs(t)
    tr = StateTracker(StateSpec("nodes"), t, 1)
    for ul, vl in zip(u, v):
        tr.step(ul, vl, t.tau)
    for g in (0, 3, 7):
        ref = _integrate(tr.beta[g], u, v, t.tau)
        np.testing.assert_allclose(tr.states[0, g], ref, atol=1e-8)
    f = tr.features()[0]
    G = tr.spec.nodes
    np.testing.assert_allclose(f[:G], tr.states[0, :, 0] / tr.length)
    np.testing.assert_allclose(f[2 * G : 3 * G], np.cos(tr.states[0, :, 2]))
    assert tr.length == pytest.approx(1.0)  # circle-to-circle's centroids are 1 apart


def test_sensitivity_is_the_beta_derivative():
    # A straight drive: d(beta) = beta D is linear, the regression slope is D exactly.
    t = tasks.get("circle-to-circle")
    tr = StateTracker(StateSpec("sensitivity"), t, 1)
    for _ in range(50):
        tr.step(0.0, 1.0, t.tau)
    D = 50 * t.tau
    np.testing.assert_allclose(tr.sensitivity()[0], [D, 0.0], atol=1e-12)
    np.testing.assert_allclose(tr.mean_displacement()[0], [D, 0.0], atol=1e-12)
    # Turning inputs, a narrow law: S -> d d/d beta at the mean (central finite difference of direct integration).
    narrow = replace(t, swarm=replace(t.swarm, beta=Uniform(0.995, 1.005)))
    tr = StateTracker(StateSpec("sensitivity"), narrow, 1)
    u, v = _inputs(t, 1)
    for ul, vl in zip(u, v):
        tr.step(ul, vl, t.tau)
    h = 1e-4
    fd = (_integrate(1 + h, u, v, t.tau)[:2] - _integrate(1 - h, u, v, t.tau)[:2]) / (2 * h)
    assert np.linalg.norm(fd) > 1.0
    np.testing.assert_allclose(tr.sensitivity()[0], fd, rtol=1e-3, atol=1e-3)
    f = tr.features()[0]
    np.testing.assert_allclose(f[2:4], tr.sensitivity()[0] / tr.length)
    h = tr.mu * np.sum(u) * t.tau
    np.testing.assert_allclose(f[4:], [np.cos(h), np.sin(h)], atol=1e-12)


def test_control_variate_is_exact_at_the_start_and_unbiased():
    t = tasks.get("circle-to-circle")
    u, v = _inputs(t, 2)
    tr = StateTracker(StateSpec("sensitivity", "cv"), t, 400)
    rng = np.random.default_rng(0)
    robots = [t.swarm.sample(30, rng) for _ in range(400)]
    states = np.stack([r.states for r in robots])
    beta = np.stack([r.beta for r in robots])
    tr.reset(states[..., :2])
    from momentctl.simulate import unicycle_step

    m_cv0 = tr.moment_block(states[..., :2])
    np.testing.assert_allclose(m_cv0, np.broadcast_to(t.initial_moments(), m_cv0.shape), rtol=1e-9, atol=1e-9)
    for ul, vl in zip(u, v):
        states = unicycle_step(states, beta, ul, vl, t.tau)
        tr.step(ul, vl, t.tau)
    m_cv = tr.moment_block(states[..., :2])
    m_hat = sample_moments(states[..., :2], t.order)
    m_pred = tr.predicted_moments()[0]
    # Unbiased for the design swarm's moments (Monte Carlo over 400 tracked sets), and far less noisy than m_hat.
    se = m_cv.std(axis=0) / np.sqrt(400)
    assert np.all(np.abs(m_cv.mean(axis=0) - m_pred) < 4 * se + 1e-9)
    assert np.all(m_cv.std(axis=0)[:2] < 0.5 * m_hat.std(axis=0)[:2])


def test_options_validated():
    t = tasks.get("circle-to-circle")
    with pytest.raises(ValueError, match="features"):
        as_state_spec("position")
    with pytest.raises(ValueError, match="moments"):
        as_state_spec("nodes+raw")
    with pytest.raises(ValueError, match="nodes must be an integer in"):
        as_state_spec({"features": "nodes", "nodes": 1})
    with pytest.raises(ValueError, match="observe_state dict"):
        as_state_spec({"feature": "nodes"})
    with pytest.raises(ValueError, match="observe_state must be"):
        as_state_spec(3)
    with pytest.raises(ValueError, match="cold policies"):
        MomentLatentEnv(t, observe_state="sensitivity", randomize=True)
    with pytest.raises(ValueError, match="observe_law or observe_heading"):
        MomentLatentEnv(t, observe_state="sensitivity", observe_heading=True)
    f = tasks.get("circle-to-circle", reading="functional")
    with pytest.raises(ValueError, match="independent"):
        MomentLatentEnv(f, observe_state="sensitivity+cv")
    MomentLatentEnv(f, observe_state="nodes+tracked")  # per-beta displacements need no reading
    assert as_state_spec("nodes+cv") == StateSpec("nodes", "cv", 8)


def _controller(task, spec, seed=0):
    import torch as th

    from momentctl.rl.ppo import ppo_class

    env = MomentLatentVecEnv(task, n_envs=2, seed=seed, observe_state=spec, **COLD)
    th.manual_seed(seed)
    model = ppo_class()("MlpPolicy", env, n_steps=20, batch_size=20, seed=seed, device="cpu")
    with th.no_grad():
        model.policy.action_net.weight.mul_(20.0)
    return PPOController(model, task, env.scaling, 30, action_repeat=10, observe_state=env.template.observe_state)


@pytest.mark.parametrize("spec", ["sensitivity+cv", "nodes", "sensitivity+tracked"])
def test_controller_closed_loop_matches_the_envs(spec):
    t = tasks.get("line-to-cluster")
    ctrl = _controller(t, spec)
    robots = t.swarm.sample(30, np.random.default_rng(3))
    res = run_closed_loop(t, robots, ctrl, np.random.default_rng(4), n_tracked=30)
    venv = MomentLatentVecEnv(t, n_envs=1, seed=0, observe_state=spec, **COLD)
    venv.reset()
    o = venv.set_robots(robots.states[None], robots.beta[None])
    env = MomentLatentEnv(t, observe_state=spec, **COLD)
    e = env.set_robots(robots.states, robots.beta)
    us = []
    for _ in range(venv.template.n_decisions):
        np.testing.assert_allclose(o[0], e, atol=1e-5)
        a = ctrl.normalized_actions(o)
        o, _, _, infos = venv.step(a)
        e, *_ = env.step(a[0])
        us.append(infos[0]["u"])
    np.testing.assert_allclose(res.controls.u[9::10], us, atol=1e-6)
    assert np.ptp(us) > 0
    other = run_closed_loop(
        t, t.swarm.sample(30, np.random.default_rng(9)), ctrl, np.random.default_rng(4), n_tracked=30
    )
    same = np.array_equal(other.controls.u, res.controls.u) and np.array_equal(other.controls.v, res.controls.v)
    assert same == (not StateSpec.feedback.fget(as_state_spec(spec)))  # open loop iff no robot information


def test_save_load_bit_identical_and_versions(tmp_path):
    t = tasks.get("circle-to-circle")
    ctrl = _controller(t, {"features": "nodes", "moments": "cv", "nodes": 6})
    path = ctrl.save(tmp_path / "state.zip")
    with zipfile.ZipFile(path) as zf:
        meta = json.loads(zf.read("momentctl.json"))
    assert meta["format_version"] == 4 and meta["observe_state"] == {"features": "nodes", "moments": "cv", "nodes": 6}
    loaded = PPOController.load(path, t)
    assert loaded.observe_state == ctrl.observe_state
    robots = t.swarm.sample(500, np.random.default_rng(5))
    a = run_closed_loop(t, robots, ctrl, np.random.default_rng(6)).controls
    b = run_closed_loop(t, robots, loaded, np.random.default_rng(6)).controls
    assert np.array_equal(a.u, b.u) and np.array_equal(a.v, b.v)
    plain = PPOController(ctrl.model, t, ctrl.scaling, 30, action_repeat=10)  # without the field: still version 3
    with zipfile.ZipFile(plain.save(tmp_path / "plain.zip")) as zf:
        assert json.loads(zf.read("momentctl.json"))["format_version"] == 3
    # A version-3 file with the field is refused.
    meta["format_version"] = 3
    with zipfile.ZipFile(path) as zf:
        model = zf.read("sb3_model.zip")
    bad = tmp_path / "bad.zip"
    with zipfile.ZipFile(bad, "w") as zf:
        zf.writestr("momentctl.json", json.dumps(meta))
        zf.writestr("sb3_model.zip", model)
    from momentctl._io import FormatError

    with pytest.raises(FormatError, match="observe_state needs format_version 4"):
        PPOController.load(bad, t)
    # A version-4 file with a corrupt field is refused, naming the field.
    for field, value, needle in (
        ("observe_state", {"features": "bogus", "moments": "cv", "nodes": 6}, "is not a valid"),
        ("heading_action", {"level": -1.0}, "no longer supported"),
        ("symmetry", {"bogus": 1}, "no longer supported"),
    ):
        with zipfile.ZipFile(bad, "w") as zf:
            zf.writestr("momentctl.json", json.dumps(dict(meta, format_version=4, **{field: value})))
            zf.writestr("sb3_model.zip", model)
        with pytest.raises(FormatError, match=f"field {field} .*{needle}"):
            PPOController.load(bad, t)


def test_train_ppo_reproducible_per_seed():
    from momentctl.rl import train_ppo

    t = tasks.get("cluster-to-two-clusters")
    kw = dict(
        env_kwargs={**COLD, "potential_gamma": "gamma", "observe_state": "sensitivity+cv"},
        n_envs=4,
        eval_freq=0,
        progress_bar=False,
    )
    a = train_ppo(t, 1600, seed=3, **kw)
    b = train_ppo(t, 1600, seed=3, **kw)
    assert a.observe_state == StateSpec("sensitivity", "cv")
    for (k, x), (_, y) in zip(a.model.policy.state_dict().items(), b.model.policy.state_dict().items()):
        assert np.array_equal(x.numpy(), y.numpy()), k
    robots = t.swarm.sample(100, np.random.default_rng(1))
    ca = run_closed_loop(t, robots, a, np.random.default_rng(2)).controls
    cb = run_closed_loop(t, robots, b, np.random.default_rng(2)).controls
    assert np.array_equal(ca.u, cb.u)


def test_heading_curriculum_offsets_the_nodes():
    t = tasks.get("cluster-to-two-clusters")
    venv = MomentLatentVecEnv(
        t,
        n_envs=3,
        seed=1,
        observe_state="sensitivity+cv",
        heading_curriculum={"max_offset": 0.9, "anneal_fraction": 0.5},
        **COLD,
    )
    venv.reset()
    off = venv.features.offset.copy()
    assert np.all(off > 0)
    np.testing.assert_allclose(venv.features.state.states[..., 2], np.repeat(off[:, None], 8, axis=1))
    env = MomentLatentEnv(t, observe_state="sensitivity+cv", **COLD)
    e = env.set_robots(venv.states[1], venv.beta[1], heading_offset=off[1])
    o = venv._last_obs
    np.testing.assert_allclose(o[1], e, atol=1e-6)
    u, v = _inputs(t, 3)
    tr = StateTracker(StateSpec("nodes"), t, 1)
    tr.reset(offset=off[1])
    for ul, vl in zip(u, v):
        tr.step(ul, vl, t.tau)
    np.testing.assert_allclose(tr.states[0, 2], _integrate(tr.beta[2], u, v, t.tau, theta0=off[1]), atol=1e-8)


@pytest.mark.parametrize("spec", ["nodes+cv", "sensitivity"])
def test_env_passes_the_gymnasium_and_sb3_checkers(spec):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = MomentLatentEnv(tasks.get("circle-to-circle"), observe_state=spec, **COLD)
    check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=False)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


def test_cold_default_is_the_feedback_state_policy_with_the_two_sided_curriculum():
    from momentctl.rl import train_ppo

    t = tasks.get("circle-to-circle")
    ctrl = train_ppo(t, 3200, seed=0, n_envs=4, progress_bar=False)
    assert ctrl.observe_state == StateSpec("nodes", "cv") and ctrl.action_repeat == 10
    assert ctrl.history["sides"]["timesteps"] == {"1": 1600, "-1": 1600}
    # "moments": the cold default without the state features and the curriculum.
    plain = train_ppo(t, 1600, seed=0, n_envs=4, progress_bar=False, config="moments")
    assert plain.observe_state is None and "sides" not in plain.history
