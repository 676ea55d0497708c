"""Typed settings of :func:`momentctl.rl.train.train_ppo`: one dataclass per start, the named configurations.

:func:`~momentctl.rl.train.train_ppo` trains from one of four starts (docs/learners.md describes
them), each with its own hyperparameters (:class:`StartConfig`): ``cold`` (no warm start: action
repeat 10, a potential-based log-error reward of the infinite swarm, undiscounted, the design
swarm's state features ``observe_state="nodes+cv"`` and both sides of the heading curriculum; under
the functional reading the moment observation and no curriculum), ``warm`` (a residual on the OCP
plan, starting at it exactly, with a cloning term toward it), ``robust`` (the residual start on
domain-randomized episodes) and ``robust_law`` (the default robust start: the law gate of
:mod:`momentctl.latent` inside the policy, :mod:`momentctl.rl.gated_policy`).

Every value was chosen by measurement (docs/experiments.md; benchmarks/results/rl.md,
rl_tuning.md). :data:`CONFIGS` holds the named alternatives: ``"default"``, ``"paper"`` (the
paper's cold setting), ``"moments"`` (the cold default without the state features and the
curriculum) and ``"normalized"`` (training behind SB3's ``VecNormalize``).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

__all__ = ["StartConfig", "RobustConfig", "PPOConfig", "CONFIGS", "get_config", "check_log_std"]

#: The cold environment before the state features (``config="moments"``; the functional reading's default).
_MOMENTS_ENV = {
    "action_repeat": 10,
    "reward_on": "swarm",
    "reward_transform": "log",
    "potential_gamma": "gamma",
    "terminal_horizon": True,
}
_BOTH_SIDES = {"max_offset": 0.9, "anneal_fraction": 0.5, "sign": "both"}


@dataclass(frozen=True)
class StartConfig:
    """Hyperparameters of one start of :func:`~momentctl.rl.train.train_ppo` (see the module docstring).

    Attributes
    ----------
    learning_rate : float
        Adam step size.
    log_std_init : float
        Initial log standard deviation of the Gaussian policy (normalized action units).
    env_kwargs : dict
        :class:`~momentctl.rl.env.MomentLatentEnv` options (``"potential_gamma": "gamma"`` is
        replaced by the learner's discount).
    n_envs : int
        Tracked sets stepped together.
    batch_size : int
        PPO minibatch size.
    gamma : float
        Discount per decision.
    gae_lambda : float
    bc_coef : float, default 0.0
        Weight of the cloning term during fine-tuning (warm starts).
    bc_epochs : int, default 30
        Passes of the critic fit (and of the cloning) over the start's rollouts.
    heading_curriculum : dict, optional
        The initial-heading curriculum (cold starts; :mod:`momentctl.rl.curriculum`).
    """

    learning_rate: float
    log_std_init: float
    env_kwargs: dict = field(default_factory=dict)
    n_envs: int = 16
    batch_size: int = 400
    gamma: float = 0.995
    gae_lambda: float = 0.95
    bc_coef: float = 0.0
    bc_epochs: int = 30
    heading_curriculum: dict | None = None


@dataclass(frozen=True)
class RobustConfig(StartConfig):
    """:class:`StartConfig` of the law-gated robust start, plus the second plan's solve.

    Attributes
    ----------
    wide_plan_starts : int or None, default 1
        IPOPT starts of the wide-law plan, solved from the design plan as its guess (None: the
        task's OCP default). One start: the same plan on 2 of 3 seeds of functional
        line-to-cluster, W2 0.2407 -> 0.2316 (beta-wide) / 0.6142 -> 0.6147 (beta-skewed) on the
        third, the plan 5x faster.
    """

    wide_plan_starts: int | None = 1


@dataclass(frozen=True)
class PPOConfig:
    """A named configuration: the four starts and what they share.

    Attributes
    ----------
    cold, warm, robust : StartConfig
    robust_law : RobustConfig
    normalize : bool
        Cold starts behind SB3's ``VecNormalize`` (its observation statistics saved with the
        controller).
    n_epochs : int
        PPO epochs per rollout.
    functional_cold : StartConfig, optional
        The cold start under the functional reading (None: ``cold``).
    """

    cold: StartConfig
    warm: StartConfig
    robust: StartConfig
    robust_law: RobustConfig
    normalize: bool = False
    n_epochs: int = 10
    functional_cold: StartConfig | None = None

    def for_reading(self, reading: str) -> PPOConfig:
        """The configuration under ``reading`` (``"independent"`` or ``"functional"``)."""
        if reading == "functional" and self.functional_cold is not None:
            return replace(self, cold=self.functional_cold, functional_cold=None)
        return self


def _default() -> PPOConfig:
    cold = StartConfig(
        1e-4,
        -2.0,
        {**_MOMENTS_ENV, "observe_state": "nodes+cv"},
        n_envs=16,
        batch_size=160,
        gamma=1.0,
        gae_lambda=1.0,
        heading_curriculum=dict(_BOTH_SIDES),
    )
    # Every warm start: twice the tracked sets per batched step and twice the minibatch (the same
    # gradient steps per epoch, half the updates): ~40 % less PPO time, the same results.
    warm = StartConfig(
        3e-5, -3.0, {"reward_on": "swarm", "terminal_weight": 100.0}, n_envs=32, batch_size=800, bc_coef=1.0
    )
    # The cloning term and the tiny steps of the plain warm start keep the residual at 0 (open loop).
    robust = replace(warm, learning_rate=1e-4, log_std_init=-2.5, bc_coef=0.0)
    # With the gate in the policy the start fits the critic only: 20 passes and 60 give the same W2 within 0.2 %.
    robust_law = RobustConfig(
        3e-5,
        -3.5,
        {
            "observe_law": "evidence",
            "observe_moments": False,
            "residual": "plans",
            "reward_on": "swarm",
            "terminal_weight": 100.0,
        },
        n_envs=32,
        batch_size=800,
        bc_coef=1.0,
        bc_epochs=20,
        wide_plan_starts=1,
    )
    functional = replace(cold, env_kwargs=dict(_MOMENTS_ENV), heading_curriculum=None)
    return PPOConfig(cold, warm, robust, robust_law, functional_cold=functional)


def _paper() -> PPOConfig:
    d = _default()
    small = dict(n_envs=16, batch_size=400)
    return PPOConfig(
        StartConfig(1e-4, -2.0, {}, n_envs=16, batch_size=400),
        replace(d.warm, **small),
        replace(d.robust, **small),
        replace(d.robust_law, **small),
    )


def _moments() -> PPOConfig:
    d = _default()
    return replace(d, cold=d.functional_cold, functional_cold=None)


def _normalized() -> PPOConfig:
    d = _default()
    # Cluster-to-two-clusters W2 1.56 -> 0.32 at 200k steps, but circle-to-circle 0.12 -> 0.40 and
    # line-to-cluster 0.53 -> 1.44 (benchmarks/results/rl.md): not the default.
    cold = StartConfig(1e-4, -1.0, {"reward_on": "swarm", "terminal_weight": 10.0}, n_envs=16, batch_size=400)
    return replace(d, cold=cold, normalize=True, functional_cold=None)


#: Named configurations of :func:`~momentctl.rl.train.train_ppo` (``config=``).
CONFIGS = {"default": _default, "paper": _paper, "moments": _moments, "normalized": _normalized}


def get_config(name: str, reading: str = "independent") -> PPOConfig:
    """The configuration ``name`` (a key of :data:`CONFIGS`) under ``reading``."""
    if name not in CONFIGS:
        raise ValueError(f"config must be one of {sorted(CONFIGS)}, got {name!r}")
    return CONFIGS[name]().for_reading(reading)


def check_log_std(x: Any, name: str = "log_std_init") -> float | tuple[float, float] | None:
    """``None``, one log standard deviation for both action components, or a pair
    ``(turn, speed)`` (per-component exploration, e.g. ``(-1, -2)``: a wider Gaussian on the turn
    action only); every value a finite number in [-20, 2]."""
    if x is None:
        return None
    msg = f"{name} must be None, a number in [-20, 2] or a pair of them (turn, speed), got {x!r}"

    def ok(v):
        return not isinstance(v, bool) and isinstance(v, numbers.Real) and np.isfinite(v) and -20 <= v <= 2

    if isinstance(x, (list, tuple, np.ndarray)):
        if len(x) != 2 or not all(ok(v) for v in x):
            raise ValueError(msg)
        return (float(x[0]), float(x[1]))
    if not ok(x):
        raise ValueError(msg)
    return float(x)
