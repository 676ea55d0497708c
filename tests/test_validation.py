"""Bad input raises ValueError/TypeError naming the argument (and the allowed range); no NaN escapes."""

from __future__ import annotations

import numpy as np
import pytest

from momentctl import dynamics, metrics, moments, simulate, tasks
from momentctl._validation import MAX_ORDER
from momentctl.controls import ControlSignal
from momentctl.distributions import Discrete, TruncatedNormal, Uniform
from momentctl.patterns import Circle, Disk, Empirical, Mixture, Rectangle, Segment
from momentctl.swarm import Swarm

nan, inf = float("nan"), float("inf")
RNG = np.random.default_rng(0)
ZEROS = ControlSignal.zeros(1.0, 0.5)


def _raises(exc, match, fn):
    with pytest.raises(exc, match=match):
        fn()


# ----------------------------------------------------------------------------- patterns
@pytest.mark.parametrize("cls", [Circle, Disk])
@pytest.mark.parametrize("radius", [0.0, -1.0, nan, inf])
def test_non_positive_or_non_finite_radius(cls, radius):
    _raises(ValueError, r"radius must be a positive finite number", lambda: cls((0.0, 0.0), radius))


def test_radius_of_wrong_type():
    _raises(TypeError, "radius", lambda: Circle((0.0, 0.0), "1"))


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: Circle((nan, 0.0), 1.0), "center must contain only finite"),
        (lambda: Disk((0.0, 0.0, 0.0), 1.0), r"center must have trailing shape \(2,\)"),
        (lambda: Segment((0.0, inf), (1.0, 0.0)), "start must contain only finite"),
        (lambda: Segment((1.0, 1.0), (1.0, 1.0)), "start and end must differ"),
        (lambda: Rectangle((0.0, 0.0), (1.0, 0.0)), "upper must exceed lower"),
        (lambda: Mixture((Disk(), Disk()), (0.3, 0.3)), "weights must be 2 non-negative numbers summing to 1"),
        (lambda: Mixture((Disk(), Disk()), (1.5, -0.5)), "weights must be"),
        # off by 4e-6: the check must not use numpy's default rtol (moments would not be normalized)
        (lambda: Mixture((Disk(), Disk()), (0.5, 0.500004)), "weights must be 2 non-negative numbers summing to 1"),
        (lambda: Mixture(()), "components must hold at least one"),
        (lambda: Empirical(np.empty((0, 2))), "points must hold at least one point"),
        (lambda: Empirical([]), "points must have 2 dimensions"),
        (lambda: Empirical(np.zeros((4, 3))), r"points must have trailing shape \(2,\)"),
        (lambda: Empirical([[0.0, nan]]), "points must contain only finite"),
        (lambda: Disk().sample(0, RNG), "n must be an integer >= 1"),
    ],
)
def test_bad_pattern_arguments(make, match):
    _raises(ValueError, match, make)


def test_bad_pattern_types():
    _raises(TypeError, "components must be Pattern", lambda: Mixture(("disk",)))
    _raises(TypeError, "rng must be a numpy.random.Generator", lambda: Disk().sample(5, 42))
    _raises(TypeError, "n must be an integer", lambda: Disk().sample(2.5, RNG))


# ----------------------------------------------------------------------------- order
ORDER_USERS = {
    "multi_indices": lambda o: moments.multi_indices(o),
    "rkhs_weights": lambda o: moments.rkhs_weights(o),
    "sample_moments": lambda o: moments.sample_moments(np.zeros((3, 2)), o),
    "pattern.moments": lambda o: Disk().moments(o),
    "ensemble_moments": lambda o: simulate.ensemble_moments(Swarm(Disk()), ZEROS, o),
    "moment_rates": lambda o: dynamics.moment_rates(np.zeros((2, 3)), np.ones(2), 0.0, 1.0, o),
    "casadi_moment_rates": lambda o: dynamics.casadi_moment_rates(3, o),
    "task": lambda o: tasks.get("circle-to-circle").with_(order=o),
}


@pytest.mark.parametrize("user", list(ORDER_USERS))
@pytest.mark.parametrize("order", [0, -1, MAX_ORDER + 1, 100])
def test_order_out_of_range(user, order):
    _raises(
        ValueError, rf"order must be an integer in \[1, {MAX_ORDER}\], got {order}", lambda: ORDER_USERS[user](order)
    )


