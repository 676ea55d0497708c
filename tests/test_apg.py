"""Tests of momentctl.apg: the torch exact swarm model against numpy and finite differences, training, save/load."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from momentctl import tasks  # noqa: E402
from momentctl.apg import APG_FAMILY, APGController, Randomization, train_apg  # noqa: E402
from momentctl.apg.torch_sim import SwarmMoments, sinc, unicycle_step, weighted_moments  # noqa: E402
from momentctl.controllers import run_closed_loop  # noqa: E402
from momentctl.controls import ControlSignal  # noqa: E402
from momentctl.moments import rkhs_weights as mc_rkhs_weights  # noqa: E402
from momentctl.moments import weighted_moments as np_weighted_moments  # noqa: E402
from momentctl.simulate import ensemble_moments, simulate  # noqa: E402
from momentctl.simulate import unicycle_step as np_unicycle_step


def _short(name="circle-to-circle", T=1.0):
    return tasks.get(name).with_(T=T)


def _tiny(**kw):
    # The moment observation without anchors (the tests of the network and the loop); the law tests set their own.
    args = dict(
        iterations=3,
        batch=2,
        hidden=(8,),
        eval_batch=2,
        eval_every=1,
        nodes=6,
        n_tracked=10,
        observe_law=False,
        observe_moments=True,
        anchors=None,
        feedback="observation",
    )
    args.update(kw)
    return args


# ---------------------------------------------------------------------------- exact step
@pytest.mark.parametrize("u", [0.0, 1e-9, 1e-4, 0.7, -3.0])
def test_torch_step_equals_numpy_step(u):
    rng = np.random.default_rng(0)
    states = rng.normal(size=(4, 50, 3))
    beta = rng.uniform(0.7, 1.3, size=(4, 50))
    for v, dt in ((1.3, 0.05), (-2.0, 0.3)):
        ref = np_unicycle_step(states, beta, u, v, dt)
        got = unicycle_step(torch.as_tensor(states), torch.as_tensor(beta), u, v, dt).numpy()
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-10)


def test_torch_step_per_episode_inputs_match_numpy():
    rng = np.random.default_rng(1)
    states, beta = rng.normal(size=(3, 20, 3)), rng.uniform(0.8, 1.2, size=(3, 20))
    u, v = rng.normal(size=(3, 1)), rng.normal(size=(3, 1))
    ref = np_unicycle_step(states, beta, u, v, 0.05)
    got = unicycle_step(torch.as_tensor(states), torch.as_tensor(beta), torch.as_tensor(u), torch.as_tensor(v), 0.05)
    np.testing.assert_allclose(got.numpy(), ref, rtol=0, atol=1e-10)


def test_sinc_value_and_derivative_near_zero():
    z = torch.tensor([0.0, 1e-12, 1e-6, 9.9e-4, 1.01e-3, 0.5, 3.0], dtype=torch.float64, requires_grad=True)
    s = sinc(z)
    (g,) = torch.autograd.grad(s.sum(), z)
    zn = z.detach().numpy()
    np.testing.assert_allclose(s.detach().numpy(), np.sinc(zn / np.pi), rtol=0, atol=1e-15)
    # d/dz sin(z)/z = (z cos z - sin z) / z^2 = -z/3 + z^3/30 - ...; series for small z, closed form otherwise.
    ref = np.where(
        np.abs(zn) < 1e-2, -zn / 3 + zn**3 / 30, (zn * np.cos(zn) - np.sin(zn)) / np.where(zn == 0, 1, zn) ** 2
    )
    np.testing.assert_allclose(g.numpy(), ref, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("u0", [0.0, 1e-7, 0.8])
def test_step_gradcheck(u0):
    rng = np.random.default_rng(2)
    states = torch.tensor(rng.normal(size=(5, 3)), requires_grad=True)
    beta = torch.tensor(rng.uniform(0.8, 1.2, size=5), requires_grad=True)
    u = torch.tensor([u0], dtype=torch.float64, requires_grad=True)
    v = torch.tensor([1.1], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda s, b, uu, vv: unicycle_step(s, b, uu, vv, 0.3), (states, beta, u, v), eps=1e-6, atol=1e-7
    )


# ---------------------------------------------------------------------------- infinite-swarm moments
@pytest.mark.parametrize("name", ["circle-to-circle", "line-to-cluster"])
def test_swarm_moments_equal_ensemble_moments(name):
    task = _short(name, T=2.0)
    rng = np.random.default_rng(3)
    sig = ControlSignal(task.times, rng.uniform(-3, 3, task.n_steps), rng.uniform(-2, 2, task.n_steps))
    ref = ensemble_moments(task.swarm, sig, task.order, n_nodes=12)
    ens = task.swarm.quadrature(12)
    sm = SwarmMoments(ens.initial.moments(task.order), task.target_moments(), task.order)
    S, b = torch.as_tensor(ens.states0), torch.as_tensor(ens.beta)
    for l in range(task.n_steps):
        S = unicycle_step(S, b, float(sig.u[l]), float(sig.v[l]), task.tau)
    got = sm.moments(S[:, :2], torch.as_tensor(ens.weights)).numpy()
    np.testing.assert_allclose(got, ref[-1], rtol=1e-10, atol=1e-10)
    # the trajectory of the torch steps also equals numpy's simulate
    np.testing.assert_allclose(S.numpy(), simulate(ens.states0, ens.beta, sig)[-1], rtol=0, atol=1e-10)


def test_torch_weighted_moments_match_numpy():
    rng = np.random.default_rng(4)
    pts, w = rng.normal(size=(3, 40, 2)), rng.dirichlet(np.ones(40), size=3)
    np.testing.assert_allclose(
        weighted_moments(torch.as_tensor(pts), torch.as_tensor(w), 6).numpy(),
        np_weighted_moments(pts, w, 6),
        rtol=1e-12,
        atol=1e-12,
    )


def test_final_error_gradient_matches_finite_differences():
    """d(final RKHS error of the infinite swarm)/d(controls) through 6 exact steps, by gradcheck."""
    task = tasks.get("cluster-to-two-clusters")
    ens = task.swarm.quadrature(8)
    sm = SwarmMoments(ens.initial.moments(task.order), task.target_moments(), task.order)
    S0, b, w = torch.as_tensor(ens.states0), torch.as_tensor(ens.beta), torch.as_tensor(ens.weights)

    def err(u, v):
        S = S0
        for l in range(u.shape[0]):
            S = unicycle_step(S, b, u[l], v[l], 0.5)
        return sm.sq_error(sm.moments(S[:, :2], w))

    rng = np.random.default_rng(5)
    u = torch.tensor(np.r_[0.0, rng.uniform(-2, 2, 5)], requires_grad=True)
    v = torch.tensor(rng.uniform(-1, 2, 6), requires_grad=True)
    assert torch.autograd.gradcheck(err, (u, v), eps=1e-6, atol=1e-6, rtol=1e-5)


# ---------------------------------------------------------------------------- training
def test_training_is_reproducible_per_seed():
    task = _short()
    a = train_apg(task, seed=7, **_tiny())
    b = train_apg(task, seed=7, **_tiny())
    c = train_apg(task, seed=8, **_tiny())
    sa, sb, sc = (x.net.state_dict() for x in (a, b, c))
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert a.history["loss"] == b.history["loss"]
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_warm_started_untrained_policy_replays_the_base_signal():
    task = _short()
    rng = np.random.default_rng(6)
    sig = ControlSignal(task.times, rng.uniform(-3.5, 3.5, task.n_steps), rng.uniform(-1, 1, task.n_steps))
    pol = train_apg(task, warm_start=sig, **_tiny(iterations=1, lr=1e-12))
    robots = task.swarm.sample(200, rng)
    res = run_closed_loop(task, robots, pol, rng, n_tracked=10)
    clip = sig.clipped(task.u_max, task.v_max)
    np.testing.assert_allclose(res.controls.u, np.clip(clip.u, -0.995 * task.u_max, 0.995 * task.u_max), atol=1e-9)
    np.testing.assert_allclose(res.controls.v, clip.v, atol=1e-9)


def test_training_lowers_the_swarm_error():
    """Cold APG on a 1 s circle-to-circle: the validation loss (infinite swarm) falls well below the start's."""
    task = _short()
    pol = train_apg(
        task, iterations=15, batch=4, hidden=(16,), eval_every=5, eval_batch=4, nodes=8, randomize=False, lr=1e-2
    )
    h = pol.history
    assert h["best_val_loss"] < 0.7 * h["val_loss"][0]
    assert h["best_iteration"] > 0


