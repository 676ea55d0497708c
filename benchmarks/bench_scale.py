"""Benchmark: time and peak memory of scoring large swarms, full trajectory vs final-state chunks.

Cases (each size and variant in its own subprocess, so the peak resident memory ``ru_maxrss`` is
that run's alone; the table also gives it above the process's baseline after the imports and,
for ``compare``, a warm-up run at 100 robots)
-----
* ``simulate``: the final moments (order 6) of ``n`` robots under a 200-step open-loop signal.
  *full*: ``simulate(..., keep="all")[-1]`` then ``sample_moments`` (the whole (201, n, 3)
  trajectory is held); *chunked*: :func:`momentctl.simulate.simulate_final_moments`
  (stepped in time over chunks of ``CHUNK_ROBOTS`` robots).
* ``compare``: :func:`momentctl.compare.compare` of one open-loop controller, one seed, nominal
  scenario, ``n_eval = n`` (W2 on its 2000-robot subsample with its floor, RKHS curve over all
  robots, collisions among 200). *chunked*: today's code (the loop keeps the states of all robots
  at the current step and the trajectory of the first 300 only); *full*: the same loop with every
  robot's trajectory kept (what compare did before; the loop is swapped in for this run).

The full variants are run only where their trajectory fits the machine (``--full-max``); the
table says what they would need beyond.

Usage::

    .venv/bin/python benchmarks/bench_scale.py     # writes benchmarks/results/scale.md
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from tqdm.auto import tqdm  # noqa: E402

TASK = "line-to-cluster"


def _child(case: str, variant: str, n: int) -> dict:
    """Run one measurement in this process; returns times (s) and memory (MB)."""
    import resource
    import time

    import numpy as np

    from momentctl import ControlSignal, tasks
    from momentctl.compare import compare, core
    from momentctl.controllers import run_closed_loop
    from momentctl.moments import sample_moments
    from momentctl.simulate import simulate, simulate_final_moments

    task = tasks.get(TASK)
    rng = np.random.default_rng(0)
    c = ControlSignal(task.times, 0.5 * np.sin(np.linspace(0, 6, task.n_steps)), np.full(task.n_steps, 0.3))
    if case == "compare":
        # Warm-up at 100 robots: the lazy imports and the 2000-point transport are in the baseline.
        compare(task, {"signal": c}, n_eval=100, seeds=(0,), w2_n=2000, bound=False, progress=False)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    if case == "simulate":
        robots = task.swarm.sample(n, rng)
        if variant == "full":
            m = sample_moments(simulate(robots.states, robots.beta, c)[-1, :, :2], 6)
        else:
            m, _ = simulate_final_moments(robots, c, 6)
        out = {"m1": float(m[0])}
    else:
        if variant == "full":
            # The loop as compare ran it before: every robot's trajectory kept.
            def full_loop(*a, keep=None, **kw):
                return run_closed_loop(*a, **kw)

            core.run_closed_loop = full_loop
        res = compare(task, {"signal": c}, n_eval=n, seeds=(0,), w2_n=2000, bound=False, progress=False)
        out = {"w2": float(res.table["w2"].iloc[0]), "rkhs_ratio": float(res.table["rkhs_ratio"].iloc[0])}
    dt = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"time_s": dt, "maxrss_mb": peak, "baseline_mb": base, **out}


def _run(case: str, variant: str, n: int, timeout: float) -> dict:
    cmd = [sys.executable, __file__, "--child", case, variant, str(n)]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env={**os.environ})
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:.0f} s"}
    if p.returncode != 0:
        return {"error": (p.stderr.strip().splitlines() or ["?"])[-1]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000, 1_000_000, 10_000_000])
    ap.add_argument(
        "--full-max",
        type=int,
        default=100_000,
        help="largest n for the full-trajectory simulate case (10^6 needs about 15 GB: run it on a machine of your own)",
    )
    ap.add_argument("--compare-max", type=int, default=1_000_000, help="largest n for the compare case (chunked)")
    ap.add_argument(
        "--compare-full-max", type=int, default=100_000, help="largest n for the full-trajectory compare case"
    )
    ap.add_argument("--timeout", type=float, default=1800.0)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "scale.md"))
    ap.add_argument("--child", nargs=3, metavar=("CASE", "VARIANT", "N"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(_child(args.child[0], args.child[1], int(args.child[2]))))
        return 0
    from momentctl import tasks
    from momentctl._io import atomic_open
    from momentctl.simulate import CHUNK_ROBOTS

    steps = tasks.get(TASK).n_steps
    jobs = []
    for n in args.sizes:
        jobs.append(("simulate", "chunked", n))
        if n <= args.full_max:
            jobs.append(("simulate", "full", n))
        if n <= args.compare_max:
            jobs.append(("compare", "chunked", n))
        if n <= args.compare_full_max:
            jobs.append(("compare", "full", n))
    rows = []
    for case, variant, n in tqdm(jobs, desc="scale"):
        r = _run(case, variant, n, args.timeout)
        rows.append((case, variant, n, r))
        tqdm.write(f"{case} {variant} n={n}: {r}")
    lines = [
        "# Scale: time and peak memory, full trajectory vs final-state chunks",
        "",
        f"Command: `python benchmarks/bench_scale.py` ({datetime.date.today()}, {platform.machine()}, "
        f"{os.cpu_count()} CPU cores SHARED with other jobs: times are indicative, memory is not affected).",
        f"Task {TASK} ({steps} steps), order 6; chunks of `CHUNK_ROBOTS = {CHUNK_ROBOTS}` robots. "
        "Each row is its own process: peak RSS "
        "(`ru_maxrss`) and that above the baseline after the imports (compare: and a warm-up at 100 robots).",
        "",
        "| case | variant | robots | time s | peak RSS MB | above baseline MB |",
        "|---|---|---|---|---|---|",
    ]
    for case, variant, n, r in rows:
        if "error" in r:
            lines.append(f"| {case} | {variant} | {n:.0e} | {r['error']} | | |")
        else:
            lines.append(
                f"| {case} | {variant} | {n:.0e} | {r['time_s']:.1f} | {r['maxrss_mb']:.0f} | "
                f"{r['maxrss_mb'] - r['baseline_mb']:.0f} |"
            )
    for n in args.sizes:
        if n > args.full_max:
            lines.append(
                f"| simulate | full | {n:.0e} | not run: the trajectory alone is {(steps + 1) * n * 24 / 1e9:.1f} GB | | |"
            )
        if n > args.compare_full_max:
            lines.append(
                f"| compare | full | {n:.0e} | not run: the trajectory alone is {(steps + 1) * n * 24 / 1e9:.1f} GB | | |"
            )
    lines += [
        "",
        "W2 at any size is computed on a 2000-robot subsample (the first robots of the i.i.d. evaluation swarm) "
        "against 2000 target samples, read against the floor of two independent 2000-samples of the target; the "
        "moments and the RKHS curve use every robot.",
    ]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(out, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
