"""Tests of momentctl.ros2: the command bag read back with rosbags' own reader, the sidecar, and
the ROS-free node logic against the simulator's closed loop.

References: the bag's Twists are checked against the firmware mapping computed independently
here (``(v, u)`` clipped, wheels ``(v -+ u b/2)/r`` scaled together) and against the controls
MuJoCo's replay applied; the sidecar's expected final poses against eq. (1) integrated by
:func:`momentctl.simulate.simulate` and by the physics.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.rosbag2 import Reader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from momentctl import tasks  # noqa: E402
from momentctl.controls import ControlSignal  # noqa: E402
from momentctl.ros2 import SwarmCommander, twist_for  # noqa: E402
from momentctl.ros2.bag import export_ros2, read_sidecar  # noqa: E402
from momentctl.sim3d import BURGER, Scale, place_robots  # noqa: E402
from momentctl.simulate import simulate  # noqa: E402


def _firmware(u_paper, v_paper, scale):
    """Independent firmware model: returns (linear_x, angular_z, saturated) per step."""
    u = np.asarray(u_paper) / scale.time
    v = np.asarray(v_paper) * scale.length / scale.time
    sat = (np.abs(v) > BURGER.max_linear) | (np.abs(u) > BURGER.max_angular)
    v, u = np.clip(v, -BURGER.max_linear, BURGER.max_linear), np.clip(u, -BURGER.max_angular, BURGER.max_angular)
    b2, r = BURGER.wheel_separation / 2, BURGER.wheel_radius
    peak = np.maximum(np.abs(v - u * b2), np.abs(v + u * b2)) / r
    k = np.minimum(1.0, BURGER.max_wheel_speed / peak)
    sat |= k < 1 - 1e-9
    return v * k, u * k, sat


def _read_bag(path, msgtype="geometry_msgs/msg/Twist", distro="humble"):
    """Every message of a bag, read with rosbags' own reader: {topic: (k, 7) [stamp, linear xyz, angular xyz]},
    and the storage the bag's file really is (by its magic bytes)."""
    store = get_typestore(Stores.ROS2_HUMBLE if distro == "humble" else Stores.ROS2_JAZZY)
    out, headers = {}, []
    with Reader(path) as rd:
        assert {c.msgtype for c in rd.connections} == {msgtype}
        for c, stamp, raw in rd.messages():
            m = store.deserialize_cdr(raw, c.msgtype)
            if msgtype.endswith("TwistStamped"):
                headers.append((stamp, m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id))
                m = m.twist
            out.setdefault(c.topic, []).append(
                (stamp, m.linear.x, m.linear.y, m.linear.z, m.angular.x, m.angular.y, m.angular.z)
            )
    files = [f for f in Path(path).iterdir() if f.name != "metadata.yaml"]
    head = files[0].read_bytes()[:16] if len(files) == 1 else b""
    storage = "mcap" if head[:5] == b"\x89MCAP" else "sqlite3" if head == b"SQLite format 3\x00" else "other"
    msgs = {k: np.array(v) for k, v in out.items()}
    return (msgs, storage, headers) if msgtype.endswith("TwistStamped") else (msgs, storage)


@pytest.fixture(scope="module")
def short_task():
    # circle-to-circle on a 40-step grid; a few commands beyond the Burger's limits
    return tasks.get("circle-to-circle").with_(T=2.0)


def _signal(task):
    t = task.times[:-1]
    u = 2.5 * np.sin(3 * t)
    v = np.full(t.size, 1.5)
    v[[5, 17]] = 3.0  # 0.3 m/s at 2 m and 20 s per unit: beyond the Burger's 0.22 m/s
    v[30], u[30] = -2.0, 3.0  # 0.2 m/s while turning: the wheel-speed limit
    return ControlSignal(task.times, u, v)


def test_bag_round_trip_matches_the_firmware_and_the_replay(tmp_path, short_task):
    pytest.importorskip("mujoco")
    task, sc = short_task, Scale()
    sig = _signal(task)
    robots = place_robots(task.swarm, 4, np.random.default_rng(1))
    ex = export_ros2(task, sig, robots, tmp_path / "exp", scale=sc, rate_hz=4.0, start_ns=5_000, physics=True)
    msgs, storage = _read_bag(ex.bag)
    assert storage == "sqlite3"  # the default distro, Humble
    assert sorted(msgs) == [f"/tb3_{i}/cmd_vel" for i in range(4)]
    lin, ang, sat = _firmware(sig.u, sig.v, sc)
    assert sat.sum() >= 2 and ex.n_saturated == sat.sum()
    period = task.tau * sc.time  # 1 s: 4 messages per period at 4 Hz, plus the stop
    first = msgs["/tb3_0/cmd_vel"]
    for _topic, m in msgs.items():
        np.testing.assert_array_equal(m, first)  # the broadcast: every robot gets the same stream
    assert first.shape == (4 * task.n_steps + 1, 7)
    stamps = first[:, 0]
    np.testing.assert_array_equal(stamps[:-1], 5_000 + np.rint(np.arange(4 * task.n_steps) * 0.25e9))
    assert stamps[-1] == 5_000 + round(task.T * sc.time * 1e9)
    step = np.floor((stamps[:-1] - 5_000) / (period * 1e9) + 1e-9).astype(int)
    np.testing.assert_allclose(first[:-1, 1], lin[step], rtol=0, atol=1e-12)
    np.testing.assert_allclose(first[:-1, 6], ang[step], rtol=0, atol=1e-12)
    assert np.all(first[:, [2, 3, 4, 5]] == 0)
    np.testing.assert_array_equal(first[-1, 1:], 0.0)  # robots stop at the horizon
    # what MuJoCo's replay of the requested signal applies is what the bag carries
    from momentctl.sim3d import replay

    res = replay(robots, sig, scale=sc)
    ur, vr = sc.to_robot(res.applied.u, res.applied.v)
    np.testing.assert_allclose(first[:-1, 1], vr[step], atol=1e-12)
    np.testing.assert_allclose(first[:-1, 6], ur[step], atol=1e-12)
    np.testing.assert_array_equal(np.flatnonzero(res.saturated), np.flatnonzero(sat))


