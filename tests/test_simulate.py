"""Exact unicycle step vs solve_ivp; the infinite swarm (ensemble_moments) vs 10^6-robot Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import assert_within_se, mc_moments
from scipy.integrate import solve_ivp

from momentctl import tasks
from momentctl.controls import ControlSignal
from momentctl.distributions import Discrete, TruncatedNormal, Uniform
from momentctl.moments import multi_indices, rkhs_sq_error, rkhs_weights, sample_moments
from momentctl.patterns import Circle, Disk, Segment
from momentctl.simulate import ensemble_moments, simulate, simulate_robots, unicycle_step
from momentctl.swarm import Swarm

N_MC = 1_000_000


# ----------------------------------------------------------------------------- exact step
def _ivp_step(states, beta, u, v, dt):
    """Reference: integrate eq. (1) for all robots at once with a high-order adaptive solver."""
    n = states.shape[0]

    def rhs(_, z):
        x, y, th = z.reshape(3, n)
        return np.concatenate([beta * v * np.cos(th), beta * v * np.sin(th), beta * u * np.ones(n)])

    sol = solve_ivp(rhs, (0.0, dt), states.T.ravel(), method="DOP853", rtol=1e-10, atol=1e-12)
    assert sol.success, sol.message
    return sol.y[:, -1].reshape(3, n).T


@pytest.mark.parametrize("u", [0.0, 1e-9, -1e-9, 0.7, -3.0, 25.0])
@pytest.mark.parametrize("v", [1.3, -2.0])
def test_exact_step_matches_solve_ivp(u, v, rng):
    states = np.column_stack([rng.normal(size=(20, 2)), rng.uniform(-np.pi, np.pi, 20)])
    beta = rng.uniform(0.8, 1.2, 20)
    for dt in (0.05, 0.7):
        np.testing.assert_allclose(
            unicycle_step(states, beta, u, v, dt), _ivp_step(states, beta, u, v, dt), rtol=0, atol=1e-9
        )


@pytest.mark.parametrize("seed", range(5))
def test_exact_step_random_states_and_betas(seed):
    g = np.random.default_rng(seed)
    states = np.column_stack([g.uniform(-5, 5, (30, 2)), g.uniform(-10, 10, 30)])
    beta = g.uniform(0.1, 3.0, 30)
    u, v, dt = g.uniform(-3, 3), g.uniform(-2, 2), g.uniform(0.01, 1.0)
    np.testing.assert_allclose(
        unicycle_step(states, beta, u, v, dt), _ivp_step(states, beta, u, v, dt), rtol=0, atol=1e-9
    )


def test_exact_step_is_continuous_as_u_vanishes(rng):
    states = np.column_stack([rng.normal(size=(10, 2)), rng.uniform(-np.pi, np.pi, 10)])
    beta = rng.uniform(0.8, 1.2, 10)
    straight = unicycle_step(states, beta, 0.0, 1.5, 0.5)
    # u = 0: a straight line along the heading
    np.testing.assert_allclose(straight[:, 0], states[:, 0] + beta * 1.5 * 0.5 * np.cos(states[:, 2]), atol=1e-15)
    np.testing.assert_allclose(straight[:, 2], states[:, 2])
    for u in (1e-6, 1e-9, 1e-12, 1e-300, 5e-324):
        near = unicycle_step(states, beta, u, 1.5, 0.5)
        assert np.all(np.isfinite(near))
        assert np.max(np.abs(near - straight)) <= 2.0 * u + 1e-15


def test_exact_step_batched_inputs(rng):
    """Batches of swarms with per-batch inputs of shape (B, 1)."""
    states = rng.normal(size=(4, 6, 3))
    beta = rng.uniform(0.8, 1.2, (4, 6))
    u = rng.uniform(-3, 3, (4, 1))
    v = rng.uniform(-2, 2, (4, 1))
    out = unicycle_step(states, beta, u, v, 0.05)
    for b in range(4):
        np.testing.assert_allclose(out[b], unicycle_step(states[b], beta[b], u[b, 0], v[b, 0], 0.05), atol=1e-15)


def test_step_composition_under_constant_input(rng):
    """Exactness: two half steps equal one full step for constant (u, v)."""
    states = rng.normal(size=(15, 3))
    beta = rng.uniform(0.8, 1.2, 15)
    one = unicycle_step(states, beta, 2.0, -1.0, 0.4)
    two = unicycle_step(unicycle_step(states, beta, 2.0, -1.0, 0.2), beta, 2.0, -1.0, 0.2)
    np.testing.assert_allclose(one, two, atol=1e-13)


def test_simulate_shapes_and_consistency(rng):
    sw = Swarm(Disk((0.0, 0.0), 1.0))
    robots = sw.sample(25, rng)
    c = ControlSignal(np.linspace(0, 1, 6), rng.uniform(-3, 3, 5), rng.uniform(-2, 2, 5))
    traj = simulate_robots(robots, c)
    assert traj.shape == (6, 25, 3)
    np.testing.assert_array_equal(traj[0], robots.states)
    s = robots.states
    for l in range(5):
        s = unicycle_step(s, robots.beta, c.u[l], c.v[l], 0.2)
    np.testing.assert_allclose(traj[-1], s, atol=1e-14)
    batched = simulate(np.stack([robots.states, robots.states]), np.stack([robots.beta, robots.beta]), c)
    assert batched.shape == (6, 2, 25, 3)
    np.testing.assert_allclose(batched[:, 1], traj, atol=1e-15)


# ----------------------------------------------------------------------------- infinite swarm vs Monte Carlo
def _nontrivial_controls(T: float = 10.0, n: int = 10) -> ControlSignal:
    """Turns both ways, forward and backward, within the tasks' bounds |u| <= 3, |v| <= 2.

    A coarse grid keeps the 10^6-robot reference cheap; the step is exact, so the grid does not
    affect accuracy."""
    u = np.array([1.0, -2.0, 0.5, 3.0, -1.0, 0.0, 2.0, -3.0, 1.5, -0.5])[:n]
    v = np.array([1.5, -1.0, 2.0, 0.5, -2.0, 1.0, 1.8, -0.7, 1.2, 0.3])[:n]
    return ControlSignal(np.linspace(0.0, T, n + 1), u, v)


def _monte_carlo_check(swarm: Swarm, controls: ControlSignal, order: int, rng, check_steps, what: str, **kw):
    robots = swarm.sample(N_MC, rng)
    em = ensemble_moments(swarm, controls, order, **kw)
    assert em.shape == (controls.n_steps + 1, order * (order + 3) // 2)
    s = robots.states
    for l in range(controls.n_steps + 1):
        if l in check_steps:
            mc, se = mc_moments(s[:, :2], order)
            assert_within_se(em[l], mc, se, what=f"{what}, step {l}")
        if l < controls.n_steps:
            s = unicycle_step(s, robots.beta, controls.u[l], controls.v[l], controls.dt[l])


@pytest.mark.parametrize("name", tasks.names()[:4])
def test_ensemble_moments_match_monte_carlo_on_tasks(name, rng):
    """The infinite swarm of every paper task vs 10^6 simulated robots, within 5 standard errors."""
    task = tasks.get(name)
    _monte_carlo_check(task.swarm, _nontrivial_controls(), task.order, rng, {5, 10}, name)


def test_ensemble_moments_monotone_coupling_matches_monte_carlo(rng):
    sw = Swarm(Segment((-2.0, 1.0), (-1.0, 1.0)), beta=TruncatedNormal(1.0, 0.1, 0.8, 1.2), coupling="monotone")
    _monte_carlo_check(sw, _nontrivial_controls(), 6, rng, {0, 10}, "monotone segment")


def test_ensemble_moments_monotone_circle_matches_monte_carlo(rng):
    sw = Swarm(Circle((-1.0, 1.0), 1.0), coupling="monotone")
    _monte_carlo_check(sw, _nontrivial_controls(), 4, rng, {10}, "monotone circle")


def test_ensemble_moments_random_heading_matches_monte_carlo(rng):
    sw = Swarm(Disk((0.0, -2.0), 1.0), heading=Uniform(-np.pi, np.pi))
    _monte_carlo_check(sw, _nontrivial_controls(), 6, rng, {3, 10}, "random heading")


def test_ensemble_moments_discrete_beta_matches_monte_carlo(rng):
    sw = Swarm(
        Circle((0.0, 0.0), 0.5),
        beta=Discrete((0.8, 1.0, 1.25), (0.2, 0.5, 0.3)),
        heading=TruncatedNormal(0.0, 0.5, -1.0, 1.0),
    )
    _monte_carlo_check(sw, _nontrivial_controls(), 4, rng, {10}, "discrete beta", n_heading_nodes=24)


def test_ensemble_monte_carlo_check_has_power(rng):
    """The same comparison rejects a swarm with a slightly different beta law (so it can fail)."""
    task = tasks.get("circle-to-circle")
    wrong = Swarm(task.swarm.initial, beta=Uniform(0.8, 1.22))
    with pytest.raises(AssertionError, match="standard errors"):
        robots = task.swarm.sample(N_MC, rng)
        c = _nontrivial_controls()
        s = robots.states
        for l in range(c.n_steps):
            s = unicycle_step(s, robots.beta, c.u[l], c.v[l], c.dt[l])
        mc, se = mc_moments(s[:, :2], task.order)
        assert_within_se(ensemble_moments(wrong, c, task.order)[-1], mc, se)


def _task_controls(task, seed=0) -> ControlSignal:
    """A random control on the task's own 200-step grid, at the bounds' scale."""
    g = np.random.default_rng(seed)
    n = task.n_steps
    return ControlSignal(task.times, g.uniform(-task.u_max, task.u_max, n), g.uniform(-task.v_max, task.v_max, n))


def _sweeping_controls(task) -> ControlSignal:
    """Smooth turning both ways at the bounds on the task's grid: headings spread over beta by up to
    ~2.4 rad, so the displacement oscillates in beta and few nodes are visibly inexact."""
    t = task.times
    mid = 0.5 * (t[1:] + t[:-1])
    return ControlSignal(t, task.u_max * np.sin(0.5 * mid), task.v_max * np.cos(0.9 * mid))


@pytest.mark.parametrize("name", tasks.names()[:4])
def test_ensemble_moments_converge_exponentially_in_nodes(name):
    """Error vs a 64-node rule drops by orders of magnitude from 4 to 8 to 12 nodes."""
    task = tasks.get(name)
    c = _sweeping_controls(task)
    ref = ensemble_moments(task.swarm, c, task.order, n_nodes=64)
    scale = np.max(np.abs(ref))
    err = {
        q: np.max(np.abs(ensemble_moments(task.swarm, c, task.order, n_nodes=q) - ref)) / scale for q in (4, 8, 12, 24)
    }
    assert err[4] > 1e-2, err  # 4 nodes are visibly inexact (the check means something)
    assert err[8] < err[4] / 30, err
    assert err[12] < err[8] / 300, err
    assert err[12] < 1e-5 * err[4], err
    assert err[24] < 1e-12, err


def test_ensemble_moments_converge_in_heading_nodes():
    sw = Swarm(Disk((0.0, 0.0), 1.0), beta=Uniform(0.8, 1.2), heading=TruncatedNormal(0.3, 0.4, -0.5, 1.1))
    c = _nontrivial_controls()
    ref = ensemble_moments(sw, c, 4, n_heading_nodes=64)
    e = [np.max(np.abs(ensemble_moments(sw, c, 4, n_heading_nodes=q) - ref)) for q in (4, 8, 16)]
    assert e[1] < 1e-2 * e[0] and e[2] < 1e-10, e


def test_ensemble_moments_start_at_initial_pattern_and_stay_without_input():
    for task in tasks.all_tasks()[:4]:
        em = ensemble_moments(task.swarm, ControlSignal.zeros(1.0, 0.1), task.order)
        for row in em:
            np.testing.assert_allclose(row, task.initial_moments(), rtol=1e-12, atol=1e-13)


def test_ensemble_moments_are_deterministic():
    task = tasks.get("line-to-cluster")
    c = _task_controls(task, seed=4)
    np.testing.assert_array_equal(ensemble_moments(task.swarm, c, 6), ensemble_moments(task.swarm, c, 6))


def test_sample_moments_converge_to_ensemble_moments_as_n_grows(rng):
    """Monte Carlo: N robots' sample moments approach the infinite swarm's at the 1/N rate.

    E ||m_hat - m||_H^2 = (1/N) sum_k Var(x^k) / (k1! k2!), with the variances taken from the
    infinite swarm's own moments at twice the order (deterministic). The mean over replicas of
    N ||m_hat - m||_H^2 / (that sum) must be near 1 for every N."""
    task = tasks.get("circle-to-circle")
    order = task.order
    c = _nontrivial_controls()
    m = ensemble_moments(task.swarm, c, order)[-1]
    m2 = ensemble_moments(task.swarm, c, 2 * order)[-1]
    pos2 = {tuple(r): i for i, r in enumerate(multi_indices(2 * order))}
    var = np.array([m2[pos2[(2 * a, 2 * b)]] for a, b in multi_indices(order)]) - m**2
    expected = np.sum(rkhs_weights(order) * var)
    prev = np.inf
    for n, reps in ((100, 50), (1_000, 50), (10_000, 20), (100_000, 5)):
        robots = task.swarm.sample(n * reps, rng)
        s = simulate_robots(robots, c)[-1, :, :2].reshape(reps, n, 2)
        err = rkhs_sq_error(sample_moments(s, order), m, order)
        ratio = n * err.mean() / expected
        lo, hi = (0.5, 2.0) if reps >= 20 else (0.2, 3.0)
        assert lo < ratio < hi, (n, ratio)
        assert err.mean() < prev
        prev = err.mean()


def test_simulate_equals_step_by_step_unicycle_steps():
    # simulate() is written as cumulative sums over time; it must equal chaining the exact step.
    import momentctl as mc
    from momentctl.simulate import simulate, unicycle_step

    rng = np.random.default_rng(11)
    t = np.linspace(0.0, 4.0, 81)
    c = mc.ControlSignal(t, rng.uniform(-3, 3, 80), rng.uniform(-2, 2, 80))
    s0 = rng.normal(size=(3, 7, 3))
    b = rng.uniform(0.8, 1.2, size=(3, 7))
    ref = [s0]
    for u, v, h in zip(c.u, c.v, c.dt):
        ref.append(unicycle_step(ref[-1], b, u, v, h))
    np.testing.assert_array_equal(simulate(s0, b, c), np.stack(ref))
