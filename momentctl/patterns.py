"""Swarm patterns: probability distributions on the plane with exact moments.

Every pattern draws samples (``sample(n, rng) -> (n, 2)``) and reports its raw moments
``E[x^k1 y^k2]`` EXACTLY, in :func:`momentctl.moments.multi_indices` order: in closed form
(circle, disk) or by Gauss--Legendre rules of a degree that integrates the polynomial
integrands exactly (segment, rectangle). Monte Carlo is never used for a pattern's moments.

A user's own pattern subclasses :class:`Pattern` and implements ``sample`` and ``_moments``;
curve-like patterns (whose points are indexed by a parameter ``s`` in [0, 1]) also implement
``curve``.

**Functional layouts** (the paper's reading ``X_0 = X_0(beta)``, ``Swarm(coupling="functional")``).
Every built-in pattern has a measure-preserving layout ``layout(s, w) -> (..., 2)``: for ``s`` and
``w`` independent and uniform on [0, 1] the point ``layout(s, w)`` has exactly the pattern's law.
The swarm sets ``s = F_beta(beta)`` (so beta orders the robots along the layout) and draws ``w``
independently (a second, hidden coordinate that an area needs and a curve ignores):

* Circle: angle ``2 pi s`` counter-clockwise from ``center + (radius, 0)``; Segment:
  ``start + s (end - start)`` (the ``"monotone"`` convention, w unused).
* Disk: ``s`` sets the coordinate along x through the quantile of the disk's x-marginal (the
  semicircle law), ``w`` the chord position ``y = c_y + (2 w - 1) sqrt(R^2 - (x - c_x)^2)``.
* Rectangle: ``s`` runs along the longer side (x for a square), ``w`` across.
* Mixture: consecutive blocks of ``s`` of length ``w_j`` go to the components in order, each laid
  out by its own layout on the rescaled ``s``.
* Empirical: the points sorted along their principal axis (x when isotropic), ``s`` in the
  i-th block of length 1/n gives the i-th point.

``layout_rule(n_s, n_w)`` is a quadrature rule over (s, w) adapted to the layout (e.g. the Disk's
is Gauss--Legendre in the chord angle, which makes the semicircle quantile analytic).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ._validation import check_finite_array, check_order, check_point, check_positive, check_positive_int
from .moments import central_second_moments, multi_indices, sample_moments, translate_moments, weighted_moments

__all__ = ["Pattern", "Circle", "Segment", "Disk", "Rectangle", "Mixture", "Empirical", "RotatedLayout"]


def _check_rng(rng) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator (e.g. numpy.random.default_rng(seed)), got {type(rng).__name__}")
    return rng


class Pattern(ABC):
    """A probability distribution of robot positions on the plane."""

    #: True when the pattern is a curve ``s -> curve(s)``, s in [0, 1] (monotone coupling).
    is_curve: bool = False

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Draw ``n`` independent positions, shape (n, 2)."""
        n = check_positive_int(n, "n")
        return self._sample(n, _check_rng(rng))

    def moments(self, order: int) -> np.ndarray:
        """Exact raw moments of total degree 1..order, shape (K,)."""
        return self._moments(check_order(order))

    def curve(self, s: np.ndarray) -> np.ndarray:
        """Point at curve parameter ``s`` in [0, 1] (uniform law on s gives this pattern), shape s.shape + (2,)."""
        raise ValueError(f"{type(self).__name__} is not a curve pattern; monotone coupling needs Circle or Segment")

    #: True when the functional layout uses the second coordinate ``w`` (area patterns).
    uses_w: bool = True

    def layout(self, s: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Measure-preserving layout (see the module docstring): points, shape ``broadcast(s, w).shape + (2,)``.

        Parameters
        ----------
        s : ndarray
            Position along the layout, in [0, 1] (the swarm uses ``F_beta(beta)``).
        w : ndarray
            Hidden coordinate in [0, 1], independent uniform (ignored by curves).
        """
        s, w = np.broadcast_arrays(np.asarray(s, dtype=float), np.asarray(w, dtype=float))
        if self.is_curve:
            return self.curve(s)
        return self._layout(np.clip(s, 0.0, 1.0), np.clip(w, 0.0, 1.0))

    def _layout(self, s: np.ndarray, w: np.ndarray) -> np.ndarray:
        raise ValueError(f"{type(self).__name__} has no built-in functional layout; pass Swarm(..., layout=callable(s, w) -> (..., 2)) "
                         "that maps independent uniform (s, w) on [0, 1]^2 onto this pattern")

    def layout_rule(self, n_s: int, n_w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Quadrature over the layout's (s, w): nodes ``s`` (q,), ``w`` (q,), positive weights (q,) summing to 1.

        Default: tensor Gauss--Legendre, ``n_s`` nodes in s times ``n_w`` in w (1 when w is unused).
        """
        n_s = check_positive_int(n_s, "n_s")
        n_w = check_positive_int(n_w, "n_w") if self.uses_w and not self.is_curve else 1
        s, ws = _gauss_legendre_01(n_s)
        w, ww = _gauss_legendre_01(n_w) if n_w > 1 else (np.array([0.5]), np.array([1.0]))
        return np.repeat(s, w.size), np.tile(w, s.size), np.outer(ws, ww).ravel()

    def mean(self) -> np.ndarray:
        """Mean position, shape (2,)."""
        return self.moments(1)

    def covariance(self) -> np.ndarray:
        """Covariance matrix of the position, shape (2, 2)."""
        _, _, vxx, vxy, vyy = central_second_moments(self.moments(2))
        return np.array([[vxx, vxy], [vxy, vyy]])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned box containing the support: (lower (2,), upper (2,))."""
        raise NotImplementedError

    @abstractmethod
    def _sample(self, n: int, rng: np.random.Generator) -> np.ndarray: ...

    @abstractmethod
    def _moments(self, order: int) -> np.ndarray: ...


def _unit_circle_moments(order: int) -> np.ndarray:
    """``E[cos^a(phi) sin^b(phi)]`` for phi ~ U[0, 2 pi): ``(a-1)!! (b-1)!! / (a+b)!!`` for even a, b, else 0."""

    def dfact(n: int) -> int:
        out = 1
        while n > 1:
            out *= n
            n -= 2
        return out

    k = multi_indices(order)
    vals = [0.0 if (a % 2 or b % 2) else dfact(a - 1) * dfact(b - 1) / dfact(a + b) for a, b in k]
    return np.array(vals)


def _gauss_legendre_01(n: int) -> tuple[np.ndarray, np.ndarray]:
    from .distributions import leggauss

    x, w = leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


@dataclass(frozen=True)
class Circle(Pattern):
    """Uniform distribution on the circle of ``radius`` around ``center``."""

    center: Sequence[float] = (0.0, 0.0)
    radius: float = 1.0
    is_curve = True
    uses_w = False

    def __post_init__(self):
        object.__setattr__(self, "center", tuple(check_point(self.center, "center").tolist()))
        object.__setattr__(self, "radius", check_positive(self.radius, "radius"))

    def curve(self, s):
        phi = 2.0 * np.pi * np.asarray(s, dtype=float)
        return np.asarray(self.center) + self.radius * np.stack([np.cos(phi), np.sin(phi)], axis=-1)

    def _sample(self, n, rng):
        return self.curve(rng.random(n))

    def _moments(self, order):
        k = multi_indices(order)
        centered = _unit_circle_moments(order) * self.radius ** k.sum(axis=1)
        return translate_moments(centered, np.asarray(self.center), order)

    def bounds(self):
        c = np.asarray(self.center)
        return c - self.radius, c + self.radius


@dataclass(frozen=True)
class Disk(Pattern):
    """Uniform distribution on the closed disk of ``radius`` around ``center``."""

    center: Sequence[float] = (0.0, 0.0)
    radius: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "center", tuple(check_point(self.center, "center").tolist()))
        object.__setattr__(self, "radius", check_positive(self.radius, "radius"))

    def _sample(self, n, rng):
        # sqrt of a uniform gives the radius density 2 rho on [0, 1]: uniform in area.
        rho = self.radius * np.sqrt(rng.random(n))
        phi = 2.0 * np.pi * rng.random(n)
        return np.asarray(self.center) + rho[:, None] * np.stack([np.cos(phi), np.sin(phi)], axis=-1)

    def _moments(self, order):
        k = multi_indices(order)
        deg = k.sum(axis=1)
        # E[rho^d] = 2 / (d + 2) for the area-uniform radius on the unit disk.
        centered = _unit_circle_moments(order) * 2.0 / (deg + 2.0) * self.radius**deg
        return translate_moments(centered, np.asarray(self.center), order)

    def bounds(self):
        c = np.asarray(self.center)
        return c - self.radius, c + self.radius

    # Chord angle a in [0, pi]: x = c_x - R cos(a); the x-marginal's CDF is (2a - sin 2a) / (2 pi).
    def _layout(self, s, w):
        a = _semicircle_angle(s)
        return self._chord(a, w)

    def _chord(self, a, w):
        c = np.asarray(self.center)
        x = c[0] - self.radius * np.cos(a)
        y = c[1] + (2.0 * w - 1.0) * self.radius * np.sin(a)
        return np.stack([x, y], axis=-1)

    def layout_rule(self, n_s, n_w):
        # Gauss-Legendre in the chord angle a (ds = (2/pi) sin^2(a) da): the integrand is analytic
        # in a, whereas the semicircle quantile s -> x has a (s^(2/3)) singularity at both ends.
        n_s, n_w = check_positive_int(n_s, "n_s"), check_positive_int(n_w, "n_w")
        t, wt = _gauss_legendre_01(n_s)
        a = np.pi * t
        wa = wt * 2.0 * np.sin(a) ** 2
        s = (2.0 * a - np.sin(2.0 * a)) / (2.0 * np.pi)
        w, ww = _gauss_legendre_01(n_w)
        wts = np.outer(wa, ww).ravel()
        return np.repeat(s, w.size), np.tile(w, s.size), wts / wts.sum()

    def rotated_layout(self, angle: float) -> "RotatedLayout":
        """The chord layout turned by ``angle`` (radians) about the centre: s runs along (cos, sin)(angle).

        A disk is isotropic, so every angle is an equally valid measure-preserving layout; pass
        the result as ``Swarm(disk, coupling="functional", layout=...)``.
        """
        return RotatedLayout(self, float(angle))


class RotatedLayout:
    """A pattern's layout rotated about a centre (a measure-preserving layout of the rotated pattern).

    Callable ``(s, w) -> (..., 2)``; ``layout_rule`` is the pattern's own quadrature rule, so the
    swarm's quadrature keeps its accuracy.
    """

    def __init__(self, pattern: Pattern, angle: float, center=None):
        if not np.isfinite(angle):
            raise ValueError(f"angle must be finite, got {angle}")
        self.pattern, self.angle = pattern, float(angle)
        self.center = np.asarray(pattern.mean() if center is None else center, dtype=float)
        c, s = np.cos(self.angle), np.sin(self.angle)
        self._rot = np.array([[c, -s], [s, c]])

    def __repr__(self):
        return f"RotatedLayout({self.pattern!r}, angle={self.angle:.6g})"

    def __eq__(self, other):
        return (isinstance(other, RotatedLayout) and self.pattern == other.pattern and self.angle == other.angle
                and np.array_equal(self.center, other.center))

    def __hash__(self):
        return hash((self.pattern, self.angle, tuple(self.center.tolist())))

    def __call__(self, s, w):
        return self.center + (self.pattern.layout(s, w) - self.center) @ self._rot.T

    def layout_rule(self, n_s: int, n_w: int):
        return self.pattern.layout_rule(n_s, n_w)


def _semicircle_angle(s: np.ndarray) -> np.ndarray:
    """Solve ``2a - sin(2a) = 2 pi s`` for a in [0, pi] (Newton from a bracket-safe start)."""
    s = np.asarray(s, dtype=float)
    target = 2.0 * np.pi * s
    # Start from the inverse of the leading-order behaviour at the nearer end (cube root).
    lo = (3.0 * np.pi * s) ** (1.0 / 3.0)
    hi = np.pi - (3.0 * np.pi * (1.0 - s)) ** (1.0 / 3.0)
    a = np.where(s < 0.5, np.minimum(lo, np.pi / 2), np.maximum(hi, np.pi / 2))
    for _ in range(40):  # quadratic convergence from this start: ~5 iterations in practice
        f = 2.0 * a - np.sin(2.0 * a) - target
        d = 4.0 * np.sin(a) ** 2  # = 2 - 2 cos(2a), without cancellation near the ends
        step = np.where(d > 1e-300, f / np.maximum(d, 1e-300), 0.0)
        a = np.clip(a - step, 0.0, np.pi)
        if np.max(np.abs(step), initial=0.0) < 1e-12:
            break
    return a


@dataclass(frozen=True)
class Segment(Pattern):
    """Uniform distribution on the straight segment from ``start`` to ``end``."""

    start: Sequence[float] = (0.0, 0.0)
    end: Sequence[float] = (1.0, 0.0)
    is_curve = True
    uses_w = False

    def __post_init__(self):
        a = check_point(self.start, "start")
        b = check_point(self.end, "end")
        if np.allclose(a, b):
            raise ValueError("start and end must differ (a segment of zero length is a point mass; use Empirical)")
        object.__setattr__(self, "start", tuple(a.tolist()))
        object.__setattr__(self, "end", tuple(b.tolist()))

    def curve(self, s):
        s = np.asarray(s, dtype=float)[..., None]
        a, b = np.asarray(self.start), np.asarray(self.end)
        return a + s * (b - a)

    def _sample(self, n, rng):
        return self.curve(rng.random(n))

    def _moments(self, order):
        # n-point Gauss-Legendre is exact for polynomials of degree <= 2n - 1 in s.
        s, w = _gauss_legendre_01(order // 2 + 1)
        return weighted_moments(self.curve(s), w, order)

    def bounds(self):
        a, b = np.asarray(self.start), np.asarray(self.end)
        return np.minimum(a, b), np.maximum(a, b)


@dataclass(frozen=True)
class Rectangle(Pattern):
    """Uniform distribution on the axis-aligned rectangle ``[lower_x, upper_x] x [lower_y, upper_y]``."""

    lower: Sequence[float] = (0.0, 0.0)
    upper: Sequence[float] = (1.0, 1.0)

    def __post_init__(self):
        lo = check_point(self.lower, "lower")
        hi = check_point(self.upper, "upper")
        if np.any(hi <= lo):
            raise ValueError(f"upper must exceed lower in both coordinates, got lower={lo.tolist()}, upper={hi.tolist()}")
        object.__setattr__(self, "lower", tuple(lo.tolist()))
        object.__setattr__(self, "upper", tuple(hi.tolist()))

    def _sample(self, n, rng):
        lo, hi = np.asarray(self.lower), np.asarray(self.upper)
        return lo + (hi - lo) * rng.random((n, 2))

    def _moments(self, order):
        s, w = _gauss_legendre_01(order // 2 + 1)
        lo, hi = np.asarray(self.lower), np.asarray(self.upper)
        sx, sy = np.meshgrid(s, s, indexing="ij")
        pts = lo + (hi - lo) * np.stack([sx.ravel(), sy.ravel()], axis=-1)
        return weighted_moments(pts, np.outer(w, w).ravel(), order)

    def bounds(self):
        return np.asarray(self.lower, dtype=float), np.asarray(self.upper, dtype=float)

    def _layout(self, s, w):
        lo, hi = np.asarray(self.lower), np.asarray(self.upper)
        # s along the longer side (the principal axis), w across; x for a square.
        along_x = (hi - lo)[0] >= (hi - lo)[1]
        fx, fy = (s, w) if along_x else (w, s)
        return lo + (hi - lo) * np.stack([fx, fy], axis=-1)


@dataclass(frozen=True)
class Mixture(Pattern):
    """Finite mixture ``sum_j w_j mu_j`` of patterns (e.g. two clusters)."""

    components: Sequence[Pattern] = field(default_factory=tuple)
    weights: Sequence[float] | None = None

    def __post_init__(self):
        comps = tuple(self.components)
        if len(comps) == 0:
            raise ValueError("components must hold at least one Pattern")
        for c in comps:
            if not isinstance(c, Pattern):
                raise TypeError(f"components must be Pattern instances, got {type(c).__name__}")
        w = np.full(len(comps), 1.0 / len(comps)) if self.weights is None else check_finite_array(self.weights, "weights", ndim=1)
        if w.shape != (len(comps),) or np.any(w < 0) or not np.isclose(w.sum(), 1.0, rtol=0.0, atol=1e-12):
            raise ValueError(f"weights must be {len(comps)} non-negative numbers summing to 1, got {w.tolist()}")
        object.__setattr__(self, "components", comps)
        object.__setattr__(self, "weights", tuple(float(x) for x in w))

    def _sample(self, n, rng):
        counts = rng.multinomial(n, np.asarray(self.weights))
        parts = [c.sample(int(m), rng) for c, m in zip(self.components, counts) if m > 0]
        return rng.permutation(np.concatenate(parts, axis=0))

    def _moments(self, order):
        return sum(w * c.moments(order) for c, w in zip(self.components, self.weights))

    @property
    def _edges(self) -> np.ndarray:
        e = np.concatenate([[0.0], np.cumsum(self.weights)])
        e[-1] = 1.0
        return e

    def _layout(self, s, w):
        e = self._edges
        j = np.clip(np.searchsorted(e, s, side="right") - 1, 0, len(self.components) - 1)
        out = np.empty(s.shape + (2,))
        for k, c in enumerate(self.components):  # loop over components, not robots
            m = j == k
            if np.any(m) and self.weights[k] > 0:
                out[m] = c.layout((s[m] - e[k]) / self.weights[k], w[m])
        return out

    def layout_rule(self, n_s, n_w):
        # Each component's own rule on its block of s: n_s nodes per component.
        e = self._edges
        S, W, Q = [], [], []
        for k, c in enumerate(self.components):
            if self.weights[k] == 0:
                continue
            s, w, q = c.layout_rule(n_s, n_w)
            S.append(e[k] + self.weights[k] * s)
            W.append(w)
            Q.append(self.weights[k] * q)
        return np.concatenate(S), np.concatenate(W), np.concatenate(Q)

    def bounds(self):
        boxes = [c.bounds() for c in self.components]
        return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)


class Empirical(Pattern):
    """A user's target given as a point cloud: the uniform measure on ``points``.

    Parameters
    ----------
    points : array_like, shape (n, 2)
        At least one finite point. Sampling draws from them with replacement.
    """

    def __init__(self, points):
        pts = check_finite_array(points, "points", shape_tail=(2,), ndim=2)
        if pts.shape[0] == 0:
            raise ValueError("points must hold at least one point, got an empty array")
        pts = pts.copy()
        pts.setflags(write=False)
        self.points = pts

    def __repr__(self):
        return f"Empirical(<{self.points.shape[0]} points>)"

    def _sample(self, n, rng):
        return self.points[rng.integers(0, self.points.shape[0], size=n)]

    uses_w = False

    @property
    def _sorted(self) -> np.ndarray:
        """The points sorted along the principal axis (x when isotropic; ties by the other axis)."""
        if not hasattr(self, "_sorted_cache"):
            pts = self.points
            cov = np.cov(pts.T) if pts.shape[0] > 1 else np.eye(2)
            vals, vecs = np.linalg.eigh(cov)
            e1 = np.array([1.0, 0.0]) if np.isclose(vals[1], vals[0], rtol=1e-9, atol=1e-15) else vecs[:, 1]
            if e1[0] < 0 or (e1[0] == 0 and e1[1] < 0):
                e1 = -e1
            e2 = np.array([-e1[1], e1[0]])
            order = np.lexsort((pts @ e2, pts @ e1))
            srt = pts[order]
            srt.setflags(write=False)
            self._sorted_cache = srt
        return self._sorted_cache

    def _layout(self, s, w):
        n = self.points.shape[0]
        return self._sorted[np.clip((s * n).astype(int), 0, n - 1)]

    def layout_rule(self, n_s, n_w):
        # Gauss nodes inside each point's block of s (beta varies within a block).
        n = self.points.shape[0]
        per = max(1, -(-check_positive_int(n_s, "n_s") // n))
        t, wt = _gauss_legendre_01(per)
        s = ((np.arange(n)[:, None] + t[None, :]) / n).ravel()
        return s, np.full(s.size, 0.5), np.tile(wt / n, n)

    def _moments(self, order):
        return sample_moments(self.points, order)

    def bounds(self):
        return self.points.min(axis=0), self.points.max(axis=0)
