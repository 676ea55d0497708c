"""The moment kernel transform (paper Sec. III): raw moments of a pattern and their RKHS norm.

A pattern ``mu`` on the plane is represented by its raw moments
``m_k = E[x^k1 y^k2]`` for the multi-indices ``1 <= |k| = k1 + k2 <= M`` (the order-0 moment is
always 1 and is not stored). The latent space is a reproducing kernel Hilbert space whose norm
weighs moment ``k`` by ``1 / (k1! k2!)``:

    ||m - m'||_H^2 = sum_k (m_k - m'_k)^2 / (k1! k2!).

Everything here is defined once, from :func:`multi_indices` and :func:`rkhs_weights`, and is
available for numpy arrays (batched), CasADi expressions (for the optimal-control solver) and
torch tensors (for learners).

Vectorization: moments of ``n`` points are computed as one matrix product
``P[a, b] = (1/n) sum_i x_i^a y_i^b = (X^T Y)[a, b] / n`` of the power tables
``X[i, a] = x_i^a`` and ``Y[i, b] = y_i^b``; the wanted entries are then gathered.
"""

from __future__ import annotations

from functools import cache
from math import comb, factorial
from typing import Any

import numpy as np

from ._validation import MAX_ORDER, check_finite_array, check_order

__all__ = [
    "MAX_ORDER",
    "multi_indices",
    "n_moments",
    "rkhs_weights",
    "sample_moments",
    "weighted_moments",
    "rkhs_sq_error",
    "rkhs_norm",
    "moment_matrix",
    "from_moment_matrix",
    "convolve_moments",
    "convolution_operator",
    "translate_moments",
    "central_second_moments",
    "casadi_weighted_moments",
    "torch_sample_moments",
    "torch_rkhs_sq_error",
]


@cache
def _indices(order: int) -> np.ndarray:
    rows = [(total - k2, k2) for total in range(1, order + 1) for k2 in range(total + 1)]
    out = np.array(rows, dtype=np.int64)
    out.setflags(write=False)
    return out


def multi_indices(order: int) -> np.ndarray:
    """All ``k = (k1, k2)`` with ``1 <= k1 + k2 <= order`` in graded order.

    The order is ``(1,0), (0,1), (2,0), (1,1), (0,2), (3,0), ...``: by total degree, then by
    decreasing ``k1``. Every moment vector in momentctl follows it.

    Parameters
    ----------
    order : int
        Largest total degree ``M``, in ``[1, MAX_ORDER]``.

    Returns
    -------
    ndarray of int, shape (K, 2)
        ``K = M (M + 3) / 2``.
    """
    return _indices(check_order(order))


def n_moments(order: int) -> int:
    """Number ``K = M (M + 3) / 2`` of moments of total degree 1..M."""
    order = check_order(order)
    return order * (order + 3) // 2


@cache
def _weights(order: int) -> np.ndarray:
    k = _indices(order)
    w = np.array([1.0 / (factorial(a) * factorial(b)) for a, b in k])
    w.setflags(write=False)
    return w


def rkhs_weights(order: int) -> np.ndarray:
    """RKHS weights ``1 / (k1! k2!)`` in :func:`multi_indices` order, shape (K,)."""
    return _weights(check_order(order))


_BLOCK = 1 << 13
"""Robots (times batch size) per block in :func:`moment_matrix`."""


def _power_rows(c: np.ndarray, order: int) -> np.ndarray:
    """``c^a`` for ``a = 0..order`` by repeated multiplication; shape ``c.shape[:-1] + (order + 1, n)``.

    Cumulative products are several times faster than ``c ** arange(order + 1)`` (a general
    ``pow`` per entry), and each row is contiguous, so the moment table is one BLAS product.
    """
    out = np.empty(c.shape[:-1] + (order + 1, c.shape[-1]))
    out[..., 0, :] = 1.0
    out[..., 1, :] = c
    for a in range(2, order + 1):
        np.multiply(out[..., a - 1, :], c, out=out[..., a, :])
    return out


