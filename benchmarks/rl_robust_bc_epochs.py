"""Cloning passes of the law-gated robust warm start vs W2 on one scoreboard swarm (issue 11, session 5).

``compare`` on the scoreboard's own swarms of one seed (beta-wide and beta-skewed scenarios, 10^4 robots): the
infinite-swarm OCP and ``PPO(200_000, warm_start=ocp, randomize=True, bc_epochs=E)`` for each E given. With the
gate inside the policy (the default since session 6) E is the critic's passes only; ``--config cloned-gate`` is the
regressed actor of sessions 2-5 (E passes for the actor and for each critic fit).

``--batch-size`` / ``--lr`` set the cloning minibatch and Adam step of every ``behaviour_clone`` call of the
training (a measurement: patched into ``momentctl.rl.train`` for this process; the library's defaults are 512 / 1e-3).

Run (benchmarks/results/rl.md, "Session 5", 4.-5., with ``--config cloned-gate``; "Session 6", 3.):
    python benchmarks/rl_robust_bc_epochs.py --config cloned-gate --reading functional --task line-to-cluster --seed 2 20 40 60
    python benchmarks/rl_robust_bc_epochs.py --config cloned-gate --reading functional --task line-to-cluster --seed 2 --batch-size 2048 --lr 2e-3 60
    python benchmarks/rl_robust_bc_epochs.py --reading functional --task line-to-cluster --seed 2 20 60
    python benchmarks/rl_robust_bc_epochs.py --reading independent --task cluster-to-two-clusters --seed 0 20 60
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
    p.add_argument("--batch-size", type=int, default=None, help="cloning minibatch (default: the library's, 512)")
    p.add_argument("--lr", type=float, default=None, help="cloning Adam step (default: the library's, 1e-3)")
    p.add_argument("--config", default="default", help="train_ppo config (cloned-gate: the regressed actor of sessions 2-5)")
    a = p.parse_args(argv)
    if a.batch_size is not None or a.lr is not None:
        import functools

        import momentctl.rl.train as train_mod

        kw = {k: v for k, v in (("batch_size", a.batch_size), ("learning_rate", a.lr)) if v is not None}
        train_mod.behaviour_clone = functools.partial(train_mod.behaviour_clone, **kw)
    task = tasks.get(a.task, reading=a.reading)
    ocp = OCPController("quadrature")
    ctrls = [ocp] + [PPO(200_000, warm_start=ocp, randomize=True, name=f"bc{e}", bc_epochs=e, progress_bar=False,
                         config=a.config)
                     for e in a.epochs]
    res = compare(task, ctrls, n_eval=a.robots, seeds=(a.seed,), scenarios=["beta-wide", "beta-skewed"], bound=False,
                  progress=False, executor="serial")
    t = res.table
    print(t[["controller", "scenario", "seed", "w2", "compute_time"]].to_string(index=False))


if __name__ == "__main__":
    main()
