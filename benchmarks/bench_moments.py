"""Benchmark: momentctl's moment computations beside straightforward references, in one run.

Cases
-----
* ``sample_moments`` of 10^6 robots at orders 6 and 8, against a Python loop over the
  multi-indices computing ``np.mean(x**a * y**b)``;
* ``ensemble_moments`` (the infinite swarm) over the 200-step trajectory of a paper task, against
  a Monte Carlo-free loop version: the same simulated quadrature robots, and per time step a loop
  over multi-indices computing ``np.sum(w * x**a * y**b)`` and the binomial convolution with the
  initial pattern's exact moments written out term by term. Timed end to end (including the
  simulation both share) and for the moment part alone.

Both sides of a case are timed alternately in the same process (best of ``--repeats``), so the
ratio is meaningful on a shared machine even though the absolute times are not. Every case also
reports the largest relative difference between the two results.

Usage::

    .venv/bin/python benchmarks/bench_moments.py            # writes benchmarks/results/moments.md
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from math import comb  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from momentctl import tasks  # noqa: E402
from momentctl._io import atomic_open  # noqa: E402
from momentctl.controls import ControlSignal  # noqa: E402
from momentctl.moments import multi_indices, sample_moments  # noqa: E402
from momentctl.simulate import ensemble_moments, ensemble_positions  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- references
def loop_sample_moments(points: np.ndarray, order: int) -> np.ndarray:
    x, y = points[:, 0], points[:, 1]
    return np.array([np.mean(x**a * y**b) for a, b in multi_indices(order)])


def loop_ensemble_part(pos: np.ndarray, weights: np.ndarray, m_initial: np.ndarray | None, order: int) -> np.ndarray:
    """Moments of the infinite swarm from quadrature-robot positions (N + 1, q, 2), one time step at a time."""
    idx = [tuple(int(c) for c in k) for k in multi_indices(order)]
    m0 = None if m_initial is None else {(0, 0): 1.0, **dict(zip(idx, m_initial))}
    out = np.empty((pos.shape[0], len(idx)))
    for l in range(pos.shape[0]):
        x, y = pos[l, :, 0], pos[l, :, 1]
        d = {(0, 0): 1.0}
        for a, b in idx:
            d[(a, b)] = np.sum(weights * x**a * y**b)
        for i, (k1, k2) in enumerate(idx):
            if m0 is None:
                out[l, i] = d[(k1, k2)]
            else:
                out[l, i] = sum(
                    comb(k1, j1) * comb(k2, j2) * m0[(j1, j2)] * d[(k1 - j1, k2 - j2)]
                    for j1 in range(k1 + 1)
                    for j2 in range(k2 + 1)
                )
    return out


def loop_ensemble_moments(swarm, controls, order: int) -> np.ndarray:
    pos, ens = ensemble_positions(swarm, controls)
    m_initial = None if ens.initial is None else ens.initial.moments(order)
    return loop_ensemble_part(pos, ens.weights, m_initial, order)


# ----------------------------------------------------------------------------- timing
def best_of(fn, repeats: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def side_by_side(ours, ref, repeats: int):
    """Alternate the two so that load changes on the shared machine hit both alike."""
    t_ours, t_ref = np.inf, np.inf
    for _ in range(repeats):
        t, out_ours = best_of(ours, 1)
        t_ours = min(t_ours, t)
        t, out_ref = best_of(ref, 1)
        t_ref = min(t_ref, t)
    out_ours, out_ref = np.asarray(out_ours), np.asarray(out_ref)
    rel = float(np.max(np.abs(out_ours - out_ref)) / np.max(np.abs(out_ref)))
    return t_ours, t_ref, rel


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=1_000_000, help="robots for sample_moments (default 10^6)")
    ap.add_argument("--repeats", type=int, default=3, help="timings per side, best kept (default 3)")
    ap.add_argument("--task", default="line-to-cluster", help="task whose swarm and grid the ensemble case uses")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "moments.md"))
    args = ap.parse_args(argv)

    rng = np.random.default_rng(0)
    task = tasks.get(args.task)
    pts = task.swarm.initial.sample(args.n, rng) + rng.normal(scale=0.5, size=(args.n, 2))
    g = np.random.default_rng(1)
    controls = ControlSignal(
        task.times, g.uniform(-task.u_max, task.u_max, task.n_steps), g.uniform(-task.v_max, task.v_max, task.n_steps)
    )

    rows = []
    for order in (6, 8):
        rows.append(
            (
                f"sample_moments, {args.n:.0e} robots, order {order}",
                *side_by_side(
                    lambda: sample_moments(pts, order), lambda: loop_sample_moments(pts, order), args.repeats
                ),
            )
        )
    for order in (6, 8):
        rows.append(
            (
                f"ensemble_moments, {args.task}, {task.n_steps} steps, order {order} (end to end)",
                *side_by_side(
                    lambda: ensemble_moments(task.swarm, controls, order),
                    lambda: loop_ensemble_moments(task.swarm, controls, order),
                    args.repeats,
                ),
            )
        )
        pos, ens = ensemble_positions(task.swarm, controls)
        m_init = ens.initial.moments(order)
        rows.append(
            (
                f"ensemble_moments, moment part only ({pos.shape[0]} x {pos.shape[1]} quadrature robots), order {order}",
                *side_by_side(
                    lambda: ens.moments(pos, order),
                    lambda: loop_ensemble_part(pos, ens.weights, m_init, order),
                    args.repeats,
                ),
            )
        )

    cmd = "OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_moments.py" + (
        "" if argv is None and len(sys.argv) == 1 else " " + " ".join(sys.argv[1:])
    )
    machine = (
        f"{platform.machine()}, {os.cpu_count()} cores shared with ~5 other agents (timings noisy; compare the "
        f"ratios, measured side by side in one run), Python {platform.python_version()}, numpy {np.__version__}, "
        f"single-threaded BLAS"
    )
    lines = [
        "# Moment computations vs straightforward references",
        "",
        f"Command: `{cmd}`  ",
        f"Date: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC  ",
        f"Machine: {machine}  ",
        f"Best of {args.repeats} alternating runs per side. Goal: >= 5x the reference for sample_moments at order 8.",
        "",
        "| case | momentctl (ms) | reference (ms) | speed-up | max rel. difference |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, t_ours, t_ref, rel in rows:
        lines.append(f"| {name} | {1e3 * t_ours:.1f} | {1e3 * t_ref:.1f} | {t_ref / t_ours:.1f}x | {rel:.1e} |")
    lines += [
        "",
        "References: `sample_moments` -- a Python loop over multi-indices of `np.mean(x**a * y**b)`; "
        "`ensemble_moments` -- the same simulated quadrature robots (16 beta nodes), then per time step a loop over "
        "multi-indices of `np.sum(w * x**a * y**b)` and the binomial convolution with the initial pattern's exact "
        "moments written out term by term (Monte Carlo-free). The end-to-end rows include the 200-step simulation "
        "both sides share.",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    with atomic_open(args.out) as fh:
        fh.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
