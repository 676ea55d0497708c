"""Tests of momentctl.sim3d: the MuJoCo TurtleBot3 swarm against the kinematic model of eq. (1).

Tolerances: over a run of a few metres the physics may trail the unicycle by the wheels' contact
penetration (~0.1 mm on a 33 mm rolling radius) and the wheel-friction tracking error of the
velocity loop; we allow 1 % of the distance travelled for straight driving and 2 % of the arc
length (and 0.02 rad of heading) for turning.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import momentctl.sim3d  # noqa: E402,F401  (sets MUJOCO_GL=egl before MuJoCo's first import)

pytest.importorskip("mujoco")

from momentctl import tasks  # noqa: E402
from momentctl.controls import ControlSignal  # noqa: E402
from momentctl.metrics import rkhs_error  # noqa: E402
from momentctl.sim3d import (  # noqa: E402
    BURGER,
    Scale,
    Sim3DResult,
    TurtleBotSwarm,
    compare_kinematic,
    place_robots,
    replay,
    robot_command,
    run_policy,
)
from momentctl.simulate import simulate  # noqa: E402
from momentctl.swarm import Robots  # noqa: E402


def robots(states, beta):
    return Robots(np.asarray(states, dtype=float), np.asarray(beta, dtype=float))


# ---------------------------------------------------------------- one robot vs eq. (1)
def test_straight_drive_matches_kinematics():
    r = robots([[0.0, 0.0, 0.3]], [1.0])
    sig = ControlSignal.constant(0.0, 1.5, T=4.0, tau=0.05)  # 0.15 m/s for 80 s: 12 m... in units: 6
    res = replay(r, sig)
    kin = simulate(r.states, r.beta, sig)
    dist = np.linalg.norm(kin[-1, 0, :2] - kin[0, 0, :2])
    gap = np.linalg.norm(res.trajectory[-1, 0, :2] - kin[-1, 0, :2])
    assert dist == pytest.approx(6.0)
    assert gap < 0.01 * dist
    assert abs(res.trajectory[-1, 0, 2] - 0.3) < 0.005
    assert res.n_saturated == 0 and not res.tipped.any()


def test_turning_matches_kinematics():
    # a circle of radius v / u = 0.5 units, more than one full turn: heading must be unwrapped
    r = robots([[0.0, 0.0, 0.0]], [0.9])
    sig = ControlSignal.constant(2.0, 1.0, T=4.0, tau=0.05)
    res = replay(r, sig)
    kin = simulate(r.states, r.beta, sig)
    arc = 0.9 * 1.0 * 4.0
    assert kin[-1, 0, 2] == pytest.approx(0.9 * 2.0 * 4.0)  # 7.2 rad > 2 pi
    assert abs(res.trajectory[-1, 0, 2] - kin[-1, 0, 2]) < 0.02
    assert np.max(np.linalg.norm(res.trajectory[:, 0, :2] - kin[:, 0, :2], axis=1)) < 0.02 * arc


def test_larger_wheels_cover_proportionally_more_distance():
    # firmware converts (v, u) with the NOMINAL radius, so beta = 1.2 must go 1.2x as far
    r = robots([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]], [1.0, 1.2])
    res = replay(r, ControlSignal.constant(0.0, 1.0, T=3.0, tau=0.05))
    d = np.linalg.norm(res.trajectory[-1, :, :2] - res.trajectory[0, :, :2], axis=1)
    assert d[1] / d[0] == pytest.approx(1.2, rel=0.005)
    assert d[0] == pytest.approx(3.0, rel=0.01)


def test_wheel_speeds_use_the_nominal_radius():
    c = robot_command(1.0, 0.1)
    b2, r = BURGER.wheel_separation / 2, BURGER.wheel_radius
    assert (c.wheel_left, c.wheel_right) == pytest.approx(((0.1 - b2) / r, (0.1 + b2) / r))
    assert not c.saturated


# ---------------------------------------------------------------- contacts
def test_robots_driven_into_each_other_collide():
    # head on, 1 m apart, 0.2 m/s each for 10 s: the unicycles would pass through each other
    r = robots([[-0.25, 0.0, 0.0], [0.25, 0.0, np.pi]], [1.0, 1.0])
    sc = Scale(length=2.0, time=10.0)
    sig = ControlSignal.constant(0.0, 1.0, T=1.0, tau=0.05)
    res = replay(r, sig, scale=sc)
    kin = simulate(r.states, r.beta, sig)
    assert kin[-1, 0, 0] > kin[-1, 1, 0]  # kinematic: swapped sides
    # body centres sit BURGER.base_offset behind the axle
    th = res.trajectory[..., 2]
    centre = res.trajectory[..., :2] * sc.length + BURGER.base_offset * np.stack([np.cos(th), np.sin(th)], -1)
    dist = np.linalg.norm(centre[:, 0] - centre[:, 1], axis=1)
    body = BURGER.base_size[0]
    assert dist.min() > 0.9 * body  # they stop at about one body length
    assert dist[-1] < 1.3 * body  # and are pressed together, not bounced away
    assert res.trajectory[-1, 0, 0] < res.trajectory[-1, 1, 0]
    assert res.contact_onsets >= 1
    assert not res.tipped.any()
    # the same run with robot-robot contacts disabled follows the kinematic model through the other robot
    ghost = replay(r, sig, scale=sc, robot_contacts=False)
    assert ghost.contact_onsets == 0
    np.testing.assert_allclose(ghost.trajectory[-1, :, :2], kin[-1, :, :2], atol=0.01)


def test_robots_apart_do_not_touch():
    r = robots([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]], [1.0, 1.1])
    res = replay(r, ControlSignal.constant(0.5, 0.5, T=1.0, tau=0.05))
    assert res.contact_onsets == 0


# ---------------------------------------------------------------- limits, saturation, bad input
def test_default_scale_fits_the_paper_bounds():
    for name in ("circle-to-circle", "line-to-cluster"):
        t = tasks.get(name)
        assert Scale().fits(t.u_max, t.v_max)
        assert Scale().max_wheel_speed(t.u_max, t.v_max) <= BURGER.max_wheel_speed
    assert not Scale(time=10.0).fits(3.0, 2.0)  # 0.42 m/s would be needed


def test_beyond_limits_raises_without_saturation_and_is_counted_with_it():
    r = robots([[0.0, 0.0, 0.0]], [1.0])
    v = np.zeros(20)
    v[[3, 7, 8]] = 3.0  # 0.3 m/s > 0.22 m/s at the default scale
    sig = ControlSignal(np.linspace(0, 1, 21), np.zeros(20), v)
    with pytest.raises(ValueError, match="exceeds the Burger's limits"):
        replay(r, sig, saturate=False)
    res = replay(r, sig, saturate=True)
    assert res.n_saturated == 3
    assert np.flatnonzero(res.saturated).tolist() == [3, 7, 8]
    ur, vr = Scale().to_robot(res.applied.u, res.applied.v)
    assert np.all(np.abs(vr) + np.abs(ur) * BURGER.wheel_separation / 2 <= BURGER.max_linear + 1e-12)
    assert res.applied.v[3] == pytest.approx(BURGER.max_linear * 20 / 2)
    np.testing.assert_array_equal(res.requested.v, v)


def test_bad_inputs_raise_clear_errors():
    sig = ControlSignal.constant(0.0, 1.0, T=0.5, tau=0.05)
    with pytest.raises(ValueError, match="beta"):
        replay(robots([[0, 0, 0], [1, 0, 0]], [1.0, 0.0]), sig)
    with pytest.raises(ValueError, match="beta"):
        TurtleBotSwarm(robots([[0, 0, 0]], [-1.0]))
    with pytest.raises(ValueError, match="N >= 1"):
        replay(Robots(np.zeros((0, 3)), np.zeros(0)), sig)
    with pytest.raises(ValueError, match="n must be"):
        place_robots(tasks.get("circle-to-circle").swarm, 0, np.random.default_rng(0))
    with pytest.raises(TypeError, match="ControlSignal"):
        replay(robots([[0, 0, 0]], [1.0]), np.zeros((10, 2)))
    with pytest.raises(ValueError, match="length"):
        Scale(length=0.0)
    with pytest.raises(ValueError, match="too small|apart"):
        place_robots(tasks.get("line-to-cluster").swarm, 30, np.random.default_rng(0))


# ---------------------------------------------------------------- placement, closed loop, comparison
def test_placement_keeps_robots_apart_and_on_the_pattern():
    rng = np.random.default_rng(3)
    for name in ("circle-to-circle", "line-to-cluster", "cluster-to-two-clusters"):
        t = tasks.get(name)
        r = place_robots(t.swarm, 10, rng)
        d = np.linalg.norm(r.positions[:, None] - r.positions[None], axis=-1)[np.triu_indices(10, 1)]
        assert d.min() >= 0.1 - 1e-9  # 0.2 m at 2 m per unit
        assert np.all((r.beta >= 0.8) & (r.beta <= 1.2))
        lo, hi = t.swarm.initial.bounds()
        assert np.all(r.positions >= lo - 1e-9) and np.all(r.positions <= hi + 1e-9)


class _GoToTarget:
    """Turn to face the target mean (all robots start at heading 0) and drive there; records observations."""

    def reset(self, task, rng):
        self.goal, self.obs = task.target.mean(), []

    def act(self, step, t, tracked_positions):
        self.obs.append(np.array(tracked_positions))
        d = self.goal - tracked_positions.mean(0)
        return 0.0, float(np.clip(2.0 * d[0], -2, 2))


def test_closed_loop_policy_observes_the_physics():
    task = tasks.get("circle-to-circle")
    rng = np.random.default_rng(1)
    r = place_robots(task.swarm, 6, rng)
    pol = _GoToTarget()
    res = run_policy(task.with_(T=2.0), r, pol, np.random.default_rng(2), n_tracked=4)
    assert res.tracked.size == 4
    obs = np.array(pol.obs)
    np.testing.assert_allclose(obs, res.trajectory[:-1, res.tracked, :2])
    # the swarm's x-mean moved toward the target's (0) from -1
    assert res.trajectory[-1, :, 0].mean() > res.trajectory[0, :, 0].mean() + 0.3
    # tracking every robot, the same policy closed loop on the kinematic model ends close by
    full = run_policy(task.with_(T=2.0), r, pol, np.random.default_rng(2), n_tracked=6)
    dev = compare_kinematic(full, task.with_(T=2.0), np.random.default_rng(0), w2_draws=2, policy=pol)
    assert dev.rms_final < 0.01
    assert 0.1 < np.abs(full.trajectory[-1, :, 0] - full.trajectory[0, :, 0]).min()  # they did move
    # an open-loop signal through run_policy equals replay (determinism)
    sig = res.applied
    a = run_policy(task.with_(T=2.0), r, sig, np.random.default_rng(5)).trajectory
    b = replay(r, sig).trajectory
    np.testing.assert_allclose(a, b)


def test_compare_kinematic_scores_like_the_metrics_module(tmp_path):
    task = tasks.get("circle-to-circle")
    r = place_robots(task.swarm, 5, np.random.default_rng(4))
    sig = ControlSignal(task.times[:41], np.full(40, 0.6), np.full(40, 1.0))
    res = replay(r, sig)
    dev = compare_kinematic(res, task, np.random.default_rng(0), w2_draws=3)
    kin = simulate(r.states, r.beta, res.applied)
    np.testing.assert_allclose(dev.kinematic_trajectory, kin)
    assert dev.rkhs_kinematic == pytest.approx(float(rkhs_error(kin[-1, :, :2], task.target_moments(), task.order)))
    assert dev.rkhs_physics == pytest.approx(
        float(rkhs_error(res.trajectory[-1, :, :2], task.target_moments(), task.order))
    )
    assert dev.rms_final < 0.01  # 2 m travelled: < 2 cm apart
    assert dev.collisions_physics.count == dev.collisions_kinematic.count == 0
    # save / load round trip
    res.save(tmp_path / "run.json")
    back = Sim3DResult.load(tmp_path / "run.json")
    np.testing.assert_allclose(back.trajectory, res.trajectory)
    np.testing.assert_array_equal(back.saturated, res.saturated)
    assert back.scale == res.scale


def test_import_momentctl_does_not_import_mujoco():
    code = (
        "import sys, momentctl, momentctl.sim3d, momentctl.sim3d.cli; "
        "assert 'mujoco' not in sys.modules, 'mujoco imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_topdown_render_shows_robots_where_they_are():
    from momentctl.sim3d.render import render_topdown

    sim = TurtleBotSwarm(robots([[1.0, 1.0, 0.0]], [1.0]))
    try:
        img = render_topdown(sim, [[1.0, 1.0, 0.0]], (0.0, 2.0, 0.0, 2.0), width=200)
    except RuntimeError as exc:
        pytest.skip(f"no headless GL here: {exc}")
    assert img.shape == (200, 200, 3)
    coloured = np.abs(img.astype(int) - img.mean(axis=2, keepdims=True)).sum(2) > 60
    ys, xs = np.nonzero(coloured)
    assert xs.size > 0
    # robot at the image centre (its body sits a little behind the axle, i.e. to the left)
    assert abs(xs.mean() - 100) < 6 and abs(ys.mean() - 100) < 4


def test_cli_replays_a_control_signal_file(tmp_path):
    import argparse

    from momentctl.sim3d.cli import add_subparser

    sig = ControlSignal.constant(0.0, 0.5, T=10.0, tau=0.05)
    sig.save(tmp_path / "sig.json")
    parser = argparse.ArgumentParser()
    add_subparser(parser.add_subparsers(dest="cmd"))
    args = parser.parse_args(
        [
            "sim3d",
            "circle-to-circle",
            "--controller",
            str(tmp_path / "sig.json"),
            "--robots",
            "2",
            "--out",
            str(tmp_path / "out"),
            "--no-progress",
            "--seed",
            "3",
        ]
    )
    assert args.func(args) == 0
    back = Sim3DResult.load(tmp_path / "out" / "run.json")
    r = place_robots(tasks.get("circle-to-circle").swarm, 2, np.random.default_rng(3))
    np.testing.assert_allclose(back.robots.beta, r.beta)  # the seed fixes the robots
    kin = simulate(r.states, r.beta, sig)
    np.testing.assert_allclose(back.trajectory[-1, :, :2], kin[-1, :, :2], atol=0.01)


def test_cli_zero_controller(tmp_path):
    import argparse

    from momentctl.sim3d.cli import add_subparser

    parser = argparse.ArgumentParser()
    add_subparser(parser.add_subparsers(dest="cmd"))
    args = parser.parse_args(
        ["sim3d", "circle-to-circle", "--controller", "zero", "--robots", "3", "--out", str(tmp_path), "--no-progress"]
    )
    assert args.func(args) == 0
    for f in ("run.json", "controls.json", "metrics.json", "figure.png"):
        assert (tmp_path / f).stat().st_size > 0
    back = Sim3DResult.load(tmp_path / "run.json")
    np.testing.assert_allclose(back.trajectory[-1], back.trajectory[0], atol=1e-4)  # zero input: nobody moves


@pytest.mark.slow
def test_paper_scale_circle_to_circle_replay():
    """10 robots, the paper's 200-step horizon, a smooth drive: physics within 2 cm of eq. (1)."""
    task = tasks.get("circle-to-circle")
    r = place_robots(task.swarm, 10, np.random.default_rng(0))
    t = task.times[:-1]
    sig = ControlSignal(task.times, 0.4 * np.sin(0.6 * t), np.full(200, 0.1))
    res = replay(r, sig)
    dev = compare_kinematic(res, task, np.random.default_rng(0))
    assert dev.rms_final_m < 0.02
    assert res.n_saturated == 0


