"""Laws of scalar robot parameters: the wheel-radius factor beta and the initial heading.

Each law samples with a seeded generator and provides a quadrature rule (nodes, weights) that
integrates smooth functions of the parameter with exponential accuracy; the infinite-swarm
moments and the optimal-control solver integrate over the law with it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from ._validation import check_finite_array, check_positive, check_positive_int

__all__ = ["ScalarLaw", "Uniform", "TruncatedNormal", "ScaledBeta", "Discrete", "Fixed", "as_law"]


class ScalarLaw(ABC):
    """A probability law on a bounded interval ``[low, high]``."""

    low: float
    high: float
    #: Laws with a density; only these support the monotone beta coupling (which needs ppf).
    continuous: bool = True

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` independent draws, shape (n,)."""
        n = check_positive_int(n, "n")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        return self._sample(n, rng)

    def quadrature(self, n_nodes: int) -> tuple[np.ndarray, np.ndarray]:
        """Nodes (shape (q,)) and positive weights summing to 1 (shape (q,))."""
        return self._quadrature(check_positive_int(n_nodes, "n_nodes"))

    def ppf(self, q: np.ndarray) -> np.ndarray:
        """Quantile function on [0, 1]."""
        raise ValueError(f"{type(self).__name__} has no continuous quantile function")

    def cdf(self, x: np.ndarray) -> np.ndarray:
        raise ValueError(f"{type(self).__name__} has no continuous distribution function")

    def mean(self) -> float:
        nodes, w = self.quadrature(32)
        return float(np.dot(nodes, w))

    @abstractmethod
    def _sample(self, n: int, rng: np.random.Generator) -> np.ndarray: ...

    @abstractmethod
    def _quadrature(self, n_nodes: int) -> tuple[np.ndarray, np.ndarray]: ...


