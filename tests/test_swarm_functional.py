"""The functional reading (initial position a function of beta): layouts, quadrature, tasks, bounds.

References are independent of the code under test: exact pattern moments against 10^6-robot
Monte Carlo, the quadrature ensemble against 10^6 simulated robots, and a finer quadrature.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import assert_within_se, mc_moments

from momentctl import tasks
from momentctl.controls import ControlSignal
from momentctl.distributions import TruncatedNormal
from momentctl.moments import sample_moments, weighted_moments
from momentctl.patterns import Circle, Disk, Empirical, Mixture, Rectangle, Segment
from momentctl.simulate import ensemble_moments, unicycle_step
from momentctl.swarm import Swarm, check_layout

N_MC = 1_000_000
ORDER = 4

PATTERNS = {
    "circle": Circle((0.3, -0.2), 1.5),
    "segment": Segment((-1.0, 0.5), (2.0, 1.2)),
    "disk": Disk((0.5, 0.7), 0.8),
    "rectangle": Rectangle((-1.0, 0.2), (0.5, 2.0)),
    "mixture": Mixture(
        (Disk((-0.5, 0.5), 1.0), Rectangle((0.5, 1.0), (1.5, 1.5)), Segment((0, -1), (1, -1))), (0.3, 0.5, 0.2)
    ),
    "empirical": Empirical(np.random.default_rng(7).normal([0.4, -0.3], [0.8, 0.5], size=(37, 2))),
}


def _controls() -> ControlSignal:
    u = np.array([1.0, -2.0, 0.5, 3.0, -1.0, 0.0, 2.0, -3.0, 1.5, -0.5])
    v = np.array([1.5, -1.0, 2.0, 0.5, -2.0, 1.0, 1.8, -0.7, 1.2, 0.3])
    return ControlSignal(np.linspace(0.0, 10.0, 11), u, v)


# ----------------------------------------------------------------------------- layouts are exact
@pytest.mark.parametrize("name", list(PATTERNS))
def test_layout_pushforward_is_the_pattern(name, rng):
    """beta's law pushed through the layout (with an independent w) gives exactly the pattern."""
    pat = PATTERNS[name]
    robots = Swarm(pat, beta=TruncatedNormal(1.0, 0.1, 0.8, 1.2), coupling="functional").sample(N_MC, rng)
    mc, se = mc_moments(robots.positions, ORDER)
    assert_within_se(pat.moments(ORDER), mc, se, what=name)


def test_beta_orders_the_robots_along_the_layout(rng):
    """Functional means X_0 is a function of beta: on a disk, x increases with beta."""
    r = Swarm(Disk((0.0, -2.0), 1.0), coupling="functional").sample(2000, rng)
    order = np.argsort(r.beta)
    assert np.all(np.diff(r.positions[order, 0]) >= -1e-12)
    # and independent coupling does not order them
    r2 = Swarm(Disk((0.0, -2.0), 1.0)).sample(2000, rng)
    assert abs(np.corrcoef(r2.beta, r2.positions[:, 0])[0, 1]) < 0.1


def _wrong_disk_layout(s, w):
    # Correct x-marginal? No: x uniform, chord from the conditional law -> not the uniform disk.
    x = 2.0 * s - 1.0
    return np.stack([x, (2.0 * w - 1.0) * np.sqrt(np.clip(1.0 - x * x, 0.0, None))], axis=-1)


def _polar_disk_layout(s, w):
    # A different, valid layout: angle 2 pi s, area-uniform radius sqrt(w).
    r = np.sqrt(w)
    return np.stack([r * np.cos(2 * np.pi * s), r * np.sin(2 * np.pi * s)], axis=-1)


def test_wrong_layout_fails_monte_carlo_and_is_refused(rng):
    """A check that can fail: a non-measure-preserving layout is caught by 10^6-robot MC and refused."""
    disk = Disk()
    s, w = rng.random(N_MC), rng.random(N_MC)
    mc, se = mc_moments(_wrong_disk_layout(s, w), 4)
    with pytest.raises(AssertionError):
        assert_within_se(disk.moments(4), mc, se, what="wrong layout")
    with pytest.raises(ValueError, match="measure preserving"):
        Swarm(disk, coupling="functional", layout=_wrong_disk_layout)


