"""The APG policy network: an MLP on PPO's observation, acting once per step, tanh-bounded.

Input: the tracked robots' sample moments scaled exactly as PPO's observation
(:class:`momentctl.latent.ObservationScaling`: ``clip((m - m_F) / s, -c, c)``) and the time
``step / n_steps``. Output: ``u = u_max tanh(b_u[step] + z_u)``, ``v = v_max tanh(b_v[step] + z_v)``
with ``z`` the network's output and ``b`` an optional open-loop base in logit space
(``atanh`` of a warm-start signal over its bound). With a base and a zero last layer the policy
replays the base signal exactly (up to the clip of ``|u| / u_max`` at 0.995); without one it
starts near ``u = v = 0``.

With a reference (``ref_features``: the observation the base signal produces on the infinite
swarm at each step, a deterministic function of time) the network sees the *deviation* of the
observed moment features from it, and its output is ``g(dev, t) - g(0, t)``: the correction
is exactly zero whenever the tracked robots are where the base expects them, so the policy is
pure feedback on top of the warm start and cannot bias the nominal solution on average.

With ``n_law > 0`` the network also sees the identified-law features of
:meth:`momentctl.identification.OnlineBetaFilter.law_features` (``[(mean - mu0) / s0,
(std - s0) / s0, confidence]``, all 0 under the design law before any motion), inserted
between the moment features and time; ``observe_moments=False`` drops the moment features
(the policy then sees the identified law and time only). The design law is the reference of
the law features: in deviation mode the reference input keeps the observed confidence and
zeroes the others, so the correction is exactly zero whenever the filter reports the design
law, however confident it is.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .torch_sim import weighted_moments_xy

__all__ = ["APGNet", "BASE_CLIP"]

BASE_CLIP = 0.995
"""A warm-start input is clipped to this fraction of its bound before ``atanh``."""


class APGNet(nn.Module):
    """MLP policy (float64).

    Parameters
    ----------
    center, scale : ndarray, shape (K,)
        Observation scaling (target moments, per-moment divisors).
    obs_clip : float
    order : int
    n_steps : int
    u_max, v_max : float
    hidden : tuple of int
    base_logits : ndarray, shape (n_steps, 2), optional
    ref_features : ndarray, shape (n_steps, K), optional
        Reference moment features per step (see the module docstring).
    n_law : int, default 0
        Number of identified-law features (0: none; the filter's ``n_features`` otherwise).
    observe_moments : bool, default True
        Feed the tracked robots' sample-moment features (False needs ``n_law > 0``).
    anchor_features : ndarray, shape (A, 2), optional
        Law features ``[(mean - mu0) / s0, (std - s0) / s0]`` of A anchor laws (needs ``n_law``).
    anchor_logits : ndarray, shape (A, n_steps, 2), optional
        The open-loop base (logits, like ``base_logits``) planned for each anchor law. The base
        becomes the plan of the most probable of the design law (``f_a = 0``, ``base_logits``)
        and the anchors given the observed mean and spread features ``f``: the largest
        ``-|(f - f_a) / anchor_scale|^2 / 2 + log prior_a``, with prior odds ``exp(design_log_odds)``
        for the design law against each anchor. A choice and not an interpolation: OCP solutions
        for other laws can lie in other basins, and a blend of two of them is neither (measured,
        see benchmarks/results/apg.md).
    anchor_scale : (float, float), default (1, 1)
        Noise std of the mean and spread features (law-feature units; the tracked sample's).
    design_log_odds : float, default 0
    """

    def __init__(
        self,
        center,
        scale,
        obs_clip: float,
        order: int,
        n_steps: int,
        u_max: float,
        v_max: float,
        hidden: tuple[int, ...] = (64, 64),
        base_logits=None,
        ref_features=None,
        n_law: int = 0,
        observe_moments: bool = True,
        anchor_features=None,
        anchor_logits=None,
        anchor_scale=(1.0, 1.0),
        design_log_odds: float = 0.0,
    ):
        super().__init__()
        self.n_law, self.observe_moments = int(n_law), bool(observe_moments)
        if self.n_law < 0 or (not self.observe_moments and self.n_law == 0):
            raise ValueError(
                f"the policy needs an observation: n_law must be >= 0 and > 0 when observe_moments is False, got {n_law}"
            )
        self.order, self.n_steps, self.obs_clip = int(order), int(n_steps), float(obs_clip)
        self.hidden = tuple(int(h) for h in hidden)
        self.register_buffer("center", torch.as_tensor(np.asarray(center, float)))
        self.register_buffer("scale", torch.as_tensor(np.asarray(scale, float)))
        self.register_buffer("bounds", torch.tensor([float(u_max), float(v_max)], dtype=torch.float64))
        base = np.zeros((self.n_steps, 2)) if base_logits is None else np.asarray(base_logits, float)
        if base.shape != (self.n_steps, 2):
            raise ValueError(f"base_logits must have shape ({self.n_steps}, 2), got {base.shape}")
        self.register_buffer("base_logits", torch.as_tensor(base))
        K = center.shape[-1]
        k_ref = K if self.observe_moments else 0
        self.deviation = ref_features is not None
        ref = np.zeros((0, k_ref)) if ref_features is None else np.asarray(ref_features, float)
        if ref_features is not None and ref.shape != (self.n_steps, k_ref):
            raise ValueError(f"ref_features must have shape ({self.n_steps}, {k_ref}), got {ref.shape}")
        self.register_buffer("ref_features", torch.as_tensor(ref))
        af = np.zeros((0, 2)) if anchor_features is None else np.asarray(anchor_features, float).reshape(-1, 2)
        al = np.zeros((0, self.n_steps, 2)) if anchor_logits is None else np.asarray(anchor_logits, float)
        if al.shape != (af.shape[0], self.n_steps, 2):
            raise ValueError(f"anchor_logits must have shape ({af.shape[0]}, {self.n_steps}, 2), got {al.shape}")
        if af.shape[0] and self.n_law < 3:
            raise ValueError("anchors need the law features (n_law >= 3)")
        sc = np.asarray(anchor_scale, float)
        if sc.shape != (2,) or not np.all(np.isfinite(sc) & (sc > 0)):
            raise ValueError(f"anchor_scale must be two finite numbers > 0, got {anchor_scale}")
        if not np.isfinite(design_log_odds):
            raise ValueError(f"design_log_odds must be finite, got {design_log_odds}")
        self.design_log_odds = float(design_log_odds)
        self.register_buffer("anchor_scale", torch.as_tensor(sc))
        self.register_buffer("anchor_features", torch.as_tensor(af))
        self.register_buffer("anchor_logits", torch.as_tensor(al))
        sizes = ((K if self.observe_moments else 0) + self.n_law + 1,) + self.hidden + (2,)
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            layers.append(nn.Linear(a, b, dtype=torch.float64))
            if i < len(sizes) - 2:
                layers.append(nn.Tanh())
        self.mlp = nn.Sequential(*layers)

    def init_weights(self, generator: torch.Generator, last_scale: float = 0.0) -> None:
        """Seeded initialization: LeCun-normal hidden layers, last layer times ``last_scale`` (0: replay the base)."""
        lin = [m for m in self.mlp if isinstance(m, nn.Linear)]
        with torch.no_grad():
            for i, m in enumerate(lin):
                m.weight.normal_(0.0, 1.0 / np.sqrt(m.in_features), generator=generator)
                m.bias.zero_()
                if i == len(lin) - 1:
                    m.weight.mul_(last_scale)

    @property
    def n_obs(self) -> int:
        """Length of the observation vector: moment features (if observed), law features, time."""
        return self.mlp[0].in_features

    def observe(self, tracked_positions: torch.Tensor, step: int, law=None) -> torch.Tensor:
        """The observation from tracked positions ``(..., n, 2)`` (and law features ``(..., n_law)``), ``(..., n_obs)``."""
        return self.observe_xy(tracked_positions[..., 0], tracked_positions[..., 1], step, law)

    def observe_xy(self, x: torch.Tensor, y: torch.Tensor, step: int, law=None) -> torch.Tensor:
        """:meth:`observe` from coordinate tensors (..., n); ``law`` None means the design law (zeros)."""
        batch = x.shape[:-1]
        parts = []
        if self.observe_moments:
            m = weighted_moments_xy(x, y, None, self.order)
            parts.append(torch.clamp((m - self.center) / self.scale, -self.obs_clip, self.obs_clip))
        if self.n_law:
            law = (
                torch.zeros(batch + (self.n_law,), dtype=x.dtype)
                if law is None
                else torch.as_tensor(law, dtype=x.dtype)
            )
            if law.shape != batch + (self.n_law,):
                raise ValueError(f"law features must have shape {tuple(batch) + (self.n_law,)}, got {tuple(law.shape)}")
            parts.append(law)
        parts.append(torch.full(batch + (1,), step / self.n_steps, dtype=x.dtype))
        return torch.cat(parts, dim=-1)

    def forward(self, obs: torch.Tensor, step: int) -> torch.Tensor:
        """Physical ``(u, v)`` from observations ``(..., n_obs)`` at ``step``, shape (..., 2)."""
        if self.deviation:
            k = self.ref_features.shape[1]
            dev = obs.clone()
            dev[..., :k] = obs[..., :k] - self.ref_features[step]
            ref = torch.zeros_like(obs)
            ref[..., -1] = step / self.n_steps
            if self.n_law:
                ref[..., k + self.n_law - 1] = obs[..., k + self.n_law - 1]  # confidence: the reference keeps it
            z = self.mlp(dev) - self.mlp(ref)
        else:
            z = self.mlp(obs)
        return self.bounds * torch.tanh(self.base(obs, step) + z)

    def base(self, obs: torch.Tensor, step: int) -> torch.Tensor:
        """The open-loop base (logits) at ``step``: ``base_logits`` or, with anchors, the soft nearest-anchor choice."""
        if not self.anchor_features.shape[0]:
            return self.base_logits[step]
        k = self.center.shape[0] if self.observe_moments else 0
        f = obs[..., k : k + 2]
        cand = torch.cat([torch.zeros_like(self.anchor_features[:1]), self.anchor_features])  # (A + 1, 2)
        score = -0.5 * (((f[..., None, :] - cand) / self.anchor_scale) ** 2).sum(-1)  # (..., A + 1)
        score[..., 0] = score[..., 0] + self.design_log_odds
        # A hard choice: the features carry no gradient, and a blend of two plans is neither plan.
        w = torch.nn.functional.one_hot(score.argmax(-1), score.shape[-1]).to(score.dtype)
        logits = torch.cat([self.base_logits[step][None], self.anchor_logits[:, step]])  # (A + 1, 2)
        return w @ logits

    def config(self) -> dict:
        return {
            "order": self.order,
            "n_steps": self.n_steps,
            "obs_clip": self.obs_clip,
            "hidden": list(self.hidden),
            "u_max": float(self.bounds[0]),
            "v_max": float(self.bounds[1]),
            "n_law": self.n_law,
            "observe_moments": self.observe_moments,
            "deviation": self.deviation,
            "n_anchors": int(self.anchor_features.shape[0]),
            "design_log_odds": self.design_log_odds,
        }
