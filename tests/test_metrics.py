"""Metrics: RKHS error, Wasserstein-2 with its floor, control effort, collision onsets."""

from __future__ import annotations

import numpy as np
import pytest

from momentctl.controls import ControlSignal
from momentctl.metrics import control_effort, count_collisions, rkhs_error, rkhs_error_ratio, wasserstein2
from momentctl.moments import rkhs_sq_error, sample_moments
from momentctl.patterns import Disk, Rectangle


# ----------------------------------------------------------------------------- RKHS error
def test_rkhs_error_of_points(rng):
    pts = rng.normal(size=(2, 50, 2))
    target = Disk((0.0, 0.0), 1.0).moments(4)
    e = rkhs_error(pts, target, 4)
    assert e.shape == (2,)
    np.testing.assert_allclose(e, rkhs_sq_error(sample_moments(pts, 4), target, 4))


def test_rkhs_error_ratio():
    m0, mF = np.array([1.0, 0.0]), np.array([0.0, 0.0])
    assert rkhs_error_ratio(m0, m0, mF, 1) == 1.0  # no progress
    assert rkhs_error_ratio(mF, m0, mF, 1) == 0.0  # perfect
    assert rkhs_error_ratio(np.array([0.5, 0.0]), m0, mF, 1) == pytest.approx(0.25)
    assert rkhs_error_ratio(mF, mF, mF, 1) == 0.0


# ----------------------------------------------------------------------------- W2
def test_w2_of_own_sample_is_at_its_floor(rng):
    """Robots drawn from the target itself cannot be told from it: W2 is of the size of the floor."""
    target = Rectangle((0.8, 0.0), (1.2, 1.5))
    res = wasserstein2(target.sample(5000, rng), target, rng, n=800)
    assert res.n == 800
    assert res.floor > 0
    assert 0.6 < res.ratio_to_floor < 1.6, res


def test_w2_of_translated_point_cloud_is_the_shift_exactly(rng):
    """W2(a + d, a) = |d| for any point set a (translation)."""
    a = rng.normal(size=(300, 2))
    d = np.array([0.6, -0.8])
    res = wasserstein2(a + d, a, rng, n=300)
    assert res.value == pytest.approx(1.0, abs=1e-9)
    assert res.floor == pytest.approx(
        0.0, abs=1e-7
    )  # (sqrt of a round-off-size cost) two resamplings of the same cloud without replacement


@pytest.mark.parametrize("shift", [0.5, 2.0])
def test_w2_of_translated_pattern_is_the_shift(rng, shift):
    """Robots on the target moved by d: W2 ~ sqrt(|d|^2 + floor^2), within the floor of |d|."""
    target = Disk((0.0, 0.0), 1.0)
    d = shift * np.array([np.cos(0.3), np.sin(0.3)])
    res = wasserstein2(target.sample(1000, rng) + d, target, rng, n=1000)
    assert abs(res.value - shift) < res.floor, res


def test_w2_uses_all_points_when_fewer_than_n(rng):
    res = wasserstein2(rng.normal(size=(50, 2)), Disk(), rng)
    assert res.n == 50


# ----------------------------------------------------------------------------- effort
def test_effort_of_constant_signal():
    c = ControlSignal.constant(1.5, -2.0, T=10.0, tau=0.05)
    assert control_effort(c) == pytest.approx((1.5**2 + 2.0**2) * 10.0, rel=1e-12)
    assert control_effort(ControlSignal.zeros()) == 0.0


def test_effort_on_nonuniform_grid():
    c = ControlSignal(np.array([0.0, 0.1, 0.5, 2.0]), np.array([1.0, -2.0, 0.0]), np.array([0.0, 1.0, 3.0]))
    assert control_effort(c) == pytest.approx(1.0 * 0.1 + 5.0 * 0.4 + 9.0 * 1.5)


# ----------------------------------------------------------------------------- collisions
def _brute_force_onsets(traj, d_min):
    d = np.linalg.norm(traj[:, :, None, :2] - traj[:, None, :, :2], axis=-1)
    iu = np.triu_indices(traj.shape[1], 1)
    contact = d[:, iu[0], iu[1]] < d_min
    return int(np.sum(contact[1:] & ~contact[:-1]))


def test_two_robots_crossing_count_once():
    t = np.linspace(0.0, 1.0, 51)
    a = np.column_stack([-1.0 + 2.0 * t, np.zeros_like(t)])  # passes through the origin
    b = np.column_stack([np.zeros_like(t), 0.02 + np.zeros_like(t)])  # sits there
    traj = np.stack([a, b], axis=1)
    res = count_collisions(traj, d_min=0.1)
    assert (res.count, res.n_robots, res.d_min) == (1, 2, 0.1)
    assert res.per_robot == 0.5
    # several steps in contact (distance < 0.1 while |x| < ~0.098): still one onset
    assert np.sum(np.linalg.norm(a - b, axis=1) < 0.1) > 3


def test_contact_at_start_and_staying_in_contact_is_not_recounted():
    traj = np.zeros((20, 2, 2))
    traj[:, 1, 0] = 0.05  # always 0.05 apart
    assert count_collisions(traj, d_min=0.1).count == 0


def test_separate_contacts_count_separately():
    x = np.array([1.0, 0.05, 0.05, 1.0, 1.0, 0.05, 1.0])  # approach, stay, leave, approach again, leave
    traj = np.zeros((x.size, 2, 2))
    traj[:, 1, 0] = x
    assert count_collisions(traj, d_min=0.1).count == 2


def test_contact_means_strictly_closer_than_d_min():
    traj = np.zeros((3, 2, 2))
    traj[:, 1, 0] = [1.0, 0.5, 0.25]  # apart, exactly 0.5 apart, then 0.25 apart
    assert count_collisions(traj, d_min=0.5).count == 1  # the onset is at 0.25, not at 0.5
    assert count_collisions(traj[:2], d_min=0.5).count == 0  # touching at exactly d_min is no contact
    assert count_collisions(traj, d_min=0.25).count == 0
    assert count_collisions(traj, d_min=0.2500001).count == 1


def test_three_robots_meeting_count_three_pairs():
    traj = np.array([[[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0]], [[0.0, 0.0], [0.01, 0.0], [0.0, 0.01]]])
    assert count_collisions(traj, d_min=0.1).count == 3


def test_collisions_match_brute_force(rng):
    traj = np.cumsum(rng.normal(scale=0.05, size=(40, 60, 3)), axis=0) + rng.uniform(-1, 1, (1, 60, 3))
    for d_min in (0.05, 0.1, 0.3):
        res = count_collisions(traj, d_min=d_min)
        assert res.count == _brute_force_onsets(traj, d_min), d_min
    assert _brute_force_onsets(traj, 0.1) > 0  # the random walk does produce contacts


def test_w2_reused_floor_gives_identical_results():
    from momentctl.patterns import Disk

    pts = Disk((0.3, 0.0), 1.0).sample(800, np.random.default_rng(5))
    full = wasserstein2(pts, Disk(), np.random.default_rng(9), n=300)
    reused = wasserstein2(pts, Disk(), np.random.default_rng(9), n=300, floor=full.floor)
    assert reused == full
    with pytest.raises(ValueError, match="floor"):
        wasserstein2(pts, Disk(), np.random.default_rng(9), n=300, floor=float("nan"))
