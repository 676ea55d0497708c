"""Is the cold policies' translate-and-stop a local minimum of the exact open-loop problem? (issue 11)

For each task, the inputs a trained cold policy broadcast in closed loop (recorded by
``rl_cold.py --inputs``: ``u / u_max``, ``v / v_max`` at each of its 20 decisions, held for 10 steps)
are (1) scored as an open-loop signal on the paired benchmark swarms, and (2) handed to IPOPT as
the initial guess of the infinite-swarm OCP (``solve_ocp(task, ensemble="quadrature",
initial_guess=...)``, the task's default weights). If IPOPT from the policy's inputs reaches the
OCP's own optimum, the policy sits on a slope (or a saddle) of the exact objective, not in a
separate basin; if it stays near the policy's value, the policy found a local minimum of the
objective itself, and a better learner must search globally, not follow gradients further.
A third start, the policy's speeds with the turn rate set to exactly 0, stays on the mirror-symmetric
manifold of a symmetric task (the gradient along antisymmetric turns is zero there).

Run:
    python benchmarks/rl_cold_basin.py --label default-recheck --seed 0
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from momentctl import tasks  # noqa: E402
from momentctl.controls import ControlSignal  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def recorded_inputs(path: Path, label: str, task: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The recorded per-decision inputs ``(u / u_max, v / v_max)`` of one run, shapes (20,), (20,)."""
    with open(path) as fh:
        for line in fh:
            d = json.loads(line)
            if d.get("label") == label and d.get("task") == task and d.get("seed") == seed and "u_over_umax" in d:
                return np.asarray(d["u_over_umax"], float), np.asarray(d["v_over_vmax"], float)
    raise ValueError(f"no run with label={label!r}, task={task!r}, seed={seed} and recorded inputs in {path}")


def held_signal(task, u_frac: np.ndarray, v_frac: np.ndarray) -> ControlSignal:
    """Per-decision fractions of the bounds held over equal blocks of the task's grid."""
    k = task.n_steps // len(u_frac)
    u = np.repeat(u_frac * task.u_max, k)
    v = np.repeat(v_frac * task.v_max, k)
    return ControlSignal(task.times, u, v)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["circle-to-circle", "line-to-cluster", "cluster-to-two-clusters"])
    p.add_argument("--label", default="default-recheck")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jsonl", type=Path, default=RESULTS / "rl_cold.jsonl")
    p.add_argument("--robots", type=int, default=10_000)
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--eval-seed", type=int, default=123)
    a = p.parse_args(argv)

    from momentctl.ocp import solve_ocp
    from momentctl.rl.evaluate import evaluate_on_swarm

    def w2(sig) -> float:
        return evaluate_on_swarm(sig, task, n_robots=a.robots, n_episodes=a.episodes, seed=a.eval_seed).mean_w2

    for name in a.tasks:
        task = tasks.get(name)
        try:
            uf, vf = recorded_inputs(a.jsonl, a.label, name, a.seed)
        except ValueError as e:
            print("SKIP", e)
            continue
        policy = held_signal(task, uf, vf)
        straight = held_signal(task, np.zeros_like(uf), vf)
        ocp = solve_ocp(task, ensemble="quadrature", seed=0)
        row = {"task": name, "label": a.label, "seed": a.seed, "ocp_default": {"objective": ocp.objective, "w2": w2(ocp.controls),
                                                                             "status": ocp.status}}
        for key, guess in (("policy", policy), ("straight", straight)):
            sol = solve_ocp(task, ensemble="quadrature", seed=0, initial_guess=guess)
            row[key] = {"w2_guess": w2(guess), "objective": sol.objective, "w2": w2(sol.controls), "status": sol.status,
                        "iterations": sol.iterations, "max_abs_u_over_umax": float(np.abs(sol.controls.u).max() / task.u_max)}
        print("RESULT", json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
