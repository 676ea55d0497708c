"""The ``momentctl sim3d`` subcommand: run a controller on TurtleBot3 Burgers in MuJoCo.

    momentctl sim3d TASK --controller (zero | ocp | mpc | SIGNAL.json | PPO.zip) --robots 10 --out DIR --seed S

Writes into DIR: ``run.json`` (the physics run, :class:`~momentctl.sim3d.sim.Sim3DResult`),
``controls.json`` (the requested :class:`~momentctl.controls.ControlSignal`), ``metrics.json``
(physics vs kinematic model, :class:`~momentctl.sim3d.sim.Deviation`), ``figure.png`` (initial,
final, paths), ``initial.png`` / ``final.png`` (plain MuJoCo renders with the target marked)
and, with ``--video``, ``run.gif`` and ``run.mp4`` (H.264 through imageio-ffmpeg). Nothing here
imports MuJoCo until the command runs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["add_subparser", "run", "load_controller"]


def add_subparser(subparsers) -> argparse.ArgumentParser:
    """Add ``sim3d`` to an argparse ``subparsers`` object; its handler is ``args.func``."""
    p = subparsers.add_parser(
        "sim3d",
        help="run a controller on simulated TurtleBot3 Burgers (MuJoCo physics)",
        description=__doc__.split("\n\n")[0] + " Paper units map to the robots through --length-scale "
        "(m per unit) and --time-scale (s per time unit); commands beyond the Burger's limits are saturated "
        "and counted unless --no-saturate.",
    )
    p.add_argument("task", help="registered task name (see `momentctl tasks`) or a .toml task file")
    p.add_argument(
        "--controller",
        default="zero",
        help="'zero', 'ocp' (solve with momentctl.ocp), 'mpc' (the adaptive MPC closed loop on the physics, "
        "first plan 'ocp' or, with --separate, the separated plan; reported next to that plan replayed "
        "open loop), a ControlSignal .json file, or a PPO model .zip (closed loop; needs momentctl.rl) "
        "[default: zero]",
    )
    p.add_argument("--robots", type=int, default=10, help="number of robots [default: 10]")
    # str, not Path: an empty --out must be refused (Path("") is the current folder).
    p.add_argument("--out", required=True, type=str, help="output folder (replaced as a whole by the new run)")
    p.add_argument("--seed", type=int, default=0, help="seed for robots, tracked set and metrics [default: 0]")
    add_robot_options(p)
    p.add_argument("--n-tracked", type=int, default=30, help="robots a closed-loop policy observes [default: 30]")
    p.add_argument(
        "--open-loop",
        action="store_true",
        help="PPO model: replay the open-loop signal it produces on a kinematic tracked set (as the paper "
        "replays learned inputs) instead of running it closed loop on the physics",
    )
    p.add_argument(
        "--no-contacts",
        action="store_true",
        help="robots pass through each other (isolates collisions from the rest of the physics)",
    )
    p.add_argument(
        "--video", action="store_true", help="also write an animated GIF and an MP4 video (H.264; needs imageio-ffmpeg)"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


MAX_ROBOTS = 1000
"""Largest ``--robots``: MuJoCo's model (one body, two wheel joints and contacts per robot) and
the per-step contact search grow with the robot count; 10 Burgers run at ~50x real time."""


def add_robot_options(p: argparse.ArgumentParser) -> None:
    """The options every command that places Burgers shares (``sim3d``, ``export-ros2``): scale, saturation,
    placement and the separated re-plan. :func:`check_args` checks them."""
    p.add_argument("--length-scale", type=float, default=2.0, help="metres per pattern unit [default: 2]")
    p.add_argument("--time-scale", type=float, default=20.0, help="seconds per task time unit [default: 20]")
    p.add_argument("--no-saturate", action="store_true", help="fail on commands beyond the Burger's limits")
    p.add_argument(
        "--placement",
        choices=("auto", "stratified", "sample"),
        default="auto",
        help="initial placement (see momentctl.sim3d.place_robots) [default: auto]",
    )
    p.add_argument(
        "--separate",
        type=float,
        nargs="?",
        const=0.3,
        default=None,
        metavar="CLEARANCE_M",
        help="replan the open-loop controls for these robots with a pairwise separation penalty "
        "(momentctl.sim3d.plan.plan_separated; clearance in m, default 0.3; use with "
        "--length-scale 4 --time-scale 40 on line-to-cluster); exit 3 if IPOPT does not converge",
    )
    p.add_argument(
        "--max-gap",
        type=float,
        default=None,
        metavar="M",
        help="physics check: exit 3 when the MuJoCo run has a contact onset or a final RMS gap to the "
        "kinematic model above M metres [default: 5%% of the target pattern's size]",
    )
    p.add_argument(
        "--beta-law",
        default=None,
        metavar="SCENARIO",
        help="draw the robots' beta (wheel factors, or with --emulate-beta command gains) from this scenario's beta law instead of the task's (e.g. "
        "beta-skewed, momentctl.compare.scenarios); plans are still made for the task's law",
    )
    p.add_argument(
        "--emulate-beta",
        action="store_true",
        help="identical robots: scale each robot's (v, omega) by its drawn beta before the firmware limits "
        "(use for a lab's identical Burgers; leave off for robots whose wheels really differ)",
    )


def check_args(args: argparse.Namespace) -> None:
    """Check the numeric options, naming them, before any model is built (ValueError)."""
    import math

    if not 1 <= args.robots <= MAX_ROBOTS:
        raise ValueError(f"--robots must be an integer in [1, {MAX_ROBOTS}], got {args.robots}")
    if args.seed < 0:
        raise ValueError(f"--seed must be an integer >= 0, got {args.seed}")
    if args.n_tracked < 1:
        raise ValueError(f"--n-tracked must be an integer >= 1, got {args.n_tracked}")
    for opt, v in (("--length-scale", args.length_scale), ("--time-scale", args.time_scale)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{opt} must be a positive finite number, got {v}")
    if args.max_gap is not None and not (math.isfinite(args.max_gap) and args.max_gap > 0):
        raise ValueError(f"--max-gap must be a positive number of metres, got {args.max_gap}")
    if args.beta_law is not None:
        from ..compare.scenarios import get as scenario
        from ..compare.scenarios import names

        if args.beta_law not in names() or scenario(args.beta_law).beta is None:
            allowed = [n for n in names() if scenario(n).beta is not None]
            raise ValueError(
                f"--beta-law must be a scenario with a beta law ({', '.join(allowed)}), got {args.beta_law!r}"
            )


def place(task, args, rng, scale):
    """The robots of a run: placed on the task's initial pattern (:func:`~momentctl.sim3d.sim.place_robots`,
    beta from the task's law, as the plans assume) and, with ``--beta-law``, their actual beta redrawn from
    that scenario's law. Returns ``(design, actual)``."""
    from ..compare.scenarios import get as scenario
    from ..swarm import Robots
    from .sim import place_robots

    design = place_robots(task.swarm, args.robots, rng, scale=scale, method=args.placement)
    if args.beta_law is None:
        return design, design
    return design, Robots(design.states, scenario(args.beta_law).beta.sample(design.n, rng))


