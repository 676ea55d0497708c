"""Robust warm PPO: the identified-law observation in the envs and the controller, the law gate of the
robust start, the evidence filter, reproducibility and save/load round trips (reduced sizes)."""

from __future__ import annotations

import numpy as np
import pytest

from momentctl import tasks
from momentctl.controls import ControlSignal

pytest.importorskip("stable_baselines3")


def _short(name="line-to-cluster", T=0.5):
    return tasks.get(name).with_(T=T)


def _smooth_signal(task):
    t = task.times[:-1] / task.T
    return ControlSignal(task.times, 0.8 * np.sin(2 * np.pi * t), 0.15 + 0.1 * np.cos(np.pi * t))


@pytest.fixture
def law_filter():
    """The online filter the law-observing policies run (momentctl.identification)."""
    from momentctl.identification import OnlineBetaFilter

    return OnlineBetaFilter


def test_law_observation_layout_and_validation(law_filter):
    from momentctl.latent import ObservationScaling
    from momentctl.rl.env import MomentLatentEnv

    task = _short()
    sig = _smooth_signal(task)
    K = MomentLatentEnv(task).scaling.n_moments
    env = MomentLatentEnv(task, base_controls=sig, observe_law=True)
    assert env.observation_space.shape == (K + 3 + 1,)
    obs, _ = env.reset(seed=0)
    # Before any motion the filter knows nothing: law features 0.
    np.testing.assert_allclose(obs[K : K + 3], 0.0, atol=1e-6)
    only = MomentLatentEnv(task, base_controls=sig, observe_law=True, observe_moments=False)
    assert only.observation_space.shape == (4,)
    back = ObservationScaling.from_dict(only.scaling.to_dict())
    assert (back.law, back.moments, back.obs_dim) == (3, False, 4)
    np.testing.assert_array_equal(back.scale, only.scaling.scale)
    with pytest.raises(ValueError, match="observe_law"):
        MomentLatentEnv(task, observe_moments=False)
    with pytest.raises(ValueError, match="law="):
        only.scaling.observe(np.zeros((5, 2)), 0)


def test_law_vec_env_matches_single_envs(law_filter):
    from momentctl.rl.env import MomentLatentEnv
    from momentctl.rl.vec_env import MomentLatentVecEnv

    task = _short(T=0.5)
    kw = dict(n_tracked=10, randomize=True, reward_on="swarm", observe_law=True, base_controls=_smooth_signal(task))
    ve = MomentLatentVecEnv(task, n_envs=3, seed=5, **kw)
    envs = [MomentLatentEnv(task, **kw) for _ in range(3)]
    obs = ve.reset()
    np.testing.assert_allclose(obs, np.stack([e.reset(seed=5 + i)[0] for i, e in enumerate(envs)]), atol=1e-6)
    rng = np.random.default_rng(0)
    seen = 0.0
    for _ in range(14):  # 1.4 episodes of 10 steps: the batched filter restarts with the episodes
        a = rng.uniform(-0.3, 0.3, (3, 2)).astype(np.float32)
        obs, r, done, infos = ve.step(a)
        res = [e.step(a[i]) for i, e in enumerate(envs)]
        ref = np.stack([e.reset()[0] for e in envs]) if done[0] else np.stack([x[0] for x in res])
        np.testing.assert_allclose(obs, ref, atol=1e-5)
        seen = max(seen, float(np.abs(obs[:, -4:-1]).max()))
    assert seen > 1e-3  # the law block moves once the robots have moved (the confidence at least)
    # A checkpointed env rebuilds its filter by replay: the next observations are identical.
    state = ve.get_state()
    a = rng.uniform(-0.3, 0.3, (3, 2)).astype(np.float32)
    o1 = ve.step(a)[0]
    ve2 = MomentLatentVecEnv(task, n_envs=3, seed=5, **kw)
    ve2.reset()
    ve2.set_state(state)
    np.testing.assert_array_equal(ve2.step(a)[0], o1)


def _faster(task, robots, factor):
    from dataclasses import replace

    return replace(robots, beta=robots.beta * factor)


