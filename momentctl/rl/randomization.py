"""Domain randomization of the learners' training episodes: one family, shared by PPO and APG.

Each training episode draws, from the environment's seeded generator, BEFORE its robots:

- a law of the robots' factor beta from a family of rescaled symmetric Beta laws,
  ``beta = c + h (2 B - 1)`` with ``B ~ Beta(a, a)``, ``c ~ U(center)``, ``h ~ U(half_width)``
  (:class:`ScaledBeta`); the tracked robots AND the infinite swarm the reward scores (its
  quadrature nodes are the law's quantiles) follow that law;
- a measurement-noise std ``~ U(measurement_noise)`` (Gaussian noise on every tracked position
  the policy observes, fresh each step);
- an actuation-noise relative std ``~ U(actuation_noise)`` (robot ``i`` receives
  ``u (1 + eps_i)``, ``v (1 + eps_i')``, fresh each step, as in
  :func:`momentctl.controllers.run_closed_loop`; the infinite swarm's nodes get the noiseless
  input).

The family is documented, and it deliberately does NOT contain the comparison's robustness
laws (``beta-wide`` = U(0.7, 1.3), ``beta-skewed`` = TruncatedNormal(1.1, 0.08) on [0.8, 1.2],
nor the task's own U(0.8, 1.2)): a Beta(2, 2) law is neither uniform nor a truncated normal.
Its default ranges cover their kind: means 0.9..1.15 (skewed: 1.09) and standard deviations
``h / sqrt(2 a + 1)`` = 0.045..0.18 (wide: 0.17, skewed: 0.07, nominal: 0.115). Noise stds are
drawn from continuous ranges [0, 0.15], so the scenarios' 0.1 has probability zero.

The robust warm start's second plan (:func:`momentctl.rl.robust.wide_plan`) is planned for the
family's widest law at the design mean, ``ScaledBeta(mu0, half_width[1])`` (std 0.179 by
default): a member of the family, not beta-wide's U(0.7, 1.3).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import betainc, betaincinv

from ..distributions import ScalarLaw, TruncatedNormal, Uniform, leggauss

__all__ = ["ScaledBeta", "DomainRandomization", "EpisodeDraw", "as_randomization", "APG_FAMILY", "LAW_KINDS"]


@dataclass(frozen=True)
class ScaledBeta(ScalarLaw):
    """``center + half_width (2 B - 1)`` with ``B ~ Beta(a, a)``: a symmetric bell on ``[center -+ half_width]``."""

    center: float
    half_width: float
    a: float = 2.0

    def __post_init__(self):
        c, h, a = float(self.center), float(self.half_width), float(self.a)
        if not (np.isfinite(c) and np.isfinite(h) and h >= 0 and np.isfinite(a) and a > 0):
            raise ValueError(
                f"ScaledBeta needs finite center, half_width >= 0 and a > 0, got {self.center}, "
                f"{self.half_width}, {self.a}"
            )
        if not c - h > 0:
            raise ValueError(f"ScaledBeta's support [{c - h}, {c + h}] must lie in (0, inf)")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "half_width", h)
        object.__setattr__(self, "a", a)

    @property
    def low(self) -> float:  # type: ignore[override]
        return self.center - self.half_width

    @property
    def high(self) -> float:  # type: ignore[override]
        return self.center + self.half_width

    def _sample(self, n, rng):
        return self.center + self.half_width * (2.0 * rng.beta(self.a, self.a, n) - 1.0)

    def ppf(self, q):
        return self.center + self.half_width * (2.0 * betaincinv(self.a, self.a, np.asarray(q, dtype=float)) - 1.0)

    def cdf(self, x):
        z = np.clip((np.asarray(x, dtype=float) - self.low) / (2.0 * self.half_width), 0.0, 1.0)
        return betainc(self.a, self.a, z)

    def _quadrature(self, n):
        # Gauss-Legendre in quantile space: the same weights as the task's uniform law's nodes,
        # so a randomized infinite swarm only changes the nodes' beta.
        x, w = leggauss(n)
        return self.ppf(0.5 * (x + 1.0)), 0.5 * w


@dataclass(frozen=True)
class EpisodeDraw:
    """One episode's randomization: beta law, measurement-noise std, actuation-noise relative std."""

    beta: ScalarLaw
    measurement_noise: float
    actuation_noise: float


def _check_range(name: str, r) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in r)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a (low, high) pair of numbers, got {r!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo <= hi):
        raise ValueError(f"{name} must satisfy 0 <= low <= high < inf, got {r!r}")
    return lo, hi


#: How a family draws its beta laws: ``"scaled-beta"`` (:class:`ScaledBeta`, PPO's episodes: their quadrature
#: nodes share the task's weights) or ``"uniform-truncnormal"`` (Uniform and TruncatedNormal laws, APG's family).
LAW_KINDS = ("scaled-beta", "uniform-truncnormal")


