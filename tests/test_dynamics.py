"""Moment ODE (eq. (5)) and its discretization (eq. (6)) verified against simulated swarms.

The reference is always the simulated robots themselves: their positions are advanced with
the exact unicycle step and their sample moments are computed directly.
"""

from __future__ import annotations

import numpy as np
import pytest

from momentctl.controls import ControlSignal
from momentctl.distributions import Uniform
from momentctl.dynamics import casadi_moment_rates, euler_moment_step, moment_rates
from momentctl.moments import sample_moments, weighted_moments
from momentctl.patterns import Circle, Disk, Segment
from momentctl.simulate import ensemble_positions, simulate, unicycle_step
from momentctl.swarm import Swarm


def _controls(n_steps: int, T: float, seed: int = 11) -> ControlSignal:
    """A non-trivial piecewise-constant sequence: turns both ways, forward and backward motion."""
    g = np.random.default_rng(seed)
    return ControlSignal(np.linspace(0.0, T, n_steps + 1), g.uniform(-3, 3, n_steps), g.uniform(-2, 2, n_steps))


@pytest.fixture
def swarm_states(rng):
    robots = Swarm(Disk((0.3, -0.4), 1.0), heading=Uniform(-np.pi, np.pi)).sample(400, rng)
    return robots.states, robots.beta


def _central_difference(states, beta, u, v, order, h):
    fwd = sample_moments(unicycle_step(states, beta, u, v, h)[..., :2], order)
    bwd = sample_moments(unicycle_step(states, beta, u, v, -h)[..., :2], order)
    return (fwd - bwd) / (2.0 * h)


@pytest.mark.parametrize("order", [1, 4, 7])
def test_moment_ode_matches_central_differences_along_controls(swarm_states, order):
    """F_k of eq. (5) equals d/dt of the sample moments of the simulated swarm, at every grid time."""
    states0, beta = swarm_states
    controls = _controls(25, 2.5)
    traj = simulate(states0, beta, controls)
    h = 1e-4
    for l in range(controls.n_steps):
        u, v = controls.u[l], controls.v[l]
        F = moment_rates(traj[l], beta, u, v, order)
        fd = _central_difference(traj[l], beta, u, v, order, h)
        scale = np.max(np.abs(fd))
        assert scale > 1e-3  # the swarm is really moving
        np.testing.assert_allclose(F, fd, rtol=0, atol=1e-6 * scale, err_msg=f"step {l}")


def test_moment_ode_detects_a_wrong_model(swarm_states):
    """The central-difference check is sharp enough to see a robot model without beta."""
    states0, beta = swarm_states
    F_wrong = moment_rates(states0, np.ones_like(beta), 1.0, 1.5, 4)
    fd = _central_difference(states0, beta, 1.0, 1.5, 4, 1e-4)
    assert np.max(np.abs(F_wrong - fd)) > 1e-3 * np.max(np.abs(fd))


def test_moment_ode_paper_formula_by_hand(rng):
    """Eq. (5) written out per case (k2 = 0, k1 = 0, mixed) for a few robots."""
    s = rng.normal(size=(5, 3))
    b = rng.uniform(0.8, 1.2, 5)
    v = 1.7
    F = moment_rates(s, b, 0.3, v, 3)
    x, y, th = s.T
    k = [(1, 0), (0, 1), (2, 0), (1, 1), (0, 2), (3, 0), (2, 1), (1, 2), (0, 3)]
    for i, (k1, k2) in enumerate(k):
        if k2 == 0:
            ref = k1 * v * np.mean(b * x ** (k1 - 1) * np.cos(th))
        elif k1 == 0:
            ref = k2 * v * np.mean(b * y ** (k2 - 1) * np.sin(th))
        else:
            ref = v * np.mean(b * x ** (k1 - 1) * y ** (k2 - 1) * (k1 * y * np.cos(th) + k2 * x * np.sin(th)))
        assert F[i] == pytest.approx(ref, rel=1e-12, abs=1e-14)


def test_moment_ode_batched(rng):
    s = rng.normal(size=(3, 20, 3))
    b = rng.uniform(0.8, 1.2, (3, 20))
    v = np.array([0.5, -1.0, 2.0])
    F = moment_rates(s, b, np.zeros(3), v, 5)
    assert F.shape == (3, 20)
    for i in range(3):
        np.testing.assert_allclose(F[i], moment_rates(s[i], b[i], 0.0, v[i], 5), rtol=1e-13)


