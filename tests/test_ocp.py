"""Tests of the optimal-control baseline (momentctl.ocp) on small problems."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

pytest.importorskip("casadi")

from momentctl import ocp, tasks
from momentctl.controls import ControlSignal
from momentctl.distributions import Fixed
from momentctl.moments import rkhs_sq_error, sample_moments, translate_moments
from momentctl.patterns import Disk
from momentctl.simulate import ensemble_moments, simulate_robots
from momentctl.swarm import Swarm
from momentctl.tasks import Task

W_U = 1e-2


@pytest.fixture(scope="module")
def small_circle() -> Task:
    return tasks.get("circle-to-circle").with_(T=2.0, tau=0.1, order=3)


@pytest.fixture(scope="module")
def small_solution(small_circle):
    return ocp.solve_ocp(small_circle, nodes=6)


@pytest.fixture(scope="module")
def translate_task() -> Task:
    # Every robot has beta = 1 and heading 0: the swarm moves rigidly, and the target is the
    # initial disk moved +1 in x, reachable by one straight drive.
    swarm = Swarm(Disk((0.0, 0.0), 0.5), beta=Fixed(1.0), heading=0.0)
    return Task("translate", swarm, Disk((1.0, 0.0), 0.5), order=3, T=2.0, tau=0.1)


def _best_shift(f, T):
    """Exact optimum of the 1-D reduction: drive d straight at constant speed d/T (effort d^2/T)."""
    res = minimize_scalar(
        lambda d: f(d) + W_U * d * d / T, bounds=(0.0, 2.0), method="bounded", options={"xatol": 1e-12}
    )
    return res.x


def test_known_optimum_quadrature(translate_task):
    t = translate_task
    m0, mF = t.initial_moments(), t.target_moments()
    d = _best_shift(lambda d: float(rkhs_sq_error(translate_moments(m0, [d, 0.0], t.order), mF, t.order)), t.T)
    assert 0.9 < d < 1.0  # the effort weight makes the optimum stop short of the target
    sol = ocp.solve_ocp(t, weights={"effort": W_U})
    assert sol.success and sol.status == "Solve_Succeeded"
    assert sol.quadrature.n_nodes == 1
    np.testing.assert_allclose(sol.controls.u, 0.0, atol=1e-6)
    np.testing.assert_allclose(sol.controls.v, d / t.T, rtol=1e-6)
    np.testing.assert_allclose(sol.moments[-1], translate_moments(m0, [d, 0.0], t.order), atol=1e-7)


def test_known_optimum_samples(translate_task):
    t = translate_task
    # Robots mirror-symmetric about the x axis, so the best displacement is along x.
    from momentctl.swarm import Robots

    pos = np.array([[0.0, 0.0], [0.3, 0.2], [0.3, -0.2], [-0.25, 0.1], [-0.25, -0.1]])
    robots = Robots(np.column_stack([pos, np.zeros(5)]), np.ones(5))
    mF = t.target_moments()
    f = lambda d: float(rkhs_sq_error(sample_moments(robots.positions + [d, 0.0], t.order), mF, t.order))
    d = _best_shift(f, t.T)
    sol = ocp.solve_ocp(t, ensemble="samples", robots=robots, weights={"effort": W_U})
    np.testing.assert_allclose(sol.controls.u, 0.0, atol=1e-6)
    np.testing.assert_allclose(sol.controls.v, d / t.T, rtol=1e-6)
    assert sol.objective == pytest.approx(f(d) + W_U * d * d / t.T, rel=1e-6)


def test_resimulation_reproduces_prediction_quadrature(small_circle, small_solution):
    sol = small_solution
    assert sol.success
    m = ensemble_moments(small_circle.swarm, sol.controls, small_circle.order, n_nodes=6)
    scale = np.abs(sol.moments).max()
    assert np.abs(m - sol.moments).max() < 2e-5 * scale
    # The solver's own terms agree with the foundation's error of the re-simulated moments.
    err = rkhs_sq_error(m[-1], small_circle.target_moments(), small_circle.order)
    assert sol.terms["final_error"] == pytest.approx(err, rel=1e-5, abs=1e-12)
    assert sol.terms["effort"] == pytest.approx(sol.controls.effort(), rel=1e-10)
    # It optimized something: the final error is far below the initial one.
    e0 = rkhs_sq_error(small_circle.initial_moments(), small_circle.target_moments(), small_circle.order)
    assert sol.terms["final_error"] < 1e-2 * e0


def test_resimulation_reproduces_prediction_samples(small_circle):
    sol = ocp.solve_ocp(small_circle, ensemble="samples", n_robots=8, seed=4)
    assert sol.robots is not None and sol.robots.n == 8
    traj = simulate_robots(sol.robots, sol.controls)
    m = sample_moments(traj[..., :2], small_circle.order)
    # Hermite-Simpson on tau = 0.1 (coarse, for speed): position error O(tau^4) globally.
    assert np.abs(m - sol.moments).max() < 2e-5 * np.abs(sol.moments).max()
    np.testing.assert_allclose(traj[:, :, :], sol.states, atol=1e-5)
    # Same seed, same robots and same controls.
    again = ocp.solve_ocp(small_circle, ensemble="samples", n_robots=8, seed=4)
    np.testing.assert_array_equal(again.robots.states, sol.robots.states)
    np.testing.assert_allclose(again.controls.u, sol.controls.u, atol=1e-10)


def test_warm_start_converges_in_few_iterations(small_circle, small_solution):
    warm = ocp.solve_ocp(small_circle, nodes=6, initial_guess=small_solution)
    assert warm.success
    assert warm.iterations <= 3 < small_solution.iterations
    assert warm.objective == pytest.approx(small_solution.objective, rel=1e-6)
    # From a bare ControlSignal on another grid: states re-simulated, no multipliers.
    coarse = small_solution.controls.resample(np.linspace(0.0, small_circle.T, 11))
    w2 = ocp.solve_ocp(small_circle, nodes=6, initial_guess=coarse)
    assert w2.success and w2.objective <= small_solution.objective * 1.5


def test_multistart_keeps_best_and_reports_spread(small_circle):
    sol = ocp.solve_ocp(small_circle, nodes=6, n_starts=3, seed=1)
    assert len(sol.starts) == 3
    ok = [s.objective for s in sol.starts if s.success]
    assert ok and sol.objective == pytest.approx(min(ok), rel=1e-9)
    spread = sol.objective_spread
    assert spread["n"] == 3 and spread["best"] <= spread["worst"]
    assert sol.solve_time == pytest.approx(sum(s.solve_time for s in sol.starts), rel=1e-9)


def test_continuation_over_order(small_circle):
    sol = ocp.solve_ocp_continuation(small_circle, [{"order": 2}, {"order": 3}], nodes=6)
    assert sol.order == 3 and sol.moments.shape == (small_circle.n_steps + 1, 9)
    assert [s.label.split(":")[0] for s in sol.starts] == ["stage-0", "stage-1"]
    assert sol.success


def test_max_iter_raises_with_status(small_circle):
    with pytest.raises(ocp.OCPSolveError) as exc:
        ocp.solve_ocp(small_circle, nodes=6, solver_options={"max_iter": 2})
    assert exc.value.status == "Maximum_Iterations_Exceeded"
    assert isinstance(exc.value, RuntimeError) and "Maximum_Iterations_Exceeded" in str(exc.value)
    sol = ocp.solve_ocp(small_circle, nodes=6, solver_options={"max_iter": 2}, allow_unconverged=True)
    assert not sol.success and sol.status == "Maximum_Iterations_Exceeded"
    # No start converged, so the two default retries (perturbed starts) were tried too.
    assert [s.label for s in sol.starts] == ["guess", "retry-1", "retry-2"]
    one = ocp.solve_ocp(small_circle, nodes=6, solver_options={"max_iter": 2}, retries=0, allow_unconverged=True)
    assert len(one.starts) == 1
    assert sol.controls.metadata["success"] is False


@pytest.mark.parametrize(
    "kwargs, exc",
    [
        ({"bounds": (-1.0, 2.0)}, ValueError),
        ({"bounds": (1.0, 0.0)}, ValueError),
        ({"bounds": "wide"}, TypeError),
        ({"order": 13}, ValueError),
        ({"order": 0}, ValueError),
        ({"order": 2.5}, TypeError),
        ({"ensemble": "particles"}, ValueError),
        ({"weights": {"final": -1.0}}, ValueError),
        ({"weights": {"finl": 1.0}}, ValueError),
        ({"weights": {"final": 0.0, "running": 0.0}}, ValueError),
        ({"weights": {"separation": 1.0}}, ValueError),  # quadrature robots do not collide
        ({"n_starts": 0}, ValueError),
        ({"initial_guess": [0.0, 1.0]}, TypeError),
        ({"ensemble": "samples", "n_robots": 0}, ValueError),
        ({"ensemble": "samples", "n_robots": 2.5}, TypeError),
    ],
)
def test_bad_requests(small_circle, kwargs, exc):
    with pytest.raises(exc):
        ocp.solve_ocp(small_circle, **kwargs)


def test_bad_task_and_horizon():
    with pytest.raises(ValueError, match="unknown task"):
        ocp.solve_ocp("no-such-task")
    with pytest.raises(TypeError):
        ocp.solve_ocp(42)
    with pytest.raises(ValueError):
        ocp.solve_ocp(tasks.get("circle-to-circle").with_(T=0.0))


def test_structured_hessian_matches_casadi(small_circle):
    """The hand-assembled Lagrangian Hessian equals CasADi's symbolic one, every term active."""
    import casadi as ca

    w = ocp.OCPWeights(final=1.0, running=0.5, effort=0.01, spread=0.02, separation=0.3, d_min=0.5)
    t = small_circle.with_(T=0.5)
    robots = t.swarm.sample(4, np.random.default_rng(0))
    states0, beta, wts, initial, _, _ = ocp._ensemble(t, "samples", 4, None, 0, robots)
    prob = ocp._build(t, 3, beta.size, initial, w, True)
    x = ca.SX.sym("x", prob.n_var)
    lam = ca.SX.sym("lam", prob.n_con)
    out = ca.Function("nlp", [prob.nlp["x"], prob.nlp["p"]], [prob.nlp["f"], prob.nlp["g"]])
    par = ca.SX.sym("p", prob.n_par)
    f, g = out(x, par)
    ref = ca.Function("h", [x, par, lam], [ca.hessian(0.7 * f + ca.dot(lam, g), x)[0]])
    rng = np.random.default_rng(2)
    for elapsed in (0, 2):  # the robots, weights and dead intervals are parameters of the same NLP
        p = prob.params(states0, beta, wts, elapsed)
        z = 0.4 * rng.standard_normal(prob.n_var)
        lg = rng.standard_normal(prob.n_con)
        H = prob.hess_lag(z, p, 0.7, lg).full()
        np.testing.assert_allclose(H, np.triu(ref(z, p, lg).full()), atol=1e-10)