def test_closed_loop_controller_filters_online_and_round_trips(law_filter, tmp_path):
    """The controller runs the filter in run_closed_loop on what it sees; tracked robots faster
    than the design law give other actions; save/load gives bit-identical actions (format 4)."""
    from momentctl.controllers import run_closed_loop
    from momentctl.rl import PPOController
    from momentctl.rl.train import train_ppo

    task = _short(T=0.5)
    sig = _smooth_signal(task)
    ctrl = train_ppo(
        task,
        80,
        seed=0,
        n_envs=4,
        progress_bar=False,
        eval_freq=0,
        batch_size=20,
        randomize=True,
        warm_start=sig,
        bc_n_sets=8,
        bc_epochs=2,
        learning_rate=1e-3,
        env_kwargs={"observe_law": True, "observe_moments": False, "reward_on": "swarm"},
    )
    assert ctrl.observe_law and ctrl.scaling.law == 3 and not ctrl.scaling.moments
    robots = task.swarm.sample(200, np.random.default_rng(1))
    runs = {}
    for label, r in (("design", robots), ("faster", _faster(task, robots, 1.25))):
        runs[label] = run_closed_loop(task, r, ctrl, np.random.default_rng(2), n_tracked=30).controls
    # Same start, same tracked set: the inputs part once the filter sees the faster robots.
    assert np.isclose(runs["design"].u[0], runs["faster"].u[0])
    diff = np.abs(runs["design"].u - runs["faster"].u).max() + np.abs(runs["design"].v - runs["faster"].v).max()
    assert diff > 1e-4 * task.v_max
    path = ctrl.save(tmp_path / "robust.zip")
    back = PPOController.load(path, task)
    assert back.observe_law and (back.scaling.law, back.scaling.moments) == (3, False)
    again = run_closed_loop(task, _faster(task, robots, 1.25), back, np.random.default_rng(2), n_tracked=30).controls
    np.testing.assert_array_equal(again.u, runs["faster"].u)
    np.testing.assert_array_equal(again.v, runs["faster"].v)
    import json
    import zipfile

    with zipfile.ZipFile(path) as zf:
        meta = json.loads(zf.read("momentctl.json"))
    assert meta["format_version"] == 3 and meta["law_filter"]["n_features"] == 3 and not meta["law_filter"]["evidence"]


def test_version_2_archives_still_load_and_law_needs_version_3(tmp_path):
    import json
    import zipfile

    from momentctl._io import FormatError
    from momentctl.rl import PPOController
    from momentctl.rl.train import train_ppo

    task = _short(T=0.5)
    # A policy without the format-4 fields (the cold default's state features need format 4).
    ctrl = train_ppo(task, 40, seed=0, n_envs=2, progress_bar=False, eval_freq=0, batch_size=20, config="moments")
    path = ctrl.save(tmp_path / "a.zip")
    with zipfile.ZipFile(path) as zf:
        meta, model = json.loads(zf.read("momentctl.json")), zf.read("sb3_model.zip")

    def write(m, name):
        p = tmp_path / name
        with zipfile.ZipFile(p, "w") as zf:
            zf.writestr("momentctl.json", json.dumps(m))
            zf.writestr("sb3_model.zip", model)
        return p

    old = {k: v for k, v in meta.items() if k != "law_filter"}
    old["format_version"] = 2
    pos = task.swarm.sample(30, np.random.default_rng(0)).positions
    assert PPOController.load(write(old, "v2.zip"), task).act(2, 0.1, pos) == ctrl.act(2, 0.1, pos)
    bad = dict(old, scaling=dict(old["scaling"], law=3))
    with pytest.raises(FormatError, match="format_version 3"):
        PPOController.load(write(bad, "bad.zip"), task)
    from momentctl.rl.controller import _VERSION

    # A file of a future format version is refused, naming the version.
    with pytest.raises(FormatError, match=f"format_version {_VERSION + 1}"):
        PPOController.load(write(dict(meta, format_version=_VERSION + 1), "future.zip"), task)


def test_law_gate_switches_plans_and_scales_speed_only_when_the_law_is_clearly_off():
    from momentctl.latent import design_moments, gates_from_moments

    task = _short()
    prior = task.swarm.beta
    mu0, s0 = design_moments(prior)
    assert mu0 == pytest.approx(1.0) and s0 == pytest.approx(0.4 / np.sqrt(12), rel=1e-6)
    gate = lambda f: gates_from_moments(np.array(f), mu0, s0, 30)  # noqa: E731
    assert gate([0.0, 0.0, 1.0]) == (1.0, 0.0)  # design law: the design plan
    # A 1.5-SE mean offset (a 30-robot sampling error) is left alone ...
    assert gate([2.0 / np.sqrt(30), 0.0, 1.0]) == (1.0, 0.0)
    # ... a clear shift (beta-skewed: +0.74) scales the design plan by mu0 / mean_hat.
    f0 = 0.74
    g, w = gate([f0, -0.4, 1.0])
    assert g == pytest.approx(mu0 / (mu0 + s0 * f0)) and w == 0.0
    # A clearly wider law: the wide plan.
    assert gate([0.0, 0.6, 1.0]) == (1.0, 1.0)