def test_mp4_video_has_every_frame_at_an_even_size(tmp_path):
    iio = pytest.importorskip("imageio.v2")
    pytest.importorskip("imageio_ffmpeg")
    from momentctl.sim3d.render import render_topdown, save_mp4

    r = robots([[0.0, 0.0, 0.0], [0.0, 0.5, 0.0]], [1.0, 1.1])
    res = replay(r, ControlSignal.constant(0.5, 1.0, T=0.5, tau=0.05))  # 10 steps
    try:
        render_topdown(TurtleBotSwarm(r), r.states, (-1.0, 1.0, -1.0, 1.0), width=32)
    except RuntimeError as exc:
        pytest.skip(f"no headless GL here: {exc}")
    n = save_mp4(res, tmp_path / "run.mp4", every=2, width=100, fps=10)
    assert n == 6  # steps 0, 2, ..., 10
    rd = iio.get_reader(tmp_path / "run.mp4", format="FFMPEG")
    try:
        meta = rd.get_meta_data()
        frames = [f for f in rd]
    finally:
        rd.close()
    assert meta["codec"] == "h264" and meta["fps"] == pytest.approx(10)
    assert len(frames) == 6
    h, w, c = frames[0].shape
    assert (w, c) == (96, 3) and h % 16 == 0 and h > 0  # width 100 rounded to a multiple of 16
    # the robots moved: first and last frames differ where they drove
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).max() > 50