@pytest.mark.parametrize("order", [2.0, 2.5, True, "3", None])
def test_order_of_wrong_type(order):
    _raises(TypeError, rf"order must be an integer in \[1, {MAX_ORDER}\]", lambda: moments.multi_indices(order))


def test_order_cap_is_accepted():
    assert moments.multi_indices(MAX_ORDER).shape[0] == MAX_ORDER * (MAX_ORDER + 3) // 2
    assert moments.multi_indices(np.int64(3)).shape == (9, 2)


# ----------------------------------------------------------------------------- points and moment vectors
@pytest.mark.parametrize(
    "fn, match",
    [
        (lambda: moments.sample_moments([[nan, 0.0]], 2), "points must contain only finite"),
        (lambda: moments.sample_moments([[0.0, 0.0], [inf, 1.0]], 2), "points must contain only finite"),
        (lambda: moments.sample_moments(np.zeros((4, 3)), 2), r"points must have trailing shape \(2,\)"),
        (lambda: moments.sample_moments(np.zeros(2), 2), r"points must have shape \(\.\.\., n, 2\)"),
        (lambda: moments.sample_moments(np.zeros((0, 2)), 2), "n >= 1"),
        (lambda: moments.weighted_moments(np.zeros((2, 2)), np.ones(3) / 3, 2), r"weights must have shape"),
        (lambda: moments.weighted_moments(np.zeros((2, 2)), [0.5, nan], 2), "weights must contain only finite"),
        (lambda: moments.rkhs_sq_error(np.zeros(4), np.zeros(5), 2), "m must have trailing length K=5"),
        (lambda: moments.rkhs_sq_error(np.zeros(5), np.zeros(9), 2), "m_target must have trailing length K=5"),
        (lambda: moments.rkhs_sq_error(np.full(5, nan), np.zeros(5), 2), "m must contain only finite"),
        (lambda: moments.rkhs_sq_error(np.zeros(5), [0, 0, inf, 0, 0], 2), "m_target must contain only finite"),
        (lambda: moments.convolve_moments(np.zeros(4), np.zeros(5), 2), "trailing length K=5"),
        (lambda: moments.convolve_moments(np.full(5, nan), np.zeros(5), 2), "m_a must contain only finite"),
        (lambda: moments.translate_moments(np.zeros(5), [nan, 0.0], 2), "shift must contain only finite"),
        (lambda: moments.convolution_operator(np.zeros(4), 2), r"m_a must have shape \(5,\)"),
        (lambda: metrics.rkhs_error_ratio(np.full(2, nan), np.zeros(2), np.ones(2), 1), "finite"),
    ],
)
def test_bad_points_and_moment_vectors(fn, match):
    _raises(ValueError, match, fn)


def test_non_numeric_points():
    _raises(TypeError, "points must be a numeric array", lambda: moments.sample_moments("ab", 2))


