"""The logic of a closed-loop ROS 2 swarm node, free of ROS so that it can be tested here.

A node (``scripts/ros2_swarm_node.py``) receives every robot's pose, and once per command period
publishes one command to every robot's ``cmd_vel``:

    poses (n, 3) in metres, world frame  (:class:`PoseTracker`: motion capture, or odometry
                                          composed with the robot's start pose)
      -> tracked robots' positions in pattern units (``/ scale.length``)
      -> ``policy.act(step, t, tracked_positions)`` (paper units; e.g. the adaptive MPC,
         :class:`momentctl.mpc.AdaptiveMPCPolicy`, built from a node configuration file)
      -> the task's bounds, then ``scale.to_robot``, each robot's gain (``--emulate-beta``:
         its beta; else 1) and the Burger's firmware limits
         (:func:`momentctl.sim3d.scale.robot_commands`)
      -> ``linear.x = v`` (m/s), ``angular.z = u`` (rad/s) on every robot's topic.

That is exactly what :func:`momentctl.sim3d.run_policy` does between the physics steps, so
a node fed the simulator's poses sends the simulator's applied controls (tested).

Which pose source: odometry integrates the NOMINAL wheel radius, so on robots whose wheels
really differ it reports the commanded motion, not the ``beta``-scaled one eq. (1) is about: use
motion capture there. With ``--emulate-beta`` the robots are identical and their odometry
measures what they did (up to wheel slip and drift): per-robot ``nav_msgs/Odometry`` is then a
usable tracker.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._io import read_json, write_json
from .._validation import check_finite_array, check_positive_int
from ..controllers import OpenLoopPolicy, Policy
from ..controls import ControlSignal
from ..mpc import AdaptiveMPCPolicy
from ..sim3d.mjcf import BURGER, BurgerSpec
from ..sim3d.scale import DEFAULT_SCALE, Scale, robot_command, robot_commands
from ..taskfile import dumps as task_file_text
from ..taskfile import write as write_task_file
from ..tasks import from_record, resolve, task_record
from ..tasks import names as task_names

__all__ = [
    "BroadcastTwist",
    "RobotTwists",
    "twist_for",
    "SwarmCommander",
    "PoseTracker",
    "yaw_from_quaternion",
    "POSE_SOURCES",
    "NODE_CONFIG_FORMAT",
    "MPC_DEFAULTS",
    "write_node_config",
    "read_node_config",
    "commander_from_config",
]

NODE_CONFIG_FORMAT = "momentctl.ros2.node_config"
_NODE_CONFIG_VERSION = 1

#: Where poses come from: message type and default topic of robot i.
POSE_SOURCES = {
    "odometry": ("nav_msgs/msg/Odometry", "/tb3_{i}/odom"),
    "mocap": ("geometry_msgs/msg/PoseStamped", "/mocap/tb3_{i}/pose"),
}

#: Settings of the node's adaptive MPC (:class:`momentctl.mpc.AdaptiveMPCPolicy`'s defaults):
#: a re-plan every 10 steps (0.5 s of swarm time), each bounded by ``budget`` CPU seconds.
MPC_DEFAULTS = {"replan_every": 10, "min_remaining": 10, "law_tol": 2e-3, "budget": 3.0}


@dataclass(frozen=True)
class BroadcastTwist:
    """One command for every robot, in ROS units.

    Attributes
    ----------
    linear_x : float
        ``geometry_msgs/Twist.linear.x`` (m/s), after the firmware's limits.
    angular_z : float
        ``geometry_msgs/Twist.angular.z`` (rad/s), after the firmware's limits.
    u, v : float
        The same command in paper units (what the kinematic model applies).
    saturated : bool
        Whether a Burger limit was hit.
    step : int
        Control interval the command belongs to (``-1``: stop, past the horizon).
    """

    linear_x: float
    angular_z: float
    u: float
    v: float
    saturated: bool
    step: int


@dataclass(frozen=True)
class RobotTwists:
    """One command per robot (the broadcast times each robot's gain, then the limits).

    Attributes
    ----------
    linear_x, angular_z : ndarray, shape (n,)
        m/s and rad/s after the firmware's limits.
    saturated : ndarray of bool, shape (n,)
    u, v : float
        The broadcast in paper units.
    step : int
        Control interval (``-1``: stop).
    """

    linear_x: np.ndarray
    angular_z: np.ndarray
    saturated: np.ndarray
    u: float
    v: float
    step: int


def twist_for(
    u: float, v: float, *, scale: Scale = DEFAULT_SCALE, spec: BurgerSpec = BURGER, saturate: bool = True, step: int = 0
) -> BroadcastTwist:
    """Paper-unit broadcast ``(u, v)`` -> the Twist every robot receives (firmware limits applied).

    Parameters
    ----------
    u, v : float
        Yaw rate and speed in paper units.
    scale : Scale
    spec : BurgerSpec
    saturate : bool, default True
        If False, a command beyond the Burger's limits raises ValueError.
    step : int
        Recorded in the result and in error messages.
    """
    ur, vr = scale.to_robot(u, v)
    cmd = robot_command(float(ur), float(vr), spec, saturate=saturate, where=f"step {step}")
    up, vp = scale.to_paper(cmd.u, cmd.v)
    return BroadcastTwist(float(cmd.v), float(cmd.u), float(up), float(vp), cmd.saturated, int(step))


class SwarmCommander:
    """Closed-loop broadcast controller of a physical swarm: poses in, commands out.

    Parameters
    ----------
    task : Task
        Grid (``tau``, ``n_steps``) and bounds of the policy.
    policy : Policy or ControlSignal
        A closed-loop policy (e.g. :class:`momentctl.mpc.AdaptiveMPCPolicy`,
        :class:`momentctl.rl.PPOController`) or an open-loop signal.
    n_robots : int
        Robots in the swarm (rows of the pose arrays).
    tracked : array_like of int, optional
        Indices of the robots the policy observes (default: all, in order).
    scale : Scale, default DEFAULT_SCALE
    spec : BurgerSpec, default BURGER
    saturate : bool, default True
        Saturate commands beyond the Burger's limits; False raises ValueError instead.
    rng : numpy.random.Generator, optional
        Passed to ``policy.reset`` (default: seed 0).
    gain : array_like, shape (n_robots,), optional
        Per-robot command gain before the firmware limits (``--emulate-beta``: the robots'
        beta); used by :meth:`twists`. Default 1.

    Notes
    -----
    Poses are ``[x, y, yaw]`` in metres and radians in the frame the task's patterns live in
    (scaled by ``scale.length``). Only positions are used, as in :func:`run_policy`.
    """

    def __init__(
        self,
        task,
        policy: Policy | ControlSignal,
        n_robots: int,
        *,
        tracked=None,
        scale: Scale = DEFAULT_SCALE,
        spec: BurgerSpec = BURGER,
        saturate: bool = True,
        rng: np.random.Generator | None = None,
        gain=None,
    ):
        if isinstance(policy, ControlSignal):
            policy = OpenLoopPolicy(policy)
        if not isinstance(policy, Policy):
            raise TypeError(f"policy must be a ControlSignal or implement reset/act, got {type(policy).__name__}")
        if not isinstance(scale, Scale):
            raise TypeError(f"scale must be a Scale, got {type(scale).__name__}")
        self.n = check_positive_int(n_robots, "n_robots")
        if tracked is None:
            tracked = np.arange(self.n)
        tracked = np.asarray(tracked)
        if tracked.ndim != 1 or tracked.size == 0 or not np.issubdtype(tracked.dtype, np.integer):
            raise ValueError(f"tracked must be a non-empty 1-D array of robot indices, got {tracked!r}")
        if tracked.min() < 0 or tracked.max() >= self.n or np.unique(tracked).size != tracked.size:
            raise ValueError(f"tracked must hold distinct indices in [0, {self.n - 1}], got {tracked.tolist()}")
        g = np.ones(self.n) if gain is None else check_finite_array(gain, "gain", ndim=1)
        if g.shape != (self.n,) or np.any(g <= 0):
            raise ValueError(f"gain must hold {self.n} positive numbers, got {np.asarray(gain).tolist()}")
        self.task, self.policy, self.tracked, self.gain = task, policy, tracked, g
        self.scale, self.spec, self.saturate = scale, spec, bool(saturate)
        self.period = float(task.tau * scale.time)
        self.n_steps = int(task.n_steps)
        self.policy.reset(task, np.random.default_rng(0) if rng is None else rng)
        self._last: tuple[int, float, float] | None = None

    def step_at(self, elapsed_s: float) -> int:
        """Control interval at ``elapsed_s`` seconds after the start; ``-1`` past the horizon."""
        if not np.isfinite(elapsed_s) or elapsed_s < 0:
            raise ValueError(f"elapsed_s must be a finite number >= 0, got {elapsed_s}")
        l = int(np.floor(elapsed_s / self.period + 1e-9))
        return l if l < self.n_steps else -1

    def decide(self, step: int, poses_m) -> tuple[float, float]:
        """The policy's broadcast ``(u, v)`` (paper units, within the task's bounds) for interval ``step``.

        Parameters
        ----------
        step : int
            Interval index in ``[0, n_steps)``; ``-1`` (past the horizon) returns ``(0, 0)``.
        poses_m : array_like, shape (n_robots, 3) or (n_robots, 2)
            ``[x, y(, yaw)]`` in metres.
        """
        step = int(step)
        if step == -1:
            return 0.0, 0.0
        if not 0 <= step < self.n_steps:
            raise ValueError(f"step must lie in [0, {self.n_steps - 1}] or be -1 (stop), got {step}")
        poses = check_finite_array(poses_m, "poses_m", ndim=2)
        if poses.shape[0] != self.n or poses.shape[1] not in (2, 3):
            raise ValueError(f"poses_m must have shape ({self.n}, 3) or ({self.n}, 2), got {poses.shape}")
        obs = poses[self.tracked, :2] / self.scale.length
        u, v = self.policy.act(step, float(self.task.times[step]), obs)
        u, v = float(u), float(v)
        if not (np.isfinite(u) and np.isfinite(v)):
            raise ValueError(f"policy returned a non-finite input at step {step}: u={u}, v={v}")
        return float(np.clip(u, -self.task.u_max, self.task.u_max)), float(
            np.clip(v, -self.task.v_max, self.task.v_max)
        )

    def command(self, step: int, poses_m) -> BroadcastTwist:
        """The broadcast Twist for control interval ``step`` given every robot's pose (no gain).

        Returns
        -------
        BroadcastTwist
        """
        if int(step) == -1:
            return BroadcastTwist(0.0, 0.0, 0.0, 0.0, False, -1)
        u, v = self.decide(step, poses_m)
        return twist_for(u, v, scale=self.scale, spec=self.spec, saturate=self.saturate, step=int(step))

    def _cached(self, elapsed_s: float, poses_m) -> tuple[int, float, float]:
        step = self.step_at(elapsed_s)
        if self._last is None or self._last[0] != step:
            self._last = (step, *self.decide(step, poses_m))
        return self._last

    def __call__(self, elapsed_s: float, poses_m) -> BroadcastTwist:
        """:meth:`command` at the interval ``elapsed_s`` falls in (the node's timer callback).

        The policy is asked once per interval, with the poses of the first call in it; later
        calls in the same interval repeat that command (a node republishes faster than the
        command period so that a ``cmd_vel`` watchdog does not stop the robots).
        """
        step, u, v = self._cached(elapsed_s, poses_m)
        if step == -1:
            return BroadcastTwist(0.0, 0.0, 0.0, 0.0, False, -1)
        return twist_for(u, v, scale=self.scale, spec=self.spec, saturate=self.saturate, step=step)

    def twists(self, elapsed_s: float, poses_m) -> RobotTwists:
        """Like ``__call__``, one command per robot: the broadcast times each robot's ``gain``, then the limits."""
        step, u, v = self._cached(elapsed_s, poses_m)
        ur, vr = self.scale.to_robot(u, v)
        uu, vv, _, _, sat = robot_commands(
            self.gain * ur, self.gain * vr, self.spec, saturate=self.saturate, where=f"step {step}"
        )
        return RobotTwists(vv, uu, sat, u, v, step)


def yaw_from_quaternion(x, y, z, w) -> np.ndarray:
    """Yaw (rad) of orientation quaternions (any shape, broadcast): rotation about z."""
    x, y, z, w = (np.asarray(a, dtype=float) for a in (x, y, z, w))
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class PoseTracker:
    """Every robot's latest pose in the world frame, from per-robot pose messages.

    Parameters
    ----------
    n_robots : int
    source : {"odometry", "mocap"}
        ``"mocap"``: poses are in the world frame already (``geometry_msgs/PoseStamped``).
        ``"odometry"``: each robot's ``nav_msgs/Odometry`` is in its own ``odom`` frame, whose
        origin is the robot's pose when its driver started, i.e. its start pose: world =
        start pose composed with the odometry pose.
    start_poses_m : array_like, shape (n_robots, 3), optional
        ``[x, y, yaw]`` (m, rad) where each robot was placed (the sidecar's ``initial_pose``);
        required for ``"odometry"``.
    """

    def __init__(self, n_robots: int, source: str = "mocap", start_poses_m=None):
        self.n = check_positive_int(n_robots, "n_robots")
        if source not in POSE_SOURCES:
            raise ValueError(f"source must be one of {sorted(POSE_SOURCES)}, got {source!r}")
        self.source = source
        if source == "odometry":
            if start_poses_m is None:
                raise ValueError("source='odometry' needs start_poses_m (the robots' placed poses, from the sidecar)")
            start = check_finite_array(start_poses_m, "start_poses_m", shape_tail=(3,), ndim=2)
            if start.shape[0] != self.n:
                raise ValueError(f"start_poses_m must have shape ({self.n}, 3), got {start.shape}")
            self.start = start
        self._poses = np.full((self.n, 3), np.nan)

    def update(self, i: int, x: float, y: float, qx: float, qy: float, qz: float, qw: float) -> None:
        """Robot ``i``'s pose message: position (m) and orientation quaternion, in the source's frame."""
        if not 0 <= int(i) < self.n:
            raise ValueError(f"robot index must lie in [0, {self.n - 1}], got {i}")
        yaw = float(yaw_from_quaternion(qx, qy, qz, qw))
        if self.source == "odometry":
            x0, y0, th0 = self.start[int(i)]
            c, s = np.cos(th0), np.sin(th0)
            x, y, yaw = x0 + c * x - s * y, y0 + s * x + c * y, th0 + yaw
        self._poses[int(i)] = x, y, yaw

    @property
    def complete(self) -> bool:
        """Whether every robot has been seen."""
        return bool(np.all(np.isfinite(self._poses)))

    def poses(self) -> np.ndarray:
        """World ``[x, y, yaw]`` (m, rad) of every robot, shape (n, 3); NaN rows not seen yet."""
        return self._poses.copy()


def write_node_config(
    path,
    task,
    plan: ControlSignal,
    sidecar: dict,
    *,
    pose_source: str = "odometry",
    pose_topic: str | None = None,
    tracked=None,
    mpc: dict | None = None,
    rate_hz: float = 10.0,
) -> Path:
    """Write the closed-loop node's configuration (:data:`NODE_CONFIG_FORMAT`, atomically).

    Parameters
    ----------
    path : path-like
        The JSON file (``node_config.json`` next to the export's sidecar).
    task : Task
        Recorded by :func:`momentctl.tasks.task_record` (a registered task) or written as
        ``task.toml`` next to ``path`` (a task file's task).
    plan : ControlSignal
        The MPC's first plan (paper units, on the task's grid).
    sidecar : dict
        The export's sidecar (:func:`momentctl.ros2.read_sidecar`): topics, distro, message
        type, scale, gains and start poses are taken from it.
    pose_source : {"odometry", "mocap"}, default "odometry"
    pose_topic : str, optional
        Topic of robot i (``{i}`` in it); default :data:`POSE_SOURCES`'s.
    tracked : array_like of int, optional
        Robots the MPC observes (default all).
    mpc : dict, optional
        :class:`momentctl.mpc.AdaptiveMPCPolicy` settings (default :data:`MPC_DEFAULTS`).
    rate_hz : float, default 10
        Publishing rate (s^-1); the policy is asked once per command period.

    Returns
    -------
    Path
    """
    if pose_source not in POSE_SOURCES:
        raise ValueError(f"pose_source must be one of {sorted(POSE_SOURCES)}, got {pose_source!r}")
    topic = POSE_SOURCES[pose_source][1] if pose_topic is None else pose_topic
    if not isinstance(topic, str) or "{i}" not in topic or not topic.startswith("/"):
        raise ValueError(f"pose_topic must be an absolute topic containing '{{i}}', got {topic!r}")
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be a positive number, got {rate_hz}")
    n = len(sidecar["robots"])
    tracked = list(range(n)) if tracked is None else [int(i) for i in tracked]
    settings = {**MPC_DEFAULTS, **(mpc or {})}
    unknown = sorted(set(settings) - set(MPC_DEFAULTS))
    if unknown:
        raise ValueError(f"mpc settings {unknown} are not among {sorted(MPC_DEFAULTS)}")
    if plan.n_steps != task.n_steps or not np.allclose(plan.times, task.times):
        raise ValueError(f"plan's grid ({plan.n_steps} steps) differs from task {task.name!r}'s ({task.n_steps})")
    bag = sidecar["bag"]
    if task.name in task_names():
        task_doc = task_record(task)
    else:  # a user's task (a task file): written next to the configuration, the node reads it back
        write_task_file(Path(path).parent / "task.toml", task_file_text(task, Path(path).parent))
        task_doc = {"file": "task.toml"}
    return write_json(
        path,
        NODE_CONFIG_FORMAT,
        _NODE_CONFIG_VERSION,
        {
            "task": task_doc,
            "controller": "mpc",
            "mpc": settings,
            "plan": {
                "times": plan.times.tolist(),
                "u": plan.u.tolist(),
                "v": plan.v.tolist(),
                "metadata": dict(plan.metadata),
            },
            "tracked": tracked,
            "pose": {"source": pose_source, "msgtype": POSE_SOURCES[pose_source][0], "topic": topic},
            "command": {
                "distro": sidecar["distro"],
                "msgtype": bag["msgtype"],
                "frame_id": bag.get("frame_id"),
                "topics": [r["topic"] for r in sidecar["robots"]],
                "rate_hz": float(rate_hz),
                "emulate_beta": bool(sidecar.get("emulate_beta", False)),
                "gain": [r.get("command_gain", 1.0) for r in sidecar["robots"]],
            },
            "scale": sidecar["scale"],
            "start_poses_m": [r["initial_pose"] for r in sidecar["robots"]],
        },
    )


def read_node_config(path) -> dict:
    """Read a :func:`write_node_config` file (format and version checked)."""
    return read_json(path, NODE_CONFIG_FORMAT, _NODE_CONFIG_VERSION)


def commander_from_config(
    doc: dict, task=None, *, rng: np.random.Generator | None = None, spec: BurgerSpec = BURGER, folder="."
) -> tuple[SwarmCommander, PoseTracker]:
    """The node's commander (adaptive MPC from the first plan) and pose tracker from a node configuration.

    Parameters
    ----------
    doc : dict
        :func:`read_node_config`'s result.
    task : Task, optional
        Default: rebuilt from the recorded task (:func:`momentctl.tasks.from_record`, or the
        ``task.toml`` in ``folder``).
    rng : numpy.random.Generator, optional
        Passed to the policy's reset (default seed 0).
    folder : path-like, default "."
        The configuration's folder.

    Returns
    -------
    (SwarmCommander, PoseTracker)
    """
    if task is None:
        rec = doc["task"]
        task = resolve(Path(folder) / rec["file"]) if "file" in rec else from_record(rec, "node configuration")
    p = doc["plan"]
    plan = ControlSignal(
        np.asarray(p["times"], dtype=float),
        np.asarray(p["u"], dtype=float),
        np.asarray(p["v"], dtype=float),
        p.get("metadata") or {},
    )
    policy = AdaptiveMPCPolicy(plan, **doc["mpc"])
    sc = doc["scale"]
    cmd = doc["command"]
    n = len(cmd["topics"])
    commander = SwarmCommander(
        task,
        policy,
        n,
        tracked=np.asarray(doc["tracked"], dtype=int),
        scale=Scale(sc["length_m_per_unit"], sc["time_s_per_unit"]),
        spec=spec,
        rng=rng,
        gain=np.asarray(cmd["gain"], dtype=float),
    )
    return commander, PoseTracker(n, doc["pose"]["source"], np.asarray(doc["start_poses_m"], dtype=float))
