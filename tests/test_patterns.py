"""Exact pattern moments against 10^6-sample Monte Carlo, and the Pattern contract."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import assert_within_se, mc_moments

from momentctl.moments import multi_indices, sample_moments
from momentctl.patterns import Circle, Disk, Empirical, Mixture, Pattern, Rectangle, Segment

N_MC = 1_000_000
ORDER = 6


def _patterns():
    cloud = np.random.default_rng(7).normal([0.4, -0.3], [0.8, 0.5], size=(37, 2))
    return {
        "circle": Circle((0.3, -0.2), 1.5),
        "segment": Segment((-1.0, 0.5), (2.0, 1.2)),
        "disk": Disk((0.5, 0.7), 0.8),
        "rectangle": Rectangle((-1.0, 0.2), (0.5, 2.0)),
        "mixture": Mixture(
            (Disk((-0.5, 0.5), 1.0), Circle((0.5, 1.5), 0.5), Segment((0, -1), (1, -1))), (0.3, 0.5, 0.2)
        ),
        "empirical": Empirical(cloud),
    }


PATTERNS = _patterns()


@pytest.mark.parametrize("name", list(PATTERNS))
def test_exact_moments_match_monte_carlo(name, rng):
    """Every pattern class: exact moments within 5 standard errors of 10^6 samples, at order 6."""
    pat = PATTERNS[name]
    pts = pat.sample(N_MC, rng)
    assert pts.shape == (N_MC, 2)
    mc, se = mc_moments(pts, ORDER)
    assert_within_se(pat.moments(ORDER), mc, se, what=name)


@pytest.mark.parametrize("name", list(PATTERNS))
def test_moments_consistent_across_orders(name):
    """Order-M moments are the first entries of the order-(M+1) vector (one index set, nested)."""
    pat = PATTERNS[name]
    hi = pat.moments(9)
    for order in range(1, 9):
        lo = pat.moments(order)
        assert lo.shape == (order * (order + 3) // 2,)
        np.testing.assert_allclose(lo, hi[: lo.size], rtol=1e-12, atol=1e-13)


def test_closed_forms_at_the_origin():
    """Known values: unit circle E[x^2] = 1/2, E[x^4] = 3/8, E[x^2 y^2] = 1/8; unit disk E[x^2] = 1/4;
    unit square E[x^a y^b] = 1 / ((a+1)(b+1)); segment [0,1] x {0}: E[x^a] = 1/(a+1)."""
    k = multi_indices(4)
    pos = {tuple(kk): i for i, kk in enumerate(k)}
    c = Circle((0.0, 0.0), 1.0).moments(4)
    assert c[pos[(2, 0)]] == pytest.approx(0.5)
    assert c[pos[(4, 0)]] == pytest.approx(3 / 8)
    assert c[pos[(2, 2)]] == pytest.approx(1 / 8)
    assert np.all(np.abs(c[[pos[(1, 0)], pos[(0, 1)], pos[(1, 1)], pos[(3, 0)], pos[(3, 1)]]]) < 1e-15)
    d = Disk((0.0, 0.0), 2.0).moments(4)
    assert d[pos[(2, 0)]] == pytest.approx(4 * 0.25)
    r = Rectangle((0.0, 0.0), (1.0, 1.0)).moments(4)
    np.testing.assert_allclose(r, [1.0 / ((a + 1) * (b + 1)) for a, b in k], rtol=1e-13)
    s = Segment((0.0, 0.0), (1.0, 0.0)).moments(4)
    np.testing.assert_allclose(s, [1.0 / (a + 1) if b == 0 else 0.0 for a, b in k], rtol=1e-13, atol=1e-15)


def test_mean_covariance_and_bounds(rng):
    for name, pat in PATTERNS.items():
        pts = pat.sample(20_000, rng)
        lo, hi = pat.bounds()
        assert np.all(pts >= lo - 1e-12) and np.all(pts <= hi + 1e-12), name
        np.testing.assert_allclose(pat.mean(), pts.mean(axis=0), atol=0.05, err_msg=name)
        np.testing.assert_allclose(pat.covariance(), np.cov(pts.T), atol=0.05, err_msg=name)


def test_empirical_moments_are_its_sample_moments():
    pts = np.random.default_rng(3).uniform(-2, 2, size=(11, 2))
    np.testing.assert_allclose(Empirical(pts).moments(5), sample_moments(pts, 5), rtol=1e-14)
    # the pattern keeps its own copy
    e = Empirical(pts)
    pts[0] = 100.0
    assert np.all(e.points < 100.0)


def test_curve_patterns_push_uniform_parameter_to_the_pattern():
    s = (np.arange(4000) + 0.5) / 4000  # midpoint rule: converges fast for these smooth curves
    for pat in (Circle((1.0, -1.0), 0.7), Segment((-2.0, 1.0), (-1.0, 1.5))):
        np.testing.assert_allclose(sample_moments(pat.curve(s), 4), pat.moments(4), atol=1e-6)
    with pytest.raises(ValueError, match="curve"):
        Disk().curve(np.array([0.5]))


def test_sampling_is_deterministic_given_seed():
    for pat in PATTERNS.values():
        a = pat.sample(100, np.random.default_rng(5))
        b = pat.sample(100, np.random.default_rng(5))
        np.testing.assert_array_equal(a, b)


def test_user_pattern_plugs_in_through_base_class(rng):
    """A user's own pattern: subclass Pattern, implement _sample and _moments."""

    class Point(Pattern):
        def __init__(self, p):
            self.p = np.asarray(p, dtype=float)

        def _sample(self, n, rng):
            return np.tile(self.p, (n, 1))

        def _moments(self, order):
            return sample_moments(self.p[None, :], order)

    pt = Point((0.5, -2.0))
    m = pt.moments(3)
    np.testing.assert_allclose(m, sample_moments(pt.sample(3, rng), 3))
    assert pt.mean() == pytest.approx([0.5, -2.0])
    np.testing.assert_allclose(pt.covariance(), np.zeros((2, 2)), atol=1e-14)
    # it mixes with the library's patterns
    mix = Mixture((pt, Disk((0, 0), 1.0)), (0.5, 0.5))
    np.testing.assert_allclose(mix.moments(3), 0.5 * m + 0.5 * Disk((0, 0), 1.0).moments(3))


