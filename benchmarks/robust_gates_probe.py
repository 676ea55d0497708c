"""Screening of the law gates of ppo-robust and APG's anchor choice (issue 11, "Robust gates, session 3").

For one task and reading: the OCP-inf (design plan), the ppo-robust warm start's gated labels applied
exactly (no network, 0 PPO steps: the trained policies are within 2 % of them, benchmarks/results/rl.md)
and APG warm-started with 0 iterations (the law-scheduled anchor plans), under each scenario, on the
same swarms (2 episodes of 10^4 robots, evaluation seed 7, exact OT on 2000-point subsamples).
Also prints what the gates decided: the mean over episodes of the final speed gain g and wide weight w,
and the fraction of steps on which they were open, and APG's anchor choice.

    python benchmarks/robust_gates_probe.py line-to-cluster --reading functional --scenarios nominal beta-skewed
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from momentctl import tasks  # noqa: E402
from momentctl.compare.scenarios import get as get_scenario  # noqa: E402
from momentctl.controllers import run_closed_loop  # noqa: E402
from momentctl.metrics import wasserstein2  # noqa: E402
from momentctl.ocp import solve_ocp  # noqa: E402


class ExactGated:
    """The robust warm start's plan-gate labels applied exactly (the ``"plans"`` residual of the trained policy)."""

    def __init__(self, task, base, wide, shifted=None, shift_means=None, evidence=True, mean_gate=True, warp=True):
        self.task, self.base, self.wide, self.shifted, self.shift_means = task, base, wide, shifted, shift_means
        self.evidence, self.mean_gate, self.warp = evidence, mean_gate, warp
        self.log = []

    def reset(self, task, rng):
        self.tracker, self.steps = None, []
        self.log.append(self.steps)

    def act(self, step, t, pos):
        from momentctl.rl.env import plan_gates, scale_actions
        from momentctl.rl.law import LawTracker, tracker_kwargs
        from momentctl.rl.robust import plan_labels

        task = self.task
        if self.tracker is None:
            self.tracker = LawTracker(task.swarm.beta, task.tau, **tracker_kwargs(task, self.evidence))
            f = self.tracker.reset(pos[None])
        else:
            f = self.tracker.update(np.array([self.last[0]]), np.array([self.last[1]]), pos[None])
        # (the trained policy's labels: fitted for n_tracked = 30, whatever the loop tracks)
        a = plan_labels(f, task.swarm.beta, 30, tested=self.evidence, shift_means=self.shift_means,
                        mean_gate=self.mean_gate)[0]
        g, w = plan_gates(a)
        self.steps.append((float(g), float(w)))
        from momentctl.rl.robust import decision_step

        warp = decision_step(task) if self.evidence and self.warp else None
        u, v = scale_actions(a, task.u_max, task.v_max, self.base, step, "plans", self.wide, shifted=self.shifted,
                             warp_from=warp)
        self.last = (float(u), float(v))
        return self.last


class LoggedAPG:
    def __init__(self, ctrl):
        self.c, self.log = ctrl, []

    def reset(self, task, rng):
        self.c.reset(task, rng)
        self.steps = []
        self.log.append(self.steps)

    def act(self, step, t, pos):
        import torch

        uv = self.c.act(step, t, pos)
        net = self.c.net
        if net.anchor_features.shape[0] and self.c._filter is not None:
            f = torch.as_tensor(self.c._filter.law_features()[0, :2])
            cand = torch.cat([torch.zeros_like(net.anchor_features[:1]), net.anchor_features])
            score = -0.5 * (((f - cand) / net.anchor_scale) ** 2).sum(-1)
            score[0] += net.design_log_odds
            self.steps.append(int(score.argmax()))
        return uv


def w2_of(task, controller, loop_kwargs, seed=7):
    out = []
    for e in range(2):
        robots = task.swarm.sample(10_000, np.random.default_rng([seed, e, 0]))
        r = run_closed_loop(task, robots, controller, np.random.default_rng([seed, e, 1]), **loop_kwargs)
        out.append(wasserstein2(r.trajectory[-1, :, :2], task.target, np.random.default_rng([seed, e, 2]), n=2000).value)
    return float(np.mean(out))


