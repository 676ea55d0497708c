"""Shared test set-up: single-threaded BLAS, seeded generators, an independent moment reference.

The thread limits are set before numpy is imported by any test module: the machine the tests
run on is shared, and multi-threaded BLAS on 2 cores only slows everyone down.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

try:  # threadpoolctl also limits pools that were started before the variables were read
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
except ImportError:  # pragma: no cover - optional
    pass

from hypothesis import HealthCheck, settings  # noqa: E402

# Property tests: deterministic (derandomized) and bounded, so the default run stays short.
settings.register_profile(
    "momentctl", max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile("momentctl")


@pytest.fixture
def rng() -> np.random.Generator:
    """A fresh, seeded generator per test (same seed, same result)."""
    return np.random.default_rng(20240611)


def reference_index_list(order: int) -> list[tuple[int, int]]:
    """Graded multi-indices written out independently of momentctl (for cross-checks)."""
    return [(d - j, j) for d in range(1, order + 1) for j in range(d + 1)]


def mc_moments(points: np.ndarray, order: int, chunk: int = 250_000) -> tuple[np.ndarray, np.ndarray]:
    """Monte Carlo moments of ``points`` (n, 2) and their standard errors, shape (K,) each.

    An independent reference: a loop over multi-indices with power columns built by repeated
    multiplication, processed in chunks to bound memory. The standard error of moment k is
    ``std(x^k1 y^k2) / sqrt(n)``.
    """
    idx = reference_index_list(order)
    n = points.shape[0]
    s1 = np.zeros(len(idx))
    s2 = np.zeros(len(idx))
    for start in range(0, n, chunk):
        x = points[start : start + chunk, 0]
        y = points[start : start + chunk, 1]
        px = [np.ones_like(x)]
        py = [np.ones_like(y)]
        for _ in range(order):
            px.append(px[-1] * x)
            py.append(py[-1] * y)
        for i, (a, b) in enumerate(idx):
            f = px[a] * py[b]
            s1[i] += f.sum()
            s2[i] += np.dot(f, f)
    mean = s1 / n
    var = np.maximum(s2 / n - mean**2, 0.0) * n / (n - 1)
    return mean, np.sqrt(var / n)


def assert_within_se(exact: np.ndarray, mc: np.ndarray, se: np.ndarray, n_se: float = 5.0, what: str = "") -> None:
    """Every exact moment lies within ``n_se`` Monte Carlo standard errors of its estimate.

    Moments whose samples are constant (se = 0, e.g. odd moments of a point mass) must agree to
    round-off instead.
    """
    exact = np.asarray(exact)
    tol = n_se * se + 1e-12 * (1.0 + np.abs(exact))
    bad = np.abs(exact - mc) > tol
    if np.any(bad):
        z = np.abs(exact - mc) / np.maximum(se, 1e-300)
        raise AssertionError(
            f"{what}: {bad.sum()} of {bad.size} moments outside {n_se} standard errors; worst z = {z.max():.2f} "
            f"at index {int(np.argmax(z))} (exact {exact[np.argmax(z)]!r}, MC {mc[np.argmax(z)]!r})"
        )
