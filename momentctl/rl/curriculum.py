"""Target-distance curriculum for cold PPO (issue 11: "a curriculum over ... target distance").

Early in training the episodes' target is the task's target pattern TRANSLATED toward the initial
pattern: its centroid at ``c0 + alpha (c_F - c0)`` (``c0``, ``c_F`` the initial pattern's and the
target's centroids), with ``alpha`` growing linearly from ``start`` to 1 over the first ``until``
fraction of the budget and the task's own target after that. The observation (distance to go) and
the reward are computed against the episode's target, so the policy learns the reshaping first
and the transport later; the returned controller and every periodic evaluation (``select_best``)
use the task's own target, and the closed loop is unchanged (nothing is saved with the policy).
The translated target's moments are exact (:func:`~momentctl.rl.symmetry.affine_moment_matrix`).
The schedule advances between rollouts (one episode per environment per rollout by default),
so an episode never sees its target move.
"""

from __future__ import annotations

import numbers

import numpy as np

from ..tasks import Task
from .symmetry import affine_moment_matrix

__all__ = ["translated_target_moments", "check_curriculum", "curriculum_alpha", "target_curriculum_callback"]


def translated_target_moments(task: Task, order: int, alpha: float) -> np.ndarray:
    """Moments ``(K,)`` of the task's target translated so its centroid is ``c0 + alpha (c_F - c0)``."""
    mF = task.target_moments(order)
    shift = (1.0 - alpha) * (task.initial_moments(1) - task.target_moments(1))
    T = affine_moment_matrix(np.eye(2), shift, order)
    return T[1:, 0] + T[1:, 1:] @ mF


def check_curriculum(spec) -> dict | None:
    """``None`` or ``{"start": a0 in [0, 1), "until": f in (0, 1]}`` (a number is ``start`` with ``until=0.5``)."""
    if spec is None or spec is False:
        return None
    if isinstance(spec, numbers.Real) and not isinstance(spec, bool):
        spec = {"start": float(spec)}
    if not isinstance(spec, dict) or set(spec) - {"start", "until"}:
        raise ValueError(f"target_curriculum must be None, a number (start) or a dict with 'start', 'until', got {spec!r}")
    start, until = spec.get("start", 0.0), spec.get("until", 0.5)
    ok = all(isinstance(x, numbers.Real) and not isinstance(x, bool) for x in (start, until))
    if not ok or not 0 <= start < 1 or not 0 < until <= 1:
        raise ValueError(f"target_curriculum needs 0 <= start < 1 and 0 < until <= 1, got start={start!r}, until={until!r}")
    return {"start": float(start), "until": float(until)}


def curriculum_alpha(spec: dict, progress: float) -> float:
    """``alpha`` at training progress ``progress`` in [0, 1]."""
    return float(min(1.0, spec["start"] + (1.0 - spec["start"]) * progress / spec["until"]))


def target_curriculum_callback(spec: dict, vec_env, total_decisions: int):
    """An SB3 callback that moves ``vec_env``'s target before every rollout (see the module docstring)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class TargetCurriculum(BaseCallback):
        def _on_rollout_start(self) -> None:
            alpha = curriculum_alpha(spec, self.num_timesteps / max(1, total_decisions))
            m = translated_target_moments(vec_env.task, vec_env.order, alpha)
            # The episodes that start now were reset under the previous target: re-observe them.
            self.model._last_obs = vec_env.set_target_moments(m)
            self.logger.record("curriculum/alpha", alpha)

        def _on_step(self) -> bool:
            return True

    return TargetCurriculum()
