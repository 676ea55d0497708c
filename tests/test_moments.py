"""The moment kernel transform: index set, weights, sample moments, algebra, CasADi/torch twins."""

from __future__ import annotations

from math import comb, factorial

import numpy as np
import pytest
from conftest import reference_index_list
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from momentctl.moments import (
    MAX_ORDER,
    casadi_weighted_moments,
    central_second_moments,
    convolution_operator,
    convolve_moments,
    from_moment_matrix,
    moment_matrix,
    multi_indices,
    n_moments,
    rkhs_norm,
    rkhs_sq_error,
    rkhs_weights,
    sample_moments,
    translate_moments,
    weighted_moments,
)


def loop_moments(points: np.ndarray, order: int, weights=None) -> np.ndarray:
    """Straightforward reference: one np.mean(x**a * y**b) per multi-index."""
    x, y = points[..., 0], points[..., 1]
    if weights is None:
        return np.stack([np.mean(x**a * y**b, axis=-1) for a, b in reference_index_list(order)], axis=-1)
    return np.stack([np.sum(weights * x**a * y**b, axis=-1) for a, b in reference_index_list(order)], axis=-1)


# ----------------------------------------------------------------------------- index set and weights
@pytest.mark.parametrize("order", range(1, MAX_ORDER + 1))
def test_multi_indices_graded_order_and_count(order):
    k = multi_indices(order)
    assert k.shape == (order * (order + 3) // 2, 2) == (n_moments(order), 2)
    assert [tuple(r) for r in k] == reference_index_list(order)
    deg = k.sum(axis=1)
    assert np.all(np.diff(deg) >= 0) and deg.min() == 1 and deg.max() == order
    # inside one degree, k1 decreases
    for d in range(1, order + 1):
        assert np.all(np.diff(k[deg == d, 0]) == -1)
    assert len({tuple(r) for r in k}) == k.shape[0]


def test_first_indices_are_the_papers():
    assert [tuple(r) for r in multi_indices(2)] == [(1, 0), (0, 1), (2, 0), (1, 1), (0, 2)]


@pytest.mark.parametrize("order", range(1, MAX_ORDER + 1))
def test_rkhs_weights_are_inverse_factorials(order):
    w = rkhs_weights(order)
    expected = [1.0 / (factorial(a) * factorial(b)) for a, b in reference_index_list(order)]
    np.testing.assert_allclose(w, expected, rtol=1e-15)


def test_cached_tables_are_read_only():
    with pytest.raises(ValueError):
        multi_indices(3)[0, 0] = 5
    with pytest.raises(ValueError):
        rkhs_weights(3)[0] = 5


# ----------------------------------------------------------------------------- sample moments
@pytest.mark.parametrize("order", [1, 2, 5, 8, 12])
def test_sample_moments_match_loop_reference(order, rng):
    pts = rng.uniform(-1.5, 1.5, size=(500, 2))
    np.testing.assert_allclose(sample_moments(pts, order), loop_moments(pts, order), rtol=1e-11, atol=1e-13)


@pytest.mark.parametrize("shape", [(30_001, 2), (3, 5_003, 2), (40, 700, 2)])
def test_blocked_moments_match_loop_reference(shape, rng):
    """Large point sets are processed in blocks of robots; the result must not depend on it."""
    pts = rng.uniform(-1.5, 1.5, size=shape)
    np.testing.assert_allclose(sample_moments(pts, 8), loop_moments(pts, 8), rtol=1e-11, atol=1e-12)
    w = rng.random(shape[:-1])
    w /= w.sum(axis=-1, keepdims=True)
    np.testing.assert_allclose(weighted_moments(pts, w, 5), loop_moments(pts, 5, w), rtol=1e-11, atol=1e-12)
    w1 = np.full(shape[-2], 1.0 / shape[-2])  # one weight vector shared by the batch
    np.testing.assert_allclose(weighted_moments(pts, w1, 5), sample_moments(pts, 5), rtol=1e-11, atol=1e-12)


def test_sample_moments_batched(rng):
    pts = rng.normal(size=(3, 4, 50, 2))
    out = sample_moments(pts, 4)
    assert out.shape == (3, 4, 14)
    for i in range(3):
        for j in range(4):
            np.testing.assert_allclose(out[i, j], loop_moments(pts[i, j], 4), rtol=1e-12, atol=1e-14)


def test_weighted_moments_match_loop(rng):
    pts = rng.normal(size=(30, 2))
    w = rng.random(30)
    w /= w.sum()
    np.testing.assert_allclose(weighted_moments(pts, w, 6), loop_moments(pts, 6, w), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(weighted_moments(pts, np.full(30, 1 / 30), 6), sample_moments(pts, 6), rtol=1e-12)


def test_moment_matrix_round_trip(rng):
    pts = rng.normal(size=(40, 2))
    P = moment_matrix(pts, 5)
    assert P.shape == (6, 6)
    assert P[0, 0] == pytest.approx(1.0)
    np.testing.assert_allclose(from_moment_matrix(P, 5), sample_moments(pts, 5))


def test_single_point_moments_are_monomials():
    m = sample_moments(np.array([[2.0, -3.0]]), 4)
    np.testing.assert_allclose(m, [2.0**a * (-3.0) ** b for a, b in reference_index_list(4)])


# ----------------------------------------------------------------------------- properties (hypothesis)
coords = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
point_sets = st.integers(1, 25).flatmap(lambda n: arrays(np.float64, (n, 2), elements=coords))
orders = st.integers(1, 8)


def _close(a, b, order, scale=2.0):
    # moments of order d of points bounded by `scale` are bounded by (2 scale)^d: a relative tolerance
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-11 * (2 * scale) ** order)


@given(pts=point_sets, shift=arrays(np.float64, (2,), elements=coords), order=orders)
def test_binomial_rule_translate_equals_moments_of_translated_set(pts, shift, order):
    _close(translate_moments(sample_moments(pts, order), shift, order), sample_moments(pts + shift, order), order)


@given(a=point_sets, b=point_sets, order=orders)
def test_binomial_rule_convolution_equals_moments_of_all_pairwise_sums(a, b, order):
    sums = (a[:, None, :] + b[None, :, :]).reshape(-1, 2)  # the law of A + B for independent uniform picks
    ma, mb = sample_moments(a, order), sample_moments(b, order)
    _close(convolve_moments(ma, mb, order), sample_moments(sums, order), order)
    _close(convolve_moments(mb, ma, order), sample_moments(sums, order), order)
    C = convolution_operator(ma, order)
    assert C.shape == (ma.size, ma.size + 1)
    _close(C @ np.r_[1.0, mb], sample_moments(sums, order), order)


def test_convolution_batches_broadcast(rng):
    a = rng.normal(size=(4, 1, 9))
    b = rng.normal(size=(1, 3, 9))
    out = convolve_moments(a, b, 3)
    assert out.shape == (4, 3, 9)
    np.testing.assert_allclose(out[2, 1], convolve_moments(a[2, 0], b[0, 1], 3))


def test_convolution_coefficients_by_hand(rng):
    """The binomial rule written out for two entries, on arbitrary (not point-set) moment vectors."""
    k = {tuple(r): i for i, r in enumerate(multi_indices(3))}
    ma, mb = rng.normal(size=9), rng.normal(size=9)
    m = convolve_moments(ma, mb, 3)
    A = lambda i, j: 1.0 if (i, j) == (0, 0) else ma[k[(i, j)]]  # noqa: E731
    B = lambda i, j: 1.0 if (i, j) == (0, 0) else mb[k[(i, j)]]  # noqa: E731
    assert m[k[(2, 0)]] == pytest.approx(A(2, 0) + 2 * A(1, 0) * B(1, 0) + B(2, 0))
    expected_21 = sum(comb(2, i) * comb(1, j) * A(i, j) * B(2 - i, 1 - j) for i in range(3) for j in range(2))
    assert m[k[(2, 1)]] == pytest.approx(expected_21)


@given(m=arrays(np.float64, (14,), elements=st.floats(-50, 50)), order=st.just(4))
def test_rkhs_error_zero_on_equal_and_nonnegative(m, order):
    assert rkhs_sq_error(m, m, order) == 0.0
    assert rkhs_sq_error(m, np.zeros_like(m), order) >= 0.0


@given(
    m=arrays(np.float64, (20,), elements=st.floats(-50, 50)),
    d=arrays(np.float64, (20,), elements=st.floats(-5, 5)),
    j=st.integers(0, 19),
    big=st.floats(1e-6, 5.0),
)
def test_rkhs_error_positive_iff_different_and_symmetric(m, d, j, big):
    d = d.copy()
    d[j] = big  # at least one moment differs
    m2 = m + d
    e = rkhs_sq_error(m, m2, 5)
    assert e > 0.0
    assert e == pytest.approx(rkhs_sq_error(m2, m, 5), rel=1e-15)
    expected = np.sum((m - m2) ** 2 * rkhs_weights(5))
    assert e == pytest.approx(expected, rel=1e-12)


def test_rkhs_error_batches_and_norm(rng):
    m = rng.normal(size=(6, 5))
    t = rng.normal(size=5)
    e = rkhs_sq_error(m, t, 2)
    assert e.shape == (6,)
    np.testing.assert_allclose(e, [np.sum(rkhs_weights(2) * (r - t) ** 2) for r in m])
    np.testing.assert_allclose(rkhs_norm(t, 2) ** 2, rkhs_sq_error(t, 0 * t, 2))


@given(pts=point_sets, order=orders, seed=st.integers(0, 2**32 - 1))
def test_sample_moments_permutation_invariant(pts, order, seed):
    perm = np.random.default_rng(seed).permutation(pts.shape[0])
    _close(sample_moments(pts[perm], order), sample_moments(pts, order), order)


def test_central_second_moments(rng):
    pts = rng.normal([1.0, -2.0], [0.5, 2.0], size=(1000, 2))
    mx, my, vxx, vxy, vyy = central_second_moments(sample_moments(pts, 2))
    C = np.cov(pts.T, bias=True)
    np.testing.assert_allclose([mx, my], pts.mean(0))
    np.testing.assert_allclose([vxx, vxy, vyy], [C[0, 0], C[0, 1], C[1, 1]], atol=1e-10)


# ----------------------------------------------------------------------------- CasADi and torch twins
def test_casadi_weighted_moments_match_numpy(rng):
    import casadi as ca

    pts = rng.normal(size=(12, 2))
    w = rng.random(12)
    w /= w.sum()
    xy = ca.SX.sym("xy", 12, 2)
    f = ca.Function("m", [xy], [casadi_weighted_moments(xy, w, 7)])
    np.testing.assert_allclose(np.asarray(f(pts)).ravel(), weighted_moments(pts, w, 7), rtol=1e-12, atol=1e-13)


def test_torch_sample_moments_match_numpy(rng):
    torch = pytest.importorskip("torch")
    from momentctl.moments import torch_rkhs_sq_error, torch_sample_moments

    pts = rng.normal(size=(2, 40, 2))
    t = torch.tensor(pts, dtype=torch.float64, requires_grad=True)
    m = torch_sample_moments(t, 6)
    np.testing.assert_allclose(m.detach().numpy(), sample_moments(pts, 6), rtol=1e-12, atol=1e-13)
    target = sample_moments(pts[0], 6)
    e = torch_rkhs_sq_error(m, torch.tensor(target), 6)
    np.testing.assert_allclose(
        e.detach().numpy(), rkhs_sq_error(sample_moments(pts, 6), target, 6), rtol=1e-12, atol=1e-12
    )
    e.sum().backward()  # differentiable
    assert t.grad is not None and torch.isfinite(t.grad).all()
