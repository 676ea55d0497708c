"""The ``momentctl export-ros2`` subcommand: a controller as a ROS 2 command bag for TurtleBot3s.

    momentctl export-ros2 TASK --controller (zero | ocp | SIGNAL.json | PPO.zip) --robots 10 --out DIR

Writes ``DIR/cmd_vel/`` (rosbag2, MCAP storage, one ``geometry_msgs/msg/Twist`` stream per
robot) and ``DIR/export.json`` (scale, the robots' nominal parameters, start and expected final
poses, commands, saturation). Replay on robots with ``ros2 bag play DIR/cmd_vel``.
"""

from __future__ import annotations

import argparse

__all__ = ["add_subparser", "run"]


def add_subparser(subparsers) -> argparse.ArgumentParser:
    """Add ``export-ros2`` to an argparse ``subparsers`` object; its handler is ``args.func``."""
    from ..sim3d.cli import add_robot_options  # the options it shares with `momentctl sim3d`

    p = subparsers.add_parser(
        "export-ros2",
        help="write a controller as a ROS 2 bag of cmd_vel Twists for TurtleBot3 Burgers (no ROS needed)",
        description=__doc__.split("\n\n")[0] + " Paper units map to the robots through --length-scale and "
        "--time-scale exactly as in `momentctl sim3d`; commands beyond the Burger's limits are saturated and "
        "counted unless --no-saturate.",
    )
    p.add_argument("task", help="registered task name (see momentctl.tasks.names())")
    p.add_argument("--controller", default="ocp",
                   help="'zero', 'ocp', a ControlSignal .json file, or a PPO model .zip (run closed loop on the "
                        "kinematic model of the placed robots, recorded open loop) [default: ocp]")
    p.add_argument("--robots", type=int, default=10, help="number of robots [default: 10]")
    # str, not Path: an empty --out must be refused (Path("") is the current folder).
    p.add_argument("--out", required=True, type=str, help="output folder (gets cmd_vel/ and export.json)")
    p.add_argument("--seed", type=int, default=0, help="seed for the robots' placement and beta [default: 0]")
    add_robot_options(p)
    p.add_argument("--topic", default="/tb3_{i}/cmd_vel", help="topic of robot i [default: /tb3_{i}/cmd_vel]")
    p.add_argument("--rate-hz", type=float, default=10.0,
                   help="republish each command at this rate within its period; 0: once per period [default: 10]")
    p.add_argument("--n-tracked", type=int, default=30, help="robots a PPO policy observes [default: 30]")
    p.add_argument("--physics", action="store_true",
                   help="also replay the commands on MuJoCo Burgers and record their final poses")
    p.add_argument("--rosbag2-version", type=int, choices=(8, 9), default=8,
                   help="metadata.yaml version (8: Humble and later parse it; 9: Jazzy) [default: 8]")
    p.add_argument("--force", action="store_true", help="replace an existing DIR/cmd_vel")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Handler of ``momentctl export-ros2``. Returns the exit status."""
    import numpy as np

    from .. import tasks
    from .._io import check_out_dir
    from ..sim3d.cli import check_args, load_controller
    from ..sim3d.scale import Scale
    from ..sim3d.sim import place_robots
    from .bag import export_ros2

    task = tasks.get(args.task)
    check_args(args)
    out = check_out_dir(args.out, replace=False)  # before any placement or solve
    scale = Scale(args.length_scale, args.time_scale)
    if args.rate_hz < 0:
        raise ValueError(f"--rate-hz must be >= 0 (0: once per command period), got {args.rate_hz}")
    robots = place_robots(task.swarm, args.robots, np.random.default_rng(args.seed), scale=scale,
                          method=args.placement)
    ctrl = load_controller(args.controller, task, args.seed)
    if args.separate is not None:
        from ..sim3d.cli import separated

        ctrl = separated(task, robots, ctrl, scale, args.separate)
    ex = export_ros2(task, ctrl, robots, out, scale=scale, saturate=not args.no_saturate, topic=args.topic,
                     rate_hz=args.rate_hz or None, physics=args.physics, n_tracked=args.n_tracked,
                     rng=np.random.default_rng(args.seed + 2), controller_name=args.controller,
                     rosbag2_version=args.rosbag2_version, overwrite=args.force)
    period = task.tau * scale.time
    print(f"{task.name}: {args.robots} robots, controller {args.controller}; {task.n_steps} commands of {period:g} s "
          f"({task.T * scale.time:g} s), scale {scale.length:g} m / {scale.time:g} s per unit")
    print(f"  saturated commands {ex.n_saturated} of {task.n_steps}")
    print(f"  topics {ex.topics[0]} .. {ex.topics[-1]} (geometry_msgs/msg/Twist, MCAP)")
    if ex.final_physics is not None:
        gap = np.sqrt(np.mean(np.sum((ex.final_physics[:, :2] - ex.final_kinematic[:, :2]) ** 2, axis=1)))
        print(f"  MuJoCo replay: final RMS gap to the kinematic model {gap:.3f} m")
    print(f"  wrote {ex.bag}/ and {ex.sidecar}; replay: ros2 bag play {ex.bag}")
    return 0
