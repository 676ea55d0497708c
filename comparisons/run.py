"""Paper-scale comparison of every controller on the four paper tasks.

Runs :func:`momentctl.workflows.reproduce_task` per task (optionally several tasks in
parallel processes, each single-threaded) and writes

* ``comparisons/results/<task>/`` -- report.md, results.csv, figures/, controls/ (per task);
* ``comparisons/RESULTS.md`` -- the aggregated table of all tasks (mean ± std over seeds),
  the reachability bound, the machine and the exact command.

Usage (from the repository root)::

    .venv/bin/python comparisons/run.py                 # paper scale: 200k PPO steps, 3 seeds, 10^4 robots
    .venv/bin/python comparisons/run.py --quick         # minutes
    .venv/bin/python comparisons/run.py --jobs 2 --tasks circle-to-circle line-to-cluster
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

HERE = Path(__file__).resolve().parent


def _run(name: str, quick: bool, seed: int, out: str, scenarios: str | None) -> tuple[str, float]:
    import torch

    torch.set_num_threads(1)
    from momentctl.workflows import ReproduceConfig, reproduce_task

    from dataclasses import replace

    cfg = replace(ReproduceConfig.quick(seed) if quick else ReproduceConfig.paper(seed), scenarios=scenarios)
    t0 = time.perf_counter()
    reproduce_task(name, Path(out), cfg, progress=False)
    return name, time.perf_counter() - t0


def _summary_table(names, out: Path) -> str:
    import pandas as pd

    from momentctl import tasks

    cols = ["rkhs_ratio", "rkhs_ratio_hi", "w2", "w2_floor", "w2_bound", "effort", "collisions", "compute_time"]
    parts = []
    for n in names:
        csv = out / n / "results.csv"
        if not csv.exists():
            continue
        df = pd.read_csv(csv, comment="#")
        df = df[df["scenario"] == "nominal"]
        g = df.groupby("controller", sort=False)[cols]
        mean, std = g.mean(), g.std(ddof=1).fillna(0.0)
        t = tasks.get(n)
        parts.append(f"### {n} (order {t.order}; {df['seed'].nunique()} seeds, {int(df['n_eval'].iloc[0])} fresh robots)\n")
        parts.append("| controller | " + " | ".join(cols) + " |")
        parts.append("|---|" + "---|" * len(cols))
        for c in mean.index:
            parts.append(f"| {c} | " + " | ".join(f"{mean.loc[c, k]:.3g} ± {std.loc[c, k]:.2g}" for k in cols) + " |")
        full = pd.read_csv(csv, comment="#")
        if full["scenario"].nunique() > 1:
            piv = full.pivot_table(index="controller", columns="scenario", values="w2", aggfunc="mean", sort=False)
            parts.append(f"\nRobustness (W2, mean over seeds; nominal floor {df['w2_floor'].mean():.3f}):\n")
            parts.append("| controller | " + " | ".join(piv.columns) + " |")
            parts.append("|---|" + "---|" * len(piv.columns))
            for c in piv.index:
                parts.append(f"| {c} | " + " | ".join(f"{piv.loc[c, k]:.3f}" for k in piv.columns) + " |")
        parts.append(f"\nFull report: [results/{n}/report.md](results/{n}/report.md)\n")
    return "\n".join(parts)


def main(argv=None) -> int:
    from momentctl import tasks
    from momentctl._io import atomic_open, run_metadata

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="*", default=None)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=1, help="tasks run in parallel processes (default 1)")
    p.add_argument("--out", type=Path, default=HERE / "results")
    p.add_argument("--scenarios", default="all", help="robustness scenarios ('all', a name, or 'nominal'; default all)")
    args = p.parse_args(argv)
    names = args.tasks or tasks.names()
    for n in names:
        tasks.get(n)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as ex:
        futs = [ex.submit(_run, n, args.quick, args.seed, str(args.out), args.scenarios) for n in names]
        for f in futs:
            n, wall = f.result()
            print(f"{n}: done in {wall:.0f} s", flush=True)
    meta = run_metadata(args.seed, sys.argv)
    text = [
        "# Controller comparison on the paper's four tasks",
        "",
        f"Command: `{meta['command']}` ({'quick' if args.quick else 'paper scale'}: "
        f"{'20k' if args.quick else '200k'} PPO steps per training, wall {time.perf_counter() - t0:.0f} s with {args.jobs} job(s)).",
        f"Machine: {meta['machine']}, Python {meta['python']}; versions {meta['versions']}; {meta['time_utc']}.",
        "",
        "Nominal scenario, mean ± std over seeds. `w2_bound`: certified lower bound on the W2 any broadcast "
        "controller can reach (momentctl.compare.bound). `collisions`: contact onsets among 200 robots. "
        "`compute_time`: solve/training seconds.",
        "",
        _summary_table(names, args.out),
    ]
    with atomic_open(HERE / ("RESULTS_quick.md" if args.quick else "RESULTS.md"), "w") as fh:
        fh.write("\n".join(text) + "\n")
    print(f"wrote {HERE / ('RESULTS_quick.md' if args.quick else 'RESULTS.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
