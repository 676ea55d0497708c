"""Benchmark of moment-latent PPO (momentctl.rl): speed of the batched env, cold and warm PPO vs the OCP.

1. Speed, side by side in one run (the machine is shared, so read the RATIOS): environment
   steps per second of the batched :class:`MomentLatentVecEnv` and of SB3's plain
   ``DummyVecEnv`` over the same number of :class:`MomentLatentEnv` copies, under random
   actions; then the wall time of the same short PPO training on each.
2. Quality: for each task, the OCP (``momentctl.ocp.solve_ocp``, infinite swarm by quadrature)
   replayed open loop, cold PPO and PPO warm-started from that OCP, each trained with
   several seeds; every controller is evaluated on fresh swarms of ``--robots`` robots
   (default 10^4), closed loop (the policy observes 30 tracked robots of the evaluated swarm,
   drawn afresh per episode): W2 to the target (exact OT on 2000-point subsamples, with its
   sampling floor) and the RKHS error ratio ``||m(T) - m_F||^2 / ||m(0) - m_F||^2``.
   Learning curves (deterministic evaluations during training) go to ``rl_curves.csv``.

Results accumulate in ``benchmarks/results/rl.json`` (one record per task, seed and budget),
so runs can be split across invocations; ``rl.md`` is rewritten from all records each time.

Run:
    .venv/bin/python benchmarks/bench_rl.py --quick                 # minutes: all tasks, small budgets
    .venv/bin/python benchmarks/bench_rl.py --tasks circle-to-circle --seeds 0 1 2   # paper budget (200k)
    .venv/bin/python benchmarks/bench_rl.py --speed-only
    .venv/bin/python benchmarks/bench_rl.py --train-speed --tasks line-to-cluster     # cold / warm / robust 200k, split
    .venv/bin/python benchmarks/bench_rl.py --tasks line-to-cluster --kinds warm robust --scenarios beta-skewed beta-wide

Kinds: ``cold`` (train_ppo's defaults), ``cold-paper`` (``config="paper"``, the paper's setting),
``warm`` (residual on the OCP), ``robust`` (the law-gated residual on the OCP trained with domain
randomization, ``randomize=True``). ``--scenarios`` also scores the OCP and every
policy under those robustness scenarios (momentctl.compare.scenarios; same swarms for all).
Everything in ``rl.md`` after the line ``<!-- notes -->`` is kept when the report is rewritten.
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

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from swarm_score import evaluate_on_swarm  # noqa: E402

from momentctl import tasks  # noqa: E402
from momentctl._io import atomic_open, read_json, write_json  # noqa: E402
from momentctl.controls import ControlSignal  # noqa: E402
from momentctl.rl import MomentLatentEnv  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
FORMAT, VERSION = "momentctl.bench_rl", 1


# ---------------------------------------------------------------------------- speed
def env_steps_per_s(n_envs: int, n_steps: int, task_name: str = "circle-to-circle") -> dict:
    """Random-action steps/s of the batched VecEnv and of DummyVecEnv, same envs, same run."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from momentctl.rl import MomentLatentVecEnv

    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (n_steps, n_envs, 2)).astype(np.float32)
    out = {}
    for name, make in (
        ("batched MomentLatentVecEnv", lambda: MomentLatentVecEnv(task_name, n_envs=n_envs, seed=0)),
        ("DummyVecEnv(MomentLatentEnv)", lambda: DummyVecEnv([lambda: MomentLatentEnv(task_name)] * n_envs)),
    ):
        env = make()
        env.seed(0)
        env.reset()
        t = time.perf_counter()
        for a in acts:
            env.step(a)
        dt = time.perf_counter() - t
        out[name] = n_steps * n_envs / dt
    return out


