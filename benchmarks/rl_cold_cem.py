"""Cross-entropy search on the cold policy's decision grid: does a non-gradient search leave translate-and-stop? (issue 11)

The cold default decides every 10 simulator steps (20 decisions per 200-step episode) and is rewarded by the
infinite swarm's final RKHS error (a potential on its log). This script searches OPEN-LOOP decision sequences
(20 x (u, v) in [-1, 1]^2, held 10 steps each) by the cross-entropy method on exactly that objective: each
candidate is one episode of the design swarm's quadrature ensemble (16 nodes), so a population of P over I
iterations spends P x I episodes = P x I x 200 simulator steps of the 200k-step budget. Reports the best
sequence's final error ratio per iteration and its W2 on the paired benchmark swarms (2 x 10^4 robots,
evaluation seed 123, as benchmarks/rl_cold.py), beside the OCP-inf's.

    python benchmarks/rl_cold_cem.py --tasks line-to-cluster circle-to-circle cluster-to-two-clusters --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from momentctl import tasks  # noqa: E402
from momentctl.controls import ControlSignal  # noqa: E402
from momentctl.moments import rkhs_sq_error  # noqa: E402
from momentctl.simulate import unicycle_step  # noqa: E402

HOLD = 10


def signals(task, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalized decisions ``(P, D, 2)`` -> physical per-step inputs ``(P, N)`` each (held ``HOLD`` steps)."""
    a = np.clip(a, -1.0, 1.0)
    u = np.repeat(a[..., 0], HOLD, axis=1)[:, : task.n_steps] * task.u_max
    v = np.repeat(a[..., 1], HOLD, axis=1)[:, : task.n_steps] * task.v_max
    return u, v


def final_error_ratio(task, ens, a: np.ndarray) -> np.ndarray:
    """Infinite-swarm final RKHS error / initial error of each candidate ``(P, D, 2)`` -> ``(P,)`` (batched rollouts)."""
    u, v = signals(task, a)
    P = a.shape[0]
    states = np.broadcast_to(ens.states0, (P,) + ens.states0.shape).copy()
    for k in range(task.n_steps):  # a loop over time steps; candidates and nodes are array rows
        states = unicycle_step(states, ens.beta, u[:, k, None], v[:, k, None], task.tau)
    m = ens.moments(states[..., :2], task.order)
    e0 = float(rkhs_sq_error(task.initial_moments(), task.target_moments(), task.order))
    return rkhs_sq_error(m, task.target_moments(), task.order) / e0


def cem(task, rng: np.random.Generator, population: int = 50, elites: int = 10, iterations: int = 20,
        std0: float = 0.5, smoothing: float = 0.3, min_std: float = 0.05):
    """Cross-entropy method on the log final error ratio; returns (best decisions (D, 2), per-iteration best ratios)."""
    D = -(-task.n_steps // HOLD)
    ens = task.swarm.quadrature(16)
    mean, std = np.zeros((D, 2)), np.full((D, 2), std0)
    best, best_r, curve = None, np.inf, []
    for _ in range(iterations):
        a = np.clip(mean + std * rng.standard_normal((population, D, 2)), -1.0, 1.0)
        r = final_error_ratio(task, ens, a)
        order = np.argsort(r)
        if r[order[0]] < best_r:
            best, best_r = a[order[0]].copy(), float(r[order[0]])
        el = a[order[:elites]]
        mean = (1 - smoothing) * el.mean(0) + smoothing * mean
        std = np.maximum((1 - smoothing) * el.std(0) + smoothing * std, min_std)
        curve.append(best_r)
    return best, curve


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["line-to-cluster"])
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--population", type=int, default=50)
    p.add_argument("--elites", type=int, default=10)
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--std0", type=float, default=0.5)
    p.add_argument("--no-w2", action="store_true", help="skip the 10^4-robot W2")
    a = p.parse_args(argv)
    from momentctl.ocp import solve_ocp
    from momentctl.rl.evaluate import evaluate_on_swarm

    for tn in a.tasks:
        task = tasks.get(tn)
        ens = task.swarm.quadrature(16)
        sol = solve_ocp(task, ensemble="quadrature", seed=0)
        # The OCP's inputs averaged over each decision's block: the OCP on the cold policy's grid.
        a_ocp = np.stack([sol.controls.u / task.u_max, sol.controls.v / task.v_max], -1)
        D = -(-task.n_steps // HOLD)
        held = np.stack([a_ocp[d * HOLD:(d + 1) * HOLD].mean(0) for d in range(D)])[None]
        ocp_r = float(final_error_ratio(task, ens, held)[0])
        line = f"{tn}: OCP-inf held on the grid (block means): ratio {ocp_r:.2e}"
        if not a.no_w2:
            hu, hv = signals(task, held)
            line += (f", W2 {evaluate_on_swarm(ControlSignal(task.times, hu[0], hv[0]), task, n_robots=10_000, n_episodes=2, seed=123).mean_w2:.4f}"
                     f"; OCP-inf itself W2 {evaluate_on_swarm(sol.controls, task, n_robots=10_000, n_episodes=2, seed=123).mean_w2:.4f}")
        print(line, flush=True)
        for s in a.seeds:
            t0 = time.perf_counter()
            best, curve = cem(task, np.random.default_rng(s), a.population, a.elites, a.iterations, a.std0)
            dt = time.perf_counter() - t0
            episodes = a.population * a.iterations
            u, v = signals(task, best[None])
            line = (f"  seed {s}: {episodes} episodes ({episodes * task.n_steps} steps), {dt:.1f} s, best ratio per 5 it "
                    f"{' '.join(f'{c:.2e}' for c in curve[4::5])}")
            if not a.no_w2:
                sig = ControlSignal(task.times, u[0], v[0])
                line += f", W2 {evaluate_on_swarm(sig, task, n_robots=10_000, n_episodes=2, seed=123).mean_w2:.4f}"
            print(line, flush=True)


if __name__ == "__main__":
    main()
