"""Interoperability with python-control: the swarm as an I/O system, and a peer OCP solve.

:func:`swarm_iosystem` exposes ``n`` unicycles of eq. (1) sharing the broadcast input
``(u, v)`` as a ``control.NonlinearIOSystem`` with states ``[x_1, y_1, theta_1, x_2, ...]``
(robot-major) and outputs equal to the states, continuous-time or, with ``dt``, discrete-time
with the exact zero-order-hold step of :func:`momentctl.simulate.unicycle_step` (so its inputs
are exactly a :class:`~momentctl.controls.ControlSignal`).

:func:`solve_with_python_control` solves the sample-moment OCP of :mod:`momentctl.ocp`
(final-time RKHS error + effort, input bounds) with
``control.optimal.solve_optimal_trajectory`` (single shooting on the discrete-time system,
SciPy SLSQP, finite-difference-free but dense gradients from SciPy's own differencing), as the
peer the benchmark compares CasADi + IPOPT against. python-control is imported lazily.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._validation import check_finite_array, check_order, check_positive, check_positive_int
from .controls import ControlSignal
from .moments import rkhs_weights, sample_moments
from .simulate import simulate, unicycle_step
from .swarm import Robots

__all__ = ["swarm_iosystem", "PeerResult", "solve_with_python_control", "sample_objective"]


def _robots_and_beta(robots, beta) -> tuple[int, np.ndarray]:
    if isinstance(robots, Robots):
        if beta is not None:
            raise TypeError("pass beta only with a robot count; a Robots set carries its own beta")
        return robots.n, np.asarray(robots.beta, float)
    n = check_positive_int(robots, "robots")
    b = np.ones(n) if beta is None else check_finite_array(beta, "beta", ndim=1)
    if b.shape != (n,):
        raise ValueError(f"beta must have shape ({n},), got {b.shape}")
    if np.any(b <= 0):
        raise ValueError("beta must be positive")
    return n, b


def swarm_iosystem(robots: Robots | int, beta: Any = None, *, dt: float | None = None, name: str = "swarm"):
    """The swarm as a python-control ``NonlinearIOSystem``.

    Parameters
    ----------
    robots : Robots or int
        A robot set (its ``beta`` is used) or a number ``n`` of robots.
    beta : array_like, shape (n,), optional
        Wheel factors when ``robots`` is a count (default all 1).
    dt : float, optional
        Sampling time: a discrete-time system with the exact zero-order-hold step. Default: a
        continuous-time system.
    name : str, default "swarm"

    Returns
    -------
    control.NonlinearIOSystem
        Inputs ``["u", "v"]`` (angular, linear), states and outputs ``x_i, y_i, theta_i``
        (3n, robot-major).
    """
    import control

    n, b = _robots_and_beta(robots, beta)
    labels = [f"{c}_{i}" for i in range(n) for c in ("x", "y", "theta")]

    if dt is None:

        def updfcn(t, x, u, params):
            s = np.reshape(x, (n, 3))
            out = np.empty_like(s)
            out[:, 0] = b * u[1] * np.cos(s[:, 2])
            out[:, 1] = b * u[1] * np.sin(s[:, 2])
            out[:, 2] = b * u[0]
            return out.ravel()

        return control.NonlinearIOSystem(updfcn, None, inputs=["u", "v"], states=labels, outputs=labels, name=name)

    h = check_positive(dt, "dt")

    def step(t, x, u, params):
        return unicycle_step(np.reshape(x, (n, 3)), b, u[0], u[1], h).ravel()

    return control.NonlinearIOSystem(step, None, inputs=["u", "v"], states=labels, outputs=labels, dt=h, name=name)


def sample_objective(
    robots: Robots, controls: ControlSignal, target_moments, order: int, final: float = 1.0, effort: float = 1e-4
) -> float:
    """``final * ||m_hat(T) - m_F||_H^2 + effort * int (u^2 + v^2) dt`` by exact simulation.

    The common yardstick for solutions of different solvers (each solver's own objective
    carries its own discretization error).
    """
    order = check_order(order)
    traj = simulate(robots.states, robots.beta, controls)
    e = sample_moments(traj[-1, :, :2], order) - np.asarray(target_moments, float)
    return float(final * np.sum(rkhs_weights(order) * e * e) + effort * controls.effort())


@dataclass(frozen=True)
class PeerResult:
    """Outcome of :func:`solve_with_python_control`.

    Attributes
    ----------
    controls : ControlSignal
    objective : float
        :func:`sample_objective` of the controls.
    success : bool
        The optimizer's own flag (False when it stopped at ``maxiter``).
    message : str
    wall_time : float
        Seconds in ``solve_optimal_trajectory``.
    n_iterations : int or None
    """

    controls: ControlSignal
    objective: float
    success: bool
    message: str
    wall_time: float
    n_iterations: int | None


def solve_with_python_control(
    task,
    robots: Robots,
    *,
    order: int | None = None,
    final: float = 1.0,
    effort: float = 1e-4,
    initial_guess: ControlSignal | None = None,
    maxiter: int = 100,
) -> PeerResult:
    """Solve the sample-moment OCP with ``control.optimal.solve_optimal_trajectory``.

    Discrete-time single shooting on :func:`swarm_iosystem` (``dt = task.tau``, exact steps),
    so the decision variables are exactly the piecewise-constant ``(u, v)`` of
    :func:`momentctl.ocp.solve_ocp`; cost ``effort * tau * (u^2 + v^2)`` per step and the
    terminal ``final * ||m_hat(T) - m_F||_H^2``; bounds ``|u| <= u_max``, ``|v| <= v_max``.

    Parameters
    ----------
    task : Task
    robots : Robots
        The robots whose sample moments are steered (keep it small: cost grows fast).
    order : int, optional
        Default the task's.
    final, effort : float
        Objective weights (as :class:`momentctl.ocp.OCPWeights`).
    initial_guess : ControlSignal, optional
        Default :func:`momentctl.ocp.default_initial_guess`.
    maxiter : int, default 100
        SLSQP iteration cap (python-control is slow; the benchmark keeps it bounded).

    Returns
    -------
    PeerResult
    """
    import control.optimal as opt
    from scipy.optimize import LinearConstraint

    from .ocp import default_initial_guess

    order = task.order if order is None else check_order(order)
    maxiter = check_positive_int(maxiter, "maxiter")
    N, tau = task.n_steps, float(task.tau)
    sys = swarm_iosystem(robots, dt=tau)
    w = rkhs_weights(order)
    mF = task.target_moments(order)
    n = robots.n

    def integral_cost(x, u):
        return effort * tau * (u[0] ** 2 + u[1] ** 2)

    def terminal_cost(x, u):
        e = sample_moments(np.reshape(x, (n, 3))[:, :2], order) - mF
        return final * float(np.sum(w * e * e))

    guess = (initial_guess or default_initial_guess(task)).resample(task.times).clipped(task.u_max, task.v_max)
    # python-control's discrete-time inputs live on the N + 1 points; the last one is unused.
    u0 = np.vstack([np.r_[guess.u, 0.0], np.r_[guess.v, 0.0]])
    A = np.hstack([np.zeros((2, 3 * n)), np.eye(2)])
    cons = [(LinearConstraint, A, [-task.u_max, -task.v_max], [task.u_max, task.v_max])]
    t0 = time.perf_counter()
    res = opt.solve_optimal_trajectory(
        sys,
        np.arange(N + 1) * tau,
        robots.states.ravel(),
        integral_cost,
        cons,
        terminal_cost=terminal_cost,
        initial_guess=u0,
        print_summary=False,
        minimize_options={"maxiter": maxiter},
    )
    wall = time.perf_counter() - t0
    inputs = np.asarray(res.inputs)
    ctrl = ControlSignal(
        task.times,
        np.clip(inputs[0, :N], -task.u_max, task.u_max),
        np.clip(inputs[1, :N], -task.v_max, task.v_max),
        {"controller": "python-control-shooting-slsqp"},
    )
    nit = getattr(getattr(res, "problem", None), "_iter", None)
    raw = getattr(res, "nit", None)
    return PeerResult(
        ctrl,
        sample_objective(robots, ctrl, mF, order, final, effort),
        bool(res.success),
        str(res.message),
        wall,
        raw if raw is not None else nit,
    )
