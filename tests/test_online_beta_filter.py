"""OnlineBetaFilter (recursive, batched beta identification) against the truth and identify_beta."""

import numpy as np
import pytest

from momentctl.distributions import TruncatedNormal, Uniform
from momentctl.identification import OnlineBetaFilter, identify_beta
from momentctl.simulate import unicycle_step

TAU = 0.05
DESIGN = Uniform(0.8, 1.2)


def _episodes(beta, L, heading, noise, seed, idle=0):
    """Exact trajectories under per-episode random inputs; returns noisy positions (L+1, B, n, 2), u, v (L, B)."""
    rng = np.random.default_rng(seed)
    B, n = beta.shape
    th0 = np.zeros((B, n)) if heading is not None else rng.uniform(-np.pi, np.pi, (B, n))
    s = np.concatenate([rng.normal(size=(B, n, 2)), th0[..., None]], -1)
    u = rng.uniform(-3, 3, (L, B))
    v = rng.uniform(-2, 2, (L, B))
    v[:idle] = 0.0
    P = [s[..., :2]]
    for l in range(L):
        s = unicycle_step(s, beta, u[l][:, None], v[l][:, None], TAU)
        P.append(s[..., :2])
    P = np.array(P)
    return P + noise * rng.normal(size=P.shape), u, v


def _run(P, u, v, **kw):
    f = OnlineBetaFilter(DESIGN, TAU, **kw)
    f.reset(P[0])
    for l in range(len(u)):
        f.update(u[l], v[l], P[l + 1])
    return f


def _betas(seed, n=30):
    rng = np.random.default_rng(seed)
    return np.stack(
        [DESIGN.sample(n, rng), Uniform(0.7, 1.3).sample(n, rng), TruncatedNormal(1.1, 0.08, 0.8, 1.2).sample(n, rng)]
    )


@pytest.mark.parametrize("heading", [0.0, None])
def test_noiseless_recovery_and_law_features(heading):
    beta = _betas(0)
    P, u, v = _episodes(beta, 20, heading, 0.0, seed=1)
    f = _run(P, u, v, theta0=heading)
    assert np.max(np.abs(f.beta - beta)) < 1e-3
    feat = f.law_features()
    s0 = 0.4 / np.sqrt(12)
    np.testing.assert_allclose(feat[:, 0], (beta.mean(1) - 1.0) / s0, atol=5e-3)
    np.testing.assert_allclose(feat[:, 1], (beta.std(1, ddof=1) - s0) / s0, atol=5e-3)
    np.testing.assert_allclose(feat[:, 2], 1.0, atol=1e-3)
    # the skewed batch reads as a faster swarm, the wide one as a wider one
    assert feat[2, 0] > 0.5 and feat[1, 1] > 0.2


@pytest.mark.parametrize("heading", [0.0, None])
def test_noisy_agrees_with_batch_fit(heading):
    beta = _betas(2)
    P, u, v = _episodes(beta, 120, heading, 0.1, seed=3)
    f = _run(P, u, v, theta0=heading)
    s0 = 0.4 / np.sqrt(12)
    for b in range(beta.shape[0]):
        ref = identify_beta(P[:, b], u[:, b], v[:, b], TAU, theta0=heading, prior=(1.0, s0))
        assert np.max(np.abs(f.beta[b] - ref.beta) / ref.std) < 0.5
        if heading is not None:
            np.testing.assert_allclose(f.std[b], ref.std, rtol=0.1)
        else:
            # the profile curvature carries the heading's uncertainty; identify_beta's Gauss-Newton
            # std holds the fitted heading fixed, so it can only be smaller
            assert np.all(f.std[b] > 0.9 * ref.std)
        assert abs(f.sigma[b] - 0.1) < 0.01
    # and the estimates are right to their stated accuracy (z-scores of 90 robots)
    z = (f.beta - beta) / f.std
    assert abs(z.mean()) < 0.5 and 0.6 < z.std() < 1.5


def test_no_motion_keeps_the_prior():
    beta = _betas(4)
    P, u, v = _episodes(beta, 10, 0.0, 0.05, seed=5, idle=10)
    f = _run(P, u, v, theta0=0.0)
    np.testing.assert_allclose(f.beta, 1.0, atol=1e-3)
    np.testing.assert_allclose(f.law_features(), 0.0, atol=2e-3)


def test_batched_equals_separate_episodes():
    beta = _betas(6)
    P, u, v = _episodes(beta, 30, None, 0.02, seed=7)
    f = _run(P, u, v)
    for b in range(beta.shape[0]):
        g = _run(P[:, b : b + 1], u[:, b : b + 1], v[:, b : b + 1])
        np.testing.assert_allclose(g.beta[0], f.beta[b], rtol=0, atol=1e-12)
        np.testing.assert_allclose(g.law_features()[0], f.law_features()[b], atol=1e-12)


def test_bad_input():
    with pytest.raises(TypeError, match="prior"):
        OnlineBetaFilter((0.8, 1.2), TAU)
    with pytest.raises(ValueError, match="tau"):
        OnlineBetaFilter(DESIGN, 0.0)
    f = OnlineBetaFilter(DESIGN, TAU)
    with pytest.raises(RuntimeError, match="reset"):
        f.update(0.0, 1.0, np.zeros((1, 3, 2)))
    f.reset(np.zeros((2, 3, 2)))
    with pytest.raises(ValueError, match="positions"):
        f.update(0.0, 1.0, np.zeros((2, 4, 2)))
    with pytest.raises(ValueError, match="finite"):
        f.update(np.nan, 1.0, np.zeros((2, 3, 2)))
