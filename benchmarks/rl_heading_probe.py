"""Cold PPO on a task whose initial heading is turned by a FIXED delta (no mirror symmetry), vs the OCP-inf there.

Does cold PPO find the OCP's turning maneuver when the straight drive is not a saddle? For each delta:
``train_ppo(task_delta, STEPS, seed=S, **KWARGS)`` (the task's fixed initial heading replaced by ``delta``; the
policy trains and is evaluated on that task), the OCP-inf of that task (``solve_ocp(task_delta,
ensemble="quadrature")``), both on the same fresh swarms (evaluation seed 123), and the inputs of both
(u/u_max, v/v_max every 10th step; U = the OCP's turn integral). One JSON line per delta.

Run (benchmarks/results/rl.md, "Cold PPO, session 3"):
    python benchmarks/rl_heading_probe.py circle-to-circle --deltas 0.5 --seeds 0 --kwargs "{}"
    python benchmarks/rl_heading_probe.py circle-to-circle --deltas 0 0.05 0.2 0.5 0.9 --no-train
    python benchmarks/rl_heading_probe.py circle-to-circle --deltas 0 0.2 0.5 --no-train --branches
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from momentctl import tasks  # noqa: E402


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("task")
    p.add_argument("--kwargs", default="{}", help="train_ppo keyword arguments as JSON")
    p.add_argument("--deltas", nargs="+", type=float, default=[0.5])
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--steps", type=int, default=200_000)
    p.add_argument("--robots", type=int, default=10_000)
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--eval-seed", type=int, default=123)
    p.add_argument("--out", type=Path, default=None, help="append one JSON line per run here")
    p.add_argument("--no-train", action="store_true", help="only the OCP rows")
    p.add_argument("--branches", action="store_true",
                   help="OCP rows also hold the OCP solved from the MIRRORED delta=0 optimum (u -> -u) as initial guess: "
                        "the objective of the other branch")
    a = p.parse_args(argv)
    import numpy as np
    import torch

    from momentctl.ocp import solve_ocp
    from momentctl.rl import train_ppo
    from momentctl.rl.evaluate import evaluate_on_swarm

    torch.set_num_threads(1)
    kw = json.loads(a.kwargs)
    base = tasks.get(a.task)
    from momentctl.controls import ControlSignal

    s0 = solve_ocp(base, ensemble="quadrature", seed=0).controls
    mirrored = ControlSignal(s0.times, -s0.u, s0.v)
    for d in a.deltas:
        task = base.with_(swarm=replace(base.swarm, heading=float(d)))
        full = solve_ocp(task, ensemble="quadrature", seed=0)
        sol = full.controls
        s = evaluate_on_swarm(sol, task, n_robots=a.robots, n_episodes=a.episodes, seed=a.eval_seed)
        row = {"task": a.task, "delta": d, "ocp_w2": s.mean_w2, "ocp_rkhs": s.mean_rkhs_ratio,
               "ocp_u": np.round(sol.u[::10] / task.u_max, 3).tolist(), "ocp_v": np.round(sol.v[::10] / task.v_max, 3).tolist(),
               # the OCP's turn integral U(t) every 20 steps (rad / unit beta): its heading is delta + mu0 U
               "ocp_U": np.round(np.concatenate([[0.0], np.cumsum(sol.u) * task.tau])[::20], 3).tolist(),
               "ocp_objective": float(full.objective)}
        if a.branches:
            other = solve_ocp(task, ensemble="quadrature", seed=0, initial_guess=mirrored)
            row["mirrored_guess_objective"] = float(other.objective)
            row["mirrored_guess_U"] = np.round(np.concatenate([[0.0], np.cumsum(other.controls.u) * task.tau])[::20], 3).tolist()
        print("RESULT", json.dumps(row), flush=True)
        if a.out is not None:
            with open(a.out, "a") as fh:
                fh.write(json.dumps(row) + "\n")
        for seed in ([] if a.no_train else a.seeds):
            t0 = time.perf_counter()
            ctrl = train_ppo(task, a.steps, seed=seed, progress_bar=False, **kw)
            wall = time.perf_counter() - t0
            s = evaluate_on_swarm(ctrl, task, n_robots=a.robots, n_episodes=a.episodes, seed=a.eval_seed)
            sig = ctrl.to_control_signal(task, np.random.default_rng(a.eval_seed))
            row = {"task": a.task, "delta": d, "kwargs": kw, "seed": seed, "w2": s.mean_w2, "rkhs": s.mean_rkhs_ratio,
                   "train_wall_s": round(wall, 1), "selected": ctrl.history.get("selected"),
                   "u": np.round(sig.u[::10] / task.u_max, 3).tolist(), "v": np.round(sig.v[::10] / task.v_max, 3).tolist()}
            print("RESULT", json.dumps(row), flush=True)
            if a.out is not None:
                with open(a.out, "a") as fh:
                    fh.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
