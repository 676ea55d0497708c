"""Kinematic simulation of the swarm under broadcast controls, finite and infinite.

The unicycle of eq. (1) with constant ``(u, v)`` over a step of length ``h`` has the exact
solution (``w = beta u``)::

    theta(h) = theta + w h
    x(h)     = x + beta v h sinc(w h / 2) cos(theta + w h / 2)
    y(h)     = y + beta v h sinc(w h / 2) sin(theta + w h / 2)

with ``sinc(z) = sin(z) / z``; this form has no 1/u singularity, so it is exact and stable for
u -> 0. Everything is vectorized: robots (and batches of swarms) are array rows.
"""

from __future__ import annotations

import math

import numpy as np

from ._validation import check_finite_array, check_order, check_positive_int
from .controls import ControlSignal
from .moments import sample_moments
from .swarm import Robots, Swarm

__all__ = [
    "CHUNK_ROBOTS",
    "unicycle_step",
    "simulate",
    "simulate_final_moments",
    "simulate_robots",
    "ensemble_moments",
    "ensemble_positions",
]


def unicycle_step(states: np.ndarray, beta: np.ndarray, u, v, dt) -> np.ndarray:
    """Advance states exactly over one step of constant broadcast input.

    Parameters
    ----------
    states : ndarray, shape (..., n, 3)
        ``[x, y, theta]``.
    beta : ndarray, shape (..., n)
    u, v : float or ndarray broadcastable to (..., n)
        Angular and linear input; per-batch inputs have shape (..., 1).
    dt : float
        Step length.

    Returns
    -------
    ndarray, shape (..., n, 3)
    """
    for name, val in (("u", u), ("v", v), ("dt", dt)):
        # A NaN input would silently turn every state into NaN. Scalars (the common case, called
        # once per step) take the fast math.isfinite path.
        if not (math.isfinite(val) if isinstance(val, (float, int)) else np.all(np.isfinite(val))):
            raise ValueError(f"{name} must be finite (found NaN or inf)")
    theta = states[..., 2]
    w_h = beta * u * dt
    half = theta + 0.5 * w_h
    # np.sinc(x) = sin(pi x) / (pi x)
    dist = beta * v * dt * np.sinc(w_h / (2.0 * np.pi))
    out = np.empty(np.broadcast_shapes(states.shape, np.shape(dist) + (3,)))
    out[..., 0] = states[..., 0] + dist * np.cos(half)
    out[..., 1] = states[..., 1] + dist * np.sin(half)
    out[..., 2] = theta + w_h
    return out


def _check_controls(controls) -> ControlSignal:
    if not isinstance(controls, ControlSignal):
        raise TypeError(f"controls must be a ControlSignal, got {type(controls).__name__}")
    return controls


#: Robots per chunk of :func:`simulate` with ``keep="final"``: a chunk's state and the step's
#: temporaries take about 30 MB whatever the swarm size.
CHUNK_ROBOTS = 262_144


def _chunk_size(chunk: int | None) -> int:
    return CHUNK_ROBOTS if chunk is None else check_positive_int(chunk, "chunk")


def _final(s: np.ndarray, b: np.ndarray, controls: ControlSignal) -> np.ndarray:
    """Final states of one block of robots, stepping in time: O(block) memory.

    The same additions in the same order as :func:`_flow`'s cumulative sums, so the same numbers
    bit for bit; and faster than the cumulative sums on small blocks (measured 2.3-2.7 s against
    3.3-6.2 s for 10^5 robots over 200 steps on a shared machine).
    """
    cur = s
    for l in range(controls.n_steps):
        cur = unicycle_step(cur, b, controls.u[l], controls.v[l], controls.dt[l])
    return cur


def _flow(s: np.ndarray, b: np.ndarray, controls: ControlSignal) -> np.ndarray:
    """The whole trajectory of one block of robots, shape (N + 1,) + s.shape."""
    # The exact step is an increment that depends only on the heading at the step's start, so
    # the whole trajectory is three cumulative sums over time. The initial state is the first
    # summand, so the additions happen in the same order as step-by-step unicycle_step calls.
    shape = (-1,) + (1,) * b.ndim
    u = controls.u.reshape(shape)
    v = controls.v.reshape(shape)
    h = controls.dt.reshape(shape)
    w_h = b * u * h  # (N, ..., n) heading increments
    out = np.empty((controls.n_steps + 1,) + s.shape)
    out[0] = s
    out[1:, ..., 2] = w_h
    np.cumsum(out[..., 2], axis=0, out=out[..., 2])
    half = out[:-1, ..., 2] + 0.5 * w_h
    dist = b * v * h * np.sinc(w_h / (2.0 * np.pi))
    out[1:, ..., 0] = dist * np.cos(half)
    out[1:, ..., 1] = dist * np.sin(half)
    np.cumsum(out[..., 0], axis=0, out=out[..., 0])
    np.cumsum(out[..., 1], axis=0, out=out[..., 1])
    return out