def test_cli_video_writes_gif_and_mp4(tmp_path, monkeypatch):
    pytest.importorskip("imageio_ffmpeg")
    import argparse

    from PIL import Image

    from momentctl.sim3d.cli import add_subparser

    # A 20-step task of its own (the CLI refuses a signal on another grid than the task's).
    short = tasks.get("circle-to-circle").with_(name="circle-to-circle-1s", T=1.0)
    monkeypatch.setitem(tasks._REGISTRY, short.name, short)
    sig = ControlSignal.constant(0.3, 0.5, T=1.0, tau=0.05)
    sig.save(tmp_path / "sig.json")
    parser = argparse.ArgumentParser()
    add_subparser(parser.add_subparsers(dest="cmd"))
    args = parser.parse_args(
        [
            "sim3d",
            short.name,
            "--controller",
            str(tmp_path / "sig.json"),
            "--robots",
            "2",
            "--out",
            str(tmp_path / "out"),
            "--no-progress",
            "--video",
        ]
    )
    assert args.func(args) == 0
    if not (tmp_path / "out" / "final.png").exists():
        pytest.skip("no headless GL here: renders skipped")
    import imageio.v2 as iio

    with iio.get_reader(tmp_path / "out" / "run.mp4", format="FFMPEG") as rd:
        assert rd.count_frames() == 21  # every control step, the last included
    assert Image.open(tmp_path / "out" / "run.gif").n_frames == 6  # every 4th step, the last included


