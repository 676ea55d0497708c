"""Atomic, versioned file output shared by every module that writes results.

Every file momentctl writes carries a ``format`` name and a ``format_version`` so a reader
can refuse a file it does not understand instead of misreading it, and every write goes to
a temporary file in the destination folder first and is renamed into place, so a crash or a
full disk never leaves a half-written file under the final name.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

__all__ = [
    "atomic_open",
    "write_json",
    "read_json",
    "FormatError",
    "OutputError",
    "run_metadata",
    "check_out_dir",
    "staged_run_dir",
    "clean_temp_files",
]


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _current_umask()


class FormatError(ValueError):
    """A file is not of the expected momentctl format or version."""


class OutputError(ValueError):
    """An output location cannot be used (a file, under a file, not writable, not a run folder)."""


# Test hook: with MOMENTCTL_KILL_AT=k the process SIGKILLs itself at the k-th write point (each
# atomic rename, and the two steps of a run-folder swap), so a test can interrupt a run at an
# exact point of its write phase; MOMENTCTL_KILL_AT=count prints the number of points reached.
_KILL_POINTS = 0


def _kill_point() -> None:
    global _KILL_POINTS
    at = os.environ.get("MOMENTCTL_KILL_AT")
    if not at:
        return
    _KILL_POINTS += 1
    if at == "count":
        print(f"MOMENTCTL_KILL_POINT {_KILL_POINTS}", flush=True)
    elif at.isdigit() and int(at) == _KILL_POINTS:
        os.kill(os.getpid(), signal.SIGKILL)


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
        _kill_point()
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
        raise FormatError(
            f"{path}: expected format {fmt!r}, found {doc.get('format') if isinstance(doc, dict) else type(doc).__name__!r}"
        )
    version = doc.get("format_version")
    # bool is an int in Python: `true` must not read as version 1.
    if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version <= max_version:
        raise FormatError(f"{path}: format_version {version!r} not supported (1..{max_version})")
    return doc


def run_metadata(seed: int | None = None, argv: list[str] | None = None) -> dict[str, Any]:
    """Provenance stored with every result file: package versions, seed, command line, time."""
    import datetime
    import platform
    import sys
    from importlib import metadata

    versions = {}
    for pkg in (
        "momentctl",
        "numpy",
        "scipy",
        "casadi",
        "torch",
        "stable-baselines3",
        "gymnasium",
        "cvxpy",
        "control",
        "POT",
        "mujoco",
    ):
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


# ------------------------------------------------------------------------------ run folders
RUN_MARKER = ".momentctl-run"
"""Empty file that marks a folder written by :func:`staged_run_dir` (safe to replace as a whole)."""

# Files by which folders written before the marker existed are recognized as momentctl runs.
_RUN_FILES = ("metadata.json", "results.csv", "report.md", "metrics.json", "run.json")


def _probe_writable(folder: Path) -> None:
    """Create and remove a file in ``folder`` (os.access is not enough: root, ACLs, read-only mounts)."""
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".momentctl-probe.", suffix=".tmp")
    os.close(fd)
    os.unlink(tmp)


def _is_run_folder(path: Path) -> bool:
    return any((path / f).is_file() for f in (RUN_MARKER, *_RUN_FILES))


def check_out_dir(path: str | os.PathLike | None, name: str = "--out", *, replace: bool = True) -> Path:
    """Check that ``path`` can take a run's output, BEFORE any work; returns it as a Path.

    Refused, with an :class:`OutputError` naming ``name`` and the path: an empty string, an
    existing file, a path under a file, a folder that cannot be written, and (with ``replace``:
    the folder will be swapped as a whole by :func:`staged_run_dir`) an existing non-empty
    folder that is not a momentctl run folder, so that ``--out ~`` cannot replace a home folder.
    The parent folder is created (the staging folder goes beside ``path``).
    """
    if path is None or str(path).strip() == "":
        raise OutputError(f"{name} must be a folder path, got an empty string")
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{name} {str(path)!r}: is a file, not a folder")
    anc = path.parent if path.exists() else path
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise OutputError(f"{name} {str(path)!r}: {str(anc)!r} is a file, so no folder can be made under it")
    try:
        parent = Path(os.path.abspath(path)).parent
        parent.mkdir(parents=True, exist_ok=True)
        _probe_writable(parent)
        if path.exists():
            _probe_writable(path)
    except OSError as exc:
        raise OutputError(f"{name} {str(path)!r}: cannot write there ({exc.strerror or exc})") from exc
    if replace and path.exists() and any(path.iterdir()) and not _is_run_folder(path):
        raise OutputError(
            f"{name} {str(path)!r}: exists, is not empty and is not a momentctl run folder "
            f"(no {RUN_MARKER} or metadata.json); choose a new or empty folder"
        )
    return path


def clean_temp_files(folder: str | os.PathLike) -> list[Path]:
    """Remove the temporary files :func:`atomic_open` leaves when killed (``.<name>.*.tmp``) under ``folder``."""
    folder = Path(folder)
    removed = []
    if folder.is_dir():
        for p in folder.rglob(".*.tmp"):
            if p.is_file():
                try:
                    p.unlink()
                    removed.append(p)
                except FileNotFoundError:
                    pass
    return removed


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _clean_stale_staging(out: Path) -> None:
    for p in [*out.parent.glob(f".{out.name}.staging-*"), *out.parent.glob(f".{out.name}.old-*")]:
        pid = p.name.rsplit("-", 1)[-1]
        if pid.isdigit() and int(pid) != os.getpid() and _pid_alive(int(pid)):
            continue  # another run into the same folder is writing there right now
        shutil.rmtree(p, ignore_errors=True)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    import ctypes
    import sys

    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    AT_FDCWD, RENAME_EXCHANGE = -100, 2
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if fn(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


@contextmanager
def staged_run_dir(out: str | os.PathLike, name: str = "--out") -> Iterator[Path]:
    """Write a run into a staging folder beside ``out`` and swap it in when the block succeeds.

    ``out`` then always holds exactly one run: the previous one until the swap, the new one
    after it, never a mix (files a previous run wrote and this one does not are gone with
    it). On Linux the swap is one atomic ``renameat2(RENAME_EXCHANGE)``; elsewhere two
    renames (a kill between them leaves the previous run under ``.<out>.old-<pid>``). If the
    block raises, the staging folder is removed and ``out`` is untouched. Staging folders and
    temporary files left by killed runs are removed on entry.

    Yields
    ------
    Path
        The staging folder to write into (instead of ``out``).
    """
    out = check_out_dir(out, name)
    # A symlinked --out: swap the folder it points to (swapping the link would orphan the run).
    out = out.resolve() if out.is_symlink() else Path(os.path.abspath(out))
    _clean_stale_staging(out)
    clean_temp_files(out)
    stage = out.parent / f".{out.name}.staging-{os.getpid()}"
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir()
    (stage / RUN_MARKER).touch()
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    _kill_point()
    if not out.exists():
        os.rename(stage, out)
    elif _exchange(stage, out):
        _kill_point()
        shutil.rmtree(stage, ignore_errors=True)  # now holds the previous run
    else:
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        os.rename(out, old)
        os.rename(stage, out)
        _kill_point()
        shutil.rmtree(old, ignore_errors=True)
