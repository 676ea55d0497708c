"""The identified-law observation of a robust moment-latent policy (issue 11).

A policy that sees only the tracked robots' sample moments cannot tell a 30-robot sampling
error from a shifted beta law; per-robot identification over time can. With
``observe_law=True`` the environments (:class:`~momentctl.rl.env.MomentLatentEnv`, the
batched :class:`~momentctl.rl.vec_env.MomentLatentVecEnv`) and
:class:`~momentctl.rl.controller.PPOController` run an
:class:`momentctl.identification.OnlineBetaFilter` on the same tracked positions the policy
observes (noisy ones included) and the broadcast inputs just applied, and append its
``law_features()`` -- ``[(mean_hat - mu0) / s0, (std_hat - s0) / s0, confidence]`` relative to
the DESIGN law (the task's ``swarm.beta``) -- to the observation. The filter is batched over
episodes: one filter with ``B = n_envs`` per VecEnv, ``B = 1`` in the closed loop.
"""

from __future__ import annotations

import numpy as np

__all__ = ["make_law_filter", "LawTracker"]


def make_law_filter(prior, tau: float):
    """A fresh :class:`momentctl.identification.OnlineBetaFilter` for the design law ``prior`` and step ``tau``."""
    from ..identification import OnlineBetaFilter  # lazy: the filter is only needed with observe_law

    return OnlineBetaFilter(prior, tau)


class LawTracker:
    """The filter of a batch of ``B`` episodes plus what a bit-for-bit replay needs.

    ``reset(positions (B, n, 2))`` starts the episodes, ``update(u (B,), v (B,), positions)``
    follows each step; ``features`` is the ``(B, n_features)`` observation block. The inputs
    and positions seen since the last reset are kept so that a checkpointed environment can
    rebuild the filter's state exactly (:meth:`get_state`, :meth:`set_state`).
    """

    def __init__(self, prior, tau: float):
        self.prior, self.tau = prior, float(tau)
        self.filter = make_law_filter(prior, tau)
        self.n_features = int(self.filter.n_features)
        self._positions: list[np.ndarray] = []
        self._inputs: list[tuple[np.ndarray, np.ndarray]] = []

    def reset(self, positions: np.ndarray) -> np.ndarray:
        positions = np.asarray(positions, dtype=float)
        self.filter.reset(positions)
        self._positions, self._inputs = [positions.copy()], []
        return self.features

    def update(self, u, v, positions: np.ndarray) -> np.ndarray:
        positions = np.asarray(positions, dtype=float)
        u = np.atleast_1d(np.asarray(u, dtype=float))
        v = np.atleast_1d(np.asarray(v, dtype=float))
        self.filter.update(u, v, positions)
        self._positions.append(positions.copy())
        self._inputs.append((u.copy(), v.copy()))
        return self.features

    @property
    def features(self) -> np.ndarray:
        return np.asarray(self.filter.law_features(), dtype=float)

    def get_state(self) -> dict:
        return {"positions": [p.tolist() for p in self._positions],
                "inputs": [[u.tolist(), v.tolist()] for u, v in self._inputs]}

    def set_state(self, state: dict) -> np.ndarray:
        pos = [np.array(p, dtype=float) for p in state["positions"]]
        self.filter = make_law_filter(self.prior, self.tau)
        self.reset(pos[0])
        for p, (u, v) in zip(pos[1:], state["inputs"]):
            self.update(np.array(u), np.array(v), p)
        return self.features
