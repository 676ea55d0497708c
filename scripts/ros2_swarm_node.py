#!/usr/bin/env python3
"""Minimal ROS 2 (rclpy) node: a momentctl controller closed loop on real TurtleBot3s.

UNTESTED here (ROS 2 is not installable on the development machine); its logic lives in
:mod:`momentctl.ros2.node_logic` (:class:`~momentctl.ros2.node_logic.SwarmCommander`,
:class:`~momentctl.ros2.node_logic.PoseTracker`), which the test suite drives with recorded
poses and checks against the simulator.

Adaptive MPC (the closed loop of ``momentctl export-ros2 --controller mpc``)::

    python3 scripts/ros2_swarm_node.py --config DIR/node_config.json

Any other controller (zero / ocp / a ControlSignal .json / a PPO .zip)::

    python3 scripts/ros2_swarm_node.py --task line-to-cluster --controller ocp --sidecar DIR/export.json \\
        [--pose-source mocap] [--pose-topic /mocap/tb3_{i}/pose]

* Poses: per-robot ``nav_msgs/msg/Odometry`` (``/tb3_{i}/odom``; composed with the robot's start
  pose from the sidecar, since each robot's ``odom`` frame starts where it was placed; valid on
  identical robots driven with ``--emulate-beta``) or a motion-capture
  ``geometry_msgs/msg/PoseStamped`` per robot (world frame; use it for robots whose wheels
  really differ: their odometry integrates the NOMINAL radius and misses the beta scaling).
* Commands: every ``1 / rate_hz`` s, on every robot's ``cmd_vel``, ``geometry_msgs/msg/Twist``
  (Humble's TurtleBot3 default) or ``geometry_msgs/msg/TwistStamped`` (Jazzy's; header stamp =
  now, frame ``base_link``), as the export chose (``--distro``, ``--stamped``). The policy is
  asked once per command period; the command is repeated in between. Past the horizon, and
  while a robot's pose is missing, it sends zeros.

Needs a sourced ROS 2 (rclpy, geometry_msgs, nav_msgs) and momentctl (``pip install 'momentctl[ros2]'``).
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np


def _commander(args):
    """(commander, tracker, topics, msgtype, frame_id, pose msgtype, pose topic, rate) from the arguments."""
    from momentctl import tasks
    from momentctl.ros2 import SwarmCommander
    from momentctl.ros2.bag import read_sidecar
    from momentctl.ros2.node_logic import POSE_SOURCES, PoseTracker, commander_from_config, read_node_config
    from momentctl.sim3d import Scale
    from momentctl.sim3d.cli import load_controller

    if args.config is not None:
        doc = read_node_config(args.config)
        commander, tracker = commander_from_config(
            doc, rng=np.random.default_rng(args.seed), folder=os.path.dirname(os.path.abspath(args.config))
        )
        c, p = doc["command"], doc["pose"]
        return (
            commander,
            tracker,
            c["topics"],
            c["msgtype"],
            c["frame_id"] or "base_link",
            p["msgtype"],
            p["topic"],
            args.rate_hz or c["rate_hz"],
        )
    if args.task is None or args.controller is None or args.sidecar is None:
        raise SystemExit("ros2_swarm_node.py: give --config, or --task, --controller and --sidecar")
    doc = read_sidecar(args.sidecar)
    task = tasks.resolve(args.task)
    scale = Scale(doc["scale"]["length_m_per_unit"], doc["scale"]["time_s_per_unit"])
    robots = doc["robots"]
    n = len(robots)
    rng = np.random.default_rng(args.seed)
    k = n if args.n_tracked is None else min(args.n_tracked, n)
    commander = SwarmCommander(
        task,
        load_controller(args.controller, task, args.seed),
        n,
        tracked=np.sort(rng.choice(n, k, replace=False)),
        scale=scale,
        rng=rng,
        gain=[r.get("command_gain", 1.0) for r in robots],
    )
    msgtype, topic = POSE_SOURCES[args.pose_source]
    tracker = PoseTracker(n, args.pose_source, [r["initial_pose"] for r in robots])
    bag = doc["bag"]
    return (
        commander,
        tracker,
        [r["topic"] for r in robots],
        bag["msgtype"],
        bag.get("frame_id") or "base_link",
        msgtype,
        args.pose_topic or topic,
        args.rate_hz or 10.0,
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="node_config.json from `momentctl export-ros2 --controller mpc`")
    ap.add_argument("--task", default=None, help="registered task or .toml task file (without --config)")
    ap.add_argument("--controller", default=None, help="'zero', 'ocp', a ControlSignal .json or a PPO model .zip")
    ap.add_argument("--sidecar", default=None, help="export.json from `momentctl export-ros2` (topics, scale, distro)")
    ap.add_argument(
        "--pose-source", choices=("odometry", "mocap"), default="mocap", help="without --config [default: mocap]"
    )
    ap.add_argument("--pose-topic", default=None, help="pose topic of robot i (without --config)")
    ap.add_argument("--rate-hz", type=float, default=None, help="publishing rate [default: the config's, else 10]")
    ap.add_argument("--n-tracked", type=int, default=None, help="robots the policy observes [default: all]")
    ap.add_argument("--seed", type=int, default=0)
    args, ros_args = ap.parse_known_args(argv)

    import rclpy
    from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
    from nav_msgs.msg import Odometry
    from rclpy.node import Node

    commander, tracker, topics, msgtype, frame_id, pose_type, pose_topic, rate_hz = _commander(args)
    stamped = msgtype.endswith("TwistStamped")
    n = len(topics)

    class SwarmNode(Node):
        def __init__(self):
            super().__init__("momentctl_swarm")
            self.pubs = [self.create_publisher(TwistStamped if stamped else Twist, t, 10) for t in topics]
            odom = pose_type.endswith("Odometry")
            for i in range(n):
                self.create_subscription(
                    Odometry if odom else PoseStamped,
                    pose_topic.format(i=i),
                    lambda msg, i=i: self.on_pose(i, msg.pose.pose if odom else msg.pose),
                    10,
                )
            self.t0 = None
            self.create_timer(1.0 / rate_hz, self.tick)

        def on_pose(self, i, pose):
            p, q = pose.position, pose.orientation
            tracker.update(i, p.x, p.y, q.x, q.y, q.z, q.w)

        def publish(self, linear_x, angular_z):
            now = self.get_clock().now().to_msg()
            for p, vx, wz in zip(self.pubs, np.broadcast_to(linear_x, n), np.broadcast_to(angular_z, n)):
                tw = Twist()
                tw.linear.x, tw.angular.z = float(vx), float(wz)
                if stamped:
                    msg = TwistStamped()
                    msg.header.stamp, msg.header.frame_id, msg.twist = now, frame_id, tw
                    p.publish(msg)
                else:
                    p.publish(tw)

        def tick(self):
            if not tracker.complete:
                self.publish(0.0, 0.0)  # wait until every robot has been seen
                return
            now = self.get_clock().now().nanoseconds * 1e-9
            self.t0 = now if self.t0 is None else self.t0
            cmd = commander.twists(now - self.t0, tracker.poses())
            self.publish(cmd.linear_x, cmd.angular_z)
            if cmd.step == -1:
                self.get_logger().info("horizon reached: robots stopped")
                raise SystemExit

    rclpy.init(args=ros_args)
    node = SwarmNode()
    try:
        rclpy.spin(node)
    except (SystemExit, KeyboardInterrupt):
        pass
    finally:
        node.publish(0.0, 0.0)
        node.destroy_node()
        rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
