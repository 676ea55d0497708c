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

__all__ = ["make_law_filter", "LawTracker", "task_heading", "tracker_kwargs"]


def make_law_filter(prior, tau: float, theta0: float | None = None):
    """A fresh :class:`momentctl.identification.OnlineBetaFilter` for the design law ``prior``, step ``tau``
    and (known, fixed) initial heading ``theta0`` (None: estimated per robot, the filter of version-<=3 archives)."""
    from ..identification import OnlineBetaFilter  # lazy: the filter is only needed with observe_law

    return OnlineBetaFilter(prior, tau, theta0=theta0)


def task_heading(task) -> float | None:
    """The task's fixed initial heading (what :meth:`OnlineBetaFilter.for_task` uses), or None."""
    from ..distributions import Fixed

    h = task.swarm.heading
    return float(h.value) if isinstance(h, Fixed) else None


def tracker_kwargs(task, evidence: bool) -> dict:
    """:class:`LawTracker` keyword arguments of ``observe_law=True`` (``{}``: the version-<=3 filter) or ``"evidence"``."""
    return {"theta0": task_heading(task), "evidence": True} if evidence else {}


class LawTracker:
    """The filter of a batch of ``B`` episodes plus what a bit-for-bit replay needs.

    ``reset(positions (B, n, 2))`` starts the episodes, ``update(u (B,), v (B,), positions)``
    follows each step; ``features`` is the ``(B, n_features)`` observation block. The inputs
    and positions seen since the last reset are kept so that a checkpointed environment can
    rebuild the filter's state exactly (:meth:`get_state`, :meth:`set_state`).

    With ``evidence=True`` (the robust policy's observation since session 3, rl.md "Robust
    gates, session 3") the features are ``0`` (the design law) for the first
    :data:`momentctl.rl.robust.DECISION_STEP` updates, then the
    :func:`momentctl.rl.robust.evidence_features` of that step for the ``n`` robots actually
    tracked, HELD for the rest of the episode; ``theta0`` is the task's known initial heading
    (:func:`task_heading`).
    """

    def __init__(self, prior, tau: float, *, theta0: float | None = None, evidence: bool = False):
        self.prior, self.tau = prior, float(tau)
        self.theta0 = None if theta0 is None else float(theta0)
        self.evidence = bool(evidence)
        self.filter = make_law_filter(prior, tau, self.theta0)
        self.n_features = int(self.filter.n_features)
        self._held: np.ndarray | None = None
        self._positions: list[np.ndarray] = []
        self._inputs: list[tuple[np.ndarray, np.ndarray]] = []

    def reset(self, positions: np.ndarray) -> np.ndarray:
        positions = np.asarray(positions, dtype=float)
        self.filter.reset(positions)
        self._held = None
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
        if not self.evidence:
            return np.asarray(self.filter.law_features(), dtype=float)
        from .robust import DECISION_STEP, evidence_features

        if self._held is None:
            B, n = self.filter.beta.shape
            if self.filter.steps < DECISION_STEP:
                return np.zeros((B, self.n_features))
            self._held = evidence_features(self.filter.law_features(), self.prior, n)
        return self._held.copy()

    def get_state(self) -> dict:
        return {"positions": [p.tolist() for p in self._positions],
                "inputs": [[u.tolist(), v.tolist()] for u, v in self._inputs]}

    def set_state(self, state: dict) -> np.ndarray:
        pos = [np.array(p, dtype=float) for p in state["positions"]]
        self.filter = make_law_filter(self.prior, self.tau, self.theta0)
        self.reset(pos[0])
        for p, (u, v) in zip(pos[1:], state["inputs"]):
            self.update(np.array(u), np.array(v), p)
        return self.features
