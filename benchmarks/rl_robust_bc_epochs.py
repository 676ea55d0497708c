"""Cloning passes of the law-gated robust warm start vs W2 on one scoreboard swarm (issue 11, session 5).

``compare`` on the scoreboard's own swarms of one seed (beta-wide and beta-skewed scenarios, 10^4 robots): the
infinite-swarm OCP and ``PPO(200_000, warm_start=ocp, randomize=True, bc_epochs=E)`` for each E given.

Run (benchmarks/results/rl.md, "Session 5", 4.):
    python benchmarks/rl_robust_bc_epochs.py --reading functional --task line-to-cluster --seed 2 20 40 60
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from momentctl import tasks  # noqa: E402
from momentctl.compare import PPO, OCPController, compare  # noqa: E402


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("epochs", nargs="+", type=int, help="bc_epochs values")
    p.add_argument("--task", default="line-to-cluster")
    p.add_argument("--reading", default="functional", choices=("independent", "functional"))
    p.add_argument("--seed", type=int, default=2)
    p.add_argument("--robots", type=int, default=10_000)
    a = p.parse_args(argv)
    task = tasks.get(a.task, reading=a.reading)
    ocp = OCPController("quadrature")
    ctrls = [ocp] + [PPO(200_000, warm_start=ocp, randomize=True, name=f"bc{e}", bc_epochs=e, progress_bar=False)
                     for e in a.epochs]
    res = compare(task, ctrls, n_eval=a.robots, seeds=(a.seed,), scenarios=["beta-wide", "beta-skewed"], bound=False,
                  progress=False, executor="serial")
    print(res.table[["controller", "scenario", "seed", "w2"]].to_string(index=False))


if __name__ == "__main__":
    main()
