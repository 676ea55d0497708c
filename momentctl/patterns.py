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
* Image: ``s`` picks the pixel column (along the longer side) by the cumulative column masses,
  ``w`` the pixel within it by its cumulative masses, both linear inside a pixel.
* Union: a Mixture weighted by area. Polygon and Text have no built-in layout.

``layout_rule(n_s, n_w)`` is a quadrature rule over (s, w) adapted to the layout (e.g. the Disk's
is Gauss--Legendre in the chord angle, which makes the semicircle quantile analytic).
"""

from __future__ import annotations

import hashlib
import os
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._validation import check_finite_array, check_order, check_point, check_positive, check_positive_int
from .moments import central_second_moments, multi_indices, sample_moments, translate_moments, weighted_moments

__all__ = [
    "Pattern",
    "Circle",
    "Segment",
    "Disk",
    "Rectangle",
    "Mixture",
    "Empirical",
    "RotatedLayout",
    "Polygon",
    "Text",
    "Image",
    "Union",
    "IMAGE_DENSITIES",
]


def _check_rng(rng) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(
            f"rng must be a numpy.random.Generator (e.g. numpy.random.default_rng(seed)), got {type(rng).__name__}"
        )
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
        raise ValueError(
            f"{type(self).__name__} has no built-in functional layout; pass Swarm(..., layout=callable(s, w) -> (..., 2)) "
            "that maps independent uniform (s, w) on [0, 1]^2 onto this pattern"
        )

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

    def rotated_layout(self, angle: float) -> RotatedLayout:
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
        return (
            isinstance(other, RotatedLayout)
            and self.pattern == other.pattern
            and self.angle == other.angle
            and np.array_equal(self.center, other.center)
        )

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
            raise ValueError(
                f"upper must exceed lower in both coordinates, got lower={lo.tolist()}, upper={hi.tolist()}"
            )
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
        w = (
            np.full(len(comps), 1.0 / len(comps))
            if self.weights is None
            else check_finite_array(self.weights, "weights", ndim=1)
        )
        if w.shape != (len(comps),) or np.any(w < 0) or not np.isclose(w.sum(), 1.0, rtol=0.0, atol=1e-12):
            raise ValueError(
                f"weights must be {len(comps)} non-negative numbers summing to 1, got {w.tolist()} "
                "(for the uniform law on disjoint parts, weighted by area, use Union(parts))"
            )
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
    source : str, optional
        The file the points were read from (a task file refers to it again when saved); not
        part of equality, which compares the points.
    """

    def __init__(self, points, source: str | None = None):
        pts = check_finite_array(points, "points", shape_tail=(2,), ndim=2)
        if pts.shape[0] == 0:
            raise ValueError("points must hold at least one point, got an empty array")
        pts = pts.copy()
        pts.setflags(write=False)
        self.points = pts
        self.source = None if source is None else str(source)

    def __repr__(self):
        # The digest makes the repr tell two clouds apart (a task's hash is taken over its repr).
        return f"Empirical(<{self.points.shape[0]} points, sha256 {_array_digest(self.points)}>)"

    def __eq__(self, other):
        return isinstance(other, Empirical) and np.array_equal(self.points, other.points)

    def __hash__(self):
        return hash(("Empirical", _array_digest(self.points)))

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> Empirical:
        """Points from a file: ``.npy`` (an (n, 2) array) or CSV/text (two columns x, y; ``#`` comments
        and one header line of non-numbers allowed).

        Raises ValueError naming the file when it holds no (n, 2) array of finite numbers.
        """
        path = Path(path)
        if path.suffix.lower() == ".npy":
            pts = np.load(path, allow_pickle=False)
        else:
            text = path.read_text(encoding="utf-8")
            lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
            if lines and not _is_number(lines[0].replace(",", " ").split()[0]):
                lines = lines[1:]  # a header line such as "x,y"
            try:
                pts = np.array([[float(v) for v in ln.replace(",", " ").split()] for ln in lines])
            except ValueError as exc:
                raise ValueError(f"{path}: not a CSV of two numeric columns x, y ({exc})") from None
        try:
            return cls(pts, source=str(path))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{path}: {exc}") from None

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


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def _array_digest(a: np.ndarray) -> str:
    """First 12 hex digits of the SHA-256 of an array's shape and float64 bytes."""
    a = np.ascontiguousarray(a, dtype=float)
    return hashlib.sha256(repr(a.shape).encode() + a.tobytes()).hexdigest()[:12]


