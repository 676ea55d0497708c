"""Cold moment-latent PPO candidates on several tasks and training seeds, on paired swarms.

Each run: ``train_ppo(task, STEPS, seed=SEED, **KWARGS)`` (cold, no warm start), then the returned
policy in closed loop on ``--episodes`` fresh swarms of ``--robots`` robots (evaluation seed
``--eval-seed``: the same swarms, tracked sets and W2 samples for every candidate and for the
OCP-inf, a paired comparison). One line per run is printed and appended to ``--out`` (JSON
lines); ``--ocp`` also scores the infinite-swarm OCP (``solve_ocp(task, ensemble="quadrature")``)
on the same swarms.

Run (the cold-default tables of benchmarks/results/rl.md):
    python benchmarks/rl_cold.py --tasks circle-to-circle line-to-cluster cluster-to-two-clusters \\
        --seeds 0 1 --label default '{}'
    python benchmarks/rl_cold.py --tasks cluster-to-two-clusters --seeds 0 1 --label paper '{"config": "paper"}'
    python benchmarks/rl_cold.py --ocp --hold 4 5 10 20 --no-train
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from momentctl import tasks  # noqa: E402


def _UBias(value: float):
    import torch as th
    from stable_baselines3.common.callbacks import BaseCallback

    class UBias(BaseCallback):
        def _on_training_start(self):
            with th.no_grad():
                self.model.policy.action_net.bias[0] = value

        def _on_step(self):
            return True

    return UBias()


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("kwargs", nargs="?", default="{}", help="train_ppo keyword arguments as JSON")
    p.add_argument("--tasks", nargs="+", default=["circle-to-circle", "line-to-cluster", "cluster-to-two-clusters"])
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    p.add_argument("--steps", type=int, default=200_000, help="simulator steps of training")
    p.add_argument("--robots", type=int, default=10_000)
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--eval-seed", type=int, default=123)
    p.add_argument(
        "--extra-eval-seeds",
        nargs="*",
        type=int,
        default=[],
        help="also evaluate each trained policy on the evaluate_on_swarm swarms of these evaluation seeds "
        "(JSON key w2_eval: seed -> W2)",
    )
    p.add_argument(
        "--compare-seeds",
        nargs="*",
        type=int,
        default=[],
        help="also evaluate each trained policy on momentctl.compare's nominal swarms of these seeds (the "
        "scoreboard's evaluation; JSON key w2_compare: seed -> W2)",
    )
    p.add_argument("--label", default="")
    p.add_argument("--ocp", action="store_true", help="also score the OCP-inf on the same swarms")
    p.add_argument(
        "--hold",
        nargs="*",
        type=int,
        default=[],
        help="with --ocp: also score the OCP inputs held constant over blocks of each of these many steps "
        "(what an action repeat of k costs the OCP itself)",
    )
    p.add_argument("--no-train", action="store_true", help="only the OCP rows")
    p.add_argument(
        "--u-bias",
        type=float,
        default=None,
        help="start the policy's mean turn-rate action at this value (normalized units) instead of 0: "
        "breaks the mirror symmetry of a straight translation",
    )
    p.add_argument("--out", type=Path, default=None, help="append one JSON line per run here")
    p.add_argument(
        "--inputs",
        action="store_true",
        help="also record the trained policy's inputs on one fresh tracked set (u/u_max, v/v_max every 10th "
        "step, and the turn integral U at the end of every 10th step) in the JSON line",
    )
    a = p.parse_args(argv)
    import torch
    from swarm_score import evaluate_on_swarm

    from momentctl.rl import train_ppo

    torch.set_num_threads(1)
    kw = json.loads(a.kwargs)
    for name in a.tasks:
        task = tasks.get(name)
        rows = []
        if a.ocp:
            from momentctl.ocp import solve_ocp

            sol = solve_ocp(task, ensemble="quadrature", seed=0).controls
            s = evaluate_on_swarm(sol, task, n_robots=a.robots, n_episodes=a.episodes, seed=a.eval_seed)
            rows.append(
                {
                    "task": name,
                    "label": "ocp-inf",
                    "w2": s.mean_w2,
                    "rkhs": s.mean_rkhs_ratio,
                    "w2_floor": float(s.w2_floor.mean()),
                }
            )
            from momentctl.controls import ControlSignal

            for k in a.hold:
                u, v = sol.u.copy(), sol.v.copy()
                for i in range(0, task.n_steps, k):  # loop over blocks of time steps
                    u[i : i + k], v[i : i + k] = u[i : i + k].mean(), v[i : i + k].mean()
                s = evaluate_on_swarm(
                    ControlSignal(sol.times, u, v), task, n_robots=a.robots, n_episodes=a.episodes, seed=a.eval_seed
                )
                rows.append(
                    {"task": name, "label": f"ocp-inf held {k} steps", "w2": s.mean_w2, "rkhs": s.mean_rkhs_ratio}
                )
        for seed in [] if a.no_train else a.seeds:
            t0 = time.perf_counter()
            extra = {} if a.u_bias is None else {"callback": _UBias(a.u_bias)}
            ctrl = train_ppo(task, a.steps, seed=seed, progress_bar=False, **kw, **extra)
            wall = time.perf_counter() - t0
            s = evaluate_on_swarm(ctrl, task, n_robots=a.robots, n_episodes=a.episodes, seed=a.eval_seed)
            rows.append(
                {
                    "task": name,
                    "label": a.label,
                    "kwargs": kw,
                    "seed": seed,
                    "steps": a.steps,
                    "u_bias": a.u_bias,
                    "w2": s.mean_w2,
                    "rkhs": s.mean_rkhs_ratio,
                    "train_wall_s": round(wall, 1),
                    "selected": ctrl.history.get("selected"),
                    "load": os.getloadavg()[0],
                }
            )
            if a.extra_eval_seeds:
                rows[-1]["w2_eval"] = {
                    str(es): evaluate_on_swarm(ctrl, task, n_robots=a.robots, n_episodes=a.episodes, seed=es).mean_w2
                    for es in a.extra_eval_seeds
                }
            if a.compare_seeds:
                from momentctl.compare import compare

                tab = compare(task, {"ppo": ctrl}, seeds=a.compare_seeds, bound=False, progress=False).table
                rows[-1]["w2_compare"] = {str(int(r.seed)): float(r.w2) for r in tab.itertuples()}
            if "sides" in ctrl.history:  # heading_curriculum sign="both": which side won, both scores
                rows[-1]["sides"] = ctrl.history["sides"]
            if a.inputs:
                import numpy as np

                sig = ctrl.to_control_signal(task, np.random.default_rng(a.eval_seed))
                rows[-1]["u_over_umax"] = np.round(sig.u[::10] / task.u_max, 3).tolist()
                rows[-1]["v_over_vmax"] = np.round(sig.v[::10] / task.v_max, 3).tolist()
                # The nominal heading turned, U = sum u tau (rad / unit beta), at the end of every 10th step.
                rows[-1]["turn_rad"] = np.round(np.cumsum(sig.u)[9::10] * task.tau, 3).tolist()
        for r in rows:
            print("RESULT", json.dumps(r), flush=True)
            if a.out is not None:
                with open(a.out, "a") as fh:
                    fh.write(json.dumps(r) + "\n")


if __name__ == "__main__":
    main()
