"""The ``momentctl`` command: tasks, solve, train, compare, reproduce, sim3d, export-ros2.

Every subcommand takes ``--out DIR``, ``--seed`` and ``--quick`` where they make sense, writes
its files atomically with provenance metadata, and reports bad arguments as one clear line
(exit status 2) rather than a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

__all__ = ["main", "build_parser"]


class CLIError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


def _set_threads() -> None:
    # On 2 cores, multi-threaded BLAS/torch slowed SLSQP 8x and PPO 8-12x: pin to one thread
    # unless the user asked for something else.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def _task(name: str):
    from . import tasks

    return tasks.get(name)


def _cmd_tasks(args) -> int:
    from . import tasks

    for t in tasks.all_tasks():
        print(f"{t.name}: order {t.order}, T={t.T}, tau={t.tau}, |u|<={t.u_max}, |v|<={t.v_max}")
        print(f"    initial {t.swarm.initial!r}, beta {t.swarm.beta!r}, heading {t.swarm.heading!r}, coupling {t.swarm.coupling}")
        print(f"    target  {t.target!r}")
        print(f"    {t.notes}")
    if args.out is not None:
        path = _tasks_figure(tasks.all_tasks(), args.out / "tasks.png", args.seed)
        print(f"wrote {path}")
    return 0


def _tasks_figure(task_list, path: Path, seed: int) -> Path:
    """Initial (grey) and target (colour) samples of each task, side by side."""
    import numpy as np
    from matplotlib.figure import Figure

    from .compare.figures import save_png

    rng = np.random.default_rng(seed)
    fig = Figure(figsize=(4 * len(task_list), 4.2), layout="constrained")
    for i, t in enumerate(task_list):
        ax = fig.add_subplot(1, len(task_list), i + 1)
        ax.scatter(*t.swarm.initial.sample(400, rng).T, s=3, c="0.6", label="initial")
        ax.scatter(*t.target.sample(400, rng).T, s=3, c="C1", label="target")
        ax.set_title(f"{t.name} (order {t.order})", fontsize=10)
        ax.set_aspect("equal")
    fig.axes[0].legend(loc="best", fontsize=8)
    return save_png(fig, path)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="momentctl", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def common(sp, out_default=None):
        sp.add_argument("--out", type=Path, default=out_default, help="output folder")
        sp.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
        sp.add_argument("--quick", action="store_true", help="reduced sizes: finishes in minutes on 2 cores")

    sp = sub.add_parser("tasks", help="list the registered tasks (with --out: also draw them)")
    sp.add_argument("--out", type=Path, default=None, help="folder for tasks.png (initial vs target patterns)")
    sp.add_argument("--seed", type=int, default=0, help="seed of the drawn samples (default 0)")
    sp.set_defaults(func=_cmd_tasks)

    from . import workflows

    workflows.add_subparsers(sub, common)
    try:
        from .sim3d.cli import add_subparser as _add_sim3d
    except ImportError:  # sim3d extra (mujoco) not installed
        _add_sim3d = None
    if _add_sim3d is not None:
        _add_sim3d(sub)
    from .ros2.cli import add_subparser as _add_ros2  # light: rosbags is imported when the command runs

    _add_ros2(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    _set_threads()
    parser = build_parser()
    args = parser.parse_args(argv)
    from ._io import FormatError

    try:
        return int(args.func(args) or 0)
    except RuntimeError as exc:
        # A solver that did not converge (OCPSolveError carries IPOPT's status) is a result to
        # report in one line, not a crash; other RuntimeErrors are bugs and keep their traceback.
        if type(exc).__name__ != "OCPSolveError":
            raise
        print(f"momentctl {args.command}: solver failed: {exc}", file=sys.stderr)
        return 3
    except (CLIError, ValueError, TypeError, FileNotFoundError, FormatError) as exc:
        print(f"momentctl {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("momentctl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
