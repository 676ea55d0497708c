"""Benchmark of momentctl.sim3d: speed (real-time factor) and physics-vs-kinematics fidelity.

Runs the paper's Sec. V-C experiment: 10 TurtleBot3 Burgers, wheel radii 0.033 m x beta with
beta ~ U[0.8, 1.2], replaying open loop the optimal controls of circle-to-circle and
line-to-cluster (momentctl.ocp, infinite-swarm OCP; cached as JSON next to the results), with
and without robot-robot contacts, over several seeds; optionally a closed-loop PPO model.
Prints and writes a markdown table and the figures (Figs. 6-7 analogues).

    .venv/bin/python benchmarks/bench_sim3d.py [--seeds 5] [--ppo TASK=PATH.zip ...] [--quick]

Timings are wall-clock on a shared machine: read the real-time factors as rough, and the
kinematic/physics ratio (measured side by side in one process) as the comparable number.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

import momentctl.sim3d as s3  # noqa: E402
from momentctl import tasks  # noqa: E402
from momentctl._io import atomic_open  # noqa: E402
from momentctl.controls import ControlSignal  # noqa: E402
from momentctl.simulate import simulate  # noqa: E402
from momentctl.sim3d.render import save_snapshot, snapshot_figure  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
TASKS = ("circle-to-circle", "line-to-cluster")
FIGS = {"circle-to-circle": "sim3d_fig6_circle_to_circle", "line-to-cluster": "sim3d_fig7_line_to_cluster"}


def controls_for(name: str) -> ControlSignal:
    """The task's infinite-swarm OCP controls, solved once and cached as JSON."""
    path = RESULTS / f"sim3d_controls_{name}.json"
    if path.exists():
        return ControlSignal.load(path)
    from momentctl.ocp import solve_ocp

    t0 = time.perf_counter()
    sol = solve_ocp(name)
    print(f"  solved OCP for {name} in {time.perf_counter() - t0:.1f} s ({sol.status})", flush=True)
    sig = ControlSignal(sol.controls.times, sol.controls.u, sol.controls.v,
                        {**sol.controls.metadata, "controller": "momentctl.ocp.solve_ocp (defaults)", "task": name})
    sig.save(path)
    return sig


def speed(reps: int) -> list[str]:
    task = tasks.get("circle-to-circle")
    sig = controls_for(task.name)
    rows = ["| robots | task | physics steps | wall s (best of %d) | real-time factor | kinematic s | physics / kinematic |" % reps,
            "|---:|---|---:|---:|---:|---:|---:|"]
    cases = [(1, task), (10, task), (30, task), (10, tasks.get("line-to-cluster"))]
    for n, t in cases:
        s = sig if t.name == task.name else controls_for(t.name)
        r = s3.place_robots(t.swarm, n, np.random.default_rng(0))
        walls, kins = [], []
        for _ in range(reps):
            res = s3.replay(r, s)
            walls.append(res.wall_time)
            t0 = time.perf_counter()
            simulate(r.states, r.beta, res.applied)
            kins.append(time.perf_counter() - t0)
        w, k = min(walls), min(kins)
        rows.append(f"| {n} | {t.name} | {res.physics_steps} | {w:.2f} | {res.robot_seconds / w:.0f}x | {k:.4f} | {w / k:.0f} |")
        print(rows[-1], flush=True)
    return rows


def fmt(vals, p=3):
    vals = np.asarray(vals, dtype=float)
    return f"{vals.mean():.{p}g}" if vals.size == 1 else f"{vals.mean():.{p}g} ± {vals.std(ddof=1):.2g}"


