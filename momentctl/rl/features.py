"""The observation options of a moment-latent policy, in one object used by training and closed loop.

A policy observes the tracked robots' scaled moments and the time
(:class:`~momentctl.latent.ObservationScaling`) and, as options,

* ``observe_law`` -- the identified-law features of an online beta filter run on the tracked
  positions it sees and the inputs broadcast (:class:`~momentctl.identification.LawTracker`;
  ``"evidence"``: decided once by a test on the tracked sample and held); ``observe_moments=False``
  then drops the moment features (the robust policy);
* ``observe_heading`` -- the NOMINAL heading ``theta0 + mu0 U(t)`` of the swarm, ``U`` the integral
  of the broadcast turn rate (:class:`HeadingFeature`), known exactly from the inputs broadcast;
* ``observe_state`` -- the design swarm's beta-resolved state (:mod:`momentctl.rl.state_features`),
  which replaces the moment block (the cold default under the independent reading).

:class:`ObservationFeatures` holds them for ``B`` episodes at once -- the batched training
environment (``B = n_envs``), the single gymnasium environment and
:class:`~momentctl.rl.controller.PPOController` in the closed loop (``B = 1``) -- so the three
compute the same observation from the same positions and inputs. The caller owns the robots and
the measurement noise; this object owns what the policy integrates from them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..distributions import Fixed
from ..identification import LawTracker
from ..latent import ObservationScaling
from ..tasks import Task
from .state_features import StateSpec, StateTracker, as_state_spec

__all__ = ["HeadingFeature", "ObservationFeatures", "LAW_OPTIONS"]

#: Values of ``observe_law``.
LAW_OPTIONS = (False, True, "evidence")


@dataclass(frozen=True)
class HeadingFeature:
    """Features ``(cos h, sin h, U / pi)`` of the nominal heading ``h = theta0 + offset + mu0 U``.

    Attributes
    ----------
    theta0 : float
        The task's fixed initial heading (rad).
    mu0 : float
        Mean of the design beta law (dimensionless).
    tau : float
        Simulator step (s): ``U`` grows by ``u tau`` per step.
    """

    theta0: float
    mu0: float
    tau: float

    @classmethod
    def for_task(cls, task: Task) -> HeadingFeature:
        """The feature of ``task``; ValueError when its initial heading is not a fixed value."""
        heading = task.swarm.heading
        if not isinstance(heading, Fixed):
            raise ValueError(
                f"observe_heading needs a fixed initial heading (a known theta0), task {task.name!r} has {heading!r}"
            )
        return cls(float(heading.value), float(task.swarm.beta.mean()), float(task.tau))

    n_features = 3

    def features(self, turn: np.ndarray, offset: np.ndarray | float = 0.0) -> np.ndarray:
        """Features ``(..., 3)`` for turn integrals ``U`` (shape (...), rad / unit beta) and heading offsets."""
        turn = np.asarray(turn, dtype=float)
        h = self.theta0 + np.asarray(offset, dtype=float) + self.mu0 * turn
        return np.stack(np.broadcast_arrays(np.cos(h), np.sin(h), turn / np.pi), axis=-1)

    def to_dict(self) -> dict:
        return {**asdict(self), "with_turn": True}

    @classmethod
    def from_dict(cls, d: dict) -> HeadingFeature:
        if not d.get("with_turn", True):
            raise ValueError("heading features without the turn integral are no longer supported (docs/experiments.md)")
        return cls(float(d["theta0"]), float(d["mu0"]), float(d["tau"]))


class ObservationFeatures:
    """The observation of ``n`` episodes: scaled moments, law, heading or design-state features, time.

    Parameters
    ----------
    task : Task
    scaling : ObservationScaling
        The moment scaling (:meth:`ObservationScaling.for_task`); the law and heading blocks are
        added here (see :attr:`scaling`).
    n : int, default 1
        Episodes observed together.
    observe_law : {False, True, "evidence"}, default False
    observe_moments : bool, default True
        ``False`` needs ``observe_law``.
    observe_heading : bool, default False
    observe_state : str, dict or StateSpec, optional
        Cold policies only: it cannot be combined with ``observe_law`` or ``observe_heading``.

    Attributes
    ----------
    scaling : ObservationScaling
        With the law and heading blocks this observation holds.
    law, heading, state : LawTracker, HeadingFeature, StateTracker or None
    turn, offset : ndarray, shape (n,)
        Integral of the broadcast turn rates this episode (rad / unit beta) and the episodes'
        initial-heading offsets (a training curriculum; 0 in closed loop).
    """

    def __init__(
        self,
        task: Task,
        scaling: ObservationScaling,
        n: int = 1,
        *,
        observe_law=False,
        observe_moments: bool = True,
        observe_heading: bool = False,
        observe_state=None,
    ):
        if (
            observe_law not in LAW_OPTIONS
            or isinstance(observe_law, (int, float))
            and not isinstance(observe_law, bool)
        ):
            raise ValueError(f"observe_law must be True, False or 'evidence', got {observe_law!r}")
        if not isinstance(observe_heading, (bool, np.bool_)):
            raise TypeError("observe_heading must be a bool")
        if not observe_moments and not observe_law:
            raise ValueError("observe_moments=False needs observe_law=True (the policy would observe only the time)")
        self.n = int(n)
        self.law_evidence = observe_law == "evidence"
        self.law = LawTracker.for_task(task, self.law_evidence) if observe_law else None
        if self.law is not None:
            scaling = scaling.with_law(self.law.n_features, bool(observe_moments))
        self.heading = HeadingFeature.for_task(task) if observe_heading else None
        if self.heading is not None:
            scaling = scaling.with_heading(self.heading.n_features)
        self.spec: StateSpec | None = as_state_spec(observe_state)
        if self.spec is not None and (self.law is not None or self.heading is not None):
            raise ValueError("observe_state cannot be combined with observe_law or observe_heading")
        self.state = None if self.spec is None else StateTracker(self.spec, task, self.n)
        self.scaling = scaling
        self.tau = float(task.tau)
        self.turn = np.zeros(self.n)
        self.offset = np.zeros(self.n)
        self._law: np.ndarray | None = None

    @property
    def observes_law(self) -> bool:
        return self.law is not None

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Observation-space ``(low, high)``, float32 of the observation's length."""
        s = self.scaling
        low = np.full(s.obs_dim, -s.obs_clip, dtype=np.float32)
        high = np.full(s.obs_dim, s.obs_clip, dtype=np.float32)
        low[-1], high[-1] = 0.0, 1.0
        if self.state is not None:
            low, high = self.state.observation_bounds(low, high, s.n_moments, s.obs_clip)
        return low, high

    def reset(self, positions: np.ndarray, offset=None) -> None:
        """Start the episodes from the positions observed at step 0, ``(n, n_tracked, 2)``.

        ``offset`` (scalar or (n,)): the initial-heading offsets (default: keep :attr:`offset`).
        """
        if offset is not None:
            self.offset = np.broadcast_to(np.asarray(offset, dtype=float), (self.n,)).copy()
        self.turn = np.zeros(self.n)
        self._law = None if self.law is None else self.law.reset(positions)
        if self.state is not None:
            self.state.reset(positions, self.offset)

    def filter(self, u, v, positions: np.ndarray) -> None:
        """The law filter follows one simulator step: inputs ``u``, ``v`` (n,), positions ``(n, n_tracked, 2)`` after it."""
        if self.law is not None:
            self._law = self.law.update(u, v, positions)

    def advance(self, u, v) -> None:
        """One simulator step of the broadcast inputs ``u``, ``v`` (scalars or (n,)): turn integral, design state."""
        if self.state is not None:
            self.state.step(u, v, self.tau)
        self.turn += u * self.tau

    def observe(self, positions: np.ndarray, step, moments: np.ndarray | None = None) -> np.ndarray:
        """The observations ``(n, D)`` (float32) at ``step`` of the tracked positions ``(n, n_tracked, 2)``.

        ``moments`` (``(n, K)``): their sample moments when the caller has them already.
        """
        if self.state is not None:
            return self.state.observe(self.scaling, positions, step)
        heading = None if self.heading is None else self.heading.features(self.turn, self.offset)
        if moments is not None and self.law is None:
            return self.scaling.observe_moments(moments, step, heading=heading)
        return self.scaling.observe(positions, step, self._law, heading)

    def get_state(self) -> dict:
        return {
            "turn": self.turn.tolist(),
            "heading_offset": self.offset.tolist(),
            "law_tracker": None if self.law is None else self.law.get_state(),
            "state_tracker": None if self.state is None else self.state.get_state(),
        }

    def set_state(self, d: dict) -> None:
        self.turn = np.array(d["turn"], dtype=float)
        self.offset = np.array(d["heading_offset"], dtype=float)
        if self.law is not None:
            if d.get("law_tracker") is None:
                raise ValueError("state has no law_tracker (it was taken without observe_law)")
            self._law = self.law.set_state(d["law_tracker"])
        if self.state is not None:
            self.state.set_state(d["state_tracker"])