# ----------------------------------------------------------------------------- controls and simulation
@pytest.mark.parametrize(
    "fn, match",
    [
        (lambda: ControlSignal([0.0, 1.0], [nan], [0.0]), "u must contain only finite"),
        (lambda: ControlSignal([0.0, 1.0], [0.0], [inf]), "v must contain only finite"),
        (lambda: ControlSignal([0.0, nan], [0.0], [0.0]), "times must contain only finite"),
        (lambda: ControlSignal([0.0, 1.0, 2.0], [0.0], [0.0]), r"u and v must have shape \(2,\)"),
        (lambda: ControlSignal([0.0, 1.0], [[0.0]], [0.0]), "u must have 1 dimensions"),
        (lambda: ControlSignal([0.0, 0.0], [0.0], [0.0]), "times must be strictly increasing"),
        (lambda: ControlSignal([0.0], [], []), "times must have at least 2"),
        (lambda: ControlSignal.constant(1.0, 1.0, T=1.0, tau=0.3), "T / tau must be a positive integer"),
        (lambda: ControlSignal.constant(1.0, 1.0, T=-1.0), "T must be a positive finite number"),
        (lambda: ControlSignal.constant(1.0, 1.0, T=1.0, tau=nan), "tau must be a positive finite number"),
        (lambda: simulate.unicycle_step(np.zeros((2, 3)), np.ones(2), nan, 1.0, 0.1), "u must be finite"),
        (lambda: simulate.unicycle_step(np.zeros((2, 3)), np.ones(2), 1.0, inf, 0.1), "v must be finite"),
        (lambda: simulate.unicycle_step(np.zeros((2, 3)), np.ones(2), 1.0, 1.0, nan), "dt must be finite"),
        (lambda: simulate.simulate(np.full((2, 3), nan), np.ones(2), ZEROS), "states0 must contain only finite"),
        (lambda: simulate.simulate(np.zeros((2, 2)), np.ones(2), ZEROS), r"states0 must have trailing shape \(3,\)"),
        (lambda: simulate.simulate(np.zeros((2, 3)), np.ones(3), ZEROS), r"beta must have shape \(2,\)"),
        (lambda: simulate.simulate(np.zeros((2, 3)), np.array([1.0, -1.0]), ZEROS), "beta must be positive"),
        (lambda: simulate.ensemble_moments(Swarm(Disk()), ZEROS, 2, n_nodes=0), "n_nodes must be an integer >= 1"),
        (lambda: dynamics.moment_rates(np.zeros((2, 3)), np.ones(2), 0.0, nan, 2), "v must contain only finite"),
        (lambda: dynamics.moment_rates(np.zeros((2, 3)), np.ones(2), inf, 1.0, 2), "u must contain only finite"),
        (lambda: dynamics.moment_rates(np.zeros((2, 3)), np.ones(3), 0.0, 1.0, 2), r"beta must have shape \(2,\)"),
        (
            lambda: dynamics.moment_rates(np.zeros((2, 2)), np.ones(2), 0.0, 1.0, 2),
            r"states must have trailing shape \(3,\)",
        ),
        (
            lambda: dynamics.moment_rates(np.zeros((2, 3)), np.ones(2), 0.0, 1.0, 2, weights=np.ones(3)),
            "weights must have shape",
        ),
    ],
)
def test_bad_controls_and_states(fn, match):
    _raises(ValueError, match, fn)


def test_controls_of_wrong_type():
    _raises(
        TypeError,
        "controls must be a ControlSignal",
        lambda: simulate.simulate(np.zeros((2, 3)), np.ones(2), [1.0, 2.0]),
    )
    _raises(TypeError, "controls must be a ControlSignal", lambda: metrics.control_effort("x"))


# ----------------------------------------------------------------------------- swarm and laws
@pytest.mark.parametrize(
    "beta",
    [
        Uniform(0.0, 1.0),
        Uniform(-1.0, 1.0),
        Uniform(-2.0, -1.0),
        Discrete((0.0, 1.0)),
        TruncatedNormal(0.5, 0.2, 0.0, 1.0),
    ],
)
def test_beta_support_must_be_positive(beta):
    _raises(ValueError, r"beta's support must lie in \(0, inf\)", lambda: Swarm(Disk(), beta=beta))


@pytest.mark.parametrize(
    "fn, exc, match",
    [
        (lambda: Swarm(Disk(), beta=1.0), TypeError, "beta must be a ScalarLaw"),
        (lambda: Swarm("disk"), TypeError, "initial must be a Pattern"),
        (
            lambda: Swarm(Disk(), heading="north"),
            TypeError,
            "heading must be a number or a momentctl.distributions law",
        ),
        (lambda: Swarm(Disk(), heading=nan), ValueError, "value must be finite"),
        (lambda: Swarm(Disk(), coupling="random"), ValueError, "coupling must be one of"),
        (lambda: Swarm(Disk(), coupling="monotone"), ValueError, "monotone coupling needs a curve initial pattern"),
        (lambda: Swarm(Circle(), beta=Discrete((0.9, 1.1)), coupling="monotone"), ValueError, "continuous beta"),
        (lambda: Uniform(0.5, inf), ValueError, "finite low <= high"),
        (lambda: Uniform(1.2, 0.8), ValueError, "low <= high"),
        (lambda: TruncatedNormal(1.0, 0.0), ValueError, "std must be a positive finite number"),
        (lambda: Discrete((0.9, 1.1), (0.9, 0.9)), ValueError, "probs must be 2 non-negative numbers summing to 1"),
        (
            lambda: Discrete((0.9, 1.1), (0.5, 0.500004)),
            ValueError,
            "probs must be 2 non-negative numbers summing to 1",
        ),
        (lambda: Discrete(()), ValueError, "values must hold at least one"),
        (lambda: Swarm(Disk()).sample(-1, RNG), ValueError, "n must be an integer >= 1"),
        (lambda: Swarm(Disk()).quadrature(n_heading_nodes=0), ValueError, "n_heading_nodes must be an integer >= 1"),
    ],
)
def test_bad_swarm_arguments(fn, exc, match):
    _raises(exc, match, fn)


