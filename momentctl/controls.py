"""Broadcast control signals: the one type every controller in momentctl produces.

A :class:`ControlSignal` is piecewise constant on a time grid: on ``[times[l], times[l+1])``
every robot receives the angular input ``u[l]`` and the linear input ``v[l]`` (eq. (1) of the
paper: ``theta' = beta u``, ``(x', y') = beta v (cos theta, sin theta)``). It is what an OCP
returns, what a PPO policy produced in a rollout, and what the 3-D simulator replays.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._io import FormatError, read_json, write_json
from ._validation import check_finite_array, check_positive, check_positive_int

__all__ = ["ControlSignal", "check_grid"]

_FORMAT = "momentctl.ControlSignal"
_VERSION = 1


@dataclass(frozen=True)
class ControlSignal:
    """Piecewise-constant broadcast controls.

    Parameters
    ----------
    times : ndarray, shape (N + 1,)
        Strictly increasing grid, in the task's time unit (paper: T = 10, tau = 0.05).
    u : ndarray, shape (N,)
        Angular input on each interval (rad per time unit at beta = 1).
    v : ndarray, shape (N,)
        Linear input on each interval (length per time unit at beta = 1).
    metadata : dict, optional
        Free-form provenance (controller name, seed, ...); stored in saved files.
    """

    times: np.ndarray
    u: np.ndarray
    v: np.ndarray
    metadata: dict | None = None

    def __post_init__(self) -> None:
        times = check_finite_array(self.times, "times", ndim=1)
        u = check_finite_array(self.u, "u", ndim=1)
        v = check_finite_array(self.v, "v", ndim=1)
        if times.size < 2:
            raise ValueError(f"times must have at least 2 entries, got {times.size}")
        if np.any(np.diff(times) <= 0):
            raise ValueError("times must be strictly increasing")
        n = times.size - 1
        if u.shape != (n,) or v.shape != (n,):
            raise ValueError(
                f"u and v must have shape ({n},) to match times of shape ({n + 1},); got {u.shape} and {v.shape}"
            )
        for name, arr in (("times", times), ("u", u), ("v", v)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "metadata", dict(self.metadata or {}))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def constant(cls, u: float, v: float, T: float = 10.0, tau: float = 0.05) -> ControlSignal:
        """The same (u, v) on a uniform grid of step ``tau`` up to ``T``."""
        times = uniform_grid(T, tau)
        n = times.size - 1
        return cls(times, np.full(n, float(u)), np.full(n, float(v)))

    @classmethod
    def zeros(cls, T: float = 10.0, tau: float = 0.05) -> ControlSignal:
        """No motion at all: the swarm keeps its initial pattern."""
        return cls.constant(0.0, 0.0, T, tau)

    # ------------------------------------------------------------------ properties
    @property
    def n_steps(self) -> int:
        return self.u.size

    @property
    def dt(self) -> np.ndarray:
        """Interval lengths, shape (N,)."""
        return np.diff(self.times)

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0])

    @property
    def values(self) -> np.ndarray:
        """Stacked inputs ``[u, v]``, shape (N, 2)."""
        return np.stack([self.u, self.v], axis=1)

    def effort(self) -> float:
        """Control effort ``int (u^2 + v^2) dt``."""
        return float(np.sum((self.u**2 + self.v**2) * self.dt))

    def max_abs(self) -> tuple[float, float]:
        """Largest ``|u|`` and ``|v|``."""
        return float(np.max(np.abs(self.u))), float(np.max(np.abs(self.v)))

    def at(self, t: np.ndarray | float) -> np.ndarray:
        """Input values at times ``t`` (right-continuous), shape ``t.shape + (2,)``."""
        t = np.asarray(t, dtype=float)
        idx = np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, self.n_steps - 1)
        return self.values[idx]

    def resample(self, times: np.ndarray) -> ControlSignal:
        """The same signal on another grid, taking the value at each new interval's midpoint.

        Used to warm-start a solver on a finer or coarser grid.
        """
        times = check_finite_array(times, "times", ndim=1)
        mid = 0.5 * (times[:-1] + times[1:])
        vals = self.at(mid)
        return ControlSignal(times, vals[:, 0], vals[:, 1], dict(self.metadata))

    def clipped(self, u_max: float, v_max: float) -> ControlSignal:
        """The signal saturated at ``|u| <= u_max``, ``|v| <= v_max``."""
        u_max = check_positive(u_max, "u_max")
        v_max = check_positive(v_max, "v_max")
        return ControlSignal(
            self.times, np.clip(self.u, -u_max, u_max), np.clip(self.v, -v_max, v_max), dict(self.metadata)
        )

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike) -> Path:
        """Write the signal as versioned JSON (atomically). Returns the path."""
        return write_json(
            path,
            _FORMAT,
            _VERSION,
            {
                "description": "piecewise-constant broadcast controls: on [times[l], times[l+1]) apply u[l] "
                "(angular) and v[l] (linear); robot with factor beta: theta'=beta*u, x'=beta*v*cos(theta), y'=beta*v*sin(theta)",
                "times": self.times.tolist(),
                "u": self.u.tolist(),
                "v": self.v.tolist(),
                "metadata": _jsonable(self.metadata),
            },
        )

    @classmethod
    def load(cls, path: str | os.PathLike) -> ControlSignal:
        """Read a signal written by :meth:`save`."""
        doc = read_json(path, _FORMAT, _VERSION)
        try:
            return cls(np.array(doc["times"]), np.array(doc["u"]), np.array(doc["v"]), doc.get("metadata") or {})
        except (KeyError, TypeError, ValueError) as exc:
            # A file that passed the format check but cannot be a signal is corrupted, not bad input.
            raise FormatError(f"{path}: not a valid {_FORMAT} file ({type(exc).__name__}: {exc})") from exc


def check_grid(signal: ControlSignal, task, name: str = "signal") -> ControlSignal:
    """Refuse a signal on another time grid than ``task``'s, or recorded for another task (the one check every consumer makes).

    A signal on another grid would be scored at the wrong times or stretched silently; the
    message names ``name`` and says how to convert it. A signal whose metadata records its task
    (``metadata["task"]`` with a ``"digest"``, as ``momentctl solve`` writes: see
    :attr:`momentctl.tasks.Task.digest`) is refused for a task of another digest. Returns ``signal``.
    """
    if not isinstance(signal, ControlSignal):
        raise TypeError(f"{name} must be a ControlSignal, got {type(signal).__name__}")
    rec = signal.metadata.get("task") if isinstance(signal.metadata, dict) else None
    digest = getattr(task, "digest", None)
    if isinstance(rec, dict) and rec.get("digest") is not None and digest is not None and rec["digest"] != digest:
        raise ValueError(
            f"{name}: its controls were made for task {rec.get('name')!r} (digest {rec['digest']}), not for task "
            f"{task.name!r} (digest {digest}); solve this task, or pass the task file it was solved for"
        )
    times = np.asarray(task.times, dtype=float)
    if signal.n_steps != times.size - 1 or not np.allclose(signal.times, times):
        raise ValueError(
            f"{name}: its signal's grid ({signal.n_steps} steps over [{signal.times[0]:g}, {signal.times[-1]:g}]) "
            f"differs from task {task.name!r}'s ({task.n_steps} steps of {task.tau:g} up to {task.T:g}); "
            "resample it with signal.resample(task.times)"
        )
    return signal


def uniform_grid(T: float, tau: float) -> np.ndarray:
    """Grid ``0, tau, ..., T``; ``T / tau`` must be (close to) an integer."""
    T = check_positive(T, "T")
    tau = check_positive(tau, "tau")
    n = int(round(T / tau))
    if n < 1 or abs(n * tau - T) > 1e-9 * max(1.0, T):
        raise ValueError(f"T / tau must be a positive integer, got T={T}, tau={tau}")
    check_positive_int(n, "T / tau")
    return np.linspace(0.0, T, n + 1)


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    return str(obj)