def test_sidecar_holds_scale_robots_and_expected_final_poses(tmp_path, short_task):
    pytest.importorskip("mujoco")
    task, sc = short_task, Scale(length=4.0, time=40.0)
    sig = ControlSignal(task.times, np.full(task.n_steps, 0.8), np.full(task.n_steps, 1.0))
    robots = place_robots(task.swarm, 3, np.random.default_rng(2), scale=sc)
    ex = export_ros2(task, sig, robots, tmp_path, scale=sc, rate_hz=None, physics=True, topic="/robot{i}/cmd_vel")
    doc = read_sidecar(ex.sidecar)
    assert doc["scale"] == {"length_m_per_unit": 4.0, "time_s_per_unit": 40.0, "command_period_s": pytest.approx(2.0)}
    assert doc["robot_spec"]["wheel_radius"] == BURGER.wheel_radius
    assert doc["robot_spec"]["wheel_separation"] == BURGER.wheel_separation
    assert doc["saturated_steps"] == 0 and doc["bag"]["storage"] == "sqlite3" and doc["distro"] == "humble"
    assert doc["bag"]["messages_per_topic"] == task.n_steps + 1
    assert doc["reading"] == task.swarm.coupling
    kin = simulate(robots.states, robots.beta, sig)[-1]
    for i, r in enumerate(doc["robots"]):
        assert r["topic"] == f"/robot{i}/cmd_vel"
        assert r["beta"] == pytest.approx(robots.beta[i])
        assert r["wheel_radius_m"] == pytest.approx(BURGER.wheel_radius * robots.beta[i])
        np.testing.assert_allclose(r["initial_pose"][:2], robots.states[i, :2] * 4.0)
        np.testing.assert_allclose(r["expected_final_pose_kinematic"][:2], kin[i, :2] * 4.0, atol=1e-9)
        np.testing.assert_allclose(r["expected_final_pose_kinematic"][2], kin[i, 2], atol=1e-9)
        # a robot that turned at 0.8 rad per unit for 2 units: the physics agrees to a few cm
        assert np.linalg.norm(np.subtract(r["expected_final_pose_physics"][:2], kin[i, :2] * 4.0)) < 0.05
    # the bag's stamps, one per 2 s command period
    msgs, _ = _read_bag(ex.bag)
    np.testing.assert_array_equal(msgs["/robot0/cmd_vel"][:, 0], np.arange(task.n_steps + 1) * 2e9)
    np.testing.assert_allclose(doc["commands"]["linear_x"], 1.0 * 4.0 / 40.0)


def test_no_saturate_refuses_and_writes_nothing(tmp_path, short_task):
    robots = place_robots(short_task.swarm, 2, np.random.default_rng(0))
    with pytest.raises(ValueError, match="exceeds the Burger's limits"):
        export_ros2(short_task, _signal(short_task), robots, tmp_path / "x", saturate=False)
    assert not (tmp_path / "x").exists()
    ok = ControlSignal.constant(0.0, 1.0, T=short_task.T, tau=short_task.tau)
    export_ros2(short_task, ok, robots, tmp_path / "y")
    with pytest.raises(ValueError, match="exists"):
        export_ros2(short_task, ok, robots, tmp_path / "y")
    with pytest.raises(ValueError, match="topic"):
        export_ros2(short_task, ok, robots, tmp_path / "z", topic="/cmd_vel")
    with pytest.raises(ValueError, match="grid"):
        export_ros2(short_task, ControlSignal.constant(0.0, 1.0, T=1.0, tau=0.05), robots, tmp_path / "w")


def test_cli_export_ros2(tmp_path):
    from momentctl.cli import main

    sig = ControlSignal.constant(0.5, 1.0, T=10.0, tau=0.05)
    sig.save(tmp_path / "sig.json")
    assert (
        main(
            [
                "export-ros2",
                "circle-to-circle",
                "--controller",
                str(tmp_path / "sig.json"),
                "--robots",
                "3",
                "--out",
                str(tmp_path / "o"),
                "--rate-hz",
                "0",
            ]
        )
        == 0
    )
    doc = read_sidecar(tmp_path / "o" / "export.json")
    assert len(doc["robots"]) == 3 and doc["bag"]["messages_per_topic"] == 201
    msgs, _ = _read_bag(tmp_path / "o" / "cmd_vel")
    np.testing.assert_allclose(msgs["/tb3_2/cmd_vel"][:-1, 6], 0.5 / 20.0)
    big = ControlSignal.constant(0.0, 2.0, T=10.0, tau=0.05)  # 0.2 m/s, within the limits
    big.save(tmp_path / "big.json")
    assert (
        main(
            [
                "export-ros2",
                "circle-to-circle",
                "--controller",
                str(tmp_path / "big.json"),
                "--out",
                str(tmp_path / "o2"),
                "--time-scale",
                "10",
                "--no-saturate",
            ]
        )
        == 2
    )  # 0.4 m/s refused