def test_save_load_round_trip_gives_identical_actions(tmp_path):
    task = _short()
    from dataclasses import replace

    pol = train_apg(task, randomize=replace(APG_FAMILY, pool=4, measurement_noise=(0.0, 0.05)), **_tiny())
    path = pol.save(tmp_path / "apg.json")
    back = APGController.load(path)
    rng = np.random.default_rng(9)
    pos = rng.normal(size=(5, 10, 2))
    for step in (0, 7, task.n_steps - 1):
        np.testing.assert_array_equal(back.actions(pos, step), pol.actions(pos, step))
    assert back.history["loss"] == pol.history["loss"]
    r1 = run_closed_loop(
        task, task.swarm.sample(100, np.random.default_rng(1)), pol, np.random.default_rng(2), n_tracked=10
    )
    r2 = run_closed_loop(
        task, task.swarm.sample(100, np.random.default_rng(1)), back, np.random.default_rng(2), n_tracked=10
    )
    np.testing.assert_array_equal(r1.trajectory, r2.trajectory)


def test_load_refuses_other_formats(tmp_path):
    from momentctl._io import FormatError, write_json

    p = write_json(tmp_path / "x.json", "momentctl.ControlSignal", 1, {})
    with pytest.raises(FormatError):
        APGController.load(p)


