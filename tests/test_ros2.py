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


def _read_bag(path):
    store = get_typestore(Stores.ROS2_HUMBLE)
    out = {}
    with Reader(path) as rd:
        assert {c.msgtype for c in rd.connections} == {"geometry_msgs/msg/Twist"}
        for c, stamp, raw in rd.messages():
            m = store.deserialize_cdr(raw, c.msgtype)
            out.setdefault(c.topic, []).append((stamp, m.linear.x, m.linear.y, m.linear.z, m.angular.x, m.angular.y,
                                                m.angular.z))
    mcaps = list(Path(path).glob("*.mcap"))
    storage = "mcap" if len(mcaps) == 1 and mcaps[0].read_bytes()[:5] == b"\x89MCAP" else "other"
    return {k: np.array(v) for k, v in out.items()}, storage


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
    assert storage == "mcap"
    assert sorted(msgs) == [f"/tb3_{i}/cmd_vel" for i in range(4)]
    lin, ang, sat = _firmware(sig.u, sig.v, sc)
    assert sat.sum() >= 2 and ex.n_saturated == sat.sum()
    period = task.tau * sc.time  # 1 s: 4 messages per period at 4 Hz, plus the stop
    first = msgs["/tb3_0/cmd_vel"]
    for topic, m in msgs.items():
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
    assert doc["saturated_steps"] == 0 and doc["bag"]["storage"] == "mcap"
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
    assert main(["export-ros2", "circle-to-circle", "--controller", str(tmp_path / "sig.json"), "--robots", "3",
                 "--out", str(tmp_path / "o"), "--rate-hz", "0"]) == 0
    doc = read_sidecar(tmp_path / "o" / "export.json")
    assert len(doc["robots"]) == 3 and doc["bag"]["messages_per_topic"] == 201
    msgs, _ = _read_bag(tmp_path / "o" / "cmd_vel")
    np.testing.assert_allclose(msgs["/tb3_2/cmd_vel"][:-1, 6], 0.5 / 20.0)
    big = ControlSignal.constant(0.0, 2.0, T=10.0, tau=0.05)  # 0.2 m/s, within the limits
    big.save(tmp_path / "big.json")
    assert main(["export-ros2", "circle-to-circle", "--controller", str(tmp_path / "big.json"), "--out",
                 str(tmp_path / "o2"), "--time-scale", "10", "--no-saturate"]) == 2  # 0.4 m/s refused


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
    ex = export_ros2(task, _Recorder(), robots, tmp_path, scale=sc, rate_hz=None, n_tracked=3,
                     rng=np.random.default_rng(8))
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

    assert main(["export-ros2", "line-to-cluster", "--controller", "zero", "--separate", "--length-scale", "4",
                 "--time-scale", "40", "--robots", "3", "--out", str(tmp_path), "--rate-hz", "0"]) == 0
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
    np.testing.assert_allclose(kin[-1, :, :2] * L, [r["expected_final_pose_kinematic"][:2] for r in doc["robots"]],
                               atol=1e-6)
    assert np.abs(sig.v).max() > 0.5  # it did drive somewhere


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