def training_wall(n_envs: int, total: int, task_name: str = "circle-to-circle") -> dict:
    """Wall time of the same PPO training (no evaluations) on each env kind."""
    import torch as th
    from stable_baselines3.common.vec_env import DummyVecEnv

    from momentctl.rl.ppo import ppo_class

    th.set_num_threads(1)
    task = tasks.get(task_name)
    out = {}
    from momentctl.rl import MomentLatentVecEnv

    for name, make in (
        ("batched MomentLatentVecEnv", lambda: MomentLatentVecEnv(task, n_envs=n_envs, seed=0)),
        ("DummyVecEnv(MomentLatentEnv)", lambda: DummyVecEnv([lambda: MomentLatentEnv(task)] * n_envs)),
    ):
        env = make()
        model = ppo_class()(
            "MlpPolicy",
            env,
            learning_rate=1e-4,
            n_steps=task.n_steps,
            batch_size=400,
            gamma=0.995,
            policy_kwargs=dict(net_arch=dict(pi=[64] * 3, vf=[64] * 3), log_std_init=-2.0),
            seed=0,
            device="cpu",
        )
        t = time.perf_counter()
        model.learn(total, progress_bar=False)
        out[name] = time.perf_counter() - t
    return out


def cold_training_wall(total: int = 200_000, task_name: str = "circle-to-circle", repeats: int = 1) -> dict:
    """Wall time of ``train_ppo(task, total)`` cold: the default vs ``config="paper"`` (the paper's setting), side by side, alternating; the 10^4-robot evaluation is excluded (train_ppo's own periodic
    evaluations on 16 tracked sets, part of its default, are included). Also the machine's load average."""
    from momentctl.rl import train_ppo

    task = tasks.get(task_name)
    out: dict = {"default": [], "paper": [], "load_before": os.getloadavg()}
    for _ in range(repeats):
        for name, kw in (("paper", {"config": "paper"}), ("default", {})):
            t = time.perf_counter()
            train_ppo(task, total, seed=0, progress_bar=False, **kw)
            out[name].append(time.perf_counter() - t)
    out["load_after"] = os.getloadavg()
    out["total"] = total
    return out


_SPEED_KW = {
    "cold": {},
    "cold-moments": {"config": "moments"},
    "warm": {"randomize": False},
    "robust": {"randomize": True},
    # The warm starts with 16 tracked sets and minibatch 400 (the defaults are 32 and 800).
    "robust-n16": {"randomize": True, "n_envs": 16, "batch_size": 400},
    "warm-n16": {"randomize": False, "n_envs": 16, "batch_size": 400},
}


def train_speed(
    task_names=("line-to-cluster", "circle-to-circle"),
    total: int = 200_000,
    repeats: int = 2,
    kinds=("cold", "warm", "robust"),
    seed: int = 0,
    reading: str = "independent",
) -> dict:
    """Wall time of ``train_ppo(task, total)`` cold (defaults), warm (``warm_start=sol``) and robust
    (``warm_start=sol, randomize=True``), side by side, alternating, ``repeats`` times per task; the
    10^4-robot evaluation is excluded. Each training is split (``history["timing"]``) into the OCP solves
    the learner does itself (plans beyond the given ``sol``: the robust start's wide-law plan), its
    warm start (rollouts of the OCP + cloning + critic fit), PPO itself (``model.learn``: rollouts,
    updates, periodic evaluations on 16 tracked sets) and the total. The design OCP ``sol`` is solved
    once per task before (its time reported apart). The in-memory plan cache is cleared before every
    training, so each one pays its own wide-law plan (as the first training of a process does). Load
    averages before and after each task. torch and stable-baselines3 are imported before the first
    timing: ``train_ppo`` imports them on first use (~1.4 s, once per process), which before made the
    first training of a run look slower than the same training later in it."""
    import stable_baselines3  # noqa: F401 -- the one-time import, outside every timing
    import torch  # noqa: F401

    from momentctl.mpc import clear_plan_cache
    from momentctl.ocp import solve_ocp
    from momentctl.rl import train_ppo

    out: dict = {"total": total, "repeats": repeats, "seed": seed, "reading": reading, "tasks": {}}
    for tn in task_names:
        task = tasks.get(tn, reading=reading)
        rec: dict = {"load_before": os.getloadavg(), "runs": []}
        t = time.perf_counter()
        sol = solve_ocp(task, ensemble="quadrature", seed=seed)
        rec["ocp_s"] = time.perf_counter() - t
        for rep in range(repeats):
            for kind in kinds:
                kw = dict(_SPEED_KW[kind])
                if not kind.startswith("cold"):
                    kw["warm_start"] = sol
                clear_plan_cache()
                t = time.perf_counter()
                ctrl = train_ppo(task, total, seed=seed, progress_bar=False, **kw)
                wall = time.perf_counter() - t
                tm = ctrl.history.get("timing", {})
                run = {
                    "kind": kind,
                    "repeat": rep,
                    "total_s": wall,
                    "plans_s": tm.get("plans_s"),
                    "warm_start_s": tm.get("warm_start_s"),
                    "ppo_s": tm.get("learn_s"),
                    "load": os.getloadavg()[0],
                }
                rec["runs"].append(run)
                print(
                    f"{tn} {kind} #{rep}: total {wall:.1f} s, plans {run['plans_s'] or 0:.1f} s, warm start "
                    f"{run['warm_start_s'] or 0:.1f} s, PPO {run['ppo_s'] or 0:.1f} s (load {run['load']:.1f})",
                    flush=True,
                )
        rec["load_after"] = os.getloadavg()
        out["tasks"][tn] = rec
    return out