@dataclass(frozen=True)
class DomainRandomization:
    """The documented family of randomized training episodes (see the module docstring), shared by PPO and APG.

    Parameters
    ----------
    center : (float, float), default (0.9, 1.15)
        Range of the beta law's center ``c``.
    half_width : (float, float), default (0.1, 0.4)
        Range of its half-width ``h`` (support ``[c - h, c + h]``, must stay > 0).
    shape : float, default 2.0
        ``a`` of the symmetric Beta(a, a) (2: a smooth bell; 1 would be uniform, excluded).
    measurement_noise : (float, float), default (0.0, 0.15)
        Range of the std of the position noise the policy observes (pattern length units).
    actuation_noise : (float, float), default (0.0, 0.15)
        Range of the relative std of per-robot, per-step noise on (u, v) (PPO only).
    laws : {"scaled-beta", "uniform-truncnormal"}, default "scaled-beta"
        The kind of beta law drawn (:data:`LAW_KINDS`). ``"uniform-truncnormal"`` (APG only): with
        probability ``truncnormal_fraction`` a ``TruncatedNormal(loc, std)`` on ``[c - h, c + h]``,
        ``loc ~ U(c - h, c + h)``, ``std ~ U(std)``, otherwise ``Uniform(c - h, c + h)``.
    std : (float, float), default (0.04, 0.2)
        Range of the truncated normals' std (``"uniform-truncnormal"``).
    truncnormal_fraction : float, default 0.5
    nominal_fraction : float, default 0.0
        Fraction of the episodes that keep the task's own law (APG only).
    pool : int, default 64
        Distinct laws drawn once per training (APG: episodes pick from them; tracked robots stay
        fresh every episode). PPO draws a fresh law every episode.
    """

    center: tuple[float, float] = (0.9, 1.15)
    half_width: tuple[float, float] = (0.1, 0.4)
    shape: float = 2.0
    measurement_noise: tuple[float, float] = (0.0, 0.15)
    actuation_noise: tuple[float, float] = (0.0, 0.15)
    laws: str = "scaled-beta"
    std: tuple[float, float] = (0.04, 0.2)
    truncnormal_fraction: float = 0.5
    nominal_fraction: float = 0.0
    pool: int = 64

    def __post_init__(self):
        for f in ("center", "half_width", "measurement_noise", "actuation_noise", "std"):
            object.__setattr__(self, f, _check_range(f, getattr(self, f)))
        if not self.center[0] - self.half_width[1] > 0:
            raise ValueError(f"center[0] - half_width[1] must be > 0 (beta > 0), got {self.center}, {self.half_width}")
        if not (np.isfinite(self.shape) and self.shape > 0) or self.shape == 1.0:
            raise ValueError(f"shape must be a finite number > 0 and != 1 (1 is a uniform law), got {self.shape!r}")
        if self.laws not in LAW_KINDS:
            raise ValueError(f"laws must be one of {LAW_KINDS}, got {self.laws!r}")
        for name in ("truncnormal_fraction", "nominal_fraction"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} must lie in [0, 1], got {getattr(self, name)}")
        if isinstance(self.pool, bool) or not isinstance(self.pool, (int, np.integer)) or self.pool < 1:
            raise ValueError(f"pool must be an integer >= 1, got {self.pool!r}")

    def draw(self, rng: np.random.Generator) -> EpisodeDraw:
        """One PPO episode's draw (four uniform numbers from ``rng``, in a fixed order)."""
        u = rng.random(4)
        lerp = lambda r, x: r[0] + (r[1] - r[0]) * x  # noqa: E731
        return EpisodeDraw(
            ScaledBeta(lerp(self.center, u[0]), lerp(self.half_width, u[1]), self.shape),
            lerp(self.measurement_noise, u[2]),
            lerp(self.actuation_noise, u[3]),
        )

    def draw_laws(self, rng: np.random.Generator) -> list[ScalarLaw]:
        """``pool`` laws of the family (APG's training laws)."""
        if self.laws == "scaled-beta":
            return [
                ScaledBeta(rng.uniform(*self.center), rng.uniform(*self.half_width), self.shape)
                for _ in range(self.pool)
            ]
        laws: list[ScalarLaw] = []
        for _ in range(self.pool):
            c = rng.uniform(*self.center)
            h = max(rng.uniform(*self.half_width), 1e-3)
            if rng.random() < self.truncnormal_fraction:
                laws.append(
                    TruncatedNormal(
                        float(rng.uniform(c - h, c + h)), float(max(rng.uniform(*self.std), 1e-3)), c - h, c + h
                    )
                )
            else:
                laws.append(Uniform(c - h, c + h))
        return laws

    def to_dict(self) -> dict[str, Any]:
        d = {
            "center": list(self.center),
            "half_width": list(self.half_width),
            "shape": self.shape,
            "measurement_noise": list(self.measurement_noise),
            "actuation_noise": list(self.actuation_noise),
        }
        # The fields of APG's law kind only where they are not the defaults (PPO's records stay as they were).
        for f in ("laws", "std", "truncnormal_fraction", "nominal_fraction", "pool"):
            v, default = getattr(self, f), getattr(DomainRandomization, f)
            if v != default:
                d[f] = list(v) if isinstance(v, tuple) else v
        return d


#: APG's training family (``train_apg(randomize=True)``): Uniform and TruncatedNormal laws around the design
#: law, a quarter of the episodes at the task's own law, no noise.
APG_FAMILY = DomainRandomization(
    center=(0.9, 1.1),
    half_width=(0.1, 0.35),
    measurement_noise=(0.0, 0.0),
    actuation_noise=(0.0, 0.0),
    laws="uniform-truncnormal",
    nominal_fraction=0.25,
)


def as_randomization(r) -> DomainRandomization | None:
    """``None``/``False`` (off), ``True`` (the default family), a dict of its fields, or a DomainRandomization."""
    if r is None or r is False:
        return None
    if r is True:
        return DomainRandomization()
    if isinstance(r, DomainRandomization):
        return r
    if isinstance(r, dict):
        return DomainRandomization(**r)
    raise TypeError(f"randomize must be None, a bool, a dict or a DomainRandomization, got {type(r).__name__}")
