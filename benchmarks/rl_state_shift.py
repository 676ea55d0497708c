"""Does a state-feature policy with the control-variate moments use its feedback? (issue 11, cold PPO, session 4)

Trains, cold, at 200k steps and one seed: the OPEN-LOOP ``observe_state="nodes"`` policy and the FEEDBACK
``"nodes+cv"`` policy with the two-sided heading curriculum (rl.md, "Cold PPO, session 4"), then scores both
in closed loop (2 x 10^4 fresh robots, evaluation seed 123, paired) under the design beta law U(0.8, 1.2) and
under laws the policies were not trained on (beta-slow U(0.7, 1.1), beta-fast U(0.9, 1.3)). An open-loop
policy replays the same inputs whatever the robots do; a feedback policy can correct.

    python benchmarks/rl_state_shift.py --tasks circle-to-circle cluster-to-two-clusters --seed 0
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import replace
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from momentctl import tasks  # noqa: E402
from momentctl.distributions import Uniform  # noqa: E402

DEF = {"action_repeat": 10, "reward_on": "swarm", "reward_transform": "log", "potential_gamma": "gamma",
       "terminal_horizon": True}
VARIANTS = {
    "st-nodes (open loop)": {"env_kwargs": {**DEF, "observe_state": "nodes"}},
    "st-nodes-cv-both (feedback)": {"env_kwargs": {**DEF, "observe_state": "nodes+cv"},
                                    "heading_curriculum": {"max_offset": 0.9, "anneal_fraction": 0.5, "sign": "both"}},
    "default (feedback)": {},
}
LAWS = {"design U(0.8, 1.2)": None, "slow U(0.7, 1.1)": Uniform(0.7, 1.1), "fast U(0.9, 1.3)": Uniform(0.9, 1.3)}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["circle-to-circle", "cluster-to-two-clusters"])
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    import torch

    from momentctl.rl import train_ppo
    from momentctl.rl.evaluate import evaluate_on_swarm

    torch.set_num_threads(1)
    print("| task | policy | " + " | ".join(LAWS) + " |")
    print("|---|---|" + "---|" * len(LAWS))
    for name in a.tasks:
        task = tasks.get(name)
        for label, kw in VARIANTS.items():
            ctrl = train_ppo(task, 200_000, seed=a.seed, progress_bar=False, **json.loads(json.dumps(kw)))
            cells = []
            for law in LAWS.values():
                test = task if law is None else replace(task, swarm=replace(task.swarm, beta=law))
                cells.append(evaluate_on_swarm(ctrl, test, n_robots=10_000, n_episodes=2, seed=123).mean_w2)
            print(f"| {name} | {label} | " + " | ".join(f"{w:.3f}" for w in cells) + " |", flush=True)


if __name__ == "__main__":
    main()