def test_user_layout_accepted_and_used(rng):
    sw = Swarm(Disk(), coupling="functional", layout=_polar_disk_layout)
    r = sw.sample(N_MC, rng)
    mc, se = mc_moments(r.positions, ORDER)
    assert_within_se(Disk().moments(ORDER), mc, se, what="user polar layout")
    # beta is the angle: the robot with the smallest factor sits near angle 0
    i = np.argmin(r.beta)
    assert np.arctan2(r.positions[i, 1], r.positions[i, 0]) % (2 * np.pi) < 1e-2
    q = sw.quadrature(16, 1, 4)
    assert q.initial is None and q.n_nodes == 64
    np.testing.assert_allclose(weighted_moments(q.states0[:, :2], q.weights, 4), Disk().moments(4), atol=1e-3)


@pytest.mark.parametrize(
    "bad, err, match",
    [
        (3.0, TypeError, "callable"),
        (lambda s, w: np.zeros((s.size, 3)), ValueError, "shape"),
        (lambda s, w: np.full((s.size, 2), np.nan), ValueError, "non-finite"),
    ],
)
def test_bad_user_layouts(bad, err, match):
    with pytest.raises(err, match=match):
        Swarm(Disk(), coupling="functional", layout=bad)


def test_layout_needs_functional_and_user_pattern_without_layout_is_refused():
    with pytest.raises(ValueError, match="coupling='functional' only"):
        Swarm(Disk(), layout=_polar_disk_layout)

    class Blob(Disk):
        def _layout(self, s, w):  # a user's pattern that did not implement a layout
            return super(Disk, self)._layout(s, w)

    with pytest.raises(ValueError, match="no built-in functional layout"):
        Swarm(Blob(), coupling="functional")
    assert check_layout(_polar_disk_layout, Disk()) < 2e-3


def test_monotone_is_the_curve_case_of_functional(rng):
    """The old name keeps today's convention exactly: same robots, same nodes."""
    for pat in (Circle((-1.0, 1.0), 1.0), Segment((-2.0, 1.0), (-1.0, 1.0))):
        a = Swarm(pat, coupling="monotone").sample(500, np.random.default_rng(3))
        b = Swarm(pat, coupling="functional").sample(500, np.random.default_rng(3))
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.states[:, :2], pat.curve(Swarm(pat).beta.cdf(a.beta)))
        qa, qb = Swarm(pat, coupling="monotone").quadrature(12), Swarm(pat, coupling="functional").quadrature(12)
        np.testing.assert_array_equal(qa.states0, qb.states0)
        np.testing.assert_array_equal(qa.weights, qb.weights)


# ----------------------------------------------------------------------------- quadrature
@pytest.mark.parametrize(
    "name",
    [
        "disk",
        "mixture",
        pytest.param("rectangle", marks=pytest.mark.slow),
        pytest.param("empirical", marks=pytest.mark.slow),
    ],
)
def test_functional_quadrature_matches_monte_carlo_robots(name, rng):
    """Infinite-swarm moments under the functional reading vs 10^6 simulated robots (5 SE)."""
    sw = Swarm(PATTERNS[name], coupling="functional")
    c = _controls()
    em = ensemble_moments(sw, c, 4, n_nodes=24)
    r = sw.sample(N_MC, rng)
    s = r.states
    for l in range(c.n_steps):
        s = unicycle_step(s, r.beta, c.u[l], c.v[l], c.dt[l])
    mc, se = mc_moments(s[:, :2], 4)
    assert_within_se(em[-1], mc, se, what=f"functional {name}")