def test_law_warm_start_validation_and_reproducibility(law_filter):
    import torch as th

    from momentctl.rl.train import train_ppo

    task = _short()
    sig = _smooth_signal(task)
    env = {"observe_law": True, "observe_moments": False, "reward_on": "swarm"}
    kw = dict(
        n_envs=4,
        progress_bar=False,
        eval_freq=1,
        eval_sets=4,
        batch_size=20,
        n_epochs=2,
        randomize=True,
        warm_start=sig,
        bc_n_sets=8,
        bc_epochs=2,
    )
    with pytest.raises(ValueError, match="warm_correction"):
        train_ppo(task, 40, warm_correction="speed", env_kwargs=env, **kw)
    with pytest.raises(ValueError, match="warm_correction"):
        train_ppo(task, 40, warm_correction="library", env_kwargs=env, **kw)
    a, b, c = (train_ppo(task, 80, seed=s, env_kwargs=env, **kw) for s in (3, 3, 4))
    pa, pb, pc = (x.policy.state_dict() for x in (a, b, c))
    assert all(th.equal(pa[k], pb[k]) for k in pa)
    assert not all(th.equal(pa[k], pc[k]) for k in pa)
    assert a.history["evals"] == b.history["evals"]


def test_default_robust_training_is_the_law_gated_start(law_filter, monkeypatch):
    """randomize= with the default environment: law-only observation, the plan residual, the gate
    computed inside the policy (its untrained actions ARE the gate's labels; the wide plan solved for a
    law of the family)."""
    from dataclasses import replace

    from momentctl.rl import config
    from momentctl.rl.gated_policy import GatedResidualPolicy
    from momentctl.rl.robust import plan_labels
    from momentctl.rl.train import train_ppo

    task = _short(T=0.5)
    t = task.times[:-1] / task.T
    # (robots that move: the held evidence is decided after 3 of the 10 steps here)
    fast = ControlSignal(task.times, 0.8 * np.sin(2 * np.pi * t), 0.8 + 0.1 * np.cos(np.pi * t))
    kw = dict(
        seed=0,
        n_envs=2,
        progress_bar=False,
        eval_freq=0,
        batch_size=20,
        randomize=True,
        warm_start=fast,
        bc_n_sets=16,
        bc_epochs=40,
    )
    ctrl = train_ppo(task, 40, **{**kw, "learning_rate": 0.0, "bc_coef": 0.0})  # (no update: the start itself)
    h = ctrl.history
    assert ctrl.observe_law and not ctrl.scaling.moments and ctrl.residual == "plans" and ctrl.law_evidence
    assert h["config"]["warm_correction"] == "gated" and h["config"]["start"] == "robust_law"
    assert h["wide_plan"]["law"][1] == 0.4  # the family's widest half-width, not a scenario's law
    assert isinstance(ctrl.policy, GatedResidualPolicy) and "bc" not in h
    # Law features that open each gate (in the observation's law slice; the rest of the observation varies too).
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (6, ctrl.scaling.obs_dim)).astype(np.float32)
    law = ctrl.scaling.law_slice
    obs[:, law] = [[0, 0, 1], [0.9, -0.3, 1], [-0.9, 0.1, 1], [0, 0.6, 1], [0, 0.3, 1], [0.5, 0.5, 1]]
    labels = plan_labels(obs[:, law], task.swarm.beta, 30, tested=True)
    assert np.count_nonzero(labels[:, 0]) >= 3 and np.count_nonzero(labels[:, 1]) >= 3
    np.testing.assert_array_equal(ctrl.normalized_actions(obs), labels)
    ctrl = train_ppo(task, 40, **kw)
    assert ctrl.history["config"]["bc_coef"] == config.get_config("default").robust_law.bc_coef
    default = config.CONFIGS["default"]

    def no_starts():
        c = default()
        return replace(c, robust_law=replace(c.robust_law, wide_plan_starts=0))

    monkeypatch.setitem(config.CONFIGS, "default", no_starts)
    with pytest.raises(ValueError, match="wide_plan_starts"):
        train_ppo(task, 40, **kw)


