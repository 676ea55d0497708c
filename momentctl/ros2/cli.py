"""The ``momentctl export-ros2`` subcommand: a controller as a ROS 2 command bag for TurtleBot3s.

    momentctl export-ros2 TASK --controller (zero | ocp | mpc | SIGNAL.json | PPO.zip) --robots 10 --out DIR
                          [--distro humble|jazzy] [--stamped|--no-stamped] [--emulate-beta] [--physics [--max-gap M]]

Writes ``DIR/cmd_vel/`` (rosbag2 of the distro: Humble, the default and the TurtleBot3
e-manual's main distro: sqlite3, metadata version 5, ``geometry_msgs/msg/Twist``; Jazzy: MCAP,
version 9, ``geometry_msgs/msg/TwistStamped``; one stream per robot), ``DIR/export.json``
(scale, the robots' nominal parameters, start and expected final poses, commands, saturation) and
``DIR/robots.yaml`` (namespaces, topics and start poses for ``ros2/launch/momentctl_swarm.launch.py``);
with ``--controller mpc`` also ``DIR/node_config.json``, the closed loop for
``scripts/ros2_swarm_node.py`` (first plan + MPC settings; the bag then holds the first plan,
open loop). Replay on robots with ``ros2 bag play DIR/cmd_vel``.
"""

from __future__ import annotations

import argparse

__all__ = ["add_subparser", "run"]


