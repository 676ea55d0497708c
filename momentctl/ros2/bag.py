"""Broadcast controls as a ROS 2 command bag (rosbag2) for a TurtleBot3 distro, written without ROS.

    export_ros2(task, controller, robots, out, distro="humble")
        -> out/cmd_vel/  (rosbag2: metadata.yaml + cmd_vel.db3 (Humble) or cmd_vel.mcap (Jazzy))
           out/export.json (sidecar)
           out/robots.yaml (namespaces and start poses, for ros2/launch/momentctl_swarm.launch.py)

What each distro gets (:data:`DISTROS`), from the sources of rosbag2 and turtlebot3 (the commits
and fields checked are listed in docs/ros2.md and tested field by field in tests/test_ros2.py):

=========  =================================  ==========================  ==========================
distro     message on ``/tb3_<i>/cmd_vel``    storage                     ``metadata.yaml``
=========  =================================  ==========================  ==========================
humble     ``geometry_msgs/msg/Twist``        sqlite3 ``.db3`` (default,  version 5 (what Humble's
           (turtlebot3 ``param/humble/``:     no extra package)           rosbag2 writes); QoS
           ``enable_stamped_cmd_vel: false``)                             profiles as a YAML string
jazzy      ``geometry_msgs/msg/TwistStamped`` MCAP (Jazzy's default)      version 9; QoS profiles
           (``param/burger.yaml``:                                        as a YAML list
           ``enable_stamped_cmd_vel: true``)
=========  =================================  ==========================  ==========================

Humble is the default: the TurtleBot3 e-manual's main distro. ``stamped`` overrides the message
type (``--stamped`` / ``--no-stamped``); a TwistStamped carries the message's time as its header
stamp and ``frame_id`` (default ``base_link``, the frame the velocity is expressed in).

Every robot gets the same command (the broadcast) converted from paper units by a
:class:`~momentctl.sim3d.scale.Scale` and limited by the Burger's firmware
(:func:`~momentctl.sim3d.scale.robot_commands`), so the bag carries what
:func:`momentctl.sim3d.replay` applies; with ``emulate_beta`` robot ``i``'s command is first
scaled by its own ``beta_i`` (identical lab robots then behave like eq. (1)'s heterogeneous
ones). Each command is repeated at ``rate_hz`` within its period and a zero command ends every
stream (robots stop at the horizon).

The sidecar (:data:`SIDECAR_FORMAT`) records the distro, the scale, the robots' nominal
parameters, each robot's start pose, beta and expected final pose (kinematic model of eq. (1);
with ``physics=True`` also the MuJoCo replay), the commands, and how many were saturated.

The bag is written with ``rosbags`` (pure Python; ``pip install 'momentctl[ros2]'``) into a
temporary folder that is renamed into place when complete. rosbags writes metadata versions 8
and 9 only; a Humble bag is written as version 8 and its ``metadata.yaml`` (and the copy inside
the ``.db3``) rewritten to version 5 with exactly the fields Humble's reader decodes.
"""

from __future__ import annotations

import os
import shutil
import sqlite3
import tempfile
from dataclasses import asdict, dataclass
from io import StringIO
from pathlib import Path

import numpy as np

from .._io import atomic_open, read_json, run_metadata, write_json
from ..controls import ControlSignal
from ..sim3d.mjcf import BURGER, BurgerSpec
from ..sim3d.scale import DEFAULT_SCALE, Scale, robot_commands
from ..simulate import unicycle_step
from ..swarm import Robots

__all__ = [
    "ROS2Export",
    "Distro",
    "DISTROS",
    "DEFAULT_DISTRO",
    "broadcast_commands",
    "robot_streams",
    "write_command_bag",
    "export_ros2",
    "read_sidecar",
    "write_robots_yaml",
    "SIDECAR_FORMAT",
    "TWIST",
    "TWIST_STAMPED",
]

SIDECAR_FORMAT = "momentctl.ros2.export"
_SIDECAR_VERSION = 2
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
DEFAULT_TOPIC = "/tb3_{i}/cmd_vel"
DEFAULT_FRAME_ID = "base_link"


