"""Law-conditioned warm start of the robust residual policy (issue 11).

The unicycle model has an exact symmetry: robots whose factors beta are all scaled by ``c``
follow the nominal paths under inputs scaled by ``1 / c``. So a swarm whose law has another
MEAN than the design law is corrected, to first order, by scaling the design OCP's inputs by
``mu0 / mean`` (measured, benchmarks/results/rl.md: the oracle scaling by the true mean removes
32 % / 48 % of the OCP's W2 under beta-skewed on line-to-cluster / cluster-to-two-clusters).

``warm_correction="speed"`` (:func:`momentctl.rl.train.train_ppo`) starts the gain residual
(``residual="gain"``, ``u = u_OCP (1 + RESIDUAL_GAIN a)``) from that correction with the
identified mean of the online beta filter (:mod:`momentctl.rl.law`) in place of the true one:
the actor is regressed on :func:`speed_labels` of the observations of randomized OCP rollouts;
PPO then fine-tunes it (a spread correction, shrinkage of a 30-robot estimate, ...).
``warm_correction="gated"`` (the default robust start) chooses between the design plan, that speed gain
and a wide-law plan (:func:`plan_labels`); its gate is computed inside the policy
(:mod:`momentctl.rl.gated_policy`, from :func:`labels_from_moments`) rather than regressed onto.

Why not a library of per-law OCPs: measured on line-to-cluster (this module's history in
rl.md), the OCPs of neighbouring laws of the randomization family are DIFFERENT plans (RMS
difference of v 0.6-0.7 v_max from the design plan, also with continuation in the law), so no
smooth function of the identified law interpolates them.
"""

from __future__ import annotations

import numpy as np

from .env import RESIDUAL_GAIN

__all__ = ["design_moments", "speed_labels", "wide_plan", "gated_labels", "gates", "gates_from_moments", "plan_labels",
           "labels_from_moments", "evidence_features",
           "DECISION_STEP", "EVIDENCE_Z", "decision_step", "shifted_laws", "shifted_plans", "mean_gain_check"]


def design_moments(prior) -> tuple[float, float]:
    """Mean and std of the design law (the filter's ``mu0``, ``s0``: 64-node quadrature)."""
    x, w = prior.quadrature(64)
    mu0 = float(np.dot(w, x))
    return mu0, float(np.sqrt(np.dot(w, (x - mu0) ** 2)))


def speed_labels(law_features: np.ndarray, prior) -> np.ndarray:
    """Gain-residual actions ``(..., 2)`` that scale both inputs by ``mu0 / mean_hat``.

    ``law_features[..., 0]`` is ``(mean_hat - mu0) / s0`` (:meth:`OnlineBetaFilter.law_features`);
    the action ``a`` with ``1 + RESIDUAL_GAIN a = mu0 / mean_hat`` is clipped to [-1, 1].
    """
    mu0, s0 = design_moments(prior)
    mean_hat = np.maximum(mu0 + s0 * np.asarray(law_features, dtype=float)[..., 0], 1e-3)
    a = np.clip((mu0 / mean_hat - 1.0) / RESIDUAL_GAIN, -1.0, 1.0)
    return np.stack([a, a], axis=-1).astype(np.float32)


#: Gates of :func:`gated_labels` (chosen by the feature statistics measured in rl.md: the mean
#: feature's 30-robot sampling spread is ~1 / sqrt(n) in s0 units, the spread feature's ~0.07
#: under the design law and +0.45..0.55 under beta-wide).
MEAN_Z = 3.0
MEAN_Z_WIDTH = 0.5
SPREAD_GATE = 0.25
SPREAD_GATE_WIDTH = 0.1


def _gate(x, center, half_width):
    """Smoothstep from 0 (``x <= center - half_width``) to 1 (``x >= center + half_width``): exact 0 and 1 outside."""
    s = np.clip((x - center + half_width) / (2 * half_width), 0.0, 1.0)
    return s * s * (3 - 2 * s)