def test_gated_policy_adds_its_network_to_the_gate_and_checks_its_constants():
    """GatedResidualPolicy's mean action = gate(obs) + the linear head on the latent (a direct torch reference),
    the gradient reaches the network only, and GatePrior refuses impossible constants."""
    import gymnasium as gym
    import torch as th

    from momentctl.latent import labels_from_moments
    from momentctl.rl.gated_policy import GatedResidualPolicy, GatePrior

    gate = GatePrior(2, 5, 1.0, 0.115, 30)
    obs_space = gym.spaces.Box(-np.inf, np.inf, (6,), np.float32)
    act_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    pol = GatedResidualPolicy(obs_space, act_space, lambda _: 1e-3, net_arch=[8, 8], gate=gate.to_dict())
    obs = th.as_tensor(np.random.default_rng(1).uniform(-1, 1, (5, 6)), dtype=th.float32)
    obs[:, 2:5] = th.tensor([[0, 0, 1], [0.9, -0.3, 1], [0, 0.6, 1], [0.4, 0.4, 1], [-0.9, 0, 1]])
    latent = pol.mlp_extractor.policy_net(obs)
    ref = (
        latent @ pol.action_net.weight.T
        + pol.action_net.bias
        + th.as_tensor(labels_from_moments(obs[:, 2:5].numpy(), 1.0, 0.115, 30, tested=True))
    )
    mean = pol.get_distribution(obs).distribution.mean
    th.testing.assert_close(mean, ref, rtol=0, atol=1e-6)
    assert set(n for n, _ in pol.named_parameters() if n.startswith("action_net")) == {
        "action_net.weight",
        "action_net.bias",
    }
    mean.sum().backward()
    assert pol.action_net.weight.grad is not None and float(pol.action_net.weight.grad.abs().sum()) > 0
    assert GatePrior.from_dict(gate.to_dict()) == gate
    with pytest.raises(ValueError, match="law_start"):
        GatePrior(3, 3, 1.0, 0.1, 30)
    with pytest.raises(ValueError, match="s0"):
        GatePrior(0, 3, 1.0, 0.0, 30)
    with pytest.raises(ValueError, match="n_tracked"):
        GatePrior(0, 3, 1.0, 0.1, 0)


def test_plan_residual_replays_the_design_plan_in_its_dead_zone_and_labels_invert_it():
    from momentctl.latent import PLAN_DEAD_ZONE, design_moments, gates_from_moments, plan_gates, scale_actions
    from momentctl.rl.env import MomentLatentEnv
    from momentctl.rl.robust import plan_labels

    task = _short()
    base = _smooth_signal(task).clipped(task.u_max, task.v_max)
    alt = ControlSignal(task.times, -0.5 * base.u, 0.3 + 0.0 * base.v)
    small = np.array([[0.9 * PLAN_DEAD_ZONE, -0.9 * PLAN_DEAD_ZONE], [-0.9 * PLAN_DEAD_ZONE, 0.0]])
    u, v = scale_actions(small, task.u_max, task.v_max, base, 4, "plans", alt)
    np.testing.assert_array_equal(u, base.u[4]) and np.testing.assert_array_equal(v, base.v[4])
    u, v = scale_actions(np.array([0.0, 1.0]), task.u_max, task.v_max, base, 4, "plans", alt)
    assert (u, v) == pytest.approx((alt.u[4], alt.v[4]))
    # Labels realize the gates: design law -> 0; beta-skewed-like -> the speed gain; wide -> the alt plan.
    for f in ([0.0, 0.0, 1.0], [0.74, -0.4, 1.0], [0.0, 0.6, 1.0], [0.3, 0.3, 1.0]):
        lab = plan_labels(np.array(f), task.swarm.beta, 30)
        g, w = plan_gates(lab)
        g0, w0 = gates_from_moments(np.array(f), *design_moments(task.swarm.beta), 30)
        assert (g, w) == pytest.approx((g0, w0), abs=1e-6)
    np.testing.assert_array_equal(plan_labels(np.zeros(3), task.swarm.beta, 30), 0.0)
    with pytest.raises(ValueError, match="alt_controls"):
        MomentLatentEnv(task, base_controls=base, residual="plans")


