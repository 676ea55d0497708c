"""The exact swarm model in torch (float64, differentiable): unicycle step and infinite-swarm moments.

The step is the closed form of :func:`momentctl.simulate.unicycle_step` (``w = beta u``)::

    theta' = theta + w h,   x' = x + beta v h sinc(w h / 2) cos(theta + w h / 2),   y' likewise with sin,

with ``sinc`` evaluated by its Taylor series near 0, so that both the value and its gradient
are exact and finite as ``u -> 0`` (``sin(z) / z`` and its derivative lose all digits there).

The infinite swarm's moments follow :meth:`momentctl.swarm.QuadratureEnsemble.moments`: weighted
moments of the quadrature nodes, convolved (independent coupling) with the initial pattern's
exact moments. The convolution with fixed initial moments is linear,
``m = C @ [1, m_D]`` with ``C = momentctl.moments.convolution_operator(m0)``, so in torch it is
one matrix product with a constant matrix.
"""

from __future__ import annotations

import numpy as np
import torch

from ..moments import _indices, convolution_operator, rkhs_weights

__all__ = [
    "sinc",
    "step_xyt",
    "unicycle_step",
    "weighted_moments",
    "weighted_moments_xy",
    "sample_moments",
    "SwarmMoments",
]

_TAYLOR = 1e-3
"""Below this |z| sinc uses 1 - z^2/6 + z^4/120 (truncation error < z^6/5040 ~ 2e-22)."""


def sinc(z: torch.Tensor) -> torch.Tensor:
    """Unnormalized ``sin(z) / z`` with value and gradient exact near ``z = 0``."""
    small = z.abs() < _TAYLOR
    safe = torch.where(small, torch.ones_like(z), z)
    z2 = z * z
    return torch.where(small, 1.0 - z2 / 6.0 + z2 * z2 / 120.0, torch.sin(safe) / safe)


def step_xyt(x: torch.Tensor, y: torch.Tensor, theta: torch.Tensor, beta: torch.Tensor, u, v, dt: float):
    """:func:`unicycle_step` on separate coordinate tensors (the training loop's form): ``(x, y, theta)`` after the step."""
    w_h = beta * u * dt
    half = theta + 0.5 * w_h
    dist = beta * v * dt * sinc(0.5 * w_h)
    return x + dist * torch.cos(half), y + dist * torch.sin(half), theta + w_h


def unicycle_step(states: torch.Tensor, beta: torch.Tensor, u, v, dt: float) -> torch.Tensor:
    """One exact step of constant broadcast input, differentiable in every argument.

    Parameters
    ----------
    states : Tensor, shape (..., n, 3)
        ``[x, y, theta]``.
    beta : Tensor, shape (..., n)
    u, v : Tensor or float, broadcastable to (..., n)
        Angular and linear input (per-episode inputs have shape (..., 1)).
    dt : float

    Returns
    -------
    Tensor, shape (..., n, 3)
    """
    return torch.stack(step_xyt(states[..., 0], states[..., 1], states[..., 2], beta, u, v, dt), dim=-1)


def _power_table(c: torch.Tensor, order: int) -> torch.Tensor:
    """``c^a`` for ``a = 0..order``, shape (..., n, order + 1) (torch's pow gradient is exact at c = 0)."""
    return c[..., None] ** torch.arange(order + 1, dtype=c.dtype, device=c.device)


def weighted_moments_xy(x: torch.Tensor, y: torch.Tensor, weights: torch.Tensor | None, order: int) -> torch.Tensor:
    """:func:`weighted_moments` from coordinate tensors ``x, y`` of shape (..., n)."""
    px = _power_table(x, order)
    py = _power_table(y, order)
    if weights is None:
        P = torch.einsum("...ia,...ib->...ab", px, py) / x.shape[-1]
    else:
        P = torch.einsum("...i,...ia,...ib->...ab", weights, px, py)
    k = _gather_index(order)
    return P[..., k[0], k[1]]


_GATHER: dict = {}


def _gather_index(order: int):
    if order not in _GATHER:
        k = np.array(_indices(order))
        _GATHER[order] = (torch.as_tensor(k[:, 0]), torch.as_tensor(k[:, 1]))
    return _GATHER[order]


def weighted_moments(points: torch.Tensor, weights: torch.Tensor | None, order: int) -> torch.Tensor:
    """Moments of ``sum_i w_i delta_{p_i}`` (``weights=None``: 1/n each), ``(..., n, 2) -> (..., K)``.

    Same multi-index order as :func:`momentctl.moments.multi_indices`.
    """
    return weighted_moments_xy(points[..., 0], points[..., 1], weights, order)


def sample_moments(points: torch.Tensor, order: int) -> torch.Tensor:
    """Sample moments (eq. 4) of ``(..., n, 2)`` points, ``(..., K)``."""
    return weighted_moments(points, None, order)


class SwarmMoments:
    """Infinite-swarm moments from quadrature-node positions, and their RKHS error to a target.

    Parameters
    ----------
    initial_moments : ndarray, shape (K,) or None
        Exact moments of the initial pattern (independent coupling), or None when the nodes
        carry real positions (``QuadratureEnsemble.initial is None``).
    target_moments : ndarray, shape (K,)
    order : int
    """

    def __init__(self, initial_moments, target_moments, order: int):
        self.order = int(order)
        self.conv = (
            None
            if initial_moments is None
            else torch.as_tensor(convolution_operator(np.asarray(initial_moments, float), order))
        )
        self.target = torch.as_tensor(np.asarray(target_moments, dtype=float))
        self.w = torch.as_tensor(np.array(rkhs_weights(order)))

    def moments(self, positions: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        """``(..., q, 2)`` node positions, ``(..., q)`` weights -> ``(..., K)`` swarm moments."""
        return self.moments_xy(positions[..., 0], positions[..., 1], weights)

    def moments_xy(self, x: torch.Tensor, y: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        """:meth:`moments` from coordinate tensors (..., q)."""
        m = weighted_moments_xy(x, y, weights, self.order)
        if self.conv is None:
            return m
        return self.conv[:, 0] + m @ self.conv[:, 1:].T

    def sq_error(self, m: torch.Tensor) -> torch.Tensor:
        """``||m - m_F||_H^2``, shape (...)."""
        return torch.sum(self.w * (m - self.target) ** 2, dim=-1)
