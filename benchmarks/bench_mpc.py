"""Benchmark: adaptive MPC (momentctl.mpc) and ensemble steering beside the infinite-swarm OCP.

For each task: ``momentctl.compare.compare(task, [ocp-inf, mpc, steering], n_eval=10_000,
seeds=..., scenarios=[nominal, beta-skewed, beta-wide, meas-noise])`` (the MPC shares the
OCP's first plan, so both rows start from the same solution). Per task it writes
``benchmarks/results/mpc_<task>.csv`` (the comparison table plus the MPC's per-episode
re-planning record); ``--report`` assembles every CSV found into ``benchmarks/results/mpc.md``:
W2 (mean ± std over seeds), the MPC's ratio to OCP-inf and to its own nominal, effort,
compute time per episode and the time of each re-plan.

Timings are wall clock on a shared 2-core machine (other jobs were running).

Usage::

    .venv/bin/python benchmarks/bench_mpc.py --tasks cluster-to-two-clusters   # one task (~4-6 min)
    .venv/bin/python benchmarks/bench_mpc.py --report                          # write mpc.md
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

RESULTS = Path(__file__).parent / "results"
SCENARIOS = ["nominal", "beta-skewed", "beta-wide", "meas-noise"]


def run_task(name: str, seeds, n_eval: int, replan_every: int, reading: str) -> Path:
    from momentctl import tasks
    from momentctl.compare import AdaptiveMPC, EnsembleSteering, OCPController, compare

    task = tasks.get(name) if reading == "independent" else tasks.get(name, reading=reading)
    ocp = OCPController("quadrature")
    mpc = AdaptiveMPC(replan_every, initial=ocp)
    t0 = time.perf_counter()
    res = compare(task, [ocp, mpc, EnsembleSteering()], n_eval=n_eval, seeds=seeds, scenarios=SCENARIOS, progress=False)
    wall = time.perf_counter() - t0
    df = res.table.copy()
    df["task"], df["reading"], df["replan_every"] = name, reading, replan_every
    rep = []
    for (c, sc, s), r in res.rollouts.items():
        rep.append(json.dumps(r.info.get("replans", [])) if c == "mpc" else "")
    df["replans"] = rep
    df["wall_task"] = wall
    path = RESULTS / f"mpc_{name}{'' if reading == 'independent' else '_' + reading}.csv"
    df.to_csv(path, index=False)
    print(res.summary(("w2", "w2_floor", "effort", "compute_time")).to_string(), flush=True)
    print(f"wrote {path} ({wall:.0f} s)")
    return path


def report() -> Path:
    import pandas as pd

    frames = [pd.read_csv(p) for p in sorted(RESULTS.glob("mpc_*.csv"))]
    if not frames:
        raise SystemExit("no benchmarks/results/mpc_*.csv yet: run with --tasks first")
    df = pd.concat(frames, ignore_index=True)
    lines = ["# Adaptive MPC and ensemble steering vs the infinite-swarm OCP", "",
             "Command: `.venv/bin/python benchmarks/bench_mpc.py --tasks <task>` per task, then `--report`. "
             "`compare(task, [ocp-inf, mpc, steering], n_eval=10_000, scenarios=" + str(SCENARIOS) + ")`; "
             "W2 on 2000-point subsamples, mean ± std over seeds; wall clock on a shared 2-core machine.", ""]
    for (task, reading), d in df.groupby(["task", "reading"], sort=False):
        seeds = sorted(int(x) for x in d["seed"].unique())
        lines += [f"## {task} ({reading} reading; seeds {seeds}; mpc replan_every {int(d['replan_every'].iloc[0])})", "",
                  "| controller | scenario | W2 | W2 floor | x OCP-inf | x own nominal | effort | compute s/episode |",
                  "|---|---|---|---|---|---|---|---|"]
        g = d.groupby(["controller", "scenario"], sort=False)
        w2 = g["w2"].agg(["mean", "std"])
        for (c, sc), row in w2.iterrows():
            sub = g.get_group((c, sc))
            ocp_w2 = w2.loc[("ocp-inf", sc), "mean"]
            nom = w2.loc[(c, "nominal"), "mean"]
            lines.append(f"| {c} | {sc} | {row['mean']:.3f} ± {np.nan_to_num(row['std']):.3f} | {sub['w2_floor'].mean():.3f} | "
                         f"{row['mean'] / ocp_w2:.2f} | {row['mean'] / nom:.2f} | {sub['effort'].mean():.1f} | "
                         f"{sub['compute_time'].mean():.1f} |")
        m = d[(d["controller"] == "mpc")]
        times, iters, acts = [], [], {}
        for s in m["replans"].dropna():
            for r in json.loads(s):
                acts[r["action"]] = acts.get(r["action"], 0) + 1
                if r["action"] == "replanned":
                    times.append(r["compute_time"])
                    iters.append(r["iterations"])
        if times:
            lines += ["", f"MPC re-plans: {acts}; solved re-plans took {np.median(times):.2f} s median, "
                      f"{np.max(times):.2f} s max ({np.median(iters):.0f} IPOPT iterations median); "
                      f"task wall time {d['wall_task'].iloc[0]:.0f} s.", ""]
        else:
            lines += ["", f"MPC re-plans: {acts}.", ""]
    out = RESULTS / "mpc.md"
    from momentctl._io import atomic_open

    with atomic_open(out, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print(f"wrote {out}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="*", default=[])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--n-eval", type=int, default=10_000)
    ap.add_argument("--replan-every", type=int, default=40)
    ap.add_argument("--reading", default="independent")
    ap.add_argument("--report", action="store_true")
    a = ap.parse_args()
    for t in a.tasks:
        run_task(t, tuple(a.seeds), a.n_eval, a.replan_every, a.reading)
    if a.report or not a.tasks:
        report()


if __name__ == "__main__":
    main()