def test_plan_policy_round_trips_with_its_second_plan(law_filter, tmp_path):
    from momentctl.controllers import run_closed_loop
    from momentctl.rl import PPOController
    from momentctl.rl.train import train_ppo

    task = _short(T=0.5)
    ctrl = train_ppo(
        task,
        40,
        seed=1,
        n_envs=2,
        progress_bar=False,
        eval_freq=0,
        batch_size=20,
        randomize=True,
        warm_start=_smooth_signal(task),
        bc_n_sets=8,
        bc_epochs=5,
    )
    path = ctrl.save(tmp_path / "plans.zip")
    back = PPOController.load(path, task)
    assert back.residual == "plans" and back.policy.gate == ctrl.policy.gate
    # The gate inside the policy is format 5, recorded beside the model and checked against it.
    import json
    import zipfile

    from momentctl._io import FormatError

    with zipfile.ZipFile(path) as zf:
        meta, model = json.loads(zf.read("momentctl.json")), zf.read("sb3_model.zip")
    assert meta["format_version"] == 5 and meta["policy_gate"] == ctrl.policy.gate.to_dict()
    # A gate written while it had shifted-plan options (stored at their defaults) still loads; one using them does not.
    with zipfile.ZipFile(tmp_path / "old.zip", "w") as zf:
        zf.writestr(
            "momentctl.json",
            json.dumps(dict(meta, policy_gate=dict(meta["policy_gate"], shift_means=None, mean_gate=True))),
        )
        zf.writestr("sb3_model.zip", model)
    assert PPOController.load(tmp_path / "old.zip", task).policy.gate == ctrl.policy.gate
    for bad, match in (
        (dict(meta, format_version=4), "policy_gate .*format_version 5"),
        (dict(meta, policy_gate=None), "does not match the gate"),
        (dict(meta, policy_gate=dict(meta["policy_gate"], shift_means=[0.9, 1.1])), "no longer supported"),
        (dict(meta, policy_gate=dict(meta["policy_gate"], n_tracked=5)), "does not match the gate"),
    ):
        with zipfile.ZipFile(tmp_path / "bad.zip", "w") as zf:
            zf.writestr("momentctl.json", json.dumps(bad))
            zf.writestr("sb3_model.zip", model)
        with pytest.raises(FormatError, match=match):
            PPOController.load(tmp_path / "bad.zip", task)
    np.testing.assert_array_equal(back.alt_controls.u, ctrl.alt_controls.u)
    robots = _faster(task, task.swarm.sample(100, np.random.default_rng(4)), 1.2)
    a = run_closed_loop(task, robots, ctrl, np.random.default_rng(5), measurement_noise=0.02).controls
    b = run_closed_loop(task, robots, back, np.random.default_rng(5), measurement_noise=0.02).controls
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.v, b.v)


# ---------------------------------------------------------------- gates that need evidence
def _filtered_features(task, law, n, B, actuation_noise=0.0, seed=0, steps=None):
    """EvidenceFilter features of B episodes of n robots of ``law`` driven by a smooth signal (per step)."""
    from dataclasses import replace

    from momentctl.identification import EvidenceFilter
    from momentctl.simulate import unicycle_step

    rng = np.random.default_rng(seed)
    sig = _smooth_signal(task)
    sw = replace(task.swarm, beta=law)
    R = [sw.sample(n, rng) for _ in range(B)]
    s, b = np.stack([r.states for r in R]), np.stack([r.beta for r in R])
    f = EvidenceFilter.for_task(task)
    f.reset(s[..., :2])
    out = [f.law_features()]
    for k in range(task.n_steps if steps is None else steps):
        e = actuation_noise * rng.standard_normal((2,) + b.shape)
        s = unicycle_step(s, b, sig.u[k] * (1 + e[0]), sig.v[k] * (1 + e[1]), task.tau)
        f.update(np.full(B, sig.u[k]), np.full(B, sig.v[k]), s[..., :2])
        out.append(f.law_features())
    return np.stack(out)  # (steps + 1, B, 3)