def test_policy_refuses_another_task():
    pol = train_apg(_short(), **_tiny(iterations=1))
    with pytest.raises(ValueError, match="trained on task"):
        pol.reset(tasks.get("circle-to-circle"), np.random.default_rng(0))


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"iterations": -1}, "iterations"),
        ({"lr": -1.0}, "lr"),
        ({"effort": -1.0}, "effort"),
        ({"randomize": 3}, "randomize"),
        ({"warm_start": 3}, "warm_start"),
        ({"randomize": {"half_width": (0.2, 0.1)}}, "half_width"),
        ({"randomize": {"actuation_noise": (0.0, 0.1)}}, "actuation noise"),
    ],
)
def test_bad_arguments_are_refused(kw, match):
    with pytest.raises((ValueError, TypeError), match=match):
        train_apg(_short(), **{**_tiny(), **kw})


def test_one_randomization_family_with_the_old_spelling_deprecated():
    """APG draws from PPO's family class; the old Randomization(centre, halfwidth, ...) still works, with a warning,
    and trains bit-identically to its new spelling."""
    from dataclasses import replace

    from momentctl.rl import DomainRandomization

    new = replace(APG_FAMILY, pool=4, measurement_noise=(0.0, 0.05))
    with pytest.warns(DeprecationWarning, match="DomainRandomization"):
        old = Randomization(pool=4, measurement_noise=0.05)
    assert isinstance(old, DomainRandomization) and old == new
    with pytest.warns(DeprecationWarning):
        from_dict = train_apg(
            _short(),
            randomize={"centre": (0.9, 1.1), "halfwidth": (0.1, 0.35), "pool": 4, "measurement_noise": 0.05},
            **_tiny(iterations=1),
        )
    ref = train_apg(_short(), randomize=new, **_tiny(iterations=1))
    assert from_dict.history["loss"] == ref.history["loss"]
    with pytest.raises(ValueError, match="halfwidth|half_width"):
        with pytest.warns(DeprecationWarning):
            Randomization(halfwidth=(0.2, 0.1))
    # The family's laws: APG's kind draws Uniform and TruncatedNormal laws on [c - h, c + h] within the ranges.
    laws = APG_FAMILY.draw_laws(np.random.default_rng(0))
    assert len(laws) == APG_FAMILY.pool and {type(x).__name__ for x in laws} == {"Uniform", "TruncatedNormal"}
    assert all(0.9 - 0.35 - 1e-12 <= x.low and x.high <= 1.1 + 0.35 + 1e-12 for x in laws)
    # PPO refuses a family it cannot draw episodes from.
    from momentctl.rl import MomentLatentEnv

    with pytest.raises(ValueError, match="scaled-beta"):
        MomentLatentEnv(_short(), randomize=APG_FAMILY)


def test_compare_builtin_apg_runs():
    from momentctl.compare import APG, compare

    task = _short()
    res = compare(
        task, [APG(name="apg-cold", **_tiny())], n_eval=300, seeds=(0,), w2_n=100, bound=False, progress=False
    )
    assert "apg-cold" in res.summary().index.get_level_values(0)


