"""Adaptive shrinking-horizon MPC: re-planning from the reached state, fallback, compare integration."""

import logging

import numpy as np
import pytest

pytest.importorskip("casadi")

import momentctl as mc  # noqa: E402
from momentctl import mpc as mpc_mod  # noqa: E402
from momentctl import ocp
from momentctl.compare import AdaptiveMPC, Controller, OCPController, OCPOracle, compare  # noqa: E402
from momentctl.controllers import Policy, run_closed_loop  # noqa: E402
from momentctl.controls import ControlSignal  # noqa: E402
from momentctl.distributions import TruncatedNormal  # noqa: E402
from momentctl.moments import rkhs_sq_error, sample_moments  # noqa: E402
from momentctl.mpc import AdaptiveMPCPolicy, reached_ensemble, replan  # noqa: E402
from momentctl.patterns import Segment  # noqa: E402
from momentctl.swarm import Swarm  # noqa: E402

TOL = {"tol": 1e-10}
SKEWED = TruncatedNormal(1.15, 0.03, 0.8, 1.2)


@pytest.fixture(scope="module")
def small():
    """circle-to-circle on a 20-step grid, 8 nodes: an OCP in about a second."""
    task = mc.tasks.get("circle-to-circle").with_(T=2.0, tau=0.1)
    return task, ocp.solve_ocp(task, nodes=8, solver_options=TOL)


@pytest.fixture(scope="module")
def monotone():
    task = mc.tasks.get("circle-to-circle").with_(
        T=2.0, tau=0.1, order=2, swarm=Swarm(Segment((-2.0, 1.0), (-1.0, 1.0)), coupling="monotone")
    )
    return task, ocp.solve_ocp(task, nodes=8, solver_options=TOL)


def _tail(task, sig, k):
    past = ControlSignal(task.times[: k + 1], sig.u[:k], sig.v[:k])
    rest = task.n_steps - k
    return past, ControlSignal(task.times[: rest + 1], sig.u[k:], sig.v[k:])


@pytest.mark.parametrize("which", ["small", "monotone"])
def test_replan_under_design_law_reproduces_open_loop_ocp(which, request):
    # Principle of optimality: from the state the plan reaches at step k, the remaining part of
    # the plan is optimal for the remaining horizon. The guess is perturbed so the solver works.
    task, full = request.getfixturevalue(which)
    k = 8
    past, tail = _tail(task, full.controls, k)
    guess = ControlSignal(tail.times, 0.9 * tail.u, 0.9 * tail.v)
    sol = replan(task, task.swarm.beta, past, guess, nodes=8, solver_options=TOL)
    assert sol.success and sol.controls.n_steps == task.n_steps - k
    np.testing.assert_allclose(sol.controls.u, full.controls.u[k:], atol=1e-6)
    np.testing.assert_allclose(sol.controls.v, full.controls.v[k:], atol=1e-6)
    np.testing.assert_allclose(sol.final_moments, full.final_moments, atol=1e-7)


def test_reached_ensemble_is_the_exact_state(small):
    task, full = small
    past, _ = _tail(task, full.controls, 8)
    ens = reached_ensemble(task.swarm, task.swarm.beta, past, nodes=8)
    np.testing.assert_allclose(ens.states0, full.states[8], atol=1e-6)  # collocated vs exact states


def test_design_law_skips_replans_and_keeps_the_plan(small):
    task, full = small
    robots = task.swarm.sample(500, np.random.default_rng(0))
    pol = AdaptiveMPCPolicy(full.controls, replan_every=5, min_remaining=5)
    res = run_closed_loop(task, robots, pol, np.random.default_rng(1))
    assert isinstance(pol, Policy)
    np.testing.assert_array_equal(res.controls.u, full.controls.u)
    assert [r.action for r in pol.records] == ["skipped"] * 3  # steps 5, 10, 15 (min_remaining 5)
    assert all(r.design_weight == 1.0 for r in pol.records)