@dataclass(frozen=True)
class Distro:
    """What a ROS 2 distribution's TurtleBot3 stack and rosbag2 expect.

    Attributes
    ----------
    name : str
    storage : {"sqlite3", "mcap"}
        rosbag2's default storage plugin of the distro.
    metadata_version : int
        The ``metadata.yaml`` version its rosbag2 writes (and reads without conversion errors).
    stamped : bool
        Whether its TurtleBot3 parameter files set ``enable_stamped_cmd_vel: true``.
    typestore : str
        rosbags' type store of the distro (message definitions and hashes).
    """

    name: str
    storage: str
    metadata_version: int
    stamped: bool
    typestore: str

    @property
    def msgtype(self) -> str:
        return TWIST_STAMPED if self.stamped else TWIST


DISTROS = {
    "humble": Distro("humble", "sqlite3", 5, False, "ros2_humble"),
    "jazzy": Distro("jazzy", "mcap", 9, True, "ros2_jazzy"),
}
DEFAULT_DISTRO = "humble"


def get_distro(distro: str | Distro) -> Distro:
    """A :class:`Distro` by name (``"humble"``, ``"jazzy"``); ValueError naming the allowed ones."""
    if isinstance(distro, Distro):
        return distro
    if distro not in DISTROS:
        raise ValueError(f"distro must be one of {sorted(DISTROS)}, got {distro!r}")
    return DISTROS[distro]


def _rosbags():
    try:
        from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("momentctl.ros2 needs rosbags: pip install 'momentctl[ros2]' (rosbags>=0.10)") from exc
    zero = QosTime(0, 0)  # RMW_DURATION_UNSPECIFIED: the middleware's default (no deadline, lifespan, lease)
    # what a cmd_vel publisher offers (rclcpp's default: reliable, volatile, keep last 10)
    qos = Qos(
        QosHistory.KEEP_LAST,
        10,
        QosReliability.RELIABLE,
        QosDurability.VOLATILE,
        zero,
        zero,
        QosLiveliness.AUTOMATIC,
        zero,
        False,
    )
    return Writer, StoragePlugin, lambda name: get_typestore(Stores(name)), qos


def _topics(topic: str, n: int) -> list[str]:
    if not isinstance(topic, str) or "{i}" not in topic:
        raise ValueError(f"topic must be a format string containing '{{i}}' (e.g. {DEFAULT_TOPIC!r}), got {topic!r}")
    names = [topic.format(i=i) for i in range(n)]
    if not all(t.startswith("/") for t in names):
        raise ValueError(f"topic must be absolute (start with '/'), got {names[0]!r}")
    return names


def robot_streams(
    signal: ControlSignal, gain=None, *, scale: Scale = DEFAULT_SCALE, spec: BurgerSpec = BURGER, saturate: bool = True
) -> dict[str, np.ndarray]:
    """The robot-unit commands a broadcast becomes on each Burger.

    Parameters
    ----------
    signal : ControlSignal
        Paper units, N intervals.
    gain : array_like, shape (n,), optional
        Robot ``i``'s command is ``gain_i (u, v)`` before the firmware's limits
        (``emulate_beta``: ``gain = beta``). Default: one stream, the broadcast (n = 1).
    scale, spec : Scale, BurgerSpec
    saturate : bool, default True
        False: a command beyond the Burger's limits raises ValueError (naming the step).

    Returns
    -------
    dict of ndarray
        ``time_s`` (N,) interval starts (s); shape (n, N): ``linear_x`` (m/s) and ``angular_z``
        (rad/s) after the limits, ``requested_linear_x`` / ``requested_angular_z`` before them,
        ``saturated`` (bool).
    """
    if not isinstance(signal, ControlSignal):
        raise TypeError(f"signal must be a ControlSignal, got {type(signal).__name__}")
    g = np.ones(1) if gain is None else np.asarray(gain, dtype=float)
    if g.ndim != 1 or g.size == 0 or not np.all(np.isfinite(g)) or np.any(g <= 0):
        raise ValueError(f"gain must be a non-empty 1-D array of positive numbers, got {gain!r}")
    ur, vr = scale.to_robot(signal.u, signal.v)
    U, V = np.outer(g, ur), np.outer(g, vr)  # (n, N): robots x steps
    try:
        u, v, _, _, sat = robot_commands(U.ravel(), V.ravel(), spec, saturate=saturate)
    except ValueError as exc:
        bad = robot_commands(U.ravel(), V.ravel(), spec)[4].reshape(U.shape)
        i, l = (int(a[0]) for a in np.nonzero(bad))
        raise ValueError(f"step {l}{f' (robot {i}, gain {g[i]:.4g})' if g.size > 1 else ''}: {exc}") from None
    return {
        "time_s": np.asarray(signal.times[:-1], dtype=float) * scale.time,
        "linear_x": v.reshape(U.shape),
        "angular_z": u.reshape(U.shape),
        "requested_linear_x": V,
        "requested_angular_z": U,
        "saturated": sat.reshape(U.shape),
    }