def test_plan_separated_keeps_robots_apart_where_the_guess_collides():
    """Three Burgers nose to tail 0.4 m apart, the fastest (beta 1.2) behind: driving straight it
    rear-ends the others (kinematic centres 0 m apart); the plan must keep >= ~0.3 m."""
    from momentctl.sim3d.plan import ROOMY_SCALE, min_separation, plan_separated

    task = tasks.get("line-to-cluster").with_(T=1.5)
    r = robots([[-1.6, 1.0, 0.0], [-1.5, 1.0, 0.0], [-1.4, 1.0, 0.0]], [1.2, 1.0, 0.8])
    guess = ControlSignal.constant(0.0, 2.0, T=1.5, tau=0.05)
    kin0 = simulate(r.states, r.beta, guess)
    assert min_separation(kin0)[0] * ROOMY_SCALE.length < 0.05
    plan = plan_separated(task, r, initial_guess=guess)
    assert plan.success and plan.status == "Solve_Succeeded"
    kin = simulate(r.states, r.beta, plan.controls)
    d = min_separation(kin)[0] * ROOMY_SCALE.length
    assert d == pytest.approx(plan.min_distance_m)
    assert d > 0.27  # soft penalty at 0.3 m
    assert plan.min_distance_initial_m < 0.05
    assert np.all(np.abs(plan.controls.u) <= task.u_max + 1e-6) and np.all(np.abs(plan.controls.v) <= task.v_max + 1e-6)
    with pytest.raises(ValueError, match="clearance"):
        plan_separated(task, r, initial_guess=guess, clearance=0.5)