# ---------------------------------------------------------------- node logic
class _Recorder:
    """Drives toward the target mean using the tracked robots' centroid; records its observations."""

    def reset(self, task, rng):
        self.goal, self.obs = task.target.mean(), []

    def act(self, step, t, tracked_positions):
        self.obs.append(np.array(tracked_positions))
        d = self.goal - tracked_positions.mean(0)
        return float(3.0 * np.arctan2(d[1], d[0])), float(4.0 * np.linalg.norm(d))  # v beyond the bound: clipped


def test_node_logic_sends_what_the_simulator_applies(short_task):
    pytest.importorskip("mujoco")
    from momentctl.sim3d import run_policy

    task, sc = short_task, Scale()
    robots = place_robots(task.swarm, 5, np.random.default_rng(3))
    res = run_policy(task, robots, _Recorder(), np.random.default_rng(4), n_tracked=3, scale=sc)
    node = SwarmCommander(task, _Recorder(), 5, tracked=res.tracked, scale=sc)
    ur, vr = sc.to_robot(res.applied.u, res.applied.v)
    period = task.tau * sc.time
    for l in range(task.n_steps):
        poses_m = res.trajectory[l].copy()
        poses_m[:, :2] *= sc.length
        # the timer fires several times per period; the policy is asked once, at the first call
        for frac in (0.0, 0.5, 0.9):
            tw = node((l + frac) * period, poses_m if frac == 0.0 else poses_m + 1.0)
            assert tw.step == l
            assert tw.linear_x == pytest.approx(vr[l], abs=1e-12)
            assert tw.angular_z == pytest.approx(ur[l], abs=1e-12)
        assert tw.saturated == res.saturated[l]
    np.testing.assert_allclose(np.array(node.policy.obs), res.trajectory[:-1, res.tracked, :2], atol=1e-12)
    assert res.saturated.any() or np.any(np.abs(res.requested.v) == task.v_max)
    stop = node(task.T * sc.time + 0.1, poses_m)
    assert (stop.step, stop.linear_x, stop.angular_z) == (-1, 0.0, 0.0)


def test_node_logic_matches_the_kinematic_closed_loop(short_task):
    """Poses from eq. (1) integrated step by step with the node's commands = run_closed_loop."""
    from momentctl.controllers import run_closed_loop

    task, sc = short_task, Scale(length=4.0, time=40.0)
    robots = place_robots(task.swarm, 6, np.random.default_rng(5), scale=sc)
    ref = run_closed_loop(task, robots, _Recorder(), np.random.default_rng(6), n_tracked=6)
    node = SwarmCommander(task, _Recorder(), 6, tracked=ref.tracked, scale=sc)
    states = robots.states.copy()
    for l in range(task.n_steps):
        tw = node.command(l, np.column_stack([states[:, :2] * sc.length, states[:, 2]]))
        step_sig = ControlSignal(np.array([0.0, task.tau]), np.array([tw.u]), np.array([tw.v]))
        states = simulate(states, robots.beta, step_sig)[-1]
    np.testing.assert_allclose(states, ref.trajectory[-1], atol=1e-9)


def test_twist_and_commander_validate():
    tw = twist_for(1.0, 1.0)
    assert tw.linear_x == pytest.approx(0.1) and tw.angular_z == pytest.approx(0.05)
    with pytest.raises(ValueError, match="exceeds"):
        twist_for(0.0, 3.0, saturate=False)
    task = tasks.get("circle-to-circle")
    sig = ControlSignal.zeros(task.T, task.tau)
    with pytest.raises(ValueError, match="tracked"):
        SwarmCommander(task, sig, 3, tracked=[0, 3])
    node = SwarmCommander(task, sig, 3)
    with pytest.raises(ValueError, match="poses_m"):
        node.command(0, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="step"):
        node.command(task.n_steps, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="elapsed_s"):
        node.step_at(-1.0)


def test_closed_loop_policy_is_recorded_as_its_kinematic_run(tmp_path, short_task):
    from momentctl.controllers import run_closed_loop

    task, sc = short_task, Scale()
    robots = place_robots(task.swarm, 4, np.random.default_rng(7))
    ex = export_ros2(
        task, _Recorder(), robots, tmp_path, scale=sc, rate_hz=None, n_tracked=3, rng=np.random.default_rng(8)
    )
    ref = run_closed_loop(task, robots, _Recorder(), np.random.default_rng(8), n_tracked=3)
    np.testing.assert_allclose(ex.signal.v, ref.controls.v)
    msgs, _ = _read_bag(ex.bag)
    ur, vr = sc.to_robot(ref.controls.u, ref.controls.v)
    np.testing.assert_allclose(msgs["/tb3_3/cmd_vel"][:-1, 1], vr, atol=1e-12)
    np.testing.assert_allclose(msgs["/tb3_3/cmd_vel"][:-1, 6], ur, atol=1e-12)
    np.testing.assert_allclose(ex.final_kinematic[:, :2], ref.trajectory[-1, :, :2] * sc.length, atol=1e-9)
    assert "closed loop" in read_sidecar(ex.sidecar)["controller_mode"]