def broadcast_commands(
    signal: ControlSignal, *, scale: Scale = DEFAULT_SCALE, spec: BurgerSpec = BURGER, saturate: bool = True
) -> dict[str, np.ndarray]:
    """The one stream every Burger gets from a broadcast (no per-robot gain).

    Returns
    -------
    dict of ndarray, each shape (N,)
        As :func:`robot_streams` for one robot, plus ``u`` / ``v`` (applied, paper units).
    """
    c = {
        k: (v if k == "time_s" else v[0])
        for k, v in robot_streams(signal, scale=scale, spec=spec, saturate=saturate).items()
    }
    c["u"], c["v"] = scale.to_paper(c["angular_z"], c["linear_x"])
    return c


def _v5_metadata(doc: dict) -> dict:
    """rosbags' version-8 ``rosbag2_bagfile_information`` -> the version-5 fields Humble decodes."""
    info = doc["rosbag2_bagfile_information"]
    topics = [
        {
            "topic_metadata": {
                k: t["topic_metadata"][k] for k in ("name", "type", "serialization_format", "offered_qos_profiles")
            },
            "message_count": t["message_count"],
        }
        for t in info["topics_with_message_count"]
    ]
    keep = ("storage_identifier", "duration", "starting_time", "message_count")
    return {
        "rosbag2_bagfile_information": {
            "version": 5,
            **{k: info[k] for k in keep},
            "topics_with_message_count": topics,
            "compression_format": info["compression_format"],
            "compression_mode": info["compression_mode"],
            "relative_file_paths": info["relative_file_paths"],
            "files": info["files"],
        }
    }


def _to_humble(bag: Path) -> None:
    """Rewrite a rosbags version-8 sqlite3 bag's metadata (yaml file and the .db3's copy) to version 5."""
    from ruamel.yaml import YAML

    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    doc = _v5_metadata(yaml.load((bag / "metadata.yaml").read_text()))
    text = StringIO()
    yaml.dump(doc, text)
    (bag / "metadata.yaml").write_text(text.getvalue())
    inner = StringIO()
    yaml.dump(doc["rosbag2_bagfile_information"], inner)
    db = bag / doc["rosbag2_bagfile_information"]["relative_file_paths"][0]
    con = sqlite3.connect(db)
    try:
        with con:
            con.execute("UPDATE metadata SET metadata_version = 5, metadata = ?", (inner.getvalue().strip(),))
            con.execute("UPDATE schema SET ros_distro = 'humble'")
    finally:
        con.close()


