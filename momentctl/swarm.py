"""The swarm of eq. (1): its initial pattern, parameter laws and how beta couples to position.

The paper leaves two things open that change which patterns are reachable; momentctl fixes
them here, explicitly:

* **Initial headings** default to 0 for every robot (``heading=0.0``); any law may be given,
  e.g. ``Uniform(-pi, pi)`` for randomly oriented robots.
* **Coupling of beta and position.** ``"independent"`` (default): a robot's factor beta is
  drawn independently of its initial position. ``"functional"``: the paper's ``X_0(beta)``
  (Sec. II, ``mu_0 = (X_0)_# lambda``) read literally for every pattern: a robot's initial
  position is ``layout(F_beta(beta), w)`` with ``w`` uniform on [0, 1] and independent of beta
  (the hidden coordinate an area pattern needs; a curve ignores it), where ``layout`` is the
  pattern's documented measure-preserving layout (:meth:`momentctl.patterns.Pattern.layout`) or
  a user's callable ``layout(s, w) -> (..., 2)`` (checked against the pattern's exact moments).
  ``"monotone"`` is the curve case kept under its old name (Circle, Segment; identical
  positions, nodes and results to ``"functional"`` on a curve).

With independent coupling every robot ends at ``X_0 + D(beta, theta_0)`` whatever the
controls, so the final pattern is the initial one convolved with the law of the displacement;
the comparison layer's reachability bound rests on that.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np

from ._validation import check_positive_int
from .distributions import ScalarLaw, Uniform, as_law
from .moments import convolve_moments, weighted_moments
from .patterns import Pattern

__all__ = ["Swarm", "Robots", "QuadratureEnsemble", "COUPLINGS", "check_layout"]

COUPLINGS = ("independent", "functional", "monotone")

#: Order, grid sizes (s, w) and tolerance of :func:`check_layout` (a midpoint grid over (s, w)).
_CHECK_ORDER, _CHECK_GRID, _CHECK_RTOL = 4, (2048, 64), 2e-3


def check_layout(
    layout: Callable,
    pattern: Pattern,
    *,
    order: int = _CHECK_ORDER,
    grid: tuple[int, int] = _CHECK_GRID,
    rtol: float = _CHECK_RTOL,
) -> float:
    """Check that ``layout(s, w)`` pushes the uniform law on [0, 1]^2 onto ``pattern``.

    The moments up to ``order`` of the layout on a ``grid x grid`` midpoint rule are compared with
    the pattern's exact moments, each scaled by the pattern's extent: a wrong layout (a wrong
    marginal, a missing conditional spread) is refused.

    Returns
    -------
    float
        The largest scaled moment error.

    Raises
    ------
    TypeError
        ``layout`` is not callable.
    ValueError
        Wrong output shape, non-finite points, or moments off by more than ``rtol``.
    """
    from .moments import multi_indices

    if not callable(layout):
        raise TypeError(f"layout must be a callable (s, w) -> points (..., 2), got {type(layout).__name__}")
    ts, tw = ((np.arange(g) + 0.5) / g for g in grid)
    s, w = np.repeat(ts, tw.size), np.tile(tw, ts.size)
    pts = np.asarray(layout(s, w), dtype=float)
    if pts.shape != (s.size, 2):
        raise ValueError(f"layout(s, w) must return shape (n, 2) for s, w of shape (n,), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("layout(s, w) returned non-finite points")
    exact = pattern.moments(order)
    got = weighted_moments(pts, np.full(s.size, 1.0 / s.size), order)
    lo, hi = pattern.bounds() if _has_bounds(pattern) else (pts.min(axis=0), pts.max(axis=0))
    scale = max(float(np.max(np.abs(np.concatenate([lo, hi])))), float(np.max(hi - lo)), 1e-12)
    err = float(np.max(np.abs(got - exact) / scale ** multi_indices(order).sum(axis=1)))
    if not err <= rtol:
        raise ValueError(
            f"layout does not map the uniform (s, w) onto the initial pattern {pattern!r}: its moments up to order "
            f"{order} differ from the exact ones by {err:.3g} (scaled; tolerance {rtol}); a functional layout "
            "must be measure preserving"
        )
    return err


@lru_cache(maxsize=64)
def _check_layout_cached(layout: Callable, pattern: Pattern) -> None:
    check_layout(layout, pattern)  # (a refusal raises, and lru_cache stores only returns: refused stays refused)


def _check_layout_once(layout: Callable, pattern: Pattern) -> None:
    """:func:`check_layout`, skipped for a (layout, pattern) pair it already accepted in this process.

    Why: a swarm is rebuilt with another beta law for every domain-randomized training episode
    (``dataclasses.replace``), and the 131 072-point check cost 17 ms each time -- a third of a robust
    PPO training under the functional reading (benchmarks/results/rl.md). The check depends on the layout and
    the pattern only, not on beta (layouts are taken to be pure functions)."""
    try:
        hash((layout, pattern))
    except TypeError:  # an unhashable layout: always checked
        check_layout(layout, pattern)
        return
    _check_layout_cached(layout, pattern)


def _has_bounds(pattern: Pattern) -> bool:
    try:
        pattern.bounds()
        return True
    except NotImplementedError:
        return False


@dataclass(frozen=True)
class Robots:
    """A finite set of robots.

    Attributes
    ----------
    states : ndarray, shape (n, 3)
        ``[x, y, theta]`` per robot (length units of the pattern, radians).
    beta : ndarray, shape (n,)
        Wheel-radius factors.
    """

    states: np.ndarray
    beta: np.ndarray

    @property
    def positions(self) -> np.ndarray:
        """Shape (n, 2)."""
        return self.states[..., :2]

    @property
    def n(self) -> int:
        return self.beta.shape[-1]

    def subset(self, idx) -> Robots:
        return Robots(self.states[..., idx, :], self.beta[..., idx])


@dataclass(frozen=True)
class QuadratureEnsemble:
    """Virtual robots and weights that integrate exactly-enough over the infinite swarm.

    With independent coupling the virtual robots start at the origin (they carry the
    displacement D) and their weighted moments are convolved with the initial pattern's exact
    moments; with functional (or monotone) coupling they start at their real layout positions
    and ``initial`` is None.

    Attributes
    ----------
    states0 : ndarray, shape (q, 3)
    beta : ndarray, shape (q,)
    weights : ndarray, shape (q,)
    initial : Pattern or None
    """

    states0: np.ndarray
    beta: np.ndarray
    weights: np.ndarray
    initial: Pattern | None

    @property
    def n_nodes(self) -> int:
        return self.beta.size

    def moments(self, positions: np.ndarray, order: int) -> np.ndarray:
        """Moments of the infinite swarm from virtual-robot positions (..., q, 2) -> (..., K)."""
        m = weighted_moments(positions, self.weights, order)
        if self.initial is None:
            return m
        return convolve_moments(self.initial_moments(order), m, order)

    def initial_moments(self, order: int) -> np.ndarray:
        """The initial pattern's exact moments ``(K,)`` (read-only), computed once per order: the
        training environments convolve with them at every step (measured: a third of the ensemble's
        moment time, benchmarks/results/rl.md, training speed)."""
        cache = self.__dict__.setdefault("_initial_moments", {})
        m = cache.get(order)
        if m is None:
            m = np.array(self.initial.moments(order), dtype=float)
            m.setflags(write=False)
            cache[order] = m
        return m


@dataclass(frozen=True)
class Swarm:
    """An ensemble of unicycles (eq. (1)) sharing broadcast controls.

    Parameters
    ----------
    initial : Pattern
        Law of the initial positions.
    beta : ScalarLaw, default Uniform(0.8, 1.2)
        Law of the wheel-radius factor; its support must lie in (0, inf).
    heading : ScalarLaw or float, default 0.0
        Law of the initial heading (radians); a number means every robot starts so.
    coupling : {"independent", "functional", "monotone"}, default "independent"
        See the module docstring.
    layout : callable (s, w) -> (..., 2), optional
        Functional coupling only: a user's measure-preserving layout instead of the pattern's
        own (validated by :func:`check_layout` at construction), e.g.
        ``Disk.rotated_layout(angle)``. Its quadrature is tensor Gauss--Legendre over (s, w)
        unless it has a ``layout_rule(n_s, n_w)`` method.
    """

    initial: Pattern
    beta: ScalarLaw = Uniform(0.8, 1.2)
    heading: ScalarLaw | float = 0.0
    coupling: Literal["independent", "functional", "monotone"] = "independent"
    layout: Callable | None = None

    def __post_init__(self):
        if not isinstance(self.initial, Pattern):
            raise TypeError(f"initial must be a Pattern, got {type(self.initial).__name__}")
        if not isinstance(self.beta, ScalarLaw):
            raise TypeError(f"beta must be a ScalarLaw (e.g. Uniform(0.8, 1.2)), got {type(self.beta).__name__}")
        if not self.beta.low > 0:
            raise ValueError(f"beta's support must lie in (0, inf); got [{self.beta.low}, {self.beta.high}]")
        object.__setattr__(self, "heading", as_law(self.heading, "heading"))
        if self.coupling not in COUPLINGS:
            raise ValueError(f"coupling must be one of {COUPLINGS}, got {self.coupling!r}")
        if self.coupling == "monotone" and not self.initial.is_curve:
            raise ValueError(
                f"monotone coupling needs a curve initial pattern (Circle, Segment), got {type(self.initial).__name__}; "
                "coupling='functional' covers every pattern"
            )
        if self.coupling != "independent":
            if not self.beta.continuous or not self.beta.high > self.beta.low:
                raise ValueError(
                    f"{self.coupling} coupling needs a continuous beta law with low < high (Uniform, TruncatedNormal)"
                )
        if self.layout is not None:
            if self.coupling != "functional":
                raise ValueError(f"layout applies to coupling='functional' only, got coupling={self.coupling!r}")
            _check_layout_once(self.layout, self.initial)
        elif self.coupling == "functional":
            self.initial.layout(np.array([0.5]), np.array([0.5]))  # a pattern without a layout fails here, clearly

    @property
    def is_functional(self) -> bool:
        """True when position is a function of beta (coupling ``"functional"`` or ``"monotone"``)."""
        return self.coupling != "independent"

    def positions_of(self, s: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Layout positions for layout coordinates ``s`` (= F_beta(beta)) and ``w``, shape s.shape + (2,)."""
        if self.layout is not None:
            s, w = np.broadcast_arrays(np.asarray(s, float), np.asarray(w, float))
            return np.asarray(self.layout(s.ravel(), w.ravel()), dtype=float).reshape(s.shape + (2,))
        return self.initial.layout(s, w)

    def sample(self, n: int, rng: np.random.Generator) -> Robots:
        """Draw ``n`` robots: states (n, 3), beta (n,)."""
        n = check_positive_int(n, "n")
        beta = self.beta.sample(n, rng)
        if self.coupling == "independent":
            pos = self.initial.sample(n, rng)
        elif self.coupling == "monotone" or (self.initial.is_curve and self.layout is None):
            pos = self.initial.curve(self.beta.cdf(beta))  # no w drawn: the curve case's stream is unchanged
        else:
            pos = self.positions_of(self.beta.cdf(beta), rng.random(n))
        theta = self.heading.sample(n, rng)
        return Robots(np.column_stack([pos, theta]), beta)

    def quadrature(self, n_nodes: int = 16, n_heading_nodes: int = 16, n_cross_nodes: int = 4) -> QuadratureEnsemble:
        """Quadrature ensemble over beta (and the heading, when it is not fixed).

        Parameters
        ----------
        n_nodes : int, default 16
            Nodes over beta (functional coupling: over the layout coordinate s = F_beta(beta);
            a Mixture gets n_nodes per component).
        n_heading_nodes : int, default 16
            Nodes over a non-degenerate heading law (ignored for a fixed heading).
        n_cross_nodes : int, default 4
            Functional coupling on an area pattern: Gauss nodes over the hidden coordinate w.
            Positions are affine in w along a chord and the displacement does not depend on w,
            so ``n`` nodes integrate moments up to order ``2 n - 1`` exactly (4: order 7).

        Returns
        -------
        QuadratureEnsemble
            Tensor product, beta-major (s-major), heading-minor.
        """
        n_nodes = check_positive_int(n_nodes, "n_nodes")
        th, wth = self.heading.quadrature(check_positive_int(n_heading_nodes, "n_heading_nodes"))
        n_cross_nodes = check_positive_int(n_cross_nodes, "n_cross_nodes")
        if self.coupling == "independent":
            b, wb = self.beta.quadrature(n_nodes)
            pos = np.zeros((b.size, 2))
            initial = self.initial
        elif not (self.coupling == "monotone" or (self.initial.is_curve and self.layout is None)):
            if self.layout is not None and hasattr(self.layout, "layout_rule"):
                s, w, wb = self.layout.layout_rule(n_nodes, n_cross_nodes)  # the layout's own rule (RotatedLayout)
            elif self.layout is not None:
                t, wt = np.polynomial.legendre.leggauss(n_nodes)
                u, wu = np.polynomial.legendre.leggauss(n_cross_nodes)
                s, w = np.repeat(0.5 * (t + 1), u.size), np.tile(0.5 * (u + 1), t.size)
                wb = np.outer(0.5 * wt, 0.5 * wu).ravel()
            else:
                s, w, wb = self.initial.layout_rule(n_nodes, n_cross_nodes)
            b = self.beta.ppf(s)
            pos = self.positions_of(s, w)
            initial = None
        else:
            x, wb = np.polynomial.legendre.leggauss(n_nodes)
            s = 0.5 * (x + 1.0)
            wb = 0.5 * wb
            b = self.beta.ppf(s)
            pos = self.initial.curve(s)
            initial = None
        # Tensor product: beta-major, heading-minor.
        B = np.repeat(b, th.size)
        P = np.repeat(pos, th.size, axis=0)
        TH = np.tile(th, b.size)
        W = np.outer(wb, wth).ravel()
        return QuadratureEnsemble(np.column_stack([P, TH]), B, W, initial)
