"""A trained moment-latent PPO policy as a momentctl controller.

:class:`PPOController` implements the closed-loop :class:`momentctl.controllers.Policy`
protocol: at each step it computes its own observation (the sample moments of the
``n_tracked`` robots it is shown, scaled exactly as in training, plus the normalized time)
and returns the broadcast input ``(u, v)`` of the policy's mean action (deterministic by
default). :meth:`PPOController.to_control_signal` replays it on one freshly drawn tracked
set and returns the open-loop :class:`~momentctl.controls.ControlSignal` it produced (the
paper replays learned inputs open loop on TurtleBot3s).

Files: :meth:`PPOController.save` writes ONE zip archive (atomically) holding the SB3 model
zip (``sb3_model.zip``) and ``momentctl.json`` (format ``momentctl.PPOController``). Its
``format_version`` says which fields a reader must understand: 3 for a plain or warm policy
(task name and bounds, observation scaling, ``n_tracked``, training history,
``obs_normalization`` -- the frozen running mean / variance of a policy trained behind SB3's
``VecNormalize``, see :class:`ObsNormalizer` -- ``action_repeat``, the base plans and the
identified-law observation ``scaling.law`` / ``law_filter``); 4 adds ``heading_feature``,
``observe_state`` (the cold default's :class:`~momentctl.rl.state_features.StateSpec`) and
``law_filter.evidence``; 5 the law gate inside the policy (``policy_gate``,
:mod:`momentctl.rl.gated_policy`); 6 its model-checked mean gain (``policy_gate.mean_check``).
Versions 1 to 6 load; files that use an option no longer supported are refused with a
:class:`~momentctl._io.FormatError` naming the field (docs/experiments.md lists those options).
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from .._io import FormatError, atomic_open
from .._validation import check_positive_int
from ..controllers import run_closed_loop
from ..controls import ControlSignal, _jsonable
from ..latent import RESIDUALS, ObservationScaling, decision_step, scale_actions
from ..tasks import READINGS, Task, from_record, task_record
from .env import check_base_controls
from .features import HeadingFeature, ObservationFeatures
from .gated_policy import GatePrior
from .ppo import ObsNormalizer, ppo_class
from .state_features import StateSpec

__all__ = ["PPOController", "ObsNormalizer"]

_FORMAT = "momentctl.PPOController"
#: Versions written (see the module docstring): the lowest one that holds the policy's fields.
_VERSION = 6
_VERSION_GATE = 5
_VERSION_OPTIONS = 4
_VERSION_PLAIN = 3
#: Fields of options that are no longer supported (docs/experiments.md): refused on load.
_REMOVED_FIELDS = ("symmetry", "increments", "observe_prediction", "heading_action", "shifted_controls")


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
    residual : {"add", "plans"}, default "add"
        How a residual policy's action modifies ``base_controls`` (:func:`~momentctl.latent.scale_actions`).
    action_repeat : int, default 1
        Simulator steps per decision, as in training (:class:`~momentctl.rl.env.MomentLatentEnv`):
        :meth:`act` decides at steps ``0, k, 2k, ...`` and holds that decision in between.
    alt_controls : ControlSignal, optional
        The second plan of ``residual="plans"``.
    heading : HeadingFeature, optional
        The nominal-heading observation of a policy trained with ``observe_heading``: :meth:`act`
        integrates the turn rates it returned.
    law_evidence : bool, default False
        The law features are held evidence (``observe_law="evidence"``), as in training.
    observe_state : StateSpec, str or dict, optional
        As in training (:mod:`momentctl.rl.state_features`): :meth:`act` steps the design law's beta
        nodes under the inputs it returned and observes their features.
    """

    def __init__(
        self,
        model,
        task: Task,
        scaling: ObservationScaling,
        n_tracked: int = 30,
        *,
        deterministic: bool = True,
        history: dict | None = None,
        base_controls: ControlSignal | None = None,
        obs_normalizer=None,
        residual: str = "add",
        action_repeat: int = 1,
        alt_controls: ControlSignal | None = None,
        heading: HeadingFeature | None = None,
        law_evidence: bool = False,
        observe_state=None,
    ):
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
        self.warp_from = decision_step(task) if self.law_evidence and residual == "plans" else None
        if heading is not None and not isinstance(heading, HeadingFeature):
            raise TypeError(f"heading must be a HeadingFeature, got {type(heading).__name__}")
        if (0 if heading is None else heading.n_features) != scaling.heading:
            raise ValueError(
                f"scaling observes {scaling.heading} heading features, heading= gives "
                f"{0 if heading is None else heading.n_features}"
            )
        self.heading = heading
        if observe_state is not None and (base_controls is not None or heading is not None or scaling.law):
            raise ValueError("observe_state is for cold policies without base_controls, heading or law features")
        # The closed loop computes the observation as the training environments did (one episode).
        self._features = ObservationFeatures(
            task,
            scaling,
            1,
            observe_law=("evidence" if self.law_evidence else True) if scaling.law else False,
            observe_moments=scaling.moments,
            observe_heading=heading is not None,
            observe_state=observe_state,
        )
        if heading is not None:
            self._features.heading = heading
        self.observe_state = self._features.spec
        self._last_input: tuple[float, float] | None = None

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

    def actions(
        self,
        tracked_positions: np.ndarray,
        step,
        deterministic: bool | None = None,
        law: np.ndarray | None = None,
        heading: np.ndarray | None = None,
    ) -> np.ndarray:
        """Physical ``(u, v)`` for tracked positions ``(..., n, 2)`` at ``step``, shape (..., 2).

        A fresh decision from these positions (no action repeat: :meth:`act` holds decisions).
        ``law`` (``(..., 3)``): the identified-law features, needed iff :attr:`observe_law`
        (:meth:`act` computes them itself with an online filter). ``heading`` (``(..., 3)``): the
        nominal-heading features (:class:`~momentctl.rl.features.HeadingFeature`), needed iff the
        policy observes them (:meth:`act` integrates them itself).
        """
        if self.observe_state is not None:
            raise ValueError(
                "a policy with observe_state keeps the design swarm's node state: use act() over an episode"
            )
        a = self.normalized_actions(self.scaling.observe(tracked_positions, step, law, heading), deterministic)
        return self._physical(a, step)

    def _physical(self, a: np.ndarray, step) -> np.ndarray:
        u, v = scale_actions(
            a,
            self.task.u_max,
            self.task.v_max,
            self.base_controls,
            int(step),
            self.residual,
            self.alt_controls,
            warp_from=self.warp_from,
        )
        return np.stack([u, v], axis=-1)

    def reset(self, task, rng: np.random.Generator) -> None:
        """Policy protocol: check the task is compatible (same grid and moment scaling)."""
        if task.n_steps != self.scaling.n_steps:
            raise ValueError(
                f"controller was trained for {self.scaling.n_steps} steps, task {task.name!r} has {task.n_steps}"
            )
        if task.u_max != self.task.u_max or task.v_max != self.task.v_max:
            raise ValueError(
                f"controller was trained with bounds u_max={self.task.u_max}, v_max={self.task.v_max}; "
                f"task {task.name!r} has u_max={task.u_max}, v_max={task.v_max}"
            )
        # Its observation is the moment error to ITS target at ITS order: on another target or
        # grid the policy would act on a meaningless input.
        if (
            task.order != self.task.order
            or not np.isclose(task.tau, self.task.tau)
            or not np.allclose(task.target_moments(), self.task.target_moments())
        ):
            raise ValueError(
                f"controller was trained on task {self.task.name!r} (order {self.task.order}, tau {self.task.tau}); "
                f"task {task.name!r} (order {task.order}, tau {task.tau}) has another target, order or grid"
            )
        # A fresh observation state per episode: it is (re)started on the first observation in act().
        self._last_input = None
        if not self.deterministic:
            # Stochastic actions come from torch's generator: seed it from the episode's
            # generator so that the same seeds give the same rollouts.
            th.manual_seed(int(rng.integers(2**62)))
        self._held = None

    def act(self, step: int, t: float, tracked_positions: np.ndarray) -> tuple[float, float]:
        """Policy protocol: broadcast ``(u, v)`` from the tracked robots' positions (n_tracked, 2).

        With ``action_repeat = k`` the policy decides at steps ``0, k, 2k, ...`` (from the
        positions it sees then) and holds that action (a residual's base signal still varies
        per step), exactly as in training. A law-observing policy filters every step.
        """
        step = int(step)
        pos = np.asarray(tracked_positions, dtype=float)[None]
        f = self._features
        if step == 0 or self._last_input is None:
            f.reset(pos)
        else:
            # The loop applies the input this method returned (already within the bounds).
            f.filter(np.array([self._last_input[0]]), np.array([self._last_input[1]]), pos)
        decision = step - step % self.action_repeat
        if step == decision or self._held is None or self._held[0] != decision:
            # (A step inside a block whose decision this controller did not make -- no reset, skipped
            # steps -- decides from what it sees now.)
            self._held = (decision, self.normalized_actions(f.observe(pos, step)[0]))
        u, v = (float(x) for x in self._physical(self._held[1], step))
        # The loop broadcasts the input returned (within the bounds): the design state and heading follow it.
        f.advance(np.array([u]), np.array([v]))
        self._last_input = (u, v)
        return u, v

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
        task = self.task if task is None else task
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        robots = task.swarm.sample(self.n_tracked, rng)
        res = run_closed_loop(task, robots, self, rng, n_tracked=self.n_tracked)
        c = res.controls
        return ControlSignal(
            c.times,
            c.u,
            c.v,
            {"controller": "momentctl.rl.PPOController", "task": task.name, "n_tracked": self.n_tracked},
        )

    # ------------------------------------------------------------------ files
    def _meta(self) -> dict[str, Any]:
        t = self.task
        gate = self._policy_gate()
        signal = lambda c: None if c is None else {"times": c.times.tolist(), "u": c.u.tolist(), "v": c.v.tolist()}  # noqa: E731
        return {
            "format": _FORMAT,
            # The lowest version that holds the policy's fields (older momentctl reads a plain policy).
            "format_version": (
                _VERSION
                if gate is not None and gate.mean_check is not None
                else _VERSION_GATE
                if gate is not None
                else _VERSION_OPTIONS
                if self.heading is not None or self.law_evidence or self.observe_state is not None
                else _VERSION_PLAIN
            ),
            # (descriptive: the SB3 model carries the gate itself; load checks the two agree)
            "policy_gate": None if gate is None else gate.to_dict(),
            "task": task_record(t),
            "scaling": self.scaling.to_dict(),
            "n_tracked": self.n_tracked,
            "deterministic": self.deterministic,
            "history": _jsonable(self.history),
            "base_controls": signal(self.base_controls),
            "residual": self.residual,
            "obs_normalization": None
            if self.obs_normalizer is None
            else ObsNormalizer.frozen(self.obs_normalizer).to_dict(),
            "action_repeat": self.action_repeat,
            "alt_controls": signal(self.alt_controls),
            "law_filter": None
            if not self.observe_law
            else {
                "class": "momentctl.identification.OnlineBetaFilter",
                "prior": "task.swarm.beta",
                "n_features": self.scaling.law,
                "evidence": self.law_evidence,
            },
            **({} if self.heading is None else {"heading_feature": self.heading.to_dict()}),
            **({} if self.observe_state is None else {"observe_state": self.observe_state.to_dict()}),
        }

    def _policy_gate(self):
        """The :class:`~momentctl.rl.gated_policy.GatePrior` inside the policy, or None."""
        return getattr(self.model.policy, "gate", None)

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
    def load(cls, path: str | os.PathLike, task: Task | None = None, *, env=None, **load_kwargs) -> PPOController:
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
        meta, model_bytes = _read_archive(path)

        def optional(key: str, build, what: str):
            """An optional field of the archive: None where absent, else ``build(value)`` or a FormatError."""
            raw = meta.get(key)
            try:
                return None if raw is None else build(raw)
            except (TypeError, ValueError, KeyError) as exc:
                raise FormatError(f"{path}: field {key} is not a valid {what} ({exc})") from exc

        tm = meta["task"]
        if task is None:
            task = from_record(tm, path)
        try:
            model = ppo_class().load(io.BytesIO(model_bytes), env=env, device="cpu", **load_kwargs)
        except (ValueError, KeyError, TypeError, RuntimeError, EOFError, AssertionError, zipfile.BadZipFile) as exc:
            # (SB3 reports a zip without its "data" member by an assert.)
            raise FormatError(
                f"{path}: member sb3_model.zip is not a loadable SB3 model ({type(exc).__name__}: {_short(exc)})"
            ) from exc
        _check_finite_parameters(model, path)
        gate = getattr(model.policy, "gate", None)
        stored = optional("policy_gate", lambda d: GatePrior.from_dict(d).to_dict(), "law gate")
        if (None if gate is None else gate.to_dict()) != stored:
            raise FormatError(
                f"{path}: field policy_gate {meta.get('policy_gate')!r:.120} does not match the gate of the "
                f"stored policy ({None if gate is None else gate.to_dict()!r:.120})"
            )

        def signal(b):
            return ControlSignal(np.array(b["times"]), np.array(b["u"]), np.array(b["v"]))

        base = optional("base_controls", signal, "control signal")
        alt = optional("alt_controls", signal, "control signal")
        normalizer = optional("obs_normalization", ObsNormalizer.from_dict, "set of observation statistics")
        heading = optional("heading_feature", HeadingFeature.from_dict, "nominal-heading feature")
        observe_state = optional("observe_state", StateSpec.from_dict, "state spec")
        scaling = optional("scaling", ObservationScaling.from_dict, "observation scaling")
        return cls(
            model,
            task,
            scaling,
            int(meta["n_tracked"]),
            deterministic=bool(meta.get("deterministic", True)),
            history=meta.get("history") or {},
            base_controls=base,
            obs_normalizer=normalizer,
            residual=meta.get("residual", "add"),
            action_repeat=meta.get("action_repeat", 1),
            alt_controls=alt,
            heading=heading,
            law_evidence=bool((meta.get("law_filter") or {}).get("evidence", False)),
            observe_state=observe_state,
        )


