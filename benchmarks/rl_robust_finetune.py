"""Does PPO add anything to the law gate? Robust PPO with larger steps on top of the exact gate (issue 11, session 6).

Since session 6 the robust policy is the law gate computed exactly plus a residual network that starts at 0
(``momentctl.rl.gated_policy``), so "the gate alone" is the same policy with ``learning_rate=0``. This trains
``PPO(200_000, warm_start=ocp, randomize=True, learning_rate=LR, log_std_init=S, bc_coef=C)`` for each
``LR:S:C`` given and scores it with the gate alone and the infinite-swarm OCP on the scoreboard's swarms of one
seed (10^4 robots; ``compare`` pairs the swarms across controllers).

    python benchmarks/rl_robust_finetune.py --reading functional --task line-to-cluster --seed 0 3e-5:-3.5:1 1e-4:-2.5:0 3e-4:-2.5:0
    python benchmarks/rl_robust_finetune.py --reading functional --task line-to-cluster --seed 0 --last 3e-4:-2.5:0 1e-3:-1.5:0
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
    p.add_argument("settings", nargs="+", help="LR:LOG_STD:BC_COEF")
    p.add_argument("--task", default="line-to-cluster")
    p.add_argument("--reading", default="functional", choices=("independent", "functional"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--robots", type=int, default=10_000)
    p.add_argument("--scenarios", nargs="+", default=["nominal", "beta-skewed", "beta-wide"])
    p.add_argument("--last", action="store_true", help="keep the final policy (select_best=False) instead of the best evaluation's")
    a = p.parse_args(argv)
    task = tasks.get(a.task, reading=a.reading)
    ocp = OCPController("quadrature")
    ctrls = [ocp, PPO(200_000, warm_start=ocp, randomize=True, name="gate", learning_rate=0.0, bc_coef=0.0,
                      progress_bar=False)]
    for s in a.settings:
        lr, ls, bc = (float(x) for x in s.split(":"))
        ctrls.append(PPO(200_000, warm_start=ocp, randomize=True, name=f"lr{lr:g}_std{ls:g}_bc{bc:g}", learning_rate=lr,
                         log_std_init=ls, bc_coef=bc, progress_bar=False, select_best=not a.last))
    res = compare(task, ctrls, n_eval=a.robots, seeds=(a.seed,), scenarios=a.scenarios, bound=False,
                  progress=False, executor="serial")
    t = res.table
    print(t.pivot_table(index="controller", columns="scenario", values="w2", sort=False).round(4).to_string())


if __name__ == "__main__":
    main()