#: Steps of the design plan before the wide plan may take over: the filter pins the tracked
#: robots' betas after 2 updates from noiseless positions (measured), and the wide plan is
#: RE-PLANNED from the state the design plan reaches by then -- the open-loop plans are so
#: sensitive to their first steps that switching to the wide law's own plan after 2 design
#: steps loses a third of its gain, after 5 all of it (cluster-to-two-clusters, rl.md).
WIDE_PREFIX = 3


def wide_plan(task, signal, randomize, *, seed: int = 0, prefix: int = WIDE_PREFIX, **solve_kwargs):
    """The plan for the family's widest law at the design mean (``ScaledBeta(mu0, max half-width)``).

    The design ``signal`` for the first ``prefix`` steps, then the OCP of that law over the
    remaining horizon from the state reached (:func:`momentctl.mpc.replan`), warm-started from
    ``signal``'s tail (before session 7 from the law's full-horizon OCP, itself warm-started from
    ``signal``: the same plan to 4e-9 on every paper task from its seed-0 design plan, at twice the cost). Returns ``(law, ControlSignal)``.
    """
    from ..mpc import plan_for_law
    from .randomization import ScaledBeta

    mu0, _ = design_moments(task.swarm.beta)
    law = ScaledBeta(mu0, randomize.half_width[1], randomize.shape)
    return law, plan_for_law(task, law, signal, prefix, initial_guess=signal, seed=seed, full_solve=False, **solve_kwargs)


def shifted_laws(prior, randomize):
    """The slower and the faster law of :func:`shifted_plans`: ``ScaledBeta`` centred halfway between the
    design mean and the family's lowest / highest center, with the family's middle half-width."""
    from .randomization import ScaledBeta

    mu0, _ = design_moments(prior)
    lo, hi = randomize.center
    h = 0.5 * (randomize.half_width[0] + randomize.half_width[1])
    return ScaledBeta(0.5 * (mu0 + min(lo, mu0)), h, randomize.shape), ScaledBeta(0.5 * (mu0 + max(hi, mu0)), h, randomize.shape)


def shifted_plans(task, signal, randomize, *, seed: int = 0, prefix: int = WIDE_PREFIX, **solve_kwargs):
    """Plans ``(slower, faster)`` for the mean-shifted laws of :func:`shifted_laws`, re-planned after ``prefix`` design steps.

    The correction of a shifted mean under the FUNCTIONAL reading, where the mean gate's speed
    gain ``mu0 / mean_hat`` (exact under the independent reading: scaling every beta by ``c`` is
    scaling the inputs by ``1 / c``) is wrong: there a robot's initial position is a function of
    its beta through the law's quantile, so another law is another map from position to beta,
    not faster robots (measured, rl.md "Robust gates, session 3").
    """
    from ..mpc import plan_for_law

    return tuple(plan_for_law(task, law, signal, prefix, initial_guess=signal, seed=seed, **solve_kwargs)
                 for law in shifted_laws(task.swarm.beta, randomize))


def gated_labels(law_features: np.ndarray, steps: np.ndarray, base, wide, prior, n_tracked: int,
                 u_max: float, v_max: float, span: float = 2.0) -> np.ndarray:
    """Additive-residual actions ``(..., 2)`` of the law-gated plan (``span`` 2: ``residual="full"``, 1: ``"add"``) (see :func:`momentctl.rl.train.train_ppo`).

    ``u = g (1 - w) u_base + g w u_wide`` with ``w`` a smoothstep of the spread feature from 0
    (below ``SPREAD_GATE - SPREAD_GATE_WIDTH``) to 1 (above ``SPREAD_GATE + SPREAD_GATE_WIDTH``) (switch to the wide law's plan when the tracked robots are clearly more
    spread out than the design law) and ``g = 1 + m (mu0 / mean_hat - 1)``,
    ``m`` the smoothstep of ``|z|`` over ``MEAN_Z -+ MEAN_Z_WIDTH``, ``z = mean_feature sqrt(n) / (1 + spread_feature)``:
    the mean-speed correction only where the identified mean departs from the design mean by more
    than ``MEAN_Z`` standard errors of ``n_tracked`` robots (a 30-robot estimate is ~2 % off, and
    correcting by it costs accuracy at the design law).
    """
    steps = np.asarray(steps, dtype=int)
    g, w = gates(law_features, prior, n_tracked)
    u = g * ((1 - w) * base.u[steps] + w * wide.u[steps])
    v = g * ((1 - w) * base.v[steps] + w * wide.v[steps])
    a = np.stack([(np.clip(u, -u_max, u_max) - base.u[steps]) / (span * u_max),
                  (np.clip(v, -v_max, v_max) - base.v[steps]) / (span * v_max)], -1)
    return np.clip(a, -1.0, 1.0).astype(np.float32)