# ------------------------------------------------------------------ archive validation
def _short(exc: BaseException, n: int = 200) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= n else text[: n - 3] + "..."


#: Kinds of the archive's scalar fields: what a reader is told it must be, and the check.
_KINDS = {
    "int": ("an integer >= 1", lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1),
    "pos": (
        "a positive finite number",
        lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) and v > 0,
    ),
    "str": ("a string", lambda v: isinstance(v, str)),
    "dict": ("an object", lambda v: isinstance(v, dict)),
    "bool": ("true or false", lambda v: isinstance(v, bool)),
}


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
        want, ok = _KINDS[kind]
        if not ok(obj[key]):
            raise FormatError(f"{path}: field {where}{key} must be {want}, got {obj[key]!r:.80}")
        return obj[key]

    tm = field(meta, "task", "", "dict")
    field(tm, "name", "task.", "str")
    field(tm, "order", "task.", "int")
    for k in ("T", "tau", "u_max", "v_max"):
        field(tm, k, "task.", "pos")
    if tm.get("reading", "independent") not in READINGS:
        raise FormatError(f"{path}: field task.reading must be one of {READINGS}, got {tm.get('reading')!r:.80}")
    sc = field(meta, "scaling", "", "dict")
    for key, kind in (("order", "int"), ("n_steps", "int"), ("obs_clip", "pos")):
        field(sc, key, "scaling.", kind)
    law = sc.get("law", 0)
    if isinstance(law, bool) or not isinstance(law, int) or law < 0:
        raise FormatError(f"{path}: field scaling.law must be an integer >= 0, got {law!r:.80}")
    if law and version < 3:
        raise FormatError(f"{path}: field scaling.law needs format_version 3, the file says {version}")
    for k in _REMOVED_FIELDS:
        if meta.get(k) not in (None, False):
            raise FormatError(
                f"{path}: field {k} holds an option that is no longer supported (see docs/experiments.md)"
            )
    if meta.get("residual", "add") not in RESIDUALS:
        raise FormatError(
            f"{path}: field residual must be one of {RESIDUALS} (other residuals are no longer "
            f"supported, see docs/experiments.md), got {meta.get('residual')!r:.80}"
        )
    hd = sc.get("heading", 0)
    if isinstance(hd, bool) or not isinstance(hd, int) or hd not in (0, 3):
        raise FormatError(f"{path}: field scaling.heading must be 0 or 3, got {hd!r:.80}")
    if hd and version < 4:
        raise FormatError(f"{path}: field scaling.heading needs format_version 4, the file says {version}")
    if bool(hd) != isinstance(meta.get("heading_feature"), dict):
        raise FormatError(f"{path}: fields scaling.heading and heading_feature must come together")
    if meta.get("observe_state") not in (None, False) and version < 4:
        raise FormatError(f"{path}: field observe_state needs format_version 4, the file says {version}")
    pg = meta.get("policy_gate")
    if pg is not None and (not isinstance(pg, dict) or version < _VERSION_GATE):
        raise FormatError(
            f"{path}: field policy_gate must be a dict and needs format_version 5, the file says "
            f"{version} with {type(pg).__name__}"
        )
    if isinstance(pg, dict) and pg.get("mean_check") is not None and version < 6:
        raise FormatError(f"{path}: field policy_gate.mean_check needs format_version 6, the file says {version}")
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
        raise FormatError(
            f"{path}: field scaling.scale must be positive (observations are divided by it), "
            f"found {int(np.sum(arrays['scale'] <= 0))} entries <= 0"
        )
    field(meta, "n_tracked", "", "int")
    for key, kind in (("action_repeat", "int"), ("deterministic", "bool")):
        if key in meta:
            field(meta, key, "", kind)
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
    for name, t in model.policy.state_dict().items():
        if t.is_floating_point() and not bool(th.isfinite(t).all()):
            raise FormatError(f"{path}: member sb3_model.zip: policy parameter {name!r} holds NaN or inf")
