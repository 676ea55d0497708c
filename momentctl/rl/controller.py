"""A trained moment-latent PPO policy as a momentctl controller.

:class:`PPOController` implements the closed-loop :class:`momentctl.controllers.Policy`
protocol: at each step it computes its own observation (the sample moments of the
``n_tracked`` robots it is shown, scaled exactly as in training, plus the normalized time)
and returns the broadcast input ``(u, v)`` of the policy's mean action (deterministic by
default). :meth:`PPOController.to_control_signal` replays it on one freshly drawn tracked
set and returns the open-loop :class:`~momentctl.controls.ControlSignal` it produced (the
paper replays learned inputs open loop on TurtleBot3s).

Files: :meth:`PPOController.save` writes ONE zip archive (atomically) holding the SB3 model
zip (``sb3_model.zip``) and ``momentctl.json`` (format ``momentctl.PPOController``, version
1: task name and bounds, observation scaling, n_tracked, training history; version 2 adds
``obs_normalization``, the frozen running mean / variance of a policy trained behind SB3's
``VecNormalize``, see :class:`ObsNormalizer`; ``action_repeat``, absent = 1); version 3 adds the identified-law
observation, ``scaling.law`` / ``scaling.moments`` and ``law_filter``: such a policy runs the
online beta filter of :mod:`momentctl.rl.law` in the closed loop. Versions 1 and 2 load
unchanged; older momentctl refuses a version-3 file with a message naming the version). Version 4
is written only by policies that use one of the cold options of issue 11's third session, and adds
their fields: ``scaling.heading`` and ``heading_feature`` (``observe_heading``,
:class:`~momentctl.rl.heading.HeadingFeature`: such a policy integrates the turn rates it broadcast in
the closed loop); ``symmetry`` (the mirror of :mod:`momentctl.rl.symmetry`, or null: such a policy keeps
the latched mirror sign); ``increments`` (the incremental-input scale of :mod:`momentctl.rl.exploration`,
or null: such a policy keeps its held inputs as state); ``observe_prediction`` (such a policy steps the
design swarm's quadrature ensemble under its own inputs); ``law_filter.evidence`` (the held, tested
features of ``observe_law="evidence"``, with the task's known heading; absent: False) and
``shifted_controls`` (the mean-shifted plans of the functional reading,
:func:`momentctl.rl.robust.shifted_plans`; absent: none); ``observe_state`` (the
:class:`~momentctl.rl.state_features.StateSpec` of issue 11's fourth session as an object, or absent: such a
policy steps the design law's beta nodes under its own inputs and, with ``moments="cv"``, keeps the tracked
robots' step-0 positions); ``heading_action`` (the heading-level action
map of :mod:`momentctl.rl.heading_action`, :class:`~momentctl.rl.heading_action.HeadingAction`; absent:
turn-rate actions). Without any of them files stay version 3.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from .._io import FormatError, atomic_open
from .._validation import check_positive_int
from ..controls import ControlSignal
from ..tasks import READINGS, Task, from_record, task_record
from .env import ObservationScaling, check_base_controls, scale_actions

__all__ = ["PPOController", "ObsNormalizer"]

_FORMAT = "momentctl.PPOController"
#: 6: a law gate with the model-checked mean gain (``policy_gate.mean_check``); 5: policies with the law gate
#: inside (``policy_gate``, :mod:`momentctl.rl.gated_policy`); 4: the options below.
_VERSION = 6
_VERSION_GATE = 5
_VERSION_OPTIONS = 4
#: The version written by policies without the version-4 options (readable by older momentctl).
_VERSION_PLAIN = 3


class ObsNormalizer:
    """Frozen observation statistics of SB3's ``VecNormalize``: ``clip((obs - mean) / sqrt(var + eps))``.

    The same float64 arithmetic and float32 cast as ``VecNormalize.normalize_obs``, so a
    policy acts bit-identically on a live ``VecNormalize`` and on a loaded archive.
    """

    def __init__(self, mean, var, count: float, clip_obs: float, epsilon: float):
        self.mean = np.array(mean, dtype=np.float64)
        self.var = np.array(var, dtype=np.float64)
        self.count, self.clip_obs, self.epsilon = float(count), float(clip_obs), float(epsilon)

    @classmethod
    def from_vec_normalize(cls, vn) -> "ObsNormalizer":
        """A frozen copy of a ``VecNormalize``'s current observation statistics."""
        return cls(vn.obs_rms.mean, vn.obs_rms.var, vn.obs_rms.count, vn.clip_obs, vn.epsilon)

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        return np.clip((obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip_obs, self.clip_obs).astype(np.float32)

    def to_dict(self) -> dict:
        # JSON floats round-trip exactly (shortest repr), so loading gives the same actions bit for bit.
        return {"mean": self.mean.tolist(), "var": self.var.tolist(), "count": self.count, "clip_obs": self.clip_obs,
                "epsilon": self.epsilon}

    @classmethod
    def from_dict(cls, d: dict) -> "ObsNormalizer":
        return cls(d["mean"], d["var"], d["count"], d["clip_obs"], d["epsilon"])


def _jsonable(obj):
    from ..controls import _jsonable as j

    return j(obj)


class PPOController:
    """A stable-baselines3 PPO policy acting on moment observations.

    Parameters
    ----------
    model : stable_baselines3.PPO
        The trained model (only ``model.policy`` is used to act).
    task : Task
        The task it was trained on (grid, bounds, swarm for :meth:`to_control_signal`).
    scaling : ObservationScaling
        The observation map used in training.
    n_tracked : int
        Robots observed in training (used by :meth:`to_control_signal`).
    deterministic : bool, default True
        Act with the policy's mean action (``False``: sample from its Gaussian).
    history : dict, optional
        Learning curve and training metadata (stored in saved files).
    base_controls : ControlSignal, optional
        For a residual policy: the open-loop signal its actions are added to (see
        :class:`~momentctl.rl.env.MomentLatentEnv`).
    obs_normalizer : ObsNormalizer or VecNormalize, optional
        Applied to the observation before the network (the live ``VecNormalize`` during
        training; a frozen :class:`ObsNormalizer` in saved archives).
    residual : {"add", "gain"}, default "add"
        How a residual policy's action modifies ``base_controls`` (:func:`~momentctl.rl.env.scale_actions`).
    action_repeat : int, default 1
        Simulator steps per decision, as in training (:class:`~momentctl.rl.env.MomentLatentEnv`):
        :meth:`act` decides at steps ``0, k, 2k, ...`` and holds that decision in between.
    heading : HeadingFeature, optional
        The nominal-heading observation of a policy trained with ``observe_heading``
        (:mod:`momentctl.rl.heading`): :meth:`act` integrates the turn rates it returned.
    symmetry : Mirror, optional
        Mirror-symmetry reduction as in training (:mod:`momentctl.rl.symmetry`): :meth:`act`
        keeps the nominal turn integral of the inputs it returned and the latched sign, observes
        the mirrored positions once the sign is -1 and flips its turn action.
    increments : float, optional
        Incremental inputs as in training (:mod:`momentctl.rl.exploration`): the policy's action
        changes the inputs it holds, and it observes them.
    observe_prediction : bool or "both", default False
        As in training (:class:`~momentctl.rl.env.MomentLatentEnv`): the policy observes the moments
        of the infinite DESIGN swarm under the inputs this controller returned (it steps the task's
        quadrature ensemble itself), not the tracked robots: an open-loop policy; ``"both"``: the
        tracked robots' moments and the prediction.
    observe_state : StateSpec, str or dict, optional
        As in training (:mod:`momentctl.rl.state_features`): :meth:`act` steps the design law's beta
        nodes under the inputs it returned and observes their features (and the moment block of the
        spec: with ``"cv"`` the tracked robots' moments de-noised by their own step-0 positions).
    heading_action : HeadingAction, optional
        Heading-level turn actions as in training (:mod:`momentctl.rl.heading_action`): at each
        decision :meth:`act` turns the policy's heading level (renewed every ``hold`` decisions)
        into the held turn rate from the integral of the turn rates it returned.
    """

    def __init__(self, model, task: Task, scaling: ObservationScaling, n_tracked: int = 30, *,
                 deterministic: bool = True, history: dict | None = None, base_controls: ControlSignal | None = None, obs_normalizer=None,
                 residual: str = "add", action_repeat: int = 1, alt_controls: ControlSignal | None = None,
                 heading=None, symmetry=None, increments: float | None = None,
                 observe_prediction: bool | str = False, law_evidence: bool = False,
                 shifted_controls: tuple[ControlSignal, ControlSignal] | None = None, heading_action=None,
                 observe_state=None):
        if not isinstance(task, Task):
            raise TypeError(f"task must be a momentctl.tasks.Task, got {type(task).__name__}")
        if not isinstance(scaling, ObservationScaling):
            raise TypeError(f"scaling must be an ObservationScaling, got {type(scaling).__name__}")
        self.model = model
        self.task = task
        self.scaling = scaling
        self.n_tracked = check_positive_int(n_tracked, "n_tracked")
        self.deterministic = bool(deterministic)
        self.history: dict = dict(history or {})
        self.base_controls = check_base_controls(base_controls, task)
        self.obs_normalizer = obs_normalizer
        self.residual = residual
        self.action_repeat = check_positive_int(action_repeat, "action_repeat")
        self._held: tuple[int, np.ndarray] | None = None  # (decision step, normalized action) of act()
        self.alt_controls = check_base_controls(alt_controls, task)
        self.law_evidence = bool(law_evidence)
        from .robust import decision_step

        self.warp_from = decision_step(task) if self.law_evidence and residual == "plans" else None
        self.shifted_controls = None if shifted_controls is None else tuple(check_base_controls(c, task) for c in shifted_controls)
        if self.shifted_controls is not None and len(self.shifted_controls) != 2:
            raise ValueError("shifted_controls must be two control signals (slower law's plan, faster law's plan)")
        self._law_tracker = None
        self._last_input: tuple[float, float] | None = None
        from .heading import HeadingFeature

        if heading is not None and not isinstance(heading, HeadingFeature):
            raise TypeError(f"heading must be a HeadingFeature, got {type(heading).__name__}")
        if (0 if heading is None else heading.n_features) != scaling.heading:
            raise ValueError(f"scaling observes {scaling.heading} heading features, heading= gives "
                             f"{0 if heading is None else heading.n_features}")
        self.heading = heading
        self._turn = 0.0  # U(t): the integral of the turn rates act() returned this episode
        from .symmetry import Mirror, MirrorLatch

        if symmetry is not None and not isinstance(symmetry, Mirror):
            raise TypeError(f"symmetry must be None or a momentctl.rl.symmetry.Mirror, got {type(symmetry).__name__}")
        if symmetry is not None and base_controls is not None:
            raise ValueError("symmetry is for cold policies (base_controls must be None)")
        self.symmetry = symmetry
        self._latch = None if symmetry is None else MirrorLatch(symmetry, 1)
        from .exploration import InputIntegrator, check_increments

        self.increments = check_increments(increments)
        if self.increments is not None and base_controls is not None:
            raise ValueError("increments is for cold policies (base_controls must be None)")
        self._integrator = None if self.increments is None else InputIntegrator(self.increments, 1)
        if not (isinstance(observe_prediction, (bool, np.bool_)) or observe_prediction == "both"):
            raise ValueError(f"observe_prediction must be False, True or 'both', got {observe_prediction!r}")
        self.observe_prediction = "both" if observe_prediction == "both" else bool(observe_prediction)
        self._ensemble = task.swarm.quadrature(16) if self.observe_prediction else None
        self._ens_states = None
        if heading is not None and (symmetry is not None or self.increments is not None or self.observe_prediction):
            raise ValueError("heading (observe_heading) cannot be combined with symmetry, increments or "
                             "observe_prediction")
        from .heading_action import HeadingAction

        if heading_action is not None and not isinstance(heading_action, HeadingAction):
            raise TypeError(f"heading_action must be None or a HeadingAction, got {type(heading_action).__name__}")
        if heading_action is not None and (base_controls is not None or symmetry is not None or self.increments is not None):
            raise ValueError("heading_action is for cold policies without symmetry or increments (base_controls must be None)")
        self.heading_action = heading_action
        self._levels = None if heading_action is None else heading_action.levels(1)
        from .state_features import StateTracker, as_state_spec

        self.observe_state = as_state_spec(observe_state)
        if self.observe_state is not None and (base_controls is not None or heading is not None or symmetry is not None
                                               or self.increments is not None or self.observe_prediction
                                               or scaling.law):
            raise ValueError("observe_state is for cold policies without base_controls, heading, symmetry, increments, "
                             "observe_prediction or law features")
        self._state = None if self.observe_state is None else StateTracker(self.observe_state, task, 1)

    @property
    def observe_law(self) -> bool:
        """Whether the policy observes the identified-law features (it then filters online in :meth:`act`)."""
        return self.scaling.law > 0

    @property
    def policy(self):
        return self.model.policy

    # ------------------------------------------------------------------ acting
    def normalized_actions(self, obs: np.ndarray, deterministic: bool | None = None) -> np.ndarray:
        """Policy actions in [-1, 1]^2 (clipped) for observations ``(..., K + 1)``, shape (..., 2)."""
        det = self.deterministic if deterministic is None else deterministic
        obs = np.asarray(obs, dtype=np.float32)
        flat = obs.reshape(-1, obs.shape[-1])
        if self.obs_normalizer is not None:
            flat = self.obs_normalizer.normalize_obs(flat)
        act, _ = self.model.policy.predict(flat, deterministic=det)
        return np.clip(act, -1.0, 1.0).reshape(obs.shape[:-1] + (2,))

    def actions(self, tracked_positions: np.ndarray, step, deterministic: bool | None = None,
                law: np.ndarray | None = None, heading: np.ndarray | None = None) -> np.ndarray:
        """Physical ``(u, v)`` for tracked positions ``(..., n, 2)`` at ``step``, shape (..., 2).

        A fresh decision from these positions (no action repeat: :meth:`act` holds decisions).
        ``law`` (``(..., 3)``): the identified-law features, needed iff :attr:`observe_law`
        (:meth:`act` computes them itself with an online filter). ``heading`` (``(..., 2 or 3)``): the
        nominal-heading features (:class:`~momentctl.rl.heading.HeadingFeature`), needed iff the
        policy observes them (:meth:`act` integrates them itself).
        """
        if self._state is not None:
            raise ValueError("a policy with observe_state keeps the design swarm's node state: use act() over an episode")
        a = self.normalized_actions(self.scaling.observe(tracked_positions, step, law, heading), deterministic)
        return self._physical(a, step)

    def _physical(self, a: np.ndarray, step) -> np.ndarray:
        u, v = scale_actions(a, self.task.u_max, self.task.v_max, self.base_controls, int(step), self.residual,
                             self.alt_controls, shifted=self.shifted_controls, warp_from=self.warp_from)
        return np.stack([u, v], axis=-1)

    def reset(self, task, rng: np.random.Generator) -> None:
        """Policy protocol: check the task is compatible (same grid and moment scaling)."""
        if task.n_steps != self.scaling.n_steps:
            raise ValueError(f"controller was trained for {self.scaling.n_steps} steps, task {task.name!r} has {task.n_steps}")
        if task.u_max != self.task.u_max or task.v_max != self.task.v_max:
            raise ValueError(f"controller was trained with bounds u_max={self.task.u_max}, v_max={self.task.v_max}; "
                             f"task {task.name!r} has u_max={task.u_max}, v_max={task.v_max}")
        # Its observation is the moment error to ITS target at ITS order: on another target or
        # grid the policy would act on a meaningless input.
        if (task.order != self.task.order or not np.isclose(task.tau, self.task.tau)
                or not np.allclose(task.target_moments(), self.task.target_moments())):
            raise ValueError(f"controller was trained on task {self.task.name!r} (order {self.task.order}, tau {self.task.tau}); "
                             f"task {task.name!r} (order {task.order}, tau {task.tau}) has another target, order or grid")
        # A fresh filter per episode: it is (re)started on the first observation in act().
        self._law_tracker, self._last_input = None, None
        self._turn = 0.0
        if self._latch is not None:
            self._latch.reset()
        if self._integrator is not None:
            self._integrator.reset()
        if not self.deterministic:
            # Stochastic actions come from torch's generator: seed it from the episode's
            # generator so that the same seeds give the same rollouts.
            import torch

            torch.manual_seed(int(rng.integers(2**62)))
        self._held = None

    def act(self, step: int, t: float, tracked_positions: np.ndarray) -> tuple[float, float]:
        """Policy protocol: broadcast ``(u, v)`` from the tracked robots' positions (n_tracked, 2).

        With ``action_repeat = k`` the policy decides at steps ``0, k, 2k, ...`` (from the
        positions it sees then) and holds that action (a residual's base signal still varies
        per step), exactly as in training. A law-observing policy filters every step.
        """
        step = int(step)
        pos = np.asarray(tracked_positions, dtype=float)
        law = None
        if self.observe_law:
            if self._law_tracker is None or step == 0 or self._last_input is None:
                from .law import LawTracker, tracker_kwargs

                # Prior: the DESIGN law the policy was trained around (not the swarm it faces).
                self._law_tracker = LawTracker(self.task.swarm.beta, self.task.tau,
                                               **tracker_kwargs(self.task, self.law_evidence))
                law = self._law_tracker.reset(pos[None])[0]
            else:
                # The loop applies the input this method returned (already within the bounds).
                law = self._law_tracker.update(np.array([self._last_input[0]]), np.array([self._last_input[1]]), pos[None])[0]
        if step == 0:
            self._turn = 0.0
        decision = step - step % self.action_repeat
        if step == decision or self._held is None or self._held[0] != decision:
            # (A step inside a block whose decision this controller did not make -- no reset, skipped
            # steps -- decides from what it sees now.)
            if step == 0:
                for state in (self._latch, self._integrator):
                    if state is not None:
                        state.reset()
                if self._ensemble is not None:
                    self._ens_states = self._ensemble.states0.copy()
            if step == 0 and self._state is not None:
                self._state.reset(pos[None])  # the tracked set is fixed over the episode: its start
            if self._latch is not None:
                self._latch.update()  # the turn integral of the inputs returned so far
                pos = self._latch.canonical_positions(pos[None])[0]
            if self._ensemble is not None:
                m = self._ensemble.moments(self._ens_states[:, :2], self.scaling.order)
                if self._latch is not None:
                    m = self._latch.canonical_moments(m[None], self.scaling.order)[0]
            if self._state is not None:
                obs = self._state.observe(self.scaling, pos[None], step)[0]
            elif self.observe_prediction is True:
                obs = self.scaling.observe_moments(m, step)
            else:
                heading = None if self.heading is None else self.heading.features(self._turn)
                obs = self.scaling.observe(pos, step, law, heading)
                if self.observe_prediction == "both":
                    from .env import insert_prediction

                    obs = insert_prediction(obs, self.scaling, m, step)
            if self._integrator is not None:
                from .exploration import insert_input_features

                obs = insert_input_features(obs, self._integrator.features(None if self._latch is None else self._latch.s)[0])
            a = self.normalized_actions(obs)
            if self._latch is not None:
                a = self._latch.physical_actions(a[None])[0]
            if self._integrator is not None:
                a = self._integrator.apply(a[None])[0]
            if self.heading_action is not None:
                # The nominal heading of the inputs returned so far; the decision is held to the next one or the horizon.
                n_sub = min(self.action_repeat, self.task.n_steps - decision)
                a = self._levels.apply(a[None], self._turn, n_sub, decision // self.action_repeat)[0]
            self._held = (decision, a)
        a = self._held[1]
        if self._levels is not None:
            a = self._levels.at(a[None], step - self._held[0])[0]  # (turn first: turn, then drive)
        u, v = self._physical(a, step)
        if self._latch is not None:
            self._latch.add_turn(np.array([u]), self.task.tau)
        if self._ensemble is not None:
            from ..simulate import unicycle_step

            # The loop applies exactly this input (already within the bounds): predict the design swarm under it.
            self._ens_states = unicycle_step(self._ens_states, self._ensemble.beta, float(u), float(v), self.task.tau)
        if self._state is not None:
            self._state.step(float(u), float(v), self.task.tau)  # the loop applies exactly this input
        self._last_input = (float(u), float(v))
        # The loop broadcasts the input returned (within the bounds): the nominal heading follows it.
        self._turn += float(u) * self.task.tau
        return float(u), float(v)

    def to_control_signal(self, task: Task | None = None, rng: np.random.Generator | None = None) -> ControlSignal:
        """The open-loop signal this policy produces on one freshly drawn tracked set.

        Parameters
        ----------
        task : Task, optional
            Default: the training task.
        rng : numpy.random.Generator
            Draws the ``n_tracked`` robots.

        Returns
        -------
        ControlSignal
            On ``task.times``, with metadata naming the controller.
        """
        from ..controllers import run_closed_loop

        task = self.task if task is None else task
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        robots = task.swarm.sample(self.n_tracked, rng)
        res = run_closed_loop(task, robots, self, rng, n_tracked=self.n_tracked)
        c = res.controls
        return ControlSignal(c.times, c.u, c.v, {"controller": "momentctl.rl.PPOController", "task": task.name,
                                                  "n_tracked": self.n_tracked})

    # ------------------------------------------------------------------ files
    def _meta(self) -> dict[str, Any]:
        t = self.task
        gate = self._policy_gate()
        return {
            "format": _FORMAT,
            # Without the version-4 options the file is a version-3 file (older momentctl still reads it).
            "format_version": (_VERSION if gate is not None and gate.mean_check is not None else
                               _VERSION_GATE if gate is not None else
                               _VERSION_OPTIONS if self.heading is not None or self.symmetry is not None
                               or self.increments is not None or self.observe_prediction or self.law_evidence
                               or self.shifted_controls is not None or self.heading_action is not None
                               or self.observe_state is not None
                               else _VERSION_PLAIN),
            # (descriptive: the SB3 model carries the gate itself; load checks the two agree)
            "policy_gate": None if gate is None else gate.to_dict(),
            "task": task_record(t),
            "scaling": self.scaling.to_dict(),
            "n_tracked": self.n_tracked,
            "deterministic": self.deterministic,
            "history": _jsonable(self.history),
            "base_controls": None if self.base_controls is None else
            {"times": self.base_controls.times.tolist(), "u": self.base_controls.u.tolist(), "v": self.base_controls.v.tolist()},
            "residual": self.residual,
            "obs_normalization": None if self.obs_normalizer is None else self._frozen_normalizer().to_dict(),
            "action_repeat": self.action_repeat,
            "alt_controls": None if self.alt_controls is None else
            {"times": self.alt_controls.times.tolist(), "u": self.alt_controls.u.tolist(), "v": self.alt_controls.v.tolist()},
            "symmetry": None if self.symmetry is None else self.symmetry.to_dict(),
            "increments": self.increments,
            "observe_prediction": self.observe_prediction,
            "law_filter": None if not self.observe_law else
            {"class": "momentctl.identification.OnlineBetaFilter", "prior": "task.swarm.beta", "n_features": self.scaling.law,
             "evidence": self.law_evidence},
            "shifted_controls": None if self.shifted_controls is None else
            [{"times": c.times.tolist(), "u": c.u.tolist(), "v": c.v.tolist()} for c in self.shifted_controls],
            **({} if self.heading is None else {"heading_feature": self.heading.to_dict()}),
            **({} if self.heading_action is None else {"heading_action": self.heading_action.to_dict()}),
            **({} if self.observe_state is None else {"observe_state": self.observe_state.to_dict()}),
        }

    def _policy_gate(self):
        """The :class:`~momentctl.rl.gated_policy.GatePrior` inside the policy, or None."""
        return getattr(self.model.policy, "gate", None)

    def _frozen_normalizer(self) -> ObsNormalizer:
        n = self.obs_normalizer
        return n if isinstance(n, ObsNormalizer) else ObsNormalizer.from_vec_normalize(n)

    def save_to(self, fileobj) -> None:
        """Write the archive to an open binary file object."""
        buf = io.BytesIO()
        self.model.save(buf)
        with zipfile.ZipFile(fileobj, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("momentctl.json", json.dumps(self._meta(), indent=1, allow_nan=False))
            zf.writestr("sb3_model.zip", buf.getvalue())

    def save(self, path: str | os.PathLike) -> Path:
        """Write the controller as one zip archive, atomically (temporary file + rename). Returns the path."""
        with atomic_open(path, "wb") as fh:
            self.save_to(fh)
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike, task: Task | None = None, *, env=None, **load_kwargs) -> "PPOController":
        """Read a controller written by :meth:`save`.

        Parameters
        ----------
        path : path-like
        task : Task, optional
            The task to attach; default the registered task of the stored name (with the stored
            order, horizon and bounds). Needed for a task that is not registered.
        env : VecEnv, optional
            Environment to attach to the SB3 model (to continue training).
        **load_kwargs
            Passed to ``PPO.load``.
        """
        from .train import _ppo_class

        meta, model_bytes = _read_archive(path)
        tm = meta["task"]
        if task is None:
            task = from_record(tm, path)
        try:
            model = _ppo_class().load(io.BytesIO(model_bytes), env=env, device="cpu", **load_kwargs)
        except (ValueError, KeyError, TypeError, RuntimeError, EOFError, AssertionError, zipfile.BadZipFile) as exc:
            # (SB3 reports a zip without its "data" member by an assert.)
            raise FormatError(f"{path}: member sb3_model.zip is not a loadable SB3 model ({type(exc).__name__}: "
                              f"{_short(exc)})") from exc
        _check_finite_parameters(model, path)
        gate = getattr(model.policy, "gate", None)
        if (None if gate is None else gate.to_dict()) != meta.get("policy_gate"):
            raise FormatError(f"{path}: field policy_gate {meta.get('policy_gate')!r:.120} does not match the gate of the "
                              f"stored policy ({None if gate is None else gate.to_dict()!r:.120})")
        b = meta.get("base_controls")
        try:
            base = None if b is None else ControlSignal(np.array(b["times"]), np.array(b["u"]), np.array(b["v"]))
            b = meta.get("alt_controls")  # version >= 3
            alt = None if b is None else ControlSignal(np.array(b["times"]), np.array(b["u"]), np.array(b["v"]))
            b = meta.get("shifted_controls")  # version >= 4
            shifted = None if b is None else tuple(ControlSignal(np.array(c["times"]), np.array(c["u"]), np.array(c["v"]))
                                                   for c in b)
        except (TypeError, ValueError) as exc:
            raise FormatError(f"{path}: field base_controls is not a valid control signal ({exc})") from exc
        nrm = meta.get("obs_normalization")  # version >= 2; absent in version 1
        try:
            normalizer = None if nrm is None else ObsNormalizer.from_dict(nrm)
        except (TypeError, ValueError, KeyError) as exc:
            raise FormatError(f"{path}: field obs_normalization is not valid observation statistics ({exc})") from exc
        from .exploration import check_increments
        from .heading import HeadingFeature
        from .heading_action import HeadingAction
        from .state_features import StateSpec
        from .symmetry import Mirror

        def optional(key: str, build, what: str):
            """A version-4 field of the archive: None where absent, else ``build(value)`` or a FormatError."""
            raw = meta.get(key)
            try:
                return None if raw is None else build(raw)
            except (TypeError, ValueError, KeyError) as exc:
                raise FormatError(f"{path}: field {key} is not a valid {what} ({exc})") from exc

        heading = optional("heading_feature", HeadingFeature.from_dict, "nominal-heading feature")
        symmetry = optional("symmetry", Mirror.from_dict, "mirror")
        try:
            increments = check_increments(meta.get("increments"))
        except ValueError as exc:
            raise FormatError(f"{path}: field increments: {exc}") from exc
        heading_action = optional("heading_action", HeadingAction.from_dict, "heading-level action map")
        observe_state = optional("observe_state", StateSpec.from_dict, "state spec")
        return cls(model, task, ObservationScaling.from_dict(meta["scaling"]), int(meta["n_tracked"]),
                   deterministic=bool(meta.get("deterministic", True)), history=meta.get("history") or {},
                   base_controls=base, obs_normalizer=normalizer, residual=meta.get("residual", "add"),
                   action_repeat=meta.get("action_repeat", 1), alt_controls=alt, heading=heading, symmetry=symmetry,
                   increments=increments, observe_prediction=meta.get("observe_prediction", False),
                   law_evidence=bool((meta.get("law_filter") or {}).get("evidence", False)), shifted_controls=shifted,
                   heading_action=heading_action, observe_state=observe_state)


# ------------------------------------------------------------------ archive validation
def _short(exc: BaseException, n: int = 200) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= n else text[: n - 3] + "..."


def _read_archive(path) -> tuple[dict, bytes]:
    """Members of a controller archive, every field :meth:`PPOController.load` reads checked.

    Raises FormatError naming the file and the member or field at fault.
    """
    try:
        with zipfile.ZipFile(path, "r") as zf:
            names = zf.namelist()
            if "momentctl.json" not in names or "sb3_model.zip" not in names:
                raise FormatError(f"{path}: not a momentctl PPOController archive (members: {names})")
            raw_meta = zf.read("momentctl.json")
            model_bytes = zf.read("sb3_model.zip")
    except (zipfile.BadZipFile, EOFError, zipfile.LargeZipFile) as exc:  # truncated, or not a zip at all
        raise FormatError(f"{path}: not a valid zip archive ({_short(exc)})") from exc
    except (OSError, ValueError) as exc:
        if isinstance(exc, (FileNotFoundError, IsADirectoryError, PermissionError, FormatError)):
            raise
        raise FormatError(f"{path}: cannot read the archive ({type(exc).__name__}: {_short(exc)})") from exc
    try:
        meta = json.loads(raw_meta)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FormatError(f"{path}: member momentctl.json is not valid JSON ({exc})") from exc
    if not isinstance(meta, dict):
        raise FormatError(f"{path}: member momentctl.json must hold a JSON object, found {type(meta).__name__}")
    if meta.get("format") != _FORMAT:
        raise FormatError(f"{path}: expected format {_FORMAT!r}, found {meta.get('format')!r}")
    version = meta.get("format_version")
    if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version <= _VERSION:
        raise FormatError(f"{path}: format_version {version!r} not supported (1..{_VERSION})")

    def field(obj, key, where, kind):
        if not isinstance(obj, dict) or key not in obj:
            raise FormatError(f"{path}: field {where}{key} is missing")
        v = obj[key]
        ok = {"int": isinstance(v, int) and not isinstance(v, bool) and v >= 1,
              "pos": isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) and v > 0,
              "str": isinstance(v, str),
              "dict": isinstance(v, dict),
              "bool": isinstance(v, bool)}[kind]
        if not ok:
            want = {"int": "an integer >= 1", "pos": "a positive finite number", "str": "a string", "dict": "an object",
                    "bool": "true or false"}[kind]
            raise FormatError(f"{path}: field {where}{key} must be {want}, got {v!r:.80}")
        return v

    tm = field(meta, "task", "", "dict")
    field(tm, "name", "task.", "str")
    for k in ("order", ):
        field(tm, k, "task.", "int")
    for k in ("T", "tau", "u_max", "v_max"):
        field(tm, k, "task.", "pos")
    if tm.get("reading", "independent") not in READINGS:
        raise FormatError(f"{path}: field task.reading must be one of {READINGS}, got {tm.get('reading')!r:.80}")
    sc = field(meta, "scaling", "", "dict")
    field(sc, "order", "scaling.", "int")
    field(sc, "n_steps", "scaling.", "int")
    field(sc, "obs_clip", "scaling.", "pos")
    law = sc.get("law", 0)
    if isinstance(law, bool) or not isinstance(law, int) or law < 0:
        raise FormatError(f"{path}: field scaling.law must be an integer >= 0, got {law!r:.80}")
    if law and version < 3:
        raise FormatError(f"{path}: field scaling.law needs format_version 3, the file says {version}")
    hd = sc.get("heading", 0)
    if isinstance(hd, bool) or not isinstance(hd, int) or hd not in (0, 2, 3):
        raise FormatError(f"{path}: field scaling.heading must be 0, 2 or 3, got {hd!r:.80}")
    if hd and version < 4:
        raise FormatError(f"{path}: field scaling.heading needs format_version 4, the file says {version}")
    if bool(hd) != isinstance(meta.get("heading_feature"), dict):
        raise FormatError(f"{path}: fields scaling.heading and heading_feature must come together")
    for k in ("symmetry", "increments", "observe_prediction", "heading_action", "observe_state"):
        if meta.get(k) not in (None, False) and version < 4:
            raise FormatError(f"{path}: field {k} needs format_version 4, the file says {version}")
    pg = meta.get("policy_gate")
    if pg is not None and (not isinstance(pg, dict) or version < _VERSION_GATE):
        raise FormatError(f"{path}: field policy_gate must be a dict and needs format_version 5, the file says "
                          f"{version} with {type(pg).__name__}")
    if isinstance(pg, dict) and pg.get("mean_check") is not None and version < 6:
        raise FormatError(f"{path}: field policy_gate.mean_check needs format_version 6, the file says {version}")
    if meta.get("observe_prediction", False) not in (False, True, "both"):
        raise FormatError(f"{path}: field observe_prediction must be true, false or 'both', got {meta.get('observe_prediction')!r:.80}")
    if not isinstance(sc.get("moments", True), bool):
        raise FormatError(f"{path}: field scaling.moments must be true or false, got {sc.get('moments')!r:.80}")
    arrays = {}
    for k in ("center", "scale"):
        if k not in sc:
            raise FormatError(f"{path}: field scaling.{k} is missing")
        try:
            arrays[k] = np.asarray(sc[k], dtype=float)
        except (TypeError, ValueError):
            raise FormatError(f"{path}: field scaling.{k} must be a list of numbers") from None
        if arrays[k].ndim != 1 or not np.all(np.isfinite(arrays[k])):
            raise FormatError(f"{path}: field scaling.{k} must be a flat list of finite numbers")
    if arrays["center"].shape != arrays["scale"].shape:
        raise FormatError(f"{path}: fields scaling.center and scaling.scale differ in length")
    if not np.all(arrays["scale"] > 0):
        raise FormatError(f"{path}: field scaling.scale must be positive (observations are divided by it), "
                          f"found {int(np.sum(arrays['scale'] <= 0))} entries <= 0")
    field(meta, "n_tracked", "", "int")
    if "action_repeat" in meta:
        field(meta, "action_repeat", "", "int")
    if "deterministic" in meta:
        field(meta, "deterministic", "", "bool")
    h = meta.get("history")
    if h is not None and not isinstance(h, dict):
        raise FormatError(f"{path}: field history must be an object, got {type(h).__name__}")
    b = meta.get("base_controls")
    if b is not None and not (isinstance(b, dict) and all(k in b for k in ("times", "u", "v"))):
        raise FormatError(f"{path}: field base_controls must be null or an object with times, u, v")
    if not zipfile.is_zipfile(io.BytesIO(model_bytes)):
        raise FormatError(f"{path}: member sb3_model.zip is not a zip archive (SB3 model files are zips)")
    return meta, model_bytes


def _check_finite_parameters(model, path) -> None:
    """NaN/inf weights load without complaint and only fail (or act as NaN) on first use."""
    import torch as th

    for name, t in model.policy.state_dict().items():
        if t.is_floating_point() and not bool(th.isfinite(t).all()):
            raise FormatError(f"{path}: member sb3_model.zip: policy parameter {name!r} holds NaN or inf")
