"""The initial-heading curriculum of the cold default.

Why: with the tasks' fixed initial heading the straight drive toward the target is a saddle of
the final error (the mirror-symmetric tasks give left and right turns the same value, so the
policy gradient of the mean turn rate is zero at ``u = 0``), and cold PPO stays on it.
:class:`HeadingCurriculum` (training option ``heading_curriculum``) breaks that symmetry without
any OCP: each training episode starts with every robot's heading (and the infinite swarm's)
offset by ``delta ~ U(0, Delta(p))`` -- ONE-SIDED, so the family of optimal maneuvers is followed
on one branch -- with ``Delta`` annealed linearly from ``max_offset`` to ``final_offset`` over the
first ``anneal_fraction`` of training (``p`` = training progress in [0, 1]). With ``delta > 0``
the straight drive is not available and the first-order gradient says which way to turn;
continuation to ``delta -> 0+`` keeps the policy on one side of the saddle. Evaluation episodes
always start from the task's own heading. The cold default trains both sides
(``{"sign": "both"}``, :func:`momentctl.rl.train.train_ppo`) and keeps the better one.
"""

from __future__ import annotations

import numbers
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["HeadingCurriculum", "as_heading_curriculum", "is_both_sides"]


def _real(x, name: str, low: float, high: float, *, low_open: bool = False) -> float:
    if (
        isinstance(x, bool)
        or not isinstance(x, numbers.Real)
        or not np.isfinite(x)
        or x > high
        or x < low
        or (low_open and x <= low)
    ):
        side = "(" if low_open else "["
        raise ValueError(f"{name} must be a number in {side}{low}, {high}], got {x!r}")
    return float(x)


@dataclass(frozen=True)
class HeadingCurriculum:
    """One-sided, annealed initial-heading offsets of training episodes (see the module docstring).

    Attributes
    ----------
    max_offset : float, default 1.2
        ``Delta`` at the start of training (rad, in [0, pi]; 1.2 rad ~ 69 degrees).
    anneal_fraction : float, default 0.5
        Fraction of training over which ``Delta`` falls linearly to ``final_offset``, in (0, 1].
    final_offset : float, default 0.0
        ``Delta`` after the anneal (rad, in [0, max_offset]); 0: the task itself.
    zero_fraction : float, default 0.0
        Probability that an episode starts from the task's own heading whatever ``Delta`` is
        (one-sided offsets mixed with ``delta = 0`` episodes), in [0, 1].
    sign : {1, -1}, default 1
        The side: offsets are ``sign * delta`` (counter-clockwise for 1). On a mirror-symmetric
        task both sides are equivalent; on another task they lead to different branches
        (benchmarks/results/rl.md, "Cold default: the two-sided heading curriculum").
    """

    max_offset: float = 1.2
    anneal_fraction: float = 0.5
    final_offset: float = 0.0
    zero_fraction: float = 0.0
    sign: int = 1

    def __post_init__(self):
        if self.sign not in (1, -1) or isinstance(self.sign, bool):
            raise ValueError(f"heading_curriculum sign must be 1 or -1, got {self.sign!r}")
        object.__setattr__(self, "sign", int(self.sign))
        object.__setattr__(self, "max_offset", _real(self.max_offset, "heading_curriculum max_offset", 0.0, np.pi))
        object.__setattr__(
            self,
            "anneal_fraction",
            _real(self.anneal_fraction, "heading_curriculum anneal_fraction", 0.0, 1.0, low_open=True),
        )
        object.__setattr__(
            self, "final_offset", _real(self.final_offset, "heading_curriculum final_offset", 0.0, self.max_offset)
        )
        object.__setattr__(
            self, "zero_fraction", _real(self.zero_fraction, "heading_curriculum zero_fraction", 0.0, 1.0)
        )

    def bound(self, progress: float) -> float:
        """``Delta`` at training progress ``progress`` in [0, 1] (clipped)."""
        f = min(1.0, max(0.0, float(progress)) / self.anneal_fraction)
        return self.max_offset + (self.final_offset - self.max_offset) * f

    def draw(self, rng: np.random.Generator, progress: float) -> float:
        """One episode's offset: ``sign * delta``, ``delta`` in ``[0, Delta(progress)]`` (always two draws from ``rng``)."""
        x, z = rng.random(2)
        return 0.0 if z < self.zero_fraction else float(self.sign * x * self.bound(progress))

    def to_dict(self) -> dict:
        return asdict(self)


def as_heading_curriculum(x) -> HeadingCurriculum | None:
    """``None``/``False`` -> None; ``True`` -> the default curriculum; a number -> that ``max_offset``;
    a dict -> :class:`HeadingCurriculum` keyword arguments; a curriculum passes through."""
    if x is None or x is False:
        return None
    if x is True:
        return HeadingCurriculum()
    if isinstance(x, HeadingCurriculum):
        return x
    if isinstance(x, numbers.Real) and not isinstance(x, bool):
        return HeadingCurriculum(max_offset=float(x))
    if isinstance(x, dict):
        try:
            return HeadingCurriculum(**x)
        except TypeError as exc:
            raise TypeError(
                f"heading_curriculum: {exc} (keys: max_offset, anneal_fraction, final_offset, zero_fraction, sign)"
            ) from None
    raise TypeError(
        f"heading_curriculum must be None, a bool, a number (max offset, rad), a dict or a "
        f"HeadingCurriculum, got {type(x).__name__}"
    )


def is_both_sides(x) -> bool:
    """Whether ``heading_curriculum`` asks for both sides (``{"sign": "both", ...}``)."""
    return isinstance(x, dict) and x.get("sign") == "both"