def test_deviation_feedback_round_trip_and_zero_correction_on_reference(tmp_path):
    """Deviation features: the correction is exactly 0 on the reference features; save/load keeps them."""
    task = _short()
    rng = np.random.default_rng(10)
    sig = ControlSignal(task.times, rng.uniform(-2, 2, task.n_steps), rng.uniform(-1, 1, task.n_steps))
    pol = train_apg(task, warm_start=sig, **_tiny(feedback="deviation", iterations=2, lr=1e-2))
    net = pol.net
    assert net.ref_features.shape == (task.n_steps, net.center.shape[0])
    step = 5
    obs = torch.cat([net.ref_features[step], torch.tensor([step / task.n_steps], dtype=torch.float64)])
    with torch.no_grad():
        got = net(obs, step).numpy()
    np.testing.assert_allclose(got, net.bounds.numpy() * np.tanh(net.base_logits[step].numpy()), rtol=0, atol=1e-15)
    back = APGController.load(pol.save(tmp_path / "dev.json"))
    pos = rng.normal(size=(3, 10, 2))
    np.testing.assert_array_equal(back.actions(pos, step), pol.actions(pos, step))


def test_nominal_tolerance_cap_keeps_the_warm_start_when_nothing_qualifies():
    task = _short()
    rng = np.random.default_rng(11)
    sig = ControlSignal(task.times, rng.uniform(-2, 2, task.n_steps), rng.uniform(-1, 1, task.n_steps))
    free = train_apg(task, warm_start=sig, **_tiny(iterations=3, lr=1e-2))
    assert free.history["best_iteration"] > 0  # training does improve on validation without the cap
    pol = train_apg(task, warm_start=sig, nominal_tolerance=0.0, **_tiny(iterations=3, lr=1e-2))
    assert pol.history["best_iteration"] == 0


def test_cli_names_resolve_to_apg(tmp_path):
    from momentctl.compare import APG
    from momentctl.workflows import ReproduceConfig, _resolve_controller

    cfg = ReproduceConfig.quick()
    shared: dict = {}
    warm = _resolve_controller("apg", cfg, shared)
    assert isinstance(warm, APG) and warm.iterations == cfg.apg_iterations and warm.warm_start is shared["ocp-inf"]
    assert _resolve_controller("apg-cold", cfg).warm_start is None
    path = train_apg(_short(), **_tiny(iterations=1)).save(tmp_path / "mine.json")
    pre = _resolve_controller(str(path), cfg)
    assert isinstance(pre, APG) and pre.pretrained == str(path) and pre.name == "mine"


def test_saved_controller_keeps_its_reading(tmp_path):
    """A policy trained under the functional reading loads back under it (not the registry's default)."""
    task = tasks.get("cluster-to-two-clusters", reading="functional").with_(T=0.5)
    pol = train_apg(task, **_tiny(iterations=1, nodes=4))
    back = APGController.load(pol.save(tmp_path / "f.json"))
    assert back.task.reading == "functional" and back.task.swarm == task.swarm and back.task.T == 0.5
    old = tasks.from_record({k: v for k, v in tasks.task_record(task).items() if k != "reading"})
    assert old.reading == "independent"  # files written before the reading was stored


# ---------------------------------------------------------------------------- identified-law observation
@pytest.fixture
def law_filter():
    from momentctl.identification import OnlineBetaFilter

    return OnlineBetaFilter


def _law_policy(task, **kw):
    rng = np.random.default_rng(12)
    sig = ControlSignal(task.times, rng.uniform(-1, 1, task.n_steps), rng.uniform(0.5, 1.5, task.n_steps))
    args = _tiny(iterations=3, lr=3e-2, warm_start=sig, observe_law=True, observe_moments=False, feedback="deviation")
    args.update(kw)
    return train_apg(task, **args)


