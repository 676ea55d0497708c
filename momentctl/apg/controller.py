"""A trained APG policy as a closed-loop :class:`momentctl.controllers.Policy`, with save/load.

The file is one JSON document (``format = "momentctl.APGController"``, ``format_version``),
written atomically; the weights are stored as float64 lists (JSON round-trips float64
exactly), so a loaded controller acts bit-identically.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .._io import FormatError, read_json, write_json
from .._validation import check_positive_int
from ..controllers import run_closed_loop
from ..controls import ControlSignal
from ..identification import EvidenceFilter, OnlineBetaFilter
from ..latent import ObservationScaling
from ..tasks import Task, from_record, task_record
from .policy import APGNet

__all__ = ["APGController"]

_FORMAT = "momentctl.APGController"
_VERSION = 3
"""2: the network config carries ``n_law``, ``observe_moments`` and ``deviation`` (version-1 files load as
moment observation without law features); 3: ``law_evidence`` (absent: False)."""


def make_law_filter(task: Task, evidence: bool = False):
    """The online beta-law filter an APG policy observes: the task's design law, step and (fixed) initial heading.

    ``evidence=True``: its features are the held evidence of :class:`momentctl.identification.EvidenceFilter`.
    """
    return EvidenceFilter.for_task(task) if evidence else OnlineBetaFilter.for_task(task)


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    return obj


class APGController:
    """Closed-loop policy trained by :func:`momentctl.apg.train_apg`.

    Parameters
    ----------
    net : APGNet
    task : Task
        The training task (target, order, grid and bounds the policy was trained for).
    scaling : ObservationScaling
    n_tracked : int, default 30
    history : dict, optional
    law_evidence : bool, default False
        The law features are held evidence (:class:`momentctl.identification.EvidenceFilter`), as in training.
    """

    name = "apg"

    def __init__(
        self, net, task: Task, scaling, n_tracked: int = 30, history: dict | None = None, law_evidence: bool = False
    ):
        if not isinstance(task, Task):
            raise TypeError(f"task must be a momentctl.tasks.Task, got {type(task).__name__}")
        self.net = net.eval()
        self.task = task
        self.scaling = scaling
        self.n_tracked = check_positive_int(n_tracked, "n_tracked")
        self.history: dict = dict(history or {})
        self.law_evidence = bool(law_evidence)
        self._filter = None
        self._last: tuple[float, float] | None = None

    @property
    def observes_law(self) -> bool:
        """Whether the policy observes the identified-law features (and runs the filter in :meth:`act`)."""
        return self.net.n_law > 0

    # ------------------------------------------------------------------ acting
    def actions(self, tracked_positions: np.ndarray, step: int, law_features: np.ndarray | None = None) -> np.ndarray:
        """Physical ``(u, v)`` for tracked positions ``(..., n, 2)`` at ``step``, shape (..., 2).

        ``law_features`` ``(..., n_law)``: the filter's :meth:`law_features` for a policy that
        observes the law (None: the design law, zeros); ignored by one that does not.
        """
        with torch.no_grad():
            pos = torch.as_tensor(np.asarray(tracked_positions, dtype=float))
            law = None if law_features is None or not self.net.n_law else np.asarray(law_features, dtype=float)
            return self.net(self.net.observe(pos, int(step), law), int(step)).numpy()

    def reset(self, task, rng: np.random.Generator) -> None:
        """Policy protocol: refuse a task with another grid, bounds, order or target; restart the law filter."""
        t = self.task
        if (
            task.n_steps != t.n_steps
            or not np.isclose(task.tau, t.tau)
            or task.u_max != t.u_max
            or task.v_max != t.v_max
            or task.order != t.order
            or not np.allclose(task.target_moments(), t.target_moments())
        ):
            raise ValueError(
                f"controller was trained on task {t.name!r} ({t.n_steps} steps of {t.tau}, order {t.order}, "
                f"bounds {t.u_max}, {t.v_max}); task {task.name!r} has another grid, bounds, order or target"
            )
        # The filter's prior is the design law of the training task (what the features are relative to).
        self._filter = make_law_filter(self.task, self.law_evidence) if self.observes_law else None
        self._last = None

    def act(self, step: int, t: float, tracked_positions: np.ndarray) -> tuple[float, float]:
        """Policy protocol: broadcast ``(u, v)`` from the tracked robots' positions (n_tracked, 2).

        A law-observing policy first feeds its online filter the positions and the input it
        applied last (at step 0, or without a previous action, it restarts the filter).
        """
        law = None
        if self.observes_law:
            pos = np.asarray(tracked_positions, dtype=float)[None]
            if self._filter is None:
                self._filter = make_law_filter(self.task, self.law_evidence)
            if int(step) == 0 or self._last is None:
                self._filter.reset(pos)
            else:
                self._filter.update(np.array([self._last[0]]), np.array([self._last[1]]), pos)
            law = self._filter.law_features()[0]
        u, v = self.actions(tracked_positions, step, law)
        u = float(np.clip(u, -self.task.u_max, self.task.u_max))
        v = float(np.clip(v, -self.task.v_max, self.task.v_max))
        self._last = (u, v)
        return u, v

    def to_control_signal(self, rng: np.random.Generator, task: Task | None = None) -> ControlSignal:
        """The open-loop signal the policy produces on one freshly drawn tracked set."""
        task = self.task if task is None else task
        robots = task.swarm.sample(self.n_tracked, rng)
        c = run_closed_loop(task, robots, self, rng, n_tracked=self.n_tracked).controls
        return ControlSignal(c.times, c.u, c.v, {"controller": "momentctl.apg.APGController", "task": task.name})

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike) -> Path:
        """Write the controller as a versioned JSON file, atomically. Returns the path."""
        t = self.task
        payload: dict[str, Any] = {
            "task": task_record(t),
            "scaling": self.scaling.to_dict(),
            "n_tracked": self.n_tracked,
            "net": self.net.config(),
            "state_dict": {k: v.detach().cpu().numpy().tolist() for k, v in self.net.state_dict().items()},
            "history": _jsonable(self.history),
            "law_evidence": self.law_evidence,
        }
        return write_json(path, _FORMAT, _VERSION, payload)

    @classmethod
    def load(cls, path: str | os.PathLike, task: Task | None = None) -> APGController:
        """Read a controller written by :meth:`save` (``task``: default the registered task of the stored name)."""
        doc = read_json(path, _FORMAT, _VERSION)
        tm = doc["task"]
        if task is None:
            task = from_record(tm, path)
        scaling = ObservationScaling.from_dict(doc["scaling"])
        cfg = doc["net"]
        K = scaling.n_moments
        sd = {k: torch.tensor(v, dtype=torch.float64) for k, v in doc["state_dict"].items()}
        if "base_logits" not in sd:
            raise FormatError(f"{path}: state_dict lacks base_logits")
        n_law, observe_moments = int(cfg.get("n_law", 0)), bool(cfg.get("observe_moments", True))
        k_ref = K if observe_moments else 0
        ref = sd.get("ref_features")
        # Version 1 had no "deviation" flag: deviation mode was a non-empty reference.
        deviation = bool(cfg["deviation"]) if "deviation" in cfg else ref is not None and ref.numel() > 0
        ref = (
            ref.reshape(int(cfg["n_steps"]) if deviation else 0, k_ref)
            if ref is not None
            else torch.zeros(0, k_ref, dtype=torch.float64)
        )
        sd["ref_features"] = ref
        if n_law:
            n_feat = make_law_filter(task).n_features
            if n_feat != n_law:
                raise FormatError(
                    f"{path}: the policy observes {n_law} law features, this momentctl's OnlineBetaFilter gives {n_feat}"
                )
        net = APGNet(
            scaling.center,
            scaling.scale,
            cfg["obs_clip"],
            cfg["order"],
            cfg["n_steps"],
            cfg["u_max"],
            cfg["v_max"],
            tuple(cfg["hidden"]),
            sd["base_logits"].numpy(),
            ref.numpy() if deviation else None,
            n_law=n_law,
            observe_moments=observe_moments,
            anchor_features=sd["anchor_features"].numpy() if "anchor_features" in sd else None,
            anchor_logits=sd["anchor_logits"].numpy().reshape(-1, int(cfg["n_steps"]), 2)
            if "anchor_logits" in sd
            else None,
            anchor_scale=sd["anchor_scale"].numpy() if "anchor_scale" in sd else (1.0, 1.0),
            design_log_odds=float(cfg.get("design_log_odds", 0.0)),
        )
        for k in ("anchor_features", "anchor_logits"):
            sd[k] = getattr(net, k)  # the same values, in the shape an empty list lost
        try:
            net.load_state_dict(sd)
        except RuntimeError as exc:
            raise FormatError(f"{path}: weights do not fit the stored network config ({exc})") from exc
        return cls(
            net,
            task,
            scaling,
            int(doc["n_tracked"]),
            history=doc.get("history") or {},
            law_evidence=bool(doc.get("law_evidence", False)),
        )