def train_speed_table(r: dict) -> str:
    """Markdown table of :func:`train_speed` (seconds per run, runs in the order made)."""
    lines = [
        "| task | training | plans s (OCP solves of the learner) | warm start s | PPO s (rollouts + updates + evals) "
        "| total s | load avg (1 min) |",
        "|---|---|---|---|---|---|---|",
    ]
    f = lambda vals: ", ".join(f"{v:.1f}" for v in vals)  # noqa: E731
    for tn, rec in r["tasks"].items():
        for kind in dict.fromkeys(run["kind"] for run in rec["runs"]):
            rs = [run for run in rec["runs"] if run["kind"] == kind]
            lines.append(
                f"| {tn} | {kind} | {f(x['plans_s'] or 0 for x in rs)} | {f(x['warm_start_s'] or 0 for x in rs)} | "
                f"{f(x['ppo_s'] or 0 for x in rs)} | {f(x['total_s'] for x in rs)} | {f(x['load'] for x in rs)} |"
            )
        lines.append(
            f"| {tn} | (design OCP `sol`, solved once) | {rec['ocp_s']:.1f} | | | | "
            f"{rec['load_before'][0]:.1f} -> {rec['load_after'][0]:.1f} |"
        )
    return "\n".join(lines)


# ---------------------------------------------------------------------------- quality
def reference_controls(task, seed: int = 0):
    """The OCP solution of the task (infinite swarm by quadrature), with its solve time."""
    from momentctl.ocp import solve_ocp

    t = time.perf_counter()
    sol = solve_ocp(task, ensemble="quadrature", seed=seed)
    return sol.controls, time.perf_counter() - t, sol.status


def scenario_scores(controller, task, names, n_robots: int, episodes: int) -> dict:
    """Mean W2 of ``controller`` under each named robustness scenario (paired across controllers)."""
    from momentctl.compare.scenarios import get as get_scenario
    from momentctl.controllers import run_closed_loop
    from momentctl.metrics import wasserstein2

    out = {}
    for name in names:
        sc = get_scenario(name)
        t = task.with_(swarm=sc.eval_swarm(task.swarm))
        w2 = []
        for e in range(episodes):
            robots = t.swarm.sample(n_robots, np.random.default_rng([54321, e, 0]))
            res = run_closed_loop(t, robots, controller, np.random.default_rng([54321, e, 1]), **sc.loop_kwargs(30))
            w2.append(
                wasserstein2(res.trajectory[-1, :, :2], t.target, np.random.default_rng([54321, e, 2]), n=2000).value
            )
        out[name] = float(np.mean(w2))
    return out


_TRAIN_KW = {
    "cold": {},
    "cold-paper": {"config": "paper"},
    "warm": {"warm": True},
    "robust": {"warm": True, "randomize": True},
}


