"""One compact file for all the control signals of a comparison.

A comparison realizes one :class:`~momentctl.controls.ControlSignal` per (controller,
scenario, seed): 180 of them per task at paper scale. They are kept in ONE compressed NumPy
archive (``controls.npz``, read with plain ``numpy.load`` too) instead of one JSON file each:

* ``index`` -- a 0-d string array holding JSON ``{"format": "momentctl.ControlsArchive",
  "format_version": 1, "signals": [{"controller", "scenario", "seed", "grid", "start",
  "stop", "metadata"}, ...], "metadata": {...}}``;
* ``grids`` -- all distinct time grids, concatenated (float64); ``grid_offsets`` -- their
  start offsets (int64, one more entry than grids);
* ``u``, ``v`` -- all signals' inputs concatenated (float64); signal ``i`` is
  ``u[start:stop]`` on grid ``grid`` (signals of one comparison share the task's grid, so it is
  stored once).

Values are stored as float64 bit for bit: :func:`load_controls` returns signals equal to the
saved ones exactly. Single-controller exports stay ControlSignal JSON
(:meth:`ControlSignal.save`).
"""

from __future__ import annotations

import io
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._io import FormatError, atomic_open
from ..controls import ControlSignal, _jsonable

__all__ = ["save_controls", "load_controls", "JobCache", "Rollout", "FORMAT", "FORMAT_VERSION"]

FORMAT = "momentctl.ControlsArchive"
FORMAT_VERSION = 1

Key = tuple[str, str, int]


def _as_signal(obj) -> ControlSignal:
    sig = getattr(obj, "controls", obj)  # a Rollout or a ControlSignal
    if not isinstance(sig, ControlSignal):
        raise TypeError(
            f"controls must map (controller, scenario, seed) to ControlSignal or Rollout, got {type(obj).__name__}"
        )
    return sig


def save_controls(path: str | os.PathLike, controls: Mapping[Key, object], metadata: dict | None = None) -> Path:
    """Write signals keyed by ``(controller, scenario, seed)`` into one archive, atomically.

    Parameters
    ----------
    path : path-like
        Destination (conventionally ``controls.npz``).
    controls : mapping
        ``(controller, scenario, seed) -> ControlSignal`` (or a :class:`~momentctl.compare.Rollout`,
        e.g. ``ComparisonResult.rollouts``). Written in the mapping's order.
    metadata : dict, optional
        Free-form provenance stored in the index (task name, ...).

    Returns
    -------
    Path
    """
    grids: list[np.ndarray] = []
    us, vs, entries = [], [], []
    pos = 0
    for key, obj in controls.items():
        if not (isinstance(key, tuple) and len(key) == 3):
            raise TypeError(f"controls keys must be (controller, scenario, seed) tuples, got {key!r}")
        ctrl, scen, seed = key
        sig = _as_signal(obj)
        g = next((i for i, t in enumerate(grids) if t.shape == sig.times.shape and np.array_equal(t, sig.times)), None)
        if g is None:
            grids.append(sig.times)
            g = len(grids) - 1
        us.append(sig.u)
        vs.append(sig.v)
        entries.append(
            {
                "controller": str(ctrl),
                "scenario": str(scen),
                "seed": int(seed),
                "grid": g,
                "start": pos,
                "stop": pos + sig.n_steps,
                "metadata": _jsonable(sig.metadata),
            }
        )
        pos += sig.n_steps
    index = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "signals": entries,
        "metadata": _jsonable(metadata or {}),
    }
    offsets = np.cumsum([0] + [t.size for t in grids]).astype(np.int64)
    cat = lambda a: np.concatenate(a).astype(np.float64) if a else np.zeros(0)
    buf = io.BytesIO()
    np.savez_compressed(
        buf,
        index=np.array(json.dumps(index, allow_nan=False)),
        grids=cat(grids),
        grid_offsets=offsets,
        u=cat(us),
        v=cat(vs),
    )
    with atomic_open(path, "wb") as fh:
        fh.write(buf.getvalue())
    return Path(path)


def _check_index(path, index) -> None:
    if not isinstance(index, dict) or index.get("format") != FORMAT:
        raise FormatError(
            f"{path}: expected format {FORMAT!r}, found {index.get('format') if isinstance(index, dict) else None!r}"
        )
    ver = index.get("format_version")
    if not isinstance(ver, int) or not 1 <= ver <= FORMAT_VERSION:
        raise FormatError(f"{path}: format_version {ver!r} not supported (1..{FORMAT_VERSION})")