# ----------------------------------------------------------------------------- tasks and metrics
@pytest.mark.parametrize(
    "fn, exc, match",
    [
        (lambda: tasks.get("no-such-task"), ValueError, "unknown task 'no-such-task'; known tasks: circle-to-circle"),
        (lambda: tasks.get("circle-to-circle").with_(tau=0.03), ValueError, "T / tau must be a positive integer"),
        (lambda: tasks.get("circle-to-circle").with_(u_max=0.0), ValueError, "u_max must be a positive finite number"),
        (lambda: tasks.get("circle-to-circle").with_(target="disk"), TypeError, "target must be a Pattern"),
        (lambda: metrics.wasserstein2([[nan, 0.0]], Disk(), RNG), ValueError, "points must contain only finite"),
        (lambda: metrics.wasserstein2(np.zeros((3, 2)), Disk(), RNG, n=0), ValueError, "n must be an integer >= 1"),
        (lambda: metrics.wasserstein2(np.zeros((3, 2)), Disk(), 1), TypeError, "rng must be a numpy.random.Generator"),
        (
            lambda: metrics.count_collisions(np.zeros((2, 2, 2)), d_min=0.0),
            ValueError,
            "d_min must be a positive finite number",
        ),
        (lambda: metrics.count_collisions(np.zeros((2, 2))), ValueError, "trajectory must have 3 dimensions"),
        (
            lambda: metrics.count_collisions(np.zeros((2, 2, 4))),
            ValueError,
            r"trajectory must have shape \(N \+ 1, n, 2 or 3\)",
        ),
        (lambda: metrics.count_collisions(np.full((2, 2, 2), nan)), ValueError, "trajectory must contain only finite"),
    ],
)
def test_bad_task_and_metric_arguments(fn, exc, match):
    _raises(exc, match, fn)


def test_no_nan_escapes_from_the_pipeline():
    """Extreme but finite inputs give finite outputs; non-finite ones raise before any arithmetic."""
    task = tasks.get("line-to-cluster")
    big = ControlSignal(task.times, np.full(task.n_steps, 1e-12), np.full(task.n_steps, 2.0))
    em = simulate.ensemble_moments(task.swarm, big, task.order)
    assert np.all(np.isfinite(em))
    robots = task.swarm.sample(50, RNG)
    traj = simulate.simulate_robots(
        robots, ControlSignal(task.times, np.zeros(task.n_steps), np.full(task.n_steps, -2.0))
    )
    assert np.all(np.isfinite(traj))
    assert np.all(np.isfinite(dynamics.moment_rates(traj[-1], robots.beta, 0.0, 2.0, task.order)))


def test_degenerate_laws_couplings_and_env_options_are_checked():
    import pytest

    from momentctl.distributions import TruncatedNormal, Uniform
    from momentctl.patterns import Segment
    from momentctl.rl import MomentLatentEnv
    from momentctl.swarm import Swarm

    with pytest.raises(ValueError, match="loc"):
        TruncatedNormal(loc=float("nan"))
    with pytest.raises(ValueError, match="monotone"):
        Swarm(Segment((0, 0), (1, 0)), beta=Uniform(1.0, 1.0), coupling="monotone")
    assert Uniform(1.0, 1.0).cdf([0.5, 1.0, 2.0]).tolist() == [0.0, 1.0, 1.0]
    with pytest.raises(ValueError, match="collision_penalty"):
        MomentLatentEnv("circle-to-circle", order=1, collision_penalty=1.0)