# ---------------------------------------------------------------------------- area patterns
def _ring_rule(ring: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Signed quadrature of ``int_P f dA`` over a closed polygon ``ring`` (m, 2), exact for polynomials of degree <= order.

    Fan triangles ``(v0, v_i, v_{i+1})`` with signed areas: for a simple polygon, of any
    convexity, the signed indicator functions sum to the polygon's indicator (times its
    orientation's sign). On each triangle the collapsed (Duffy) map
    ``p = v0 + s (a - v0) + s t (b - a)`` has Jacobian ``2 A s`` and makes a degree-d
    polynomial of degree <= d + 1 in s and <= d in t: ``order // 2 + 2`` Gauss--Legendre nodes
    per axis integrate it exactly.

    Returns
    -------
    points : ndarray, shape (q, 2)
    weights : ndarray, shape (q,)
        Signed; they sum to the ring's signed area.
    """
    v0, a, b = ring[0], ring[1:-1], ring[2:]
    cross = (a[:, 0] - v0[0]) * (b[:, 1] - v0[1]) - (a[:, 1] - v0[1]) * (b[:, 0] - v0[0])  # 2 x signed area, (t,)
    x, w = _gauss_legendre_01(order // 2 + 2)
    s, t = x[:, None], x[None, :]
    pts = (
        v0 + s[None, :, :, None] * (a - v0)[:, None, None, :] + (s * t)[None, :, :, None] * (b - a)[:, None, None, :]
    )  # (tri, n, n, 2)
    wts = cross[:, None, None] * (w * x)[None, :, None] * w[None, None, :]
    return pts.reshape(-1, 2), wts.ravel()


def _signed_area(ring: np.ndarray) -> float:
    """Shoelace signed area of a ring (m, 2) (positive counter-clockwise)."""
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _inside_ring(points: np.ndarray, ring: np.ndarray, chunk: int = 1 << 22) -> np.ndarray:
    """Crossing-number test: which of ``points`` (n, 2) lie inside the closed ring (m, 2); shape (n,) bool.

    Vectorized over points x edges, in chunks of about ``chunk`` pairs (memory stays bounded).
    """
    p0, p1 = ring, np.roll(ring, -1, axis=0)
    out = np.empty(points.shape[0], dtype=bool)
    step = max(1, chunk // max(1, ring.shape[0]))
    for i in range(0, points.shape[0], step):  # chunks of points, not single robots
        x, y = points[i : i + step, 0:1], points[i : i + step, 1:2]
        straddle = (p0[:, 1] > y) != (p1[:, 1] > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = p0[:, 0] + (y - p0[:, 1]) * (p1[:, 0] - p0[:, 0]) / (p1[:, 1] - p0[:, 1])
        out[i : i + step] = np.count_nonzero(straddle & (x < xc), axis=1) % 2 == 1
    return out


def _check_simple(ring: np.ndarray, name: str) -> None:
    """Refuse a ring whose non-adjacent edges touch or cross (closed-segment test, exact in floating point)."""
    m = ring.shape[0]
    p, q = ring, np.roll(ring, -1, axis=0)

    def orient(a, b, c):
        return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])

    P1, P2 = p[:, None], q[:, None]
    Q1, Q2 = p[None, :], q[None, :]
    o1, o2 = orient(P1, P2, Q1), orient(P1, P2, Q2)
    o3, o4 = orient(Q1, Q2, P1), orient(Q1, Q2, P2)
    lo1, hi1 = np.minimum(P1, P2), np.maximum(P1, P2)
    lo2, hi2 = np.minimum(Q1, Q2), np.maximum(Q1, Q2)
    boxes = np.all((lo1 <= hi2) & (lo2 <= hi1), axis=-1)
    hit = (o1 * o2 <= 0) & (o3 * o4 <= 0) & boxes
    i, j = np.triu_indices(m, k=2)
    adjacent = (j - i) % m == m - 1  # the last edge and the first share vertex 0
    bad = hit[i, j] & ~adjacent
    if np.any(bad):
        k = int(np.argmax(bad))
        raise ValueError(
            f"{name} must describe a simple polygon: edge {i[k]} ({ring[i[k]].tolist()} -> "
            f"{ring[(i[k] + 1) % m].tolist()}) meets edge {j[k]} ({ring[j[k]].tolist()} -> {ring[(j[k] + 1) % m].tolist()})"
        )


def _as_ring(vertices, name: str) -> np.ndarray:
    """Vertices (m, 2) as a float ring without the repeated closing vertex; at least 3, positive area."""
    v = check_finite_array(vertices, name, shape_tail=(2,), ndim=2)
    if v.shape[0] >= 2 and np.array_equal(v[0], v[-1]):
        v = v[:-1]
    if v.shape[0] < 3:
        raise ValueError(f"{name} must hold at least 3 distinct vertices, got {v.shape[0]}")
    if np.any(np.all(v == np.roll(v, -1, axis=0), axis=1)):
        raise ValueError(f"{name} must not repeat a vertex twice in a row")
    extent = float(np.max(v.max(axis=0) - v.min(axis=0)))
    if not abs(_signed_area(v)) > 1e-12 * extent**2:
        raise ValueError(f"{name} encloses no area (collinear vertices?)")
    return v


class _Region(Pattern):
    """Uniform law on a finite union of rings with signs (+1 outer, -1 hole): the shared machinery of
    Polygon and Text. Subclasses set ``_rings`` (tuple of (m, 2) counter-clockwise arrays) and
    ``_signs`` (tuple of +-1) in their constructor."""

    _rings: tuple
    _signs: tuple

    @property
    def area(self) -> float:
        """Area of the region (length units squared)."""
        return float(sum(sg * _signed_area(r) for r, sg in zip(self._rings, self._signs)))

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Which of ``points`` (n, 2) lie in the region (even-odd over the rings), shape (n,) bool."""
        pts = check_finite_array(points, "points", shape_tail=(2,), ndim=2)
        from matplotlib.path import Path as _MplPath  # lazy: matplotlib costs ~0.3 s at import

        inside = np.zeros(pts.shape[0], dtype=bool)
        for r in self._rings:  # rings (a few per glyph), not robots
            # matplotlib's compiled crossing test: 5x the NumPy one (_inside_ring) on the rings of "SWARM".
            inside ^= _MplPath(r, closed=False).contains_points(pts)
        return inside

    def _sample(self, n, rng):
        # Rejection from the bounding box: exact, and seeded like any other draw.
        lo, hi = self.bounds()
        frac = self.area / float(np.prod(hi - lo))
        out, got = np.empty((n, 2)), 0
        while got < n:
            m = int(1.2 * (n - got) / frac) + 64
            cand = lo + (hi - lo) * rng.random((m, 2))
            keep = cand[self.contains(cand)][: n - got]
            out[got : got + keep.shape[0]] = keep
            got += keep.shape[0]
        return out

    def _moments(self, order):
        pts, wts = [], []
        for r, sg in zip(self._rings, self._signs):
            p, w = _ring_rule(r, order)
            pts.append(p)
            wts.append(sg * w)
        w = np.concatenate(wts)
        return weighted_moments(np.concatenate(pts), w / w.sum(), order)

    def bounds(self):
        allv = np.concatenate(self._rings)
        return allv.min(axis=0), allv.max(axis=0)


class Polygon(_Region):
    """Uniform distribution on a simple polygon (convex or not).

    Parameters
    ----------
    vertices : array_like, shape (m, 2)
        At least 3 vertices in order (either orientation; a repeated closing vertex is dropped).
        Edges must not touch or cross each other (checked).

    Notes
    -----
    Moments are exact: fan triangulation with signed areas and a collapsed Gauss rule per
    triangle (:func:`_ring_rule`). No built-in functional layout.
    """

    def __init__(self, vertices):
        v = _as_ring(vertices, "vertices")
        _check_simple(v, "vertices")
        v.setflags(write=False)
        self.vertices = v
        ccw = v if _signed_area(v) > 0 else v[::-1].copy()
        self._rings, self._signs = (ccw,), (1,)

    def __repr__(self):
        return f"Polygon({self.vertices.tolist()!r})"

    def __eq__(self, other):
        return type(other) is Polygon and np.array_equal(self.vertices, other.vertices)

    def __hash__(self):
        return hash(("Polygon", _array_digest(self.vertices)))


#: Font of :class:`Text` (bundled with matplotlib, so the outline is the same on every machine).
TEXT_FONT = "DejaVu Sans"


@dataclass(frozen=True, eq=True)
class Text(_Region):
    """Uniform distribution on the glyphs of a string (its filled outline).

    Parameters
    ----------
    text : str
        Non-blank string; its outline is matplotlib's ``TextPath`` in :data:`TEXT_FONT`, curves
        flattened to polygons (``Path.to_polygons``).
    center : (float, float), default (0, 0)
        Centre of the outline's bounding box.
    height : float, default 1
        Height of the outline's bounding box (length units; for capitals, the cap height).

    Notes
    -----
    The glyph rings are signed by their nesting depth (even: outline, odd: hole, as the
    even-odd fill rule); moments are the signed sum of the rings' exact polygon moments.
    """

    text: str = "T"
    center: Sequence[float] = (0.0, 0.0)
    height: float = 1.0

    def __post_init__(self):
        if not isinstance(self.text, str) or not self.text.strip():
            raise ValueError(f"text must be a non-blank string, got {self.text!r}")
        object.__setattr__(self, "center", tuple(check_point(self.center, "center").tolist()))
        object.__setattr__(self, "height", check_positive(self.height, "height"))
        from matplotlib.font_manager import FontProperties  # lazy: matplotlib costs ~0.3 s at import
        from matplotlib.textpath import TextPath

        rings = [
            np.asarray(r, dtype=float)
            for r in TextPath((0.0, 0.0), self.text, size=1.0, prop=FontProperties(family=TEXT_FONT)).to_polygons()
        ]
        rings = [r[:-1] if np.array_equal(r[0], r[-1]) else r for r in rings]
        rings = [r for r in rings if r.shape[0] >= 3 and abs(_signed_area(r)) > 0]
        if not rings:
            raise ValueError(f"text {self.text!r} has no filled glyph")
        allv = np.concatenate(rings)
        lo, hi = allv.min(axis=0), allv.max(axis=0)
        scale = self.height / (hi[1] - lo[1])
        mid = 0.5 * (lo + hi)
        rings = [np.asarray(self.center) + (r - mid) * scale for r in rings]
        rings = [r if _signed_area(r) > 0 else r[::-1].copy() for r in rings]
        # Nesting depth of each ring = number of other rings around one of its vertices.
        depth = [
            sum(bool(_inside_ring(r[:1], o)[0]) for k, o in enumerate(rings) if k != i) for i, r in enumerate(rings)
        ]
        object.__setattr__(self, "_rings", tuple(rings))
        object.__setattr__(self, "_signs", tuple(1 if d % 2 == 0 else -1 for d in depth))

    def __hash__(self):
        return hash((self.text, self.center, self.height))


IMAGE_DENSITIES = ("binary", "gray")


class Image(Pattern):
    """A density drawn as a picture: piecewise constant on the pixels of a grey-level image.

    Parameters
    ----------
    source : path-like or array_like
        An image file (read with Pillow, as grey levels; transparent pixels count as white) or
        an array (H, W) of darkness in [0, 1] (0 white, 1 black); row 0 is the top.
    extent : (xmin, xmax, ymin, ymax)
        The rectangle the picture covers (length units).
    threshold : float in [0, 1], default 0.5
        Pixels darker than this (``darkness >= threshold``) carry mass; the others none.
    density : {"binary", "gray"}, default "binary"
        ``"binary"``: uniform on the dark pixels; ``"gray"``: density proportional to darkness.

    Notes
    -----
    Moments are exact for the piecewise-constant density: per pixel, products of 1-D
    Gauss--Legendre integrals of x^a and y^b (``order // 2 + 1`` nodes, exact), summed as two
    matrix products. The functional layout is described in the module docstring.
    """

    def __init__(self, source, extent: Sequence[float], threshold: float = 0.5, density: str = "binary"):
        if isinstance(source, (str, os.PathLike)):
            from PIL import Image as _PILImage  # lazy: only image patterns need Pillow

            path = Path(source)
            try:
                with _PILImage.open(path) as im:
                    im = im.convert("RGBA")
                    white = _PILImage.new("RGBA", im.size, (255, 255, 255, 255))
                    grey = np.asarray(_PILImage.alpha_composite(white, im).convert("L"), dtype=float)
            except (OSError, ValueError) as exc:  # Pillow's UnidentifiedImageError is an OSError
                raise ValueError(f"{path}: not an image Pillow can read ({exc})") from None
            dark = 1.0 - grey / 255.0
            self.source = str(path)
        else:
            dark = check_finite_array(source, "source", ndim=2)
            if np.any(dark < 0) or np.any(dark > 1):
                raise ValueError("source must hold darkness values in [0, 1] (0 white, 1 black)")
            self.source = None
        ext = check_finite_array(extent, "extent", ndim=1)
        if ext.shape != (4,) or not (ext[1] > ext[0] and ext[3] > ext[2]):
            raise ValueError(
                f"extent must be [xmin, xmax, ymin, ymax] with xmax > xmin and ymax > ymin, got {ext.tolist()}"
            )
        if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) or not 0.0 <= threshold <= 1.0:
            raise ValueError(f"threshold must be a number in [0, 1], got {threshold!r}")
        if density not in IMAGE_DENSITIES:
            raise ValueError(f"density must be one of {IMAGE_DENSITIES}, got {density!r}")
        dark = np.array(dark, dtype=float)
        dark.setflags(write=False)
        self.darkness, self.extent = dark, tuple(ext.tolist())
        self.threshold, self.density = float(threshold), density
        mass = np.where(dark >= self.threshold, 1.0 if density == "binary" else dark, 0.0)
        if not mass.sum() > 0:
            raise ValueError(f"no pixel is darker than threshold {self.threshold} (the image carries no mass)")
        mass.setflags(write=False)
        self._mass = mass  # (H, W), unnormalized pixel weights

    def __repr__(self):
        h, w = self.darkness.shape
        return (
            f"Image(<{h}x{w} pixels, sha256 {_array_digest(self.darkness)}>, extent={list(self.extent)}, "
            f"threshold={self.threshold}, density={self.density!r})"
        )

    def __eq__(self, other):
        return (
            isinstance(other, Image)
            and self.extent == other.extent
            and self.threshold == other.threshold
            and self.density == other.density
            and np.array_equal(self.darkness, other.darkness)
        )

    def __hash__(self):
        return hash(("Image", _array_digest(self.darkness), self.extent, self.threshold, self.density))

    @property
    def pixel_size(self) -> tuple[float, float]:
        """(dx, dy) of one pixel."""
        h, w = self.darkness.shape
        x0, x1, y0, y1 = self.extent
        return (x1 - x0) / w, (y1 - y0) / h

    @property
    def area(self) -> float:
        """Area of the carrying pixels (``density="binary"``: the support of the uniform law)."""
        dx, dy = self.pixel_size
        return float(np.count_nonzero(self._mass) * dx * dy)

    def _edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Left pixel edges in x (W,) and bottom pixel edges in y (H,) (row 0 at the top)."""
        h, w = self.darkness.shape
        x0, _, _, y1 = self.extent
        dx, dy = self.pixel_size
        return x0 + dx * np.arange(w), y1 - dy * (np.arange(h) + 1)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Which of ``points`` (n, 2) lie on a carrying pixel, shape (n,) bool."""
        pts = check_finite_array(points, "points", shape_tail=(2,), ndim=2)
        h, w = self.darkness.shape
        x0, x1, y0, y1 = self.extent
        j = np.floor((pts[:, 0] - x0) / (x1 - x0) * w).astype(int)
        i = np.floor((y1 - pts[:, 1]) / (y1 - y0) * h).astype(int)
        ok = (j >= 0) & (j < w) & (i >= 0) & (i < h)
        out = np.zeros(pts.shape[0], dtype=bool)
        out[ok] = self._mass[i[ok], j[ok]] > 0
        return out

    def _sample(self, n, rng):
        p = self._mass.ravel() / self._mass.sum()
        k = rng.choice(p.size, size=n, p=p)
        i, j = np.divmod(k, self.darkness.shape[1])
        xl, yb = self._edges()
        dx, dy = self.pixel_size
        u = rng.random((n, 2))
        return np.column_stack([xl[j] + dx * u[:, 0], yb[i] + dy * u[:, 1]])

    def _moments(self, order):
        t, g = _gauss_legendre_01(order // 2 + 1)
        xl, yb = self._edges()
        dx, dy = self.pixel_size
        powers = np.arange(order + 1)
        # X[a, j] = (1/dx) int over pixel column j of x^a dx (likewise Y over rows): exact Gauss sums.
        X = np.einsum("k,jka->aj", g, (xl[:, None] + dx * t[None, :])[..., None] ** powers)
        Y = np.einsum("k,ika->ai", g, (yb[:, None] + dy * t[None, :])[..., None] ** powers)
        P = X @ self._mass.T @ Y.T  # P[a, b] = sum_ij mass_ij X[a, j] Y[b, i]
        k = multi_indices(order)
        return P[k[:, 0], k[:, 1]] / P[0, 0]

    def bounds(self):
        x0, x1, y0, y1 = self.extent
        return np.array([x0, y0]), np.array([x1, y1])

    def _layout(self, s, w):
        # s picks the pixel column by the cumulative column masses (along the longer side: x for
        # a square), w the pixel within that column by its cumulative masses; within a pixel the
        # density is uniform, so both quantiles are linear there and the map is measure preserving.
        x0, x1, y0, y1 = self.extent
        along_x = (x1 - x0) >= (y1 - y0)
        m = self._mass[::-1].T if along_x else self._mass[::-1]  # (along, across); rows bottom-up
        lo_a, hi_a, lo_c, hi_c = (x0, x1, y0, y1) if along_x else (y0, y1, x0, x1)
        col = m.sum(axis=1)
        cum = np.concatenate([[0.0], np.cumsum(col)]) / col.sum()
        j = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, col.size - 1)
        j = np.where(col[j] > 0, j, np.searchsorted(cum, s, side="left") - 1).clip(0, col.size - 1)
        frac_a = np.clip((s - cum[j]) / np.maximum(cum[j + 1] - cum[j], 1e-300), 0.0, 1.0)
        within = np.cumsum(m, axis=1)[j]  # (..., across): cumulative masses of the chosen columns
        target = w[..., None] * within[..., -1:]
        i = np.clip(np.sum(within <= target, axis=-1), 0, m.shape[1] - 1)
        below = np.take_along_axis(within, i[..., None], axis=-1)[..., 0] - m[j, i]
        frac_c = np.clip((w * within[..., -1] - below) / np.maximum(m[j, i], 1e-300), 0.0, 1.0)
        a = lo_a + (hi_a - lo_a) * (j + frac_a) / m.shape[0]
        c = lo_c + (hi_c - lo_c) * (i + frac_c) / m.shape[1]
        return np.stack([a, c] if along_x else [c, a], axis=-1)

    def layout_rule(self, n_s, n_w):
        # Gauss nodes inside each carrying column's block of s (the layout is linear in s there; a
        # rule over all of [0, 1] would skip columns), at least n_w per column so that x is
        # integrated to the same degree 2 n_w - 1 as y. Across, the layout is linear in w within a
        # column's run of carrying pixels: the rule is exact on binary images whose columns are
        # one run each, approximate otherwise (gray levels, columns crossing two strokes).
        n_s, n_w = check_positive_int(n_s, "n_s"), check_positive_int(n_w, "n_w")
        x0, x1, y0, y1 = self.extent
        m = self._mass[::-1].T if (x1 - x0) >= (y1 - y0) else self._mass[::-1]
        col = m.sum(axis=1)
        cum = np.concatenate([[0.0], np.cumsum(col)]) / col.sum()
        keep = np.flatnonzero(col > 0)
        per = max(n_w, -(-n_s // keep.size))
        t, wt = _gauss_legendre_01(per)
        u, wu = _gauss_legendre_01(n_w)
        width = (cum[keep + 1] - cum[keep])[:, None]
        s = (cum[keep][:, None] + width * t[None, :]).ravel()
        ws = (width * wt[None, :]).ravel()
        return np.repeat(s, u.size), np.tile(u, s.size), np.outer(ws, wu).ravel()


def _area_of(part: Pattern) -> float:
    """Area of an area pattern that is uniform on its support; ValueError for any other."""
    if isinstance(part, Disk):
        return float(np.pi * part.radius**2)
    if isinstance(part, Rectangle):
        return float(np.prod(np.subtract(part.upper, part.lower)))
    if isinstance(part, Image) and part.density != "binary":
        raise ValueError("a Union part that is an Image must have density='binary' (uniform on its dark pixels)")
    if isinstance(part, (_Region, Image, Union)):
        return part.area
    raise ValueError(
        f"Union parts must be uniform area patterns (Disk, Rectangle, Polygon, Text, binary Image, Union), "
        f"got {type(part).__name__}"
    )


def _contains(part: Pattern, pts: np.ndarray) -> np.ndarray:
    if isinstance(part, Disk):
        return np.sum((pts - np.asarray(part.center)) ** 2, axis=1) < part.radius**2
    if isinstance(part, Rectangle):
        return np.all((pts > np.asarray(part.lower)) & (pts < np.asarray(part.upper)), axis=1)
    return part.contains(pts)


#: Probe points per part of :func:`_overlap` (the shapes without a closed-form overlap test).
_OVERLAP_PROBES = 1 << 14


def _overlap(a: Pattern, b: Pattern) -> bool:
    """Whether two area parts share interior (boundaries may touch).

    Exact for Disk/Rectangle pairs; otherwise disjoint bounding boxes are exact and the rest is
    tested with :data:`_OVERLAP_PROBES` seeded sample points of each part inside the other (an
    overlap covering less than about 1e-3 of the smaller part can go unnoticed).
    """
    la, ha = a.bounds()
    lb, hb = b.bounds()
    if np.any(ha <= lb) or np.any(hb <= la):
        return False
    if isinstance(a, Rectangle) and isinstance(b, Rectangle):
        return True  # open boxes that overlap in both coordinates
    if isinstance(a, Disk) and isinstance(b, Disk):
        return float(np.hypot(*np.subtract(a.center, b.center))) < a.radius + b.radius
    if {type(a), type(b)} == {Disk, Rectangle}:
        d, r = (a, b) if isinstance(a, Disk) else (b, a)
        c = np.asarray(d.center)
        nearest = np.clip(c, r.lower, r.upper)
        return float(np.hypot(*(c - nearest))) < d.radius
    rng = np.random.default_rng(0)
    return bool(
        np.any(_contains(b, a.sample(_OVERLAP_PROBES, rng))) or np.any(_contains(a, b.sample(_OVERLAP_PROBES, rng)))
    )


@dataclass(frozen=True, init=False)
class Union(Mixture):
    """Uniform distribution on the union of disjoint area parts: a :class:`Mixture` weighted by area.

    Parameters
    ----------
    parts : sequence of Pattern
        Uniform area patterns (Disk, Rectangle, Polygon, Text, binary Image, Union) whose
        interiors do not overlap (boundaries may touch); overlapping parts are a ValueError
        (see :func:`_overlap` for how it is checked). The functional layout is the Mixture's
        (blocks of s by area, each part laid out by its own layout).
    """

    def __init__(self, parts: Sequence[Pattern]):
        parts = tuple(parts)
        if len(parts) == 0:
            raise ValueError("parts must hold at least one Pattern")
        for p in parts:
            if not isinstance(p, Pattern):
                raise TypeError(f"parts must be Pattern instances, got {type(p).__name__}")
        areas = np.array([_area_of(p) for p in parts])
        for i in range(len(parts)):  # pairs of parts (a handful), not robots
            for j in range(i + 1, len(parts)):
                if _overlap(parts[i], parts[j]):
                    raise ValueError(
                        f"parts[{i}] and parts[{j}] overlap: a Union needs disjoint parts "
                        "(use Mixture(parts, weights) for a weighted mixture that may overlap)"
                    )
        object.__setattr__(self, "components", parts)
        object.__setattr__(self, "weights", tuple((areas / areas.sum()).tolist()))
        Mixture.__post_init__(self)

    @property
    def parts(self) -> tuple:
        return self.components

    @property
    def area(self) -> float:
        """Total area of the parts."""
        return float(sum(_area_of(p) for p in self.components))

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Which of ``points`` (n, 2) lie in some part, shape (n,) bool."""
        pts = check_finite_array(points, "points", shape_tail=(2,), ndim=2)
        out = np.zeros(pts.shape[0], dtype=bool)
        for p in self.components:
            out |= _contains(p, pts)
        return out

    def __repr__(self):
        return f"Union({list(self.components)!r})"
