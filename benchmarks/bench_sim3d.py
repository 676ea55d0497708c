"""Benchmark of momentctl.sim3d: speed (real-time factor) and physics-vs-kinematics fidelity.

Runs the paper's Sec. V-C experiment: 10 TurtleBot3 Burgers, wheel radii 0.033 m x beta with
beta ~ U[0.8, 1.2], replaying open loop the optimal controls of circle-to-circle and
line-to-cluster (momentctl.ocp, infinite-swarm OCP; cached as JSON next to the results), with
and without robot-robot contacts, over several seeds; then line-to-cluster on the roomy scale
(4 m, 40 s per unit) with the infinite-swarm controls and with momentctl.sim3d.plan_separated's
plan for each seed's robots (cached per seed); optionally a closed-loop PPO model.
Prints and writes a markdown table and the figures (Figs. 6-7 analogues).

    .venv/bin/python benchmarks/bench_sim3d.py [--seeds 5] [--ppo TASK=PATH.zip ...] [--quick]
    .venv/bin/python benchmarks/bench_sim3d.py --closed-loop [--seeds 5]   # -> results/sim3d_closed_loop.md
    .venv/bin/python benchmarks/bench_sim3d.py --separation-study          # -> results/sim3d_separation.md

``--separation-study``: why the separated plan stopped at IPOPT's iteration cap and what makes it
converge (line-to-cluster, 10 robots, seed 0, roomy scale): the OCP's weights and warm starts tried.

``--closed-loop``: the adaptive MPC in the loop on the physics (line-to-cluster, roomy scale, 10
Burgers whose wheels are drawn from the beta-skewed law while every plan assumes the task's law):
the collision-separated plan (``plan_separated``, timed, IPOPT status) replayed open loop vs the
same plan as the first plan of ``AdaptiveMPCPolicy`` closed loop on the simulated robots.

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
from momentctl.sim3d.render import save_snapshot, snapshot_figure  # noqa: E402
from momentctl.simulate import simulate  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
TASKS = ("circle-to-circle", "line-to-cluster")
FIGS = {"circle-to-circle": "sim3d_fig6_circle_to_circle", "line-to-cluster": "sim3d_fig7_line_to_cluster"}
SEPARATED = "OCP + separation on the robots (open loop)"


def separated_for(name: str, seed: int, robots) -> ControlSignal:
    """plan_separated's controls for one seed's robots (roomy scale), solved once and cached as JSON."""
    path = RESULTS / f"sim3d_controls_{name}_separated_seed{seed}.json"
    if path.exists():
        return ControlSignal.load(path)
    from momentctl.sim3d.plan import plan_separated

    p = plan_separated(tasks.get(name), robots, initial_guess=controls_for(name))
    print(
        f"  separated plan seed {seed}: {p.status} after {p.iterations} iterations, {p.solve_time:.0f} s, "
        f"min distance {p.min_distance_initial_m:.3f} -> {p.min_distance_m:.3f} m",
        flush=True,
    )
    p.controls.save(path)
    return p.controls


def controls_for(name: str) -> ControlSignal:
    """The task's infinite-swarm OCP controls, solved once and cached as JSON."""
    path = RESULTS / f"sim3d_controls_{name}.json"
    if path.exists():
        return ControlSignal.load(path)
    from momentctl.ocp import solve_ocp

    t0 = time.perf_counter()
    sol = solve_ocp(name)
    print(f"  solved OCP for {name} in {time.perf_counter() - t0:.1f} s ({sol.status})", flush=True)
    sig = ControlSignal(
        sol.controls.times,
        sol.controls.u,
        sol.controls.v,
        {**sol.controls.metadata, "controller": "momentctl.ocp.solve_ocp (defaults)", "task": name},
    )
    sig.save(path)
    return sig


