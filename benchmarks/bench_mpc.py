"""Benchmark: the adaptive MPC's re-plans (time, iterations, objective gap) and its W2 beside the oracle OCP.

Two parts, each writing a CSV and a Markdown table into ``benchmarks/results/``:

* ``--timing`` -> ``mpc_replan[_functional].csv`` / ``mpc_replan.md``. Per paper task and reading: the first
  full solve of the run (NLP build + IPOPT), then one closed-loop episode of
  :class:`momentctl.mpc.AdaptiveMPCPolicy` (default settings: a re-plan every 10 steps, warm
  start, budget) per scenario on ``--n-robots`` fresh robots. Every solved re-plan is solved
  again COLD (a fresh NLP of the same remaining problem, :func:`momentctl.ocp.solve_ocp` on
  ``task.with_(T=remaining)`` from the same reached ensemble and the same guess, IPOPT's default
  options): the objective gap is ``(J_replan - J_cold) / J_cold`` (negative: the re-plan found a
  better local optimum). Re-plan wall and CPU time (median / p95 / max), iterations, the share of
  the first full solve, and the whole episode's compute.
* ``--oracle`` -> ``mpc_oracle_<task>[_functional].csv`` / ``mpc_oracle.md``:
  ``compare(task, [ocp-inf, mpc, ocp-oracle], scenarios=[nominal, beta-skewed, beta-wide])`` on
  ``--n-eval`` fresh robots per seed; ``ocp-oracle`` is the OCP solved from t = 0 with the TRUE law
  of the evaluation swarm (:class:`momentctl.compare.OCPOracle`), the same swarms for all rows.

``--report`` rewrites both Markdown files from the CSVs found. Timings are wall clock (and CPU)
on whatever machine runs it; the committed tables say how loaded it was.

Usage::

    .venv/bin/python benchmarks/bench_mpc.py --timing                       # 4 tasks x 2 readings
    .venv/bin/python benchmarks/bench_mpc.py --oracle --tasks line-to-cluster --readings independent
    .venv/bin/python benchmarks/bench_mpc.py --report
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

RESULTS = Path(__file__).parent / "results"
PAPER_TASKS = ["circle-to-circle", "line-to-cluster", "cluster-to-two-clusters", "line-to-rectangle"]
TIMING_SCENARIOS = ["beta-skewed", "beta-wide"]
ORACLE_SCENARIOS = ["nominal", "beta-skewed", "beta-wide"]
#: How the committed tables' machine was loaded (timings mean little without it).
MACHINE = os.environ.get(
    "MOMENTCTL_BENCH_MACHINE", "the project's 2-core machine, idle but for the test suite running on the other core"
)


def _load(path: Path):
    import pandas as pd

    return pd.read_csv(path) if path.exists() else None


def timing(names, readings, n_robots: int, seed: int) -> Path:
    """Run the re-plan timing part; returns the CSV path."""
    import pandas as pd

    from momentctl import mpc, ocp, tasks
    from momentctl.compare import scenarios
    from momentctl.controllers import run_closed_loop

    captured: list = []
    plain = mpc.replan

    def recording(task, law, past, guess, **kw):
        sol = plain(task, law, past, guess, **kw)
        captured.append((law, past, guess, kw, sol))
        return sol

    mpc.replan = recording  # the policy looks replan up in its module at each call
    path = None
    try:
        for reading in readings:
            for name in names:
                rows = []
                path = RESULTS / f"mpc_replan{'' if reading == 'independent' else '_' + reading}.csv"
                task = tasks.get(name, reading=reading)
                ocp.clear_nlp_cache()
                t0, c0 = time.perf_counter(), time.process_time()
                full = ocp.solve_ocp(task)
                full_wall, full_cpu = time.perf_counter() - t0, time.process_time() - c0
                print(f"{name} ({reading}): first full solve {full_wall:.2f} s ({full.iterations} it)", flush=True)
                for scn in TIMING_SCENARIOS:
                    sc = scenarios.get(scn)
                    robots = sc.eval_swarm(task.swarm).sample(n_robots, np.random.default_rng([seed, 0]))
                    pol = mpc.AdaptiveMPCPolicy(full.controls, initial_solution=full)
                    captured.clear()
                    run_closed_loop(task, robots, pol, np.random.default_rng([seed, 1]), **sc.loop_kwargs(30))
                    solved = {
                        task.n_steps - s.controls.n_steps: (law, past, guess, s) for law, past, guess, _, s in captured
                    }
                    for r in pol.records:
                        row = {
                            "task": name,
                            "reading": reading,
                            "scenario": scn,
                            "seed": seed,
                            "step": r.step,
                            "action": r.action,
                            "status": r.status,
                            "wall_s": r.compute_time,
                            "cpu_s": r.cpu_time,
                            "iterations": r.iterations,
                            "objective": np.nan,
                            "cold_objective": np.nan,
                            "gap": np.nan,
                            "cold_wall_s": np.nan,
                            "cold_iterations": np.nan,
                            "first_full_wall_s": full_wall,
                            "first_full_cpu_s": full_cpu,
                            "setup_s": pol.setup_time,
                            "episode_compute_s": pol.episode_compute_time,
                        }
                        if r.action == "replanned" and r.step in solved:
                            law, past, guess, s = solved[r.step]
                            nb, nh, nc = ocp.quadrature_nodes(task)
                            ens = mpc.reached_ensemble(task.swarm, law, past, nb, nh, nc)
                            rest = task.n_steps - r.step
                            t1 = time.perf_counter()
                            cold = ocp.solve_ocp(
                                task.with_(T=rest * task.tau),
                                ensemble=ens,
                                initial_guess=guess,
                                retries=0,
                                allow_unconverged=True,
                            )
                            row.update(
                                objective=s.objective,
                                cold_objective=cold.objective,
                                gap=(s.objective - cold.objective) / abs(cold.objective),
                                cold_wall_s=time.perf_counter() - t1,
                                cold_iterations=cold.iterations,
                            )
                        rows.append(row)
                    info = pol.episode_info()
                    print(
                        f"  {scn}: replanned {info['n_replanned']}, skipped {info['n_skipped']}, overrun "
                        f"{info['n_overrun']}, failed {info['n_failed']}; solved median {info['replan_time_median']:.2f} s, "
                        f"max {info['replan_time_max']:.2f} s; episode {pol.episode_compute_time:.1f} s",
                        flush=True,
                    )
                new = pd.DataFrame(rows)
                old = _load(path)
                if old is not None:  # keep the rows of the other tasks/readings
                    keep = ~((old["task"] == name) & (old["reading"] == reading))
                    new = pd.concat([old[keep], new], ignore_index=True)
                new.to_csv(path, index=False)
                print(f"wrote {path}", flush=True)
    finally:
        mpc.replan = plain
    return path


def oracle(names, readings, seeds, n_eval: int, jobs: int) -> list[Path]:
    """Run the oracle comparison; returns the CSV paths."""
    from momentctl import tasks
    from momentctl.compare import AdaptiveMPC, OCPController, OCPOracle, compare
    from momentctl.compare.builtin import presolve_shared
    from momentctl.compare.executors import make_executor

    out = []
    with make_executor("processes", jobs=jobs) as ex:
        for reading in readings:
            for name in names:
                task = tasks.get(name, reading=reading)
                inf = OCPController("quadrature")
                line_up = [inf, AdaptiveMPC(initial=inf), OCPOracle()]
                t0 = time.perf_counter()
                presolve_shared(line_up, task, seeds)
                res = compare(
                    task,
                    line_up,
                    n_eval=n_eval,
                    seeds=seeds,
                    scenarios=ORACLE_SCENARIOS,
                    bound=False,
                    progress=False,
                    executor=ex,
                )
                df = res.table.copy()
                df["task"], df["reading"], df["wall_task"] = name, reading, time.perf_counter() - t0
                med = []
                for (c, _sc, _s), r in res.rollouts.items():
                    med.append(r.info.get("replan_time_median", np.nan) if c == "mpc" else np.nan)
                df["replan_time_median"] = med
                path = RESULTS / f"mpc_oracle_{name}{'' if reading == 'independent' else '_' + reading}.csv"
                df.to_csv(path, index=False)
                print(res.summary(("w2", "compute_time")).to_string(), flush=True)
                out.append(path)
    return out


def _q(x, p):
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.percentile(x, p)) if x.size else float("nan")


def report() -> None:
    import pandas as pd

    from momentctl._io import atomic_open

    parts = [pd.read_csv(p) for p in sorted(RESULTS.glob("mpc_replan*.csv"))]
    d = pd.concat(parts, ignore_index=True) if parts else None
    if d is not None:
        lines = [
            "# Adaptive MPC re-plans: time, iterations and objective gap to a cold solve",
            "",
            "Command: `.venv/bin/python benchmarks/bench_mpc.py --timing` (one episode per scenario "
            f"{TIMING_SCENARIOS} on 2000 fresh robots, seed 0; re-plan every 10 steps, warm start, budget "
            "3 CPU s). `solved`: re-plans that ran IPOPT (`skipped`: the law estimate did not move, no solve; "
            "`overrun`: budget reached, plan kept). Gap: `(J_replan - J_cold) / J_cold`, the cold solve a fresh "
            "NLP of the same remaining problem from the same guess. Wall clock and CPU seconds on "
            f"{MACHINE}; `x first full solve` compares CPU seconds.",
            "",
            "| task | reading | first full solve: wall s / CPU s | solved / skipped / overrun / failed | solved re-plan wall s: median / p95 / max "
            "| CPU s median / max | iterations median (max) | x first full solve (CPU, median) | gap median / worst | cold solve wall s median "
            "| all re-plan events wall s: median / p95 / max, CPU s median | episode compute wall s (max), of which setup |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for (task, reading), g in d.groupby(["task", "reading"], sort=False):
            s = g[g["action"] == "replanned"]
            n = {a: int((g["action"] == a).sum()) for a in ("replanned", "skipped", "overrun", "failed")}
            full, full_cpu = g["first_full_wall_s"].iloc[0], g["first_full_cpu_s"].iloc[0]
            worst = s["gap"].iloc[int(np.argmax(np.abs(s["gap"].to_numpy())))] if len(s) else np.nan
            ep = g.groupby("scenario")[["episode_compute_s", "setup_s"]].first()
            lines.append(
                f"| {task} | {reading} | {full:.2f} / {full_cpu:.2f} | {n['replanned']} / {n['skipped']} / {n['overrun']} / {n['failed']} | "
                f"{_q(s['wall_s'], 50):.2f} / {_q(s['wall_s'], 95):.2f} / {_q(s['wall_s'], 100):.2f} | "
                f"{_q(s['cpu_s'], 50):.2f} / {_q(s['cpu_s'], 100):.2f} | {_q(s['iterations'], 50):.0f} ({_q(s['iterations'], 100):.0f}) | "
                f"{_q(s['cpu_s'], 50) / full_cpu:.2f} | {_q(s['gap'], 50):+.1e} / {worst:+.1e} | {_q(s['cold_wall_s'], 50):.2f} | "
                f"{_q(g['wall_s'], 50):.2f} / {_q(g['wall_s'], 95):.2f} / {_q(g['wall_s'], 100):.2f}, {_q(g['cpu_s'], 50):.2f} | "
                f"{ep['episode_compute_s'].max():.1f}, {ep['setup_s'].max():.1f} |"
            )
        with atomic_open(RESULTS / "mpc_replan.md", "w") as fh:
            fh.write("\n".join(lines) + "\n")
        print(f"wrote {RESULTS / 'mpc_replan.md'}")
    frames = [pd.read_csv(p) for p in sorted(RESULTS.glob("mpc_oracle_*.csv"))]
    if frames:
        df = pd.concat(frames, ignore_index=True)
        lines = [
            "# Adaptive MPC beside the oracle OCP (told the true law)",
            "",
            "Command: `.venv/bin/python benchmarks/bench_mpc.py --oracle --tasks ... --readings ...`: "
            f"`compare(task, [ocp-inf, mpc, ocp-oracle], scenarios={ORACLE_SCENARIOS})`, the MPC re-planning every "
            "10 steps from ocp-inf's plan; `ocp-oracle` is the infinite-swarm OCP solved from t = 0 with the "
            "evaluation swarm's TRUE beta law (a reference no controller can be: it is told the law). W2 on "
            "2000-point subsamples, mean ± std over seeds, same swarms for every row.",
            "",
            "| task | reading | seeds, robots | scenario | ocp-inf W2 | mpc W2 | ocp-oracle W2 | mpc / oracle | mpc / ocp-inf "
            "| mpc compute s/episode | mpc re-plan median s |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for (task, reading), d2 in df.groupby(["task", "reading"], sort=False):
            g = d2.groupby(["controller", "scenario"])["w2"].agg(["mean", "std"])
            ct = d2.groupby(["controller", "scenario"])["compute_time"].mean()
            rt = d2[d2["controller"] == "mpc"].groupby("scenario")["replan_time_median"].median()
            for sc in ORACLE_SCENARIOS:
                if ("mpc", sc) not in g.index:
                    continue
                cell = {c: g.loc[(c, sc)] for c in ("ocp-inf", "mpc", "ocp-oracle")}
                lines.append(
                    f"| {task} | {reading} | {d2['seed'].nunique()}, {int(d2['n_eval'].iloc[0])} | {sc} | "
                    + " | ".join(
                        f"{cell[c]['mean']:.3f} ± {np.nan_to_num(cell[c]['std']):.3f}"
                        for c in ("ocp-inf", "mpc", "ocp-oracle")
                    )
                    + f" | {cell['mpc']['mean'] / cell['ocp-oracle']['mean']:.2f} | {cell['mpc']['mean'] / cell['ocp-inf']['mean']:.2f} | "
                    f"{ct[('mpc', sc)]:.1f} | {rt.get(sc, np.nan):.2f} |"
                )
        with atomic_open(RESULTS / "mpc_oracle.md", "w") as fh:
            fh.write("\n".join(lines) + "\n")
        print(f"wrote {RESULTS / 'mpc_oracle.md'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timing", action="store_true", help="re-plan timing table")
    ap.add_argument("--oracle", action="store_true", help="W2 beside the oracle OCP")
    ap.add_argument("--tasks", nargs="+", default=PAPER_TASKS)
    ap.add_argument("--readings", nargs="+", default=["independent", "functional"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--n-eval", type=int, default=10_000)
    ap.add_argument("--n-robots", type=int, default=2000, help="robots of a timing episode")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--report", action="store_true")
    a = ap.parse_args()
    if a.timing:
        timing(a.tasks, a.readings, a.n_robots, a.seeds[0])
    if a.oracle:
        oracle(a.tasks, a.readings, tuple(a.seeds), a.n_eval, a.jobs)
    report()


if __name__ == "__main__":
    main()