#: Filter updates after which the evidence features (:func:`evidence_features`) are decided and
#: then held for the rest of the episode (see :class:`momentctl.rl.law.LawTracker`, ``evidence=True``).
#: Why hold: a decision that is revised every step switches plans mid-course whenever the
#: estimates move -- after a dropout (stopped robots read as slow ones: mean feature -0.74, spread
#: +0.77 at the end of line-to-cluster) or while actuation noise averages out (the spread feature
#: is +0.10 +- 0.11 after 3 updates under act-noise, +0.03 +- 0.10 after 10; design law
#: -0.01 +- 0.09) -- and the wide plan is re-planned from the state reached at this step.
DECISION_STEP = 10


def decision_step(task) -> int:
    """Updates before the evidence features are decided on ``task``: ``DECISION_STEP``, at most a tenth of
    the horizon but at least ``WIDE_PREFIX`` (short test tasks)."""
    return int(min(DECISION_STEP, max(WIDE_PREFIX, task.n_steps // 10)))
#: z-score (standard errors of the tracked sample) from which a feature counts as evidence (a
#: hard threshold: a partial weight would apply a partial correction; 0.3 % false openings per
#: feature for a normal statistic).
EVIDENCE_Z = 3.0


def evidence_features(law_features: np.ndarray, prior, n_tracked) -> np.ndarray:
    """Law features ``(..., 3)`` with the mean and spread features kept only where the tracked sample is evidence.

    ``[m0 f0, m1 f1, c]``: ``m0 = 1`` where ``|z0|`` reaches the Student-t quantile (``n - 1`` degrees
    of freedom) of a ``EVIDENCE_Z``-sigma normal test, else 0, ``z0 = f0 sqrt(n) / (1 + f1)`` (the
    standard error of a mean of ``n`` robots is ``s / sqrt(n)``, ``s`` the sample's std),
    and ``m1 = 1`` where ``|z1| >= EVIDENCE_Z``, ``z1 = f1 / se1``, ``se1 = sqrt(kurt - 1) / (2 sqrt(n))`` the
    standard error of the sample std of ``n`` robots under the design law (relative to ``s0``;
    ``kurt`` the design law's kurtosis), with ``n = n_tracked`` the robots ACTUALLY observed
    (5 robots: a 3-sigma spread departure is +0.6 s0 for a uniform design law, 30: +0.25 s0).
    Features at the design law come out as exactly 0 (the design plan) unless the sample rejects it.
    """
    f = np.array(law_features, dtype=float, copy=True)
    x, w = prior.quadrature(64)
    m = float(w @ x)
    kurt = float(w @ (x - m) ** 4) / float(w @ (x - m) ** 2) ** 2
    n = np.maximum(np.asarray(n_tracked, dtype=float), 2.0)
    from scipy.stats import norm, t as student_t

    # The mean's ratio uses the sample's own spread (a narrower batch, like beta-skewed, is tested
    # on its own std): a t statistic, so its threshold is Student's t quantile of n - 1 degrees of
    # freedom at the level of a EVIDENCE_Z normal test (30 robots: 3.2; 5 robots: 7.2 -- with a
    # normal threshold, 5 robots' small sample stds opened the gate in 6 % of design-law episodes).
    z0 = f[..., 0] * np.sqrt(n) / np.maximum(1.0 + f[..., 1], 0.1)
    t0 = student_t.ppf(norm.cdf(EVIDENCE_Z), n - 1.0)
    z1 = f[..., 1] * 2.0 * np.sqrt(n) / np.sqrt(max(kurt - 1.0, 1e-3))
    f[..., 0] *= np.abs(z0) >= t0
    f[..., 1] *= np.abs(z1) >= EVIDENCE_Z
    return f


def gates(law_features: np.ndarray, prior, n_tracked: int, *, tested: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``(g, w)``: the speed gain and the weight of the wide plan of :func:`gated_labels` (shape ``(...)``).

    ``tested=True``: the features are already :func:`evidence_features` (a nonzero mean feature
    is evidence: the speed gain applies in full, ``m = 1``).
    """
    return gates_from_moments(law_features, *design_moments(prior), n_tracked, tested=tested)


def gates_from_moments(law_features: np.ndarray, mu0: float, s0: float, n_tracked: int, *,
                       tested: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """:func:`gates` given the design law's mean ``mu0`` and std ``s0`` (what a saved policy keeps of the law)."""
    f = np.asarray(law_features, dtype=float)
    f0, f1 = f[..., 0], f[..., 1]
    w = _gate(f1, SPREAD_GATE, SPREAD_GATE_WIDTH)
    z = f0 * np.sqrt(n_tracked) / np.maximum(1.0 + f1, 0.1)
    m = (f0 != 0).astype(float) if tested else _gate(np.abs(z), MEAN_Z, MEAN_Z_WIDTH)
    mean_hat = np.maximum(mu0 + s0 * f0, 1e-3)
    return 1.0 + m * (mu0 / mean_hat - 1.0), w


def mean_gain_check(task, base, alt, randomize, *, n_mean: int = 13, n_spread: int = 9) -> dict:
    """Where the mean gate's speed gain helps, by the model: a table over identified laws (functional reading).

    Under the independent reading the gain ``mu0 / mean_hat`` is exact (scaling every beta by ``c`` is
    scaling the inputs by ``1 / c``); under the functional one it is not (a law is a map from position
    to beta), and whether it helps depends on the law: it cut the W2 of functional two clusters /
    line-to-rectangle under beta-skewed by 39 % / 40 % but made line-to-cluster 8 % WORSE (rl.md "Robust
    gates, session 3"). So for every cell of a grid of the features the gate sees -- the mean feature
    ``f0 = (mean - mu0) / s0`` over the family's centers, the spread feature ``f1 = (std - s0) / s0``
    over its widths -- the infinite swarm of the law ``ScaledBeta(mu0 + s0 f0, h, a)`` with that mean and
    std (the family's shape ``a``; quadrature of the task's OCP, :func:`momentctl.ocp.quadrature_nodes`)
    is driven by the gate's plan (design and wide plan blended by ``f1``, evidence held from the decision
    step) with and without the speed gain. The table holds ``log(final RKHS error with / without)``;
    :func:`labels_from_moments` applies the gain where its bilinear interpolation is < 0. Uses the
    task, the plans and the randomization family only (no test scenario).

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
    from dataclasses import replace

    from ..moments import rkhs_sq_error
    from ..ocp import quadrature_nodes
    from ..simulate import unicycle_step
    from .env import scale_actions
    from .randomization import ScaledBeta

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
    ens = [replace(task.swarm, beta=ScaledBeta(mu0 + s0 * x, s0 * (1.0 + y) * k, a)).quadrature(*nodes)
           for x, y in zip(F0.ravel(), F1.ravel())]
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
            u, v = scale_actions(held if step >= K else design, task.u_max, task.v_max, base, step, "plans", alt,
                                 warp_from=K)
            s = unicycle_step(s, beta, u[:, None], v[:, None], task.tau)
        err.append([rkhs_sq_error(e.moments(x[:, :2], task.order), target, task.order) for e, x in zip(ens, s)])
    ratio = np.log(np.maximum(np.asarray(err[0]), 1e-300) / np.maximum(np.asarray(err[1]), 1e-300)).reshape(F0.shape)
    return {"f0": f0.tolist(), "f1": f1.tolist(), "log_ratio": ratio.tolist()}


def _bilinear(table: dict, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of ``table["log_ratio"]`` at ``(x, y)`` (clamped to the grid)."""
    gx, gy, z = np.asarray(table["f0"], float), np.asarray(table["f1"], float), np.asarray(table["log_ratio"], float)
    # Fractional grid indices (np.interp clamps to the ends); the gate runs on every policy forward.
    fx = np.interp(x, gx, np.arange(gx.size, dtype=float))
    fy = np.interp(y, gy, np.arange(gy.size, dtype=float))
    i = np.minimum(fx.astype(np.intp), gx.size - 2)
    j = np.minimum(fy.astype(np.intp), gy.size - 2)
    tx, ty = fx - i, fy - j
    return ((1 - tx) * (1 - ty) * z[i, j] + tx * (1 - ty) * z[i + 1, j] + (1 - tx) * ty * z[i, j + 1]
            + tx * ty * z[i + 1, j + 1])


def plan_labels(law_features: np.ndarray, prior, n_tracked: int, *, tested: bool = False,
                shift_means: tuple[float, float] | None = None, mean_gate: bool = True,
                mean_check: dict | None = None) -> np.ndarray:
    """Actions ``(..., 2)`` of ``residual="plans"`` that realize :func:`gates` (the inverse of
    :func:`momentctl.rl.env.plan_gates`; exactly 0 -- the design plan -- where both gates are closed)."""
    return labels_from_moments(law_features, *design_moments(prior), n_tracked, tested=tested,
                               shift_means=shift_means, mean_gate=mean_gate, mean_check=mean_check)


def labels_from_moments(law_features: np.ndarray, mu0: float, s0: float, n_tracked: int, *, tested: bool = False,
                        shift_means: tuple[float, float] | None = None, mean_gate: bool = True,
                        mean_check: dict | None = None) -> np.ndarray:
    """:func:`plan_labels` given the design law's mean ``mu0`` and std ``s0`` (the gate a
    :class:`~momentctl.rl.gated_policy.GatedResidualPolicy` adds to its network's output).
    ``mean_check`` (:func:`mean_gain_check`): the speed gain only where the model says it helps."""
    from .env import PLAN_DEAD_ZONE as d

    g, w = gates_from_moments(law_features, mu0, s0, n_tracked, tested=tested)
    if not mean_gate:  # robust_functional_mean="design" under the functional reading: a shifted mean keeps the design plan
        g = np.ones_like(g)
    elif mean_check is not None and shift_means is None and np.any(g != 1.0):
        f = np.asarray(law_features, dtype=float)
        g = np.where(_bilinear(mean_check, f[..., 0], f[..., 1]) < 0.0, g, 1.0)
    elif shift_means is not None:
        # Shifted plans (functional reading): move toward the faster / slower law's plan in
        # proportion to the identified mean's shift, in full at that law's mean (env.scale_actions).
        shift = (g != 1) * s0 * np.asarray(law_features, dtype=float)[..., 0]
        lo, hi = shift_means
        s = np.where(shift > 0, -np.clip(shift / (hi - mu0), 0, 1), np.clip(-shift / (mu0 - lo), 0, 1))
        g = 1.0 + RESIDUAL_GAIN * s
    a0 = np.clip((g - 1.0) / RESIDUAL_GAIN, -1.0, 1.0)
    a0 = np.where(a0 != 0, np.sign(a0) * (d + np.abs(a0) * (1.0 - d)), 0.0)
    a1 = np.where(w > 0, d + w * (1.0 - 2.0 * d), 0.0)
    return np.stack([a0, a1], axis=-1).astype(np.float32)
