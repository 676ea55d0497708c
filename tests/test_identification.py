"""Beta identification from tracked robots and the estimate of the swarm's beta law."""

import numpy as np
import pytest

from momentctl.controls import ControlSignal
from momentctl.distributions import TruncatedNormal, Uniform
from momentctl.identification import EstimatedBetaLaw, estimate_beta_law, identify_beta
from momentctl.simulate import simulate

TAU = 0.05
PRIOR = (1.0, 0.4 / np.sqrt(12))


def _run(beta, L=40, heading=0.0, idle=0, seed=0):
    """Exact trajectories of robots with factors ``beta`` under a turning, driving input."""
    rng = np.random.default_rng(seed)
    u = 1.5 * np.sin(np.arange(L) * 0.3)
    v = np.full(L, 1.5)
    v[:idle] = 0.0
    n = beta.size
    s0 = np.column_stack([rng.normal(size=(n, 2)), np.broadcast_to(heading, (n,))])
    pos = simulate(s0, beta, ControlSignal(np.arange(L + 1) * TAU, u, v))[..., :2]
    return pos, u, v


def test_noiseless_recovery_to_1e_6():
    beta = np.random.default_rng(1).uniform(0.8, 1.2, 30)
    pos, u, v = _run(beta)
    est = identify_beta(pos, u, v, TAU, prior=PRIOR)
    assert np.max(np.abs(est.beta - beta)) < 1e-6
    assert est.noise_std < 1e-9


def test_noiseless_recovery_unknown_heading():
    rng = np.random.default_rng(2)
    beta = rng.uniform(0.8, 1.2, 30)
    heading = rng.uniform(-np.pi, np.pi, 30)
    pos, u, v = _run(beta, heading=heading)
    est = identify_beta(pos, u, v, TAU, theta0=None, prior=PRIOR)
    assert np.max(np.abs(est.beta - beta)) < 1e-6
    assert np.max(np.abs(np.angle(np.exp(1j * (est.theta0 - heading))))) < 1e-5


def test_noise_0_1_within_stated_tolerance():
    # Stated tolerance (documented in the module's tests, mpc.md): with position noise 0.1 and
    # 40 steps of this motion the error is ~0.02 RMS and within 4 reported stds for every robot.
    rng = np.random.default_rng(3)
    beta = rng.uniform(0.8, 1.2, 30)
    pos, u, v = _run(beta)
    obs = pos + 0.1 * rng.standard_normal(pos.shape)
    est = identify_beta(obs, u, v, TAU, prior=PRIOR)
    err = est.beta - beta
    assert np.sqrt(np.mean(err**2)) < 0.03
    assert np.all(np.abs(err) < 4 * est.std)
    assert 0.5 < np.sqrt(np.mean((err / est.std) ** 2)) < 1.6  # the std is calibrated
    assert est.noise_std == pytest.approx(0.1, rel=0.15)  # noise estimated from residuals


def test_v_zero_steps_give_the_prior_then_exact_recovery():
    beta = np.random.default_rng(4).uniform(0.8, 1.2, 30)
    pos, u, v = _run(beta, L=30, idle=10)
    still = identify_beta(pos[:11], u[:10], v[:10], TAU, prior=PRIOR)  # turns only: no information
    np.testing.assert_allclose(still.beta, PRIOR[0], atol=1e-6)
    np.testing.assert_allclose(still.std, PRIOR[1], rtol=1e-6)
    moving = identify_beta(pos, u, v, TAU, prior=PRIOR)
    assert np.max(np.abs(moving.beta - beta)) < 1e-6


def test_bad_input_is_refused():
    pos, u, v = _run(np.full(3, 1.0), L=5)
    with pytest.raises(ValueError, match="u and v"):
        identify_beta(pos, u[:-1], v, TAU)
    with pytest.raises(ValueError, match="tau"):
        identify_beta(pos, u, v, -1.0)
    with pytest.raises(ValueError, match="positions"):
        identify_beta(pos[:, :, 0], u, v, TAU)


def _estimate(beta, seed=0):
    pos, u, v = _run(beta, seed=seed)
    return identify_beta(pos, u, v, TAU, prior=PRIOR)


def test_law_keeps_the_design_law_when_consistent():
    design = Uniform(0.8, 1.2)
    est = _estimate(design.sample(30, np.random.default_rng(5)))
    law = estimate_beta_law(est, design)
    assert law.design_weight == 1.0 and law.p_value > 0.05
    for a, b in zip(law.quadrature(16), design.quadrature(16)):
        np.testing.assert_array_equal(a, b)


def test_law_follows_a_skewed_batch():
    design = Uniform(0.8, 1.2)
    true = TruncatedNormal(1.1, 0.08, 0.8, 1.2)
    b = true.sample(30, np.random.default_rng(6))
    law = estimate_beta_law(_estimate(b), design)
    assert law.design_weight == 0.0 and law.p_value < 1e-3
    x, w = law.quadrature(16)
    assert w.sum() == pytest.approx(1.0) and np.all(w > 0)
    assert np.dot(w, x) == pytest.approx(b.mean(), abs=2e-3)  # the smoothed empirical mean
    q = np.array([0.1, 0.5, 0.9])
    np.testing.assert_allclose(law.cdf(law.ppf(q)), q, atol=1e-3)
    # Its own samples reproduce its quadrature mean (Monte Carlo, 4 sigma).
    s = law.sample(20000, np.random.default_rng(0))
    assert abs(s.mean() - np.dot(w, x)) < 4 * s.std() / np.sqrt(s.size)


def test_law_outside_design_support_drops_the_design_law():
    design = Uniform(0.8, 1.2)
    b = np.random.default_rng(7).uniform(0.7, 1.3, 30)
    law = estimate_beta_law(_estimate(b), design)
    assert isinstance(law, EstimatedBetaLaw) and law.design_weight == 0.0 and "outside" in law.reason
    assert law.low < 0.8 and law.high > 1.2


def test_law_with_uninformative_estimates_is_the_design_law():
    design = Uniform(0.8, 1.2)
    beta = np.full(30, 1.15)
    pos, u, v = _run(beta, L=10, idle=10)
    law = estimate_beta_law(identify_beta(pos, u, v, TAU, prior=PRIOR), design)
    assert law.design_weight == 1.0 and "informative" in law.reason


def test_robots_that_stop_are_left_out_of_the_law():
    # Dropout: a third of the tracked robots freeze half-way; their fit is off the model (large
    # residual) and they must not be read as slow robots.
    design = Uniform(0.8, 1.2)
    beta = design.sample(30, np.random.default_rng(8))
    pos, u, v = _run(beta, L=40)
    pos[20:, :10] = pos[20, :10]
    est = identify_beta(pos, u, v, TAU, prior=PRIOR)
    assert est.residual_rms[:10].min() > 10 * est.residual_rms[10:].max()
    assert np.max(np.abs(est.beta[10:] - beta[10:])) < 1e-6  # the others are unaffected
    law = estimate_beta_law(est, design)
    assert law.samples.size == 20 and law.design_weight == 1.0