# ---------------------------------------------------------------- fail loudly, emulated beta, the MPC in the loop
def _short(monkeypatch, name="line-to-cluster", T=2.0):
    short = tasks.get(name).with_(name=f"{name}-{T:g}", T=T)
    monkeypatch.setitem(tasks._REGISTRY, short.name, short)
    return short


def test_cli_physics_check_exits_3_in_one_line(tmp_path, monkeypatch, capsys):
    """Three robots nose to tail, the fastest behind (seed 0), driven straight: a rear-end collision."""
    from momentctl.cli import main

    short = _short(monkeypatch)
    ControlSignal.constant(0.0, 2.0, T=2.0, tau=0.05).save(tmp_path / "straight.json")
    argv = ["sim3d", short.name, "--controller", str(tmp_path / "straight.json"), "--robots", "3", "--no-progress"]
    assert main(argv + ["--out", str(tmp_path / "a")]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "physics check failed" in err[0] and "--separate" in err[0]
    assert (tmp_path / "a" / "run.json").exists()  # the run is kept for inspection
    assert Sim3DResult.load(tmp_path / "a" / "run.json").contact_onsets > 0


def test_emulated_beta_replay_matches_wheels_of_radius_beta():
    """Identical Burgers with commands scaled by beta move like Burgers with wheels 0.033 beta (eq. (1))."""
    r = robots([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]], [0.85, 1.15])
    sig = ControlSignal.constant(1.0, 1.5, T=2.0, tau=0.05)
    emu = replay(r, sig, emulate_beta=True)
    real = replay(r, sig)
    kin = simulate(r.states, r.beta, sig)
    assert emu.n_saturated == 0
    np.testing.assert_allclose(emu.robots.beta, r.beta)  # the result reports the emulated factors
    for res in (emu, real):
        assert np.max(np.linalg.norm(res.trajectory[-1, :, :2] - kin[-1, :, :2], axis=1)) < 0.01 * 1.15 * 1.5 * 2.0
    # saturation is per robot: 0.215 m/s is within the limit for beta 0.85, not for 1.15
    fast = replay(r, ControlSignal.constant(0.0, 2.15, T=0.5, tau=0.05), emulate_beta=True)
    assert fast.saturated.all()
    with pytest.raises(ValueError, match="exceeds"):
        replay(r, ControlSignal.constant(0.0, 2.15, T=0.5, tau=0.05), emulate_beta=True, saturate=False)


