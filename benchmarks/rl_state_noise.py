"""How noisy is each moment observation of ``observe_state``? (issue 11, cold PPO, session 4)

For each task, one open-loop input signal ("aim and drive": turn in place toward the target's
centroid during the first 10 steps, then drive at the constant speed that brings the design
swarm's mean displacement to the centroid distance). Per episode: 10^4 fresh robots, the first
30 tracked (robots are i.i.d.: a uniformly random subset). At t = T/2 and t = T the script
compares, with the true moments of the 10^4 robots, the observation's moment block of

* ``tracked``: the 30 tracked robots' sample moments (today's observation),
* ``cv``: the control variate ``m_hat - m_same + m_pred`` of :mod:`momentctl.rl.state_features`,
* ``prediction``: the design swarm's predicted moments (no robot information),

as RMS over episodes and over the K moment features of the SCALED error
``(m_obs - m_true) / s_k`` (the units the policy sees), and the RMS centroid error (length units).
Column "law": the robots' beta law (the design law, or a shifted one the policy was not designed for:
the feedback observations follow the robots, the prediction does not).

    python benchmarks/rl_state_noise.py --episodes 200
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from momentctl import tasks  # noqa: E402
from momentctl.distributions import Uniform  # noqa: E402
from momentctl.moments import sample_moments  # noqa: E402
from momentctl.rl.env import ObservationScaling  # noqa: E402
from momentctl.rl.state_features import StateSpec, StateTracker  # noqa: E402
from momentctl.simulate import unicycle_step  # noqa: E402


def aim_and_drive(task) -> tuple[np.ndarray, np.ndarray]:
    """Inputs (u, v) of shape (n_steps,): turn toward the target's centroid, then drive there (design mean)."""
    c0, cF = np.asarray(task.initial_moments(1)), np.asarray(task.target_moments(1))
    d = cF - c0
    theta0 = float(task.swarm.heading.value)
    phi = float(np.angle(np.exp(1j * (np.arctan2(d[1], d[0]) - theta0))))
    N, tau = task.n_steps, task.tau
    u, v = np.zeros(N), np.zeros(N)
    u[:10] = phi / (10 * tau)
    b, w = task.swarm.beta.quadrature(16)
    # Mean displacement after the turn: E[beta e^{i beta phi}] v T' along the aimed direction.
    gain = abs(np.sum(w * b * np.exp(1j * (b - 1.0) * phi)))
    v[10:] = np.linalg.norm(d) / (gain * (N - 10) * tau)
    return u, v


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["circle-to-circle", "line-to-cluster", "cluster-to-two-clusters"])
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--robots", type=int, default=10_000)
    p.add_argument("--tracked", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    print("| task | law | t / T | RMS scaled error: tracked | cv | prediction | RMS centroid error: tracked | cv | prediction |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in a.tasks:
        task = tasks.get(name)
        scaling = ObservationScaling.for_task(task)
        u, v = aim_and_drive(task)
        for law_name, law in (("design U(0.8, 1.2)", task.swarm.beta), ("shifted U(0.9, 1.3)", Uniform(0.9, 1.3))):
            swarm = replace(task.swarm, beta=law)
            rng = np.random.default_rng(a.seed)
            checkpoints = {task.n_steps // 2: [], task.n_steps: []}
            for _ in range(a.episodes):  # episodes, not robots
                robots = swarm.sample(a.robots, rng)
                states, beta = robots.states.copy(), robots.beta
                tr = StateTracker(StateSpec("sensitivity", "cv"), task, 1)
                tr.reset(states[None, : a.tracked, :2])
                for l in range(task.n_steps):  # time steps
                    states = unicycle_step(states, beta, float(u[l]), float(v[l]), task.tau)
                    tr.step(float(u[l]), float(v[l]), task.tau)
                    if l + 1 in checkpoints:
                        true = sample_moments(states[:, :2], task.order)
                        trk = sample_moments(states[None, : a.tracked, :2], task.order)[0]
                        cv = tr.moment_block(states[None, : a.tracked, :2])[0]
                        pred = tr.predicted_moments()[0]
                        checkpoints[l + 1].append(np.stack([trk, cv, pred]) - true)
            for step, errs in checkpoints.items():
                e = np.array(errs)  # (episodes, 3, K)
                scaled = np.sqrt(np.mean((e / scaling.scale) ** 2, axis=(0, 2)))
                cen = np.sqrt(np.mean(e[..., :2] ** 2 * 2, axis=0).mean(axis=-1))  # centroid = moments (1,0), (0,1)
                print(f"| {name} | {law_name} | {step / task.n_steps:.1f} | " + " | ".join(f"{x:.3f}" for x in scaled)
                      + " | " + " | ".join(f"{x:.4f}" for x in cen) + " |", flush=True)


if __name__ == "__main__":
    main()