def test_skewed_batch_triggers_replans_that_improve_the_pattern(small):
    task, full = small
    robots = Swarm(task.swarm.initial, beta=SKEWED).sample(2000, np.random.default_rng(0))
    pol = AdaptiveMPCPolicy(full.controls, replan_every=5, nodes=8, min_remaining=5)
    res = run_closed_loop(task, robots, pol, np.random.default_rng(1))
    ol = run_closed_loop(task, robots, full.controls, np.random.default_rng(1))
    assert any(r.action == "replanned" for r in pol.records), pol.records
    assert pol.last_law.design_weight == 0.0 and pol.last_law.mean() == pytest.approx(1.15, abs=0.01)
    mF = task.target_moments()

    def err(r):
        return rkhs_sq_error(sample_moments(r.trajectory[-1, :, :2], task.order), mF, task.order)

    assert err(res) < 0.5 * err(ol)
    assert pol.episode_compute_time == pytest.approx(pol.setup_time + sum(r.compute_time for r in pol.records))


def test_monotone_coupling_replans(monotone):
    task, full = monotone
    robots = Swarm(task.swarm.initial, beta=SKEWED, coupling="monotone").sample(2000, np.random.default_rng(0))
    pol = AdaptiveMPCPolicy(full.controls, replan_every=5, nodes=8, min_remaining=5)
    res = run_closed_loop(task, robots, pol, np.random.default_rng(1))
    ol = run_closed_loop(task, robots, full.controls, np.random.default_rng(1))
    assert any(r.action == "replanned" for r in pol.records), pol.records
    mF = task.target_moments()

    def err(r):
        return rkhs_sq_error(sample_moments(r.trajectory[-1, :, :2], task.order), mF, task.order)

    assert err(res) < err(ol)


def test_failed_replan_keeps_the_swarm_moving(small, monkeypatch, caplog):
    task, full = small

    def failing(*args, **kwargs):
        raise ocp.OCPSolveError("mock: IPOPT did not converge", "Maximum_Iterations_Exceeded")

    monkeypatch.setattr(mpc_mod, "solve_remaining", failing)
    robots = Swarm(task.swarm.initial, beta=SKEWED).sample(300, np.random.default_rng(0))
    pol = AdaptiveMPCPolicy(full.controls, replan_every=5, min_remaining=5)
    with caplog.at_level(logging.WARNING, logger="momentctl.mpc"):
        res = run_closed_loop(task, robots, pol, np.random.default_rng(1))
    assert [r.action for r in pol.records] == ["failed"] * 3
    assert all(r.status == "Maximum_Iterations_Exceeded" for r in pol.records)
    assert "keeping the current plan" in caplog.text
    np.testing.assert_array_equal(res.controls.u, full.controls.u)  # the plan went on
    assert np.linalg.norm(res.trajectory[-1, :, :2] - res.trajectory[0, :, :2], axis=1).min() > 0.1


def test_compare_reports_replan_time(small):
    task, _ = small
    init = OCPController("quadrature", nodes=8)
    mpc = AdaptiveMPC(5, initial=init, nodes=8, min_remaining=5)
    res = compare(
        task,
        [init, mpc],
        n_eval=300,
        seeds=(0,),
        scenarios=["nominal", "beta-skewed"],
        w2_n=100,
        bound=False,
        progress=False,
    )
    t = res.table.set_index(["controller", "scenario"])["compute_time"]
    info = res.rollouts[("mpc", "beta-skewed", 0)].info
    assert info["replans"] and info["n_replanned"] >= 1
    assert t[("mpc", "beta-skewed")] == pytest.approx(
        t[("ocp-inf", "beta-skewed")] + info["replan_compute_time"] + info["replan_setup_time"]
    )
    assert info["replan_time_median"] <= info["replan_time_p95"] <= info["replan_time_max"]


def test_bad_arguments():
    sig = ControlSignal.zeros(1.0, 0.1)
    with pytest.raises(ValueError, match="replan_every"):
        AdaptiveMPCPolicy(sig, replan_every=0)
    with pytest.raises(ValueError, match="budget"):
        AdaptiveMPCPolicy(sig, budget=0.0)
    with pytest.raises(TypeError, match="plan"):
        AdaptiveMPCPolicy("plan")
    with pytest.raises(ValueError, match="replan_every"):
        AdaptiveMPC(replan_every=0)