def load_controller(spec: str, task, seed: int = 0):
    """A ControlSignal or Policy from the ``--controller`` argument; ValueError if it cannot be had."""
    from ..controls import ControlSignal

    if spec == "zero":
        return ControlSignal.zeros(task.T, task.tau)
    if spec in ("ocp", "mpc"):  # mpc: the OCP is its first plan
        try:
            from ..ocp import solve_ocp
        except ImportError as exc:
            raise ValueError(f"--controller ocp needs momentctl.ocp, which is not available here ({exc})") from exc
        return solve_ocp(task, seed=seed).controls
    path = Path(spec)
    if not path.exists():
        raise ValueError(f"--controller: {spec!r} is neither 'zero', 'ocp' nor an existing file")
    if path.suffix == ".json":
        from ..controls import check_grid

        # Another grid would be replayed for its own duration (e.g. scored at t = 5 for T = 10).
        return check_grid(ControlSignal.load(path), task, f"--controller {spec}")
    if path.suffix == ".zip":
        try:
            from ..rl import PPOController
        except ImportError as exc:
            raise ValueError(f"a PPO model needs momentctl.rl, which is not available here ({exc})") from exc
        return PPOController.load(path)
    raise ValueError(
        f"--controller: unknown file type {path.suffix!r} (expected .json ControlSignal or .zip PPO model)"
    )


