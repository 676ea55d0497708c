"""Scores of a controller on large fresh swarms: the paired evaluation of the learner benchmarks.

(bench_rl.py and rl_cold.py score on these swarms, so their tables stay comparable; the product's
evaluation is :func:`momentctl.compare.compare`.)

A closed-loop controller (a :class:`momentctl.controllers.Policy` such as
:class:`~momentctl.rl.controller.PPOController`) is run with
:func:`momentctl.controllers.run_closed_loop`: it sees only ``n_tracked`` robots of the
swarm being evaluated, drawn afresh per episode, never the whole swarm. An open-loop
:class:`~momentctl.controls.ControlSignal` goes through the same loop (it ignores what it
sees). Each episode draws a fresh swarm of ``n_robots``; the scores are
:func:`momentctl.metrics.wasserstein2` (with its sampling floor) of the final positions
against the target pattern and :func:`momentctl.metrics.rkhs_error_ratio` of the whole
swarm's sample moments (final vs initial, against the target's exact moments).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from momentctl._validation import check_positive_int
from momentctl.controllers import run_closed_loop
from momentctl.metrics import rkhs_error_ratio, wasserstein2
from momentctl.moments import sample_moments
from momentctl.tasks import Task

__all__ = ["SwarmScore", "evaluate_on_swarm"]


@dataclass(frozen=True)
class SwarmScore:
    """Per-episode scores (arrays of shape (n_episodes,)) and their means.

    Attributes
    ----------
    w2, w2_floor : ndarray
        Wasserstein-2 of the final positions to the target and its sampling floor.
    rkhs_ratio : ndarray
        ``||m(T) - m_F||_H^2 / ||m(0) - m_F||_H^2`` of the whole swarm at the task's order.
    rkhs_floor : ndarray
        The same ratio for ``n_robots`` points drawn from the target itself: the sampling
        floor below which a finite swarm cannot be told from a perfect one.
    """

    w2: np.ndarray
    w2_floor: np.ndarray
    rkhs_ratio: np.ndarray
    rkhs_floor: np.ndarray

    @property
    def mean_w2(self) -> float:
        return float(np.mean(self.w2))

    @property
    def mean_rkhs_ratio(self) -> float:
        return float(np.mean(self.rkhs_ratio))

    def as_dict(self) -> dict:
        return {
            "w2": self.w2.tolist(),
            "w2_floor": self.w2_floor.tolist(),
            "rkhs_ratio": self.rkhs_ratio.tolist(),
            "rkhs_floor": self.rkhs_floor.tolist(),
            "mean_w2": self.mean_w2,
            "mean_rkhs_ratio": self.mean_rkhs_ratio,
        }


def evaluate_on_swarm(
    controller,
    task: Task,
    *,
    n_robots: int = 10_000,
    n_episodes: int = 3,
    seed: int = 0,
    n_tracked: int = 30,
    w2_n: int = 2000,
) -> SwarmScore:
    """Run ``controller`` on ``n_episodes`` fresh swarms of ``n_robots`` and score the final pattern.

    Parameters
    ----------
    controller : Policy or ControlSignal
    task : Task
    n_robots : int, default 10_000
    n_episodes : int, default 3
        Fresh swarm and fresh tracked set per episode.
    seed : int, default 0
        Episode ``e`` draws its swarm, its tracked set and loop noise, and its W2 samples from
        three separate streams ``default_rng([seed, e, 0 | 1 | 2])``: two controllers evaluated
        with the same seed face the SAME swarms and the same W2 target samples (paired
        comparison; the W2 floor is identical).
    n_tracked : int, default 30
        Robots the controller observes.
    w2_n : int, default 2000
        Subsample size of the exact W2 (see :func:`momentctl.metrics.wasserstein2`).

    Returns
    -------
    SwarmScore
    """
    n_robots = check_positive_int(n_robots, "n_robots")
    n_episodes = check_positive_int(n_episodes, "n_episodes")
    mF = task.target_moments()
    w2, floor, ratio, rfloor = [], [], [], []
    for e in range(n_episodes):
        robots = task.swarm.sample(n_robots, np.random.default_rng([seed, e, 0]))
        res = run_closed_loop(task, robots, controller, np.random.default_rng([seed, e, 1]), n_tracked=n_tracked)
        final = res.trajectory[-1, :, :2]
        w = wasserstein2(final, task.target, np.random.default_rng([seed, e, 2]), n=w2_n)
        w2.append(w.value)
        floor.append(w.floor)
        m0 = sample_moments(robots.positions, task.order)
        ratio.append(rkhs_error_ratio(sample_moments(final, task.order), m0, mF, task.order))
        ideal = task.target.sample(n_robots, np.random.default_rng([seed, e, 3]))
        rfloor.append(rkhs_error_ratio(sample_moments(ideal, task.order), m0, mF, task.order))
    return SwarmScore(np.array(w2), np.array(floor), np.array(ratio), np.array(rfloor))
