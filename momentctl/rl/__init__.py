"""Moment-latent reinforcement learning (paper Sec. IV-V): environment, batched VecEnv, PPO.

Importing this package is light (numpy and gymnasium); torch and stable-baselines3 are
imported on first use of :func:`train_ppo`, :class:`PPOController`, :class:`MomentLatentVecEnv`
or the warm-start helpers.

* :class:`MomentLatentEnv` -- the gymnasium environment (one episode = one fresh tracked set);
* :class:`MomentLatentVecEnv` -- many such environments stepped in one numpy call (SB3 VecEnv);
* :func:`train_ppo` -- stable-baselines3 PPO from a cold, warm (residual on an OCP plan) or robust
  (domain-randomized, law-gated) start; settings in :mod:`momentctl.rl.config`
  (``config="paper"``: the paper's);
* :class:`PPOController` -- the trained policy as a closed-loop Policy or an open-loop signal;
* :class:`DomainRandomization` -- the documented family of randomized training episodes;
* :class:`GatedResidualPolicy` -- the robust policy: the analytic law gate plus a learned residual.

The observation and action maps the learners share live in :mod:`momentctl.latent`, the online
law filter in :mod:`momentctl.identification`.
"""

from __future__ import annotations

import importlib

from ..latent import ObservationScaling
from .env import MomentLatentEnv
from .registration import ENV_IDS

__all__ = [
    "MomentLatentEnv",
    "ObservationScaling",
    "ENV_IDS",
    "MomentLatentVecEnv",
    "train_ppo",
    "PPOController",
    "behaviour_clone",
    "ocp_rollouts",
    "DomainRandomization",
    "GatedResidualPolicy",
    "CONFIGS",
]

_LAZY = {
    "MomentLatentVecEnv": "vec_env",
    "train_ppo": "train",
    "PPOController": "controller",
    "behaviour_clone": "warmstart",
    "ocp_rollouts": "warmstart",
    "DomainRandomization": "randomization",
    "GatedResidualPolicy": "gated_policy",
    "CONFIGS": "config",
}


def __getattr__(name):
    # Lazy: the names below import torch and stable-baselines3.
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
