"""Diagnostics of one moment-latent PPO training (issue 11): what the learner sees and does.

Prints, per rollout (sampled): the critic's explained variance and RMS value error, the scale
of returns and advantages, the policy's std, the fraction of saturated actions and the mean
action; then the deterministic evaluations (infinite swarm's final RKHS ratio) and the W2 of
the trained policy on fresh swarms of 10^4 robots (2 episodes), and, for a warm start, the
OCP's and the policy's W2 under robustness scenarios (same swarms for both).

Run (one line per measurement of benchmarks/results/rl.md):
    python benchmarks/rl_probe.py cluster-to-two-clusters 50000 '{"config": "paper"}'
    python benchmarks/rl_probe.py cluster-to-two-clusters 200000 '{}'
    python benchmarks/rl_probe.py line-to-cluster 200000 '{"randomize": true}' --warm --scenarios beta-skewed beta-wide
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from momentctl import tasks  # noqa: E402


def _diag_callback():
    from stable_baselines3.common.callbacks import BaseCallback

    class Diag(BaseCallback):
        def __init__(self):
            super().__init__()
            self.rows, self.acts = [], []

        def _on_step(self):
            a = self.locals.get("actions")
            if a is not None:
                self.acts.append(np.asarray(a).copy())
            return True

        def _on_rollout_end(self):
            # name_to_value still holds the previous update's values (SB3 dumps after the rollout).
            v = dict(self.model.logger.name_to_value)
            A = np.concatenate(self.acts) if self.acts else np.zeros((1, 2))
            self.acts = []
            buf = self.model.rollout_buffer
            self.rows.append({"t": self.num_timesteps, "explained_var": v.get("train/explained_variance"),
                              "std": v.get("train/std"), "ret_mean": float(buf.returns.mean()),
                              "ret_std": float(buf.returns.std()), "adv_std": float(buf.advantages.std()),
                              "value_rmse": float(np.sqrt(np.mean((buf.returns - buf.values) ** 2))),
                              "saturated": float(np.mean(np.abs(A) >= 1)), "mean_action": A.mean(0).round(3).tolist()})

    return Diag()


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("task")
    p.add_argument("steps", type=int)
    p.add_argument("kwargs", nargs="?", default="{}", help="train_ppo keyword arguments as JSON")
    p.add_argument("--warm", action="store_true", help="warm start from the infinite-swarm OCP (solve_ocp, quadrature)")
    p.add_argument("--scenarios", nargs="*", default=[])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--oracle-gain", action="store_true",
                   help="with --warm --scenarios: also score the OCP inputs scaled by 1 / E[beta] of each scenario's law "
                        "(what a perfect relative correction of a shifted mean could reach)")
    p.add_argument("--eval-seed", type=int, default=123, help="seed of the evaluation swarms (paired across runs)")
    p.add_argument("--reading", default="independent", choices=("independent", "functional"),
                   help="beta/position coupling of the task (tasks.get(name, reading=...))")
    p.add_argument("--save", default=None, help="write the trained controller archive here")
    p.add_argument("--train-only", action="store_true", help="with --save: stop after training (evaluate later with --load)")
    p.add_argument("--load", default=None, help="skip training: evaluate this controller archive (steps and kwargs ignored)")
    a = p.parse_args(argv)
    import torch

    from momentctl.rl import train_ppo
    from momentctl.rl.evaluate import evaluate_on_swarm

    torch.set_num_threads(1)
    task = tasks.get(a.task, reading=a.reading)
    kw = json.loads(a.kwargs)
    sol = None
    if a.warm:
        from momentctl.ocp import solve_ocp

        sol = solve_ocp(task, ensemble="quadrature", seed=a.seed).controls
        kw["warm_start"] = sol
    d = _diag_callback()
    t0 = time.perf_counter()
    if a.steps == 0:  # --warm --scenarios with 0 steps: score the OCP (and the oracle) only
        _scenarios(a, task, sol, None)
        return
    if a.load:
        from momentctl.rl import PPOController

        ctrl = PPOController.load(a.load, task)
        wall = float(ctrl.history.get("wall_s", 0.0))
        d.rows = []
    else:
        ctrl = train_ppo(task, a.steps, seed=a.seed, progress_bar=False, callback=d, **kw)
        wall = time.perf_counter() - t0
    if a.save:
        ctrl.save(a.save)
        if a.train_only:
            print(f"TRAINED {a.task} [{a.reading}] seed {a.seed} {a.steps} {a.kwargs} train_wall={wall:.1f}s "
                  f"selected={ctrl.history.get('selected')} -> {a.save}")
            return
    for r in d.rows[:: max(1, len(d.rows) // 8)]:
        print(r)
    if "bc" in ctrl.history:
        print("warm-start fit", {k: round(v, 6) for k, v in ctrl.history["bc"].items()})
    ev = ctrl.history["evals"]
    print("evals", [(e["timesteps"], round(e["swarm_final_ratio"], 4)) for e in ev[:: max(1, len(ev) // 12)]],
          "selected", ctrl.history.get("selected"))
    s = evaluate_on_swarm(ctrl, task, n_robots=10_000, n_episodes=2, seed=a.eval_seed)
    s_ocp = evaluate_on_swarm(sol, task, n_robots=10_000, n_episodes=2, seed=a.eval_seed) if sol is not None else None
    ocp_txt = "" if s_ocp is None else f" (ocp W2={s_ocp.mean_w2:.4f})"
    print(f"RESULT {a.task} [{a.reading}] {a.steps} {a.kwargs} nominal W2={s.mean_w2:.4f}{ocp_txt} rkhs={s.mean_rkhs_ratio:.3g} "
          f"train_wall={wall:.1f}s timing={ {k: round(v, 1) for k, v in ctrl.history.get('timing', {}).items()} }")
    _scenarios(a, task, sol, ctrl)


def _scenarios(a, task, sol, ctrl) -> None:
    """W2 of the OCP (and oracle) and the policy under each scenario, on the same swarms."""
    if not a.scenarios:
        return
    from momentctl.compare.scenarios import get as get_scenario
    from momentctl.controllers import run_closed_loop
    from momentctl.metrics import wasserstein2

    for name in a.scenarios:
        sc = get_scenario(name)
        t = task.with_(swarm=sc.eval_swarm(task.swarm))
        res = {}
        cands = [("ocp", sol), ("ppo", ctrl)]
        if a.oracle_gain and sol is not None:
            from momentctl.controls import ControlSignal

            m = float(t.swarm.beta.mean())
            cands.append((f"ocp/E[beta]={m:.4f}", ControlSignal(sol.times, sol.u / m, sol.v / m)))
        for lab, c in cands:
            if c is None:
                continue
            w2 = []
            for e in range(2):  # the same swarms, tracked sets and noise for both controllers
                robots = t.swarm.sample(10_000, np.random.default_rng([a.eval_seed, e, 0]))
                r = run_closed_loop(t, robots, c, np.random.default_rng([a.eval_seed, e, 1]), **sc.loop_kwargs(30))
                w2.append(wasserstein2(r.trajectory[-1, :, :2], t.target, np.random.default_rng([a.eval_seed, e, 2]),
                                       n=2000).value)
            res[lab] = float(np.mean(w2))
        print(f"RESULT {a.task} [{a.reading}] {name} " + " ".join(f"{k}={v:.4f}" for k, v in res.items()))


if __name__ == "__main__":
    main()
