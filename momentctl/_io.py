"""Atomic, versioned file output shared by every module that writes results.

Every file momentctl writes carries a ``format`` name and a ``format_version`` so a reader
can refuse a file it does not understand instead of misreading it, and every write goes to
a temporary file in the destination folder first and is renamed into place, so a crash or a
full disk never leaves a half-written file under the final name.
"""

from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, Iterator

__all__ = ["atomic_open", "write_json", "read_json", "FormatError", "run_metadata"]


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _current_umask()


class FormatError(ValueError):
    """A file is not of the expected momentctl format or version."""


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file next to ``path`` and rename it onto ``path`` on success.

    Parameters
    ----------
    path : path-like
        Final destination. Its parent folder is created if missing.
    mode : {"w", "wb"}
        Text or binary mode.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    # mkstemp creates 0600 files; give the result the permissions a plain open() would.
    os.fchmod(fd, 0o666 & ~_UMASK)
    try:
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_json(path: str | os.PathLike, fmt: str, version: int, payload: dict[str, Any]) -> Path:
    """Write ``payload`` as JSON tagged with its format name and version, atomically."""
    doc = {"format": fmt, "format_version": int(version), **payload}
    text = json.dumps(doc, indent=1, allow_nan=False)
    with atomic_open(path, "w") as fh:
        fh.write(text)
    return Path(path)


def read_json(path: str | os.PathLike, fmt: str, max_version: int) -> dict[str, Any]:
    """Read a JSON file written by :func:`write_json`, checking its format and version."""
    with open(path, encoding="utf-8") as fh:
        try:
            doc = json.load(fh)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise FormatError(f"{path}: not a valid JSON file ({exc})") from exc
    if not isinstance(doc, dict) or doc.get("format") != fmt:
        raise FormatError(f"{path}: expected format {fmt!r}, found {doc.get('format') if isinstance(doc, dict) else type(doc).__name__!r}")
    version = doc.get("format_version")
    if not isinstance(version, int) or not 1 <= version <= max_version:
        raise FormatError(f"{path}: format_version {version!r} not supported (1..{max_version})")
    return doc


def run_metadata(seed: int | None = None, argv: list[str] | None = None) -> dict[str, Any]:
    """Provenance stored with every result file: package versions, seed, command line, time."""
    import datetime
    import platform
    import sys
    from importlib import metadata

    versions = {}
    for pkg in ("momentctl", "numpy", "scipy", "casadi", "torch", "stable-baselines3", "gymnasium", "cvxpy", "control", "POT", "mujoco"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    return {
        "versions": versions,
        "python": platform.python_version(),
        "machine": f"{platform.machine()} {os.cpu_count()} cores",
        "seed": seed,
        "command": " ".join(sys.argv if argv is None else argv),
        "time_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


@contextmanager
def quiet_c_stdout() -> Iterator[None]:
    """Silence writes to file descriptor 1 by C libraries (HiGHS prints a banner no option stops).

    Python-level ``sys.stdout`` is flushed first; if descriptor 1 cannot be duplicated (an
    unusual embedding) the block runs unsilenced.
    """
    import sys

    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError, AttributeError):
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        try:
            sys.stdout.flush()
        except (OSError, ValueError):
            pass
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)