@pytest.mark.slow
def test_cluster_to_two_clusters_beta_skewed_close_to_nominal():
    # The MPC's robustness goal at paper scale (10^4 robots, one seed here): the MPC under the skewed
    # batch is close to its own nominal; the open-loop OCP is not (measured: 0.573 vs 0.108).
    task = mc.tasks.get("cluster-to-two-clusters")
    init = OCPController("quadrature")
    res = compare(
        task,
        [init, AdaptiveMPC(initial=init)],
        n_eval=10_000,
        seeds=(0,),
        scenarios=["nominal", "beta-skewed"],
        bound=False,
        progress=False,
    )
    w2 = res.table.set_index(["controller", "scenario"])["w2"]
    assert w2[("mpc", "beta-skewed")] < 0.5 * w2[("ocp-inf", "beta-skewed")]
    assert w2[("mpc", "beta-skewed")] <= 1.5 * w2[("mpc", "nominal")]


def test_unchanged_law_is_not_replanned(small):
    task, full = small
    pol = AdaptiveMPCPolicy(full.controls, law_tol=2e-3)
    pol.reset(task, np.random.default_rng(0))
    from momentctl.identification import EstimatedBetaLaw

    b = np.random.default_rng(1).uniform(1.05, 1.15, 30)
    law = EstimatedBetaLaw(task.swarm.beta, 0.0, b, 0.02)
    assert not pol._same_law(law)  # plan made for the design law
    pol._plan_law = law
    assert pol._same_law(EstimatedBetaLaw(task.swarm.beta, 0.0, b + 1e-4, 0.02))
    assert not pol._same_law(EstimatedBetaLaw(task.swarm.beta, 0.0, b + 0.01, 0.02))
    assert not pol._same_law(EstimatedBetaLaw(task.swarm.beta, 1.0, b, 0.02))  # back to the design law


def test_plan_for_law_shares_the_prefix_and_beats_the_design_plan_on_its_law(small):
    from momentctl.mpc import plan_for_law
    from momentctl.simulate import ensemble_moments

    task, design = small
    wide = mc.distributions.Uniform(0.6, 1.4)
    k = 4
    plan = plan_for_law(task, wide, design.controls, k, nodes=8, solver_options=TOL)
    np.testing.assert_array_equal(plan.u[:k], design.controls.u[:k])
    np.testing.assert_array_equal(plan.v[:k], design.controls.v[:k])
    assert np.all(np.abs(plan.u) <= task.u_max) and np.all(np.abs(plan.v) <= task.v_max)
    # Scored on an independent, finer quadrature of the wide law than the solver's 8 nodes.
    sw = mc.swarm.Swarm(task.swarm.initial, beta=wide, heading=task.swarm.heading)
    target = task.target_moments()
    err = [
        rkhs_sq_error(ensemble_moments(sw, sig, task.order, n_nodes=32)[-1], target, task.order)
        for sig in (plan, design.controls)
    ]
    assert err[0] < 0.5 * err[1]
    # prefix 0: the full-horizon OCP of the law itself
    full = plan_for_law(task, wide, design.controls, 0, nodes=8, solver_options=TOL)
    ref = ocp.solve_ocp(
        task.with_(swarm=mc.swarm.Swarm(task.swarm.initial, beta=wide, heading=task.swarm.heading)),
        nodes=8,
        solver_options=TOL,
    )
    np.testing.assert_allclose(full.u, np.clip(ref.controls.u, -task.u_max, task.u_max), atol=1e-9)


def test_replan_defaults_to_the_full_solves_quadrature():
    # Functional area layout (cluster-to-two-clusters): the full solve integrates over 8 layout nodes x
    # 3 cross nodes. A default re-plan must see the SAME virtual robots, or the principle of optimality
    # fails (it used 16 x 4 = 64 of them: another problem, and 4x the solve time).
    task = mc.tasks.get("cluster-to-two-clusters", reading="functional").with_(T=2.0, tau=0.1)
    assert ocp.quadrature_nodes(task) == (8, 16, 3)
    full = ocp.solve_ocp(task, solver_options=TOL)
    k = 8
    past, tail = _tail(task, full.controls, k)
    guess = ControlSignal(tail.times, 0.9 * tail.u, 0.9 * tail.v)
    sol = replan(task, task.swarm.beta, past, guess, solver_options=TOL)
    assert sol.success
    np.testing.assert_allclose(sol.controls.u, full.controls.u[k:], atol=1e-4)  # 16 x 4 nodes: 8e-4 off
    np.testing.assert_allclose(sol.controls.v, full.controls.v[k:], atol=1e-4)
    with pytest.raises(ValueError, match="nodes"):
        replan(task, task.swarm.beta, past, guess, nodes=0)


