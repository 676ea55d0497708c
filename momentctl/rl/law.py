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

__all__ = ["make_law_filter", "EvidenceFilter", "LawTracker", "task_heading", "tracker_kwargs"]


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


class EvidenceFilter:
    """An online beta filter whose :meth:`law_features` are evidence, decided once and held.

    Same API as :class:`momentctl.identification.OnlineBetaFilter` (``reset``, ``update``,
    ``law_features``, ``n_features``, ``beta``, ``steps``); the features are ``0`` (the design
    law) for the first ``decision_step`` updates, then the
    :func:`momentctl.rl.robust.evidence_features` of the filter's features at that update for the
    ``n`` robots actually tracked, held for the rest of the episode. Why held: see
    :data:`momentctl.rl.robust.DECISION_STEP` (a dropout or actuation noise must not switch plans
    mid-course). Used by the robust PPO policy (``observe_law="evidence"``) and APG
    (``law_evidence=True``).
    """

    def __init__(self, inner, prior, decision_step: int):
        self.inner, self.prior = inner, prior
        self.decision_step = int(decision_step)
        if self.decision_step < 1:
            raise ValueError(f"decision_step must be >= 1, got {decision_step}")
        self.n_features = int(inner.n_features)
        self._held: np.ndarray | None = None
        self._shape: tuple | None = None

    @classmethod
    def for_task(cls, task) -> "EvidenceFilter":
        """The task's filter (design law, step, known heading) with :func:`momentctl.rl.robust.decision_step`."""
        from ..identification import OnlineBetaFilter
        from .robust import decision_step

        return cls(OnlineBetaFilter.for_task(task), task.swarm.beta, decision_step(task))

    def reset(self, positions: np.ndarray) -> None:
        self.inner.reset(positions)
        self._held = None
        # (B, n) of the episodes: before the decision the features are zeros of this shape, and asking the
        # filter for its estimates only to learn the shape cost a posterior fit per step (measured, rl.md
        # "Training speed, session 4").
        self._shape = np.shape(positions)[:-1]

    def update(self, u, v, positions: np.ndarray) -> None:
        if self._held is None:  # after the decision the features no longer depend on the data
            self.inner.update(u, v, positions)

    @property
    def steps(self) -> int:
        return self.inner.steps

    @property
    def beta(self) -> np.ndarray:
        return self.inner.beta

    @property
    def mu0(self) -> float:
        return self.inner.mu0

    @property
    def s0(self) -> float:
        return self.inner.s0

    def law_features(self) -> np.ndarray:
        from .robust import evidence_features

        if self._held is None:
            if self.inner.steps < self.decision_step:
                B = self.inner.beta.shape[0] if self._shape is None else self._shape[0]
                return np.zeros((B, self.n_features))
            B, n = self.inner.beta.shape
            self._held = evidence_features(self.inner.law_features(), self.prior, n)
        return self._held.copy()


def tracker_kwargs(task, evidence: bool) -> dict:
    """:class:`LawTracker` keyword arguments of ``observe_law=True`` (``{}``: the version-<=3 filter) or ``"evidence"``."""
    from .robust import decision_step

    return {"theta0": task_heading(task), "evidence": True, "decision_step": decision_step(task)} if evidence else {}


class LawTracker:
    """The filter of a batch of ``B`` episodes plus what a bit-for-bit replay needs.

    ``reset(positions (B, n, 2))`` starts the episodes, ``update(u (B,), v (B,), positions)``
    follows each step; ``features`` is the ``(B, n_features)`` observation block. The inputs
    and positions seen since the last reset are kept so that a checkpointed environment can
    rebuild the filter's state exactly (:meth:`get_state`, :meth:`set_state`).

    With ``evidence=True`` (the robust policy's observation since session 3, rl.md "Robust
    gates, session 3") the features are ``0`` (the design law) for the first
    ``decision_step`` updates (default :data:`momentctl.rl.robust.DECISION_STEP`), then the
    :func:`momentctl.rl.robust.evidence_features` of that step for the ``n`` robots actually
    tracked, HELD for the rest of the episode; ``theta0`` is the task's known initial heading
    (:func:`task_heading`).
    """

    def __init__(self, prior, tau: float, *, theta0: float | None = None, evidence: bool = False,
                 decision_step: int | None = None):
        self.prior, self.tau = prior, float(tau)
        self.theta0 = None if theta0 is None else float(theta0)
        self.evidence = bool(evidence)
        from .robust import DECISION_STEP

        self.decision_step = DECISION_STEP if decision_step is None else int(decision_step)
        self.filter = self._new_filter()
        self.n_features = int(self.filter.n_features)
        self._positions: list[np.ndarray] = []
        self._inputs: list[tuple[np.ndarray, np.ndarray]] = []

    def _new_filter(self):
        f = make_law_filter(self.prior, self.tau, self.theta0)
        return EvidenceFilter(f, self.prior, self.decision_step) if self.evidence else f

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
        self.filter = self._new_filter()
        self.reset(pos[0])
        for p, (u, v) in zip(pos[1:], state["inputs"]):
            self.update(np.array(u), np.array(v), p)
        return self.features