def test_spread_reward_spreads(small_circle):
    base = ocp.solve_ocp(small_circle, nodes=6)
    spread = ocp.solve_ocp(small_circle, nodes=6, weights={"spread": 0.05}, initial_guess=base)
    assert spread.terms["spread"] > base.terms["spread"]


def test_separation_penalty_reduces_overlap(small_circle):
    t = small_circle
    kw = dict(ensemble="samples", n_robots=6, seed=0)
    # 6 robots, 9 moments: the final error alone has a manifold of minimizers; a real effort
    # weight makes the problem well posed.
    base = ocp.solve_ocp(t, weights={"d_min": 0.6, "effort": 1e-3}, **kw)
    sep = ocp.solve_ocp(t, weights={"separation": 1.0, "d_min": 0.6, "effort": 1e-3}, initial_guess=base, **kw)
    # The unpenalized solution's overlap, measured with the penalty's own definition.
    assert sep.terms["separation"] < base.terms["separation"]


def test_default_guess_heads_for_target():
    t = tasks.get("line-to-cluster")
    g = ocp.default_initial_guess(t, wiggle=0.0)
    assert isinstance(g, ControlSignal) and g.n_steps == t.n_steps
    traj = simulate_robots(t.swarm.sample(200, np.random.default_rng(0)), g)
    mean_end = traj[-1, :, :2].mean(axis=0)
    assert np.linalg.norm(mean_end - t.target.mean()) < 0.1 * np.linalg.norm(t.swarm.initial.mean() - t.target.mean())
    assert np.all(np.abs(g.u) <= t.u_max) and np.all(np.abs(g.v) <= t.v_max)