def test_mpc_closed_loop_on_the_physics_identifies_the_wheels(monkeypatch):
    """The adaptive MPC observing MuJoCo Burgers whose wheels are far off the design law: its re-plan's
    beta estimates recover the simulated wheel factors, and the run matches the same closed loop on eq. (1)."""
    from momentctl.controllers import run_closed_loop
    from momentctl.mpc import AdaptiveMPCPolicy

    task = tasks.get("circle-to-circle").with_(T=2.0)
    placed = place_robots(task.swarm, 5, np.random.default_rng(6))
    r = Robots(placed.states, np.array([1.12, 1.15, 1.18, 1.1, 1.16]))
    t = task.times[:-1]
    plan = ControlSignal(task.times, 1.2 * np.cos(1.5 * t), 1.0 + 0.3 * np.sin(t))
    pol = AdaptiveMPCPolicy(plan, replan_every=20)
    res = run_policy(task, r, pol, np.random.default_rng(0), n_tracked=5)
    assert [x.action for x in pol.records] == ["replanned"]
    np.testing.assert_allclose(pol.last_estimate.beta, r.beta, rtol=0.01)
    ref = run_closed_loop(task, r, AdaptiveMPCPolicy(plan, replan_every=20), np.random.default_rng(0), n_tracked=5)
    np.testing.assert_allclose(res.applied.v, ref.controls.v, atol=0.02)  # re-planned from physics vs exact poses
    assert np.max(np.linalg.norm(res.trajectory[-1, :, :2] - ref.trajectory[-1, :, :2], axis=1)) < 0.01