def test_law_policy_acts_on_the_identified_law_not_only_the_design_law(law_filter):
    """Tracked robots faster than the design law move the filter's features and so the actions;
    the design law's features give exactly the warm start (deviation mode)."""
    task = _short()
    pol = _law_policy(task)
    assert pol.observes_law and pol.net.n_obs == law_filter.n_features + 1
    rng = np.random.default_rng(13)
    pos = rng.normal(size=(10, 2))
    design = np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(
        pol.actions(pos, 5, design),
        pol.net.bounds.numpy() * np.tanh(pol.net.base_logits[5].numpy()),
        rtol=0,
        atol=1e-15,
    )
    assert np.abs(pol.actions(pos, 5, np.array([0.7, 0.5, 1.0])) - pol.actions(pos, 5, design)).max() > 1e-6
    # Closed loop: the same robots with every beta 25 % larger -> the filter sees it -> other inputs.
    robots = task.swarm.sample(40, np.random.default_rng(14))
    fast = type(robots)(robots.states, robots.beta * 1.25)
    slow_u = run_closed_loop(task, robots, pol, np.random.default_rng(15), n_tracked=10).controls
    fast_u = run_closed_loop(task, fast, pol, np.random.default_rng(15), n_tracked=10).controls
    assert slow_u.u[0] == fast_u.u[0] and slow_u.v[0] == fast_u.v[0]  # step 0: nothing observed yet
    assert np.abs(fast_u.u - slow_u.u).max() + np.abs(fast_u.v - slow_u.v).max() > 1e-4


def test_controller_runs_the_filter_on_what_it_saw_and_what_it_applied(law_filter):
    """Replaying a closed loop: a fresh filter fed the tracked positions and the applied inputs gives the features
    under which the policy's actions are exactly the recorded inputs."""
    task = _short()
    pol = _law_policy(task, observe_moments=True)
    robots = task.swarm.sample(60, np.random.default_rng(16))
    res = run_closed_loop(task, robots, pol, np.random.default_rng(17), n_tracked=10)
    obs = res.trajectory[:, res.tracked, :2]
    f = law_filter.for_task(task)
    for step in range(task.n_steps):
        if step == 0:
            f.reset(obs[None, 0])
        else:
            f.update(res.controls.u[step - 1 : step], res.controls.v[step - 1 : step], obs[None, step])
        u, v = pol.actions(obs[step], step, f.law_features()[0])
        assert (u, v) == (res.controls.u[step], res.controls.v[step])


def test_law_training_is_reproducible_and_round_trips(tmp_path, law_filter):
    task = _short()
    a, b = _law_policy(task, seed=3), _law_policy(task, seed=3)
    sa, sb = a.net.state_dict(), b.net.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa) and a.history["loss"] == b.history["loss"]
    back = APGController.load(a.save(tmp_path / "law.json"))
    assert back.observes_law and not back.net.observe_moments and back.net.deviation
    robots = task.swarm.sample(50, np.random.default_rng(1))
    fast = type(robots)(robots.states, robots.beta * 1.2)
    for r in (robots, fast):
        r1 = run_closed_loop(task, r, a, np.random.default_rng(2), n_tracked=10)
        r2 = run_closed_loop(task, r, back, np.random.default_rng(2), n_tracked=10)
        np.testing.assert_array_equal(r1.trajectory, r2.trajectory)


def test_version_1_files_load_and_law_feature_mismatch_is_refused(tmp_path, law_filter):
    import json

    from momentctl._io import FormatError

    task = _short()
    rng = np.random.default_rng(18)
    sig = ControlSignal(task.times, rng.uniform(-2, 2, task.n_steps), rng.uniform(-1, 1, task.n_steps))
    pol = train_apg(task, warm_start=sig, **_tiny(feedback="deviation", iterations=2, lr=1e-2))
    doc = json.loads(pol.save(tmp_path / "v2.json").read_text())
    doc["format_version"] = 1
    for k in ("n_law", "observe_moments", "deviation"):
        del doc["net"][k]
    (tmp_path / "v1.json").write_text(json.dumps(doc))
    old = APGController.load(tmp_path / "v1.json")
    assert not old.observes_law and old.net.deviation
    pos = rng.normal(size=(3, 10, 2))
    np.testing.assert_array_equal(old.actions(pos, 4), pol.actions(pos, 4))
    law = json.loads(_law_policy(task).save(tmp_path / "law.json").read_text())
    law["net"]["n_law"] = 5
    (tmp_path / "bad.json").write_text(json.dumps(law))
    with pytest.raises(FormatError, match="law features"):
        APGController.load(tmp_path / "bad.json")