def separated(task, robots, ctrl, scale, clearance: float):
    """``--separate``: :func:`~momentctl.sim3d.plan.plan_separated` warm-started from ``ctrl``."""
    from ..controls import ControlSignal
    from .plan import plan_separated

    if not isinstance(ctrl, ControlSignal):
        raise ValueError("--separate replans an open-loop signal ('ocp', 'zero' or a .json), not a closed-loop policy")
    p = plan_separated(task, robots, scale=scale, clearance=clearance, initial_guess=ctrl)  # OCPSolveError: exit 3
    print(
        f"  separated plan: {p.status} after {p.iterations} iterations ({p.solve_time:.0f} s, IPOPT CPU "
        f"{p.solve_cpu_time:.0f} s, {p.guesses} guess(es)); "
        f"kinematic minimum centre distance {p.min_distance_initial_m:.3f} m -> {p.min_distance_m:.3f} m "
        f"(clearance {clearance} m)"
    )
    return p.controls


def mpc_policy(plan, task):
    """``--controller mpc``: the adaptive MPC (:class:`momentctl.mpc.AdaptiveMPCPolicy`, its defaults) from ``plan``."""
    from ..mpc import AdaptiveMPCPolicy

    return AdaptiveMPCPolicy(plan.resample(task.times))


def run(args: argparse.Namespace) -> int:
    """Handler of ``momentctl sim3d``. Returns the exit status (3: the physics check failed)."""
    import numpy as np

    from .. import tasks
    from .._io import check_out_dir, staged_run_dir
    from ..controls import ControlSignal
    from .scale import Scale
    from .sim import PhysicsCheckError, check_physics, compare_kinematic, replay, run_policy

    task = tasks.resolve(args.task)
    check_args(args)
    check_out_dir(args.out)  # before the physics run, not after it
    scale = Scale(args.length_scale, args.time_scale)
    # The controller first: a bad file must be refused before any robot is placed (and it draws
    # nothing from rng, so the order does not change the run).
    ctrl = load_controller(args.controller, task, args.seed)
    rng = np.random.default_rng(args.seed)
    design, robots = place(task, args, rng, scale)
    progress = not args.no_progress
    if args.open_loop and not isinstance(ctrl, ControlSignal):
        if not hasattr(ctrl, "to_control_signal"):
            raise ValueError(f"--open-loop: {type(ctrl).__name__} cannot produce an open-loop signal")
        ctrl = ctrl.to_control_signal(task, np.random.default_rng(args.seed + 2))
    if args.separate is not None:
        ctrl = separated(task, design, ctrl, scale, args.separate)  # planned for the robots as designed
    contacts = not args.no_contacts
    common = dict(
        scale=scale,
        saturate=not args.no_saturate,
        robot_contacts=contacts,
        progress=progress,
        emulate_beta=args.emulate_beta,
    )
    rows = []
    if args.controller == "mpc":
        first = replay(robots, ctrl, **common)
        rows.append(
            ("first plan, open loop", first, compare_kinematic(first, task, np.random.default_rng(args.seed + 1)))
        )
        result = run_policy(task, robots, mpc_policy(ctrl, task), rng, n_tracked=args.n_tracked, **common)
    elif isinstance(ctrl, ControlSignal):
        result = replay(robots, ctrl, **common)
    else:
        result = run_policy(task, robots, ctrl, rng, n_tracked=args.n_tracked, **common)
    dev = compare_kinematic(result, task, np.random.default_rng(args.seed + 1))
    rows.append((f"{args.controller}{', closed loop' if args.controller == 'mpc' else ''}", result, dev))
    with staged_run_dir(args.out) as out:
        backend = _write(args, task, scale, robots, result, dev, out, rows)
    out = Path(args.out)
    law = f"beta from {args.beta_law}" if args.beta_law else "beta from the task's law"
    print(
        f"{task.name}: {args.robots} robots ({law}{', emulated' if args.emulate_beta else ''}), controller "
        f"{args.controller}; renderer {backend}"
    )
    print(
        f"  saturated steps {result.n_saturated}, physical contact onsets {result.contact_onsets}, "
        f"tipped {int(result.tipped.sum())}, {result.real_time_factor:.0f}x real time"
    )
    print(
        f"  final position gap physics vs kinematic: RMS {dev.rms_final:.4f} units ({dev.rms_final_m:.3f} m), "
        f"max {dev.max_final:.4f}"
    )
    print(
        f"  RKHS error (order {task.order}): physics {dev.rkhs_physics:.4g}, kinematic {dev.rkhs_kinematic:.4g} "
        f"(initial {dev.rkhs_initial:.4g})"
    )
    print(
        f"  W2 to target: physics {dev.w2_physics.value:.4f}, kinematic {dev.w2_kinematic.value:.4f} "
        f"(floor for {dev.w2_physics.n} robots {dev.w2_physics.floor:.4f})"
    )
    if len(rows) > 1:
        print("  | controller | W2 physics | W2 kinematic | RKHS physics | contact onsets | final gap (m) |")
        for name, r, d in rows:
            print(
                f"  | {name} | {d.w2_physics.value:.4f} | {d.w2_kinematic.value:.4f} | {d.rkhs_physics:.4g} | "
                f"{r.contact_onsets} | {d.rms_final_m:.3f} |"
            )
    print(f"  wrote {out}/")
    try:
        check_physics(task, scale, result.contact_onsets, dev.rms_final_m, args.max_gap)
    except PhysicsCheckError as exc:
        print(f"momentctl sim3d: {exc}", file=sys.stderr)
        return 3
    return 0