def test_evidence_gates_stay_closed_at_the_design_law_and_open_for_a_shifted_one():
    """Seeded synthetic check of the evidence gates: with the design law the held features are 0 (the design
    plan) in nearly every episode under 10 % actuation noise or with only 5 tracked robots, where the raw
    features would open the spread gate often; a clearly faster or wider law opens them; the decision is
    taken at the decision step and held."""
    from momentctl.distributions import Uniform
    from momentctl.latent import decision_step, design_moments, gates_from_moments

    def gates(f, prior, n, tested):
        return gates_from_moments(f, *design_moments(prior), n, tested=tested)

    task = tasks.get("line-to-cluster")
    k = decision_step(task)
    assert k == 10
    design = task.swarm.beta
    for kw in ({"n": 30, "actuation_noise": 0.1}, {"n": 5}):
        F = _filtered_features(task, design, B=100, steps=3 * k, **kw)
        assert np.all(F[:k] == 0)  # nothing before the decision
        np.testing.assert_array_equal(F[k], F[-1])  # held afterwards
        g, w = gates(F[-1], design, 30, tested=True)
        assert np.mean((g != 1) | (w > 0)) <= 0.05, kw
    F = _filtered_features(task, Uniform(1.1, 1.5), n=30, B=40, steps=k + 1)[-1]
    assert np.mean(F[:, 0] != 0) >= 0.95
    np.testing.assert_allclose(np.median(F[:, 0]), 0.3 / (0.4 / np.sqrt(12)), rtol=0.1)
    g, _ = gates(F, design, 30, tested=True)
    assert np.median(g) == pytest.approx(1.0 / 1.3, rel=0.05)  # the speed gain mu0 / mean
    F = _filtered_features(task, Uniform(0.6, 1.4), n=30, B=40, steps=k + 1)[-1]
    _, w = gates(F, design, 30, tested=True)
    assert np.mean(w == 1) >= 0.9


def test_evidence_features_scale_with_the_tracked_robots_actually_seen():
    from momentctl.identification import EVIDENCE_Z, evidence_features

    prior = tasks.get("line-to-cluster").swarm.beta
    f = np.array([[0.0, 0.4, 1.0]])  # a spread 1.4x the design law's
    # 30 robots: ~ +5 standard errors of the sample std (kept); 5 robots: ~ +2 (dropped).
    np.testing.assert_array_equal(evidence_features(f, prior, 30), f)
    np.testing.assert_array_equal(evidence_features(f, prior, 5), [[0.0, 0.0, 1.0]])
    se = 1.0 / np.sqrt(30)
    kept = evidence_features(
        np.array([[(EVIDENCE_Z + 1) * se, 0.0, 1.0], [(EVIDENCE_Z - 0.5) * se, 0.0, 1.0]]), prior, 30
    )
    assert kept[0, 0] == pytest.approx((EVIDENCE_Z + 1) * se) and kept[1, 0] == 0.0
    # The mean is tested on the sample's own std (a narrow shifted batch) with Student's t threshold:
    # beta-skewed's features pass with 30 robots, not with 5.
    skewed = np.array([[0.72, -0.42, 1.0]])
    np.testing.assert_array_equal(evidence_features(skewed, prior, 30)[:, 0], [0.72])
    assert evidence_features(skewed, prior, 5)[0, 0] == 0.0


def test_warped_speed_gain_makes_up_for_the_design_steps_before_the_decision():
    """Exact symmetry of the unicycle (beta c, inputs / c: the nominal paths) as the reference: robots 8 % faster
    than designed, driven by the design plan until the decision step and then by the warped gain, end where the
    design robots end under the design plan -- much closer than with the plain gain from the decision on."""
    from momentctl.latent import scale_actions
    from momentctl.simulate import unicycle_step

    task = tasks.get("line-to-cluster")
    base = ControlSignal(
        task.times, 0.6 * np.sin(np.linspace(0, 3, task.n_steps)), 0.3 + 0.1 * np.cos(np.linspace(0, 2, task.n_steps))
    )
    robots = task.swarm.sample(50, np.random.default_rng(0))
    c, K = 1.08, 10
    a = np.array([[(1 / c - 1) / 0.5, 0.0]])
    a[0, 0] = np.sign(a[0, 0]) * (0.05 + abs(a[0, 0]) * 0.95)  # through the dead zone (plan_labels' inverse)

    def run(beta, warp):
        s = robots.states.copy()
        for k in range(task.n_steps):
            if beta is robots.beta:
                u, v = base.u[k], base.v[k]
            else:
                u, v = scale_actions(
                    a if k >= K else np.zeros((1, 2)), task.u_max, task.v_max, base, k, "plans", base, warp_from=warp
                )
            s = unicycle_step(s, beta, np.asarray(u).ravel()[0], np.asarray(v).ravel()[0], task.tau)
        return s[:, :2]

    ref = run(robots.beta, None)
    warped = np.abs(run(c * robots.beta, K) - ref).max()
    plain = np.abs(run(c * robots.beta, None) - ref).max()
    assert warped < 0.25 * plain, (warped, plain)


