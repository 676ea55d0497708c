"""The moment-latent observation and action maps shared by the learners (numpy only).

One home for what PPO (:mod:`momentctl.rl`) and analytic policy gradients
(:mod:`momentctl.apg`) both compute from the same swarm, so that a policy trained by either acts
on the same numbers:

* :class:`ObservationScaling` -- sample moments and time to the O(1) observation;
* :func:`scale_actions` -- normalized actions in ``[-1, 1]^2`` to the broadcast ``(u, v)``, as
  absolute inputs, as an additive residual on an open-loop plan (``residual="add"``) or as a
  speed gain and a blend of two plans (``residual="plans"``, :func:`plan_gates`);
* the law gate of the robust policy: :func:`gates_from_moments` and its inverse
  :func:`labels_from_moments` (what plan and speed gain the identified beta law calls for);
* :func:`decision_step` -- when the held evidence about the law is decided (the evidence filter,
  :class:`~momentctl.identification.EvidenceFilter`).

Observation (float32, shape ``(K [+ law] [+ heading] + 1,)``, ``K = order (order + 3) / 2``)
    ``obs[k] = clip((m_hat_k - m_F_k) / s_k, -obs_clip, obs_clip)`` for the moments in
    :func:`momentctl.moments.multi_indices` order, then the identified-law features and the
    nominal-heading features where the policy observes them, then ``t / T`` in [0, 1]. The
    scales are ``s_k = max(|m0_k - m_F_k|, 0.1 L^|k|)`` with ``m0`` the initial pattern's exact
    moments, ``m_F`` the target's, and ``L = max(1, largest |coordinate| of the two patterns'
    bounding boxes)``: each moment's distance to go is O(1) at the start and 0 at the target, and
    the floor keeps moments that do not need to change on the same footing as a displacement of
    a tenth of the workspace size.

Law gate (``residual="plans"``)
    ``u = g ((1 - w) u_base + w u_wide)`` (likewise ``v``): ``w`` switches to the wide-law plan
    where the identified spread is clearly wider than the design law's, ``g = mu0 / mean_hat``
    corrects a shifted mean (exact under the independent reading: robots whose betas are all
    scaled by ``c`` follow the nominal paths under inputs scaled by ``1 / c``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ._validation import check_order, check_positive, check_positive_int
from .moments import multi_indices, sample_moments

__all__ = [
    "ObservationScaling",
    "RESIDUALS",
    "RESIDUAL_GAIN",
    "PLAN_DEAD_ZONE",
    "plan_gates",
    "warped_time",
    "scale_actions",
    "design_moments",
    "MEAN_Z",
    "MEAN_Z_WIDTH",
    "SPREAD_GATE",
    "SPREAD_GATE_WIDTH",
    "gates_from_moments",
    "labels_from_moments",
    "WIDE_PREFIX",
    "DECISION_STEP",
    "decision_step",
]


@dataclass(frozen=True)
class ObservationScaling:
    """Map from sample moments and time to the O(1) observation (see the module docstring).

    Attributes
    ----------
    order : int
        Moment order of the observation.
    center : ndarray, shape (K,)
        Subtracted from the moments (the target's exact moments).
    scale : ndarray, shape (K,)
        Positive per-moment divisors.
    obs_clip : float
        Moment features are clipped to ``[-obs_clip, obs_clip]``.
    n_steps : int
        Steps per episode; the time feature is ``step / n_steps``.
    law : int, default 0
        Number of identified-law features appended before the time (the
        :class:`~momentctl.identification.OnlineBetaFilter`'s ``law_features()``, 3), clipped to
        ``[-obs_clip, obs_clip]``.
    moments : bool, default True
        Observe the scaled moments (``False``: a law-conditioned observation, only the law
        features and the time).
    heading : int, default 0
        Number of nominal-heading features (3) placed after the law features; clipped to
        ``[-obs_clip, obs_clip]``.
    """

    order: int
    center: np.ndarray
    scale: np.ndarray
    obs_clip: float
    n_steps: int
    law: int = 0
    moments: bool = True
    heading: int = 0

    @classmethod
    def for_task(cls, task, order: int | None = None, obs_clip: float = 10.0) -> ObservationScaling:
        """The default scaling of ``task`` (a :class:`momentctl.tasks.Task`) at ``order`` (default the task's)."""
        order = task.order if order is None else check_order(order)
        m0 = task.initial_moments(order)
        mF = task.target_moments(order)
        lo0, hi0 = task.swarm.initial.bounds()
        loF, hiF = task.target.bounds()
        L = max(1.0, float(np.max(np.abs(np.concatenate([lo0, hi0, loF, hiF])))))
        deg = multi_indices(order).sum(axis=1)
        scale = np.maximum(np.abs(m0 - mF), 0.1 * L**deg)
        return cls(order, np.asarray(mF, dtype=float), scale, check_positive(obs_clip, "obs_clip"), task.n_steps)

    @property
    def n_moments(self) -> int:
        return self.center.size

    @property
    def law_slice(self) -> slice:
        """Where the identified-law features sit in the observation (empty without them)."""
        start = self.center.size * int(self.moments)
        return slice(start, start + self.law)

    @property
    def obs_dim(self) -> int:
        return self.center.size * int(self.moments) + self.law + self.heading + 1

    def with_law(self, n_features: int, moments: bool = True) -> ObservationScaling:
        """A copy that also observes ``n_features`` identified-law features (and the moments unless ``moments=False``)."""
        return replace(self, law=check_positive_int(n_features, "n_features"), moments=bool(moments))

    def with_heading(self, n_features: int) -> ObservationScaling:
        """A copy that also observes ``n_features`` nominal-heading features."""
        return replace(self, heading=check_positive_int(n_features, "n_features"))

    def observe_moments(
        self, m: np.ndarray, step, law: np.ndarray | None = None, heading: np.ndarray | None = None
    ) -> np.ndarray:
        """Observation from moments ``(..., K)`` and step index (int or array ``(...)``), float32 ``(..., obs_dim)``.

        ``law`` (shape ``(..., self.law)``) and ``heading`` (``(..., self.heading)``) are needed iff
        the observation holds them.
        """
        feats = np.clip((m - self.center) / self.scale, -self.obs_clip, self.obs_clip)
        t = np.broadcast_to(np.asarray(step, dtype=float) / self.n_steps, feats.shape[:-1])
        parts = [feats] if self.moments else []
        for name, what, n, x in (
            ("law", "identified-law", self.law, law),
            ("heading", "nominal-heading", self.heading, heading),
        ):
            if n:
                if x is None:
                    raise ValueError(f"this observation holds {n} {what} features: pass {name}=")
                x = np.broadcast_to(np.asarray(x, dtype=float), feats.shape[:-1] + (n,))
                parts.append(np.clip(x, -self.obs_clip, self.obs_clip))
            elif x is not None:
                raise ValueError(f"{name} features passed to an observation without them ({name}=0)")
        return np.concatenate(parts + [t[..., None]], axis=-1).astype(np.float32)

    def observe(
        self, positions: np.ndarray, step, law: np.ndarray | None = None, heading: np.ndarray | None = None
    ) -> np.ndarray:
        """Observation from tracked positions ``(..., n, 2)``, float32 ``(..., obs_dim)``."""
        if not self.moments:
            # A law-only observation holds no moment feature: skip the sample moments (a third of the
            # robust training's observation time; the observation is the same).
            positions = np.asarray(positions)
            m = np.zeros(positions.shape[:-2] + (self.center.size,))
        else:
            m = sample_moments(positions, self.order)
        return self.observe_moments(m, step, law, heading)

    def to_dict(self) -> dict:
        d = {
            "order": self.order,
            "center": self.center.tolist(),
            "scale": self.scale.tolist(),
            "obs_clip": self.obs_clip,
            "n_steps": self.n_steps,
        }
        if self.law or not self.moments:
            d["law"], d["moments"] = self.law, self.moments
        if self.heading:
            d["heading"] = self.heading
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ObservationScaling:
        for gone in ("reference", "time_features"):
            if d.get(gone):
                raise ValueError(f"observation option {gone!r} is no longer supported (see docs/experiments.md)")
        return cls(
            int(d["order"]),
            np.array(d["center"], dtype=float),
            np.array(d["scale"], dtype=float),
            float(d["obs_clip"]),
            int(d["n_steps"]),
            law=int(d.get("law", 0)),
            moments=bool(d.get("moments", True)),
            heading=int(d.get("heading", 0)),
        )


#: How an action modifies a base plan: ``"add"`` (``u = u_base + a u_max``) and ``"plans"`` (a
#: speed gain and a blend weight between the base plan and a second plan, :func:`plan_gates`).
RESIDUALS = ("add", "plans")
RESIDUAL_GAIN = 0.5
#: ``"plans"``: ``u = g ((1 - w) u_base + w u_alt)`` with ``g = 1 + RESIDUAL_GAIN dz(a_0)``,
#: ``w = clip((a_1 - PLAN_DEAD_ZONE) / (1 - 2 PLAN_DEAD_ZONE), 0, 1)`` and ``dz`` the dead zone
#: ``sign(a) max(|a| - PLAN_DEAD_ZONE, 0) / (1 - PLAN_DEAD_ZONE)``: actions within the dead zone
#: replay the base plan EXACTLY, so an imprecise network still reproduces the design OCP
#: (measured: a 1 % error of an additive residual costs 1.3-1.8x the OCP's W2 at the design law).
PLAN_DEAD_ZONE = 0.05


def plan_gates(actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(g, w)`` of the ``"plans"`` residual for normalized actions ``(..., 2)``, each of shape ``(...)``."""
    a = np.clip(np.asarray(actions, dtype=float), -1.0, 1.0)
    d = PLAN_DEAD_ZONE
    a0 = np.sign(a[..., 0]) * np.maximum(np.abs(a[..., 0]) - d, 0.0) / (1.0 - d)
    return 1.0 + RESIDUAL_GAIN * a0, np.clip((a[..., 1] - d) / (1.0 - 2.0 * d), 0.0, 1.0)


def warped_time(g, step: int, decided: int, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Plan time ``tau`` and rate ``r`` of a speed gain ``g`` first applied at step ``decided`` (held evidence).

    Why: under the independent reading robots with factors ``c beta`` under inputs ``u / c`` follow
    the nominal paths, so after ``decided`` steps of the design plan a swarm with ``c = 1 / g`` is
    where the nominal swarm is after ``c decided`` steps. The plan is then played from there,
    ``tau = c decided + r (step - decided)``, with ``r = (N - c decided) / (N - decided)`` so that
    it ends with the horizon, and inputs ``r g u(tau)`` (the plain gain ``g u(step)`` when ``g = 1``
    or before ``decided``).
    """
    g = np.asarray(g, dtype=float)
    if step < decided:
        return np.full(g.shape, float(step)), np.ones(g.shape)
    c = 1.0 / np.maximum(g, 1e-6)
    r = np.clip((n_steps - c * decided) / max(n_steps - decided, 1), 0.0, None)
    return np.clip(c * decided + r * (step - decided), 0.0, n_steps - 1), r


def _at(signal, tau: np.ndarray):
    """Piecewise-linear read of a plan's ``(u, v)`` at fractional steps ``tau``."""
    k = np.arange(signal.u.shape[0])
    return np.interp(tau, k, signal.u), np.interp(tau, k, signal.v)


def scale_actions(
    actions: np.ndarray,
    u_max: float,
    v_max: float,
    base=None,
    step: int = 0,
    residual: str = "add",
    alt=None,
    warp_from: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Normalized actions ``(..., 2)`` -> clipped physical ``u``, ``v`` (rad/s, length/s) of shape (...).

    Without ``base``: ``u = clip(a_0, -1, 1) u_max``, ``v = clip(a_1, -1, 1) v_max``. With a ``base``
    ControlSignal the action is a residual: ``u = clip(u_base[step] + a_0 u_max)`` (``residual="add"``)
    or the law gate of ``"plans"`` over ``base`` and ``alt`` (:func:`plan_gates`), clipped to the
    bounds. ``warp_from`` (``"plans"``; the decision step of held evidence features): a speed gain
    plays both plans on the warped time of :func:`warped_time` (the steps taken at the design speed
    before the decision are made up for).
    """
    a = np.clip(np.asarray(actions, dtype=float), -1.0, 1.0)
    u, v = a[..., 0] * u_max, a[..., 1] * v_max
    if base is None:
        return u, v
    if residual == "plans":
        g, w = plan_gates(a)
        if warp_from is not None and np.any(g != 1):
            tau, r = warped_time(g, step, int(warp_from), base.u.shape[0])
            (bu, bv), (au, av) = _at(base, tau), _at(alt, tau)
            u = np.where(g != 1, r * g * ((1.0 - w) * bu + w * au), (1.0 - w) * base.u[step] + w * alt.u[step])
            v = np.where(g != 1, r * g * ((1.0 - w) * bv + w * av), (1.0 - w) * base.v[step] + w * alt.v[step])
        else:
            u = g * ((1.0 - w) * base.u[step] + w * alt.u[step])
            v = g * ((1.0 - w) * base.v[step] + w * alt.v[step])
    else:
        u, v = base.u[step] + u, base.v[step] + v
    return np.clip(u, -u_max, u_max), np.clip(v, -v_max, v_max)


def design_moments(prior) -> tuple[float, float]:
    """Mean and std of the design law ``prior`` (a :class:`~momentctl.distributions.ScalarLaw`; 64-node quadrature)."""
    x, w = prior.quadrature(64)
    mu0 = float(np.dot(w, x))
    return mu0, float(np.sqrt(np.dot(w, (x - mu0) ** 2)))


#: Gates of the untested law features (chosen by the feature statistics measured on the robust
#: training: the mean feature's 30-robot sampling spread is ~1 / sqrt(n) in s0 units, the spread
#: feature's ~0.07 under the design law and +0.45..0.55 under beta-wide).
MEAN_Z = 3.0
MEAN_Z_WIDTH = 0.5
SPREAD_GATE = 0.25
SPREAD_GATE_WIDTH = 0.1


def _gate(x, center, half_width):
    """Smoothstep from 0 (``x <= center - half_width``) to 1 (``x >= center + half_width``): exact 0 and 1 outside."""
    s = np.clip((x - center + half_width) / (2 * half_width), 0.0, 1.0)
    return s * s * (3 - 2 * s)


def gates_from_moments(
    law_features: np.ndarray, mu0: float, s0: float, n_tracked: int, *, tested: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """``(g, w)``: the speed gain and the weight of the wide plan for law features ``(..., 3)``, shapes ``(...)``.

    ``w`` is a smoothstep of the spread feature over ``SPREAD_GATE -+ SPREAD_GATE_WIDTH``; ``g = 1 + m
    (mu0 / mean_hat - 1)`` with ``m`` the smoothstep of ``|z|`` over ``MEAN_Z -+ MEAN_Z_WIDTH``,
    ``z = mean_feature sqrt(n) / (1 + spread_feature)``: the mean-speed correction only where the
    identified mean departs from the design mean ``mu0`` by more than ``MEAN_Z`` standard errors of
    ``n_tracked`` robots. ``tested=True``: the features are already evidence-tested
    (:func:`momentctl.identification.evidence_features`; a nonzero mean feature applies in full).
    """
    f = np.asarray(law_features, dtype=float)
    f0, f1 = f[..., 0], f[..., 1]
    w = _gate(f1, SPREAD_GATE, SPREAD_GATE_WIDTH)
    z = f0 * np.sqrt(n_tracked) / np.maximum(1.0 + f1, 0.1)
    m = (f0 != 0).astype(float) if tested else _gate(np.abs(z), MEAN_Z, MEAN_Z_WIDTH)
    mean_hat = np.maximum(mu0 + s0 * f0, 1e-3)
    return 1.0 + m * (mu0 / mean_hat - 1.0), w


def _bilinear(table: dict, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of ``table["log_ratio"]`` at ``(x, y)`` (clamped to the grid)."""
    gx, gy, z = np.asarray(table["f0"], float), np.asarray(table["f1"], float), np.asarray(table["log_ratio"], float)
    # Fractional grid indices (np.interp clamps to the ends); the gate runs on every policy forward.
    fx = np.interp(x, gx, np.arange(gx.size, dtype=float))
    fy = np.interp(y, gy, np.arange(gy.size, dtype=float))
    i = np.minimum(fx.astype(np.intp), gx.size - 2)
    j = np.minimum(fy.astype(np.intp), gy.size - 2)
    tx, ty = fx - i, fy - j
    return (
        (1 - tx) * (1 - ty) * z[i, j]
        + tx * (1 - ty) * z[i + 1, j]
        + (1 - tx) * ty * z[i, j + 1]
        + tx * ty * z[i + 1, j + 1]
    )


def labels_from_moments(
    law_features: np.ndarray,
    mu0: float,
    s0: float,
    n_tracked: int,
    *,
    tested: bool = False,
    mean_check: dict | None = None,
) -> np.ndarray:
    """Actions ``(..., 2)`` (float32) of ``residual="plans"`` that realize :func:`gates_from_moments`.

    The inverse of :func:`plan_gates`: exactly 0 -- the design plan -- where both gates are closed.
    ``mean_check`` (:func:`momentctl.rl.robust.mean_gain_check`'s table, the functional reading):
    the speed gain only where the model says it helps.
    """
    d = PLAN_DEAD_ZONE
    g, w = gates_from_moments(law_features, mu0, s0, n_tracked, tested=tested)
    if mean_check is not None and np.any(g != 1.0):
        f = np.asarray(law_features, dtype=float)
        g = np.where(_bilinear(mean_check, f[..., 0], f[..., 1]) < 0.0, g, 1.0)
    a0 = np.clip((g - 1.0) / RESIDUAL_GAIN, -1.0, 1.0)
    a0 = np.where(a0 != 0, np.sign(a0) * (d + np.abs(a0) * (1.0 - d)), 0.0)
    a1 = np.where(w > 0, d + w * (1.0 - 2.0 * d), 0.0)
    return np.stack([a0, a1], axis=-1).astype(np.float32)


#: Steps of the design plan before the wide plan may take over (with raw law features; held evidence
#: waits for :func:`decision_step`): the filter pins the tracked
#: robots' betas after 2 updates from noiseless positions (measured), and the wide plan is
#: RE-PLANNED from the state the design plan reaches by then -- the open-loop plans are so
#: sensitive to their first steps that switching to the wide law's own plan after 2 design
#: steps loses a third of its gain, after 5 all of it (cluster-to-two-clusters).
WIDE_PREFIX = 3
#: Filter updates after which the evidence features are decided and then held for the rest of the
#: episode (:class:`~momentctl.identification.EvidenceFilter`). Why hold: a decision that is revised every step switches plans
#: mid-course whenever the estimates move -- after a dropout (stopped robots read as slow ones: mean
#: feature -0.74, spread +0.77 at the end of line-to-cluster) or while actuation noise averages out (the
#: spread feature is +0.10 +- 0.11 after 3 updates under act-noise, +0.03 +- 0.10 after 10; design law
#: -0.01 +- 0.09) -- and the robust policy's wide plan is re-planned from the state reached at this step.
DECISION_STEP = 10
#: The fewest updates before a decision: the filter pins the tracked robots' betas after 2 updates
#: from noiseless positions (measured); short test tasks use this floor.
_MIN_DECISION_STEP = WIDE_PREFIX


def decision_step(task) -> int:
    """Updates before the evidence features are decided on ``task``: :data:`DECISION_STEP`, at most a tenth
    of the horizon but at least 3 (short test tasks)."""
    return int(min(DECISION_STEP, max(_MIN_DECISION_STEP, task.n_steps // 10)))