def moment_matrix(points: np.ndarray, order: int, weights: np.ndarray | None = None) -> np.ndarray:
    """Full table ``P[..., a, b] = sum_i w_i x_i^a y_i^b`` for ``0 <= a, b <= order``.

    Parameters
    ----------
    points : ndarray, shape (..., n, 2)
    order : int
    weights : ndarray, shape (..., n), optional
        Probability weights (default ``1/n`` each).

    Returns
    -------
    ndarray, shape (..., order + 1, order + 1)
        Entries with ``a + b > order`` are computed too (they are free in the product) but are
        not moments of the requested order.
    """
    n = points.shape[-2]
    batch = int(np.prod(points.shape[:-2], dtype=np.int64))
    # Blocks of robots small enough that their power rows stay in cache: for 10^6 robots this is
    # 3-4x faster than one pass, which is bound by memory traffic through the power tables.
    step = max(256, _BLOCK // max(batch, 1))
    w = None if weights is None else np.asarray(weights)
    P = None
    for start in range(0, n, step):
        blk = points[..., start : start + step, :]
        px = _power_rows(blk[..., 0], order)  # (..., order + 1, block)
        py = _power_rows(blk[..., 1], order)
        if w is not None:
            px = px * w[..., None, start : start + step]
        part = np.matmul(px, np.swapaxes(py, -1, -2))
        if P is None:
            P = part
        else:
            P += part
    return P / n if w is None else P


def from_moment_matrix(P: np.ndarray, order: int) -> np.ndarray:
    """Gather the moment vector (shape (..., K)) from a table of :func:`moment_matrix`."""
    k = _indices(order)
    return P[..., k[:, 0], k[:, 1]]


def sample_moments(points: Any, order: int) -> np.ndarray:
    """Sample moments of eq. (4): ``m_k = (1/n) sum_i x_i^k1 y_i^k2``.

    Parameters
    ----------
    points : array_like, shape (..., n, 2)
        Robot positions; leading axes are batch axes (e.g. time, swarm).
    order : int
        Largest total degree, in ``[1, MAX_ORDER]``.

    Returns
    -------
    ndarray, shape (..., K)
    """
    order = check_order(order)
    pts = check_finite_array(points, "points", shape_tail=(2,))
    if pts.ndim < 2 or pts.shape[-2] < 1:
        raise ValueError(f"points must have shape (..., n, 2) with n >= 1, got {pts.shape}")
    return from_moment_matrix(moment_matrix(pts, order), order)


def _broadcast_weights(w: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    try:
        return np.broadcast_to(w, shape)
    except ValueError:
        raise ValueError(f"weights must have shape (n,) or {shape} to match the points, got {w.shape}") from None


def weighted_moments(points: Any, weights: Any, order: int) -> np.ndarray:
    """Moments of the discrete measure ``sum_i w_i delta_{points_i}`` (quadrature rules).

    Parameters
    ----------
    points : array_like, shape (..., n, 2)
    weights : array_like, shape (n,) or (..., n)
        Non-negative, summing to one.
    order : int

    Returns
    -------
    ndarray, shape (..., K)
    """
    order = check_order(order)
    pts = check_finite_array(points, "points", shape_tail=(2,))
    w = _broadcast_weights(check_finite_array(weights, "weights"), pts.shape[:-1])
    return from_moment_matrix(moment_matrix(pts, order, w), order)


def rkhs_sq_error(m: Any, m_target: Any, order: int) -> np.ndarray:
    """Squared RKHS distance ``||m - m_F||_H^2`` (the paper's reward, with a minus sign).

    Parameters
    ----------
    m, m_target : array_like, shape (..., K)
        Moment vectors in :func:`multi_indices` order; they broadcast against each other.
    order : int
        Order the vectors were computed at; ``K`` must match it.

    Returns
    -------
    ndarray, shape (...)
    """
    w = rkhs_weights(order)
    m = np.asarray(m, dtype=float)
    m_target = np.asarray(m_target, dtype=float)
    for name, arr in (("m", m), ("m_target", m_target)):
        if arr.shape[-1:] != w.shape:
            raise ValueError(f"{name} must have trailing length K={w.size} for order {order}, got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must contain only finite values (found NaN or inf)")
    return np.sum(w * (m - m_target) ** 2, axis=-1)


def rkhs_norm(m: Any, order: int) -> np.ndarray:
    """RKHS norm ``||m||_H`` of moment vectors, shape (...)."""
    return np.sqrt(rkhs_sq_error(m, np.zeros(n_moments(order)), order))


# ---------------------------------------------------------------------------- algebra
@cache
def _convolution_terms(order: int):
    """For each output moment k and each j <= k: coefficient C(k1,j1) C(k2,j2) and the index pair.

    Returned as dense arrays so the convolution is a gather + multiply + segment sum.
    """
    k = _indices(order)
    pos = {tuple(kk): i + 1 for i, kk in enumerate(k)}  # position in [1, m] (0 <-> moment 1)
    pos[(0, 0)] = 0
    out_idx, a_idx, b_idx, coef = [], [], [], []
    for i, (k1, k2) in enumerate(k):
        for j1 in range(k1 + 1):
            for j2 in range(k2 + 1):
                out_idx.append(i)
                a_idx.append(pos[(j1, j2)])
                b_idx.append(pos[(k1 - j1, k2 - j2)])
                coef.append(comb(k1, j1) * comb(k2, j2))
    return (np.array(out_idx), np.array(a_idx), np.array(b_idx), np.array(coef, dtype=float))


def _with_one(m: np.ndarray) -> np.ndarray:
    return np.concatenate([np.ones(m.shape[:-1] + (1,)), m], axis=-1)


def convolve_moments(m_a: Any, m_b: Any, order: int) -> np.ndarray:
    """Moments of ``A + B`` for independent ``A ~ m_a`` and ``B ~ m_b`` (binomial rule).

    ``E[(A + B)^k] = sum_{j <= k} C(k1, j1) C(k2, j2) E[A^j] E[B^(k - j)]``.

    Parameters
    ----------
    m_a, m_b : array_like, shape (..., K)
        Broadcast against each other.

    Returns
    -------
    ndarray, shape (..., K)
    """
    order = check_order(order)
    K = n_moments(order)
    m_a = np.asarray(m_a, dtype=float)
    m_b = np.asarray(m_b, dtype=float)
    if m_a.shape[-1:] != (K,) or m_b.shape[-1:] != (K,):
        raise ValueError(f"m_a and m_b must have trailing length K={K}, got {m_a.shape} and {m_b.shape}")
    for name, arr in (("m_a", m_a), ("m_b", m_b)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must contain only finite values (found NaN or inf)")
    out_idx, a_idx, b_idx, coef = _convolution_terms(order)
    a1, b1 = _with_one(m_a), _with_one(m_b)
    terms = coef * a1[..., a_idx] * b1[..., b_idx]
    shape = np.broadcast_shapes(m_a.shape[:-1], m_b.shape[:-1]) + (K,)
    # out_idx is sorted, so the sum over j <= k is a segment sum over contiguous groups.
    bounds = np.flatnonzero(np.r_[True, np.diff(out_idx) != 0])
    return np.add.reduceat(np.broadcast_to(terms, shape[:-1] + terms.shape[-1:]), bounds, axis=-1)


def convolution_operator(m_a: Any, order: int) -> np.ndarray:
    """Matrix ``C`` with ``convolve_moments(m_a, m_b) = C @ [1, m_b]``, shape (K, K + 1).

    With ``m_a`` fixed the convolution is linear in ``m_b``; the optimal-control solver uses
    this to turn moments of displacements into moments of the final pattern inside CasADi.
    """
    order = check_order(order)
    K = n_moments(order)
    m_a = check_finite_array(m_a, "m_a", ndim=1)
    if m_a.shape != (K,):
        raise ValueError(f"m_a must have shape ({K},), got {m_a.shape}")
    out_idx, a_idx, b_idx, coef = _convolution_terms(order)
    C = np.zeros((K, K + 1))
    np.add.at(C, (out_idx, b_idx), coef * _with_one(m_a)[a_idx])
    return C


def translate_moments(m: Any, shift: Any, order: int) -> np.ndarray:
    """Moments of ``X + c`` from those of ``X`` (a point mass convolution), shape (..., K)."""
    c = check_finite_array(shift, "shift", shape_tail=(2,))
    return convolve_moments(m, sample_moments(c[..., None, :], order), order)


def central_second_moments(m: Any) -> np.ndarray:
    """Mean and covariance from a moment vector of order >= 2.

    Returns
    -------
    ndarray, shape (..., 5)
        ``[mean_x, mean_y, var_x, cov_xy, var_y]``.
    """
    m = np.asarray(m, dtype=float)
    if m.shape[-1] < 5:
        raise ValueError(f"m must hold moments up to order >= 2 (length >= 5), got shape {m.shape}")
    mx, my = m[..., 0], m[..., 1]
    return np.stack([mx, my, m[..., 2] - mx**2, m[..., 3] - mx * my, m[..., 4] - my**2], axis=-1)


# ---------------------------------------------------------------------------- CasADi / torch
def casadi_weighted_moments(xy: Any, weights: Any, order: int):
    """Moments of a weighted point set as a CasADi expression, shape (K, 1).

    Parameters
    ----------
    xy : casadi SX/MX, shape (n, 2)
        Positions (symbolic).
    weights : array_like or casadi SX/MX, shape (n,)
        Probability weights: numbers, or a symbolic column (an NLP parameter, so that one
        NLP serves any quadrature of the same size).
    order : int
    """
    import casadi as ca

    order = check_order(order)
    w = weights if isinstance(weights, (ca.SX, ca.MX)) else np.asarray(weights, dtype=float).reshape(-1, 1)
    x, y = xy[:, 0], xy[:, 1]
    # Power tables built by repeated multiplication keep the graph small (no pow nodes).
    px = [ca.DM.ones(x.shape[0], 1), x]
    py = [ca.DM.ones(y.shape[0], 1), y]
    for _ in range(2, order + 1):
        px.append(px[-1] * x)
        py.append(py[-1] * y)
    rows = [ca.dot(w, px[a] * py[b]) for a, b in _indices(order)]
    return ca.vertcat(*rows)


def torch_sample_moments(points, order: int):
    """Torch version of :func:`sample_moments`: ``(..., n, 2) -> (..., K)``, differentiable."""
    import torch

    order = check_order(order)
    exps = torch.arange(order + 1, dtype=points.dtype, device=points.device)
    px = points[..., 0:1] ** exps
    py = points[..., 1:2] ** exps
    P = torch.einsum("...ia,...ib->...ab", px, py) / points.shape[-2]
    k = torch.as_tensor(np.array(_indices(order)), device=points.device)
    return P[..., k[:, 0], k[:, 1]]


def torch_rkhs_sq_error(m, m_target, order: int):
    """Torch version of :func:`rkhs_sq_error`, shape (...)."""
    import torch

    w = torch.as_tensor(np.array(rkhs_weights(order)), dtype=m.dtype, device=m.device)
    return torch.sum(w * (m - m_target) ** 2, dim=-1)
