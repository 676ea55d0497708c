"""OCP on the infinite swarm under the functional reading (and the independent one for comparison).

For each paper task and reading: one default ``ocp.solve_ocp`` (what ``OCPController("quadrature")``
runs), re-simulated on 10^4 fresh robots per seed drawn with the task's coupling (functional:
the documented layout), W2 against the target on 2000-point subsamples with its sampling floor.
Optionally extra solver settings and user layouts are tried (``--variants``).

Usage::

    .venv/bin/python benchmarks/bench_functional.py                      # writes benchmarks/results/functional.md
    .venv/bin/python benchmarks/bench_functional.py --readings functional --tasks line-to-rectangle
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from momentctl import ocp, tasks  # noqa: E402
from momentctl.metrics import wasserstein2  # noqa: E402
from momentctl.simulate import simulate  # noqa: E402

GOALS = {
    "circle-to-circle": "<= 1.3x floor",
    "line-to-cluster": "<= 0.20",
    "cluster-to-two-clusters": "<= 0.12",
    "line-to-rectangle": "<= 0.12-0.13",
}


def _diagonal_disk_layout(center, radius, angle):
    """The Disk's chord layout turned by ``angle``: s runs along direction (cos, sin)(angle)."""
    from momentctl.patterns import Disk

    unit = Disk((0.0, 0.0), 1.0)
    c, R = np.asarray(center, float), float(radius)
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])

    def layout(s, w):
        return c + R * unit.layout(s, w) @ rot.T

    return layout


def variants(name: str):
    """Extra settings tried per task (label, task transform, solve_ocp kwargs)."""
    from dataclasses import replace

    out = [("effort 1e-5", lambda t: t, {"weights": {"effort": 1e-5}})]
    if name == "cluster-to-two-clusters":

        def diag(t):
            sw = t.swarm
            lay = _diagonal_disk_layout(sw.initial.center, sw.initial.radius, np.pi / 4)
            return t.with_(swarm=replace(sw, layout=lay))

        out.append(("user layout: chords along the target's axis (45 deg)", diag, {}))
    return out


def run(task, seeds, n_eval, w2_n, **kw):
    t0 = time.perf_counter()
    sol = ocp.solve_ocp(task, **kw)
    wall = time.perf_counter() - t0
    vals, floors = [], []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        r = task.swarm.sample(n_eval, rng)
        fin = simulate(r.states, r.beta, sol.controls)[-1, :, :2]
        res = wasserstein2(fin, task.target, rng, n=w2_n)
        vals.append(res.value)
        floors.append(res.floor)
    return dict(
        w2=np.mean(vals),
        w2_sd=np.std(vals),
        floor=np.mean(floors),
        solve=sol.solve_time,
        build=sol.build_time,
        wall=wall,
        cpu=sol.solve_cpu_time,
        obj=sol.objective,
        status=sol.status,
        q=sol.states.shape[1],
        iters=sol.iterations,
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=tasks.names()[:4])
    ap.add_argument("--readings", nargs="+", default=["functional", "independent"], choices=tasks.READINGS)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--n-eval", type=int, default=10_000)
    ap.add_argument("--w2-n", type=int, default=2000)
    ap.add_argument("--variants", action="store_true", help="also try the extra settings of variants()")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "functional.md"))
    args = ap.parse_args(argv)
    rows = []
    for reading in args.readings:
        for name in args.tasks:
            task = tasks.get(name, reading=reading)
            todo = [("default", lambda t: t, {})] + (
                variants(name) if args.variants and reading == "functional" else []
            )
            for label, tf, kw in todo:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    try:
                        r = run(tf(task), args.seeds, args.n_eval, args.w2_n, **kw)
                    except Exception as exc:  # a failed setting is a result too
                        print(f"{reading} {name} {label}: FAILED {type(exc).__name__}: {exc}", flush=True)
                        continue
                rows.append((reading, name, label, r))
                print(
                    f"{reading:11s} {name:24s} {label:30s} W2 {r['w2']:.3f} ± {r['w2_sd']:.3f} (floor {r['floor']:.3f}) "
                    f"solve {r['solve']:.1f} s (cpu {r['cpu']:.1f}) build {r['build']:.1f} s nodes {r['q']} it {r['iters']} {r['status']}",
                    flush=True,
                )
    cmd = "python benchmarks/bench_functional.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = [
        "# OCP-inf under the functional and independent readings",
        "",
        f"Command: `{cmd.strip()}` (2 shared CPU cores; times are IPOPT solve / CasADi build, seconds).",
        f"W2 on {args.n_eval} fresh robots per seed (seeds {args.seeds}), {args.w2_n}-point subsamples; mean ± std over seeds.",
        "",
        "| reading | task | setting | W2 | floor | W2/floor | goal (functional) | solve s | solve CPU s | build s | virtual robots | IPOPT it | status |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for reading, name, label, r in rows:
        lines.append(
            f"| {reading} | {name} | {label} | {r['w2']:.3f} ± {r['w2_sd']:.3f} | {r['floor']:.3f} | {r['w2'] / r['floor']:.2f} | "
            f"{GOALS.get(name, '') if reading == 'functional' else ''} | {r['solve']:.1f} | {r['cpu']:.1f} | {r['build']:.1f} | {r['q']} | {r['iters']} | {r['status']} |"
        )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
