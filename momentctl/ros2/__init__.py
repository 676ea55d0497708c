"""Take a momentctl controller to real TurtleBot3s under ROS 2, without ROS installed here.

Import explicitly (``import momentctl.ros2``); ``import momentctl`` does not load it.

* :mod:`.bag` writes an open-loop broadcast as a rosbag2 for a distro: Humble (default; sqlite3,
  metadata version 5, ``geometry_msgs/msg/Twist``) or Jazzy (MCAP, version 9,
  ``geometry_msgs/msg/TwistStamped``), one stream per robot (``/tb3_<i>/cmd_vel``), in robot
  units through :mod:`momentctl.sim3d.scale`'s firmware mapping (optionally each robot's
  command scaled by its beta), plus a JSON sidecar (scale, the robots' nominal parameters,
  expected final positions). Needs ``rosbags`` (``pip install 'momentctl[ros2]'``), a
  pure-Python rosbag2 reader/writer.
* :mod:`.node_logic` is the ROS-free logic of a closed-loop node: robot poses (metres) ->
  tracked positions (pattern units) -> ``policy.act`` -> one Twist broadcast to every robot.
  ``scripts/ros2_swarm_node.py`` wraps it in a minimal rclpy node.
"""

from .bag import (
    DEFAULT_DISTRO,
    DISTROS,
    Distro,
    ROS2Export,
    broadcast_commands,
    export_ros2,
    read_sidecar,
    robot_streams,
    write_command_bag,
)
from .node_logic import BroadcastTwist, SwarmCommander, twist_for

__all__ = [
    "BroadcastTwist",
    "SwarmCommander",
    "twist_for",
    "ROS2Export",
    "export_ros2",
    "broadcast_commands",
    "robot_streams",
    "write_command_bag",
    "read_sidecar",
    "Distro",
    "DISTROS",
    "DEFAULT_DISTRO",
]