def run_task(
    task_name: str,
    seeds,
    steps: int,
    n_robots: int,
    episodes: int,
    records: dict,
    progress: bool,
    kinds=("cold", "warm"),
    redo: bool = False,
    scenarios=(),
) -> None:
    from momentctl.rl import train_ppo

    task = tasks.get(task_name)
    key_ocp = f"{task_name}|ocp"
    if key_ocp not in records:
        controls, solve_s, status = reference_controls(task)
        s = evaluate_on_swarm(controls, task, n_robots=n_robots, n_episodes=episodes, seed=12345)
        records[key_ocp] = {
            "task": task_name,
            "kind": "ocp",
            "solve_s": solve_s,
            "status": status,
            "n_robots": n_robots,
            "episodes": episodes,
            **s.as_dict(),
            "controls": {"u": controls.u.tolist(), "v": controls.v.tolist()},
        }
        records[key_ocp]["scenarios"] = {}
        print(
            f"{task_name}: OCP W2 {s.mean_w2:.4f} RKHS ratio {s.mean_rkhs_ratio:.2e} ({status}, {solve_s:.1f}s)",
            flush=True,
        )
    ocp = ControlSignal(
        task.times, np.array(records[key_ocp]["controls"]["u"]), np.array(records[key_ocp]["controls"]["v"])
    )
    sc_ocp = records[key_ocp].setdefault("scenarios", {})
    missing = [n for n in scenarios if n not in sc_ocp]
    if missing:
        sc_ocp.update(scenario_scores(ocp, task, missing, n_robots, episodes))
        print(f"{task_name}: OCP under scenarios {sc_ocp}", flush=True)
    for seed in seeds:
        for kind in kinds:
            key = f"{task_name}|{kind}|{seed}|{steps}"
            if key in records and not redo:
                continue
            t = time.perf_counter()
            kw = dict(_TRAIN_KW[kind])
            if kw.pop("warm", False):
                kw["warm_start"] = ocp
            ctrl = train_ppo(task, steps, seed=seed, progress_bar=progress, **kw)
            train_s = time.perf_counter() - t
            t = time.perf_counter()
            # Same evaluation seed as the OCP: the same swarms and W2 samples (paired comparison).
            s = evaluate_on_swarm(ctrl, task, n_robots=n_robots, n_episodes=episodes, seed=12345)
            eval_s = time.perf_counter() - t
            h = ctrl.history
            records[key] = {
                "task": task_name,
                "kind": kind,
                "seed": seed,
                "steps": steps,
                "train_s": train_s,
                "eval_s": eval_s,
                "n_robots": n_robots,
                "episodes": episodes,
                **s.as_dict(),
                "evals": h.get("evals", []),
                "selected": h.get("selected"),
                "bc": {k: v for k, v in h.items() if k.startswith("bc")},
                "config": h.get("config"),
                "scenarios": scenario_scores(ctrl, task, scenarios, n_robots, episodes) if scenarios else {},
            }
            print(
                f"{task_name}: {kind} seed {seed}: W2 {s.mean_w2:.4f} RKHS ratio {s.mean_rkhs_ratio:.2e} "
                f"train {train_s:.1f}s eval {eval_s:.1f}s selected@{(h.get('selected') or {}).get('timesteps')}",
                flush=True,
            )


# ---------------------------------------------------------------------------- report
def _ms(values, fmt: str = ".4f") -> str:
    v = np.asarray(values, dtype=float)
    if v.size == 1:
        return f"{v[0]:{fmt}}"
    return f"{v.mean():{fmt}} ± {v.std(ddof=1):{fmt}}"


def _ms_sci(values) -> str:
    v = np.asarray(values, dtype=float)
    if v.size == 1:
        return f"{v[0]:.2e}"
    return f"{v.mean():.2e} ± {v.std(ddof=1):.1e}"


