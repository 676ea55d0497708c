"""Temporally correlated exploration by incremental inputs (issue 11, cold PPO).

Why
    The cold policy's Gaussian exploration is independent from decision to decision, so the
    turns it tries are short wiggles whose net heading change is a random walk of small steps;
    the maneuvers that cancel the beta spread are turns held over many decisions. SB3's gSDE
    with one noise draw per rollout (``sde_sample_freq=-1``) was measured and is worse
    (benchmarks/results/rl.md).

What (``increments = r``)
    The action is the CHANGE of the broadcast input, in units of the bounds:
    ``u_t = clip(u_{t-1} + r a_0 u_max, -u_max, u_max)`` and likewise ``v``, with ``u_{-1} = v_{-1} = 0``,
    held for the decision's ``action_repeat`` steps. The policy observes the inputs it applies,
    ``u_{t-1} / u_max``, ``v_{t-1} / v_max`` (inserted before the time feature). Its Gaussian
    exploration on the increments is i.i.d., so PPO's likelihood ratios are exact, but the
    exploration of the INPUTS is a clipped random walk: correlated in time (each innovation
    persists until undone), and its advantage carries the persistent effect.
    The inputs are the controller's own broadcast ones: the closed loop
    (:class:`~momentctl.rl.controller.PPOController`) keeps them as its state.
"""

from __future__ import annotations

import numbers

import numpy as np
from gymnasium import spaces

__all__ = ["InputIntegrator", "check_increments", "insert_input_features", "augmented_space", "check_log_std"]

#: Observation features added by incremental inputs.
N_FEATURES = 2


def check_increments(r) -> float | tuple[float, float] | None:
    """``None`` (off), the increment scale ``r`` in ``(0, 2]`` of both inputs, or a pair ``(r_u, r_v)``
    where ``0`` keeps that input absolute (e.g. ``(0.25, 0)``: incremental turn rate, absolute speed)."""
    if r is None:
        return None
    msg = (f"increments must be None, a number in (0, 2] (input change per decision, in units of the bounds) or "
           f"a pair of numbers in [0, 2] not both 0, got {r!r}")
    if isinstance(r, (list, tuple)):
        if len(r) != 2 or any(isinstance(x, bool) or not isinstance(x, numbers.Real) or not 0 <= x <= 2 for x in r) \
                or not any(r):
            raise ValueError(msg)
        return (float(r[0]), float(r[1]))
    if isinstance(r, bool) or not isinstance(r, numbers.Real) or not 0 < r <= 2:
        raise ValueError(msg)
    return float(r)


class InputIntegrator:
    """The normalized inputs ``(n, 2)`` of ``n`` episodes under incremental actions."""

    def __init__(self, rate, n: int = 1):
        self.rate = np.broadcast_to(np.asarray(rate, dtype=float), (2,)).copy()
        self.uv = np.zeros((n, 2))

    def reset(self) -> None:
        self.uv = np.zeros_like(self.uv)

    def apply(self, increments: np.ndarray) -> np.ndarray:
        """Normalized increments ``(n, 2)`` -> the new normalized inputs ``(n, 2)`` (a copy)."""
        d = np.clip(np.asarray(increments, dtype=float).reshape(self.uv.shape), -1.0, 1.0)
        # A rate of 0 keeps that input absolute.
        self.uv = np.where(self.rate > 0, np.clip(self.uv + self.rate * d, -1.0, 1.0), d)
        return self.uv.copy()

    def features(self, sign: np.ndarray | None = None) -> np.ndarray:
        """Observation features ``(n, 2)``: the inputs, the turn rate times ``sign`` (canonical frame, if any)."""
        f = self.uv.copy()
        if sign is not None:
            f[:, 0] *= sign
        return f

    def get_state(self) -> list:
        return self.uv.tolist()

    def set_state(self, state) -> None:
        self.uv = np.array(state, dtype=float)


def insert_input_features(obs: np.ndarray, features: np.ndarray) -> np.ndarray:
    """``obs (..., D)`` with ``features (..., 2)`` inserted before the last (time) entry, float32."""
    obs = np.asarray(obs)
    f = np.broadcast_to(np.asarray(features, dtype=np.float32), obs.shape[:-1] + (N_FEATURES,))
    return np.concatenate([obs[..., :-1], f, obs[..., -1:]], axis=-1).astype(np.float32)


def augmented_space(space: spaces.Box) -> spaces.Box:
    """``space`` with the two input features (in [-1, 1]) inserted before the time entry."""
    low = np.concatenate([space.low[:-1], -np.ones(N_FEATURES, dtype=np.float32), space.low[-1:]])
    high = np.concatenate([space.high[:-1], np.ones(N_FEATURES, dtype=np.float32), space.high[-1:]])
    return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)


def check_log_std(x, name: str = "log_std_init") -> float | tuple[float, float] | None:
    """``None``, one log standard deviation for both action components, or a pair
    ``(turn, speed)`` (per-component exploration, e.g. ``(-1, -2)``: a wider Gaussian on the turn
    action only); every value a finite number in [-20, 2]."""
    if x is None:
        return None
    msg = (f"{name} must be None, a number in [-20, 2] or a pair of them (turn, speed), got {x!r}")

    def ok(v):
        return not isinstance(v, bool) and isinstance(v, numbers.Real) and np.isfinite(v) and -20 <= v <= 2

    if isinstance(x, (list, tuple, np.ndarray)):
        if len(x) != 2 or not all(ok(v) for v in x):
            raise ValueError(msg)
        return (float(x[0]), float(x[1]))
    if not ok(x):
        raise ValueError(msg)
    return float(x)