def test_controls_respect_bounds_and_metadata(small_circle):
    sol = ocp.solve_ocp(small_circle, nodes=6, bounds=(0.5, 0.3))
    u, v = sol.controls.max_abs()
    assert u <= 0.5 and v <= 0.3
    md = sol.controls.metadata
    assert md["task"] == small_circle.name and md["ensemble"] == "quadrature" and md["status"] == sol.status
    assert sol.n_variables == 2 * 20 + (1 + 2 * 6) * 20 and sol.n_constraints == (1 + 2 * 6) * 20 and sol.jac_nnz > 0


def test_reported_overlap_matches_penalty_definition(small_circle):
    """The post-hoc overlap (numpy) equals the in-graph penalty's value at the same point."""
    kw = dict(ensemble="samples", n_robots=6, seed=0)
    base = ocp.solve_ocp(small_circle, weights={"d_min": 0.6, "effort": 1e-3}, **kw)
    tiny = ocp.solve_ocp(
        small_circle, weights={"d_min": 0.6, "effort": 1e-3, "separation": 1e-12}, initial_guess=base, **kw
    )
    assert base.terms["separation"] > 0
    assert tiny.terms["separation"] == pytest.approx(base.terms["separation"], rel=1e-4)


def test_check_error_is_exact_resimulation(small_circle, small_solution):
    m = ensemble_moments(small_circle.swarm, small_solution.controls, small_circle.order, n_nodes=12)
    ref = rkhs_sq_error(m[-1], small_circle.target_moments(), small_circle.order)
    assert small_solution.check_error == pytest.approx(ref, rel=1e-12)
    assert small_solution.check_error == pytest.approx(small_solution.terms["final_error"], rel=1e-2, abs=1e-8)


