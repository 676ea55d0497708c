"""Classical ensemble steering (Becker & Bretl, IEEE T-RO 2012): turn-then-drive primitives.

A unicycle with an unknown wheel factor beta, commanded to turn by ``alpha`` (``v = 0``),
turns by ``beta alpha``; commanded to drive ``d`` straight (``u = 0``), it moves ``beta d``
along its heading. After ``K`` primitives -- drive ``d_0``, turn ``alpha``, drive ``d_1``,
turn ``alpha``, ... -- its displacement is exactly linear in the drive lengths::

    D(beta, theta0) = sum_k beta d_k [cos(theta0 + beta k alpha), sin(theta0 + beta k alpha)]
                    = A(beta, theta0) d.

Becker & Bretl steer the whole ensemble to a common displacement ``c`` (here the target's mean
minus the initial pattern's mean: every robot, whatever its beta, is translated by ``c``) by
fitting ``d`` by ridge least squares over beta (and heading) quadrature nodes::

    min_d  sum_j w_j |A_j d - c|^2 + lam |d|^2,

with ``lam`` the smallest ridge of a geometric ladder whose primitives fit in the horizon at
the input bounds. The signal is then placed on the task's grid: each turn over whole steps at
``|u| <= u_max``, each drive over whole steps at ``|v| <= v_max``, the rest of the horizon at
rest. The fit only aims at a translation (the textbook ensemble-control goal), so it cannot
reshape the pattern: it is the baseline that shows what the moment-based OCP adds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._validation import check_positive_int
from .controls import ControlSignal

__all__ = ["SteeringSolution", "ensemble_steering", "primitive_matrix"]


@dataclass(frozen=True)
class SteeringSolution:
    """Result of :func:`ensemble_steering`.

    Attributes
    ----------
    controls : ControlSignal
        On the task grid.
    drives : ndarray, shape (K,)
        Commanded drive lengths ``d_k`` (length units at beta = 1).
    turn_angle : float
        Commanded turn between drives (rad).
    goal : ndarray, shape (2,)
        The common displacement ``c`` aimed at.
    ridge : float
        The ridge weight used.
    residual : float
        RMS over the quadrature of ``|A d - c|``: the predicted spread of the final
        displacement around the goal (length units).
    steps_used : int
        Grid steps the primitives occupy (<= the task's).
    """

    controls: ControlSignal
    drives: np.ndarray
    turn_angle: float
    goal: np.ndarray
    ridge: float
    residual: float
    steps_used: int

    def displacement(self, beta: np.ndarray, theta0: np.ndarray | float = 0.0) -> np.ndarray:
        """Predicted displacement ``A(beta, theta0) d``, shape (..., 2)."""
        return primitive_matrix(beta, theta0, self.drives.size, self.turn_angle) @ self.drives


def primitive_matrix(beta, theta0, n_primitives: int, turn_angle: float) -> np.ndarray:
    """``A(beta, theta0)``, shape (..., 2, K): displacement per unit commanded drive of each primitive."""
    b = np.asarray(beta, float)[..., None]
    th = np.asarray(theta0, float)[..., None] + b * turn_angle * np.arange(n_primitives)
    return b[..., None, :] * np.stack([np.cos(th), np.sin(th)], axis=-2)


def _steps(amount: float, rate: float) -> int:
    return int(math.ceil(abs(amount) / rate - 1e-9)) if abs(amount) > 1e-12 else 0


def _place(task, drives: np.ndarray, turn_angle: float):
    """Primitives on the grid: (u, v, steps used)."""
    N, tau = task.n_steps, task.tau
    u, v = np.zeros(N), np.zeros(N)
    l = 0
    n_turn = _steps(turn_angle, task.u_max * tau)
    for k, d in enumerate(drives):
        if k > 0 and n_turn:
            if l + n_turn > N:
                return None
            u[l : l + n_turn] = turn_angle / (n_turn * tau)
            l += n_turn
        n_d = _steps(d, task.v_max * tau)
        if n_d:
            if l + n_d > N:
                return None
            v[l : l + n_d] = d / (n_d * tau)
            l += n_d
    return u, v, l


def ensemble_steering(
    task,
    *,
    n_primitives: int = 8,
    turn_angle: float = math.pi / 2,
    nodes: int = 32,
    heading_nodes: int = 8,
    ridge: float | None = None,
) -> SteeringSolution:
    """Fit turn-then-drive primitives that translate every robot by the target-minus-initial mean.

    Parameters
    ----------
    task : Task
    n_primitives : int, default 8
        Drives ``K`` (with ``K - 1`` turns between them); fewer when the turns alone would
        not fit in the horizon (``SteeringSolution.drives.size`` says how many).
    turn_angle : float, default pi/2
        Commanded turn between drives (rad, > 0).
    nodes : int, default 32
        Quadrature nodes over the task's beta law.
    heading_nodes : int, default 8
        Nodes over a random initial heading (ignored for a fixed one).
    ridge : float, optional
        Fixed ridge weight; default: the smallest of ``1e-8 * 2^j`` (relative to the normal
        matrix's trace) whose primitives fit in the horizon.

    Returns
    -------
    SteeringSolution

    Raises
    ------
    ValueError
        If no ridge makes the primitives fit in the horizon (horizon shorter than the turns).
    """
    K = check_positive_int(n_primitives, "n_primitives")
    if not (math.isfinite(turn_angle) and turn_angle > 0):
        raise ValueError(f"turn_angle must be a positive number of radians, got {turn_angle}")
    # Fewer primitives when the turns alone would not fit in the horizon (short tasks).
    n_turn = _steps(turn_angle, task.u_max * task.tau)
    if n_turn:
        K = max(1, min(K, (task.n_steps - 1) // n_turn))
    b, wb = task.swarm.beta.quadrature(check_positive_int(nodes, "nodes"))
    th, wth = task.swarm.heading.quadrature(check_positive_int(heading_nodes, "heading_nodes"))
    B, TH, W = np.repeat(b, th.size), np.tile(th, b.size), np.outer(wb, wth).ravel()
    A = primitive_matrix(B, TH, K, turn_angle).reshape(-1, 2, K)  # (q, 2, K)
    c = np.asarray(task.target.mean(), float) - np.asarray(task.swarm.initial.mean(), float)
    G = np.einsum("q,qik,qil->kl", W, A, A)
    r = np.einsum("q,qik,i->k", W, A, c)
    scale = float(np.trace(G)) / K
    ladder = [float(ridge)] if ridge is not None else [1e-8 * 2.0**j for j in range(80)]
    for lam in ladder:
        if lam < 0:
            raise ValueError(f"ridge must be >= 0, got {lam}")
        d = np.linalg.solve(G + lam * scale * np.eye(K), r)
        placed = _place(task, d, turn_angle)
        if placed is not None:
            break
    else:
        raise ValueError(
            f"the {K} primitives do not fit in task {task.name!r}'s horizon at any ridge "
            f"(turns alone need {(K - 1) * _steps(turn_angle, task.u_max * task.tau)} steps); use fewer primitives"
        )
    u, v, used = placed
    res = np.einsum("qik,k->qi", A, d) - c
    rms = float(np.sqrt(np.dot(W, np.sum(res**2, axis=1))))
    sig = ControlSignal(
        task.times,
        u,
        v,
        {
            "controller": "ensemble-steering",
            "task": task.name,
            "n_primitives": K,
            "turn_angle": turn_angle,
            "ridge": lam,
            "residual_rms": rms,
        },
    )
    return SteeringSolution(sig, d, float(turn_angle), c, float(lam), rms, int(used))