def features(task, names, base, B=100, steps=(3, 10, 199)):
    """The filter's law features on B episodes of 30 robots (all tracked; tracked-5: 5) driven by the design plan."""
    from momentctl.controllers import run_closed_loop
    from momentctl.identification import OnlineBetaFilter
    from momentctl.rl.robust import gates

    for name in names:
        sc = get_scenario(name)
        t = task.with_(swarm=sc.eval_swarm(task.swarm))
        lk = sc.loop_kwargs(30)
        n = lk["n_tracked"]
        rng = np.random.default_rng(0)
        trajs = []
        for _ in range(B):
            robots = t.swarm.sample(n, rng)
            r = run_closed_loop(t, robots, base, rng, **lk)
            P = r.trajectory[:, :, :2]
            if lk["measurement_noise"] > 0:
                P = P + lk["measurement_noise"] * rng.standard_normal(P.shape)
            trajs.append(P)
        P = np.stack(trajs, 1)  # (N + 1, B, n, 2)
        f = OnlineBetaFilter.for_task(task)
        f.reset(P[0])
        for l in range(task.n_steps):
            f.update(np.full(B, base.u[l]), np.full(B, base.v[l]), P[l + 1])
            if l + 1 in steps:
                F = f.law_features()
                g, w = gates(F, task.swarm.beta, 30)  # session 2: raw features, labels fitted for 30 robots
                from momentctl.rl.robust import evidence_features

                ge, we = gates(evidence_features(F, task.swarm.beta, n), task.swarm.beta, 30, tested=True)
                print(f"FEAT {task.name} [{task.reading}] {name} after {l + 1}: f mean {F.mean(0).round(2).tolist()} std "
                      f"{F.std(0).round(2).tolist()} sigma {np.nanmedian(f.sigma):.2g} post.std/s0 "
                      f"{np.median(f.std) / f.s0:.2f} | gates open (raw, session 2): g {np.mean(g != 1):.2f} w {np.mean(w > 0):.2f}"
                      f" | evidence gates open: g {np.mean(ge != 1):.2f} w {np.mean(we > 0):.2f}",
                      flush=True)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("task")
    p.add_argument("--reading", default="independent", choices=("independent", "functional"))
    p.add_argument("--scenarios", nargs="+", default=["nominal", "beta-skewed", "beta-wide"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-apg", action="store_true")
    p.add_argument("--no-gated", action="store_true")
    p.add_argument("--old-gates", action="store_true", help="also the session-2 gates (raw features, prefix 3)")
    p.add_argument("--compare-warp", action="store_true", help="also the gated labels with the plain (unwarped) gain")
    p.add_argument("--shifted", action="store_true", help="functional reading: the shifted plans for a shifted mean")
    p.add_argument("--speed-gain", action="store_true", help="functional reading: the speed gain for a shifted mean")
    p.add_argument("--features", action="store_true", help="only the filter's features and gate decisions")
    a = p.parse_args(argv)
    from momentctl.rl.randomization import DomainRandomization
    from momentctl.rl import robust

    task = tasks.get(a.task, reading=a.reading)
    sol = solve_ocp(task, ensemble="quadrature", seed=a.seed)
    base = sol.controls.clipped(task.u_max, task.v_max)
    if a.features:
        features(task, a.scenarios, base)
        return
    ctrls = {"ocp": base}
    if a.old_gates:
        _, wide3 = robust.wide_plan(task, base, DomainRandomization(), seed=a.seed)
        ctrls["gated-old"] = ExactGated(task, base, wide3, evidence=False)
    if not a.no_gated:
        rnd = DomainRandomization()
        _, wide = robust.wide_plan(task, base, rnd, seed=a.seed, prefix=robust.decision_step(task))
        shifted = means = None
        if task.reading == "functional" and a.shifted:
            shifted = robust.shifted_plans(task, base, rnd, seed=a.seed, prefix=robust.decision_step(task))
            means = tuple(law.center for law in robust.shifted_laws(task.swarm.beta, rnd))
        # (the functional default, train.DEFAULTS["robust_functional_mean"] = "design": no mean correction)
        ctrls["gated"] = ExactGated(task, base, wide, shifted, means,
                                    mean_gate=task.reading != "functional" or a.shifted or a.speed_gain)
    if a.compare_warp:
        ctrls["gated-nowarp"] = ExactGated(task, base, wide, warp=False)
    if not a.no_apg:
        from momentctl.apg import train_apg

        ctrls["apg0"] = LoggedAPG(train_apg(task, 0, warm_start=sol, seed=a.seed))
    tag = f"{a.task} [{a.reading}] seed {a.seed}"
    for name in a.scenarios:
        sc = get_scenario(name)
        t = task.with_(swarm=sc.eval_swarm(task.swarm))
        res, info = {}, []
        for lab, c in ctrls.items():
            if hasattr(c, "log"):
                c.log.clear()
            res[lab] = w2_of(t, c, sc.loop_kwargs(30))
            if lab.startswith("gated"):
                G = np.array(c.log)  # (episodes, steps, 2)
                info.append(f"gated final g {G[:, -1, 0].mean():.3f} w {G[:, -1, 1].mean():.2f}, steps open: "
                            f"g {np.mean(G[..., 0] != 1):.2f} w {np.mean(G[..., 1] > 0):.2f}")
            if lab == "apg0" and c.log and c.log[0]:
                A = np.array(c.log)
                info.append("apg anchor share " + str(np.round([np.mean(A == k) for k in range(A.max() + 1)], 2).tolist()))
        print(f"RESULT {tag} {name} " + " ".join(f"{k}={v:.4f}" for k, v in res.items()) + " | " + "; ".join(info),
              flush=True)


if __name__ == "__main__":
    main()
