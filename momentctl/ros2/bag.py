"""Broadcast controls as a ROS 2 command bag (rosbag2, MCAP storage), written without ROS.

    export_ros2(task, controller, robots, out)  ->  out/cmd_vel/ (rosbag2: metadata.yaml + *.mcap)
                                                    out/export.json (sidecar)

One ``geometry_msgs/msg/Twist`` stream per robot (``/tb3_<i>/cmd_vel`` by default): every robot
gets the same command (the broadcast), converted from paper units by a
:class:`~momentctl.sim3d.scale.Scale` and limited by the Burger's firmware
(:func:`~momentctl.sim3d.scale.robot_command`), so the bag carries what
:func:`momentctl.sim3d.replay` applies. Each command is repeated at ``rate_hz`` within its
period and a zero Twist ends every stream (robots stop at the horizon).

The sidecar (:data:`SIDECAR_FORMAT`) records the scale, the robots' nominal parameters, each
robot's start pose, beta and expected final pose (kinematic model of eq. (1); with
``physics=True`` also the MuJoCo replay), the commands, and how many were saturated.

The bag is written with ``rosbags`` (pure Python; ``pip install 'momentctl[ros2]'``) into a
temporary folder that is renamed into place when complete.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .._io import read_json, run_metadata, write_json
from ..controls import ControlSignal
from ..sim3d.mjcf import BURGER, BurgerSpec
from ..sim3d.scale import DEFAULT_SCALE, Scale
from ..swarm import Robots
from .node_logic import twist_for

__all__ = ["ROS2Export", "broadcast_commands", "write_command_bag", "export_ros2", "read_sidecar",
           "SIDECAR_FORMAT", "TWIST"]

SIDECAR_FORMAT = "momentctl.ros2.export"
_SIDECAR_VERSION = 1
TWIST = "geometry_msgs/msg/Twist"
DEFAULT_TOPIC = "/tb3_{i}/cmd_vel"


def _rosbags():
    try:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("momentctl.ros2 needs rosbags: pip install 'momentctl[ros2]' (rosbags>=0.10)") from exc
    return Writer, StoragePlugin, get_typestore(Stores.ROS2_HUMBLE)


def _topics(topic: str, n: int) -> list[str]:
    if not isinstance(topic, str) or "{i}" not in topic:
        raise ValueError(f"topic must be a format string containing '{{i}}' (e.g. {DEFAULT_TOPIC!r}), got {topic!r}")
    names = [topic.format(i=i) for i in range(n)]
    if not all(t.startswith("/") for t in names):
        raise ValueError(f"topic must be absolute (start with '/'), got {names[0]!r}")
    return names


def broadcast_commands(signal: ControlSignal, *, scale: Scale = DEFAULT_SCALE, spec: BurgerSpec = BURGER,
                       saturate: bool = True) -> dict[str, np.ndarray]:
    """The robot-unit commands a signal becomes on the Burgers.

    Parameters
    ----------
    signal : ControlSignal
        Paper units, N intervals.
    scale, spec : Scale, BurgerSpec
    saturate : bool, default True
        False: a command beyond the Burger's limits raises ValueError (naming the step).

    Returns
    -------
    dict of ndarray, each shape (N,)
        ``time_s`` (interval starts, s), ``linear_x`` (m/s), ``angular_z`` (rad/s) after the
        limits, ``requested_linear_x`` / ``requested_angular_z`` before them, ``u`` / ``v``
        (applied, paper units) and ``saturated`` (bool).
    """
    if not isinstance(signal, ControlSignal):
        raise TypeError(f"signal must be a ControlSignal, got {type(signal).__name__}")
    tw = [twist_for(u, v, scale=scale, spec=spec, saturate=saturate, step=l)
          for l, (u, v) in enumerate(zip(signal.u, signal.v))]  # over time steps (N ~ 200), not robots
    ur, vr = scale.to_robot(signal.u, signal.v)
    return {
        "time_s": np.asarray(signal.times[:-1], dtype=float) * scale.time,
        "linear_x": np.array([t.linear_x for t in tw]), "angular_z": np.array([t.angular_z for t in tw]),
        "requested_linear_x": np.asarray(vr, dtype=float), "requested_angular_z": np.asarray(ur, dtype=float),
        "u": np.array([t.u for t in tw]), "v": np.array([t.v for t in tw]),
        "saturated": np.array([t.saturated for t in tw], dtype=bool),
    }


def write_command_bag(path, commands: dict[str, np.ndarray], duration_s: float, n_robots: int, *,
                      topic: str = DEFAULT_TOPIC, rate_hz: float | None = 10.0, start_ns: int = 0,
                      rosbag2_version: int = 8, overwrite: bool = False) -> dict:
    """Write broadcast commands (from :func:`broadcast_commands`) as an MCAP rosbag2 folder.

    Parameters
    ----------
    path : path-like
        The bag folder to create (``metadata.yaml`` and one ``.mcap`` file inside).
    commands : dict
        ``time_s``, ``linear_x``, ``angular_z`` of the N intervals.
    duration_s : float
        End of the last interval (s); the stop Twist is stamped there.
    n_robots : int
    topic : str, default ``"/tb3_{i}/cmd_vel"``
        Topic of robot ``i`` (0-based).
    rate_hz : float or None, default 10
        Messages per second within each interval (the command repeated); None: one per interval.
    start_ns : int, default 0
        Time stamp of the first message (ns). ``ros2 bag play`` keeps the spacing, not the stamps.
    rosbag2_version : {8, 9}, default 8
        ``metadata.yaml`` version. 8 keeps the QoS field a string, which Humble's rosbag2
        parses; 9 is Jazzy's (QoS as a list).
    overwrite : bool, default False
        Replace an existing folder at ``path``; otherwise that is a ValueError.

    Returns
    -------
    dict
        ``topics``, ``messages_per_topic``, ``timestamps_ns`` (one stream's stamps).
    """
    Writer, StoragePlugin, store = _rosbags()
    path = Path(path)
    n = int(n_robots)
    if n < 1:
        raise ValueError(f"n_robots must be >= 1, got {n_robots}")
    topics = _topics(topic, n)
    if rate_hz is not None and not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be a positive number or None, got {rate_hz}")
    if rosbag2_version not in (8, 9):
        raise ValueError(f"rosbag2_version must be 8 or 9, got {rosbag2_version!r}")
    if path.exists() and not overwrite:
        raise ValueError(f"{path} exists; remove it or pass overwrite=True (--force)")
    t = np.asarray(commands["time_s"], dtype=float)
    ends = np.append(t[1:], float(duration_s))
    stamps, idx = [], []
    for l in range(t.size):  # over time steps, not robots
        k = 1 if rate_hz is None else max(1, int(np.ceil((ends[l] - t[l]) * rate_hz - 1e-9)))
        stamps.append(t[l] + (ends[l] - t[l]) * np.arange(k) / k)
        idx.append(np.full(k, l))
    stamps = np.concatenate(stamps + [[float(duration_s)]])
    idx = np.concatenate(idx + [[-1]])
    ns = int(start_ns) + np.rint(stamps * 1e9).astype(np.int64)
    Twist = store.types[TWIST]
    Vector3 = store.types["geometry_msgs/msg/Vector3"]
    lin, ang = np.append(commands["linear_x"], 0.0), np.append(commands["angular_z"], 0.0)
    blobs = [bytes(store.serialize_cdr(Twist(linear=Vector3(x=float(lin[j]), y=0.0, z=0.0),
                                             angular=Vector3(x=0.0, y=0.0, z=float(ang[j]))), TWIST))
             for j in idx]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmpdir = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}."))
    tmp = tmpdir / "bag"
    try:
        writer = Writer(tmp, version=int(rosbag2_version), storage_plugin=StoragePlugin.MCAP)
        writer.open()
        try:
            conns = [writer.add_connection(tp, TWIST, typestore=store) for tp in topics]
            for stamp, blob in zip(ns, blobs):  # time-ordered: every robot's message at each stamp
                for c in conns:
                    writer.write(c, int(stamp), blob)
        finally:
            writer.close()
        if path.exists():
            shutil.rmtree(path)
        os.replace(tmp, path)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
    return {"topics": topics, "messages_per_topic": int(ns.size), "timestamps_ns": ns}


@dataclass(frozen=True)
class ROS2Export:
    """What :func:`export_ros2` wrote.

    Attributes
    ----------
    bag : Path
        The rosbag2 folder.
    sidecar : Path
        The JSON sidecar.
    signal : ControlSignal
        The broadcast in paper units, as requested (before the Burger's limits).
    applied : ControlSignal
        The broadcast the bag carries, back in paper units (after the limits).
    n_saturated : int
        Intervals where a Burger limit was hit.
    final_kinematic : ndarray, shape (n, 3)
        Expected final ``[x, y, yaw]`` of each robot (m, m, rad), kinematic model.
    final_physics : ndarray, shape (n, 3) or None
        The same from the MuJoCo replay (``physics=True``).
    topics : list of str
    """

    bag: Path
    sidecar: Path
    signal: ControlSignal
    applied: ControlSignal
    n_saturated: int
    final_kinematic: np.ndarray
    final_physics: np.ndarray | None
    topics: list


def _signal_for(task, controller, robots: Robots, rng: np.random.Generator, n_tracked: int) -> tuple[ControlSignal, str]:
    """An open-loop signal from a ControlSignal or a closed-loop policy run on the kinematic model."""
    if isinstance(controller, ControlSignal):
        return controller, "open-loop signal"
    from ..controllers import Policy, run_closed_loop

    if not isinstance(controller, Policy):
        raise TypeError(f"controller must be a ControlSignal or a Policy (reset/act), got {type(controller).__name__}")
    res = run_closed_loop(task, robots, controller, rng, n_tracked=n_tracked)
    return res.controls, (f"{type(controller).__name__} run closed loop on the kinematic model of these robots "
                          f"({min(n_tracked, robots.n)} tracked), recorded open loop")


def export_ros2(
    task,
    controller,
    robots: Robots,
    out,
    *,
    scale: Scale = DEFAULT_SCALE,
    spec: BurgerSpec = BURGER,
    saturate: bool = True,
    topic: str = DEFAULT_TOPIC,
    rate_hz: float | None = 10.0,
    start_ns: int = 0,
    physics: bool = False,
    robot_contacts: bool = True,
    n_tracked: int = 30,
    rng: np.random.Generator | None = None,
    controller_name: str | None = None,
    rosbag2_version: int = 8,
    overwrite: bool = False,
) -> ROS2Export:
    """Write a broadcast controller as a ROS 2 command bag for ``robots`` plus its sidecar.

    Parameters
    ----------
    task : Task
        Grid, bounds and target; the signal must be on the task's grid.
    controller : ControlSignal or Policy
        A signal is written as is. A closed-loop policy is run on the kinematic model of these
        robots and the commands it produced are written (a bag is open loop; for feedback on
        real robots run ``scripts/ros2_swarm_node.py``).
    robots : Robots
        Start states (paper units) and beta; robot ``i`` is the one on ``topic.format(i=i)``.
    out : path-like
        Output folder: ``out/cmd_vel/`` (the bag) and ``out/export.json``.
    scale : Scale, default DEFAULT_SCALE (2 m, 20 s per unit)
    spec : BurgerSpec, default BURGER
    saturate : bool, default True
        Saturate commands beyond the Burger's limits (counted); False: ValueError, nothing written.
    topic : str, default ``"/tb3_{i}/cmd_vel"``
    rate_hz : float or None, default 10
        Republishing rate within a command period (None: once per period).
    start_ns : int, default 0
    physics : bool, default False
        Also replay the bag's commands on MuJoCo Burgers (needs ``momentctl[sim3d]``) and record
        their final poses and contact onsets in the sidecar.
    robot_contacts : bool, default True
        For the physics replay.
    n_tracked : int, default 30
        Robots a closed-loop policy observes.
    rng : numpy.random.Generator, optional
        Tracked set of a closed-loop policy (default seed 0).
    controller_name : str, optional
        Recorded in the sidecar.
    rosbag2_version : {8, 9}, default 8
        See :func:`write_command_bag`.
    overwrite : bool, default False

    Returns
    -------
    ROS2Export
    """
    from ..simulate import simulate

    if not isinstance(robots, Robots):
        raise TypeError(f"robots must be a momentctl.swarm.Robots, got {type(robots).__name__}")
    if not isinstance(scale, Scale):
        raise TypeError(f"scale must be a Scale, got {type(scale).__name__}")
    out = Path(out)
    topics = _topics(topic, robots.n)
    signal, how = _signal_for(task, controller, robots, np.random.default_rng(0) if rng is None else rng, n_tracked)
    if signal.n_steps != task.n_steps or not np.allclose(signal.times, task.times):
        raise ValueError(f"controller's grid ({signal.n_steps} steps up to {signal.times[-1]:g}) differs from task "
                         f"{task.name!r}'s ({task.n_steps} steps up to {task.T:g}); use ControlSignal.resample(task.times)")
    cmds = broadcast_commands(signal, scale=scale, spec=spec, saturate=saturate)  # raises before writing anything
    applied = ControlSignal(signal.times, cmds["u"], cmds["v"], {**signal.metadata, "applied": "Burger firmware limits"})
    kin = simulate(robots.states, robots.beta, applied)[-1]
    final_kin = np.column_stack([kin[:, :2] * scale.length, kin[:, 2]])
    final_phys, phys_info = None, None
    if physics:
        from ..sim3d.sim import replay

        res = replay(robots, applied, scale=scale, spec=spec, robot_contacts=robot_contacts)
        p = res.trajectory[-1]
        final_phys = np.column_stack([p[:, :2] * scale.length, p[:, 2]])
        phys_info = {"contact_onsets": res.contact_onsets, "tipped": int(res.tipped.sum()),
                     "robot_contacts": bool(robot_contacts),
                     "final_rms_gap_to_kinematic_m": float(np.sqrt(np.mean(np.sum((final_phys[:, :2] - final_kin[:, :2]) ** 2, 1))))}
    duration = float(signal.times[-1] * scale.time)
    info = write_command_bag(out / "cmd_vel", cmds, duration, robots.n, topic=topic, rate_hz=rate_hz,
                             start_ns=start_ns, rosbag2_version=rosbag2_version, overwrite=overwrite)
    s0 = robots.states
    robots_doc = [{
        "index": i, "topic": topics[i], "beta": float(robots.beta[i]),
        "wheel_radius_m": float(spec.wheel_radius * robots.beta[i]),
        "initial_pose": [float(s0[i, 0] * scale.length), float(s0[i, 1] * scale.length), float(s0[i, 2])],
        "expected_final_pose_kinematic": final_kin[i].tolist(),
        **({} if final_phys is None else {"expected_final_pose_physics": final_phys[i].tolist()}),
    } for i in range(robots.n)]
    sidecar = write_json(out / "export.json", SIDECAR_FORMAT, _SIDECAR_VERSION, {
        "task": task.name, "reading": getattr(task.swarm, "coupling", None),
        "controller": controller_name or type(controller).__name__, "controller_mode": how,
        "bag": {"path": "cmd_vel", "storage": "mcap", "rosbag2_version": int(rosbag2_version), "msgtype": TWIST,
                "topics": topics, "messages_per_topic": info["messages_per_topic"],
                "rate_hz": rate_hz, "start_ns": int(start_ns), "duration_s": duration,
                "last_message": "zero Twist at the horizon (stop)"},
        "units": {"pose": "[x m, y m, yaw rad] in the frame of the task's patterns scaled by length_m_per_unit",
                  "linear_x": "m/s", "angular_z": "rad/s"},
        "scale": {"length_m_per_unit": scale.length, "time_s_per_unit": scale.time,
                  "command_period_s": float(task.tau * scale.time)},
        "robot_spec": asdict(spec),
        "firmware": "wheel speeds (v -+ u b/2) / r_nominal; |v| <= max_linear, |u| <= max_angular, wheels scaled "
                    "together to max_wheel_speed (momentctl.sim3d.scale.robot_command)",
        "saturate": bool(saturate), "saturated_steps": int(cmds["saturated"].sum()),
        "robots": robots_doc,
        "physics_replay": phys_info,
        "commands": {k: (v.astype(int).tolist() if v.dtype == bool else v.tolist()) for k, v in cmds.items()},
        "metadata": run_metadata(),
    })
    return ROS2Export(out / "cmd_vel", sidecar, signal, applied, int(cmds["saturated"].sum()), final_kin, final_phys,
                      topics)


def read_sidecar(path) -> dict:
    """Read an ``export.json`` written by :func:`export_ros2` (format and version checked)."""
    return read_json(path, SIDECAR_FORMAT, _SIDECAR_VERSION)