def _write(args, task, scale, robots, result, dev, out: Path, rows=()) -> str:
    """Write the run's files into ``out`` (the staging folder); returns the renderer used."""
    import numpy as np

    from .._io import write_json
    from .render import save_gif, save_mp4, save_render, save_snapshot, snapshot_figure, view_extent
    from .sim import TurtleBotSwarm

    result.save(out / "run.json")
    result.requested.save(out / "controls.json")
    metrics = dev.as_dict()
    metrics.update(
        real_time_factor=result.real_time_factor,
        robot_seconds=result.robot_seconds,
        wall_time=result.wall_time,
        tipped=int(result.tipped.sum()),
    )
    table = [{"controller": name, "contact_onsets": r.contact_onsets, **d.as_dict()} for name, r, d in rows]
    write_json(
        out / "metrics.json",
        "momentctl.sim3d.metrics",
        1,
        {
            "task": task.name,
            "controller": args.controller,
            "robots": args.robots,
            "seed": args.seed,
            "beta_law": args.beta_law,
            "emulate_beta": bool(args.emulate_beta),
            "separate": args.separate,
            "scale": {"length_m_per_unit": scale.length, "time_s_per_unit": scale.time},
            "metrics": metrics,
            "table": table,
        },
    )
    fig, backend = snapshot_figure(
        result, task, kinematic=dev.kinematic_trajectory, title=f"{task.name}, controller {args.controller}"
    )
    save_snapshot(fig, out / "figure.png")
    if backend == "mujoco":
        cloud = task.target.sample(400, np.random.default_rng(12345))
        sim = TurtleBotSwarm(robots, scale=scale, target_points=cloud, calibrate_tyres=False)
        ext = view_extent(result.trajectory[..., :2], cloud)
        save_render(sim, result.trajectory[0], ext, out / "initial.png")
        save_render(sim, result.trajectory[-1], ext, out / "final.png")
        if args.video:
            save_gif(result, out / "run.gif", task, sim=sim)
            try:
                save_mp4(result, out / "run.mp4", task, sim=sim)
            except ImportError as exc:
                print(f"--video: run.gif written, run.mp4 skipped ({exc})", file=sys.stderr)
    elif args.video:
        print("no MuJoCo renderer available: --video skipped", file=sys.stderr)
    return backend


def main(argv=None) -> int:  # pragma: no cover - standalone use until the lead wires momentctl/cli.py
    parser = argparse.ArgumentParser(prog="momentctl")
    sub = parser.add_subparsers(dest="command", required=True)
    add_subparser(sub)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