def test_cli_export_ros2_separated_plan_keeps_robots_apart(tmp_path):
    from momentctl.cli import main
    from momentctl.sim3d.plan import min_separation

    assert (
        main(
            [
                "export-ros2",
                "line-to-cluster",
                "--controller",
                "zero",
                "--separate",
                "--length-scale",
                "4",
                "--time-scale",
                "40",
                "--robots",
                "3",
                "--out",
                str(tmp_path),
                "--rate-hz",
                "0",
            ]
        )
        == 0
    )
    doc = read_sidecar(tmp_path / "export.json")
    L, S = doc["scale"]["length_m_per_unit"], doc["scale"]["time_s_per_unit"]
    msgs, _ = _read_bag(tmp_path / "cmd_vel")
    m = msgs["/tb3_0/cmd_vel"][:-1]
    task = tasks.get("line-to-cluster")
    sig = ControlSignal(task.times, m[:, 6] * S, m[:, 1] * S / L)  # back to paper units, from the bag alone
    start = np.array([r["initial_pose"] for r in doc["robots"]])
    start[:, :2] /= L
    kin = simulate(start, np.array([r["beta"] for r in doc["robots"]]), sig)
    assert min_separation(kin)[0] * L > 0.27
    np.testing.assert_allclose(
        kin[-1, :, :2] * L, [r["expected_final_pose_kinematic"][:2] for r in doc["robots"]], atol=1e-6
    )
    from momentctl.metrics import rkhs_error

    err = [rkhs_error(kin[k, :, :2], task.target_moments(), task.order) for k in (0, -1)]
    assert err[1] < 0.2 * err[0]  # it drove the three robots toward the cluster


@pytest.mark.parametrize("bad", ["", "file"])
def test_cli_bad_out_is_one_line_before_any_work(bad, tmp_path, capsys, monkeypatch):
    from momentctl import cli
    from momentctl.sim3d import sim

    def no_work(*a, **k):
        raise AssertionError("robots were placed before --out was checked")

    monkeypatch.setattr(sim, "place_robots", no_work)
    out = "" if bad == "" else str(tmp_path / "f.txt")
    if bad == "file":
        (tmp_path / "f.txt").write_text("x")
    assert cli.main(["export-ros2", "circle-to-circle", "--controller", "zero", "--out", out]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0]