def fidelity(seeds: int, ppo: dict[str, str]) -> tuple[list[str], dict]:
    rows = ["| task | controller | robot contacts | seeds | final RMS gap phys-kin (m) | RKHS err physics | RKHS err kinematic | "
            "W2 physics | W2 kinematic | W2 floor (10 robots) | contact onsets (physics) | close approaches kin / phys | "
            "saturated steps |",
            "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    keep = {}
    runs = [(name, "OCP (open loop)", contacts) for name in TASKS for contacts in (True, False)]
    runs += [(name, "PPO (closed loop)", True) for name in ppo]
    for name, ctrl, contacts in runs:
        task = tasks.get(name)
        recs = []
        for seed in range(seeds):
            rng = np.random.default_rng(seed)
            r = s3.place_robots(task.swarm, 10, rng)
            if ctrl.startswith("OCP"):
                res = s3.replay(r, controls_for(name), robot_contacts=contacts)
            else:
                from momentctl.rl import PPOController

                res = s3.run_policy(task, r, PPOController.load(ppo[name]), np.random.default_rng(100 + seed))
            dev = s3.compare_kinematic(res, task, np.random.default_rng(1000 + seed))
            recs.append(dev)
            if seed == 0:
                keep[(name, ctrl, contacts)] = (res, dev)
        g = lambda f: [f(d) for d in recs]  # noqa: E731
        rows.append(
            f"| {name} | {ctrl} | {'on' if contacts else 'off (ghosts)'} | {seeds} | {fmt(g(lambda d: d.rms_final_m))} | "
            f"{fmt(g(lambda d: d.rkhs_physics))} | {fmt(g(lambda d: d.rkhs_kinematic))} | "
            f"{fmt(g(lambda d: d.w2_physics.value))} | {fmt(g(lambda d: d.w2_kinematic.value))} | "
            f"{fmt(g(lambda d: d.w2_physics.floor))} | {fmt(g(lambda d: d.contact_onsets))} | "
            f"{fmt(g(lambda d: d.collisions_kinematic.count))} / {fmt(g(lambda d: d.collisions_physics.count))} | "
            f"{int(sum(g(lambda d: d.n_saturated)))} |")
        print(rows[-1], flush=True)
    return rows, keep


def figures(keep: dict) -> list[str]:
    lines = []
    for (name, ctrl, contacts), (res, dev) in keep.items():
        stem = FIGS[name] + ("" if ctrl.startswith("OCP") else "_ppo") + ("" if contacts else "_ghosts")
        fig, backend = snapshot_figure(res, tasks.get(name), kinematic=dev.kinematic_trajectory,
                                       title=f"{name}: {ctrl}, robot contacts {'on' if contacts else 'off'}, seed 0")
        path = RESULTS / f"{stem}.png"
        save_snapshot(fig, path)
        lines.append(f"- `{path.name}` ({path.stat().st_size // 1024} KB, renderer {backend}): {name}, {ctrl}, "
                     f"contacts {'on' if contacts else 'off'}")
        print(lines[-1], flush=True)
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--reps", type=int, default=3, help="timing repetitions (best kept)")
    ap.add_argument("--ppo", action="append", default=[], metavar="TASK=PATH", help="closed-loop PPO model per task")
    ap.add_argument("--quick", action="store_true", help="1 seed, 1 repetition")
    ap.add_argument("--out", type=Path, default=RESULTS / "sim3d.md")
    a = ap.parse_args(argv)
    if a.quick:
        a.seeds, a.reps = 1, 1
    ppo = dict(s.split("=", 1) for s in a.ppo)
    t0 = time.perf_counter()
    print("speed", flush=True)
    sp = speed(a.reps)
    print("fidelity", flush=True)
    fi, keep = fidelity(a.seeds, ppo)
    print("figures", flush=True)
    figs = figures(keep)
    sc = s3.DEFAULT_SCALE
    text = "\n".join([
        "# sim3d: TurtleBot3 Burger swarms in MuJoCo (paper Sec. V-C)",
        "",
        f"Generated by `.venv/bin/python benchmarks/bench_sim3d.py --seeds {a.seeds}"
        + "".join(f" --ppo {k}={v}" for k, v in ppo.items()) + f"` in {time.perf_counter() - t0:.0f} s "
        f"(mujoco {__import__('mujoco').__version__}, 2-core machine shared with other jobs: wall times are noisy).",
        "",
        f"Scale: 1 pattern unit = {sc.length:g} m, 1 time unit = {sc.time:g} s (T = 10 -> {10 * sc.time:g} s on the robots, "
        f"tau = 0.05 -> {0.05 * sc.time:g} s command period); physics step 5 ms. Robots placed evenly on the initial "
        "curve (`place_robots`, 0.2 m apart on the line), beta ~ U[0.8, 1.2] by seed. Controls: the infinite-swarm "
        "OCP (`momentctl.ocp.solve_ocp` defaults), cached in `sim3d_controls_<task>.json`.",
        "",
        "## Speed",
        "",
        *sp,
        "",
        "## Final metrics, physics vs kinematic model (same robots, same applied controls)",
        "",
        "Mean ± sd over seeds. RKHS error `||m_hat(T) - m_F||_H^2` at the task's order; W2 of the 10 final positions "
        "to the target (mean over 20 target draws, the same draws for physics and kinematics), floor = W2 between two "
        "10-samples of the target. Close approaches: `count_collisions` onsets at d_min = 0.2 m (0.1 units). "
        "Contact onsets: robot pairs coming into physical contact in MuJoCo. 'off (ghosts)': robot-robot "
        "contacts disabled, everything else identical.",
        "",
        *fi,
        "",
        "## Reading",
        "",
        "- Without robot-robot contacts (ghost rows) the physics reproduces eq. (1): wheel speeds from the nominal "
        "radius plus rolling wheels of radius 0.033 beta give final gaps of millimetres (circle-to-circle) to about "
        "2 cm after ~20 m of looping paths (line-to-cluster), and the same RKHS error and W2 as the kinematic model.",
        "- Circle-to-circle: the robots stay > 1 m apart, never touch, and the physics run equals the kinematic one "
        "(contacts on or off), open loop (OCP) and closed loop (PPO observing the simulated robots).",
        "- Line-to-cluster: 10 Burgers 0.2 m apart on the line. The OCP starts by reversing while turning, and robots "
        "with different beta run into each other within the first command periods (the kinematic model itself has "
        "centres within 0.2 m several times per run). With contacts, the open-loop replay then diverges: collisions "
        "turn the robots, and every later command drives them in the wrong direction (final gap ~20 m RMS, W2 ~10 vs "
        "~0.6 kinematic). The infinite-swarm controls are collision-blind; closing the loop on the physical swarm, or a "
        "plan with a separation term on the real robots, is needed.",
        "- The PPO row uses a quickly trained model (OCP warm start + 3200 PPO steps, `sim3d_ppo_circle-to-circle.zip`); "
        "it shows the closed loop running on the physics, not a tuned learner.",
        "- Speed: 10 robots run at well above 20x real time without contacts; contact-rich runs (line-to-cluster "
        "pile-ups, box-box contacts) cost about 3x more.",
        "",
        "## Figures",
        "",
        *figs,
        "",
    ])
    with atomic_open(a.out, "w") as fh:
        fh.write(text)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