def test_monte_carlo_check_has_power(rng):
    """The 5-SE criterion at 10^6 samples resolves a 1 % change of a disk's radius (the check can fail)."""
    pts = Disk((0.5, 0.7), 0.8).sample(N_MC, rng)
    mc, se = mc_moments(pts, ORDER)
    with pytest.raises(AssertionError, match="standard errors"):
        assert_within_se(Disk((0.5, 0.7), 0.808).moments(ORDER), mc, se)


def _polar_reference(center, radius, order, disk: bool):
    """Independent quadrature: trapezoid in the angle (exact for trig polynomials of degree < 64) and,
    for the disk, 40-point Gauss-Legendre in the radius with the area weight 2 r / R^2."""
    phi = 2 * np.pi * np.arange(64) / 64
    if disk:
        t, w = np.polynomial.legendre.leggauss(40)
        r = radius * 0.5 * (t + 1)
        wr = 0.5 * w * 2 * r / radius  # density of the radius is 2 r / R^2 on [0, R], times dr = R/2 dt
    else:
        r, wr = np.array([radius]), np.array([1.0])
    R, PHI = np.meshgrid(r, phi, indexing="ij")
    W = np.outer(wr, np.full(64, 1 / 64))
    x, y = center[0] + R * np.cos(PHI), center[1] + R * np.sin(PHI)
    return np.array([np.sum(W * x**a * y**b) for a, b in multi_indices(order)])


@pytest.mark.parametrize("order", [3, 8, 12])
def test_exact_moments_match_independent_quadrature(order):
    """Exact to ~1e-12 (relative), far beyond what Monte Carlo can check."""
    c, r = (0.7, -1.3), 1.4
    scale = (np.abs(c).max() + r) ** multi_indices(order).sum(axis=1)
    np.testing.assert_allclose(
        Circle(c, r).moments(order) / scale, _polar_reference(c, r, order, False) / scale, rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(
        Disk(c, r).moments(order) / scale, _polar_reference(c, r, order, True) / scale, rtol=0, atol=1e-12
    )
    lo, hi = np.array([-0.4, 0.3]), np.array([1.1, 2.0])
    k = multi_indices(order)
    rect = [
        (hi[0] ** (a + 1) - lo[0] ** (a + 1))
        / ((a + 1) * (hi[0] - lo[0]))
        * (hi[1] ** (b + 1) - lo[1] ** (b + 1))
        / ((b + 1) * (hi[1] - lo[1]))
        for a, b in k
    ]
    np.testing.assert_allclose(Rectangle(lo, hi).moments(order), rect, rtol=1e-12)
    a, b = np.array([-2.0, 1.0]), np.array([0.5, -0.5])
    t, w = np.polynomial.legendre.leggauss(30)
    pts = a + 0.5 * (t[:, None] + 1) * (b - a)
    seg = [np.sum(0.5 * w * pts[:, 0] ** p * pts[:, 1] ** q) for p, q in k]
    np.testing.assert_allclose(Segment(a, b).moments(order), seg, rtol=1e-12, atol=1e-14)