def write_command_bag(
    path,
    commands: dict[str, np.ndarray],
    duration_s: float,
    n_robots: int,
    *,
    distro: str | Distro = DEFAULT_DISTRO,
    stamped: bool | None = None,
    frame_id: str = DEFAULT_FRAME_ID,
    topic: str = DEFAULT_TOPIC,
    rate_hz: float | None = 10.0,
    start_ns: int = 0,
    overwrite: bool = False,
) -> dict:
    """Write commands (from :func:`robot_streams` or :func:`broadcast_commands`) as a rosbag2 folder.

    Parameters
    ----------
    path : path-like
        The bag folder to create (``metadata.yaml`` and one ``.db3`` / ``.mcap`` file inside).
    commands : dict
        ``time_s`` (N,); ``linear_x``, ``angular_z`` of shape (N,) (the same for every robot) or
        (n_robots, N).
    duration_s : float
        End of the last interval (s); the stop command is stamped there.
    n_robots : int
    distro : {"humble", "jazzy"} or Distro, default "humble"
        Storage, metadata version and default message type (:data:`DISTROS`).
    stamped : bool, optional
        ``geometry_msgs/msg/TwistStamped`` (True) or ``Twist`` (False); default the distro's.
    frame_id : str, default "base_link"
        Header frame of a TwistStamped.
    topic : str, default ``"/tb3_{i}/cmd_vel"``
        Topic of robot ``i`` (0-based).
    rate_hz : float or None, default 10
        Messages per second within each interval (the command repeated); None: one per interval.
    start_ns : int, default 0
        Time stamp of the first message (ns), bag time and header stamp. ``ros2 bag play``
        keeps the spacing, not the stamps.
    overwrite : bool, default False
        Replace an existing folder at ``path``; otherwise that is a ValueError.

    Returns
    -------
    dict
        ``topics``, ``msgtype``, ``storage``, ``metadata_version``, ``messages_per_topic``,
        ``timestamps_ns`` (one stream's stamps).
    """
    Writer, StoragePlugin, typestore, qos = _rosbags()
    d = get_distro(distro)
    stamped = d.stamped if stamped is None else bool(stamped)
    msgtype = TWIST_STAMPED if stamped else TWIST
    store = typestore(d.typestore)
    path = Path(path)
    n = int(n_robots)
    if n < 1:
        raise ValueError(f"n_robots must be >= 1, got {n_robots}")
    topics = _topics(topic, n)
    if rate_hz is not None and not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be a positive number or None, got {rate_hz}")
    if not isinstance(frame_id, str):
        raise TypeError(f"frame_id must be a string, got {type(frame_id).__name__}")
    if path.exists() and not overwrite:
        raise ValueError(f"{path} exists; remove it or pass overwrite=True (--force)")
    t = np.asarray(commands["time_s"], dtype=float)
    lin = np.broadcast_to(np.asarray(commands["linear_x"], dtype=float), (n, t.size))
    ang = np.broadcast_to(np.asarray(commands["angular_z"], dtype=float), (n, t.size))
    ends = np.append(t[1:], float(duration_s))
    stamps, idx = [], []
    for l in range(t.size):  # over time steps, not robots
        k = 1 if rate_hz is None else max(1, int(np.ceil((ends[l] - t[l]) * rate_hz - 1e-9)))
        stamps.append(t[l] + (ends[l] - t[l]) * np.arange(k) / k)
        idx.append(np.full(k, l))
    stamps = np.concatenate(stamps + [[float(duration_s)]])
    idx = np.concatenate(idx + [[-1]])
    ns = int(start_ns) + np.rint(stamps * 1e9).astype(np.int64)
    lin = np.column_stack([lin, np.zeros(n)])  # column -1: the stop command
    ang = np.column_stack([ang, np.zeros(n)])
    T = store.types
    Vector3 = T["geometry_msgs/msg/Vector3"]

    def message(i: int, j: int, stamp: int):
        tw = T[TWIST](
            linear=Vector3(x=float(lin[i, j]), y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=float(ang[i, j]))
        )
        if not stamped:
            return tw
        hdr = T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=int(stamp // 1_000_000_000), nanosec=int(stamp % 1_000_000_000)),
            frame_id=frame_id,
        )
        return T[TWIST_STAMPED](header=hdr, twist=tw)

    # one serialization per distinct (stream, command) when robots share the stream (the broadcast)
    rows = 1 if np.all(lin == lin[:1]) and np.all(ang == ang[:1]) else n
    path.parent.mkdir(parents=True, exist_ok=True)
    tmpdir = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}."))
    tmp = tmpdir / path.name
    plugin = StoragePlugin.SQLITE3 if d.storage == "sqlite3" else StoragePlugin.MCAP
    try:
        writer = Writer(tmp, version=8 if d.metadata_version < 8 else d.metadata_version, storage_plugin=plugin)
        if d.metadata_version >= 6:
            writer.set_custom_data("momentctl.sidecar", "../export.json")
        writer.open()
        try:
            conns = [writer.add_connection(tp, msgtype, typestore=store, offered_qos_profiles=[qos]) for tp in topics]
            for stamp, j in zip(ns, idx):  # time-ordered: every robot's message at each stamp
                blobs = [bytes(store.serialize_cdr(message(i, j, int(stamp)), msgtype)) for i in range(rows)]
                for i, c in enumerate(conns):
                    writer.write(c, int(stamp), blobs[i % rows])
        finally:
            writer.close()
        if d.metadata_version == 5:
            _to_humble(tmp)
        if path.exists():
            shutil.rmtree(path)
        os.replace(tmp, path)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
    return {
        "topics": topics,
        "msgtype": msgtype,
        "storage": d.storage,
        "metadata_version": d.metadata_version,
        "messages_per_topic": int(ns.size),
        "timestamps_ns": ns,
    }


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
        The broadcast the bag carries, back in paper units (after the limits; with
        ``emulate_beta`` the requested broadcast, each robot's gain being part of the robot).
    n_saturated : int
        Intervals where a Burger limit was hit (by any robot).
    final_kinematic : ndarray, shape (n, 3)
        Expected final ``[x, y, yaw]`` of each robot (m, m, rad), kinematic model.
    final_physics : ndarray, shape (n, 3) or None
        The same from the MuJoCo replay (``physics=True``).
    topics : list of str
    distro : Distro
    msgtype : str
    physics : dict or None
        The replay's ``contact_onsets``, ``final_rms_gap_to_kinematic_m``, ``tipped``.
    """

    bag: Path
    sidecar: Path
    signal: ControlSignal
    applied: ControlSignal
    n_saturated: int
    final_kinematic: np.ndarray
    final_physics: np.ndarray | None
    topics: list
    distro: Distro
    msgtype: str
    physics: dict | None = None


def _signal_for(
    task, controller, robots: Robots, rng: np.random.Generator, n_tracked: int
) -> tuple[ControlSignal, str]:
    """An open-loop signal from a ControlSignal or a closed-loop policy run on the kinematic model."""
    if isinstance(controller, ControlSignal):
        return controller, "open-loop signal"
    from ..controllers import Policy, run_closed_loop

    if not isinstance(controller, Policy):
        raise TypeError(f"controller must be a ControlSignal or a Policy (reset/act), got {type(controller).__name__}")
    res = run_closed_loop(task, robots, controller, rng, n_tracked=n_tracked)
    return res.controls, (
        f"{type(controller).__name__} run closed loop on the kinematic model of these robots "
        f"({min(n_tracked, robots.n)} tracked), recorded open loop"
    )


def _integrate(states0: np.ndarray, u: np.ndarray, v: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """Exact unicycle motion of nominal robots under per-robot commands u, v (n, N) (paper units)."""
    s = np.asarray(states0, dtype=float).copy()
    ones = np.ones(s.shape[0])
    for l in range(dt.size):  # over time steps; every robot at once
        s = unicycle_step(s, ones, u[:, l], v[:, l], float(dt[l]))
    return s


def export_ros2(
    task,
    controller,
    robots: Robots,
    out,
    *,
    distro: str | Distro = DEFAULT_DISTRO,
    stamped: bool | None = None,
    frame_id: str = DEFAULT_FRAME_ID,
    emulate_beta: bool = False,
    scale: Scale = DEFAULT_SCALE,
    spec: BurgerSpec = BURGER,
    saturate: bool = True,
    topic: str = DEFAULT_TOPIC,
    rate_hz: float | None = 10.0,
    start_ns: int = 0,
    physics: bool = False,
    robot_contacts: bool = True,
    max_gap_m: float | None = None,
    n_tracked: int = 30,
    rng: np.random.Generator | None = None,
    controller_name: str | None = None,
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
    distro : {"humble", "jazzy"}, default "humble"
        See :data:`DISTROS` (Humble: the TurtleBot3 e-manual's main distro).
    stamped : bool, optional
        Override the distro's message type (True: TwistStamped, False: Twist).
    frame_id : str, default "base_link"
        TwistStamped header frame.
    emulate_beta : bool, default False
        Scale robot ``i``'s (v, omega) by ``beta_i`` before the firmware limits: identical
        robots then reproduce eq. (1)'s heterogeneity. Off for robots whose wheels really
        differ (their beta is physical; scaling again would square it).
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
    max_gap_m : float, optional
        With ``physics``: the replay must have no contact onset and a final RMS gap to the
        kinematic model of at most this (m; default 5 % of the target's size,
        :func:`momentctl.sim3d.default_max_gap`), else
        :class:`~momentctl.sim3d.PhysicsCheckError` is raised and nothing is written.
    n_tracked : int, default 30
        Robots a closed-loop policy observes.
    rng : numpy.random.Generator, optional
        Tracked set of a closed-loop policy (default seed 0).
    controller_name : str, optional
        Recorded in the sidecar.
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
    d = get_distro(distro)
    out = Path(out)
    topics = _topics(topic, robots.n)
    signal, how = _signal_for(task, controller, robots, np.random.default_rng(0) if rng is None else rng, n_tracked)
    if signal.n_steps != task.n_steps or not np.allclose(signal.times, task.times):
        raise ValueError(
            f"controller's grid ({signal.n_steps} steps up to {signal.times[-1]:g}) differs from task "
            f"{task.name!r}'s ({task.n_steps} steps up to {task.T:g}); use ControlSignal.resample(task.times)"
        )
    gain = np.asarray(robots.beta, dtype=float) if emulate_beta else None
    cmds = robot_streams(signal, gain, scale=scale, spec=spec, saturate=saturate)  # raises before writing anything
    sat = cmds["saturated"].any(axis=0)
    if emulate_beta:
        applied = ControlSignal(signal.times, signal.u, signal.v, {**signal.metadata, "applied": "per-robot gain beta"})
        up, vp = scale.to_paper(cmds["angular_z"], cmds["linear_x"])
        kin = _integrate(robots.states, up, vp, np.diff(signal.times))
    else:
        up, vp = scale.to_paper(cmds["angular_z"][0], cmds["linear_x"][0])
        applied = ControlSignal(signal.times, up, vp, {**signal.metadata, "applied": "Burger firmware limits"})
        kin = simulate(robots.states, robots.beta, applied)[-1]
    final_kin = np.column_stack([kin[:, :2] * scale.length, kin[:, 2]])
    final_phys, phys_info = None, None
    if physics:
        from ..sim3d.sim import check_physics, replay

        res = replay(robots, applied, scale=scale, spec=spec, robot_contacts=robot_contacts, emulate_beta=emulate_beta)
        p = res.trajectory[-1]
        final_phys = np.column_stack([p[:, :2] * scale.length, p[:, 2]])
        gap = float(np.sqrt(np.mean(np.sum((final_phys[:, :2] - final_kin[:, :2]) ** 2, 1))))
        phys_info = {
            "contact_onsets": res.contact_onsets,
            "tipped": int(res.tipped.sum()),
            "robot_contacts": bool(robot_contacts),
            "final_rms_gap_to_kinematic_m": gap,
        }
        phys_info["max_gap_m"] = check_physics(
            task, scale, res.contact_onsets, gap, max_gap_m
        )  # raises: nothing written
    duration = float(signal.times[-1] * scale.time)
    info = write_command_bag(
        out / "cmd_vel",
        cmds,
        duration,
        robots.n,
        distro=d,
        stamped=stamped,
        frame_id=frame_id,
        topic=topic,
        rate_hz=rate_hz,
        start_ns=start_ns,
        overwrite=overwrite,
    )
    s0 = robots.states
    robots_doc = [
        {
            "index": i,
            "topic": topics[i],
            "beta": float(robots.beta[i]),
            "wheel_radius_m": float(spec.wheel_radius * (1.0 if emulate_beta else robots.beta[i])),
            "command_gain": float(robots.beta[i]) if emulate_beta else 1.0,
            "saturated_steps": int(cmds["saturated"][min(i, cmds["saturated"].shape[0] - 1)].sum()),
            "initial_pose": [float(s0[i, 0] * scale.length), float(s0[i, 1] * scale.length), float(s0[i, 2])],
            "expected_final_pose_kinematic": final_kin[i].tolist(),
            **({} if final_phys is None else {"expected_final_pose_physics": final_phys[i].tolist()}),
        }
        for i in range(robots.n)
    ]
    one = lambda a: a[0].tolist() if a.shape[0] == 1 else a.tolist()  # noqa: E731  (broadcast: one stream)
    sidecar = write_json(
        out / "export.json",
        SIDECAR_FORMAT,
        _SIDECAR_VERSION,
        {
            "task": task.name,
            "reading": getattr(task.swarm, "coupling", None),
            "controller": controller_name or type(controller).__name__,
            "controller_mode": how,
            "distro": d.name,
            "emulate_beta": bool(emulate_beta),
            "bag": {
                "path": "cmd_vel",
                "storage": d.storage,
                "rosbag2_version": d.metadata_version,
                "msgtype": info["msgtype"],
                "frame_id": frame_id if info["msgtype"] == TWIST_STAMPED else None,
                "topics": topics,
                "messages_per_topic": info["messages_per_topic"],
                "rate_hz": rate_hz,
                "start_ns": int(start_ns),
                "duration_s": duration,
                "last_message": "zero command at the horizon (stop)",
            },
            "units": {
                "pose": "[x m, y m, yaw rad] in the frame of the task's patterns scaled by length_m_per_unit",
                "linear_x": "m/s",
                "angular_z": "rad/s",
            },
            "scale": {
                "length_m_per_unit": scale.length,
                "time_s_per_unit": scale.time,
                "command_period_s": float(task.tau * scale.time),
            },
            "robot_spec": asdict(spec),
            "firmware": "wheel speeds (v -+ u b/2) / r_nominal; |v| <= max_linear, |u| <= max_angular, wheels scaled "
            "together to max_wheel_speed (momentctl.sim3d.scale.robot_commands)",
            "saturate": bool(saturate),
            "saturated_steps": int(sat.sum()),
            "robots": robots_doc,
            "physics_replay": phys_info,
            "commands": {
                "time_s": cmds["time_s"].tolist(),
                "per_robot": bool(emulate_beta),
                **{
                    k: one(cmds[k].astype(int) if k == "saturated" else cmds[k])
                    for k in ("linear_x", "angular_z", "requested_linear_x", "requested_angular_z", "saturated")
                },
            },
            "metadata": run_metadata(),
        },
    )
    write_robots_yaml(out / "robots.yaml", robots_doc)
    return ROS2Export(
        out / "cmd_vel",
        sidecar,
        signal,
        applied,
        int(sat.sum()),
        final_kin,
        final_phys,
        topics,
        d,
        info["msgtype"],
        phys_info,
    )


ROBOTS_FORMAT = "momentctl.ros2.robots"


def write_robots_yaml(path, robots_doc: list[dict]) -> Path:
    """The robots file of the launch (``ros2/launch/momentctl_swarm.launch.py``): one entry per robot,
    its namespace (``tb3_<i>`` from ``/tb3_<i>/cmd_vel``), topics and the start pose to place it at.

    Parameters
    ----------
    path : path-like
    robots_doc : list of dict
        The sidecar's ``robots`` entries (``topic``, ``initial_pose`` [x m, y m, yaw rad], ``beta``).

    Returns
    -------
    Path
    """
    lines = [
        f"format: {ROBOTS_FORMAT}",
        "version: 1",
        "# place robot i at start_pose [x m, y m, yaw rad] (world frame), then launch",
        "robots:",
    ]
    for r in robots_doc:  # a handful of lines per robot, written once
        ns = r["topic"].strip("/").split("/")[0] if r["topic"].count("/") >= 2 else ""
        x, y, th = r["initial_pose"]
        lines += [
            f"  - namespace: {ns}",
            f"    cmd_vel: {r['topic']}",
            f"    odom: /{ns}/odom" if ns else "    odom: /odom",
            f"    start_pose: [{x:.4f}, {y:.4f}, {th:.4f}]",
            f"    beta: {r['beta']:.6f}",
        ]
    with atomic_open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return Path(path)


def read_sidecar(path) -> dict:
    """Read an ``export.json`` written by :func:`export_ros2` (format and version checked)."""
    return read_json(path, SIDECAR_FORMAT, _SIDECAR_VERSION)
