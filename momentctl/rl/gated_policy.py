"""The law-gated robust policy as one SB3 policy: the analytic gate plus a learned residual.

The robust warm start chooses, from the identified-law features the policy observes, between the
design plan, a speed gain and the wide-law plan: the gate
:func:`~momentctl.latent.labels_from_moments`. It is computed exactly inside the policy and the
network learns only what PPO adds to it:

    mean action = gate(law features of the observation) + action_net(latent)

with ``action_net`` zeroed at the start, so the untrained policy IS the gate. (Regressing the actor
onto the gate instead cost up to 64 % W2 on one seed with a looser fit, docs/experiments.md.) The
gate has no parameters (a constant of the observation for autograd); PPO's Gaussian, its
log-probabilities and the critic are SB3's own. The gate's constants (the design law's mean and
std, the tracked robots, whether the features are already evidence-tested, the mean-gain table)
are policy keyword arguments, so they travel in the SB3 archive and a loaded policy acts
bit-identically.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import MlpExtractor
from torch import nn

from ..latent import labels_from_moments

__all__ = ["GatePrior", "GatedResidualPolicy"]


@dataclass(frozen=True)
class GatePrior:
    """The analytic law gate of the robust policy, as a function of its observation.

    Parameters
    ----------
    law_start, law_stop : int
        Where the identified-law features sit in the observation (``ObservationScaling.law_slice``).
    mu0, s0 : float
        Mean and std of the design beta law (:func:`momentctl.latent.design_moments`).
    n_tracked : int
        Tracked robots of the untested mean gate (:func:`momentctl.latent.gates_from_moments`).
    tested : bool
        The features are already evidence-tested (``observe_law="evidence"``).
    mean_check : dict, optional
        :func:`momentctl.rl.robust.mean_gain_check`'s table: the speed gain applies only where the
        model predicts it helps (the functional reading).
    """

    law_start: int
    law_stop: int
    mu0: float
    s0: float
    n_tracked: int
    tested: bool = True
    mean_check: dict | None = None

    def __post_init__(self):
        if not 0 <= self.law_start < self.law_stop:
            raise ValueError(
                f"law_start/law_stop must satisfy 0 <= start < stop, got {self.law_start}, {self.law_stop}"
            )
        if not (np.isfinite(self.mu0) and np.isfinite(self.s0) and self.s0 > 0):
            raise ValueError(f"mu0 must be finite and s0 finite and > 0, got {self.mu0}, {self.s0}")
        if self.n_tracked < 1:
            raise ValueError(f"n_tracked must be >= 1, got {self.n_tracked}")
        if self.mean_check is not None:
            t = self.mean_check
            if not isinstance(t, dict) or set(t) != {"f0", "f1", "log_ratio"}:
                raise ValueError(f"mean_check must be a dict with keys 'f0', 'f1', 'log_ratio', got {t!r:.200}")
            f0, f1, z = (np.asarray(t[k], dtype=float) for k in ("f0", "f1", "log_ratio"))
            if (
                f0.ndim != 1
                or f1.ndim != 1
                or f0.size < 2
                or f1.size < 2
                or np.any(np.diff(f0) <= 0)
                or np.any(np.diff(f1) <= 0)
            ):
                raise ValueError("mean_check 'f0' and 'f1' must be increasing grids of at least 2 points")
            if z.shape != (f0.size, f1.size) or not np.all(np.isfinite(z)):
                raise ValueError(f"mean_check 'log_ratio' must be finite, of shape {(f0.size, f1.size)}, got {z.shape}")
            # Canonical lists for equality and the archive; the gate reads the arrays (every policy forward).
            object.__setattr__(self, "mean_check", {"f0": f0.tolist(), "f1": f1.tolist(), "log_ratio": z.tolist()})
        object.__setattr__(
            self,
            "_table",
            None if self.mean_check is None else {k: np.asarray(v, dtype=float) for k, v in self.mean_check.items()},
        )

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Gate actions ``(..., 2)`` (float32, in [-1, 1]) of observations ``(..., D)``."""
        f = np.asarray(obs)[..., self.law_start : self.law_stop]
        return labels_from_moments(f, self.mu0, self.s0, self.n_tracked, tested=self.tested, mean_check=self._table)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        if self.mean_check is None:
            del d["mean_check"]  # a gate without it reads as a format-5 gate
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GatePrior:
        d = dict(d)
        # Archives written while the gate had shifted-plan options store them at their defaults.
        if d.pop("shift_means", None) is not None or not d.pop("mean_gate", True):
            raise ValueError(
                "a law gate with shifted plans or without the mean gate is no longer supported (docs/experiments.md)"
            )
        return cls(**d)


class _GatedMlpExtractor(MlpExtractor):
    """SB3's extractor whose actor latent also carries the gate's actions (the last two columns)."""

    def __init__(self, *args, gate: GatePrior, **kwargs):
        super().__init__(*args, **kwargs)
        self.gate = gate

    def forward_actor(self, features: th.Tensor) -> th.Tensor:
        prior = th.as_tensor(self.gate(features.detach().cpu().numpy()), dtype=features.dtype, device=features.device)
        return th.cat([super().forward_actor(features), prior], dim=-1)

    def forward(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)


class _GatedHead(nn.Module):
    """``action_net``: SB3's linear output on the latent plus the gate's actions passed through it.

    The weight and bias keep their names (``action_net.weight`` / ``.bias``), so code that zeroes
    or clones the output layer of an ``MlpPolicy`` works unchanged."""

    def __init__(self, linear: nn.Linear):
        super().__init__()
        self.weight, self.bias = linear.weight, linear.bias

    def forward(self, x: th.Tensor) -> th.Tensor:
        return nn.functional.linear(x[..., :-2], self.weight, self.bias) + x[..., -2:]


class GatedResidualPolicy(ActorCriticPolicy):
    """SB3 ``MlpPolicy`` whose mean action is ``gate(obs) + action_net(latent)`` (module docstring).

    Parameters
    ----------
    *args, **kwargs
        Those of :class:`stable_baselines3.common.policies.ActorCriticPolicy`.
    gate : dict
        :meth:`GatePrior.to_dict` (a plain dict: it is stored with the model's ``policy_kwargs``).
    """

    def __init__(self, *args, gate: dict, **kwargs):
        self.gate = GatePrior.from_dict(gate)
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = _GatedMlpExtractor(
            self.features_dim,
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            device=self.device,
            gate=self.gate,
        )

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        # (The optimizer holds the same weight and bias tensors: nothing to rebuild.)
        self.action_net = _GatedHead(self.action_net)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "gate": self.gate.to_dict()}
