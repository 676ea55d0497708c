"""Robustness scenarios: how the evaluation of a controller departs from its design.

A :class:`Scenario` changes the *evaluation* only, never a controller's design: a beta shift
changes the law the evaluation swarm is drawn from (the controller was prepared for the task's
own law), noise and dropout are applied by :func:`momentctl.controllers.run_closed_loop`, and
a different tracked count changes what a closed-loop policy observes. Open-loop signals and
closed-loop policies go through the same loop, so every scenario applies to both.

Built-in scenarios, by name (see :func:`get` and :func:`default_scenarios`):

=================  ==========================================================================
``nominal``        the task as designed
``beta-wide``      beta ~ Uniform(0.7, 1.3) instead of the task's law (wider tolerance)
``beta-skewed``    beta ~ TruncatedNormal(loc=1.1, std=0.08) on [0.8, 1.2] (biased batch)
``meas-noise``     Gaussian noise of std 0.1 on every tracked position
``act-noise``      per-robot, per-step multiplicative noise of relative std 0.1 on (u, v)
``tracked-5``      5 tracked robots (likewise ``tracked-10``, ``tracked-30``, ``tracked-100``)
``dropout``        20 % of the robots stop at half time
=================  ==========================================================================
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from ..distributions import ScalarLaw, TruncatedNormal, Uniform
from ..swarm import Swarm

__all__ = ["Scenario", "NOMINAL", "get", "names", "default_scenarios", "as_scenarios"]


@dataclass(frozen=True)
class Scenario:
    """One way of evaluating a controller.

    Parameters
    ----------
    name : str
        Unique label (used as the table's ``scenario`` column; all scenarios share the seed's random draws).
    beta : ScalarLaw or None, default None
        Law of beta in the evaluation swarm; None keeps the task's.
    measurement_noise : float, default 0
        Std of Gaussian noise on each tracked position (pattern length units).
    actuation_noise : float, default 0
        Relative std of per-robot, per-step multiplicative noise on (u, v).
    n_tracked : int or None, default None
        Tracked robots; None uses :func:`~momentctl.compare.compare`'s ``n_tracked``.
    dropout_fraction : float in [0, 1), default 0
        Fraction of robots that stop at ``dropout_step``.
    dropout_step : int or None, default None
        Step at which they stop (None: half the horizon).
    description : str
    """

    name: str
    beta: ScalarLaw | None = None
    measurement_noise: float = 0.0
    actuation_noise: float = 0.0
    n_tracked: int | None = None
    dropout_fraction: float = 0.0
    dropout_step: int | None = None
    description: str = ""

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        if self.beta is not None and not isinstance(self.beta, ScalarLaw):
            raise TypeError(f"beta must be a momentctl.distributions law or None, got {type(self.beta).__name__}")
        if self.beta is not None and not self.beta.low > 0:
            raise ValueError(f"beta's support must lie in (0, inf), got [{self.beta.low}, {self.beta.high}]")
        for f in ("measurement_noise", "actuation_noise"):
            v = float(getattr(self, f))
            if not v >= 0 or v == float("inf"):
                raise ValueError(f"{f} must be a finite number >= 0, got {getattr(self, f)}")
        if self.n_tracked is not None and (
            isinstance(self.n_tracked, bool) or int(self.n_tracked) != self.n_tracked or self.n_tracked < 1
        ):
            raise ValueError(f"n_tracked must be a positive integer or None, got {self.n_tracked!r}")
        if not 0.0 <= float(self.dropout_fraction) < 1.0:
            raise ValueError(f"dropout_fraction must lie in [0, 1), got {self.dropout_fraction}")

    def eval_swarm(self, swarm: Swarm) -> Swarm:
        """The swarm the evaluation robots are drawn from."""
        return swarm if self.beta is None else replace(swarm, beta=self.beta)

    def loop_kwargs(self, n_tracked: int) -> dict:
        """Keyword arguments for :func:`momentctl.controllers.run_closed_loop`."""
        return dict(
            n_tracked=int(self.n_tracked if self.n_tracked is not None else n_tracked),
            measurement_noise=float(self.measurement_noise),
            actuation_noise=float(self.actuation_noise),
            dropout_fraction=float(self.dropout_fraction),
            dropout_step=self.dropout_step,
        )


NOMINAL = Scenario("nominal", description="the task as designed")

_BUILTIN = {
    s.name: s
    for s in [
        NOMINAL,
        Scenario("beta-wide", beta=Uniform(0.7, 1.3), description="beta ~ U(0.7, 1.3) (design: the task's law)"),
        Scenario(
            "beta-skewed",
            beta=TruncatedNormal(1.1, 0.08, 0.8, 1.2),
            description="beta ~ TruncatedNormal(1.1, 0.08) on [0.8, 1.2]",
        ),
        Scenario("meas-noise", measurement_noise=0.1, description="N(0, 0.1^2) noise on each tracked position"),
        Scenario("act-noise", actuation_noise=0.1, description="10 % multiplicative per-robot noise on (u, v)"),
        Scenario("tracked-5", n_tracked=5, description="5 tracked robots"),
        Scenario("tracked-10", n_tracked=10, description="10 tracked robots"),
        Scenario("tracked-30", n_tracked=30, description="30 tracked robots"),
        Scenario("tracked-100", n_tracked=100, description="100 tracked robots"),
        Scenario("dropout", dropout_fraction=0.2, description="20 % of the robots stop at half time"),
    ]
}


def names() -> list[str]:
    """Names of the built-in scenarios."""
    return list(_BUILTIN)


def get(name: str | Scenario) -> Scenario:
    """The built-in scenario called ``name`` (a :class:`Scenario` passes through)."""
    if isinstance(name, Scenario):
        return name
    try:
        return _BUILTIN[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown scenario {name!r}; built-in scenarios: {', '.join(_BUILTIN)}") from None


def default_scenarios() -> list[Scenario]:
    """All built-in scenarios, nominal first."""
    return list(_BUILTIN.values())


def as_scenarios(scenarios) -> list[Scenario]:
    """Normalize ``None`` (nominal only), ``"all"``, a name, a Scenario or a sequence of them."""
    if scenarios is None:
        return [NOMINAL]
    if isinstance(scenarios, str):
        return default_scenarios() if scenarios == "all" else [get(scenarios)]
    if isinstance(scenarios, Scenario):
        return [scenarios]
    out = [get(s) for s in scenarios]
    if not out:
        raise ValueError("scenarios must hold at least one scenario (or be None for the nominal one)")
    seen = set()
    for s in out:
        if s.name in seen:
            raise ValueError(f"scenario names must be unique, {s.name!r} appears twice")
        seen.add(s.name)
    return out
