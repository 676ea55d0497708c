"""The ``momentctl`` command: tasks, solve, train, compare, reproduce, sim3d, export-ros2.

Every subcommand takes ``--out DIR``, ``--seed`` and ``--quick`` where they make sense, writes
its files atomically with provenance metadata, and reports bad arguments as one clear line
(exit status 2) rather than a traceback.

Errors: ``--out`` is checked before any work; every expected failure (a bad argument, an
unreadable or corrupt input file, an output that cannot be written, not enough memory) is one
line on stderr naming the option or file, exit status 2; a solver that fails is exit status 3;
``--debug`` (anywhere on the command line) shows the traceback instead.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ._validation import CLIError, check_seed

__all__ = ["main", "build_parser"]


def _check_common(args) -> None:
    """Checks every subcommand shares, made before its handler runs (and does any work)."""
    out = getattr(args, "out", None)
    if out is not None:
        if str(out).strip() == "":
            raise CLIError("--out must be a folder path, got an empty string")
        args.out = Path(out)
    check_seed(getattr(args, "seed", None))
    for s in getattr(args, "seeds", None) or ():
        check_seed(s, "--seeds")


def _set_threads() -> None:
    # On 2 cores, multi-threaded BLAS/torch slowed SLSQP 8x and PPO 8-12x: pin to one thread
    # unless the user asked for something else.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def _describe(t) -> list[str]:
    """A task in four lines: sizes, swarm, target, notes."""
    return [
        f"{t.name}: order {t.order}, T={t.T}, tau={t.tau}, |u|<={t.u_max}, |v|<={t.v_max}",
        f"    initial {t.swarm.initial!r}, beta {t.swarm.beta!r}, heading {t.swarm.heading!r}, coupling {t.swarm.coupling}",
        f"    target  {t.target!r}",
        f"    {t.notes}",
    ]


def _cmd_tasks(args) -> int:
    from . import tasks
    from ._io import check_out_dir

    if getattr(args, "tasks_command", None) == "show":
        return _cmd_tasks_show(args)
    if getattr(args, "tasks_command", None) == "new":
        return _cmd_tasks_new(args)
    if args.out is not None:
        # Only tasks.png is written: the folder may hold other files, so it is not swapped.
        check_out_dir(args.out, replace=False)
    for t in tasks.all_tasks():
        print("\n".join(_describe(t)))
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


def _cmd_tasks_show(args) -> int:
    """One task (a name or a file): its description, the verdict, and a figure of initial and target on one axis range."""
    from . import tasks
    from ._io import check_out_dir
    from .workflows import verdict_lines

    task = tasks.resolve(args.task, reading=args.reading)  # a bad file fails here: nothing is written
    out = check_out_dir(args.out or "runs/tasks", replace=False)
    verdict = verdict_lines(task)
    print("\n".join(_describe(task)))
    for line in verdict:
        print(line)
    path = _task_figure(task, out / f"{task.name}.png", args.seed, verdict)
    print(f"wrote {path}")
    return 0


def _cmd_tasks_new(args) -> int:
    """Write a commented task file that loads as it is (checked by loading it before it is written)."""
    from . import taskfile

    path = Path(args.out)
    if path.suffix != ".toml":
        raise CLIError(f"--out must name a .toml file, got {str(path)!r}")
    if path.exists() and not args.force:
        raise CLIError(f"--out {str(path)!r} exists; pass --force to replace it")
    if path.parent.exists() and not path.parent.is_dir():
        raise CLIError(f"--out {str(path)!r}: {str(path.parent)!r} is not a folder")
    text = taskfile.template(args.name)
    fields = taskfile.parse(text, path.parent, str(path))  # the template must load (a name that breaks it fails here)
    taskfile.write(path, text)
    print(f"wrote {path} (task {fields['name']!r}); edit it, then: momentctl tasks show {path}; momentctl solve {path}")
    return 0


def _task_figure(task, path: Path, seed: int, verdict: list[str] = ()) -> Path:
    """Initial (grey) and target (colour) samples of one task on ONE axis with equal aspect, the verdict below.

    One axis range for both patterns: how far the target lies from the start (and how big it is)
    is read off directly.
    """
    import numpy as np
    from matplotlib.figure import Figure

    from .compare.figures import save_png

    rng = np.random.default_rng(seed)
    init, targ = task.swarm.initial.sample(2000, rng), task.target.sample(4000, rng)
    fig = Figure(figsize=(6, 6.4 + 0.18 * len(verdict)), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    ax.scatter(*init.T, s=2, c="0.55", label="initial")
    ax.scatter(*targ.T, s=2, c="C1", label="target")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{task.name} ({task.reading} reading, order {task.order}, T = {task.T:g})", fontsize=10)
    ax.legend(loc="best", fontsize=8, markerscale=4)
    if verdict:
        fig.text(0.02, 0.0, "\n".join(verdict), fontsize=7, va="bottom", ha="left", family="monospace", wrap=True)
        fig.get_layout_engine().set(rect=(0, 0.04 + 0.022 * len(verdict), 1, 0.96 - 0.022 * len(verdict)))
    return save_png(fig, path)


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (no usage block), exit status 2 as before."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The ``momentctl`` argument parser with every subcommand (``momentctl COMMAND --help``)."""
    p = _Parser(prog="momentctl", description=__doc__.splitlines()[0])
    # Read by main() wherever it appears; declared here for --help.
    p.add_argument("--debug", action="store_true", help="show the traceback of an error (anywhere on the command line)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def common(sp, out_default=None):
        # str, not Path: Path("") is "." and an empty --out must be refused, not written to the cwd.
        sp.add_argument(
            "--out", type=str, default=out_default, help="output folder (replaced as a whole by the new run)"
        )
        sp.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
        sp.add_argument("--quick", action="store_true", help="reduced sizes: finishes in minutes on 2 cores")

    sp = sub.add_parser("tasks", help="list the registered tasks (with --out: also draw them); tasks show / tasks new")
    sp.add_argument("--out", type=str, default=None, help="folder for tasks.png (initial vs target patterns)")
    sp.add_argument("--seed", type=int, default=0, help="seed of the drawn samples (default 0)")
    sp.set_defaults(func=_cmd_tasks)
    tsub = sp.add_subparsers(dest="tasks_command", required=False, metavar="{show,new}")
    tp = tsub.add_parser("show", help="describe one task (a name or a task file), its verdict, and draw it")
    tp.add_argument("task", help="a registered task name or a task file (.toml)")
    tp.add_argument(
        "--reading",
        choices=("independent", "functional"),
        default=None,
        help="reading of the beta/position coupling (default: the file's, or independent)",
    )
    tp.add_argument("--out", type=str, default=None, help="folder for <name>.png (default runs/tasks)")
    tp.add_argument("--seed", type=int, default=0, help="seed of the drawn samples (default 0)")
    tp = tsub.add_parser("new", help="write a commented task file to start from (it loads as it is)")
    tp.add_argument("name", help="the task's name")
    tp.add_argument("--out", type=str, required=True, help="the .toml file to write")
    tp.add_argument("--force", action="store_true", help="replace an existing file")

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


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.filename is not None:
        what = exc.strerror or str(exc)
        return f"cannot use {str(exc.filename)!r}: {what}" + (f" (errno {exc.errno})" if exc.errno else "")
    if isinstance(exc, MemoryError):
        return f"out of memory ({exc or 'MemoryError'}); use smaller sizes (--n-eval, --robots, --timesteps)"
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text


def main(argv: list[str] | None = None) -> int:
    """Run the ``momentctl`` command on ``argv`` (default ``sys.argv[1:]``) and return its exit status
    (0 success, 2 a bad argument or input, 3 a solver failure, 130 interrupted)."""
    _set_threads()
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    parser = build_parser()
    args = parser.parse_args(argv)
    from ._io import FormatError

    try:
        _check_common(args)
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("momentctl: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if debug:
            raise
        if type(exc).__name__ == "OCPSolveError":
            # A solver that did not converge (OCPSolveError carries IPOPT's status) is a result
            # to report in one line, not a crash.
            print(f"momentctl {args.command}: solver failed: {_one_line(exc)}", file=sys.stderr)
            return 3
        if isinstance(exc, (CLIError, ValueError, TypeError, OSError, MemoryError, FormatError)):
            print(f"momentctl {args.command}: error: {_one_line(exc)}", file=sys.stderr)
            return 2
        raise  # anything else is a bug: keep its traceback


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
