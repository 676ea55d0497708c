"""Scores of a controlled swarm, one definition each, used by every later layer.

* RKHS error ``||m(T) - m_F||_H^2`` at a given order and its ratio to the initial error;
* Wasserstein-2 distance between robot positions and the target, by exact optimal transport
  (POT's network simplex) on equal-size subsamples, always with its *sampling floor*: the W2
  between two independent target samples of the same size, below which no controller can be
  distinguished from perfect;
* control effort ``int (u^2 + v^2) dt``;
* collision count: contact onsets (a pair's centre distance falls below ``d_min``) along a
  trajectory, found with a KD-tree per time step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validation import check_finite_array, check_positive, check_positive_int
from .controls import ControlSignal
from .moments import rkhs_sq_error, sample_moments
from .patterns import Pattern

__all__ = [
    "rkhs_error",
    "rkhs_error_ratio",
    "W2Result",
    "wasserstein2",
    "control_effort",
    "CollisionCount",
    "count_collisions",
]


def rkhs_error(points, target_moments, order: int) -> np.ndarray:
    """``||m_hat - m_F||_H^2`` of point sets ``(..., n, 2)`` against target moments (K,); shape (...)."""
    return rkhs_sq_error(sample_moments(points, order), target_moments, order)


def rkhs_error_ratio(m_final, m_initial, m_target, order: int) -> float:
    """``||m(T) - m_F||^2 / ||m(0) - m_F||^2``: 1 means no progress, 0 a perfect match."""
    e0 = float(rkhs_sq_error(m_initial, m_target, order))
    e1 = float(rkhs_sq_error(m_final, m_target, order))
    if e0 == 0.0:
        return 0.0 if e1 == 0.0 else float("inf")
    return e1 / e0


@dataclass(frozen=True)
class W2Result:
    """Wasserstein-2 distance with the sampling floor it must be read against.

    Attributes
    ----------
    value : float
        W2 between ``n`` robot positions and ``n`` target samples (pattern length units).
    floor : float
        W2 between two independent ``n``-samples of the target.
    n : int
        Subsample size.
    """

    value: float
    floor: float
    n: int

    @property
    def ratio_to_floor(self) -> float:
        return self.value / self.floor if self.floor > 0 else float("inf")


# Coordinates beyond 2**480 (~1e144) overflow the squared distances (inf: POT then reports an
# "infeasible problem" and returns 0); below 2**-480 they underflow to 0. Such inputs are
# rescaled by a power of two, which W2 commutes with exactly (W2(s a, s b) = s W2(a, b)).
_W2_SAFE = 2.0**480


def _w2_scale(*arrays: np.ndarray) -> float:
    big = max(float(np.max(np.abs(x))) if x.size else 0.0 for x in arrays)
    if big == 0.0 or 1.0 / _W2_SAFE <= big <= _W2_SAFE:
        return 1.0
    return float(2.0 ** np.round(np.log2(big)))


def _w2_equal(a: np.ndarray, b: np.ndarray) -> float:
    import ot

    s = _w2_scale(a, b)
    if s != 1.0:
        a, b = a / s, b / s
    M = ot.dist(a, b)  # squared Euclidean
    if not np.all(np.isfinite(M)):
        raise ValueError(
            "wasserstein2: squared distances overflow even after rescaling (coordinates span too many "
            "orders of magnitude)"
        )
    w = np.full(a.shape[0], 1.0 / a.shape[0])
    return s * float(np.sqrt(max(ot.emd2(w, w, M, numItermax=10_000_000), 0.0)))


def wasserstein2(
    points, target: Pattern | np.ndarray, rng: np.random.Generator, n: int = 2000, floor: float | None = None
) -> W2Result:
    """Exact W2 between robot positions and a target, with its sampling floor.

    Parameters
    ----------
    points : array_like, shape (m, 2)
        Robot positions; if ``m > n`` a random subsample of ``n`` is used, else ``n = m``.
    target : Pattern or ndarray of shape (p, 2)
        Target pattern (sampled) or a point cloud (subsampled with replacement if too small).
    rng : numpy.random.Generator
    n : int, default 2000
        Subsample size (cost grows like n^3; 2000 takes about a second).
    floor : float, optional
        A floor already computed for this target and ``n`` (it depends on neither the points
        nor the controller): reused instead of solving a second transport problem, which halves
        the cost when many controllers are scored against one target.

    Returns
    -------
    W2Result
    """
    pts = check_finite_array(points, "points", shape_tail=(2,), ndim=2)
    n = min(check_positive_int(n, "n"), pts.shape[0])
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if pts.shape[0] > n:
        pts = pts[rng.choice(pts.shape[0], n, replace=False)]

    def draw():
        if isinstance(target, Pattern):
            return target.sample(n, rng)
        cloud = check_finite_array(target, "target", shape_tail=(2,), ndim=2)
        return cloud[rng.choice(cloud.shape[0], n, replace=cloud.shape[0] < n)]

    t1 = draw()
    value = _w2_equal(pts, t1)
    if floor is None:
        floor = _w2_equal(t1, draw())
    elif not (np.isfinite(floor) and floor >= 0):
        raise ValueError(f"floor must be a finite number >= 0, got {floor}")
    return W2Result(value, float(floor), n)


def control_effort(controls: ControlSignal) -> float:
    """``int_0^T (u^2 + v^2) dt`` of a piecewise-constant signal."""
    if not isinstance(controls, ControlSignal):
        raise TypeError(f"controls must be a ControlSignal, got {type(controls).__name__}")
    return controls.effort()


@dataclass(frozen=True)
class CollisionCount:
    """Contact onsets along a trajectory.

    Attributes
    ----------
    count : int
        Number of (pair, time step) events where a pair not in contact at the previous step
        is in contact (centre distance < d_min). Contacts already present at t = 0 are not onsets.
    n_robots : int
        Robots the count was made on (it grows like n_robots^2 at fixed density).
    d_min : float
    """

    count: int
    n_robots: int
    d_min: float

    @property
    def per_robot(self) -> float:
        return self.count / self.n_robots


def count_collisions(trajectory, d_min: float = 0.1) -> CollisionCount:
    """Count contact onsets along a trajectory.

    Parameters
    ----------
    trajectory : array_like, shape (N + 1, n, 2) or (N + 1, n, 3)
        Positions (extra columns such as the heading are ignored).
    d_min : float, default 0.1
        Contact distance in pattern units (robot diameter).

    Returns
    -------
    CollisionCount
    """
    from scipy.spatial import cKDTree

    d_min = check_positive(d_min, "d_min")
    traj = check_finite_array(trajectory, "trajectory", ndim=3)
    if traj.shape[-1] not in (2, 3):
        raise ValueError(f"trajectory must have shape (N + 1, n, 2 or 3), got {traj.shape}")
    n = traj.shape[1]
    r_below = float(np.nextafter(d_min, 0.0))
    prev = np.empty(0, dtype=np.int64)
    count = 0
    for l in range(traj.shape[0]):
        # query_pairs includes distance == r; contact is distance < d_min, hence the next float down.
        pairs = cKDTree(traj[l, :, :2]).query_pairs(r_below, output_type="ndarray")
        keys = np.sort(pairs[:, 0].astype(np.int64) * n + pairs[:, 1]) if pairs.size else np.empty(0, dtype=np.int64)
        if l > 0:
            count += int(keys.size - np.count_nonzero(np.isin(keys, prev, assume_unique=True)))
        prev = keys
    return CollisionCount(count, n, d_min)