def test_cli_numeric_options_are_checked_like_sim3d(capsys):
    from momentctl import cli

    assert cli.main(["export-ros2", "circle-to-circle", "--controller", "zero", "--robots", "0", "--out", "x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--robots" in err[0]


# ---------------------------------------------------------------- per-distro bags
# The fields each distro's rosbag2 decodes from metadata.yaml (docs/ros2.md lists the files and commits):
# Humble (ros2/rosbag2 branch humble, rosbag2_storage/src/rosbag2_storage/metadata_io.cpp,
# convert<BagMetadata>::decode and convert<TopicMetadata>::decode for version 5) and Jazzy (branch jazzy,
# rosbag2_storage/include/rosbag2_storage/yaml.hpp, the same decoders for version 9, with
# rosbag2_storage/src/rosbag2_storage/qos.cpp for the QoS list). A dict value is a nested mapping; a
# tuple (type, ...) a scalar type.
_NS = {"nanoseconds": (int,)}
_EPOCH = {"nanoseconds_since_epoch": (int,)}
_FILE = {"path": (str,), "starting_time": _EPOCH, "duration": _NS, "message_count": (int,)}
_HUMBLE_TOPIC = {"name": (str,), "type": (str,), "serialization_format": (str,), "offered_qos_profiles": (str,)}
_JAZZY_TOPIC = {**_HUMBLE_TOPIC, "offered_qos_profiles": (list,), "type_description_hash": (str,)}
_TOP = {
    "storage_identifier": (str,),
    "duration": _NS,
    "starting_time": _EPOCH,
    "message_count": (int,),
    "relative_file_paths": (list,),
    "compression_format": (str,),
    "compression_mode": (str,),
    "files": (list,),
    "topics_with_message_count": (list,),
}
REQUIRED = {
    "humble": {"version": 5, "top": {**_TOP, "version": (int,)}, "topic": _HUMBLE_TOPIC},
    "jazzy": {
        "version": 9,
        "top": {**_TOP, "version": (int,), "custom_data": (dict, type(None)), "ros_distro": (str,)},
        "topic": _JAZZY_TOPIC,
    },
}
# QoS profile fields (Humble: rosbag2_transport/src/rosbag2_transport/qos.cpp, enums as integers;
# Jazzy: rosbag2_storage/src/rosbag2_storage/qos.cpp, enums as rmw's lower-case names for version 9).
_TIME = {"sec": (int,), "nsec": (int,)}
_QOS = {
    "history": None,
    "depth": (int,),
    "reliability": None,
    "durability": None,
    "deadline": _TIME,
    "lifespan": _TIME,
    "liveliness": None,
    "liveliness_lease_duration": _TIME,
    "avoid_ros_namespace_conventions": (bool,),
}
_RMW_NAMES = {
    "history": {"system_default", "keep_last", "keep_all", "unknown"},
    "reliability": {"system_default", "reliable", "best_effort", "unknown", "best_available"},
    "durability": {"system_default", "transient_local", "volatile", "unknown", "best_available"},
    "liveliness": {"system_default", "automatic", "manual_by_topic", "unknown", "best_available"},
}


def _check_fields(node, spec, where):
    assert isinstance(node, dict), f"{where}: not a mapping"
    for key, want in spec.items():
        assert key in node, f"{where}.{key} missing"
        if isinstance(want, dict):
            _check_fields(node[key], want, f"{where}.{key}")
        elif want is not None:
            assert isinstance(node[key], want) and not (int in want and isinstance(node[key], bool)), (
                f"{where}.{key}: {type(node[key]).__name__}, expected {want}"
            )


def _check_qos(profiles, distro):
    assert len(profiles) == 1
    _check_fields(profiles[0], _QOS, "qos")
    for key, names in _RMW_NAMES.items():
        v = profiles[0][key]
        if distro == "humble":
            assert isinstance(v, int) and not isinstance(v, bool), f"Humble decodes qos.{key} as an int, got {v!r}"
        else:
            assert v in names, f"Jazzy decodes qos.{key} by rmw name, got {v!r}"


def _check_metadata(bag: Path, distro: str) -> dict:
    """metadata.yaml against the fields that distro's rosbag2 reader decodes; returns the information block."""
    from ruamel.yaml import YAML

    info = YAML(typ="safe").load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    req = REQUIRED[distro]
    assert info["version"] == req["version"]
    _check_fields(info, req["top"], "rosbag2_bagfile_information")
    if distro == "humble":  # what Humble itself writes: no field of a later version
        assert set(info) == set(req["top"])
    for t in info["topics_with_message_count"]:
        _check_fields(t, {"topic_metadata": req["topic"], "message_count": (int,)}, "topics_with_message_count[]")
        q = t["topic_metadata"]["offered_qos_profiles"]
        _check_qos(YAML(typ="safe").load(q) if distro == "humble" else q, distro)
        if distro == "humble":
            assert set(t["topic_metadata"]) == set(req["topic"])
    for f in info["files"]:
        _check_fields(f, _FILE, "files[]")
        assert (bag / f["path"]).exists()
    assert info["relative_file_paths"] == [f["path"] for f in info["files"]]
    assert info["message_count"] == sum(t["message_count"] for t in info["topics_with_message_count"])
    assert info["storage_identifier"] == {"humble": "sqlite3", "jazzy": "mcap"}[distro]
    return info


def _humble_sqlite_queries(db: Path):
    """The queries Humble's sqlite3 plugin runs on open and play (rosbag2_storage_default_plugins, branch
    humble, sqlite_storage.cpp: read_db_schema_version, fill_topics_and_types, prepare_for_reading)."""
    import sqlite3

    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        ((schema,),) = con.execute("SELECT schema_version from schema;").fetchall()
        topics = con.execute(
            "SELECT name, type, serialization_format, offered_qos_profiles FROM topics ORDER BY id;"
        ).fetchall()
        rows = con.execute(
            "SELECT data, timestamp, topics.name, messages.id FROM messages JOIN topics ON "
            "messages.topic_id = topics.id ORDER BY messages.timestamp, messages.id;"
        ).fetchall()
        ((version,),) = con.execute("SELECT metadata_version FROM metadata").fetchall()
    finally:
        con.close()
    return schema, topics, rows, version


@pytest.mark.parametrize("distro", ["humble", "jazzy"])
def test_bag_per_distro_passes_that_readers_field_checks(tmp_path, short_task, distro):
    task, sc = short_task, Scale()
    sig = _signal(task)
    robots = place_robots(task.swarm, 3, np.random.default_rng(1))
    ex = export_ros2(task, sig, robots, tmp_path / distro, scale=sc, rate_hz=2.0, start_ns=7_000_000_123, distro=distro)
    stamped = distro == "jazzy"
    msgtype = "geometry_msgs/msg/TwistStamped" if stamped else "geometry_msgs/msg/Twist"
    assert ex.msgtype == msgtype
    info = _check_metadata(ex.bag, distro)
    got = _read_bag(ex.bag, msgtype, distro)
    msgs, storage = got[0], got[1]
    assert storage == {"humble": "sqlite3", "jazzy": "mcap"}[distro]
    assert sorted(msgs) == [f"/tb3_{i}/cmd_vel" for i in range(3)]
    assert all(t["topic_metadata"]["type"] == msgtype for t in info["topics_with_message_count"])
    first = msgs["/tb3_0/cmd_vel"]
    assert first.shape == (2 * task.n_steps + 1, 7)
    lin, ang, sat = _firmware(sig.u, sig.v, sc)
    step = np.floor((first[:-1, 0] - 7_000_000_123) / (task.tau * sc.time * 1e9) + 1e-9).astype(int)
    np.testing.assert_allclose(first[:-1, 1], lin[step], atol=1e-12)
    np.testing.assert_allclose(first[:-1, 6], ang[step], atol=1e-12)
    for m in msgs.values():  # the Burger's limits, every message of every robot
        assert np.all(np.abs(m[:, 1]) <= BURGER.max_linear + 1e-12) and np.all(
            np.abs(m[:, 6]) <= BURGER.max_angular + 1e-12
        )
    if stamped:  # header stamp = bag time, frame base_link
        h = got[2]
        assert all(s == sec * 1_000_000_000 + ns and f == "base_link" for s, sec, ns, f in h)
        assert len(h) == 3 * first.shape[0]
    else:
        schema, topics, rows, version = _humble_sqlite_queries(ex.bag / info["relative_file_paths"][0])
        assert schema >= 3 and version == 5
        assert [t[0] for t in topics] == [f"/tb3_{i}/cmd_vel" for i in range(3)] and {t[1] for t in topics} == {msgtype}
        assert len(rows) == info["message_count"] == 3 * first.shape[0]
    assert read_sidecar(ex.sidecar)["bag"]["rosbag2_version"] == REQUIRED[distro]["version"]


def test_stamped_overrides_the_distros_message_type(tmp_path, short_task):
    robots = place_robots(short_task.swarm, 2, np.random.default_rng(0))
    sig = ControlSignal.constant(0.5, 1.0, T=short_task.T, tau=short_task.tau)
    ex = export_ros2(
        short_task, sig, robots, tmp_path / "h", distro="humble", stamped=True, rate_hz=None, frame_id="tb3_base"
    )
    _check_metadata(ex.bag, "humble")
    msgs, storage, headers = _read_bag(ex.bag, "geometry_msgs/msg/TwistStamped")
    assert storage == "sqlite3" and {h[3] for h in headers} == {"tb3_base"}
    ex = export_ros2(short_task, sig, robots, tmp_path / "j", distro="jazzy", stamped=False, rate_hz=None)
    _check_metadata(ex.bag, "jazzy")
    assert _read_bag(ex.bag, "geometry_msgs/msg/Twist", "jazzy")[1] == "mcap"
    with pytest.raises(ValueError, match="distro"):
        export_ros2(short_task, sig, robots, tmp_path / "x", distro="iron")


# ---------------------------------------------------------------- --emulate-beta
def test_emulate_beta_scales_each_robots_command_by_its_beta(tmp_path, short_task):
    task, sc = short_task, Scale()
    robots = place_robots(task.swarm, 4, np.random.default_rng(2))
    t = task.times[:-1]
    v = np.full(t.size, 1.0)  # 0.1 m/s: beta <= 1.2 stays < 0.22
    v[10] = 2.15  # 0.215 m/s: robots with beta > 1.023 saturate at step 10
    sig = ControlSignal(task.times, 1.5 * np.sin(2 * t), v)
    ex = export_ros2(task, sig, robots, tmp_path, scale=sc, rate_hz=None, emulate_beta=True)
    msgs, _ = _read_bag(ex.bag)
    doc = read_sidecar(ex.sidecar)
    assert doc["emulate_beta"] is True and doc["commands"]["per_robot"] is True
    b = robots.beta
    for i in range(4):
        m = msgs[f"/tb3_{i}/cmd_vel"][:-1]
        lin, ang, sat = _firmware(b[i] * sig.u, b[i] * sig.v, sc)  # a robot of factor beta_i, independent model
        np.testing.assert_allclose(m[:, 1], lin, atol=1e-12)
        np.testing.assert_allclose(m[:, 6], ang, atol=1e-12)
        assert doc["robots"][i]["command_gain"] == pytest.approx(b[i])
        assert doc["robots"][i]["wheel_radius_m"] == BURGER.wheel_radius  # identical robots
        assert (
            doc["robots"][i]["saturated_steps"] == sat.sum() == (1 if b[i] * 2.15 * sc.length / sc.time > 0.22 else 0)
        )
    assert ex.n_saturated == int(np.any(b * 0.215 > 0.22))
    # unsaturated robots end where eq. (1) puts a robot of factor beta under the broadcast
    kin = simulate(robots.states, b, sig)[-1]
    ok = b * 0.215 <= 0.22
    np.testing.assert_allclose(ex.final_kinematic[ok, :2], kin[ok, :2] * sc.length, atol=1e-9)
    # off (the default): one broadcast stream, wheels carry beta
    ex2 = export_ros2(task, sig, robots, tmp_path / "off", scale=sc, rate_hz=None)
    m2, _ = _read_bag(ex2.bag)
    np.testing.assert_array_equal(m2["/tb3_0/cmd_vel"], m2["/tb3_3/cmd_vel"])
    assert read_sidecar(ex2.sidecar)["robots"][3]["wheel_radius_m"] == pytest.approx(BURGER.wheel_radius * b[3])


def test_emulated_beta_on_identical_mujoco_robots_matches_eq1(tmp_path, short_task):
    pytest.importorskip("mujoco")
    task, sc = short_task, Scale()
    robots = place_robots(task.swarm, 3, np.random.default_rng(4))
    sig = ControlSignal(task.times, np.full(task.n_steps, 1.0), np.full(task.n_steps, 1.2))
    ex = export_ros2(task, sig, robots, tmp_path, scale=sc, rate_hz=None, emulate_beta=True, physics=True)
    assert ex.n_saturated == 0
    kin = simulate(robots.states, robots.beta, sig)[-1, :, :2] * sc.length
    gap = np.linalg.norm(ex.final_physics[:, :2] - kin, axis=1)
    travelled = robots.beta * 1.2 * task.T * sc.length
    assert np.all(gap < 0.01 * travelled)
    assert ex.physics["contact_onsets"] == 0


# ---------------------------------------------------------------- the MPC node, ROS-free, on recorded poses
def _odometry(world_m: np.ndarray, start_m: np.ndarray) -> np.ndarray:
    """What each robot's nav_msgs/Odometry reports: its pose in its own odom frame (origin = its start pose)."""
    d = world_m[:, :2] - start_m[:, :2]
    c, s = np.cos(start_m[:, 2]), np.sin(start_m[:, 2])
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], world_m[:, 2] - start_m[:, 2]])


