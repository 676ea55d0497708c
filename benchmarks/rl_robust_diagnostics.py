"""Diagnostics behind the robust warm PPO of issue 11 (benchmarks/results/rl.md, "Robust warm PPO, this session").

All W2 on 2 episodes of 10^4 fresh robots (exact OT on 2000-point subsamples), the same swarms
for every controller (streams ``default_rng([7, e, 0 | 1 | 2])``).

    python benchmarks/rl_robust_diagnostics.py oracle TASK      # OCP solved for each scenario's TRUE law, open loop
    python benchmarks/rl_robust_diagnostics.py library TASK     # are the OCPs of the family's laws one smooth family?
    python benchmarks/rl_robust_diagnostics.py features TASK    # online filter's law features over time (200 tracked sets)
    python benchmarks/rl_robust_diagnostics.py prefix TASK      # design plan for k steps, then the wide law's plan
    python benchmarks/rl_robust_diagnostics.py exact TASK       # the gated labels applied exactly (no network)
    python benchmarks/rl_robust_diagnostics.py candidates TASK  # beta-skewed: W2 of each candidate correction plan

``--reading functional`` for the functional reading.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from momentctl import tasks  # noqa: E402
from momentctl.compare.scenarios import get as get_scenario  # noqa: E402
from momentctl.controllers import run_closed_loop  # noqa: E402
from momentctl.controls import ControlSignal  # noqa: E402
from momentctl.metrics import wasserstein2  # noqa: E402
from momentctl.ocp import solve_ocp  # noqa: E402


def _w2(task, controller, loop_kwargs=None, seed=7):
    out = []
    for e in range(2):
        robots = task.swarm.sample(10_000, np.random.default_rng([seed, e, 0]))
        r = run_closed_loop(task, robots, controller, np.random.default_rng([seed, e, 1]), **(loop_kwargs or {}))
        out.append(wasserstein2(r.trajectory[-1, :, :2], task.target, np.random.default_rng([seed, e, 2]), n=2000).value)
    return float(np.mean(out))


def _scenario(task, name):
    if name == "nominal":
        return task, {}
    sc = get_scenario(name)
    return task.with_(swarm=sc.eval_swarm(task.swarm)), sc.loop_kwargs(30)


class ExactGated:
    """The warm start's labels (momentctl.rl.robust.gated_labels) applied exactly, with the online filter."""

    def __init__(self, task, base, wide, zero_features=False):
        self.task, self.base, self.wide, self.zero = task, base, wide, zero_features

    def reset(self, task, rng):
        self.tracker = None

    def act(self, step, t, pos):
        from momentctl.rl.law import LawTracker
        from momentctl.rl.robust import gated_labels

        task = self.task
        if self.tracker is None:
            self.tracker = LawTracker(task.swarm.beta, task.tau)
            f = self.tracker.reset(pos[None])
        else:
            f = self.tracker.update(np.array([self.last[0]]), np.array([self.last[1]]), pos[None])
        if self.zero:
            f = 0 * f
        a = gated_labels(f, np.array([step]), self.base, self.wide, task.swarm.beta, 30, task.u_max, task.v_max)[0]
        self.last = (self.base.u[step] + 2 * a[0] * task.u_max, self.base.v[step] + 2 * a[1] * task.v_max)
        return self.last


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("mode", choices=("oracle", "library", "features", "prefix", "exact", "candidates"))
    p.add_argument("task")
    p.add_argument("--reading", default="independent", choices=("independent", "functional"))
    a = p.parse_args(argv)
    from momentctl.rl.randomization import DomainRandomization, ScaledBeta
    from momentctl.rl.robust import wide_plan

    task = tasks.get(a.task, reading=a.reading)
    sol = solve_ocp(task, ensemble="quadrature", seed=0)
    base = sol.controls.clipped(task.u_max, task.v_max)
    tag = f"{a.task} [{a.reading}]"
    if a.mode == "oracle":
        for name in ("beta-skewed", "beta-wide"):
            t, lk = _scenario(task, name)
            s2 = solve_ocp(t, ensemble="quadrature", seed=0, initial_guess=sol)
            print(f"RESULT {tag} {name} ocp={_w2(t, base, lk):.4f} ocp-for-true-law={_w2(t, s2.controls, lk):.4f}", flush=True)
    elif a.mode == "library":
        def solve(c, h, guess):
            return solve_ocp(task.with_(swarm=replace(task.swarm, beta=ScaledBeta(c, h))), ensemble="quadrature", seed=0,
                             initial_guess=guess)
        nom = solve(1.0, 0.258, sol)
        for c, h in [(0.9, 0.1), (0.9, 0.4), (1.15, 0.1), (1.15, 0.4), (1.0, 0.4)]:
            direct = solve(c, h, sol)
            g = nom
            for s in (1 / 3, 2 / 3, 1.0):  # continuation in the law from the design-like ScaledBeta(1, 0.258)
                g = solve(1.0 + s * (c - 1.0), 0.258 + s * (h - 0.258), g)
            rms = lambda x: (np.sqrt(np.mean(((x.controls.u - base.u) / task.u_max) ** 2)),  # noqa: E731
                             np.sqrt(np.mean(((x.controls.v - base.v) / task.v_max) ** 2)))
            print(f"RESULT {tag} law ScaledBeta({c}, {h}): RMS (u, v) difference from the design plan, in units of the "
                  f"bounds: direct {np.round(rms(direct), 3).tolist()}, continuation {np.round(rms(g), 3).tolist()}",
                  flush=True)
    elif a.mode == "features":
        from momentctl.identification import OnlineBetaFilter
        from momentctl.simulate import unicycle_step

        for name in ("nominal", "beta-skewed", "beta-wide"):
            t, _ = _scenario(task, name)
            B = 200
            rng = np.random.default_rng(0)
            R = [t.swarm.sample(30, rng) for _ in range(B)]
            s, b = np.stack([r.states for r in R]), np.stack([r.beta for r in R])
            f = OnlineBetaFilter(task.swarm.beta, task.tau)
            f.reset(s[..., :2])
            for l in range(task.n_steps):
                s = unicycle_step(s, b, base.u[l], base.v[l], task.tau)
                f.update(np.full(B, base.u[l]), np.full(B, base.v[l]), s[..., :2])
                if l in (1, 2, 3, 40, task.n_steps - 1):
                    F = f.law_features()
                    print(f"RESULT {tag} {name} after {l + 1} updates: features mean {F.mean(0).round(2).tolist()} "
                          f"std {F.std(0).round(2).tolist()}", flush=True)
    elif a.mode == "prefix":
        t, lk = _scenario(task, "beta-wide")
        _, full = wide_plan(task, base, DomainRandomization(), prefix=0)
        for k in (0, 1, 2, 3, 5):
            c = ControlSignal(task.times, np.r_[base.u[:k], full.u[k:]], np.r_[base.v[:k], full.v[k:]])
            print(f"RESULT {tag} beta-wide: design plan for {k} steps then the wide law's plan W2={_w2(t, c, lk):.4f}", flush=True)
        from momentctl.rl.robust import WIDE_PREFIX, decision_step

        for k in (WIDE_PREFIX, decision_step(task)):  # session 2's prefix, session 3's decision step
            _, rp = wide_plan(task, base, DomainRandomization(), prefix=k)
            print(f"RESULT {tag} beta-wide: wide plan re-planned after {k} design steps W2={_w2(t, rp, lk):.4f}", flush=True)
    elif a.mode == "candidates":
        from momentctl.distributions import Uniform
        from momentctl.mpc import plan_for_law
        from momentctl.rl.robust import WIDE_PREFIX, design_moments

        t, lk = _scenario(task, "beta-skewed")
        mu0, s0 = design_moments(task.swarm.beta)
        x, w = t.swarm.beta.quadrature(64)
        m1 = float(w @ x)
        s1 = float(np.sqrt(w @ (x - m1) ** 2))
        print(f"RESULT {tag} beta-skewed law mean {m1:.4f} std {s1:.4f} (design {mu0:.4f}, {s0:.4f}): features "
              f"[{(m1 - mu0) / s0:.2f}, {(s1 - s0) / s0:.2f}]", flush=True)
        h0, h1 = np.sqrt(3) * s0, np.sqrt(3) * s1
        cands = {"design plan": base,
                 "design plan * mu0/mean (speed gain, true mean)": ControlSignal(task.times, base.u * mu0 / m1, base.v * mu0 / m1)}
        for lab, law in [("true law", t.swarm.beta), ("Uniform(true mean, true std)", Uniform(m1 - h1, m1 + h1)),
                         ("Uniform(true mean, design std)", Uniform(m1 - h0, m1 + h0)),
                         ("ScaledBeta(true mean, true std)", ScaledBeta(m1, np.sqrt(5) * s1))]:
            for k in (0, WIDE_PREFIX):
                cands[f"plan_for_law({lab}, prefix {k})"] = plan_for_law(task, law, base, k, initial_guess=base)
        for lab, c in cands.items():
            print(f"RESULT {tag} beta-skewed {lab}: W2={_w2(t, c, lk):.4f}", flush=True)
    else:
        _, wide = wide_plan(task, base, DomainRandomization())
        for name in ("nominal", "beta-skewed", "beta-wide"):
            t, lk = _scenario(task, name)
            print(f"RESULT {tag} {name} ocp={_w2(t, base, lk):.4f} exact-gated={_w2(t, ExactGated(task, base, wide), lk):.4f}",
                  flush=True)


if __name__ == "__main__":
    main()