@lru_cache(maxsize=64)
def leggauss(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``numpy.polynomial.legendre.leggauss(n)`` (nodes and weights on [-1, 1], shape (n,) each), computed once
    per ``n`` and returned read-only: the randomized training episodes build a quadrature per episode."""
    x, w = np.polynomial.legendre.leggauss(int(n))
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


def _gauss_legendre(low: float, high: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = leggauss(n)
    return low + (high - low) * 0.5 * (x + 1.0), 0.5 * w


@dataclass(frozen=True)
class Uniform(ScalarLaw):
    """Uniform law on ``[low, high]`` (the paper's beta ~ U[0.8, 1.2]).

    A uniform law over a full turn (``high - low = 2 pi``, a random heading) uses the
    trapezoidal rule, which is spectrally accurate for periodic integrands.
    """

    low: float = 0.8
    high: float = 1.2

    def __post_init__(self):
        lo, hi = float(self.low), float(self.high)
        if not (np.isfinite(lo) and np.isfinite(hi)) or hi < lo:
            raise ValueError(f"Uniform needs finite low <= high, got low={self.low}, high={self.high}")
        object.__setattr__(self, "low", lo)
        object.__setattr__(self, "high", hi)

    @property
    def _periodic(self) -> bool:
        return bool(np.isclose(self.high - self.low, 2 * np.pi))

    def _sample(self, n, rng):
        return self.low + (self.high - self.low) * rng.random(n)

    def _quadrature(self, n):
        if self.high == self.low:
            return np.array([self.low]), np.array([1.0])
        if self._periodic:
            return self.low + (self.high - self.low) * np.arange(n) / n, np.full(n, 1.0 / n)
        return _gauss_legendre(self.low, self.high, n)

    def ppf(self, q):
        return self.low + (self.high - self.low) * np.asarray(q, dtype=float)

    def cdf(self, x):
        x = np.asarray(x, dtype=float)
        if self.high == self.low:  # a point mass: a step, not 0/0
            return (x >= self.low).astype(float)
        return np.clip((x - self.low) / (self.high - self.low), 0.0, 1.0)


@dataclass(frozen=True)
class TruncatedNormal(ScalarLaw):
    """Normal law ``N(mean, std^2)`` restricted to ``[low, high]`` (a skewed shift if mean is off-centre)."""

    loc: float = 1.0
    std: float = 0.1
    low: float = 0.8
    high: float = 1.2

    def __post_init__(self):
        check_positive(self.std, "std")
        if not np.isfinite(self.loc):
            raise ValueError(f"loc must be a finite number, got {self.loc}")
        if not (np.isfinite(self.low) and np.isfinite(self.high)) or self.high <= self.low:
            raise ValueError(f"TruncatedNormal needs finite low < high, got low={self.low}, high={self.high}")
        from scipy import stats  # lazy: scipy.stats costs ~1 s at import

        object.__setattr__(
            self,
            "_dist",
            stats.truncnorm(
                (self.low - self.loc) / self.std, (self.high - self.loc) / self.std, loc=self.loc, scale=self.std
            ),
        )

    def _sample(self, n, rng):
        return self._dist.ppf(rng.random(n))

    def _quadrature(self, n):
        # Gauss-Legendre against the (smooth) density: exponential convergence.
        x, w = _gauss_legendre(self.low, self.high, n)
        w = w * self._dist.pdf(x)
        return x, w / w.sum()

    def ppf(self, q):
        return self._dist.ppf(np.asarray(q, dtype=float))

    def cdf(self, x):
        return self._dist.cdf(np.asarray(x, dtype=float))


@dataclass(frozen=True)
class ScaledBeta(ScalarLaw):
    """Beta(a, b) law stretched onto ``[low, high]``: ``low + (high - low) B`` with ``B ~ Beta(a, b)``.

    The quadrature is Gauss--Jacobi for the weight ``(1 - t)^(b-1) (1 + t)^(a-1)``: exact against
    the density itself, also where it is singular at an end (``a < 1`` or ``b < 1``).
    """

    a: float = 2.0
    b: float = 2.0
    low: float = 0.8
    high: float = 1.2

    def __post_init__(self):
        check_positive(self.a, "a")
        check_positive(self.b, "b")
        if not (np.isfinite(self.low) and np.isfinite(self.high)) or self.high <= self.low:
            raise ValueError(f"ScaledBeta needs finite low < high, got low={self.low}, high={self.high}")
        for f in ("a", "b", "low", "high"):
            object.__setattr__(self, f, float(getattr(self, f)))
        from scipy import stats  # lazy: scipy.stats costs ~1 s at import

        object.__setattr__(self, "_dist", stats.beta(self.a, self.b, loc=self.low, scale=self.high - self.low))

    def _sample(self, n, rng):
        return self._dist.ppf(rng.random(n))

    def _quadrature(self, n):
        from scipy.special import roots_jacobi

        t, w = roots_jacobi(n, self.b - 1.0, self.a - 1.0)
        return self.low + (self.high - self.low) * 0.5 * (t + 1.0), w / w.sum()

    def ppf(self, q):
        return self._dist.ppf(np.asarray(q, dtype=float))

    def cdf(self, x):
        return self._dist.cdf(np.asarray(x, dtype=float))


@dataclass(frozen=True)
class Discrete(ScalarLaw):
    """Finitely many values with probabilities (e.g. a batch of robots of known factors)."""

    values: Sequence[float] = (1.0,)
    probs: Sequence[float] | None = None
    continuous = False

    def __post_init__(self):
        vals = check_finite_array(self.values, "values", ndim=1)
        if vals.size == 0:
            raise ValueError("values must hold at least one value")
        p = (
            np.full(vals.size, 1.0 / vals.size)
            if self.probs is None
            else check_finite_array(self.probs, "probs", ndim=1)
        )
        if p.shape != vals.shape or np.any(p < 0) or not np.isclose(p.sum(), 1.0, rtol=0.0, atol=1e-12):
            raise ValueError(f"probs must be {vals.size} non-negative numbers summing to 1")
        object.__setattr__(self, "values", tuple(vals.tolist()))
        object.__setattr__(self, "probs", tuple(p.tolist()))
        object.__setattr__(self, "low", float(vals.min()))
        object.__setattr__(self, "high", float(vals.max()))

    def _sample(self, n, rng):
        return rng.choice(np.asarray(self.values), size=n, p=np.asarray(self.probs))

    def _quadrature(self, n):
        # Exact for any integrand: the law's own atoms.
        return np.asarray(self.values, dtype=float), np.asarray(self.probs, dtype=float)


@dataclass(frozen=True)
class Fixed(ScalarLaw):
    """A point mass: every robot has the same value (default initial heading 0)."""

    value: float = 0.0
    continuous = False

    def __post_init__(self):
        if not np.isfinite(float(self.value)):
            raise ValueError(f"value must be finite, got {self.value}")
        object.__setattr__(self, "value", float(self.value))
        object.__setattr__(self, "low", float(self.value))
        object.__setattr__(self, "high", float(self.value))

    def _sample(self, n, rng):
        return np.full(n, self.value)

    def _quadrature(self, n):
        return np.array([self.value]), np.array([1.0])


def as_law(x: Any, name: str) -> ScalarLaw:
    """A number becomes :class:`Fixed`; a law passes through; anything else is a TypeError."""
    if isinstance(x, ScalarLaw):
        return x
    if isinstance(x, (int, float, np.floating, np.integer)) and not isinstance(x, bool):
        return Fixed(float(x))
    raise TypeError(
        f"{name} must be a number or a momentctl.distributions law (Uniform, TruncatedNormal, Discrete, Fixed), got {type(x).__name__}"
    )