@pytest.mark.parametrize("source", ["odometry", "mocap"])
def test_mpc_node_on_recorded_poses_sends_the_closed_loops_controls(tmp_path, short_task, source):
    """The kinematic closed loop of the adaptive MPC (run_closed_loop) records every robot's pose; the node's
    logic, built from the exported node configuration and fed those poses as odometry (in each robot's odom
    frame) or motion capture messages, must send the same commands, re-plan included."""
    from momentctl.controllers import run_closed_loop
    from momentctl.mpc import AdaptiveMPCPolicy
    from momentctl.ros2.node_logic import commander_from_config, read_node_config, write_node_config
    from momentctl.swarm import Robots

    task, sc = short_task, Scale()
    placed = place_robots(task.swarm, 5, np.random.default_rng(6))
    robots = Robots(placed.states, np.array([1.12, 1.15, 1.18, 1.1, 1.16]))  # a batch far off the design law
    t = task.times[:-1]
    plan = ControlSignal(task.times, 1.2 * np.cos(1.5 * t), 1.0 + 0.3 * np.sin(t))
    ref_policy = AdaptiveMPCPolicy(plan, replan_every=20)
    ref = run_closed_loop(task, robots, ref_policy, np.random.default_rng(0), n_tracked=5)
    assert [r.action for r in ref_policy.records] == ["replanned"]  # the law was rejected: a real re-plan
    ex = export_ros2(task, plan, robots, tmp_path, scale=sc, rate_hz=None, distro="jazzy")
    cfg = write_node_config(
        tmp_path / "node_config.json",
        task,
        plan,
        read_sidecar(ex.sidecar),
        pose_source=source,
        mpc={"replan_every": 20},
    )
    doc = read_node_config(cfg)
    assert doc["command"]["msgtype"] == "geometry_msgs/msg/TwistStamped" and doc["pose"]["source"] == source
    commander, tracker = commander_from_config(doc)
    start = np.array(doc["start_poses_m"])
    period = task.tau * sc.time
    for l in range(task.n_steps):
        world = np.column_stack([ref.trajectory[l, :, :2] * sc.length, ref.trajectory[l, :, 2]])
        msg = _odometry(world, start) if source == "odometry" else world
        for i, (x, y, yaw) in enumerate(msg):  # one message per robot, as the subscriptions deliver them
            tracker.update(i, x, y, 0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2))
        assert tracker.complete
        np.testing.assert_allclose(tracker.poses()[:, :2], world[:, :2], atol=1e-9)
        tw = commander.twists((l + 0.3) * period, tracker.poses())
        assert tw.step == l
        assert (tw.u, tw.v) == pytest.approx((ref.controls.u[l], ref.controls.v[l]), abs=1e-6)
        ur, vr = sc.to_robot(tw.u, tw.v)
        np.testing.assert_allclose(tw.linear_x, vr, atol=1e-12)  # no emulation: gain 1, within the limits
    assert [r.action for r in commander.policy.records] == ["replanned"]
    assert commander.twists(task.T * sc.time + 1.0, tracker.poses()).step == -1