def test_functional_quadrature_converges_in_the_nodes():
    """Disk layout (Gauss in the chord angle): error against a 96-node reference falls fast."""
    sw = Swarm(Disk((0.0, -2.0), 1.0), coupling="functional")
    c = _controls()
    ref = ensemble_moments(sw, c, 6, n_nodes=96)[-1]
    errs = [np.abs(ensemble_moments(sw, c, 6, n_nodes=n)[-1] - ref).max() for n in (4, 8, 16, 32)]
    assert errs[-1] < 1e-8, errs
    assert errs[0] > 10 * errs[1] > 100 * errs[2], errs
    # w-nodes: 4 integrate order 6 exactly (positions affine in w, displacement independent of w)
    np.testing.assert_allclose(
        ensemble_moments(sw, c, 6, n_nodes=32, n_cross_nodes=4)[-1],
        ensemble_moments(sw, c, 6, n_nodes=32, n_cross_nodes=9)[-1],
        atol=1e-11,
    )


# ----------------------------------------------------------------------------- tasks and bounds
@pytest.mark.parametrize("name", tasks.names()[:4])
def test_tasks_under_both_readings(name):
    ind, fun = tasks.get(name), tasks.get(name, reading="functional")
    assert ind.reading == "independent" and ind.swarm.coupling == "independent"
    assert fun.reading == "functional" and fun.swarm.coupling == "functional"
    assert "Independent reading" in ind.notes and "Functional reading" in fun.notes
    assert "Independent reading" not in fun.notes
    assert fun.name == ind.name and fun.target == ind.target and fun.order == ind.order
    assert tasks.get(fun, reading="independent").notes == ind.notes
    assert tasks.get(fun) is fun
    with pytest.raises(ValueError, match="reading must be one of"):
        tasks.get(name, reading="monotone")


def test_bound_is_nan_with_reason_under_functional():
    from momentctl.compare import ZeroController, compare
    from momentctl.compare.bound import BoundNotApplicableError, covariance_check, reachability_bound

    fun = tasks.get("line-to-rectangle", reading="functional")
    for f in (reachability_bound, covariance_check):
        with pytest.raises(BoundNotApplicableError, match="independent"):
            f(fun)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = compare(fun, [ZeroController()], n_eval=200, seeds=(0,), w2_n=100)
    assert np.isnan(res.table["w2_bound"]).all()
    assert any("no reachability bound" in n for n in res.notes)
    assert not any("unreachable" in n.lower() or "variance would have to fall" in n for n in res.notes)


def test_bound_of_the_independent_reading_never_shown_under_functional():
    from momentctl.compare import ZeroController, compare
    from momentctl.compare.bound import reachability_bound

    ind = tasks.get("circle-to-circle")
    b = reachability_bound(ind)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = compare(
            tasks.get("circle-to-circle", reading="functional"),
            [ZeroController()],
            n_eval=200,
            seeds=(0,),
            w2_n=100,
            bound=b,
        )
        res_ind = compare(ind, [ZeroController()], n_eval=200, seeds=(0,), w2_n=100, bound=b)
    assert np.isnan(res.table["w2_bound"]).all()
    assert np.allclose(res_ind.table["w2_bound"], b.lower)


def test_functional_env_passes_checkers():
    gym = pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env as gym_check

    for name, env_id in (
        ("cluster-to-two-clusters", "momentctl/ClusterToTwoClusters-v0"),
        ("line-to-rectangle", "momentctl/LineToRectangle-v0"),
    ):
        task = tasks.get(name, reading="functional")
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            env = gym.make(env_id, task=task, n_tracked=30)
            gym_check(env.unwrapped)
        assert env.unwrapped.task.reading == "functional"
        env.reset(seed=0)
        # the tracked robots are drawn with their layout positions: x increases with beta
        st, b = env.unwrapped.states, env.unwrapped.beta
        lay = task.swarm.layout
        axis = np.array([1.0, 0.0]) if lay is None else np.array([np.cos(lay.angle), np.sin(lay.angle)])
        order = np.argsort(b)
        assert np.all(np.diff(st[order, :2] @ axis) >= -1e-12)