def test_observe_moments_false_needs_the_law():
    with pytest.raises(ValueError, match="observe_law"):
        train_apg(_short(), **_tiny(observe_moments=False))


def test_anchor_base_follows_the_identified_law_and_round_trips(tmp_path, law_filter):
    """With anchors, the untrained policy under the anchor's law features replays the anchor plan: the design
    plan's first steps, then a re-plan for the anchor law, which fits that law better than the design plan;
    under the design law's features it replays the design plan. Save/load keeps the anchors."""
    from dataclasses import replace

    from momentctl.distributions import Uniform
    from momentctl.ocp import solve_ocp

    task = _short(T=0.5)
    wide = Uniform(0.7, 1.3)
    sig = solve_ocp(task).controls
    pol = train_apg(
        task,
        warm_start=sig,
        **_tiny(
            observe_law=True,
            observe_moments=False,
            feedback="deviation",
            anchors=[wide],
            anchor_shared_steps=2,
            iterations=0,
        ),
    )
    f = pol.net.anchor_features[0].numpy()
    np.testing.assert_allclose(f, [0.0, 0.5], atol=1e-6)  # U(0.7, 1.3) against U(0.8, 1.2): same mean, 1.5x the std
    pos = np.zeros((10, 2))
    at_anchor = np.array([pol.actions(pos, k, np.array([f[0], f[1], 1.0])) for k in range(task.n_steps)])
    design = np.array([pol.actions(pos, k, np.array([0.0, 0.0, 1.0])) for k in range(task.n_steps)])
    np.testing.assert_allclose(design, pol.net.bounds.numpy() * np.tanh(pol.net.base_logits.numpy()), atol=1e-12)
    np.testing.assert_allclose(at_anchor[:2], design[:2], rtol=0, atol=1e-9)  # tanh(atanh(.)) round trip
    assert np.abs(at_anchor[2:] - design[2:]).max() > 1e-3
    wide_swarm = replace(task.swarm, beta=wide)

    def err(a):
        m = ensemble_moments(wide_swarm, ControlSignal(task.times, a[:, 0], a[:, 1]), task.order, n_nodes=16)[-1]
        return float(np.sum(np.array(mc_rkhs_weights(task.order)) * (m - task.target_moments()) ** 2))

    assert err(at_anchor) < err(design)  # the re-plan for the anchor law fits it better
    back = APGController.load(pol.save(tmp_path / "anchors.json"))
    assert back.net.anchor_logits.shape == (1, task.n_steps, 2)
    np.testing.assert_array_equal(
        back.actions(pos, 4, np.array([0.1, 0.3, 0.9])), pol.actions(pos, 4, np.array([0.1, 0.3, 0.9]))
    )
    with pytest.raises(ValueError, match="anchors"):
        train_apg(task, **_tiny(anchors=[wide]))


def test_evidence_policy_holds_the_design_plan_until_the_decision_and_round_trips(tmp_path):
    """law_evidence=True: the features are exactly the design law's before the decision step, so the closed loop
    replays the warm start there (deviation mode) even for robots 25 % faster; after it the faster robots are
    evidence and change the inputs; save/load keeps the flag and gives bit-identical closed loops."""
    from momentctl.latent import decision_step

    task = _short("circle-to-circle", T=2.0)
    pol = _law_policy(task, law_evidence=True)
    assert pol.law_evidence
    robots = task.swarm.sample(200, np.random.default_rng(21))
    fast = type(robots)(robots.states, robots.beta * 1.25)
    res = run_closed_loop(task, fast, pol, np.random.default_rng(22), n_tracked=30).controls
    k = decision_step(task)
    warm = pol.net.bounds.numpy() * np.tanh(pol.net.base_logits.numpy())  # (n_steps, 2): the warm start's inputs
    np.testing.assert_allclose(np.c_[res.u[:k], res.v[:k]], warm[:k], rtol=0, atol=1e-12)
    assert np.abs(np.c_[res.u[k:], res.v[k:]] - warm[k:]).max() > 1e-4
    back = APGController.load(pol.save(tmp_path / "evidence.json"))
    assert back.law_evidence
    again = run_closed_loop(task, fast, back, np.random.default_rng(22), n_tracked=30).controls
    np.testing.assert_array_equal(again.u, res.u)
    np.testing.assert_array_equal(again.v, res.v)
