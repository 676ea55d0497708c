"""Paper-scale comparison of every controller on the four paper tasks.

Runs :func:`momentctl.workflows.reproduce_task` per task, its independent (controller, seed)
jobs on one executor (``--executor processes``: local worker processes, each single-threaded;
``--executor ray``: Ray tasks, locally or on a cluster with ``--address``), and writes

* ``comparisons/results/<reading>/<task>/`` -- report.md, results.csv (plain CSV), metadata.json,
  controls.npz (every realized control signal; ``momentctl.compare.load_controls``), figures/,
  for each reading of the beta/position coupling asked for (``--reading``, default both);
* ``comparisons/RESULTS.md`` (beside ``--out``) -- the aggregated table of all tasks (mean ± std over seeds),
  the reachability bound, the machine and the exact command.

Usage (from the repository root)::

    .venv/bin/python comparisons/run.py                 # paper scale: 200k PPO steps, 3 seeds, 10^4 robots
    .venv/bin/python comparisons/run.py --quick         # minutes
    .venv/bin/python comparisons/run.py --jobs 2 --tasks circle-to-circle line-to-cluster
    .venv/bin/python comparisons/run.py --executor ray --address auto   # on an existing Ray cluster
    .venv/bin/python comparisons/run.py --reading functional --scenarios nominal beta-skewed beta-wide
    .venv/bin/python comparisons/run.py --reading independent --controllers apg ppo-robust   # rerun two rows, keep the rest

Resumable: rerunning the same command skips the finished tasks and, within a task, the
finished (controller, seed) jobs (``--fresh`` starts over).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

HERE = Path(__file__).resolve().parent


def _summary_table(names, out: Path, reading: str) -> str:
    import pandas as pd

    from momentctl import tasks

    cols = ["rkhs_ratio", "rkhs_ratio_hi", "w2", "w2_floor", "w2_bound", "effort", "collisions", "compute_time"]
    parts = []
    for n in names:
        csv = out / n / "results.csv"
        if not csv.exists():
            continue
        df = pd.read_csv(csv)
        df = df[df["scenario"] == "nominal"]
        g = df.groupby("controller", sort=False)[cols]
        mean, std = g.mean(), g.std(ddof=1).fillna(0.0)
        t = tasks.get(n, reading=reading)
        parts.append(
            f"### {n}, {reading} reading (order {t.order}; {df['seed'].nunique()} seeds, "
            f"{int(df['n_eval'].iloc[0])} fresh robots)\n"
        )
        parts.append("| controller | " + " | ".join(cols) + " |")
        parts.append("|---|" + "---|" * len(cols))
        for c in mean.index:
            parts.append(f"| {c} | " + " | ".join(f"{mean.loc[c, k]:.3g} ± {std.loc[c, k]:.2g}" for k in cols) + " |")
        full = pd.read_csv(csv)
        if full["scenario"].nunique() > 1:
            piv = full.pivot_table(index="controller", columns="scenario", values="w2", aggfunc="mean", sort=False)
            parts.append(f"\nRobustness (W2, mean over seeds; nominal floor {df['w2_floor'].mean():.3f}):\n")
            parts.append("| controller | " + " | ".join(piv.columns) + " |")
            parts.append("|---|" + "---|" * len(piv.columns))
            for c in piv.index:
                parts.append(f"| {c} | " + " | ".join(f"{piv.loc[c, k]:.3f}" for k in piv.columns) + " |")
        parts.append(f"\nFull report: [results/{reading}/{n}/report.md](results/{reading}/{n}/report.md)\n")
    return "\n".join(parts)


def _provenance(names, metas) -> list[str]:
    """Markdown list: for each command, newest first, the rows (task: controllers) whose latest writer it is.

    From each task's ``metadata.json`` ``row_history`` (oldest first); a run written before that
    field existed counts as one command for all its rows."""
    latest: dict[str, dict[str, list[str]]] = {}
    times: dict[str, list[str]] = {}
    for n, m in zip(names, metas):
        hist = m.get("row_history") or [
            {"command": m.get("command", "?"), "time_utc": m.get("time_utc", "?"), "controllers": ["(all rows)"]}
        ]
        writer = {}
        for e in hist:
            for c in e["controllers"]:
                writer[c] = (e["time_utc"], e["command"])
        for c, (when, cmd) in writer.items():
            latest.setdefault(cmd, {}).setdefault(n, []).append(c)
            times.setdefault(cmd, []).append(when)
    lines = []
    # The same command line run again (a row rerun repeated) is one entry; its rows' times are a range.
    for cmd in sorted(latest, key=lambda c: max(times[c]), reverse=True):
        lo, hi = min(times[cmd]), max(times[cmd])
        where = "; ".join(f"{n}: {', '.join(cs)}" for n, cs in latest[cmd].items())
        lines.append(f"* `{cmd}` ({lo}{'' if lo == hi else ' .. ' + hi}) -- {where}")
    return lines


def _results_md(names, out: Path, quick: bool) -> str:
    """RESULTS.md from every ``<out>/<reading>/<task>/`` present, each reading with the command that wrote it."""
    import json

    from momentctl.tasks import READINGS

    text = [
        "# Controller comparison on the paper's four tasks",
        "",
        "Nominal scenario, mean ± std over seeds. `w2_bound`: certified lower bound on the W2 any broadcast "
        "controller can reach (momentctl.compare.bound; NaN under the functional reading, where its premise fails). "
        "`collisions`: contact onsets among 200 robots. `compute_time`: solve/training seconds (plus, for `mpc`, its "
        "re-plans during the episode).",
        "",
    ]
    for reading in READINGS:
        present = [n for n in names if (out / reading / n / "metadata.json").exists()]
        if not present:
            continue
        metas = [json.loads((out / reading / n / "metadata.json").read_text()) for n in present]
        m0 = metas[0]
        text += [
            f"## {reading.capitalize()} reading",
            "",
            f"{'Quick' if quick else 'Paper scale'}; last finished {max(m.get('time_utc', '') for m in metas)}. "
            "Which command wrote which rows (a row rerun, `--controllers`, replaces only its controllers' rows "
            "on the same swarms):",
            "",
            *_provenance(present, metas),
            "",
            f"Machine: {m0.get('machine')}, Python {m0.get('python')}; versions {m0.get('versions')}.",
            "",
            _summary_table(present, out / reading, reading),
        ]
    return "\n".join(text) + "\n"


def main(argv=None) -> int:
    from momentctl import tasks
    from momentctl._io import atomic_open

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="*", default=None)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=None, help="worker processes / local Ray CPUs (default: all cores)")
    p.add_argument(
        "--executor",
        choices=("serial", "processes", "ray"),
        default="processes",
        help="where the (controller, seed) jobs run (default processes)",
    )
    p.add_argument("--address", default=None, help="Ray cluster for --executor ray: 'auto' or 'ray://HOST:10001'")
    p.add_argument("--fresh", action="store_true", help="start over instead of resuming finished tasks and jobs")
    p.add_argument("--out", type=Path, default=HERE / "results")
    p.add_argument(
        "--scenarios",
        nargs="+",
        default=["all"],
        help="robustness scenarios: 'all', or scenario names (momentctl.compare.scenarios; default all)",
    )
    p.add_argument(
        "--reading",
        choices=("independent", "functional", "both"),
        default="both",
        help="reading of the beta/position coupling (default both: results/<reading>/<task>/)",
    )
    p.add_argument(
        "--controllers",
        nargs="+",
        default=None,
        metavar="NAME",
        help="rerun only these controllers of finished tasks and merge their rows into the stored "
        "results (same swarms; momentctl.workflows.rerun_controllers)",
    )
    p.add_argument(
        "--summary-only",
        action="store_true",
        help="run nothing: rewrite RESULTS.md from the results already under --out",
    )
    args = p.parse_args(argv)
    names = args.tasks or tasks.names()
    for n in names:
        tasks.get(n)
    from dataclasses import replace

    from momentctl.compare.executors import make_executor
    from momentctl.workflows import ReproduceConfig, reproduce_task, rerun_controllers

    readings = ("independent", "functional") if args.reading == "both" else (args.reading,)
    scenarios = args.scenarios[0] if len(args.scenarios) == 1 else list(args.scenarios)
    cfg = replace(
        ReproduceConfig.quick(args.seed) if args.quick else ReproduceConfig.paper(args.seed),
        scenarios=scenarios,
        readings=readings,
    )
    t0 = time.perf_counter()
    walls = {}
    if not args.summary_only:
        with make_executor(args.executor, jobs=args.jobs, address=args.address) as ex:
            for reading in readings:
                for n in names:
                    t1 = time.perf_counter()
                    if args.controllers:
                        rerun_controllers(
                            tasks.get(n, reading=reading),
                            args.out / reading,
                            cfg,
                            args.controllers,
                            progress=True,
                            executor=ex,
                        )
                    else:
                        reproduce_task(
                            tasks.get(n, reading=reading),
                            args.out / reading,
                            cfg,
                            progress=True,
                            executor=ex,
                            fresh=args.fresh,
                        )
                    walls[(reading, n)] = time.perf_counter() - t1
                    print(f"{n} ({reading} reading): done in {walls[(reading, n)]:.0f} s", flush=True)
    wall = time.perf_counter() - t0
    if walls:
        print(f"sweep wall time {wall:.0f} s", flush=True)
    # Every task present under --out, not only the ones run now: a partial run must not drop the others.
    text = _results_md(tasks.names(), args.out, args.quick)
    # Beside the results folder (comparisons/ by default), so a run into another --out leaves the committed tables alone.
    dest = args.out.parent / ("RESULTS_quick.md" if args.quick else "RESULTS.md")
    with atomic_open(dest, "w") as fh:
        fh.write(text)
    print(f"wrote {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