def load_controls(path: str | os.PathLike) -> dict[Key, ControlSignal]:
    """Read an archive written by :func:`save_controls`.

    Returns
    -------
    dict
        ``(controller, scenario, seed) -> ControlSignal``, in the order they were saved.
        Replay one with :func:`momentctl.simulate.simulate`.
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            index = json.loads(str(z["index"][()]))
            _check_index(path, index)
            grids, offsets, u, v = z["grids"], z["grid_offsets"], z["u"], z["v"]
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as exc:
        if isinstance(exc, (FileNotFoundError, FormatError)):
            raise
        raise FormatError(f"{path}: not a {FORMAT} file ({type(exc).__name__}: {exc})") from exc
    out: dict[Key, ControlSignal] = {}
    try:
        for e in index["signals"]:
            g = int(e["grid"])
            times = grids[offsets[g] : offsets[g + 1]]
            a, b = int(e["start"]), int(e["stop"])
            out[(e["controller"], e["scenario"], int(e["seed"]))] = ControlSignal(
                times.copy(), u[a:b].copy(), v[a:b].copy(), e.get("metadata") or {}
            )
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise FormatError(f"{path}: corrupted {FORMAT} index ({type(exc).__name__}: {exc})") from exc
    return out


# ---------------------------------------------------------------------------- resumable sweeps
_JOB_FORMAT = "momentctl.ComparisonJob"
_JOB_VERSION = 1


@dataclass
class Rollout:
    """Everything kept from one (controller, scenario, seed) evaluation, for figures and files.

    Attributes
    ----------
    controller, scenario : str
    seed : int
    controls : ControlSignal
        The inputs actually commanded (after saturation); replaying them open loop on the same
        robots reproduces the run (without actuation noise).
    rkhs_curve : ndarray, shape (N + 1,)
        RKHS error at the task's order over time, over all robots.
    positions : ndarray, shape (N + 1, keep_robots, 2), float32
        Trajectory of the first ``keep_robots`` robots (for scatter and W2-over-time figures).
    info : dict
        The controller's ``Prepared.info``.
    """

    controller: str
    scenario: str
    seed: int
    controls: ControlSignal
    rkhs_curve: np.ndarray
    positions: np.ndarray
    info: dict


class JobCache:
    """Finished (controller, seed) jobs of a comparison, one ``<controller>__seed<s>.npz`` each.

    Written atomically as each job finishes, so killing a sweep loses at most the jobs in
    flight. A file is used again only when its fingerprint (a hash of the job's inputs) equals
    the requested one; otherwise the job is rerun and the file replaced.
    """

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)

    def _path(self, key: str) -> Path:
        safe = "".join(ch if ch.isalnum() or ch in "-_.+" else "_" for ch in key)
        return self.folder / f"{safe}.npz"

    def save(self, key: str, fingerprint: str, result: tuple) -> Path:
        """Store ``(controller, seed, rows, rollouts, note)`` (rollouts: :class:`~momentctl.compare.Rollout`)."""
        controller, seed, rows, rollouts, _ = result
        arrays, ros = {}, []
        for i, ro in enumerate(rollouts):
            arrays[f"times{i}"], arrays[f"u{i}"], arrays[f"v{i}"] = ro.controls.times, ro.controls.u, ro.controls.v
            arrays[f"curve{i}"], arrays[f"pos{i}"] = ro.rkhs_curve, ro.positions
            ros.append(
                {
                    "controller": ro.controller,
                    "scenario": ro.scenario,
                    "seed": int(ro.seed),
                    "metadata": _jsonable(ro.controls.metadata),
                    "info": _jsonable(ro.info),
                }
            )
        # NaN (w2_bound without a bound) must survive: Python's json writes and reads it back.
        meta = {
            "format": _JOB_FORMAT,
            "format_version": _JOB_VERSION,
            "fingerprint": fingerprint,
            "controller": controller,
            "seed": int(seed),
            "rows": _jsonable(rows),
            "rollouts": ros,
        }
        buf = io.BytesIO()
        np.savez_compressed(buf, meta=np.array(json.dumps(meta)), **arrays)
        path = self._path(key)
        with atomic_open(path, "wb") as fh:
            fh.write(buf.getvalue())
        return path

    def load(self, key: str, fingerprint: str) -> tuple | None:
        """The stored ``(controller, seed, rows, rollouts, None)``, or None (missing, stale or unreadable)."""
        path = self._path(key)
        if not path.exists():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"][()]))
                if (
                    meta.get("format") != _JOB_FORMAT
                    or meta.get("format_version") != _JOB_VERSION
                    or meta.get("fingerprint") != fingerprint
                ):
                    return None
                ros = [
                    Rollout(
                        r["controller"],
                        r["scenario"],
                        int(r["seed"]),
                        ControlSignal(z[f"times{i}"], z[f"u{i}"], z[f"v{i}"], r["metadata"]),
                        z[f"curve{i}"],
                        z[f"pos{i}"],
                        r["info"],
                    )
                    for i, r in enumerate(meta["rollouts"])
                ]
        except (OSError, ValueError, KeyError, json.JSONDecodeError):
            return None  # a file we cannot trust is a job to redo
        return meta["controller"], int(meta["seed"]), meta["rows"], ros, None

    def clear(self) -> None:
        """Remove every stored job (and the folder if it is then empty)."""
        if self.folder.is_dir():
            for p in self.folder.glob("*.npz"):
                p.unlink()
            try:
                self.folder.rmdir()
            except OSError:
                pass
