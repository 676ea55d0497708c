"""Moment dynamics of eq. (5) and the discretized moment system of eq. (6).

For a robot at ``(x, y, theta)`` with factor beta, ``d/dt x^a y^b = beta v (a x^(a-1) y^b cos theta
+ b x^a y^(b-1) sin theta)`` (eq. (1); the angular input u enters only through theta). Averaged
over n observed robots this is ``F_k`` of eq. (5); as for the moments themselves, the average is
computed as two matrix products of power tables, with no loop over robots or indices.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ._validation import check_finite_array, check_order, check_positive_int
from .moments import _broadcast_weights, _indices, from_moment_matrix

__all__ = ["moment_rates", "euler_moment_step", "casadi_moment_rates"]


def moment_rates(states, beta, u, v, order: int, weights=None) -> np.ndarray:
    """``F_k`` of eq. (5): time derivative of the sample moments of the observed robots.

    Parameters
    ----------
    states : array_like, shape (..., n, 3)
        ``[x, y, theta]`` of the observed robots.
    beta : array_like, shape (..., n)
    u : float or array, shape (...)
        Angular input. It does not appear in F (it acts through theta) and is accepted so the
        signature mirrors eq. (5).
    v : float or array, shape (...)
        Linear input.
    order : int
    weights : array_like, shape (..., n), optional
        Probability weights (quadrature); default ``1/n``.

    Returns
    -------
    ndarray, shape (..., K)
    """
    order = check_order(order)
    s = check_finite_array(states, "states", shape_tail=(3,))
    b = check_finite_array(beta, "beta")
    if b.shape != s.shape[:-1]:
        raise ValueError(f"beta must have shape {s.shape[:-1]}, got {b.shape}")
    check_finite_array(u, "u")
    v = check_finite_array(v, "v")
    n = s.shape[-2]
    w = (
        np.full(s.shape[:-1], 1.0 / n)
        if weights is None
        else _broadcast_weights(check_finite_array(weights, "weights"), s.shape[:-1])
    )
    exps = np.arange(order + 1)
    x, y, th = s[..., 0], s[..., 1], s[..., 2]
    px = x[..., None] ** exps
    py = y[..., None] ** exps
    # a x^(a-1): shift the table one column right and scale by the exponent.
    dpx = np.zeros_like(px)
    dpx[..., 1:] = px[..., :-1] * exps[1:]
    dpy = np.zeros_like(py)
    dpy[..., 1:] = py[..., :-1] * exps[1:]
    wb = w * b
    R = np.einsum("...ia,...i,...ib->...ab", dpx, wb * np.cos(th), py, optimize=True)
    R += np.einsum("...ia,...i,...ib->...ab", px, wb * np.sin(th), dpy, optimize=True)
    return np.asarray(v)[..., None] * from_moment_matrix(R, order)


def euler_moment_step(m, states, beta, u, v, tau: float, order: int) -> np.ndarray:
    """One step of the discretized moment system eq. (6): ``m + tau F(X, u, v)``, shape (..., K)."""
    return np.asarray(m, dtype=float) + tau * moment_rates(states, beta, u, v, order)


@lru_cache(maxsize=32)
def casadi_moment_rates(n: int, order: int, weighted: bool = False):
    """``F`` of eq. (5) as a ``casadi.Function``.

    Inputs: ``states`` (n x 3), ``beta`` (n x 1), ``u`` (1), ``v`` (1) and, when ``weighted``,
    ``weights`` (n x 1). Output: ``rates`` (K x 1). Built from SX with products of power
    columns, so IPOPT gets exact sparse derivatives.
    """
    import casadi as ca

    n = check_positive_int(n, "n")
    order = check_order(order)
    S = ca.SX.sym("states", n, 3)
    B = ca.SX.sym("beta", n, 1)
    U = ca.SX.sym("u")
    V = ca.SX.sym("v")
    W = ca.SX.sym("weights", n, 1) if weighted else ca.DM.ones(n, 1) / n
    x, y, th = S[:, 0], S[:, 1], S[:, 2]
    px = [ca.DM.ones(n, 1), x]
    py = [ca.DM.ones(n, 1), y]
    for _ in range(2, order + 1):
        px.append(px[-1] * x)
        py.append(py[-1] * y)
    c = W * B * ca.cos(th)
    sn = W * B * ca.sin(th)
    rows = []
    for a, bb in _indices(order):
        term = 0
        if a > 0:
            term += a * ca.dot(c, px[a - 1] * py[bb])
        if bb > 0:
            term += bb * ca.dot(sn, px[a] * py[bb - 1])
        rows.append(V * term)
    inputs = [S, B, U, V] + ([W] if weighted else [])
    names = ["states", "beta", "u", "v"] + (["weights"] if weighted else [])
    return ca.Function("moment_rates", inputs, [ca.vertcat(*rows)], names, ["rates"])