# ---------------------------------------------------------------- the model-checked mean gain (functional reading)
def _cell_error(task, law, base, alt, feats):
    """Final RKHS error of the infinite swarm of ``law`` under the gate's plan for ``feats`` (held from the decision
    step), through momentctl.simulate.simulate of the explicit ControlSignal (the reference of mean_gain_check)."""
    from dataclasses import replace

    from momentctl.latent import decision_step, design_moments, labels_from_moments, scale_actions
    from momentctl.moments import rkhs_sq_error
    from momentctl.ocp import quadrature_nodes
    from momentctl.simulate import simulate

    mu0, s0 = design_moments(task.swarm.beta)
    K = decision_step(task)
    uv = [
        scale_actions(
            labels_from_moments(np.asarray(feats if k >= K else [0.0, 0.0, 1.0]), mu0, s0, 30, tested=True),
            task.u_max,
            task.v_max,
            base,
            k,
            "plans",
            alt,
            warp_from=K,
        )
        for k in range(task.n_steps)
    ]
    sig = ControlSignal(task.times, np.array([float(u) for u, _ in uv]), np.array([float(v) for _, v in uv]))
    ens = replace(task.swarm, beta=law).quadrature(*quadrature_nodes(task))
    x = simulate(ens.states0, ens.beta, sig)[-1]
    return rkhs_sq_error(ens.moments(x[:, :2], task.order), task.target_moments(), task.order), sig


def test_mean_gain_check_is_the_model_comparison_and_agrees_with_monte_carlo():
    """Each cell of the table is log(error with the speed gain / without) of the infinite swarm of that cell's law
    (checked against simulate() of the explicit signals), and where the model is sure the sign agrees with 20 000
    robots sampled from the law (functional reading: the gain can hurt)."""
    from dataclasses import replace

    from momentctl.latent import _bilinear, design_moments
    from momentctl.moments import rkhs_sq_error, sample_moments
    from momentctl.rl.randomization import ScaledBeta, as_randomization
    from momentctl.rl.robust import mean_gain_check
    from momentctl.simulate import simulate

    task = tasks.get("line-to-cluster", reading="functional").with_(T=2.0)
    base = _smooth_signal(task).clipped(task.u_max, task.v_max)
    alt = ControlSignal(task.times, 0.5 * base.u, 1.3 * base.v).clipped(task.u_max, task.v_max)
    rand = as_randomization(True)
    tab = mean_gain_check(task, base, alt, rand, n_mean=5, n_spread=4)
    z = np.asarray(tab["log_ratio"])
    assert z.shape == (5, 4) and np.all(np.isfinite(z))
    with pytest.raises(ValueError, match="n_spread"):
        mean_gain_check(task, base, alt, rand, n_spread=1)
    mu0, s0 = design_moments(task.swarm.beta)
    k = np.sqrt(2 * rand.shape + 1)
    i, j = np.unravel_index(np.argmax(np.abs(z)), z.shape)
    f0, f1 = tab["f0"][i], tab["f1"][j]
    assert abs(f0) > 0.1  # the mean gate is open there (at f0 = 0 the two plans are one)
    law = ScaledBeta(mu0 + s0 * f0, s0 * (1 + f1) * k, rand.shape)
    e_gain, sig_gain = _cell_error(task, law, base, alt, [f0, f1, 1.0])
    e_design, sig_design = _cell_error(task, law, base, alt, [0.0, f1, 1.0])
    assert z[i, j] == pytest.approx(np.log(e_gain / e_design), rel=1e-6, abs=1e-9)
    assert _bilinear(tab, np.array(f0), np.array(f1)) == pytest.approx(z[i, j])
    # Monte Carlo: robots of the cell's law, placed by the functional layout
    robots = replace(task.swarm, beta=law).sample(20_000, np.random.default_rng(0))
    err = [
        rkhs_sq_error(
            sample_moments(simulate(robots.states, robots.beta, sig)[-1][:, :2], task.order),
            task.target_moments(),
            task.order,
        )
        for sig in (sig_gain, sig_design)
    ]
    assert np.sign(np.log(err[0] / err[1])) == np.sign(z[i, j])
    assert abs(np.log(err[0] / err[1]) - z[i, j]) < 0.3 * abs(z[i, j])