def test_rotated_disk_layout_and_functional_two_cluster_task(rng):
    """The isotropic initial disk is laid out along the target's principal axis (45 deg), exactly."""
    task = tasks.get("cluster-to-two-clusters", reading="functional")
    lay = task.swarm.layout
    assert np.isclose(lay.angle, np.pi / 4) and "principal axis" in task.notes
    r = task.swarm.sample(N_MC, rng)
    mc, se = mc_moments(r.positions, ORDER)
    assert_within_se(task.swarm.initial.moments(ORDER), mc, se, what="rotated disk layout")
    q = task.swarm.quadrature(32, 1, 3)
    np.testing.assert_allclose(
        weighted_moments(q.states0[:, :2], q.weights, 4), task.swarm.initial.moments(4), atol=1e-10
    )


def test_sample_moments_of_layout_equal_pattern_for_empirical_blocks():
    """Empirical: every point gets an s-block of length 1/n, so the layout at block midpoints is the cloud."""
    pat = PATTERNS["empirical"]
    n = pat.points.shape[0]
    pts = pat.layout((np.arange(n) + 0.5) / n, np.full(n, 0.5))
    np.testing.assert_allclose(sample_moments(pts, 4), pat.moments(4), rtol=1e-12, atol=1e-12)


def test_functional_ocp_resimulated_exactly(rng):
    """OCP-inf under the functional reading: its predicted moments are those of 10^6 fresh robots
    drawn with the layout and re-simulated exactly (area layout, rotated disk, short horizon)."""
    from momentctl import ocp
    from momentctl.simulate import simulate

    task = tasks.get("cluster-to-two-clusters", reading="functional").with_(T=2.0, tau=0.1)
    sol = ocp.solve_ocp(task)
    assert sol.success and sol.quadrature.initial is None
    assert abs(sol.check_error - sol.terms["final_error"]) < 1e-3 * max(1.0, sol.terms["final_error"])
    # the transcription's nodes, simulated exactly, give its predicted moments (collocation error only)
    q = sol.quadrature
    exact = weighted_moments(simulate(q.states0, q.beta, sol.controls)[-1, :, :2], q.weights, task.order)
    np.testing.assert_allclose(sol.moments[-1], exact, rtol=1e-4, atol=1e-6)  # Hermite-Simpson error
    r = task.swarm.sample(N_MC, rng)
    s = r.states
    for l in range(sol.controls.n_steps):  # step by step: the whole 10^6-robot trajectory would not fit
        s = unicycle_step(s, r.beta, sol.controls.u[l], sol.controls.v[l], sol.controls.dt[l])
    mc, se = mc_moments(s[:, :2], task.order)
    assert_within_se(sol.moments[-1], mc, se, what="functional OCP vs fresh robots")


def test_layout_check_runs_once_per_layout_and_pattern_but_always_refuses(monkeypatch):
    """A swarm rebuilt with another beta law (each randomized training episode) is not re-checked; a refused
    layout stays refused; another pattern with the same layout is checked again."""
    from dataclasses import replace

    import momentctl.swarm as swarm_mod
    from momentctl.distributions import Uniform

    calls = []
    real = swarm_mod.check_layout
    monkeypatch.setattr(swarm_mod, "check_layout", lambda *a, **k: calls.append(a) or real(*a, **k))
    swarm_mod._check_layout_cached.cache_clear()
    sw = Swarm(Disk(), coupling="functional", layout=_polar_disk_layout)
    for lo in (0.7, 0.8, 0.9):
        replace(sw, beta=Uniform(lo, lo + 0.4))
    assert len(calls) == 1
    with pytest.raises(ValueError, match="measure preserving"):  # (the unit-disk layout on another disk)
        Swarm(Disk(radius=2.0), coupling="functional", layout=_polar_disk_layout)
    assert len(calls) == 2
    for _ in range(2):
        with pytest.raises(ValueError, match="measure preserving"):
            Swarm(Disk(), coupling="functional", layout=_wrong_disk_layout)
    assert len(calls) == 4
