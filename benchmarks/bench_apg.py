"""Benchmark of analytic policy gradients (momentctl.apg) against the infinite-swarm OCP (and PPO).

For each task and seed: the OCP on the infinite swarm (``OCPController("quadrature")``), APG
warm-started from it (``momentctl.compare.APG``, randomized beta laws), optionally cold APG and
PPO warm-started from the same OCP with a step budget matched to APG's training wall time
(``--ppo``: the PPO rate is measured on a short run first). All are scored by
``momentctl.compare.compare`` on ``--n-eval`` fresh robots per seed under the nominal,
beta-skewed and beta-wide scenarios (W2 on 2000-point subsamples).

Results accumulate in ``benchmarks/results/apg.json`` (one record per task; ``--consolidate`` pools other stores into it), and
``benchmarks/results/apg.md`` is rewritten from all records each time, so tasks can be run in
separate invocations.

Run:
    .venv/bin/python benchmarks/bench_apg.py --tasks cluster-to-two-clusters --seeds 0 1 2
    .venv/bin/python benchmarks/bench_apg.py --quick          # 1 seed, 2000 robots, 30 iterations
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from momentctl import tasks  # noqa: E402
from momentctl._io import atomic_open, read_json, write_json  # noqa: E402
from momentctl.compare import APG, PPO, OCPController, compare  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
FORMAT, VERSION = "momentctl.bench_apg", 1
SCENARIOS = ["nominal", "beta-skewed", "beta-wide"]
DEFAULT_TASKS = ["circle-to-circle", "line-to-cluster", "cluster-to-two-clusters"]


def ppo_rate(task, warm) -> float:
    """PPO env steps per second of wall time, from a 4096-step run warm-started from ``warm`` (the OCP's signal)."""
    from momentctl.rl import train_ppo

    t0 = time.perf_counter()
    train_ppo(task, 4096, warm_start=warm, seed=0, progress_bar=False)
    return 4096 / (time.perf_counter() - t0)


def run_task(
    name: str, seeds, iterations: int, n_eval: int, cold: bool, ppo: bool, apg_kwargs: dict, ppo_seeds=None
) -> dict:
    task = tasks.get(name)
    ocp = OCPController("quadrature")
    ctrls = [ocp, APG(iterations, warm_start=ocp, name="apg", **apg_kwargs)]
    if cold:
        ctrls.append(APG(iterations, name="apg-cold", **apg_kwargs))
    res = compare(task, ctrls, n_eval=n_eval, seeds=seeds, scenarios=SCENARIOS, bound=False, progress=False)
    rows = res.table
    rec = {
        "task": name,
        "seeds": list(seeds),
        "iterations": iterations,
        "n_eval": n_eval,
        "apg_kwargs": apg_kwargs,
        "rows": [],
        "command": ".venv/bin/python benchmarks/bench_apg.py " + " ".join(sys.argv[1:]),
    }
    if ppo:
        nom = rows[rows.scenario == "nominal"]
        # Training wall time only: both learners' compute times also count the same OCP warm start.
        apg_train = float(
            nom[nom.controller == "apg"].compute_time.mean() - nom[nom.controller == "ocp-inf"].compute_time.mean()
        )
        rate = ppo_rate(task, res.controls("ocp-inf", "nominal", seeds[0]))
        steps = max(2048, int(round(apg_train * rate / 2048)) * 2048)
        ppo_seeds = tuple(seeds if ppo_seeds is None else ppo_seeds)
        rec["ppo"] = {"rate_steps_per_s": rate, "timesteps": steps, "seeds": list(ppo_seeds)}
        res2 = compare(
            task,
            [ocp, PPO(steps, warm_start=ocp, name="ppo-warm-eqtime", progress_bar=False)],
            n_eval=n_eval,
            seeds=ppo_seeds,
            scenarios=SCENARIOS,
            bound=False,
            progress=False,
        )
        t2 = res2.table
        rows = pd.concat([rows, t2[t2.controller != "ocp-inf"]], ignore_index=True)
    for _, r in rows.iterrows():
        ro = res.rollouts.get((r.controller, r.scenario, int(r.seed)))
        cpu = ro.info.get("train_cpu_s") if ro is not None else None
        acpu = ro.info.get("anchor_cpu_s") if ro is not None else None
        rec["rows"].append(
            {
                "controller": r.controller,
                "scenario": r.scenario,
                "seed": int(r.seed),
                "w2": float(r.w2),
                "w2_floor": float(r.w2_floor),
                "rkhs_ratio": float(r.rkhs_ratio),
                "effort": float(r.effort),
                "compute_time": float(r.compute_time),
                "train_cpu_s": None if cpu is None else float(cpu),
                "anchor_cpu_s": None if acpu is None else float(acpu),
            }
        )
    return rec


def write_md(records: dict, command: str) -> Path:
    lines = [
        "# Analytic policy gradients (momentctl.apg) vs the infinite-swarm OCP",
        "",
        f"Results of all runs so far, one record per task (its command below); machine: {platform.machine()}, "
        f"{os.cpu_count()} cores shared with other jobs, so times are wall clock and noisy.",
        "",
        "W2 (mean ± std over seeds, 2000-point subsamples of 10^4 fresh robots per seed unless stated); `vs OCP`: APG's "
        "W2 over OCP-inf's (goal: <= 1.1 nominal, <= 0.75 under beta-skewed / beta-wide); `train s`: APG training wall "
        "time per seed (without the OCP warm-start solve, which is `ocp s`); `train CPU s`: the training process's CPU "
        "time (one thread: its wall time on an otherwise idle core), in parentheses the part spent solving the anchor "
        "plans (where recorded).",
        "",
        "| task | scenario | n_eval | seeds | OCP-inf W2 | APG W2 | vs OCP | APG-cold W2 | PPO-warm (equal time) W2 | train s | train CPU s | ocp s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, rec in records.items():
        rows = rec["rows"]
        for scen in SCENARIOS:

            def stat(ctrl, key="w2"):
                v = np.array([r[key] for r in rows if r["controller"] == ctrl and r["scenario"] == scen])
                return v

            o, a, c, p = stat("ocp-inf"), stat("apg"), stat("apg-cold"), stat("ppo-warm-eqtime")
            fmt = lambda v: "–" if v.size == 0 else f"{v.mean():.3f} ± {v.std():.3f}"
            ppo_seeds = {r["seed"] for r in rows if r["controller"] == "ppo-warm-eqtime" and r["scenario"] == scen}
            o_same = np.array(
                [
                    r["w2"]
                    for r in rows
                    if r["controller"] == "ocp-inf" and r["scenario"] == scen and r["seed"] in ppo_seeds
                ]
            )
            ppo_cell = (
                fmt(p)
                if p.size == 0 or len(ppo_seeds) == len(rec["seeds"])
                else f"{p.mean():.3f} (seed{'s' if len(ppo_seeds) > 1 else ''} {', '.join(map(str, sorted(ppo_seeds)))}; OCP there {o_same.mean():.3f})"
            )
            ratio = "–" if a.size == 0 or o.size == 0 else f"{a.mean() / o.mean():.2f}"
            ct = stat("apg", "compute_time")
            ot = stat("ocp-inf", "compute_time")
            cpu = np.array(
                [
                    r.get("train_cpu_s")
                    for r in rows
                    if r["controller"] == "apg" and r["scenario"] == scen and r.get("train_cpu_s") is not None
                ]
            )
            acpu = np.array(
                [
                    r.get("anchor_cpu_s")
                    for r in rows
                    if r["controller"] == "apg" and r["scenario"] == scen and r.get("anchor_cpu_s") is not None
                ]
            )
            cpu_s = "–" if cpu.size == 0 else f"{cpu.mean():.0f}" + (f" ({acpu.mean():.0f})" if acpu.size else "")
            lines.append(
                f"| {name} | {scen} | {rec['n_eval']} | {len(rec['seeds'])} | {fmt(o)} | {fmt(a)} | {ratio} | {fmt(c)} | "
                f"{ppo_cell} | {ct.mean() - ot.mean():.0f} | {cpu_s} | {ot.mean():.1f} |"
            )
    extra = [
        f"- {n}: "
        + ", ".join(f"`{c}`" for c in r.get("commands", [r.get("command", command)]))
        + f": {r['iterations']} iterations, kwargs {r['apg_kwargs']}"
        + (
            f"; PPO {r['ppo']['timesteps']} steps "
            f"({r['ppo']['rate_steps_per_s']:.0f} steps/s), seeds {r['ppo'].get('seeds', r['seeds'])}"
            if "ppo" in r
            else ""
        )
        + (f"; load average (1 min) at the start / end of each: {r['load_avg'][0::3]}" if r.get("load_avg") else "")
        for n, r in records.items()
    ]
    lines += ["", "Settings per task:", ""] + extra
    lines += [
        "",
        "PPO-warm (equal time): `train_ppo` warm-started from the same OCP with a step budget that takes about "
        "APG's training wall time (its rate measured on a 4096-step run in the same invocation), scored in the same "
        "`compare` run.",
        "",
        "## What the policy is, and why (short)",
        "",
        "Defaults of `train_apg` as measured above: the policy observes the beta law identified online from the tracked "
        "robots' motion (`OnlineBetaFilter.law_features()`: mean and spread against the design law, and a confidence), not "
        "their sample moments; its base is the OCP plan of the most probable of the design law and three anchor laws "
        "(`default_anchors`: U(0.72, 1.28), U(0.88, 1.28), U(0.72, 1.12) for the design U(0.8, 1.2); none is a test "
        "scenario's law), each anchor plan sharing the OCP's first 5 steps and re-planned from there "
        "(`momentctl.mpc.replan`); the MLP correction on top is trained by analytic policy gradients over randomized beta "
        "laws (30 iterations). `(iterations 0)` rows: the same policy untrained (anchor plans only).",
        "",
        "- Moment observation only (the earlier configuration): 30 tracked robots' sample moments cannot tell sampling "
        "noise from a beta shift, so feedback that corrects shifted laws also moves the nominal pattern "
        "([apg_tradeoff.md](apg_tradeoff.md): nominal 1.7-2x the OCP).",
        "- Identified law, residual on the OCP only (development probe, cluster-to-two-clusters seed 0, 60 iterations): "
        "beta-skewed improves (W2 0.28 vs the OCP's 0.57), but nominal is 1.13x and beta-wide worse (0.52 vs 0.38): the OCP "
        "planned for U(0.7, 1.3) differs from the design plan by up to 2.9 in u (another local optimum, W2 0.12), and a "
        "blend of the two plans in logit space is neither (W2 4-5 at intermediate spreads). Hence a choice among "
        "plans, not an interpolation.",
        "- The APG correction on top of the anchor plans (trained on the infinite swarm's RKHS error over the randomized "
        "family) leaves W2 equal or worse: compare the `(iterations 0)` rows, which also fit the 60 s budget.",
    ]
    path = RESULTS / "apg.md"
    with atomic_open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=DEFAULT_TASKS)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--iterations", type=int, default=60)
    ap.add_argument("--n-eval", type=int, default=10_000)
    ap.add_argument("--cold", action="store_true", help="also train cold APG")
    ap.add_argument("--ppo", action="store_true", help="also train warm PPO at APG's wall time")
    ap.add_argument("--ppo-seeds", nargs="+", type=int, default=None, help="seeds of the PPO runs (default: --seeds)")
    ap.add_argument(
        "--nominal-tolerance",
        type=float,
        default=None,
        help="train_apg's nominal_tolerance (checkpoint cap on the nominal validation error)",
    )
    ap.add_argument(
        "--kwargs", default="{}", help="further train_apg keyword arguments as JSON, e.g. '{\"observe_law\": false}'"
    )
    ap.add_argument("--table-only", action="store_true", help="rewrite apg.md from the stored records, run nothing")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--fresh", action="store_true", help="forget earlier records of --store")
    ap.add_argument(
        "--consolidate",
        action="store_true",
        help="pool every apg*.json store into benchmarks/results/apg.json and remove the others",
    )
    ap.add_argument(
        "--store",
        default="apg.json",
        help="record file under benchmarks/results (apg*.json; all of them make the table)",
    )
    args = ap.parse_args(argv)
    if args.quick:
        args.seeds, args.iterations, args.n_eval = [0], 30, 2000
    store = RESULTS / args.store
    records = {} if args.fresh or not store.exists() else read_json(store, FORMAT, VERSION)["records"]
    for name in [] if args.table_only else args.tasks:
        t0 = time.perf_counter()
        kw = {} if args.nominal_tolerance is None else {"nominal_tolerance": args.nominal_tolerance}
        kw.update(json.loads(args.kwargs))
        tags = ([f"iterations {args.iterations}"] if args.iterations != 60 else []) + [
            f"{k} {v}" for k, v in kw.items()
        ]
        key = name if not tags else f"{name} ({', '.join(tags)})"
        load = os.getloadavg()
        records[key] = run_task(
            name, tuple(args.seeds), args.iterations, args.n_eval, args.cold, args.ppo, kw, args.ppo_seeds
        )
        records[key]["load_avg"] = [round(x, 2) for x in load] + [round(x, 2) for x in os.getloadavg()]
        print(f"{name}: {time.perf_counter() - t0:.0f} s", flush=True)
        write_json(store, FORMAT, VERSION, {"records": records})
    cmd = ".venv/bin/python benchmarks/bench_apg.py " + " ".join(argv if argv is not None else sys.argv[1:])
    # The table covers every store (separate invocations can run side by side, each with its own --store).
    # Records of the same task and settings from several stores (e.g. one seed per invocation) are pooled.
    every: dict = {}
    for path in sorted(RESULTS.glob("apg*.json")):
        try:
            recs = read_json(path, FORMAT, VERSION)["records"]
        except Exception:  # another kind of file named apg*.json
            continue
        for key, rec in recs.items():
            if key not in every:
                every[key] = json.loads(json.dumps(rec))
                every[key]["commands"] = rec.get("commands") or [rec.get("command")]
                continue
            tgt = every[key]
            tgt["rows"] += rec["rows"]
            tgt["seeds"] = sorted(set(tgt["seeds"]) | set(rec["seeds"]))
            tgt["commands"] += rec.get("commands") or [rec.get("command")]
            tgt["load_avg"] = tgt.get("load_avg", []) + rec.get("load_avg", [])
            if "ppo" in rec and "ppo" not in tgt:
                tgt["ppo"] = rec["ppo"]
    if args.consolidate:
        # One archive of the pooled records instead of one file per invocation.
        write_json(RESULTS / "apg.json", FORMAT, VERSION, {"records": every})
        for path in sorted(RESULTS.glob("apg*.json")):
            if path.name != "apg.json":
                try:
                    read_json(path, FORMAT, VERSION)
                except Exception:
                    continue
                path.unlink()
    print(write_md(every, cmd).read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
