"""The swarm of eq. (1): its initial pattern, parameter laws and how beta couples to position.

The paper leaves two things open that change which patterns are reachable; momentctl fixes
them here, explicitly:

* **Initial headings** default to 0 for every robot (``heading=0.0``); any law may be given,
  e.g. ``Uniform(-pi, pi)`` for randomly oriented robots.
* **Coupling of beta and position.** ``"independent"`` (default): a robot's factor beta is
  drawn independently of its initial position. ``"monotone"``: the paper's ``X_0(beta)`` read
  literally, position a monotone function of beta along a curve pattern's parameter,
  ``X_0 = curve(F_beta(beta))`` (only for curve patterns: Circle, Segment).

With independent coupling every robot ends at ``X_0 + D(beta, theta_0)`` whatever the
controls, so the final pattern is the initial one convolved with the law of the displacement;
the comparison layer's reachability bound rests on that.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ._validation import check_positive_int
from .distributions import ScalarLaw, Uniform, as_law
from .moments import convolve_moments, weighted_moments
from .patterns import Pattern

__all__ = ["Swarm", "Robots", "QuadratureEnsemble", "COUPLINGS"]

COUPLINGS = ("independent", "monotone")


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

    def subset(self, idx) -> "Robots":
        return Robots(self.states[..., idx, :], self.beta[..., idx])


@dataclass(frozen=True)
class QuadratureEnsemble:
    """Virtual robots and weights that integrate exactly-enough over the infinite swarm.

    With independent coupling the virtual robots start at the origin (they carry the
    displacement D) and their weighted moments are convolved with the initial pattern's exact
    moments; with monotone coupling they start at their real positions and ``initial`` is None.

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
        return convolve_moments(self.initial.moments(order), m, order)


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
    coupling : {"independent", "monotone"}, default "independent"
        See the module docstring.
    """

    initial: Pattern
    beta: ScalarLaw = Uniform(0.8, 1.2)
    heading: ScalarLaw | float = 0.0
    coupling: Literal["independent", "monotone"] = "independent"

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
        if self.coupling == "monotone":
            if not self.initial.is_curve:
                raise ValueError(f"monotone coupling needs a curve initial pattern (Circle, Segment), got {type(self.initial).__name__}")
            if not self.beta.continuous or not self.beta.high > self.beta.low:
                raise ValueError("monotone coupling needs a continuous beta law with low < high (Uniform, TruncatedNormal)")

    def sample(self, n: int, rng: np.random.Generator) -> Robots:
        """Draw ``n`` robots: states (n, 3), beta (n,)."""
        n = check_positive_int(n, "n")
        beta = self.beta.sample(n, rng)
        if self.coupling == "independent":
            pos = self.initial.sample(n, rng)
        else:
            pos = self.initial.curve(self.beta.cdf(beta))
        theta = self.heading.sample(n, rng)
        return Robots(np.column_stack([pos, theta]), beta)

    def quadrature(self, n_nodes: int = 16, n_heading_nodes: int = 16) -> QuadratureEnsemble:
        """Quadrature ensemble over beta (and the heading, when it is not fixed).

        Parameters
        ----------
        n_nodes : int, default 16
            Nodes over beta (monotone coupling: over the curve parameter).
        n_heading_nodes : int, default 16
            Nodes over a non-degenerate heading law (ignored for a fixed heading).
        """
        n_nodes = check_positive_int(n_nodes, "n_nodes")
        th, wth = self.heading.quadrature(check_positive_int(n_heading_nodes, "n_heading_nodes"))
        if self.coupling == "independent":
            b, wb = self.beta.quadrature(n_nodes)
            pos = np.zeros((b.size, 2))
            initial = self.initial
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