def speed(reps: int) -> list[str]:
    task = tasks.get("circle-to-circle")
    sig = controls_for(task.name)
    rows = [
        "| robots | task | physics steps | wall s (best of %d) | real-time factor | kinematic s | physics / kinematic |"
        % reps,
        "|---:|---|---:|---:|---:|---:|---:|",
    ]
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
        rows.append(
            f"| {n} | {t.name} | {res.physics_steps} | {w:.2f} | {res.robot_seconds / w:.0f}x | {k:.4f} | {w / k:.0f} |"
        )
        print(rows[-1], flush=True)
    return rows


def fmt(vals, p=3):
    vals = np.asarray(vals, dtype=float)
    return f"{vals.mean():.{p}g}" if vals.size == 1 else f"{vals.mean():.{p}g} ± {vals.std(ddof=1):.2g}"


def _runs(ppo: dict[str, str]) -> list[tuple]:
    from momentctl.sim3d.plan import ROOMY_SCALE

    dflt = s3.DEFAULT_SCALE
    runs = [(name, "OCP (open loop)", contacts, dflt) for name in TASKS for contacts in (True, False)]
    runs += [("line-to-cluster", "OCP (open loop)", True, ROOMY_SCALE)]
    runs += [("line-to-cluster", SEPARATED, contacts, ROOMY_SCALE) for contacts in (True, False)]
    runs += [("circle-to-circle", "OCP (open loop)", True, ROOMY_SCALE)]
    runs += [(name, "PPO (closed loop)", True, dflt) for name in ppo]
    return runs


def _label(run) -> str:
    name, ctrl, contacts, sc = run
    return f"{name} | {ctrl} | {sc.length:g}, {sc.time:g} | {'on' if contacts else 'off (ghosts)'}"