def test_cli_mpc_reports_the_first_plan_next_to_the_closed_loop(tmp_path, monkeypatch, capsys):
    import json

    from momentctl.cli import main

    short = _short(monkeypatch, "circle-to-circle")
    assert (
        main(
            [
                "sim3d",
                short.name,
                "--controller",
                "mpc",
                "--robots",
                "3",
                "--beta-law",
                "beta-skewed",
                "--out",
                str(tmp_path),
                "--no-progress",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "| first plan, open loop |" in out and "| mpc, closed loop |" in out
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert [row["controller"] for row in doc["table"]] == ["first plan, open loop", "mpc, closed loop"]
    assert doc["beta_law"] == "beta-skewed"
    back = Sim3DResult.load(tmp_path / "run.json")
    assert back.requested.metadata["mode"] == "closed loop"
    # the wheels come from the skewed law (mean 1.1), drawn after the placement with the same seed
    from momentctl.compare.scenarios import get as scenario

    rng = np.random.default_rng(0)
    design = place_robots(short.swarm, 3, rng)
    np.testing.assert_allclose(back.robots.beta, scenario("beta-skewed").beta.sample(3, rng))
    np.testing.assert_allclose(back.robots.states, design.states)
    assert main(["sim3d", short.name, "--beta-law", "dropout", "--out", str(tmp_path / "x")]) == 2


@pytest.mark.slow
@pytest.mark.parametrize("which", ["line-to-cluster", "letter-T"])
def test_separated_plan_converges_on_ten_robots(which):
    """The paper's line-to-cluster and a letter T (two rectangles, area weights) with 10 Burgers on the
    roomy scale: IPOPT converges (Solve_Succeeded) and the robots keep the clearance."""
    from momentctl.ocp import solve_ocp
    from momentctl.patterns import Mixture, Rectangle, Segment
    from momentctl.sim3d.plan import ROOMY_SCALE, min_separation, plan_separated
    from momentctl.swarm import Swarm
    from momentctl.tasks import Task

    task = tasks.get("line-to-cluster")
    if which == "letter-T":
        bar, stem = Rectangle((0.0, 1.6), (2.0, 2.0)), Rectangle((0.8, 0.0), (1.2, 1.6))
        task = Task(
            "letter-T",
            Swarm(Segment((-2.0, 1.0), (-1.0, 1.0))),
            Mixture((bar, stem), (0.8 / 1.44, 0.64 / 1.44)),
            order=6,
        )
    r = place_robots(task.swarm, 10, np.random.default_rng(0), scale=ROOMY_SCALE)
    p = plan_separated(task, r, initial_guess=solve_ocp(task).controls)
    assert p.status == "Solve_Succeeded" and p.success
    assert min_separation(simulate(r.states, r.beta, p.controls))[0] * ROOMY_SCALE.length > 0.27
