"""Becker & Bretl ensemble steering: fitted displacement vs exact re-simulation, bounds, grid."""

import numpy as np
import pytest

import momentctl as mc
from momentctl.compare import EnsembleSteering
from momentctl.distributions import Uniform
from momentctl.simulate import simulate
from momentctl.steering import ensemble_steering, primitive_matrix


@pytest.mark.parametrize(
    "name", ["circle-to-circle", "line-to-cluster", "cluster-to-two-clusters", "line-to-rectangle"]
)
def test_fitted_displacement_matches_exact_resimulation(name):
    task = mc.tasks.get(name)
    sol = ensemble_steering(task)
    beta = np.random.default_rng(0).uniform(0.7, 1.3, 50)  # also off the fitted nodes
    final = simulate(np.zeros((50, 3)), beta, sol.controls)[-1, :, :2]
    np.testing.assert_allclose(final, sol.displacement(beta), atol=1e-12)
    c = sol.controls
    assert c.n_steps == task.n_steps and np.allclose(c.times, task.times)
    assert np.all(np.abs(c.u) <= task.u_max + 1e-12) and np.all(np.abs(c.v) <= task.v_max + 1e-12)
    assert sol.steps_used <= task.n_steps


def test_translation_is_near_exact_where_beta_is_known():
    # The ridge LS fit: over the design law the predicted displacement is close to the goal
    # (circle-to-circle: translate by (1, 0)); mean over Monte Carlo robots agrees.
    task = mc.tasks.get("circle-to-circle")
    sol = ensemble_steering(task)
    np.testing.assert_allclose(sol.goal, [1.0, 0.0])
    assert sol.residual < 0.01
    beta = Uniform(0.8, 1.2).sample(20000, np.random.default_rng(1))
    D = sol.displacement(beta)
    assert np.sqrt(np.mean(np.sum((D - sol.goal) ** 2, axis=1))) == pytest.approx(sol.residual, rel=0.05)


def test_random_heading_is_integrated():
    task = mc.tasks.get("circle-to-circle")
    task = task.with_(swarm=mc.Swarm(task.swarm.initial, heading=Uniform(-0.3, 0.3)))
    sol = ensemble_steering(task, heading_nodes=6)
    th = np.random.default_rng(2).uniform(-0.3, 0.3, 20)
    b = np.full(20, 1.05)
    s0 = np.column_stack([np.zeros((20, 2)), th])
    final = simulate(s0, b, sol.controls)[-1, :, :2]
    np.testing.assert_allclose(final, sol.displacement(b, th), atol=1e-12)


def test_primitive_matrix_shape_and_short_horizon():
    A = primitive_matrix(np.ones(4), 0.0, 3, np.pi / 2)
    assert A.shape == (4, 2, 3)
    np.testing.assert_allclose(A[0], [[1, 0, -1], [0, 1, 0]], atol=1e-15)
    short = mc.tasks.get("circle-to-circle").with_(T=2.0, tau=0.1)
    sol = ensemble_steering(short)
    assert sol.drives.size < 8 and sol.steps_used <= short.n_steps


def test_controller_and_bad_input():
    task = mc.tasks.get("circle-to-circle")
    p = EnsembleSteering().prepare(task, 0)
    assert p.compute_time >= 0 and p.info["residual_rms"] < 0.01
    with pytest.raises(ValueError, match="turn_angle"):
        ensemble_steering(task, turn_angle=0.0)
    with pytest.raises(ValueError, match="n_primitives"):
        ensemble_steering(task, n_primitives=0)
