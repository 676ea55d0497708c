#!/usr/bin/env python3
"""Minimal ROS 2 (rclpy) node: a momentctl policy closed loop on real TurtleBot3s.

UNTESTED here (ROS 2 is not installable on the development machine); its logic lives in
:class:`momentctl.ros2.SwarmCommander`, which the test suite checks against the simulator.

    python3 scripts/ros2_swarm_node.py --task circle-to-circle --controller model.zip \\
        --sidecar export.json [--pose-topic /tb3_{i}/pose] [--rate-hz 10]

* Subscribes to every robot's pose, ``geometry_msgs/msg/PoseStamped`` on ``--pose-topic``
  (metres, in the frame the task's patterns live in scaled by the length scale), from an
  external tracker (motion capture, overhead camera). Do not feed it the robots' odometry:
  odometry integrates the NOMINAL wheel radius and misses exactly the beta scaling.
* Every ``1 / rate_hz`` s publishes the broadcast ``geometry_msgs/msg/Twist`` on every robot's
  ``cmd_vel`` (topics, scale and the tracked set from the sidecar written by
  ``momentctl export-ros2``). The policy is asked once per command period; the command is
  repeated in between. Past the horizon, and whenever a pose is missing, it sends zeros.

Needs a sourced ROS 2 (rclpy, geometry_msgs) and momentctl (``pip install 'momentctl[ros2]'``).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--controller", required=True, help="'ocp', a ControlSignal .json or a PPO model .zip")
    ap.add_argument("--sidecar", required=True, help="export.json from `momentctl export-ros2` (topics, scale)")
    ap.add_argument("--pose-topic", default="/tb3_{i}/pose", help="PoseStamped topic of robot i")
    ap.add_argument("--rate-hz", type=float, default=10.0, help="publishing rate [default: 10]")
    ap.add_argument("--n-tracked", type=int, default=None, help="robots the policy observes [default: all]")
    ap.add_argument("--seed", type=int, default=0)
    args, ros_args = ap.parse_known_args(argv)

    import rclpy
    from geometry_msgs.msg import PoseStamped, Twist
    from rclpy.node import Node

    from momentctl import tasks
    from momentctl.ros2 import SwarmCommander
    from momentctl.ros2.bag import read_sidecar
    from momentctl.sim3d import Scale
    from momentctl.sim3d.cli import load_controller

    doc = read_sidecar(args.sidecar)
    task = tasks.get(args.task)
    scale = Scale(doc["scale"]["length_m_per_unit"], doc["scale"]["time_s_per_unit"])
    topics = [r["topic"] for r in doc["robots"]]
    n = len(topics)
    rng = np.random.default_rng(args.seed)
    k = n if args.n_tracked is None else min(args.n_tracked, n)
    commander = SwarmCommander(task, load_controller(args.controller, task, args.seed), n,
                               tracked=np.sort(rng.choice(n, k, replace=False)), scale=scale, rng=rng)

    class SwarmNode(Node):
        def __init__(self):
            super().__init__("momentctl_swarm")
            self.poses = np.full((n, 3), np.nan)
            self.pubs = [self.create_publisher(Twist, t, 10) for t in topics]
            for i in range(n):
                self.create_subscription(PoseStamped, args.pose_topic.format(i=i),
                                         lambda msg, i=i: self.on_pose(i, msg), 10)
            self.t0 = None
            self.create_timer(1.0 / args.rate_hz, self.tick)

        def on_pose(self, i, msg):
            q = msg.pose.orientation
            yaw = np.arctan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
            self.poses[i] = msg.pose.position.x, msg.pose.position.y, yaw

        def publish(self, linear_x, angular_z):
            msg = Twist()
            msg.linear.x, msg.angular.z = float(linear_x), float(angular_z)
            for p in self.pubs:
                p.publish(msg)

        def tick(self):
            if not np.all(np.isfinite(self.poses)):
                self.publish(0.0, 0.0)  # wait until every robot has been seen
                return
            now = self.get_clock().now().nanoseconds * 1e-9
            self.t0 = now if self.t0 is None else self.t0
            cmd = commander(now - self.t0, self.poses)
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