def test_plan_for_law_without_the_full_solve_reaches_the_same_plan(small):
    # The wide-law plan of the robust PPO start re-plans from the design plan's tail directly: the same
    # optimum as re-planning from the full-horizon solve of the law (the default), at half the cost.
    from momentctl.distributions import Uniform
    from momentctl.mpc import plan_for_law

    task, full = small
    law = Uniform(0.75, 1.25)
    a = plan_for_law(task, law, full.controls, 4, initial_guess=full.controls, cache=False, nodes=8, solver_options=TOL)
    b = plan_for_law(
        task,
        law,
        full.controls,
        4,
        initial_guess=full.controls,
        cache=False,
        nodes=8,
        solver_options=TOL,
        full_solve=False,
    )
    np.testing.assert_array_equal(b.u[:4], full.controls.u[:4])
    assert np.abs(b.u[4:] - full.controls.u[4:]).max() > 1e-3  # another law: another plan
    np.testing.assert_allclose(b.u, a.u, atol=1e-6)
    np.testing.assert_allclose(b.v, a.v, atol=1e-6)
    with pytest.raises(ValueError, match="full_solve=False needs"):
        plan_for_law(task, law, full.controls, 4, cache=False, full_solve=False)


def test_parametric_replan_equals_a_fresh_build_of_the_remaining_problem(small):
    # The cached full-grid NLP with dead past intervals and the robots as parameters is the same
    # problem as an NLP built for the remaining horizon alone: same plan, states and objective.
    task, full = small
    for k, law in ((8, SKEWED), (13, mc.distributions.Uniform(0.7, 1.3))):
        past, tail = _tail(task, full.controls, k)
        ens = reached_ensemble(task.swarm, law, past, nodes=8)
        fresh = ocp.solve_ocp(
            task.with_(T=(task.n_steps - k) * task.tau), ensemble=ens, initial_guess=tail, solver_options=TOL, retries=0
        )
        sol = replan(task, law, past, tail, nodes=8, solver_options=TOL)
        warm = replan(task, law, past, tail, nodes=8, solver_options=TOL, warm=full)  # primal-dual start
        assert sol.build_time < fresh.build_time  # the full grid's NLP was built by the fixture's solve
        for s in (sol, warm):
            assert s.success and s.controls.n_steps == task.n_steps - k
            np.testing.assert_allclose(s.controls.u, fresh.controls.u, atol=1e-6)
            np.testing.assert_allclose(s.controls.v, fresh.controls.v, atol=1e-6)
            np.testing.assert_allclose(s.states, fresh.states, atol=1e-7)
            assert s.objective == pytest.approx(fresh.objective, rel=1e-7)
            assert s.terms["effort"] == pytest.approx(fresh.terms["effort"], rel=1e-6)


def test_parametric_replan_counts_running_terms_on_the_remaining_grid_only(small):
    # With a running term the objective is a mean over the remaining grid points: the dead past
    # intervals must not enter it.
    task, full = small
    w = {"running": 0.5, "final": 1.0}
    k = 6
    past, tail = _tail(task, full.controls, k)
    ens = reached_ensemble(task.swarm, SKEWED, past, nodes=8)
    fresh = ocp.solve_ocp(
        task.with_(T=(task.n_steps - k) * task.tau),
        ensemble=ens,
        initial_guess=tail,
        solver_options=TOL,
        retries=0,
        weights=w,
    )
    sol = ocp.solve_remaining(task, ens, k, tail, solver_options=TOL, weights=w)
    np.testing.assert_allclose(sol.controls.u, fresh.controls.u, atol=1e-6)
    assert sol.terms["running_error"] == pytest.approx(fresh.terms["running_error"], rel=1e-7)
    assert sol.objective == pytest.approx(fresh.objective, rel=1e-7)
    with pytest.raises(ValueError, match="elapsed"):
        ocp.solve_remaining(task, ens, task.n_steps, tail)


