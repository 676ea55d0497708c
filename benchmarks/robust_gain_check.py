"""Does the mean gate's speed gain help on the training family's shifted laws? (issue 11, session 6)

For each task and reading: the infinite swarm (16-node quadrature) of the randomization family's slower and faster
laws (``robust.shifted_laws``: what the training episodes' mean shifts look like, NOT the comparison's scenarios)
driven by the design OCP plan, and by the same plan with the mean gate's warped speed gain from the decision step on
(the gate's label for the law's exact mean). Prints the final squared RKHS errors and their ratio (< 1: the gain
helps). A per-task choice of ``robust_functional_mean`` by this model check was the question.

    python benchmarks/robust_gain_check.py
"""

from __future__ import annotations

import os
import sys
from dataclasses import replace
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from momentctl import tasks  # noqa: E402
from momentctl.moments import rkhs_sq_error  # noqa: E402
from momentctl.ocp import solve_ocp  # noqa: E402
from momentctl.rl.env import scale_actions  # noqa: E402
from momentctl.rl.randomization import as_randomization  # noqa: E402
from momentctl.rl.robust import decision_step, design_moments, labels_from_moments, shifted_laws  # noqa: E402
from momentctl.simulate import unicycle_step  # noqa: E402


def main() -> None:
    rand = as_randomization(True)
    for tn in ["line-to-cluster", "cluster-to-two-clusters", "line-to-rectangle", "circle-to-circle"]:
        for reading in ["functional", "independent"]:
            task = tasks.get(tn, reading=reading)
            sol = solve_ocp(task, ensemble="quadrature", seed=0); base = sol.controls
            mu0, s0 = design_moments(task.swarm.beta); K = decision_step(task)
            out = []
            laws = list(shifted_laws(task.swarm.beta, rand))
            for law in laws:
                ens = replace(task.swarm, beta=law).quadrature(16)
                m_law = float(ens.weights @ ens.beta)
                f0 = (m_law - mu0) / s0
                res = []
                for gain in (False, True):
                    s = ens.states0.copy()
                    for k in range(task.n_steps):  # time steps; the nodes are array rows
                        a = labels_from_moments(np.array([f0 if (gain and k >= K) else 0.0, 0.0, 1.0]), mu0, s0, 30, tested=True)
                        u, v = scale_actions(a, task.u_max, task.v_max, base, k, "plans", base, warp_from=K)
                        s = unicycle_step(s, ens.beta, float(u), float(v), task.tau)
                    res.append(float(rkhs_sq_error(ens.moments(s[:, :2], task.order), task.target_moments(), task.order)))
                out.append(f"law mean {m_law:.3f}: design {res[0]:.3e} gain {res[1]:.3e} ({res[1]/res[0]:.2f}x)")
            print(tn, reading, " | ".join(out), flush=True)


if __name__ == "__main__":
    main()
