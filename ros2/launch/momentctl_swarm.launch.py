"""ROS 2 launch file: drive a TurtleBot3 swarm from a momentctl export (Humble or Jazzy).

Run on the lab computer after every robot's bringup is up under its namespace
(on robot i: ``ros2 launch turtlebot3_bringup robot.launch.py namespace:=tb3_<i>``)::

    ros2 launch ros2/launch/momentctl_swarm.launch.py export:=DIR mode:=play
    ros2 launch ros2/launch/momentctl_swarm.launch.py export:=DIR mode:=node

``DIR`` is the folder ``momentctl export-ros2 ... --out DIR`` wrote: ``cmd_vel/`` (the bag),
``export.json`` (sidecar), ``robots.yaml`` (namespaces and start poses) and, for
``--controller mpc``, ``node_config.json``.

* ``mode:=play``: ``ros2 bag play DIR/cmd_vel`` (open loop; Humble reads the sqlite3 bag without
  extra packages, Jazzy the MCAP bag).
* ``mode:=node``: ``scripts/ros2_swarm_node.py --config DIR/node_config.json`` (the adaptive MPC
  closed loop on tracked poses).

``robots:=FILE`` overrides the robots file (default ``DIR/robots.yaml``; the repository's
``ros2/config/robots.yaml`` lists ten namespaces ``tb3_0`` .. ``tb3_9``). The launch checks that
every robot's namespace matches the topics in the export before starting anything.
"""

import json
import os

import yaml
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, LogInfo, OpaqueFunction
from launch.substitutions import LaunchConfiguration

_NODE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "scripts", "ros2_swarm_node.py")


def load_robots(path):
    """The robots of a robots YAML file: a list of dicts with at least ``namespace``."""
    with open(path) as fh:
        doc = yaml.safe_load(fh)
    robots = doc.get("robots") if isinstance(doc, dict) else None
    if not robots or not all(isinstance(r, dict) and "namespace" in r for r in robots):
        raise RuntimeError(f"{path}: expected 'robots:' with a 'namespace' per robot")
    return robots


def _actions(context):
    export = LaunchConfiguration("export").perform(context)
    mode = LaunchConfiguration("mode").perform(context)
    robots_file = LaunchConfiguration("robots").perform(context) or os.path.join(export, "robots.yaml")
    robots = load_robots(robots_file)
    with open(os.path.join(export, "export.json")) as fh:
        topics = [r["topic"] for r in json.load(fh)["robots"]]
    if len(topics) != len(robots) or any(not t.startswith(f"/{r['namespace']}/") for t, r in zip(topics, robots)):
        raise RuntimeError(
            f"{robots_file}: namespaces {[r['namespace'] for r in robots]} do not match the export's topics {topics}"
        )
    info = [
        LogInfo(
            msg=f"momentctl: {len(robots)} robots ({robots[0]['namespace']} .. {robots[-1]['namespace']}), mode {mode}"
        )
    ]
    if mode == "play":
        return info + [ExecuteProcess(cmd=["ros2", "bag", "play", os.path.join(export, "cmd_vel")], output="screen")]
    if mode == "node":
        config = os.path.join(export, "node_config.json")
        return info + [ExecuteProcess(cmd=["python3", _NODE, "--config", config], output="screen")]
    raise RuntimeError(f"mode must be 'play' or 'node', got {mode!r}")


def generate_launch_description():
    return LaunchDescription(
        [
            DeclareLaunchArgument("export", description="folder written by `momentctl export-ros2 --out`"),
            DeclareLaunchArgument("mode", default_value="play", description="'play' (the bag) or 'node' (closed loop)"),
            DeclareLaunchArgument("robots", default_value="", description="robots YAML [default: EXPORT/robots.yaml]"),
            OpaqueFunction(function=_actions),
        ]
    )