def test_overrunning_replan_keeps_the_plan_and_is_logged(small, caplog):
    task, full = small
    robots = Swarm(task.swarm.initial, beta=SKEWED).sample(300, np.random.default_rng(0))
    pol = AdaptiveMPCPolicy(full.controls, replan_every=5, nodes=8, min_remaining=5, budget=1e-9, initial_solution=full)
    with caplog.at_level(logging.WARNING, logger="momentctl.mpc"):
        res = run_closed_loop(task, robots, pol, np.random.default_rng(1))
    acts = [r.action for r in pol.records]
    assert acts and set(acts) == {"overrun"}, pol.records
    assert all(r.status == "Maximum_CpuTime_Exceeded" for r in pol.records)
    assert "ran out of its budget" in caplog.text
    np.testing.assert_array_equal(res.controls.u, full.controls.u)  # never a solver failure as a plan
    info = pol.episode_info()
    assert info["n_overrun"] == len(acts) and info["replan_time_max"] >= info["replan_time_median"]


class _LawSpy(Controller):
    """Records the beta law of every task it is prepared with and its policy is reset with."""

    name = "spy"

    def __init__(self):
        self.seen = []

    def prepare(self, task, seed):
        spy = self

        class P:
            def reset(self, t, rng):
                spy.seen.append(t.swarm.beta)

            def act(self, step, t, pos):
                return 0.0, 0.0

        self.seen.append(task.swarm.beta)
        return P()


def test_only_the_oracle_knows_the_true_law(small):
    from momentctl.compare import scenarios
    from momentctl.workflows import ReproduceConfig, default_controllers

    task, _ = small
    spy = _LawSpy()
    oracle = OCPOracle(nodes=8)
    inf = OCPController("quadrature", nodes=8)
    res = compare(
        task,
        [inf, oracle, spy],
        n_eval=500,
        seeds=(0,),
        scenarios=["nominal", "beta-skewed", "beta-wide"],
        w2_n=200,
        bound=False,
        progress=False,
        executor="serial",
    )
    # The spy (any controller but the oracle) sees the design law only, in prepare and in the loop.
    assert spy.seen and all(b is task.swarm.beta for b in spy.seen)
    info = {sc: res.rollouts[("ocp-oracle", sc, 0)].info for sc in ("nominal", "beta-skewed", "beta-wide")}
    assert info["beta-skewed"]["law"] == repr(scenarios.get("beta-skewed").beta)
    assert info["beta-wide"]["law"] == repr(scenarios.get("beta-wide").beta)
    assert info["nominal"]["law"] == repr(task.swarm.beta)
    t = res.table.set_index(["controller", "scenario"])
    np.testing.assert_allclose(t.loc[("ocp-oracle", "nominal"), "w2"], t.loc[("ocp-inf", "nominal"), "w2"], rtol=1e-9)
    from momentctl.simulate import ensemble_moments

    target = task.target_moments()
    for sc in ("beta-skewed", "beta-wide"):
        # Planned for the swarm it meets: better there than the design plan, on an independent, finer
        # quadrature of the scenario's law than the solver's 8 nodes.
        sw = Swarm(task.swarm.initial, beta=scenarios.get(sc).beta, heading=task.swarm.heading)
        err = [
            rkhs_sq_error(ensemble_moments(sw, res.controls(c, sc, 0), task.order, n_nodes=32)[-1], target, task.order)
            for c in ("ocp-oracle", "ocp-inf")
        ]
        assert err[0] < 0.5 * err[1]
    line_up = default_controllers(ReproduceConfig(scenarios=["nominal", "beta-skewed"]))
    assert [c.name for c in line_up if getattr(c, "knows_true_law", False)] == ["ocp-oracle"]
    assert "ocp-oracle" not in [c.name for c in default_controllers(ReproduceConfig.quick())]  # nominal only
