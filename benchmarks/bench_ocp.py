"""Benchmark: the optimal-control baseline (momentctl.ocp) on the paper's tasks.

Sections
--------
1. **Paper tasks.** For each task: the infinite-swarm OCP (``ensemble="quadrature"``, defaults)
   and the 30-sample OCP (``ensemble="samples"``, seed 0): build time, solve time (wall and
   CPU), IPOPT iterations and status, problem size, and the quality of the returned controls
   on 10^4 FRESH robots (seed 2024, never seen by the solver): RKHS error ratio of their sample
   moments, W2 to the target with its sampling floor (mean and spread over repeated subsample
   draws, because one draw of exact OT on 2000 points is noisy: +-30 % on circle-to-circle),
   control effort, and collision onsets (d_min 0.1) counted on the first 200 fresh robots.
2. **What changes it.** Per task, variants of the weights, order, node count, multi-start and
   continuation, scored the same way.
3. **python-control peer.** One reduced problem (5 sampled robots, 50 intervals) solved by
   ``control.optimal.solve_optimal_trajectory`` (single shooting, SLSQP, bounded by maxiter)
   and by ``solve_ocp``; both controls scored by the same exact simulation.

Timings are wall-clock on a shared 2-core machine (other jobs were running); CPU seconds of
the IPOPT solves are reported beside them as the steadier number.

Usage::

    .venv/bin/python benchmarks/bench_ocp.py            # full run, writes benchmarks/results/ocp.md
    .venv/bin/python benchmarks/bench_ocp.py --quick    # reduced run (fewer variants, smaller eval)
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from momentctl import interop, metrics, ocp, tasks  # noqa: E402
from momentctl._io import atomic_open, run_metadata  # noqa: E402
from momentctl.moments import sample_moments  # noqa: E402
from momentctl.simulate import simulate, simulate_robots  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FORMAT_VERSION = 1

EVAL_SEED = 2024
W2_SEED = 77
COLLISION_ROBOTS = 200
D_MIN = 0.1

# Variants of section 2, per task: (label, solve_ocp kwargs or {"stages": [...]} for continuation).
MULTISTART = {
    "stages": [{"nodes": 8, "n_starts": 6, "perturbation": 1.0, "solver_options": {"max_iter": 300}}, {"nodes": 16}]
}
STUDY = {
    "circle-to-circle": [
        ("effort 1e-5", {"weights": {"effort": 1e-5}}),
        ("effort 1e-6", {"weights": {"effort": 1e-6}}),
        ("effort continuation 1e-4 -> 1e-6", {"stages": [{}, {"weights": {"effort": 1e-6}}]}),
        ("running 0.1 + final", {"weights": {"running": 0.1}}),
        ("running only", {"weights": {"running": 1.0, "final": 0.0}}),
        ("no symmetry-breaking wiggle", {"initial_guess": "straight"}),
        ("nodes 8", {"nodes": 8}),
        ("order 6", {"order": 6}),
        ("samples 30, multi-start 4", {"ensemble": "samples", "n_robots": 30, "seed": 0, "n_starts": 4}),
    ],
    "line-to-cluster": [
        ("nodes 8", {"nodes": 8}),
        ("multi-start 6 (nodes 8, perturbation 1.0) -> nodes 16", MULTISTART),
        ("IPOPT mu_init 1e-4", {"solver_options": {"mu_init": 1e-4}}),
        ("order 4", {"order": 4}),
        ("order 8", {"order": 8}),
        ("effort 1e-6", {"weights": {"effort": 1e-6}}),
    ],
    "cluster-to-two-clusters": [
        ("nodes 8", {"nodes": 8}),
        ("multi-start 6 (nodes 8, perturbation 1.0) -> nodes 16", MULTISTART),
        ("order 6", {"order": 6}),
        ("effort 1e-6", {"weights": {"effort": 1e-6}}),
    ],
    "line-to-rectangle": [
        ("nodes 8", {"nodes": 8}),
        ("multi-start 6 (nodes 8, perturbation 1.0) -> nodes 16", MULTISTART),
        ("order 2", {"order": 2}),
        ("order 4", {"order": 4}),
    ],
}
QUICK_STUDY = {
    "circle-to-circle": [
        ("running 0.1 + final", {"weights": {"running": 0.1}}),
        ("no symmetry-breaking wiggle", {"initial_guess": "straight"}),
    ]
}


# ----------------------------------------------------------------------------- scoring
def evaluate(task, controls, fresh, w2_n: int, w2_reps: int) -> dict:
    """Quality of ``controls`` on the fresh robots (foundation metrics only)."""
    traj = simulate_robots(fresh, controls)
    final = traj[-1, :, :2]
    m_T = sample_moments(final, task.order)
    m_0 = sample_moments(traj[0, :, :2], task.order)
    mF = task.target_moments()
    rng = np.random.default_rng(W2_SEED)
    w2 = [metrics.wasserstein2(final, task.target, rng, n=w2_n) for _ in range(w2_reps)]
    vals = np.array([w.value for w in w2])
    floors = np.array([w.floor for w in w2])
    coll = metrics.count_collisions(traj[:, :COLLISION_ROBOTS], d_min=D_MIN)
    return {
        "w2_bound": translation_bound(task, controls),
        "ratio": metrics.rkhs_error_ratio(m_T, m_0, mF, task.order),
        "w2": float(vals.mean()),
        "w2_sd": float(vals.std(ddof=1)) if vals.size > 1 else 0.0,
        "floor": float(floors.mean()),
        "floor_sd": float(floors.std(ddof=1)) if floors.size > 1 else 0.0,
        "w2_over_floor": float(vals.mean() / floors.mean()),
        "effort": metrics.control_effort(controls),
        "collisions": coll.count,
    }


def translation_bound(task, controls) -> float:
    """For a target that is the initial pattern translated by c (circle-to-circle, independent
    coupling): sqrt(E_beta |D(beta) - c|^2) over 64 quadrature nodes, an upper bound on the true
    W2 between the infinite swarm and the target (move each robot by its displacement error),
    free of the sampling noise of the W2 estimate. NaN for other tasks."""
    if task.name != "circle-to-circle":
        return float("nan")
    ens = task.swarm.quadrature(64)
    D = simulate(ens.states0, ens.beta, controls)[-1, :, :2]
    c = np.asarray(task.target.mean()) - np.asarray(task.swarm.initial.mean())
    return float(np.sqrt(np.sum(ens.weights * np.sum((D - c) ** 2, axis=1))))


def run_variant(task, kwargs: dict):
    kwargs = dict(kwargs)
    if kwargs.get("initial_guess") == "straight":
        kwargs["initial_guess"] = ocp.default_initial_guess(task, wiggle=0.0)
    t0 = time.perf_counter()
    try:
        if "stages" in kwargs:
            stages = kwargs.pop("stages")
            sol = ocp.solve_ocp_continuation(task, stages, **kwargs)
        else:
            sol = ocp.solve_ocp(task, **kwargs)
    except ocp.OCPSolveError as exc:
        sol = exc.solution
    return sol, time.perf_counter() - t0


def row(label, sol, ev) -> dict:
    return {"label": label, "sol": sol, **ev}


# ----------------------------------------------------------------------------- markdown
def _opt(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{x:.3f}"


def fmt_main(rows) -> list[str]:
    out = [
        "| task | ensemble | build s | solve s (wall) | solve s (CPU) | iters | status | vars / cons / jac nnz | "
        "RKHS ratio | W2 | floor | W2/floor | W2 bound | effort | collisions |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        s = r["sol"]
        out.append(
            f"| {r['task']} | {r['label']} | {s.build_time:.2f} | {s.solve_time:.2f} | {s.solve_cpu_time:.2f} | {s.iterations} | "
            f"{s.status} | {s.n_variables} / {s.n_constraints} / {s.jac_nnz} | {r['ratio']:.2e} | "
            f"{r['w2']:.3f} ± {r['w2_sd']:.3f} | {r['floor']:.3f} ± {r['floor_sd']:.3f} | {r['w2_over_floor']:.2f} | "
            f"{_opt(r['w2_bound'])} | {r['effort']:.2f} | {r['collisions']} |"
        )
    return out


def fmt_study(rows) -> list[str]:
    out = [
        "| task | variant | objective | predicted final error | build s | solve s (CPU) | iters | status | starts (best / worst) | "
        "RKHS ratio | W2 | floor | W2/floor | W2 bound | effort |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        s = r["sol"]
        sp = s.objective_spread
        spread = f"{sp['n']}: {sp.get('best', float('nan')):.3g} / {sp.get('worst', float('nan')):.3g}"
        out.append(
            f"| {r['task']} | {r['label']} | {s.objective:.3e} | {s.terms['final_error']:.2e} | {s.build_time:.2f} | "
            f"{s.solve_cpu_time:.2f} | {s.iterations} | {s.status} | {spread} | {r['ratio']:.2e} | "
            f"{r['w2']:.3f} ± {r['w2_sd']:.3f} | {r['floor']:.3f} | {r['w2_over_floor']:.2f} | {_opt(r['w2_bound'])} | "
            f"{r['effort']:.2f} |"
        )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--quick", action="store_true", help="reduced run: fewer variants, 2000 fresh robots, short peer run"
    )
    ap.add_argument("--tasks", nargs="*", default=None, help="subset of task names (default: the four paper tasks)")
    ap.add_argument("--no-study", action="store_true", help="skip section 2")
    ap.add_argument(
        "--peer-maxiter", type=int, default=None, help="SLSQP iterations for python-control (default 120; quick 5)"
    )
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        help="markdown output (default benchmarks/results/ocp.md; with --quick: print only unless --out is given)",
    )
    args = ap.parse_args(argv)
    quick = args.quick
    n_fresh = 2000 if quick else 10_000
    w2_n, w2_reps = (1000, 2) if quick else (2000, 8)
    peer_maxiter = args.peer_maxiter or (5 if quick else 120)
    names = args.tasks or ["circle-to-circle", "line-to-cluster", "cluster-to-two-clusters", "line-to-rectangle"]
    out_path = args.out or (None if quick else ROOT / "benchmarks" / "results" / "ocp.md")
    warnings.filterwarnings("ignore", category=UserWarning, module="control")

    main_rows, study_rows = [], []
    jobs = []
    for name in names:
        jobs.append((name, "quadrature (default)", {}))
        if not quick or name == "circle-to-circle":
            jobs.append((name, "samples 30 (seed 0)", {"ensemble": "samples", "n_robots": 30, "seed": 0}))
    study = {} if args.no_study else (QUICK_STUDY if quick else STUDY)
    sjobs = [(name, label, kw) for name in names for label, kw in study.get(name, [])]

    for name, label, kw in tqdm(jobs + sjobs, desc="OCP solves", unit="solve"):
        task = tasks.get(name)
        fresh = task.swarm.sample(n_fresh, np.random.default_rng(EVAL_SEED))
        sol, _ = run_variant(task, kw)
        is_main = (name, label, kw) in jobs
        ev = evaluate(task, sol.controls, fresh, w2_n, w2_reps if is_main else 3)
        r = {"task": name, **row(label, sol, ev)}
        (main_rows if is_main else study_rows).append(r)
        tqdm.write(
            f"{name:24s} {label:32s} build {sol.build_time:5.2f}s solve {sol.solve_time:6.2f}s "
            f"(cpu {sol.solve_cpu_time:6.2f}s) it {sol.iterations:4d} {sol.status:28s} ratio {ev['ratio']:.2e} "
            f"W2 {ev['w2']:.3f}±{ev['w2_sd']:.3f} floor {ev['floor']:.3f} (x{ev['w2_over_floor']:.2f}) bound {_opt(ev['w2_bound'])} eff {ev['effort']:.2f} coll {ev['collisions']}"
        )

    # ---- python-control peer on a reduced problem
    peer_task = tasks.get("circle-to-circle").with_(T=2.5, tau=0.05)
    peer_robots = peer_task.swarm.sample(5, np.random.default_rng(0))
    ours = ocp.solve_ocp(peer_task, ensemble="samples", robots=peer_robots)
    ours_obj = interop.sample_objective(peer_robots, ours.controls, peer_task.target_moments(), peer_task.order)
    guess_obj = interop.sample_objective(
        peer_robots, ocp.default_initial_guess(peer_task), peer_task.target_moments(), peer_task.order
    )
    tqdm.write(
        f"peer: CasADi+IPOPT objective {ours_obj:.4e} in {ours.solve_time:.2f}s (+{ours.build_time:.2f}s build); "
        f"python-control running {peer_maxiter} SLSQP iterations ..."
    )
    peer = interop.solve_with_python_control(peer_task, peer_robots, maxiter=peer_maxiter)
    tqdm.write(f"peer: python-control objective {peer.objective:.4e} in {peer.wall_time:.1f}s ({peer.message})")

    # ---- markdown
    meta = run_metadata(seed=EVAL_SEED)
    lines = [
        f"<!-- format: momentctl.bench_ocp, format_version: {FORMAT_VERSION} -->",
        "# Optimal-control baseline (momentctl.ocp): paper tasks",
        "",
        f"Generated by `{meta['command']}` at {meta['time_utc']} on {meta['machine']} (shared with other jobs: wall times are "
        f"noisy; CPU seconds of the IPOPT solves are the steadier number). casadi {meta['versions']['casadi']}, "
        f"python-control {meta['versions']['control']}, IPOPT with MUMPS.",
        "",
        "Transcription: Hermite-Simpson collocation (compressed) on the task grid (200 intervals of 0.05), piecewise-constant "
        "u, v; structured exact Hessian. Default objective: final-time RKHS error + 1e-4 effort; 16 quadrature nodes over beta.",
        f"Quality on {n_fresh} fresh robots (seed {EVAL_SEED}); W2 = exact OT on {w2_n}-point subsamples, mean ± sd over "
        f"{w2_reps} draws in section 1, 3 in section 2 (seed {W2_SEED}), floor = W2 between two target samples of that size; collisions = contact onsets "
        f"(d_min {D_MIN}) among the first {COLLISION_ROBOTS} fresh robots over the 201 grid times. `W2 bound` "
        "(circle-to-circle only): sqrt(E_beta |D(beta) - c|^2) over 64 quadrature nodes, where D is a robot's displacement and "
        "c = (1, 0) the translation that maps the initial circle onto the target; it bounds the true W2 of the infinite swarm "
        "from above without sampling noise (W2 estimates from 2000-point samples carry a floor of ~0.04-0.06 and +-30 % noise).",
        "",
        "## 1. Paper tasks",
        "",
        *fmt_main(main_rows),
        "",
    ]
    if study_rows:
        lines += [
            "## 2. What changes it (variants of section 1's quadrature solve)",
            "",
            "`predicted final error` is the solver's own ||m(T) - m_F||_H^2; `starts` lists the multi-start / "
            "continuation objectives (n: best / worst).",
            "",
            *fmt_study(study_rows),
            "",
        ]
    lines += [
        "## 3. python-control peer (reduced problem)",
        "",
        "circle-to-circle with T = 2.5, tau = 0.05 (50 intervals), 5 sampled robots (seed 0), order 4, objective "
        "final-time RKHS error + 1e-4 effort, |u| <= 3, |v| <= 2, both from the same default guess; both controls scored by "
        "exact simulation (`momentctl.interop.sample_objective`).",
        "",
        "| solver | objective | wall s | notes |",
        "|---|---|---|---|",
        f"| initial guess | {guess_obj:.4e} | - | turn-and-drive heuristic |",
        f"| CasADi + IPOPT (`solve_ocp`, samples) | {ours_obj:.4e} | {ours.solve_time:.2f} (+ {ours.build_time:.2f} build) | "
        f"{ours.status}, {ours.iterations} iterations |",
        f"| python-control `solve_optimal_trajectory` (shooting, SLSQP) | {peer.objective:.4e} | {peer.wall_time:.1f} | "
        f"{peer.message} (maxiter {peer_maxiter}) |",
        "",
        f"Wall-time ratio python-control / (CasADi solve + build): "
        f"{peer.wall_time / (ours.solve_time + ours.build_time):.0f}x, at a python-control objective "
        f"{peer.objective / ours_obj:.2f}x CasADi's.",
        "",
    ]
    print("\n".join(lines))
    if out_path is not None:
        with atomic_open(out_path, "w") as fh:
            fh.write("\n".join(lines))
        print(f"wrote {out_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