def test_checked_gate_applies_the_gain_only_where_the_table_says_it_helps(tmp_path):
    from momentctl.latent import labels_from_moments
    from momentctl.rl.gated_policy import GatePrior

    tab = {"f0": [-1.0, 0.0, 1.0], "f1": [-0.5, 0.5], "log_ratio": [[-1.0, -1.0], [0.0, 0.0], [1.0, -3.0]]}
    feats = np.array([[0.6, -0.5, 1.0], [-0.6, -0.5, 1.0], [0.8, 0.5, 1.0], [0.0, 0.0, 1.0]])
    plain = labels_from_moments(feats, 1.0, 0.115, 30, tested=True)
    checked = labels_from_moments(feats, 1.0, 0.115, 30, tested=True, mean_check=tab)
    # row 0: interpolated +0.6 (hurts): no gain; rows 1, 2: -0.6 / -2.4 (helps): the gain; row 3: design anyway
    np.testing.assert_array_equal(checked[0, 0], 0.0)
    np.testing.assert_array_equal(checked[1:], plain[1:])
    assert plain[0, 0] != 0.0
    np.testing.assert_array_equal(checked[:, 1], plain[:, 1])  # the width gate is untouched
    gate = GatePrior(0, 3, 1.0, 0.115, 30, mean_check=tab)
    np.testing.assert_array_equal(gate(feats), checked)
    assert GatePrior.from_dict(gate.to_dict()) == gate
    assert "mean_check" not in GatePrior(0, 3, 1.0, 0.115, 30).to_dict()  # format-5 gates serialize as before
    for bad in (
        {"f0": [0.0, 1.0], "f1": [0.0, 1.0]},
        dict(tab, f0=[1.0, 0.0, -1.0]),
        dict(tab, log_ratio=[[0.0, 0.0]]),
        dict(tab, log_ratio=[[np.nan, 0], [0, 0], [0, 0]]),
    ):
        with pytest.raises(ValueError, match="mean_check"):
            GatePrior(0, 3, 1.0, 0.115, 30, mean_check=bad)


def test_checked_gate_archive_is_format_6_and_round_trips(law_filter, tmp_path):
    import json
    import zipfile

    from momentctl._io import FormatError
    from momentctl.controllers import run_closed_loop
    from momentctl.rl import PPOController
    from momentctl.rl.train import train_ppo

    task = tasks.get("cluster-to-two-clusters", reading="functional").with_(T=0.5)
    small = dict(seed=0, n_envs=2, progress_bar=False, eval_freq=0, batch_size=20, randomize=True)
    small.update(warm_start=_smooth_signal(task), bc_n_sets=8, bc_epochs=2)
    ctrl = train_ppo(task, 40, **small)
    assert ctrl.policy.gate.mean_check is not None and ctrl.law_evidence
    path = ctrl.save(tmp_path / "checked.zip")
    with zipfile.ZipFile(path) as zf:
        meta, model = json.loads(zf.read("momentctl.json")), zf.read("sb3_model.zip")
    assert meta["format_version"] == 6 and meta["policy_gate"]["mean_check"] == ctrl.policy.gate.to_dict()["mean_check"]
    with zipfile.ZipFile(tmp_path / "bad.zip", "w") as zf:
        zf.writestr("momentctl.json", json.dumps(dict(meta, format_version=5)))
        zf.writestr("sb3_model.zip", model)
    with pytest.raises(FormatError, match="mean_check needs format_version 6"):
        PPOController.load(tmp_path / "bad.zip", task)
    back = PPOController.load(path, task)
    assert back.policy.gate == ctrl.policy.gate
    robots = _faster(task, task.swarm.sample(60, np.random.default_rng(3)), 1.2)
    a = run_closed_loop(task, robots, ctrl, np.random.default_rng(5)).controls
    b = run_closed_loop(task, robots, back, np.random.default_rng(5)).controls
    np.testing.assert_array_equal(a.u, b.u)
    # Under the independent reading the speed gain is exact: no table.
    ind = train_ppo(tasks.get("cluster-to-two-clusters").with_(T=0.5), 40, **small)
    assert ind.policy.gate.mean_check is None
