"""A hand-made zig maneuver on circle-to-circle: is the straight drive a saddle of the cold reward? (issue 11)

Open-loop inputs on the cold default's decision grid (blocks of 10 steps held): turn in place by ``phi``
(block 0), drive (blocks 1-9), turn by ``-2 phi`` (blocks 10-11), drive (blocks 12-19); the two legs'
length ``a = D / (2 E[beta cos(beta phi)])`` puts the infinite swarm's mean on the target (D = 1, design law).
Prints the infinite swarm's final RKHS error ratio (the quantity whose ``-log`` the cold default's
potential reward pays) and W2 on the paired benchmark swarms (2 x 10^4 robots, evaluation seed 123, as
benchmarks/rl_cold.py), and the OCP-inf's.

    python benchmarks/rl_cold_zig.py
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from momentctl import tasks  # noqa: E402
from momentctl.controls import ControlSignal  # noqa: E402
from momentctl.moments import rkhs_sq_error  # noqa: E402
from momentctl.ocp import solve_ocp  # noqa: E402
from momentctl.rl.env import predicted_moments  # noqa: E402
from momentctl.rl.evaluate import evaluate_on_swarm  # noqa: E402


def zig(task, ens, phi: float, D: float = 1.0) -> ControlSignal:
    N, tau = task.n_steps, task.tau
    u, v = np.zeros(N), np.zeros(N)
    u[0:10] = phi / (10 * tau)
    u[100:120] = -2 * phi / (20 * tau)
    a = D / (2 * float(np.sum(ens.weights * ens.beta * np.cos(ens.beta * phi))))
    v[10:100] = a / (90 * tau)
    v[120:200] = a / (80 * tau)
    return ControlSignal(task.times, u, v)


def main() -> None:
    t = tasks.get("circle-to-circle")
    ens = t.swarm.quadrature(16)
    e0 = float(rkhs_sq_error(t.initial_moments(), t.target_moments(), t.order))

    def score(s, name):
        m = predicted_moments(ens, s, t, t.order)[-1]
        r = float(rkhs_sq_error(m, t.target_moments(), t.order)) / e0
        w = evaluate_on_swarm(s, t, n_robots=10_000, n_episodes=2, seed=123).mean_w2
        print(f"{name}: swarm final error ratio {r:.2e} (-log {-np.log(r):.1f}), W2 {w:.4f}, "
              f"max |u|/u_max {np.abs(s.u).max() / t.u_max:.2f}, max v/v_max {np.abs(s.v).max() / t.v_max:.2f}", flush=True)

    score(solve_ocp(t, ensemble="quadrature", seed=0).controls, "OCP-inf")
    for phi in (0.0, 0.2, 0.4, 0.6, 0.8, 0.86, 0.9, 1.0):
        score(zig(t, ens, phi), f"zig phi = {phi:.2f}")


if __name__ == "__main__":
    main()