@pytest.mark.parametrize("weighted", [False, True])
def test_moment_ode_casadi_matches_numpy(rng, weighted):
    """The casadi.Function the OCP uses equals the numpy rates to 1e-10."""
    n, order = 17, 6
    f = casadi_moment_rates(n, order, weighted=weighted)
    for _ in range(3):
        s = rng.normal(size=(n, 3)) * [1.5, 1.5, 3.0]
        b = rng.uniform(0.8, 1.2, n)
        u, v = rng.uniform(-3, 3), rng.uniform(-2, 2)
        if weighted:
            w = rng.random(n)
            w /= w.sum()
            got = np.asarray(f(s, b, u, v, w)).ravel()
            ref = moment_rates(s, b, u, v, order, weights=w)
        else:
            got = np.asarray(f(s, b, u, v)).ravel()
            ref = moment_rates(s, b, u, v, order)
        np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10)


def test_moment_ode_casadi_derivatives_match_finite_differences(rng):
    """The OCP relies on CasADi's derivative of F with respect to the states."""
    import casadi as ca

    n, order = 6, 4
    f = casadi_moment_rates(n, order)
    S = ca.SX.sym("S", n, 3)
    J = ca.Function("J", [S], [ca.jacobian(f(S, ca.DM.ones(n, 1), 0.0, 1.3), ca.vec(S))])
    s = rng.normal(size=(n, 3))
    jac = np.asarray(J(s))
    h = 1e-6
    for j in range(3 * n):
        e = np.zeros(3 * n)
        e[j] = h
        ds = e.reshape(3, n).T  # casadi's vec is column-major
        fd = (moment_rates(s + ds, np.ones(n), 0.0, 1.3, order) - moment_rates(s - ds, np.ones(n), 0.0, 1.3, order)) / (
            2 * h
        )
        np.testing.assert_allclose(jac[:, j], fd, rtol=1e-5, atol=1e-7)


def _euler_error(tau: float, states0, beta, order: int) -> float:
    """Largest deviation of eq. (6) (Euler along the simulated states) from the direct sample moments,
    relative to the largest moment along the trajectory."""
    T, coarse = 2.0, 4
    g = np.random.default_rng(5)
    u_c, v_c = g.uniform(-3, 3, coarse), g.uniform(-2, 2, coarse)
    n = int(round(T / tau))
    rep = n // coarse
    controls = ControlSignal(np.linspace(0.0, T, n + 1), np.repeat(u_c, rep), np.repeat(v_c, rep))
    traj = simulate(states0, beta, controls)
    direct = sample_moments(traj[..., :2], order)
    m = direct[0]
    err = 0.0
    for l in range(n):
        m = euler_moment_step(m, traj[l], beta, controls.u[l], controls.v[l], tau, order)
        err = max(err, float(np.max(np.abs(m - direct[l + 1]))))
    return err / float(np.max(np.abs(direct)))


def test_moment_ode_euler_discretization_is_first_order(swarm_states):
    """Eq. (6) tracks the directly computed sample moments with O(tau) error: halving tau halves it."""
    states0, beta = swarm_states
    taus = [0.05, 0.025, 0.0125, 0.00625]
    errs = [_euler_error(t, states0, beta, 4) for t in taus]
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert errs[0] < 0.1  # tracks at the paper's tau (under 10 % of the moments' size at |u| <= 3, |v| <= 2)
    np.testing.assert_allclose(ratios, 2.0, rtol=0.1, err_msg=f"errors {errs}")


def test_moment_ode_infinite_swarm_weighted_rates(rng):
    """With monotone coupling the quadrature robots carry the real positions: the weighted rates are
    the time derivative of the infinite swarm's moments."""
    sw = Swarm(Segment((-2.0, 1.0), (-1.0, 1.0)), coupling="monotone")
    controls = _controls(10, 1.0, seed=3)
    pos, ens = ensemble_positions(sw, controls, n_nodes=24)
    traj = simulate(ens.states0, ens.beta, controls)
    h = 1e-4
    for l in (0, 4, 9):
        u, v = controls.u[l], controls.v[l]
        fwd = weighted_moments(unicycle_step(traj[l], ens.beta, u, v, h)[:, :2], ens.weights, 5)
        bwd = weighted_moments(unicycle_step(traj[l], ens.beta, u, v, -h)[:, :2], ens.weights, 5)
        F = moment_rates(traj[l], ens.beta, u, v, 5, weights=ens.weights)
        np.testing.assert_allclose(F, (fwd - bwd) / (2 * h), atol=1e-6 * np.max(np.abs(F)))


def test_moment_ode_zero_linear_input_freezes_moments(rng):
    robots = Swarm(Circle((0.0, 0.0), 1.0)).sample(50, rng)
    np.testing.assert_array_equal(moment_rates(robots.states, robots.beta, 2.5, 0.0, 4), 0.0)
