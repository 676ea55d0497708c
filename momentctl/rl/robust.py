"""The robust start's plans: the wide-law plan and the model check of the mean gate (randomized training).

The robust PPO policy (``train_ppo(..., warm_start=..., randomize=True)``) starts as the law gate
of :mod:`momentctl.latent` (:func:`~momentctl.latent.labels_from_moments`, computed inside the
policy by :mod:`momentctl.rl.gated_policy`): from the identified beta law it keeps the design
plan, scales it by ``mu0 / mean_hat`` where the identified mean is evidence of another law, and
switches to a second plan where the identified spread is clearly wider. This module computes
that second plan (:func:`wide_plan`) and, under the functional reading, where the speed gain
helps (:func:`mean_gain_check`).

Why not a library of per-law OCPs: measured on line-to-cluster, the OCPs of neighbouring laws
of the randomization family are DIFFERENT plans (RMS difference of v 0.6-0.7 v_max from the
design plan, also with continuation in the law), so no smooth function of the identified law
interpolates them.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..latent import WIDE_PREFIX, decision_step, design_moments, labels_from_moments, scale_actions
from ..moments import rkhs_sq_error
from ..mpc import plan_for_law
from ..ocp import quadrature_nodes
from ..simulate import unicycle_step
from .randomization import ScaledBeta

__all__ = ["wide_plan", "mean_gain_check", "plan_labels"]


def wide_plan(task, signal, randomize, *, seed: int = 0, prefix: int = WIDE_PREFIX, **solve_kwargs):
    """The plan for the family's widest law at the design mean (``ScaledBeta(mu0, max half-width)``).

    The design ``signal`` for the first ``prefix`` steps, then the OCP of that law over the
    remaining horizon from the state reached (:func:`momentctl.mpc.plan_for_law`), warm-started from
    ``signal``'s tail (the same plan to 4e-9 on every paper task as the law's full-horizon OCP
    warm-started from ``signal``, at half the cost). Returns ``(law, ControlSignal)``.
    """
    mu0, _ = design_moments(task.swarm.beta)
    law = ScaledBeta(mu0, randomize.half_width[1], randomize.shape)
    return law, plan_for_law(
        task, law, signal, prefix, initial_guess=signal, seed=seed, full_solve=False, **solve_kwargs
    )


def mean_gain_check(task, base, alt, randomize, *, n_mean: int = 13, n_spread: int = 9) -> dict:
    """Where the mean gate's speed gain helps, by the model: a table over identified laws (functional reading).

    Under the independent reading the gain ``mu0 / mean_hat`` is exact; under the functional one
    (a law is a map from position to beta) it is not, and it cut the W2 of functional two clusters /
    line-to-rectangle under beta-skewed by 39 % / 40 % but made line-to-cluster 8 % WORSE
    (docs/experiments.md). So on a grid of the features the gate sees -- ``f0 = (mean - mu0) / s0``
    over the family's centers, ``f1 = (std - s0) / s0`` over its widths -- the infinite swarm of the
    law ``ScaledBeta(mu0 + s0 f0, h, a)`` with that mean and std (quadrature of the task's OCP,
    :func:`momentctl.ocp.quadrature_nodes`) is driven by the gate's plan with and without the gain.
    :func:`momentctl.latent.labels_from_moments` applies the gain where the bilinear interpolation of
    ``log(final RKHS error with / without)`` is < 0. Uses the task, the plans and the family only.

    Parameters
    ----------
    task : Task
    base, alt : ControlSignal
        The design plan and the wide-law plan (:func:`wide_plan`).
    randomize : DomainRandomization
    n_mean, n_spread : int
        Grid sizes over ``f0`` and ``f1``.

    Returns
    -------
    dict
        ``{"f0": (n_mean,), "f1": (n_spread,), "log_ratio": (n_mean, n_spread)}`` as lists (JSON-safe).
    """
    for name, n in (("n_mean", n_mean), ("n_spread", n_spread)):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
            raise ValueError(f"{name} must be an integer >= 2 (grid points), got {n!r}")
    mu0, s0 = design_moments(task.swarm.beta)
    a = randomize.shape
    k = np.sqrt(2.0 * a + 1.0)  # std of ScaledBeta(c, h, a) is h / k
    f0 = np.linspace((randomize.center[0] - mu0) / s0, (randomize.center[1] - mu0) / s0, n_mean)
    f1 = np.linspace(randomize.half_width[0] / k / s0 - 1.0, randomize.half_width[1] / k / s0 - 1.0, n_spread)
    F0, F1 = np.meshgrid(f0, f1, indexing="ij")
    nodes = quadrature_nodes(task)
    ens = [
        replace(task.swarm, beta=ScaledBeta(mu0 + s0 * x, s0 * (1.0 + y) * k, a)).quadrature(*nodes)
        for x, y in zip(F0.ravel(), F1.ravel())
    ]
    states0 = np.stack([e.states0 for e in ens])  # (cells, q, 3): the cells are batched like environments
    beta = np.stack([e.beta for e in ens])
    K = decision_step(task)
    target = task.target_moments()
    err = []
    for gain in (True, False):
        feats = np.stack([F0.ravel() if gain else np.zeros(F0.size), F1.ravel(), np.ones(F0.size)], axis=-1)
        # tested=True: the features are the evidence the gate acts on (n_tracked is then not used)
        held = labels_from_moments(feats, mu0, s0, 1, tested=True)
        design = labels_from_moments(np.zeros_like(feats), mu0, s0, 1, tested=True)
        s = states0
        for step in range(task.n_steps):
            u, v = scale_actions(
                held if step >= K else design, task.u_max, task.v_max, base, step, "plans", alt, warp_from=K
            )
            s = unicycle_step(s, beta, u[:, None], v[:, None], task.tau)
        err.append([rkhs_sq_error(e.moments(x[:, :2], task.order), target, task.order) for e, x in zip(ens, s)])
    ratio = np.log(np.maximum(np.asarray(err[0]), 1e-300) / np.maximum(np.asarray(err[1]), 1e-300)).reshape(F0.shape)
    return {"f0": f0.tolist(), "f1": f1.tolist(), "log_ratio": ratio.tolist()}


def plan_labels(
    law_features: np.ndarray, prior, n_tracked: int, *, tested: bool = False, mean_check: dict | None = None
) -> np.ndarray:
    """Actions ``(..., 2)`` of ``residual="plans"`` that realize the law gate for the design law ``prior``
    (:func:`momentctl.latent.labels_from_moments` with its mean and std)."""
    return labels_from_moments(law_features, *design_moments(prior), n_tracked, tested=tested, mean_check=mean_check)
