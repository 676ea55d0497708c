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

from .._io import FormatError, read_json, write_json
from .._validation import check_positive_int
from ..controls import ControlSignal
from ..tasks import Task, from_record, task_record

__all__ = ["APGController"]

_FORMAT = "momentctl.APGController"
_VERSION = 1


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
    """

    name = "apg"

    def __init__(self, net, task: Task, scaling, n_tracked: int = 30, history: dict | None = None):
        if not isinstance(task, Task):
            raise TypeError(f"task must be a momentctl.tasks.Task, got {type(task).__name__}")
        self.net = net.eval()
        self.task = task
        self.scaling = scaling
        self.n_tracked = check_positive_int(n_tracked, "n_tracked")
        self.history: dict = dict(history or {})

    # ------------------------------------------------------------------ acting
    def actions(self, tracked_positions: np.ndarray, step: int) -> np.ndarray:
        """Physical ``(u, v)`` for tracked positions ``(..., n, 2)`` at ``step``, shape (..., 2)."""
        import torch

        with torch.no_grad():
            pos = torch.as_tensor(np.asarray(tracked_positions, dtype=float))
            return self.net(self.net.observe(pos, int(step)), int(step)).numpy()

    def reset(self, task, rng: np.random.Generator) -> None:
        """Policy protocol: refuse a task with another grid, bounds, order or target."""
        t = self.task
        if (task.n_steps != t.n_steps or not np.isclose(task.tau, t.tau) or task.u_max != t.u_max or task.v_max != t.v_max
                or task.order != t.order or not np.allclose(task.target_moments(), t.target_moments())):
            raise ValueError(f"controller was trained on task {t.name!r} ({t.n_steps} steps of {t.tau}, order {t.order}, "
                             f"bounds {t.u_max}, {t.v_max}); task {task.name!r} has another grid, bounds, order or target")

    def act(self, step: int, t: float, tracked_positions: np.ndarray) -> tuple[float, float]:
        """Policy protocol: broadcast ``(u, v)`` from the tracked robots' positions (n_tracked, 2)."""
        u, v = self.actions(tracked_positions, step)
        return float(u), float(v)

    def to_control_signal(self, rng: np.random.Generator, task: Task | None = None) -> ControlSignal:
        """The open-loop signal the policy produces on one freshly drawn tracked set."""
        from ..controllers import run_closed_loop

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
        }
        return write_json(path, _FORMAT, _VERSION, payload)

    @classmethod
    def load(cls, path: str | os.PathLike, task: Task | None = None) -> "APGController":
        """Read a controller written by :meth:`save` (``task``: default the registered task of the stored name)."""
        import torch

        from ..rl.env import ObservationScaling
        from .policy import APGNet

        doc = read_json(path, _FORMAT, _VERSION)
        tm = doc["task"]
        if task is None:
            task = from_record(tm, path)
        scaling = ObservationScaling.from_dict(doc["scaling"])
        cfg = doc["net"]
        K = scaling.n_moments
        sd = {k: torch.tensor(v, dtype=torch.float64) for k, v in doc["state_dict"].items()}
        if "ref_features" in sd and sd["ref_features"].numel() == 0:
            sd["ref_features"] = sd["ref_features"].reshape(0, K)
        if "base_logits" not in sd:
            raise FormatError(f"{path}: state_dict lacks base_logits")
        net = APGNet(scaling.center, scaling.scale, cfg["obs_clip"], cfg["order"], cfg["n_steps"], cfg["u_max"], cfg["v_max"],
                     tuple(cfg["hidden"]), sd["base_logits"].numpy(),
                     sd["ref_features"].numpy() if "ref_features" in sd and sd["ref_features"].shape[0] else None)
        net.load_state_dict(sd)
        return cls(net, task, scaling, int(doc["n_tracked"]), history=doc.get("history") or {})