# ---------------------------------------------------------------------------- interop
def test_swarm_iosystem_matches_exact_simulator():
    control = pytest.importorskip("control")
    from momentctl import interop
    from momentctl.simulate import simulate

    t = tasks.get("circle-to-circle")
    robots = t.swarm.sample(3, np.random.default_rng(0))
    sig = ControlSignal(np.linspace(0, 1, 11), np.linspace(-1, 2, 10), np.linspace(1, 0.5, 10))
    ref = simulate(robots.states, robots.beta, sig)
    dsys = interop.swarm_iosystem(robots, dt=0.1)
    assert dsys.ninputs == 2 and dsys.nstates == 9 and dsys.isdtime()
    resp = control.input_output_response(
        dsys, np.arange(11) * 0.1, np.vstack([np.r_[sig.u, 0], np.r_[sig.v, 0]]), robots.states.ravel()
    )
    np.testing.assert_allclose(resp.states.T.reshape(11, 3, 3), ref, atol=1e-12)
    csys = interop.swarm_iosystem(3, robots.beta)
    x0 = robots.states.ravel()
    dx = csys.updfcn(0.0, x0, np.array([0.7, 1.3]), {})
    np.testing.assert_allclose(dx.reshape(3, 3)[:, 0], robots.beta * 1.3 * np.cos(robots.states[:, 2]))
    np.testing.assert_allclose(dx.reshape(3, 3)[:, 2], robots.beta * 0.7)
    with pytest.raises(ValueError):
        interop.swarm_iosystem(2, [1.0, -1.0])


# The peer is run with a small iteration cap on purpose; its "iteration limit" warning is expected.
@pytest.mark.filterwarnings("ignore:unable to solve optimal control problem:UserWarning")
def test_python_control_peer_runs_and_is_scored_exactly():
    pytest.importorskip("control")
    from momentctl import interop

    t = tasks.get("circle-to-circle").with_(T=0.5, tau=0.1, order=2)
    robots = t.swarm.sample(2, np.random.default_rng(1))
    res = interop.solve_with_python_control(t, robots, maxiter=3)
    assert res.controls.n_steps == t.n_steps
    ours = ocp.solve_ocp(t, ensemble="samples", robots=robots)
    ours_obj = interop.sample_objective(robots, ours.controls, t.target_moments(), t.order)
    # Same objective definition: the IPOPT optimum scores what IPOPT predicted, up to transcription.
    assert ours_obj == pytest.approx(ours.objective, rel=1e-6, abs=1e-10)
    assert ours_obj <= res.objective + 1e-9


def test_continuation_tolerates_unconverged_intermediate_stage(small_circle):
    sol = ocp.solve_ocp_continuation(small_circle, [{"solver_options": {"max_iter": 2}}, {}], nodes=6)
    assert sol.success and not sol.starts[0].success and sol.starts[0].status == "Maximum_Iterations_Exceeded"
    with pytest.raises(ocp.OCPSolveError):
        ocp.solve_ocp_continuation(small_circle, [{}, {"order": 4, "solver_options": {"max_iter": 1}}], nodes=6)