def test_pose_tracker_validates():
    from momentctl.ros2.node_logic import PoseTracker, yaw_from_quaternion

    assert yaw_from_quaternion(0, 0, np.sin(0.4), np.cos(0.4)) == pytest.approx(0.8)
    with pytest.raises(ValueError, match="start_poses_m"):
        PoseTracker(2, "odometry")
    with pytest.raises(ValueError, match="source"):
        PoseTracker(2, "gps")
    tr = PoseTracker(2, "odometry", [[1.0, 2.0, np.pi / 2], [0.0, 0.0, 0.0]])
    tr.update(0, 1.0, 0.0, 0, 0, 0, 1)  # 1 m forward in its odom frame = +y in the world
    assert not tr.complete
    np.testing.assert_allclose(tr.poses()[0], [1.0, 3.0, np.pi / 2], atol=1e-12)
    with pytest.raises(ValueError, match="robot index"):
        tr.update(2, 0, 0, 0, 0, 0, 1)


def test_cli_export_mpc_writes_the_node_configuration(tmp_path, monkeypatch):
    from momentctl.cli import main
    from momentctl.ros2.node_logic import read_node_config

    short = tasks.get("circle-to-circle").with_(name="circle-to-circle-2", T=2.0)  # a quick first-plan OCP
    monkeypatch.setitem(tasks._REGISTRY, short.name, short)
    assert (
        main(
            [
                "export-ros2",
                short.name,
                "--controller",
                "mpc",
                "--robots",
                "3",
                "--out",
                str(tmp_path / "o"),
                "--rate-hz",
                "0",
                "--distro",
                "jazzy",
                "--pose-source",
                "mocap",
                "--emulate-beta",
            ]
        )
        == 0
    )
    doc = read_node_config(tmp_path / "o" / "node_config.json")
    side = read_sidecar(tmp_path / "o" / "export.json")
    assert doc["pose"] == {
        "source": "mocap",
        "msgtype": "geometry_msgs/msg/PoseStamped",
        "topic": "/mocap/tb3_{i}/pose",
    }
    assert doc["command"]["topics"] == [f"/tb3_{i}/cmd_vel" for i in range(3)]
    assert doc["command"]["msgtype"] == "geometry_msgs/msg/TwistStamped" and doc["command"]["emulate_beta"] is True
    assert doc["command"]["gain"] == pytest.approx([r["beta"] for r in side["robots"]])
    assert doc["mpc"]["replan_every"] == 10 and len(doc["plan"]["u"]) == short.n_steps
    assert doc["task"]["name"] == short.name and doc["task"]["T"] == 2.0
    # the bag holds the first plan, robot i's command scaled by its beta
    b = side["robots"][1]["beta"]
    np.testing.assert_allclose(side["commands"]["requested_linear_x"][1], np.array(doc["plan"]["v"]) * 2.0 / 20.0 * b)