def fidelity(seeds: int, ppo: dict[str, str], only: set[int] | None = None) -> tuple[list[str], dict]:
    """Rows of the fidelity table; with ``only``, just those runs are (re)computed and the others
    are taken from the row cache ``sim3d_rows.json`` (so the table can be built in chunks)."""
    import json

    cache_path = RESULTS / "sim3d_rows.json"
    cache = json.loads(cache_path.read_text()) if cache_path.exists() else {}
    from momentctl.sim3d.plan import min_separation

    rows = [
        "| task | controller | scale (m, s per unit) | robot contacts | seeds | final RMS gap phys-kin (m) | RKHS err physics | RKHS err kinematic | "
        "W2 physics | W2 kinematic | W2 floor (10 robots) | contact onsets (physics) | close approaches kin / phys | "
        "min centre distance kin / phys (m) | saturated steps |",
        "|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    keep, mine = {}, {}
    for k, run in enumerate(_runs(ppo)):
        name, ctrl, contacts, sc = run
        if only is not None and k not in only:
            rows.append(cache.get(_label(run), f"| {_label(run)} | (not run) |"))
            continue
        task = tasks.get(name)
        recs, kins, phys = [], [], []
        for seed in range(seeds):
            rng = np.random.default_rng(seed)
            r = s3.place_robots(task.swarm, 10, rng, scale=sc)
            if ctrl == SEPARATED:
                res = s3.replay(r, separated_for(name, seed, r), scale=sc, robot_contacts=contacts)
            elif ctrl.startswith("OCP"):
                res = s3.replay(r, controls_for(name), scale=sc, robot_contacts=contacts)
            else:
                from momentctl.rl import PPOController

                res = s3.run_policy(task, r, PPOController.load(ppo[name]), np.random.default_rng(100 + seed))
            dev = s3.compare_kinematic(res, task, np.random.default_rng(1000 + seed))
            recs.append(dev)
            kins.append(dev.kinematic_trajectory)
            phys.append(res.trajectory)
            if seed == 0:
                keep[(name, ctrl, contacts, sc)] = (res, dev)
        g = lambda f: [f(d) for d in recs]  # noqa: E731
        rows.append(
            f"| {name} | {ctrl} | {sc.length:g}, {sc.time:g} | {'on' if contacts else 'off (ghosts)'} | {seeds} | {fmt(g(lambda d: d.rms_final_m))} | "
            f"{fmt(g(lambda d: d.rkhs_physics))} | {fmt(g(lambda d: d.rkhs_kinematic))} | "
            f"{fmt(g(lambda d: d.w2_physics.value))} | {fmt(g(lambda d: d.w2_kinematic.value))} | "
            f"{fmt(g(lambda d: d.w2_physics.floor))} | {fmt(g(lambda d: d.contact_onsets))} | "
            f"{fmt(g(lambda d: d.collisions_kinematic.count))} / {fmt(g(lambda d: d.collisions_physics.count))} | "
            f"{fmt([min_separation(k)[0] * sc.length for k in kins])} / {fmt([min_separation(p)[0] * sc.length for p in phys])} | "
            f"{int(sum(g(lambda d: d.n_saturated)))} |"
        )
        print(rows[-1], flush=True)
        mine[_label(run)] = rows[-1]
        if ctrl == SEPARATED and contacts:  # the goal, seed by seed
            mine["_goal"] = [
                f"| {k} | {d.contact_onsets} | {d.rms_final_m:.4f} | {d.w2_physics.value:.4f} | "
                f"{d.w2_kinematic.value:.4f} | {d.w2_physics.value / d.w2_kinematic.value:.3f} |"
                for k, d in enumerate(recs)
            ]
        cache = json.loads(cache_path.read_text()) if cache_path.exists() else {}  # another chunk may have written
        cache.update(mine)
        cache_path.write_text(json.dumps(cache, indent=1))
    return rows, keep


def figures(keep: dict) -> list[str]:
    lines = []
    for (name, ctrl, contacts, sc), (res, dev) in keep.items():
        stem = (
            FIGS[name]
            + ("" if ctrl.startswith("OCP") else "_ppo")
            + ("_separated" if ctrl == SEPARATED else "")
            + ("" if sc == s3.DEFAULT_SCALE else f"_{sc.length:g}m")
            + ("" if contacts else "_ghosts")
        )
        fig, backend = snapshot_figure(
            res,
            tasks.get(name),
            kinematic=dev.kinematic_trajectory,
            title=f"{name}: {ctrl}, {sc.length:g} m / {sc.time:g} s per unit, "
            f"robot contacts {'on' if contacts else 'off'}, seed 0",
        )
        path = RESULTS / f"{stem}.png"
        save_snapshot(fig, path)
        lines.append(
            f"- `{path.name}` ({path.stat().st_size // 1024} KB, renderer {backend}): {name}, {ctrl}, "
            f"{sc.length:g} m / {sc.time:g} s per unit, contacts {'on' if contacts else 'off'}"
        )
        print(lines[-1], flush=True)
    return lines


def diagnosis(seeds: int) -> list[str]:
    """Kinematic model only: where line-to-cluster's infinite-swarm controls bring robots together."""
    from momentctl.sim3d.plan import ROOMY_SCALE, min_separation

    task, sig = tasks.get("line-to-cluster"), controls_for("line-to-cluster")
    rows = [
        "| scale (m, s per unit) | start spacing (m) | min centre distance (m) | step of it | pairs ever < 0.2 m | "
        "of which line neighbours | first step < 0.2 m | beta gap of those pairs |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for sc in (s3.DEFAULT_SCALE, ROOMY_SCALE):
        acc = {k: [] for k in ("sp", "dmin", "step", "pairs", "nb", "first", "db")}
        for seed in range(seeds):
            r = s3.place_robots(task.swarm, 10, np.random.default_rng(seed), scale=sc)
            kin = simulate(r.states, r.beta, sig)
            i, j = np.triu_indices(10, 1)
            d = np.linalg.norm(kin[:, i, :2] - kin[:, j, :2], axis=-1) * sc.length
            close = np.flatnonzero((d < s3.ROBOT_SIZE).any(axis=0))
            rank = np.argsort(np.argsort(r.states[:, 0]))
            dm, st, _ = min_separation(kin)
            acc["sp"].append(min_separation(kin[:1])[0] * sc.length)
            acc["dmin"].append(dm * sc.length)
            acc["step"].append(st)
            acc["pairs"].append(close.size)
            acc["nb"].append(int(np.sum(np.abs(rank[i[close]] - rank[j[close]]) == 1)))
            acc["first"].append(int(np.flatnonzero((d < s3.ROBOT_SIZE).any(axis=1)).min()) if close.size else -1)
            acc["db"].extend(np.abs(r.beta[i[close]] - r.beta[j[close]]).tolist())
        rows.append(
            f"| {sc.length:g}, {sc.time:g} | {fmt(acc['sp'])} | {fmt(acc['dmin'])} | {fmt(acc['step'])} | "
            f"{fmt(acc['pairs'])} | {fmt(acc['nb'])} | {fmt(acc['first'])} | {fmt(acc['db'], 2)} |"
        )
        print(rows[-1], flush=True)
    return rows


def _old_speed_table(path: Path) -> list[str]:
    """The speed table of an earlier report (``--no-speed``)."""
    lines = path.read_text().split("\n") if path.exists() else []
    if "## Speed" not in lines:
        return ["(speed table not run)"]
    table = []
    for ln in lines[lines.index("## Speed") + 1 :]:
        if ln.startswith("|"):
            table.append(ln)
        elif table:
            break
    return table or ["(speed table not run)"]


def closed_loop(seeds: int, law: str = "beta-skewed", alpha: float | None = None) -> list[str]:
    """Rows of the closed-loop table (see the module docstring); the same steps as
    ``momentctl sim3d line-to-cluster --controller mpc --separate --length-scale 4 --time-scale 40
    --beta-law beta-skewed --seed k``; ``alpha``: the MPC's law test level
    (``AdaptiveMPCPolicy(law_kwargs={"alpha": alpha})``, default the policy's)."""
    from momentctl.compare.scenarios import get as scenario
    from momentctl.mpc import AdaptiveMPCPolicy
    from momentctl.ocp import solve_ocp
    from momentctl.sim3d.plan import ROOMY_SCALE, min_separation, plan_separated
    from momentctl.swarm import Robots

    task, sc = tasks.get("line-to-cluster"), ROOMY_SCALE
    t0 = time.perf_counter()
    guess = solve_ocp(task).controls
    print(f"  infinite-swarm OCP (the separated plan's warm start) {time.perf_counter() - t0:.1f} s", flush=True)
    head = [
        "| seed | separated plan: IPOPT status | iterations | guesses | plan s | min centre distance kin (m) | "
        "OCP open loop: W2 physics | contact onsets | MPC closed loop: W2 physics | contact onsets | "
        "MPC / OCP W2 | re-plans | MPC compute s | mean beta (actual) |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|",
    ]
    rows, acc = [], []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        design = s3.place_robots(task.swarm, 10, rng, scale=sc)
        actual = Robots(design.states, scenario(law).beta.sample(10, rng))
        p = plan_separated(task, design, scale=sc, initial_guess=guess, allow_unconverged=True)
        ol = s3.replay(actual, p.controls, scale=sc)
        d_ol = s3.compare_kinematic(ol, task, np.random.default_rng(1000 + seed))
        pol = AdaptiveMPCPolicy(p.controls, law_kwargs={} if alpha is None else {"alpha": alpha})
        cl = s3.run_policy(task, actual, pol, np.random.default_rng(100 + seed), n_tracked=10, scale=sc)
        d_cl = s3.compare_kinematic(cl, task, np.random.default_rng(1000 + seed))
        ratio = d_cl.w2_physics.value / d_ol.w2_physics.value
        acts = ", ".join(f"{r.step}:{r.action}" for r in pol.records)
        acc.append(
            (
                p.success,
                p.solve_time,
                d_ol.w2_physics.value,
                ol.contact_onsets,
                d_cl.w2_physics.value,
                cl.contact_onsets,
                ratio,
            )
        )
        rows.append(
            f"| {seed} | {p.status} | {p.iterations} | {p.guesses} | {p.solve_time:.1f} | "
            f"{min_separation(simulate(design.states, design.beta, p.controls))[0] * sc.length:.3f} | "
            f"{d_ol.w2_physics.value:.4f} | {ol.contact_onsets} | {d_cl.w2_physics.value:.4f} | {cl.contact_onsets} | "
            f"{ratio:.3f} | {acts} | {pol.episode_compute_time:.1f} | {actual.beta.mean():.3f} |"
        )
        print(rows[-1], flush=True)
    a = np.array(acc, dtype=float)
    rows.append(
        f"| mean | {int(a[:, 0].sum())} of {len(a)} converged | | | {a[:, 1].mean():.1f} | | {a[:, 2].mean():.4f} | "
        f"{a[:, 3].mean():.1f} | {a[:, 4].mean():.4f} | {a[:, 5].mean():.1f} | {a[:, 4].mean() / a[:, 2].mean():.3f} | | | |"
    )
    return head + rows


def separation_study() -> list[str]:
    """Rows of the separated-plan study (see the module docstring)."""
    from momentctl.metrics import wasserstein2
    from momentctl.ocp import default_initial_guess, solve_ocp
    from momentctl.sim3d.plan import ROOMY_SCALE, min_separation

    task, sc = tasks.get("line-to-cluster"), ROOMY_SCALE
    r = s3.place_robots(task.swarm, 10, np.random.default_rng(0), scale=sc)
    ocp = solve_ocp(task).controls
    rows = [
        "| variant | why tried | IPOPT status | iterations | s | min centre distance (m) | final error | W2 (kinematic) |",
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]

    def run(label, why, guess, max_iter=1000, **w):
        t0 = time.perf_counter()
        sol = solve_ocp(
            task,
            ensemble="samples",
            robots=r,
            initial_guess=guess,
            allow_unconverged=True,
            retries=0,
            weights={"separation": 1e4, "d_min": 0.3 / sc.length, **w},
            solver_options={"max_iter": max_iter},
        )
        kin = simulate(r.states, r.beta, sol.controls)
        w2 = np.mean([wasserstein2(kin[-1, :, :2], task.target, np.random.default_rng(k)).value for k in range(20)])
        rows.append(
            f"| {label} | {why} | {sol.status} | {sol.iterations} | {time.perf_counter() - t0:.1f} | "
            f"{min_separation(kin)[0] * sc.length:.3f} | {sol.terms['final_error']:.4g} | {w2:.4f} |"
        )
        print(rows[-1], flush=True)
        return sol

    run("effort 1e-4 (the OCP's default), OCP guess, 300 iterations", "the former plan", ocp, 300)
    run("effort 1e-4, 1000 iterations", "is it only the cap?", ocp)
    run("effort 1e-3", "some curvature", ocp, effort=1e-3)
    run("effort 1e-2 (plan_separated's weight; its first guess)", "curvature along every control", ocp, effort=1e-2)
    s1 = run("weight 1e2 (stage 1 of a continuation)", "ease the penalty in", ocp, separation=1e2)
    run("weight 1e4 from stage 1 (with multipliers)", "continuation to the full weight", s1)
    s0 = run("no separation (the robots' own OCP)", "does the penalty cause it?", ocp, separation=0.0)
    run("separation from the unseparated plan", "continuation from the unseparated plan", s0.controls)
    run("effort 1e-2, weight 1e5", "harder penalty", ocp, effort=1e-2, separation=1e5)
    run(
        "effort 1e-2, default_initial_guess (plan_separated's fallback)",
        "a guess without crossings",
        default_initial_guess(task),
        effort=1e-2,
    )
    run("running error weight 1", "curvature through the moments", ocp, running=1.0)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--reps", type=int, default=3, help="timing repetitions (best kept)")
    ap.add_argument("--ppo", action="append", default=[], metavar="TASK=PATH", help="closed-loop PPO model per task")
    ap.add_argument("--quick", action="store_true", help="1 seed, 1 repetition")
    ap.add_argument(
        "--rows",
        default=None,
        help="comma-separated fidelity runs to compute (0-based); the others "
        "come from the row cache sim3d_rows.json [default: all]",
    )
    ap.add_argument("--no-speed", action="store_true", help="skip the speed table (keeps the one in --out)")
    ap.add_argument("--out", type=Path, default=RESULTS / "sim3d.md")
    ap.add_argument("--closed-loop", action="store_true", help="only the MPC-in-the-loop table (sim3d_closed_loop.md)")
    ap.add_argument(
        "--mpc-alpha",
        type=float,
        default=None,
        help="--closed-loop: the MPC's KS level for abandoning the design law (sim3d_closed_loop_alpha<A>.md)",
    )
    ap.add_argument(
        "--separation-study", action="store_true", help="only the separated-plan study (sim3d_separation.md)"
    )
    a = ap.parse_args(argv)
    if a.separation_study:
        t0 = time.perf_counter()
        rows = separation_study()
        cmd = " ".join(["benchmarks/bench_sim3d.py", *(argv if argv is not None else sys.argv[1:])])
        text = "\n".join(
            [
                "# sim3d: making the separated plan converge",
                "",
                f"Generated by `.venv/bin/python {cmd}` ({time.perf_counter() - t0:.0f} s; 2-core machine shared with other "
                "jobs: seconds are wall-clock under that load, compare them within this table only).",
                "",
                "line-to-cluster, the 10 robots of seed 0 placed on the roomy scale (4 m, 40 s per unit), "
                "`solve_ocp(ensemble='samples')` on those robots with the pairwise separation penalty (weight 1e4 unless "
                "said, clearance 0.3 m), warm start the infinite-swarm OCP unless said. W2: the robots' kinematic final "
                "positions to the target (mean of 20 target draws).",
                "",
                *rows,
                "",
            ]
        )
        with atomic_open(RESULTS / "sim3d_separation.md", "w") as fh:
            fh.write(text)
        print(f"wrote {RESULTS / 'sim3d_separation.md'}")
        return 0
    if a.closed_loop:
        t0 = time.perf_counter()
        rows = closed_loop(a.seeds, alpha=a.mpc_alpha)
        cmd = " ".join(["benchmarks/bench_sim3d.py", *(argv if argv is not None else sys.argv[1:])])
        text = "\n".join(
            [
                "# sim3d: the adaptive MPC in the loop on MuJoCo Burgers",
                "",
                f"Generated by `.venv/bin/python {cmd}` ({time.perf_counter() - t0:.0f} s; mujoco "
                f"{__import__('mujoco').__version__}; 2-core machine shared with other jobs: the plan times are "
                "wall-clock under that load).",
                "",
                "line-to-cluster, 10 Burgers, roomy scale (4 m, 40 s per unit). Robots placed on the segment "
                "(`place_robots`, beta drawn from the task's law U[0.8, 1.2]: what every plan assumes); their actual wheel "
                "factors redrawn from the beta-skewed law (TruncatedNormal(1.1, 0.08) on [0.8, 1.2]). First plan: "
                "`plan_separated` for the placed robots (clearance 0.3 m, warm start: the infinite-swarm OCP). OCP open "
                "loop: that plan replayed on the actual robots; MPC closed loop: `AdaptiveMPCPolicy(plan)` (its defaults: "
                "re-plan every 40 steps) observing all 10 simulated robots. W2: final positions to the target, mean over "
                "20 target draws, the same draws for both rows of a seed. Goal: MPC W2 <= 0.75 x OCP W2, 0 contact "
                "onsets, separated plan converged in <= 30 s."
                + (
                    ""
                    if a.mpc_alpha is None
                    else f" MPC law test level alpha = {a.mpc_alpha:g} (the policy's default: 0.05)."
                ),
                "",
                *rows,
                "",
            ]
        )
        name = "sim3d_closed_loop.md" if a.mpc_alpha is None else f"sim3d_closed_loop_alpha{a.mpc_alpha:g}.md"
        with atomic_open(RESULTS / name, "w") as fh:
            fh.write(text)
        print(f"wrote {RESULTS / name}")
        return 0
    if a.quick:
        a.seeds, a.reps = 1, 1
    ppo = dict(s.split("=", 1) for s in a.ppo)
    import json

    t0 = time.perf_counter()
    if a.no_speed:
        sp = _old_speed_table(a.out)
    else:
        print("speed", flush=True)
        sp = speed(a.reps)
    print("diagnosis", flush=True)
    diag = diagnosis(a.seeds)
    print("fidelity", flush=True)
    only = None if a.rows is None else {int(x) for x in a.rows.split(",") if x.strip()}  # "": reassemble only
    fi, keep = fidelity(a.seeds, ppo, only)
    print("figures", flush=True)
    cache_path = RESULTS / "sim3d_rows.json"
    cache = json.loads(cache_path.read_text())
    figs_done = cache.get("_figures", {})
    for line in figures(keep):
        figs_done[line.split("`")[1]] = line
    cmd = " ".join(["benchmarks/bench_sim3d.py", *(argv if argv is not None else sys.argv[1:])])
    runs_done = cache.get("_commands", []) + (
        [f"`.venv/bin/python {cmd}` ({time.perf_counter() - t0:.0f} s)"] if only != set() else []
    )
    if only is None:
        runs_done = runs_done[-1:]
    cache.update(_figures=figs_done, _commands=runs_done)
    cache_path.write_text(json.dumps(cache, indent=1))
    figs = list(figs_done.values())
    sc = s3.DEFAULT_SCALE
    text = "\n".join(
        [
            "# sim3d: TurtleBot3 Burger swarms in MuJoCo (paper Sec. V-C)",
            "",
            "Generated by " + ", then ".join(runs_done) + " "
            f"(mujoco {__import__('mujoco').__version__}, 2-core machine shared with other jobs: wall times are noisy; "
            "rows computed by one command are cached in `sim3d_rows.json` and reused by the next).",
            "",
            f"Scale: 1 pattern unit = {sc.length:g} m, 1 time unit = {sc.time:g} s (T = 10 -> {10 * sc.time:g} s on the robots, "
            f"tau = 0.05 -> {0.05 * sc.time:g} s command period); physics step 5 ms. Robots placed evenly on the initial "
            'curve (`place_robots`, 0.2 m apart on the line), beta ~ U[0.8, 1.2] by seed, independent of position (the tasks\' default "independent" reading). Controls: the infinite-swarm '
            "OCP (`momentctl.ocp.solve_ocp` defaults), cached in `sim3d_controls_<task>.json`. Rows at scale 4, 40 use "
            "`momentctl.sim3d.ROOMY_SCALE` (4 m and 40 s per unit: the same wheel speeds, twice the room; robots 0.4 m "
            "apart on the line, T = 10 -> 400 s, 2 s command period); 'separation on the robots' is "
            "`momentctl.sim3d.plan_separated` (the OCP on each seed's 10 actual robots, `ensemble='samples'`, separation "
            "penalty weight 1e4 at 0.3 m, warm-started from the infinite-swarm controls), cached in "
            "`sim3d_controls_line-to-cluster_separated_seed<k>.json`: those cached plans were solved with the OCP's "
            "effort weight 1e-4 and stopped at 300 IPOPT iterations (Maximum_Iterations_Exceeded); `plan_separated` "
            "uses effort 1e-2 and converges (`sim3d_separation.md`, `sim3d_closed_loop.md`).",
            "",
            "## Why line-to-cluster piles up (kinematic model, infinite-swarm controls, same robots as below)",
            "",
            "Mean ± sd over seeds. The controls start by reversing while turning (v = -1.2, u = +1.2: every robot on a "
            "circle of the same radius |v/u| ~ 1 unit, beta cancels, the circles offset by the start spacing), so "
            "neighbours on the line, whose beta differ, run into each other within the first command periods.",
            "",
            *diag,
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
            "Fig. 7 goal, seed by seed (line-to-cluster, separated plan, 4 m / 40 s, contacts on; goal: 0 onsets, gap "
            "<= 5 cm, W2 physics <= 1.2x kinematic):",
            "",
            "| seed | contact onsets | final RMS gap (m) | W2 physics | W2 kinematic | ratio |",
            "|---:|---:|---:|---:|---:|---:|",
            *json.loads(cache_path.read_text()).get("_goal", ["| (not run) |"]),
            "",
            "## Reading",
            "",
            "- Without robot-robot contacts (ghost rows) the physics reproduces eq. (1): wheel speeds from the nominal "
            "radius plus rolling wheels of radius 0.033 beta give final gaps of millimetres (circle-to-circle) to about "
            "2 cm after ~20 m of looping paths (line-to-cluster), and the same RKHS error and W2 as the kinematic model.",
            "- Circle-to-circle: the robots stay > 1 m apart, never touch, and the physics run equals the kinematic one "
            "(contacts on or off), open loop (OCP) and closed loop (PPO observing the simulated robots).",
            "- Line-to-cluster with the infinite-swarm controls: 10 Burgers 0.2 m apart on the line. The OCP starts by "
            "reversing while turning; every robot then runs on a circle of the same radius (beta cancels in v/u) offset by "
            "the start spacing, and line neighbours with different beta (|beta_i - beta_j| ~ 0.17) meet within the first "
            "command periods: the kinematic model itself brings centres to 5 cm (table above; 9 of the ~10 pairs closer "
            "than 0.2 m are line neighbours). With contacts, the open-loop replay then diverges: collisions turn the "
            "robots, and every later command drives them in the wrong direction (final gap ~20 m RMS, W2 ~10 vs ~0.6 "
            "kinematic).",
            "- More room alone does not fix it: at 4 m and 40 s per unit (same wheel speeds, 0.4 m spacing) the same "
            "controls still bring centres to 11 cm, 10 ± 7 contact onsets per run, and the replay still diverges. The "
            "crossings are in the paths, which the infinite-swarm controls choose without knowing where the 10 robots "
            "are.",
            "- Fix (`plan_separated`): plan for the actual robots (beta and start poses are known before the run) with the "
            "OCP's pairwise separation penalty at 0.3 m, on the 4 m / 40 s scale, warm-started from the infinite-swarm "
            "controls. Kinematic minimum centre distance 0.30 m for every seed; with contacts ON: zero contact onsets on "
            "all 5 seeds, final physics-vs-kinematics gap 3.5 cm RMS (< 5 cm; the ghost row is the same, so it is rolling "
            "physics, not contacts), W2 to the target equal to the kinematic model's (and below the infinite-swarm "
            "controls' 0.57, since the plan fits these 10 robots' own moments). These cached plans are IPOPT's iterate "
            "at its 300-iteration cap (effort weight 1e-4, status Maximum_Iterations_Exceeded), already separated and "
            "on target; with effort 1e-2 `plan_separated` converges (Solve_Succeeded), see `sim3d_separation.md`.",
            "- Circle-to-circle on the 4 m / 40 s scale stays as on the default scale (no contacts, millimetre gaps scale "
            "with L): the roomy scale is not needed there but costs nothing but time (400 s runs).",
            "- The PPO row uses a quickly trained model (OCP warm start + 3200 PPO steps, `sim3d_ppo_circle-to-circle.zip`); "
            "it shows the closed loop running on the physics, not a tuned learner.",
            "- Speed: the table's real-time factors were measured on a quiet machine (`--no-speed` keeps them when the "
            "rest is regenerated; same speed code). With other jobs loading the 2 cores (load average 8-12) the four "
            "rows gave 73x / 10x / 3x / 6x real time: read wall times here as rough. Contact-rich runs "
            "(line-to-cluster pile-ups) cost more than contact-free ones in both.",
            "",
            "## Figures",
            "",
            *figs,
            "- `sim3d_fig7_line_to_cluster_separated_seed0.mp4` (H.264, 201 frames, 20 fps): seed 0's separated plan, "
            "contacts on, written by `momentctl sim3d line-to-cluster --controller "
            "benchmarks/results/sim3d_controls_line-to-cluster_separated_seed0.json --length-scale 4 --time-scale 40 "
            "--seed 0 --video --out DIR` (which printed: 0 contact onsets, final gap 0.042 m RMS).",
            "",
        ]
    )
    with atomic_open(a.out, "w") as fh:
        fh.write(text)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
