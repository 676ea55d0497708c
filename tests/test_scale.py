"""Final-state and chunked simulation: the same numbers as the full trajectory, bounded memory."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from momentctl import ControlSignal, tasks
from momentctl.controllers import run_closed_loop
from momentctl.moments import sample_moments
from momentctl.simulate import simulate, simulate_final_moments

TASK = tasks.get("line-to-cluster")


def _controls(task, seed: int = 0) -> ControlSignal:
    rng = np.random.default_rng(seed)
    return ControlSignal(
        task.times,
        rng.uniform(-task.u_max, task.u_max, task.n_steps),
        rng.uniform(-task.v_max, task.v_max, task.n_steps),
    )


class _Wiggle:
    """A closed-loop policy that reacts to the tracked robots (so the tracked set matters)."""

    def reset(self, task, rng):
        pass

    def act(self, step, t, tracked):
        c = tracked.mean(axis=0)
        return float(np.sin(c[0] + step)), float(1.0 + 0.5 * np.cos(c[1]))


def test_final_chunks_equal_the_trajectory():
    r = TASK.swarm.sample(1003, np.random.default_rng(1))
    c = _controls(TASK)
    full = simulate(r.states, r.beta, c)
    for chunk in (97, 1000, None):
        fin = simulate(r.states, r.beta, c, keep="final", chunk=chunk)
        np.testing.assert_allclose(fin, full[-1], rtol=0, atol=1e-12)
    one = simulate(r.states[:3], r.beta[:3], c, keep="final", chunk=1)
    np.testing.assert_allclose(one, full[-1, :3], rtol=0, atol=1e-12)
    m, kept = simulate_final_moments(r, c, 6, chunk=251, n_keep=150)
    np.testing.assert_allclose(m, sample_moments(full[-1, :, :2], 6), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(kept, simulate(r.states, r.beta, c, keep="final")[:150, :2])
    with pytest.raises(ValueError, match="keep"):
        simulate(r.states, r.beta, c, keep="last")


def test_closed_loop_keep_and_on_step_match_the_full_loop():
    r = TASK.swarm.sample(500, np.random.default_rng(2))
    kw = dict(n_tracked=20, actuation_noise=0.05, dropout_fraction=0.1)
    full = run_closed_loop(TASK, r, _Wiggle(), np.random.default_rng(3), **kw)
    seen = []
    part = run_closed_loop(
        TASK,
        r,
        _Wiggle(),
        np.random.default_rng(3),
        keep=40,
        on_step=lambda l, s: seen.append(sample_moments(s[:, :2], 2)),
        **kw,
    )
    np.testing.assert_array_equal(part.trajectory, full.trajectory[:, :40])
    np.testing.assert_array_equal(part.final, full.trajectory[-1])
    np.testing.assert_array_equal(part.controls.u, full.controls.u)
    np.testing.assert_allclose(np.array(seen), sample_moments(full.trajectory[..., :2], 2), rtol=1e-12, atol=1e-12)


def test_final_state_memory_is_bounded():
    n, task = 200_000, TASK.with_(T=5.0)
    r = task.swarm.sample(n, np.random.default_rng(4))
    c = _controls(task)
    full_bytes = (task.n_steps + 1) * n * 3 * 8  # what simulate(..., keep="all") allocates: 482 MB
    tracemalloc.start()
    try:
        m, _ = simulate_final_moments(r, c, 4)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert np.all(np.isfinite(m))
    assert peak < 0.2 * full_bytes, f"peak {peak / 1e6:.0f} MB"