# ---------------------------------------------------------------- fail loudly
def test_cli_colliding_plan_exits_3_in_one_line_and_writes_nothing(tmp_path, capsys, monkeypatch):
    """Three Burgers nose to tail on line-to-cluster's segment, the fastest (beta 1.05) behind the slower
    ones: driving straight at 0.2 m/s for 40 s it closes the 0.67 m gap (relative speed ~0.03 m/s) and
    rear-ends them; --physics must refuse the plan in one line naming --separate and write nothing."""
    pytest.importorskip("mujoco")
    from momentctl.cli import main

    short = tasks.get("line-to-cluster").with_(name="line-to-cluster-2", T=2.0)
    monkeypatch.setitem(tasks._REGISTRY, short.name, short)
    r = place_robots(short.swarm, 3, np.random.default_rng(0))
    assert np.all(np.diff(r.states[:, 0]) > 0) and np.all(np.diff(r.beta) < 0)  # faster robots behind
    ControlSignal.constant(0.0, 2.0, T=2.0, tau=0.05).save(tmp_path / "straight.json")
    out = tmp_path / "o"
    argv = [
        "export-ros2",
        short.name,
        "--controller",
        str(tmp_path / "straight.json"),
        "--robots",
        "3",
        "--out",
        str(out),
        "--physics",
    ]
    assert main(argv) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "contact onsets" in err[0] and "--separate" in err[0]
    assert not (out / "cmd_vel").exists() and not (out / "export.json").exists()


# ---------------------------------------------------------------- launch file and robots YAML
ROOT = Path(__file__).resolve().parents[1]


def test_launch_file_parses_and_declares_its_arguments():
    import ast

    src = (ROOT / "ros2" / "launch" / "momentctl_swarm.launch.py").read_text()
    tree = ast.parse(src)
    compile(src, "momentctl_swarm.launch.py", "exec")
    funcs = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert {"generate_launch_description", "load_robots"} <= funcs
    declared = {
        n.args[0].value
        for n in ast.walk(tree)
        if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "DeclareLaunchArgument"
    }
    assert declared == {"export", "mode", "robots"}
    assert "ros2_swarm_node.py" in src and '"bag", "play"' in src
    node = (ROOT / "scripts" / "ros2_swarm_node.py").read_text()
    compile(node, "ros2_swarm_node.py", "exec")  # rclpy is imported inside main(): the module compiles here
    assert "TwistStamped" in node and "Odometry" in node and "PoseStamped" in node


def test_robots_yaml_files_load_and_match_the_export(tmp_path, short_task):
    from ruamel.yaml import YAML

    yaml = YAML(typ="safe")
    default = yaml.load((ROOT / "ros2" / "config" / "robots.yaml").read_text())
    assert default["format"] == "momentctl.ros2.robots" and default["version"] == 1
    assert [r["namespace"] for r in default["robots"]] == [f"tb3_{i}" for i in range(10)]
    assert all(r["cmd_vel"] == f"/{r['namespace']}/cmd_vel" for r in default["robots"])
    robots = place_robots(short_task.swarm, 4, np.random.default_rng(3))
    ex = export_ros2(short_task, ControlSignal.zeros(short_task.T, short_task.tau), robots, tmp_path, rate_hz=None)
    doc = yaml.load((tmp_path / "robots.yaml").read_text())
    side = read_sidecar(ex.sidecar)
    assert [r["namespace"] for r in doc["robots"]] == [f"tb3_{i}" for i in range(4)]
    for r, s in zip(doc["robots"], side["robots"]):
        assert r["cmd_vel"] == s["topic"]
        np.testing.assert_allclose(r["start_pose"], s["initial_pose"], atol=1e-4)


def test_node_configuration_of_a_task_file_task_carries_the_task(tmp_path, short_task):
    from momentctl.ros2.node_logic import commander_from_config, read_node_config, write_node_config

    mine = short_task.with_(name="my-own-circles")  # not registered: a task file's task
    robots = place_robots(mine.swarm, 2, np.random.default_rng(0))
    plan = ControlSignal.constant(0.5, 1.0, T=mine.T, tau=mine.tau)
    ex = export_ros2(mine, plan, robots, tmp_path, rate_hz=None)
    cfg = write_node_config(tmp_path / "node_config.json", mine, plan, read_sidecar(ex.sidecar))
    doc = read_node_config(cfg)
    assert doc["task"] == {"file": "task.toml"} and (tmp_path / "task.toml").exists()
    commander, _ = commander_from_config(doc, folder=tmp_path)
    assert commander.task.name == "my-own-circles" and commander.task.n_steps == mine.n_steps
    np.testing.assert_allclose(commander.task.target_moments(), mine.target_moments(), atol=1e-12)


def test_node_mpc_defaults_are_the_policys():
    import dataclasses

    from momentctl.mpc import AdaptiveMPCPolicy
    from momentctl.ros2.node_logic import MPC_DEFAULTS

    defaults = {f.name: f.default for f in dataclasses.fields(AdaptiveMPCPolicy)}
    assert {k: defaults[k] for k in MPC_DEFAULTS} == MPC_DEFAULTS
