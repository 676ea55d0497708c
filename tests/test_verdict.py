"""Tests of momentctl.compare.verdict: the bounds against independent references, the verdicts on
the paper's tasks, the letter T, a target beyond the speed limit and a reachable custom task."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from momentctl import ControlSignal, Disk, Segment, Swarm, Uniform, tasks
from momentctl.compare import ReachabilityWarning, reachability_bound
from momentctl.compare.verdict import (
    VerdictReport,
    curve_bound,
    curve_length_bound,
    density_max,
    reach_bound,
    solution_verdict,
    task_verdict,
)
from momentctl.distributions import Fixed
from momentctl.metrics import wasserstein2
from momentctl.patterns import Empirical, Mixture, Rectangle
from momentctl.simulate import simulate
from momentctl.tasks import Task, with_reading

#: A disk 30 away from a swarm that drives at most v_max beta_max T = 2 * 1.1 * 10 = 22.
FAR = Task("far-disk", Swarm(Disk((0.0, 0.0), 0.5), beta=Uniform(0.9, 1.1)), Disk((30.0, 0.0), 0.5), order=2, tau=0.1)
#: The letter T (two rectangles, uniform on their union) from a segment.
_BAR, _STEM = Rectangle((-1.0, 1.8), (1.0, 2.2)), Rectangle((-0.2, 0.0), (0.2, 1.8))
LETTER_T = Task(
    "line-to-T",
    Swarm(Segment((-2.0, -1.0), (2.0, -1.0)), beta=Uniform(0.9, 1.1)),
    Mixture((_BAR, _STEM), (0.8 / 1.52, 0.72 / 1.52)),
    order=4,
)
#: Reachable exactly: every robot has beta = 1 and drives 2 to the right.
SHIFT = Task(
    "disk-shift", Swarm(Disk((0.0, 0.0), 0.5), beta=Fixed(1.0)), Disk((2.0, 0.0), 0.5), order=4, T=4.0, tau=0.1
)


def _const(task: Task, u: float, v: float) -> ControlSignal:
    return ControlSignal(task.times, np.full(task.n_steps, u), np.full(task.n_steps, v))


def _w2_of(task: Task, controls: ControlSignal, seed: int = 1) -> float:
    r = task.swarm.sample(2000, np.random.default_rng(seed))
    fin = simulate(r.states, r.beta, controls, keep="final")[:, :2]
    return wasserstein2(fin, task.target, np.random.default_rng(seed + 1), n=600).value


# ------------------------------------------------------------------ the bounds vs references
def test_reach_bound_matches_an_assignment_with_the_hinged_cost():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(40, 2)), rng.normal(size=(40, 2)) + [6.0, 0.0]
    t = Task("pts", Swarm(Empirical(a), beta=Uniform(0.9, 1.1)), Empirical(b), order=2, T=2.0, tau=0.1, v_max=1.0)
    R = 2.0 * 1.1
    C = np.maximum(cdist(a, b) - R, 0.0) ** 2
    i, j = linear_sum_assignment(C)
    lower, reach, certified = reach_bound(t)
    assert reach == pytest.approx(R)
    assert certified
    assert lower == pytest.approx(np.sqrt(C[i, j].mean()), rel=1e-9)
    # A point mass at distance d: exactly d - R.
    t1 = Task(
        "pt",
        Swarm(Empirical([[0.0, 0.0]]), beta=Fixed(1.0)),
        Empirical([[5.0, 0.0]]),
        order=2,
        T=2.0,
        tau=0.1,
        v_max=1.0,
    )
    assert reach_bound(t1)[0] == pytest.approx(3.0, abs=1e-8)


def test_speed_limited_bound_is_positive_below_every_controller_and_tight():
    with pytest.warns(ReachabilityWarning, match="beyond the reach"):
        b = reachability_bound(FAR)
    assert b.speed_limited and b.lower > 0
    # Below what controllers reach (a bound must be), and >= 90 % of the best of them: full speed
    # straight at the target, which is what the OCP returns here (tests/test_ocp covers the solver).
    straight = _w2_of(FAR, _const(FAR, 0.0, FAR.v_max))
    others = [_w2_of(FAR, _const(FAR, u, v)) for u, v in ((0.05, 2.0), (0.0, 1.5))]
    assert b.lower <= straight and all(b.lower <= w for w in others)
    assert b.lower >= 0.9 * straight
    # The plain LP (no speed limit) could not see it.
    assert reachability_bound(FAR, warn=False, speed_limit=False).lower == pytest.approx(0.0, abs=1e-6)


def test_capped_speed_limited_lp_is_smaller_and_still_a_bound():
    full = reachability_bound(FAR, warn=False)
    capped = reachability_bound(FAR, warn=False, max_variables=20_000)
    assert capped.n_variables <= 20_000 < full.n_variables
    assert capped.grid_shape[0] < full.grid_shape[0] and capped.delta > full.delta
    # Coarser grid, larger rounding: a looser bound, but still below what full speed reaches.
    straight = _w2_of(FAR, _const(FAR, 0.0, FAR.v_max))
    assert 0.8 * full.lower < capped.lower <= straight
    with pytest.raises(ValueError, match="max_variables"):
        reachability_bound(FAR, warn=False, max_variables=0)


def test_speed_limit_never_binds_on_the_paper_tasks_so_their_bounds_are_unchanged():
    b = reachability_bound(tasks.get("line-to-rectangle"), warn=False)
    assert not b.speed_limited and b.lower == pytest.approx(0.7506, abs=1e-3)


def test_curve_bound_below_the_exact_distance_of_curves_in_a_square():
    # A unit square (density 1) and polylines of length L: E dist(Y, C)^2 by Monte Carlo.
    rng = np.random.default_rng(3)
    Y = rng.random((20_000, 2))
    for k in (1, 3, 8):
        xs = (np.arange(k) + 0.5) / k  # k vertical lines, joined: length about k
        segs = [((x, 0.0), (x, 1.0)) for x in xs]
        L = float(k)
        d2 = np.min([_dist2_to_segment(Y, np.array(p), np.array(q)) for p, q in segs], axis=0)
        assert curve_bound(L, 1.0) ** 2 <= d2.mean()
    # And the bound is not vacuous for a short curve.
    assert curve_bound(1.0, 1.0) > 0.1


def _dist2_to_segment(Y, p, q):
    d = q - p
    t = np.clip(((Y - p) @ d) / (d @ d), 0.0, 1.0)
    return np.sum((Y - (p + t[:, None] * d)) ** 2, axis=1)


def test_curve_length_bound_covers_the_simulated_curve():
    task = tasks.get("line-to-rectangle", reading="functional")
    rng = np.random.default_rng(5)
    c = ControlSignal(
        task.times,
        rng.uniform(-task.u_max, task.u_max, task.n_steps),
        rng.uniform(-task.v_max, task.v_max, task.n_steps),
    )
    beta = np.linspace(task.swarm.beta.low, task.swarm.beta.high, 4001)
    s = task.swarm.beta.cdf(beta)
    x0 = task.swarm.initial.curve(s)
    states = np.column_stack([x0, np.zeros(beta.size)])
    fin = simulate(states, beta, c, keep="final")[:, :2]
    polyline = float(np.sum(np.hypot(*np.diff(fin, axis=0).T)))
    assert polyline <= curve_length_bound(task, c) <= curve_length_bound(task)


def test_density_max_of_uniform_and_mixed_targets():
    assert density_max(Disk((0, 0), 2.0)) == pytest.approx(1 / (4 * np.pi))
    assert density_max(LETTER_T.target) == pytest.approx(1 / 1.52)  # disjoint parts weighted by area
    assert density_max(Segment((0, 0), (1, 0))) is None
    # Overlapping parts: the densities add up where they overlap.
    two = tasks.get("cluster-to-two-clusters").target
    assert density_max(two) == pytest.approx(1 / np.pi)


# ------------------------------------------------------------------ verdicts before a solve
@pytest.mark.parametrize(
    "name, independent, functional",
    [
        ("circle-to-circle", "no-obstruction", "no-obstruction"),
        ("line-to-cluster", "no-obstruction", "curve-to-area"),
        ("cluster-to-two-clusters", "no-obstruction", "no-obstruction"),
        ("line-to-rectangle", "unreachable", "curve-to-area"),
    ],
)
def test_paper_task_verdicts_under_both_readings(name, independent, functional):
    vi = task_verdict(tasks.get(name, reading="independent"))
    vf = task_verdict(tasks.get(name, reading="functional"))
    assert (vi.kind, vf.kind) == (independent, functional)
    # The independence bounds appear under the independent reading only.
    assert {"gelbrich", "transport_lp"} <= set(vi.bounds)
    assert not {"gelbrich", "transport_lp"} & set(vf.bounds)
    if independent == "unreachable":
        assert vi.lower == pytest.approx(0.7506, abs=1e-3)
    else:
        assert vi.lower == pytest.approx(0.0, abs=1e-6)
    for v in (vi, vf):
        assert "0.000" not in "\n".join(v.lines())


def test_letter_T_under_both_readings():
    vi = task_verdict(LETTER_T)
    assert vi.kind == "unreachable" and vi.lower > 0.7  # the x-variance would have to fall from 1.33 to 0.18
    vf = task_verdict(with_reading(LETTER_T, "functional"))
    assert vf.kind == "curve-to-area" and "curve" in vf.bounds and "gelbrich" not in vf.bounds
    assert any("stays a curve" in m for m in vf.messages)


def test_target_beyond_reach_under_both_readings():
    vi = task_verdict(FAR)
    vf = task_verdict(with_reading(FAR, "functional"))
    assert vi.kind == vf.kind == "unreachable"
    assert vi.lower >= vf.lower > 7.0  # the per-bin LP is the tighter of the two
    assert any("beyond the reach" in m for m in vf.messages)


def test_curve_claim_needs_a_fixed_heading():
    t = with_reading(
        tasks.get("line-to-rectangle").with_(
            swarm=Swarm(Segment((-1.2, -1.0), (1.8, -1.0)), heading=Uniform(0.0, 1.0))
        ),
        "functional",
    )
    v = task_verdict(t)
    assert v.kind == "no-obstruction" and "curve" not in v.bounds


# ------------------------------------------------------------------ verdicts after a solve
def test_no_false_alarm_on_a_reachable_task():
    pv = task_verdict(SHIFT)
    assert pv.kind == "no-obstruction"
    v = solution_verdict(SHIFT, _const(SHIFT, 0.0, 0.5), prior=pv, n_robots=4000, w2_n=800)
    assert v.kind == "formed" and not v.warnings
    # Only the fresh sample's own error is left (the sample is translated exactly).
    assert v.figures["rkhs_ratio"] < 1e-3 and v.figures["w2"] <= 1.5 * v.figures["w2_floor"]


def test_far_target_warned_after_a_successful_looking_solve():
    pv = task_verdict(FAR)
    v = solution_verdict(
        FAR, _const(FAR, 0.0, FAR.v_max), prior=pv, n_robots=3000, w2_n=600, objective_start=9.0, objective_end=9.5
    )
    assert v.kind == "far"
    text = "\n".join(v.warnings)
    assert "full speed" in text and "not reduced" in text
    assert v.figures["w2"] >= v.lower
    # Doing nothing: the moments do not move closer.
    v0 = solution_verdict(FAR, _const(FAR, 0.0, 0.0), prior=pv, n_robots=2000, w2_n=400)
    assert any("no closer" in w for w in v0.warnings)


def test_functional_curve_flagged_after_a_solve_and_report_round_trip(tmp_path):
    task = tasks.get("line-to-rectangle", reading="functional")
    c = _const(task, 0.2, 0.1)
    v = solution_verdict(task, c, n_robots=2000, w2_n=400)
    assert v.figures["curve_length_bound"] == pytest.approx(curve_length_bound(task, c))
    assert v.figures["curve_bound_solution"] <= v.figures["w2"]
    rep = VerdictReport((task_verdict(task), v))
    p = rep.save(tmp_path / "verdict.json")
    d = json.loads(p.read_text())
    assert d["format"] == "momentctl.Verdict" and d["format_version"] == 1
    assert [x["kind"] for x in d["verdicts"]] == ["curve-to-area", v.kind]


# ------------------------------------------------------------------ pictures compared by eye
def test_solution_figure_panels_share_one_range_and_aspect():
    from momentctl.compare import figures

    fig = figures.solution_figure(FAR, _const(FAR, 0.0, FAR.v_max), n_robots=200)
    axes = fig.axes[:3]
    assert len({ax.get_xlim() for ax in axes}) == 1 and len({ax.get_ylim() for ax in axes}) == 1
    assert all(ax.get_aspect() == 1.0 for ax in axes)
    (x0, x1), (y0, y1) = axes[0].get_xlim(), axes[0].get_ylim()
    assert x0 < -0.5 and x1 > 30.5 and (x1 - x0) == pytest.approx(y1 - y0)  # start and target both in view


def test_animation_is_a_gif_with_the_requested_frames(tmp_path):
    from PIL import Image as PILImage

    from momentctl.compare import figures

    p = figures.animate(SHIFT, _const(SHIFT, 0.0, 0.5), tmp_path / "a.gif", n_robots=50, n_frames=5, dpi=40)
    with PILImage.open(p) as im:
        assert im.format == "GIF" and im.n_frames == 5
    assert not [q for q in tmp_path.iterdir() if q.name.startswith(".")]  # no temporary left
    with pytest.raises(ValueError, match="gif or .mp4"):
        figures.animate(SHIFT, _const(SHIFT, 0.0, 0.5), tmp_path / "a.png")


def test_a_monte_carlo_quantized_bound_is_never_the_certified_lower_bound():
    from momentctl.patterns import Polygon

    tri = Polygon([(29.5, -0.5), (30.5, -0.5), (30.0, 0.5)])  # quantized from samples: not exact
    v = task_verdict(with_reading(FAR.with_(target=tri), "functional"))
    assert v.bounds["reach"] > 7.0
    assert v.lower is None and v.kind == "no-obstruction"
    assert any("not certified" in m for m in v.messages)