def simulate(
    states0: np.ndarray, beta: np.ndarray, controls: ControlSignal, keep: str = "all", chunk: int | None = None
) -> np.ndarray:
    """Open-loop trajectory (or final states) of robots under a broadcast :class:`ControlSignal`.

    Parameters
    ----------
    states0 : ndarray, shape (..., n, 3)
    beta : ndarray, shape (..., n)
    controls : ControlSignal
        N intervals.
    keep : {"all", "final"}, default "all"
        ``"all"``: states at every grid time; ``"final"``: the states at ``T`` only, stepped in
        time over chunks of robots so memory stays ``O(n)`` instead of ``O(N n)`` (the same
        numbers bit for bit: the same additions in the same order).
    chunk : int, optional
        Robots per chunk for ``keep="final"`` (default :data:`CHUNK_ROBOTS`).

    Returns
    -------
    ndarray, shape (N + 1, ..., n, 3) (``keep="all"``) or (..., n, 3) (``keep="final"``)
        States at every grid time, the initial ones first, or the final states.
    """
    controls = _check_controls(controls)
    s = check_finite_array(states0, "states0", shape_tail=(3,))
    b = check_finite_array(beta, "beta")
    if b.shape != s.shape[:-1]:
        raise ValueError(f"beta must have shape {s.shape[:-1]} to match states0 {s.shape}, got {b.shape}")
    if np.any(b <= 0):
        raise ValueError("beta must be positive")
    if keep == "all":
        return _flow(s, b, controls)
    if keep != "final":
        raise ValueError(f"keep must be 'all' or 'final', got {keep!r}")
    chunk = _chunk_size(chunk)
    out = np.empty(s.shape)
    n = s.shape[-2]
    for a in range(0, n, chunk):
        out[..., a : a + chunk, :] = _final(s[..., a : a + chunk, :], b[..., a : a + chunk], controls)
    return out


def simulate_robots(robots: Robots, controls: ControlSignal, keep: str = "all", chunk: int | None = None) -> np.ndarray:
    """:func:`simulate` for a :class:`Robots` set; shape (N + 1, n, 3), or (n, 3) with ``keep="final"``."""
    return simulate(robots.states, robots.beta, controls, keep=keep, chunk=chunk)


def ensemble_positions(
    swarm: Swarm, controls: ControlSignal, n_nodes: int = 16, n_heading_nodes: int = 16, n_cross_nodes: int = 4
):
    """Virtual-robot positions of the infinite swarm's quadrature ensemble.

    With independent coupling the virtual robots start at the origin: these are the
    displacements ``D_t(beta, theta_0)``, turned into the swarm's moments by
    ``ensemble.moments`` (convolution with the initial pattern); with functional (or monotone)
    coupling they are the robots' actual layout positions.

    Returns
    -------
    positions : ndarray, shape (N + 1, q, 2)
    ensemble : QuadratureEnsemble
    """
    ens = swarm.quadrature(n_nodes, n_heading_nodes, n_cross_nodes)
    traj = simulate(ens.states0, ens.beta, _check_controls(controls))
    return traj[..., :2], ens


def ensemble_moments(
    swarm: Swarm,
    controls: ControlSignal,
    order: int,
    n_nodes: int = 16,
    n_heading_nodes: int = 16,
    n_cross_nodes: int | None = None,
) -> np.ndarray:
    """Moment trajectory of the infinite swarm (beta over its whole support), deterministic.

    Independent coupling: ``X_t = X_0 + D_t(beta, theta_0)`` with ``D_t`` independent of
    ``X_0``, so ``m(t)`` is the binomial convolution of the initial pattern's exact moments
    with the moments of ``D_t``, integrated by Gauss--Legendre over beta (and over the heading
    when it is random). Functional coupling integrates over the layout coordinates (s, w): the
    virtual robots start at their layout positions (see :meth:`Swarm.quadrature`).
    The error decays exponentially in ``n_nodes`` (D is analytic in beta).

    Parameters
    ----------
    swarm : Swarm
    controls : ControlSignal
    order : int
    n_nodes, n_heading_nodes : int
        Quadrature sizes (see :meth:`Swarm.quadrature`).
    n_cross_nodes : int, optional
        Nodes over a functional area layout's hidden coordinate; default ``order // 2 + 1``
        (exact: positions are affine in it and the displacement does not depend on it).

    Returns
    -------
    ndarray, shape (N + 1, K)
    """
    order = check_order(order)
    check_positive_int(n_nodes, "n_nodes")
    n_cross_nodes = order // 2 + 1 if n_cross_nodes is None else check_positive_int(n_cross_nodes, "n_cross_nodes")
    pos, ens = ensemble_positions(swarm, controls, n_nodes, n_heading_nodes, n_cross_nodes)
    return ens.moments(pos, order)


def simulate_final_moments(
    robots: Robots, controls: ControlSignal, order: int, chunk: int | None = None, n_keep: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Final sample moments of a (possibly huge) robot set, accumulated over chunks of robots.

    Memory is ``O(chunk)`` beyond the robots themselves: 10^7 robots fit where their trajectory
    (``(N + 1) n 3`` floats, 48 GB at 200 steps) would not.

    Parameters
    ----------
    robots : Robots
    controls : ControlSignal
    order : int
    chunk : int, optional
        Robots per chunk (default :data:`CHUNK_ROBOTS`).
    n_keep : int, default 0
        Also return the final positions of the first ``n_keep`` robots (e.g. for a W2 subsample:
        robots are i.i.d., so the first ones are a random subsample).

    Returns
    -------
    moments : ndarray, shape (K,)
        ``(1/n) sum_i x_i^k1 y_i^k2`` at ``T``, the chunks' sums weighted by their sizes.
    kept : ndarray, shape (min(n_keep, n), 2)
    """
    order = check_order(order)
    controls = _check_controls(controls)
    chunk = _chunk_size(chunk)
    n = robots.n
    total = None
    kept = []
    for a in range(0, n, chunk):
        fin = simulate(robots.states[a : a + chunk], robots.beta[a : a + chunk], controls, keep="final")[:, :2]
        part = sample_moments(fin, order) * fin.shape[0]
        total = part if total is None else total + part
        if a < n_keep:
            kept.append(fin[: n_keep - a])
    return total / n, (np.concatenate(kept) if kept else np.empty((0, 2)))
