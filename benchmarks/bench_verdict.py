"""The verdicts before and after an OCP solve on the paper's tasks, the letter T and two custom tasks.

For every task and reading: :func:`momentctl.compare.verdict.task_verdict` (kind, certified
lower bound and its parts), then :func:`momentctl.ocp.solve_ocp` with the task's defaults and
:func:`momentctl.compare.verdict.solution_verdict` on 10^4 fresh robots (kind, RKHS ratio, W2
against the floor, warnings).

Usage::

    .venv/bin/python benchmarks/bench_verdict.py     # writes benchmarks/results/verdict.md
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

from tqdm.auto import tqdm  # noqa: E402

from momentctl import tasks  # noqa: E402
from momentctl._io import atomic_open  # noqa: E402
from momentctl.compare.verdict import solution_verdict, task_verdict  # noqa: E402
from momentctl.distributions import Fixed, Uniform  # noqa: E402
from momentctl.ocp import solve_ocp  # noqa: E402
from momentctl.patterns import Disk, Mixture, Rectangle, Segment  # noqa: E402
from momentctl.swarm import Swarm  # noqa: E402
from momentctl.tasks import Task, with_reading  # noqa: E402


def _custom() -> list[Task]:
    bar, stem = Rectangle((-1.0, 1.8), (1.0, 2.2)), Rectangle((-0.2, 0.0), (0.2, 1.8))
    letter_t = Task(
        "line-to-T",
        Swarm(Segment((-2.0, -1.0), (2.0, -1.0)), beta=Uniform(0.9, 1.1)),
        Mixture((bar, stem), (0.8 / 1.52, 0.72 / 1.52)),
        order=4,
    )
    far = Task(
        "far-disk", Swarm(Disk((0.0, 0.0), 0.5), beta=Uniform(0.9, 1.1)), Disk((30.0, 0.0), 0.5), order=2, tau=0.1
    )
    shift = Task(
        "disk-shift", Swarm(Disk((0.0, 0.0), 0.5), beta=Fixed(1.0)), Disk((2.0, 0.0), 0.5), order=4, T=4.0, tau=0.1
    )
    return [letter_t, far, shift]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "verdict.md"))
    args = ap.parse_args(argv)
    cases = [tasks.get(n, reading=r) for n in tasks.names() for r in tasks.READINGS]
    # The shifted disk has one beta value: it has no functional reading (beta cannot order the robots).
    cases += [
        with_reading(t, r)
        for t in _custom()
        for r in tasks.READINGS
        if not (t.name == "disk-shift" and r == "functional")
    ]
    rows = []
    for task in tqdm(cases, desc="verdicts"):
        t0 = time.perf_counter()
        pv = task_verdict(task)
        tv = time.perf_counter() - t0
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sol = solve_ocp(task)
        sv = solution_verdict(task, sol.controls, prior=pv)
        parts = ", ".join(f"{k} {v:.3g}" for k, v in pv.bounds.items())
        f = sv.figures
        rows.append(
            f"| {task.name} | {task.reading} | {pv.kind} | {pv.lower:.3g} | {parts} | {tv:.1f} | {sol.status} | "
            f"{sv.kind} | {f['rkhs_ratio']:.3g} | {f['w2']:.3g} | {f['w2_floor']:.3g} | "
            f"{'; '.join(sv.warnings) or '-'} |"
        )
        tqdm.write(rows[-1])
    lines = [
        "# Verdicts before and after an OCP solve",
        "",
        f"Command: `python benchmarks/bench_verdict.py` ({datetime.date.today()}; 2 CPU cores shared with other jobs). "
        "Before: `task_verdict` (bound in length units; `reach`: speed-and-horizon bound, any reading; `gelbrich`, "
        "`transport_lp`: independent reading only; `curve`: functional curve start and area target, a priori length). "
        "After: `solve_ocp(task)` with the task's defaults, then `solution_verdict` on 10^4 fresh robots (seed 0), "
        "W2 on 2000-point samples against the target's floor.",
        "",
        "| task | reading | before | lower bound | bounds | verdict s | IPOPT | after | RKHS ratio | W2 | floor | warnings |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
    ]
    out = Path(args.out)
    with atomic_open(out, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