def write_report(records: dict, speed: dict | None) -> None:
    lines = [
        "# Moment-latent PPO benchmark (benchmarks/bench_rl.py)",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores SHARED with other agents (wall times are noisy; "
        "compare ratios measured in the same run). One torch thread.",
        "",
    ]
    if speed:
        lines += [
            "## Speed: batched VecEnv vs DummyVecEnv (same run)",
            "",
            f"{speed['n_envs']} environments of 30 tracked robots, circle-to-circle.",
            "",
            f"| env | random-action env steps/s | PPO training of {speed['train_steps']} steps, wall s |",
            "|---|---|---|",
        ]
        for name in speed["steps_per_s"]:
            lines.append(f"| {name} | {speed['steps_per_s'][name]:,.0f} | {speed['train_s'][name]:.1f} |")
        names = list(speed["steps_per_s"])
        lines += [
            "",
            f"Batched / Dummy: env steps/s x{speed['steps_per_s'][names[0]] / speed['steps_per_s'][names[1]]:.1f}, "
            f"training wall x{speed['train_s'][names[1]] / speed['train_s'][names[0]]:.2f} faster.",
            "",
        ]
    lines += [
        "## Quality on fresh swarms",
        "",
        "Closed loop: the PPO policy sees 30 tracked robots of the evaluated swarm (fresh per episode); the OCP is "
        "replayed open loop. W2: exact OT on 2000-point subsamples (floor = W2 between two target samples). "
        "RKHS ratio: ||m(T)-m_F||^2 / ||m(0)-m_F||^2 of the whole evaluated swarm. PPO rows: mean ± std over "
        "training seeds (each seed's score is itself a mean over the evaluation episodes).",
        "",
        "| task | controller | budget (steps) | seeds | W2 | W2 floor | RKHS ratio | RKHS floor | train wall s (incl. cloning) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    task_names = [t for t in tasks.names() if any(r["task"] == t for r in records.values())]
    for tn in task_names:
        o = records.get(f"{tn}|ocp")
        if o:
            lines.append(
                f"| {tn} | OCP (open loop, {o['n_robots']} robots x {o['episodes']} episodes) | - | - | "
                f"{_ms([o['mean_w2']])} | {np.mean(o['w2_floor']):.4f} | {_ms_sci([o['mean_rkhs_ratio']])} | "
                f"{np.mean(o['rkhs_floor']):.1e} | solve {o['solve_s']:.1f} |"
            )
        budgets = sorted({r["steps"] for r in records.values() if r["task"] == tn and "steps" in r}, reverse=True)
        for steps in budgets:
            for kind in ("robust", "warm", "warm-clone", "cold", "cold-paper"):
                rs = [
                    r for r in records.values() if r["task"] == tn and r.get("kind") == kind and r.get("steps") == steps
                ]
                if not rs:
                    continue
                rs.sort(key=lambda r: r["seed"])
                label = {
                    "warm": "PPO warm (residual on OCP)",
                    "warm-clone": "PPO warm (cloned actor)",
                    "cold": "PPO cold",
                    "cold-paper": "PPO cold, config='paper'",
                    "robust": "PPO robust (residual, randomized)",
                }[kind]
                lines.append(
                    f"| {tn} | {label} | {steps:,} | {','.join(str(r['seed']) for r in rs)} | "
                    f"{_ms([r['mean_w2'] for r in rs])} | {np.mean([np.mean(r['w2_floor']) for r in rs]):.4f} | "
                    f"{_ms_sci([r['mean_rkhs_ratio'] for r in rs])} | {np.mean([np.mean(r['rkhs_floor']) for r in rs]):.1e} | "
                    f"{_ms([r['train_s'] for r in rs], '.1f')} |"
                )
    lines += [
        "",
        "Learning curves (deterministic evaluation on 16 fixed tracked sets during training: mean return and the "
        "INFINITE swarm's final RKHS ratio under the inputs chosen) are in `rl_curves.csv` (circle-to-circle plotted in `rl_curves.png`); `selected` in `rl.json` "
        "is the evaluation whose policy `train_ppo` returned (`select_best`).",
        "",
        "## Reading",
        "",
        "- PPO warm (residual on OCP), the default warm start, starts EXACTLY at the OCP (zeroed output layer) and "
        "returns the best periodic evaluation on the infinite swarm's final error; where that is the start "
        "(`selected` at 0) it scores exactly as the OCP. Its fine-tuning updates, on a reward aligned with the OCP's "
        "objective, did not beat the OCP, which is the optimum of that objective (solved by IPOPT).",
        "- PPO warm (cloned actor): behaviour cloning + DAgger, then the same fine-tuning; cloning is not exact, so "
        "it starts a little worse than the OCP (and its fine-tuning did not beat that start either).",
        "- PPO cold: the paper's environment (running RKHS error of the 30 tracked robots as reward).",
        "- Tuning runs (learning rate, exploration, fine-tuning variants): `rl_tuning.md`.",
        "",
    ]
    sc_rows = [(k, r) for k, r in records.items() if r.get("scenarios")]
    if sc_rows:
        names = sorted({n for _, r in sc_rows for n in r["scenarios"]})
        lines += [
            "## Robustness scenarios (W2, same swarms for every row)",
            "",
            "| task | controller | seed | steps | " + " | ".join(names) + " |",
            "|---|---|---|---|" + "---|" * len(names),
        ]
        for _, r in sorted(sc_rows, key=lambda kr: (kr[1]["task"], kr[1]["kind"], kr[1].get("seed", -1))):
            lines.append(
                f"| {r['task']} | {r['kind']} | {r.get('seed', '-')} | {r.get('steps', '-')} | "
                + " | ".join(f"{r['scenarios'][n]:.4f}" if n in r["scenarios"] else "-" for n in names)
                + " |"
            )
        lines.append("")
    notes = ""
    if (RESULTS / "rl.md").exists():
        old = (RESULTS / "rl.md").read_text()
        if "<!-- notes -->" in old:
            notes = old[old.index("<!-- notes -->") :]
    with atomic_open(RESULTS / "rl.md", "w") as fh:
        fh.write("\n".join(lines) + "\n" + notes)
    rows = ["task,kind,seed,steps,timesteps,mean_return,swarm_final_ratio,tracked_final_ratio"]
    for r in records.values():
        for e in r.get("evals", []):
            rows.append(
                f"{r['task']},{r['kind']},{r['seed']},{r['steps']},{e['timesteps']},{e['mean_return']:.6g},"
                f"{e['swarm_final_ratio']:.6g},{e['final_ratio']:.6g}"
            )
    with atomic_open(RESULTS / "rl_curves.csv", "w") as fh:
        fh.write("\n".join(rows) + "\n")
    plot_curves(records)


def plot_curves(records: dict, task_name: str = "circle-to-circle") -> None:
    """Learning curves of one task: the infinite swarm's final error ratio during training, per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [r for r in records.values() if r["task"] == task_name and r.get("evals")]
    if not runs:
        return
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    colors = {"cold": "tab:blue", "warm": "tab:green", "warm-clone": "tab:orange"}
    for r in sorted(runs, key=lambda r: (r["kind"], r["seed"])):
        ts = [e["timesteps"] for e in r["evals"]]
        lab = f"{r['kind']} seed {r['seed']} ({r['steps'] // 1000}k)"
        axes[0].semilogy(
            ts, [e["swarm_final_ratio"] for e in r["evals"]], color=colors.get(r["kind"]), alpha=0.8, label=lab
        )
        axes[1].plot(ts, [e["mean_return"] for e in r["evals"]], color=colors.get(r["kind"]), alpha=0.8)
    o = records.get(f"{task_name}|ocp")
    if o:
        axes[0].axhline(o["mean_rkhs_ratio"], color="k", ls="--", label="OCP (10^4 robots)")
    axes[0].set_xlabel("timesteps")
    axes[0].set_ylabel("infinite swarm final RKHS ratio (16 eval sets)")
    axes[1].set_xlabel("timesteps")
    axes[1].set_ylabel("mean episode return (training reward)")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{task_name}: deterministic evaluations during training")
    fig.tight_layout()
    with atomic_open(RESULTS / "rl_curves.png", "wb") as fh:
        fig.savefig(fh, format="png", dpi=110)
    plt.close(fig)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="small budgets: 20k steps, 2000 robots, 3 episodes, seed 0")
    p.add_argument("--tasks", nargs="+", default=None)
    p.add_argument(
        "--reading",
        default="independent",
        choices=("independent", "functional"),
        help="--train-speed: the tasks' reading of the beta/position coupling",
    )
    p.add_argument("--seeds", nargs="+", type=int, default=None)
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--robots", type=int, default=None)
    p.add_argument("--episodes", type=int, default=None)
    p.add_argument("--speed-only", action="store_true")
    p.add_argument(
        "--cold-speed",
        action="store_true",
        help="only time 200k-step cold trainings: the default vs config='paper', side by side",
    )
    p.add_argument(
        "--train-speed",
        action="store_true",
        help="only time 200k-step trainings cold / warm / robust (seed 0), split into the learner's OCP "
        "solves, warm start and PPO, side by side, alternating, twice (--tasks: default "
        "line-to-cluster circle-to-circle; --kinds of cold warm robust, cold-moments (config=moments), "
        "robust-n16 warm-n16 (the warm starts with 16 tracked sets, minibatch 400))",
    )
    p.add_argument("--repeats", type=int, default=2, help="--train-speed: repeats per kind")
    p.add_argument("--no-speed", action="store_true")
    p.add_argument("--fresh", action="store_true", help="ignore stored records")
    p.add_argument("--progress", action="store_true")
    p.add_argument(
        "--kinds",
        nargs="+",
        default=None,
        choices=list(dict.fromkeys([*_TRAIN_KW, *_SPEED_KW])),
        help="warm: residual on the OCP (train_ppo's default warm start); "
        "robust: the law-gated residual trained with domain randomization; cold-paper: config='paper'",
    )
    p.add_argument(
        "--scenarios", nargs="*", default=[], help="robustness scenarios to score (e.g. beta-skewed beta-wide)"
    )
    p.add_argument("--redo", action="store_true", help="retrain records that exist")
    p.add_argument("--results", type=Path, default=None, help="results folder (default benchmarks/results)")
    a = p.parse_args(argv)
    global RESULTS
    if a.results is not None:
        RESULTS = a.results
        RESULTS.mkdir(parents=True, exist_ok=True)
    steps = a.steps or (20_000 if a.quick else 200_000)
    n_robots = a.robots or (2000 if a.quick else 10_000)
    episodes = a.episodes or (3 if a.quick else 10)
    seeds = a.seeds if a.seeds is not None else ([0] if a.quick else [0, 1, 2])
    task_names = a.tasks or tasks.names()[:4]
    store = RESULTS / "rl.json"
    doc = read_json(store, FORMAT, VERSION) if store.exists() and not a.fresh else {"records": {}, "speed": None}
    records, speed = doc["records"], doc.get("speed")
    if a.train_speed:
        kinds = a.kinds or ["cold", "warm", "robust"]
        bad = [k for k in kinds if k not in _SPEED_KW]
        if bad:
            p.error(f"--train-speed times the kinds {list(_SPEED_KW)}, got {bad}")
        r = train_speed(
            a.tasks or ["line-to-cluster", "circle-to-circle"],
            a.steps or 200_000,
            a.repeats,
            kinds,
            seed=(a.seeds or [0])[0],
            reading=a.reading,
        )
        print(json.dumps(r))
        print(train_speed_table(r))
        return
    if a.kinds and any(k not in _TRAIN_KW for k in a.kinds):
        p.error(f"--kinds {[k for k in a.kinds if k not in _TRAIN_KW]} are --train-speed proposals only")
    if a.cold_speed:
        r = cold_training_wall(a.steps or 200_000, repeats=2)
        print(json.dumps(r))
        d, pp = np.array(r["default"]), np.array(r["paper"])
        print(
            f"cold train_ppo {r['total']} steps: default {d.mean():.1f} s, paper {pp.mean():.1f} s, "
            f"paper / default x{pp.mean() / d.mean():.2f}; load average {r['load_before']} -> {r['load_after']}"
        )
        return
    if not a.no_speed:
        n_envs = 16
        n_env_steps = 200 if a.quick else 1000
        train_steps = 16_000 if a.quick else 48_000
        sps = env_steps_per_s(n_envs, n_env_steps)
        tw = training_wall(n_envs, train_steps)
        speed = {
            "n_envs": n_envs,
            "env_steps": n_env_steps,
            "train_steps": train_steps,
            "steps_per_s": sps,
            "train_s": tw,
        }
        for k in sps:
            print(f"{k}: {sps[k]:,.0f} env steps/s; PPO {train_steps} steps: {tw[k]:.1f} s", flush=True)
    if not a.speed_only:
        for tn in task_names:
            run_task(
                tn,
                seeds,
                steps,
                n_robots,
                episodes,
                records,
                a.progress,
                a.kinds or ["cold", "warm"],
                a.redo,
                a.scenarios,
            )
            write_json(store, FORMAT, VERSION, {"records": records, "speed": speed})
    write_json(store, FORMAT, VERSION, {"records": records, "speed": speed})
    write_report(records, speed)
    print(f"wrote {RESULTS / 'rl.md'}")


if __name__ == "__main__":
    main()
