"""A two-level zig in HEADING-LEVEL actions (env_kwargs heading_action): how the cold reward ranks it (issue 11).

On the cold default's grid (20 decisions of 10 steps), the policy's actions of a zig are two constant heading
levels: ``a_0 = +phi / H`` for the first ``--switch`` decisions, ``-phi / H`` after, and one constant speed
action ``s`` (turning while driving, unlike ``rl_cold_zig.py``'s turns in place). For each ``phi`` the best ``s``
(bounded scalar minimization of the log error ratio over [0.005, 1]) is kept. Prints the infinite swarm's final RKHS error ratio (the cold reward pays its ``-log``) and the
episode return, for the task's design swarm (exact quadrature), no training.

    python benchmarks/rl_heading_action_zig.py circle-to-circle line-to-cluster [--turn-first] [--two-speeds]
    python benchmarks/rl_heading_action_zig.py circle-to-circle --in-place
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from momentctl import tasks  # noqa: E402
from momentctl.moments import rkhs_sq_error  # noqa: E402
from momentctl.rl.env import MomentLatentEnv  # noqa: E402


def final_ratio(task, H: float, phi: float, s, switch: int, turn_first: bool = False, stand=()) -> float:
    """``s``: one speed action, or one per leg ``(s1, s2)``; speed 0 at the decisions in ``stand``."""
    s1, s2 = np.broadcast_to(np.asarray(s, dtype=float), (2,))
    env = MomentLatentEnv(task, n_tracked=1, action_repeat=10, heading_action={"level": H, "turn_first": turn_first},
                          reward_on="swarm")
    env.reset(seed=0)
    for d in range(env.n_decisions):
        speed = 0.0 if d in stand else (s1 if d < switch else s2)
        _, _, _, _, info = env.step(np.array([(phi if d < switch else -phi) / H, speed]))
    e0 = float(rkhs_sq_error(task.initial_moments(env.order), env.target_moments, env.order))
    return info["swarm_rkhs_error"] / e0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("tasks", nargs="*", default=["circle-to-circle", "line-to-cluster"])
    p.add_argument("--level", type=float, default=np.pi / 2, help="H (rad)")
    p.add_argument("--switch", type=int, default=10, help="decisions at +phi before the switch to -phi")
    p.add_argument("--turn-first", action="store_true", help="heading_action turn_first: turn in place, then drive")
    p.add_argument("--two-speeds", action="store_true",
                   help="one speed action per leg (Nelder-Mead from the best single speed) instead of one in all")
    p.add_argument("--in-place", action="store_true",
                   help="rl_cold_zig.py's legs: speed 0 at decisions 0, 10, 11 (the turns, made standing), the second "
                        "leg's speed 9/8 of the first's (equal leg lengths), one speed optimized")
    a = p.parse_args()
    if a.in_place:
        from scipy.optimize import minimize_scalar

        for name in a.tasks:
            task = tasks.get(name)
            for phi in (0.0, 0.4, 0.86):
                def f(s):
                    return np.log(final_ratio(task, a.level, phi, (s, 9 * s / 8), 10, False, (0, 10, 11)))

                res = minimize_scalar(f, bounds=(0.005, 1.0), method="bounded", options={"xatol": 1e-5})
                print(f"{name} in place: phi {phi:.2f}  speed action {res.x:.4f}  final error ratio "
                      f"{np.exp(res.fun):.2e} (-log {-res.fun:.1f})", flush=True)
        return
    from scipy.optimize import minimize_scalar

    for name in a.tasks:
        task = tasks.get(name)
        for phi in (0.0, 0.2, 0.4, 0.6, 0.7, 0.8, 0.9, 1.0, 1.2):
            res = minimize_scalar(lambda s: np.log(final_ratio(task, a.level, phi, s, a.switch, a.turn_first)), bounds=(0.005, 1.0),
                                  method="bounded", options={"xatol": 1e-4})
            r, best = float(np.exp(res.fun)), f"{res.x:.4f}"
            if a.two_speeds:
                from scipy.optimize import minimize

                res = minimize(lambda s: np.log(final_ratio(task, a.level, phi, np.clip(s, 0, 1), a.switch, a.turn_first)),
                               [res.x, res.x], method="Nelder-Mead", options={"xatol": 1e-6, "fatol": 1e-4, "maxfev": 400})
                r, best = float(np.exp(res.fun)), f"{res.x[0]:.4f}, {res.x[1]:.4f}"
            print(f"{name}{' turn first' if a.turn_first else ''}: phi {phi:.2f}  best speed action(s) {best}  final error ratio {r:.2e} "
                  f"(-log {-np.log(r):.1f})", flush=True)


if __name__ == "__main__":
    main()