def add_subparser(subparsers) -> argparse.ArgumentParser:
    """Add ``export-ros2`` to an argparse ``subparsers`` object; its handler is ``args.func``."""
    from ..sim3d.cli import add_robot_options  # the options it shares with `momentctl sim3d`
    from .bag import DEFAULT_DISTRO, DISTROS
    from .node_logic import POSE_SOURCES

    p = subparsers.add_parser(
        "export-ros2",
        help="write a controller as a ROS 2 command bag (Humble or Jazzy) for TurtleBot3 Burgers (no ROS needed)",
        description=__doc__.split("\n\n")[0] + " Paper units map to the robots through --length-scale and "
        "--time-scale exactly as in `momentctl sim3d`; commands beyond the Burger's limits are saturated and "
        "counted unless --no-saturate.",
    )
    p.add_argument("task", help="registered task name (see `momentctl tasks`) or a .toml task file")
    p.add_argument(
        "--controller",
        default="ocp",
        help="'zero', 'ocp', 'mpc' (the adaptive MPC's node configuration, first plan 'ocp' or with "
        "--separate the separated plan; the bag holds that plan), a ControlSignal .json file, or a PPO "
        "model .zip (run closed loop on the kinematic model of the placed robots, recorded open loop) "
        "[default: ocp]",
    )
    p.add_argument("--robots", type=int, default=10, help="number of robots [default: 10]")
    # str, not Path: an empty --out must be refused (Path("") is the current folder).
    p.add_argument(
        "--out",
        required=True,
        type=str,
        help="output folder (gets cmd_vel/, export.json, robots.yaml and with --controller mpc node_config.json)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed for the robots' placement and beta [default: 0]")
    add_robot_options(p)
    p.add_argument("--topic", default="/tb3_{i}/cmd_vel", help="topic of robot i [default: /tb3_{i}/cmd_vel]")
    p.add_argument(
        "--rate-hz",
        type=float,
        default=10.0,
        help="republish each command at this rate within its period; 0: once per period [default: 10]",
    )
    p.add_argument("--n-tracked", type=int, default=30, help="robots a PPO policy observes [default: 30]")
    p.add_argument(
        "--physics",
        action="store_true",
        help="also replay the commands on MuJoCo Burgers and record their final poses; exit 3 (nothing "
        "written) on contact onsets or a final gap above --max-gap",
    )
    p.add_argument(
        "--distro",
        choices=sorted(DISTROS),
        default=DEFAULT_DISTRO,
        help="ROS 2 distro of the lab: humble (the TurtleBot3 e-manual's main distro: sqlite3 bag, metadata "
        "version 5, Twist) or jazzy (MCAP, version 9, TwistStamped) [default: humble]",
    )
    p.add_argument(
        "--stamped",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="override the distro's message type: --stamped TwistStamped, --no-stamped Twist (match the "
        "robots' enable_stamped_cmd_vel) [default: the distro's TurtleBot3 default]",
    )
    p.add_argument(
        "--pose-source",
        choices=sorted(POSE_SOURCES),
        default="odometry",
        help="--controller mpc: where the node reads poses: per-robot nav_msgs/Odometry (valid with "
        "--emulate-beta) or a motion-capture geometry_msgs/PoseStamped per robot [default: odometry]",
    )
    p.add_argument(
        "--pose-topic",
        default=None,
        help="--controller mpc: pose topic of robot i [default: /tb3_{i}/odom or /mocap/tb3_{i}/pose]",
    )
    p.add_argument("--force", action="store_true", help="replace an existing DIR/cmd_vel")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Handler of ``momentctl export-ros2``. Returns the exit status (3: physics check or solver failed)."""
    import sys

    import numpy as np

    from .. import tasks
    from .._io import check_out_dir
    from ..sim3d.cli import check_args, load_controller, place, separated
    from ..sim3d.scale import Scale
    from ..sim3d.sim import PhysicsCheckError
    from .bag import export_ros2, read_sidecar
    from .node_logic import write_node_config

    task = tasks.resolve(args.task)
    check_args(args)
    out = check_out_dir(args.out, replace=False)  # before any placement or solve
    scale = Scale(args.length_scale, args.time_scale)
    if args.rate_hz < 0:
        raise ValueError(f"--rate-hz must be >= 0 (0: once per command period), got {args.rate_hz}")
    if args.pose_topic is not None and ("{i}" not in args.pose_topic or not args.pose_topic.startswith("/")):
        raise ValueError(f"--pose-topic must be an absolute topic containing '{{i}}', got {args.pose_topic!r}")
    rng = np.random.default_rng(args.seed)
    design, robots = place(task, args, rng, scale)
    ctrl = load_controller(args.controller, task, args.seed)
    if args.separate is not None:
        ctrl = separated(task, design, ctrl, scale, args.separate)
    try:
        ex = export_ros2(
            task,
            ctrl,
            robots,
            out,
            distro=args.distro,
            stamped=args.stamped,
            emulate_beta=args.emulate_beta,
            scale=scale,
            saturate=not args.no_saturate,
            topic=args.topic,
            rate_hz=args.rate_hz or None,
            physics=args.physics,
            max_gap_m=args.max_gap,
            n_tracked=args.n_tracked,
            rng=np.random.default_rng(args.seed + 2),
            controller_name=args.controller,
            overwrite=args.force,
        )
    except PhysicsCheckError as exc:
        print(f"momentctl export-ros2: {exc}; nothing written", file=sys.stderr)
        return 3
    config = None
    if args.controller == "mpc":
        config = write_node_config(
            out / "node_config.json",
            task,
            ctrl,
            read_sidecar(ex.sidecar),
            pose_source=args.pose_source,
            pose_topic=args.pose_topic,
            rate_hz=args.rate_hz or 10.0,
        )
    period = task.tau * scale.time
    print(
        f"{task.name}: {args.robots} robots, controller {args.controller}; {task.n_steps} commands of {period:g} s "
        f"({task.T * scale.time:g} s), scale {scale.length:g} m / {scale.time:g} s per unit"
    )
    print(
        f"  saturated commands {ex.n_saturated} of {task.n_steps}"
        + (" (per-robot commands: each scaled by its beta)" if args.emulate_beta else "")
    )
    print(
        f"  topics {ex.topics[0]} .. {ex.topics[-1]} ({ex.msgtype}; ROS 2 {ex.distro.name}: {ex.distro.storage} bag, "
        f"metadata version {ex.distro.metadata_version})"
    )
    if ex.physics is not None:
        print(
            f"  MuJoCo replay: {ex.physics['contact_onsets']} contact onsets, final RMS gap to the kinematic model "
            f"{ex.physics['final_rms_gap_to_kinematic_m']:.3f} m (limit {ex.physics['max_gap_m']:.3f} m)"
        )
    print(f"  wrote {ex.bag}/ and {ex.sidecar}; replay: ros2 bag play {ex.bag}")
    if config is not None:
        print(f"  wrote {config}; closed loop: python3 scripts/ros2_swarm_node.py --config {config}")
    return 0
