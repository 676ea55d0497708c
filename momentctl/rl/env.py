"""The moment-latent environment of paper Sec. IV-B as a :class:`gymnasium.Env`.

One episode is one pass of the paper's *episodic latent space--workspace interaction*:

1. ``reset`` draws a FRESH set of ``n_tracked`` robots (states and factors beta) from the
   task's swarm with the environment's seeded generator (optionally the first ``n_tracked``
   of a larger, unobserved population of ``n_population`` robots: robots are i.i.d., so the
   first ones are a uniformly random subset);
2. each ``step`` applies one broadcast input ``(u, v)`` to every robot for ``task.tau`` with the
   exact unicycle step (:func:`momentctl.simulate.unicycle_step`);
3. the agent observes the tracked robots' sample moments (eq. (4)) up to ``order`` and the
   normalized time, and is rewarded with ``-||m_hat(t) - m_F||_H^2`` (eq. (7));
4. after ``task.n_steps`` (paper: 200) steps the episode is *truncated* (the horizon is a
   time limit, not a terminal state).

Action repeat (``action_repeat = k``, default 1 = the paper)
    The agent decides every ``k`` simulator steps and its action is held for those ``k``
    steps (the last decision holds for the remaining ``n_steps mod k`` steps when ``k`` does
    not divide ``n_steps``); an episode is ``ceil(n_steps / k)`` decisions. The reward of a
    decision is the SUM of the ``k`` per-step rewards below, so an episode's undiscounted
    return is the same function of the applied inputs as with ``k = 1``; the observation is
    taken after the ``k``-th step. Budgets in :func:`~momentctl.rl.train.train_ppo` count
    simulator steps, not decisions.

Observation (float32, shape (K + 1,), ``K = order (order + 3) / 2``)
    ``obs[k] = clip((m_hat_k - m_F_k) / s_k, -obs_clip, obs_clip)`` for the moments in
    :func:`momentctl.moments.multi_indices` order and ``obs[K] = t / T`` in [0, 1]. The
    scales are ``s_k = max(|m0_k - m_F_k|, 0.1 L^|k|)`` with ``m0`` the initial pattern's
    exact moments, ``m_F`` the target's, and ``L = max(1, largest |coordinate| of the two
    patterns' bounding boxes)``: each moment's distance to go is O(1) at the start and 0 at
    the target, and the floor keeps moments that do not need to change (``m0_k = m_F_k``)
    on the same footing as a displacement of a tenth of the workspace size. See
    :class:`ObservationScaling`.

Action (float32, shape (2,), in [-1, 1]^2)
    ``u = clip(a_0, -1, 1) u_max`` (angular), ``v = clip(a_1, -1, 1) v_max`` (linear), the
    task's bounds. With ``base_controls`` (a residual policy on an open-loop signal, e.g. the
    OCP's) the action is added to the signal's input of the step and the sum is clipped to
    the bounds: action 0 replays the signal. With ``residual="gain"`` the action is instead a
    relative correction, ``u = u_base (1 + 0.5 a_0)`` (likewise ``v``).

Domain randomization (``randomize``, :mod:`momentctl.rl.randomization`)
    Each episode draws a beta law (for its robots and for the infinite swarm the reward
    scores), a measurement-noise std (on the positions the observation is computed from) and
    an actuation-noise std (per robot and step), from the environment's generator.

Reward
    ``r = -reward_scale * (||m_hat(t_{l+1}) - m_F||_H^2 - p sum_{|r|=2} m_hat_r(t_{l+1})^2)``
    with the RKHS error of :func:`momentctl.moments.rkhs_sq_error` at ``order`` and the
    Remark-1 collision term (raw second moments, as in the paper; ``p = collision_penalty``,
    default 0). ``m_hat`` is the tracked robots' sample moments (the paper's reward); with
    ``reward_on="population"`` it is the whole simulated population's (``n_population``
    robots, of which the agent still observes only ``n_tracked``); with ``reward_on="swarm"``
    it is the INFINITE swarm's exact moments under the same broadcast inputs, from the
    swarm's quadrature ensemble (:meth:`momentctl.swarm.Swarm.quadrature`, ``swarm_nodes``
    virtual robots stepped alongside). The last two no longer pay the policy for fitting the
    particular 30 robots it sees, only for the pattern of the swarm. Every step reports the
    infinite swarm's error in ``info["swarm_rkhs_error"]`` whatever the reward.
    ``terminal_weight = w`` (default 0, the paper's running cost) adds ``w`` times the last
    step's cost to the last step's reward, for a final-pattern objective like the OCP's. ``reward_scale="initial"`` (default) is ``1 / ||m0 - m_F||_H^2`` with the
    exact initial moments, so a step at the start costs about 1 and a perfect match 0, on
    every task alike.

Log reward (``reward_transform="log"``)
    ``r = -log(reward_scale * cost)`` (floored at ``1e-12``): 0 at the initial error with
    ``reward_scale="initial"``, +log(10) per step for every tenfold reduction. A linear cost stops
    paying for precision once the error is a few per cent of the initial one (an error of 0.5 % or
    0.05 % of it costs nearly the same); the log keeps paying for each decade, and a swarm
    driven far away (order-4 moments grow like the distance^4) costs log-many units, not
    thousands, so returns stay light-tailed.

Potential-based reward (``potential_gamma = g``, default None = the running cost above)
    With ``Phi(s) = -reward_scale * cost(s)`` (the cost above, of the ``reward_on`` moments) the
    reward of a decision from ``s`` to ``s'`` is ``g Phi(s') - Phi(s)``, plus
    ``terminal_weight * Phi(s_T)`` on the last one. Discounted by ``g`` per decision, an
    episode's return is ``g^n (1 + terminal_weight / g) Phi(s_T) - Phi(s_0)``: the FINAL error
    alone, which is the OCP's objective (shaping of Ng, Harada & Russell 1999 on a terminal
    reward: the optimal policies are those of the final error), but paid out as progress at
    every decision, so early decisions get credit without a critic that has learned the whole
    horizon. Set ``g`` to the learner's discount (:func:`~momentctl.rl.train.train_ppo` does).

Horizon (``terminal_horizon``, default False)
    The horizon is reported as truncation (Gymnasium's time limit: SB3 bootstraps the critic's
    value of the last observation). With ``terminal_horizon=True`` it is reported as
    termination: the task has a fixed horizon and the time is part of the observation, so
    nothing follows the last step, and bootstrapping it only adds the critic's extrapolation
    error at ``t = T``.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .._validation import check_order, check_positive, check_positive_int
from ..moments import multi_indices, rkhs_sq_error, sample_moments
from ..simulate import unicycle_step
from ..tasks import Task, get as get_task

REWARD_ON = ("tracked", "population", "swarm")

__all__ = ["MomentLatentEnv", "REWARD_ON", "ObservationScaling", "resolve_task", "resolve_reward_scale"]


def resolve_task(task: Task | str) -> Task:
    """A :class:`Task` from a task or a registered task name."""
    if isinstance(task, Task):
        return task
    if isinstance(task, str):
        return get_task(task)
    raise TypeError(f"task must be a momentctl.tasks.Task or a registered task name, got {type(task).__name__}")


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
    reference : ndarray, shape (n_steps + 1, K), optional
        Predicted moments along an open-loop signal (the OCP's, on the nominal infinite swarm).
        With it the observation also holds ``clip((m_hat - reference[step]) / (0.1 scale))``:
        how far the tracked robots are from where the OCP predicts them, the signal a feedback
        correction needs (a shifted beta law shows up there first).
    time_features : int, default 0
        ``J > 0`` adds ``J + 1`` hat functions of the time, ``max(0, 1 - |J t / T - j|)`` for
        ``j = 0..J`` (before the final ``t / T``): a smooth one-hot of the time, so that a
        policy can set its action at each part of the horizon separately (with ``J`` the
        number of decisions, exactly one-hot at the decision steps). A single ``t / T`` input
        makes a piecewise open-loop schedule a hard function for a small tanh network to carve.
    law : int, default 0
        Number of identified-law features appended before the time (``observe_law``: the
        :class:`~momentctl.identification.OnlineBetaFilter`'s ``law_features()``, 3), clipped to
        ``[-obs_clip, obs_clip]``.
    moments : bool, default True
        Observe the scaled moments (``False``: a law-conditioned observation, only the law
        features (and the reference deviation, if any) and the time).
    heading : int, default 0
        Number of nominal-heading features (``observe_heading``: :class:`~momentctl.rl.heading.HeadingFeature`,
        2 or 3) placed after the law features and before the time features; the turn
        feature is clipped to ``[-obs_clip, obs_clip]``.
    """

    order: int
    center: np.ndarray
    scale: np.ndarray
    obs_clip: float
    n_steps: int
    reference: np.ndarray | None = None
    time_features: int = 0
    law: int = 0
    moments: bool = True
    heading: int = 0

    @classmethod
    def for_task(cls, task: Task, order: int | None = None, obs_clip: float = 10.0) -> "ObservationScaling":
        """The default scaling of ``task`` at ``order`` (default the task's order)."""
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
        start = self.center.size * (int(self.moments) + (self.reference is not None))
        return slice(start, start + self.law)

    @property
    def obs_dim(self) -> int:
        J = self.time_features
        return (self.center.size * (int(self.moments) + (self.reference is not None)) + self.law + self.heading
                + (J + 1 if J else 0) + 1)

    def with_time_features(self, n: int) -> "ObservationScaling":
        """A copy with ``n`` time hat features (see the class docstring; 0 = none)."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"time_features must be an integer >= 0, got {n!r}")
        return replace(self, time_features=int(n))

    def with_reference(self, reference: np.ndarray) -> "ObservationScaling":
        """A copy that also observes the deviation from ``reference`` (shape (n_steps + 1, K))."""
        reference = np.asarray(reference, dtype=float)
        if reference.shape != (self.n_steps + 1, self.n_moments):
            raise ValueError(f"reference must have shape {(self.n_steps + 1, self.n_moments)}, got {reference.shape}")
        return replace(self, reference=reference)

    def with_law(self, n_features: int, moments: bool = True) -> "ObservationScaling":
        """A copy that also observes ``n_features`` identified-law features (and the moments unless ``moments=False``)."""
        return replace(self, law=check_positive_int(n_features, "n_features"), moments=bool(moments))

    def with_heading(self, n_features: int) -> "ObservationScaling":
        """A copy that also observes ``n_features`` nominal-heading features."""
        return replace(self, heading=check_positive_int(n_features, "n_features"))

    def observe_moments(self, m: np.ndarray, step, law: np.ndarray | None = None,
                        heading: np.ndarray | None = None) -> np.ndarray:
        """Observation from moments ``(..., K)`` and step index (int or array ``(...)``), float32 ``(..., obs_dim)``.

        ``law`` (shape ``(..., self.law)``) are the identified-law features, needed iff ``self.law > 0``.
        """
        feats = np.clip((m - self.center) / self.scale, -self.obs_clip, self.obs_clip)
        t = np.broadcast_to(np.asarray(step, dtype=float) / self.n_steps, feats.shape[:-1])
        parts = [feats] if self.moments else []
        if self.reference is not None:
            ref = self.reference[np.asarray(step, dtype=int)]
            parts.append(np.clip((m - ref) / (0.1 * self.scale), -self.obs_clip, self.obs_clip))
        for name, what, n, x in (("law", "identified-law", self.law, law), ("heading", "nominal-heading", self.heading, heading)):
            if n:
                if x is None:
                    raise ValueError(f"this observation holds {n} {what} features: pass {name}=")
                x = np.broadcast_to(np.asarray(x, dtype=float), feats.shape[:-1] + (n,))
                parts.append(np.clip(x, -self.obs_clip, self.obs_clip))
            elif x is not None:
                raise ValueError(f"{name} features passed to an observation without them ({name}=0)")
        if self.time_features:
            J = self.time_features
            parts.append(np.maximum(0.0, 1.0 - np.abs(J * t[..., None] - np.arange(J + 1))))
        return np.concatenate(parts + [t[..., None]], axis=-1).astype(np.float32)

    def observe(self, positions: np.ndarray, step, law: np.ndarray | None = None,
                heading: np.ndarray | None = None) -> np.ndarray:
        """Observation from tracked positions ``(..., n, 2)``, float32 ``(..., obs_dim)``."""
        if not self.moments and self.reference is None:
            # A law-only observation (the robust policy) holds no moment feature: skip the sample moments
            # (measured: a third of the robust training's observation time; the observation is the same).
            positions = np.asarray(positions)
            m = np.zeros(positions.shape[:-2] + (self.center.size,))
        else:
            m = sample_moments(positions, self.order)
        return self.observe_moments(m, step, law, heading)

    def to_dict(self) -> dict:
        d = {"order": self.order, "center": self.center.tolist(), "scale": self.scale.tolist(),
             "obs_clip": self.obs_clip, "n_steps": self.n_steps}
        if self.reference is not None:
            d["reference"] = self.reference.tolist()
        if self.time_features:
            d["time_features"] = self.time_features
        if self.law or not self.moments:
            d["law"], d["moments"] = self.law, self.moments
        if self.heading:
            d["heading"] = self.heading
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ObservationScaling":
        ref = d.get("reference")
        return cls(int(d["order"]), np.array(d["center"], dtype=float), np.array(d["scale"], dtype=float),
                   float(d["obs_clip"]), int(d["n_steps"]), None if ref is None else np.array(ref, dtype=float),
                   time_features=int(d.get("time_features", 0)), law=int(d.get("law", 0)),
                   moments=bool(d.get("moments", True)), heading=int(d.get("heading", 0)))


def insert_prediction(obs: np.ndarray, scaling: ObservationScaling, m_pred: np.ndarray, step) -> np.ndarray:
    """``obs (..., D)`` with the scaled predicted moments ``m_pred (..., K)`` inserted after its K moment features."""
    K = scaling.n_moments
    f = np.clip((m_pred - scaling.center) / scaling.scale, -scaling.obs_clip, scaling.obs_clip)
    return np.concatenate([obs[..., :K], f.astype(np.float32), obs[..., K:]], axis=-1).astype(np.float32)


def resolve_reward_scale(reward_scale: float | str, task: Task, order: int) -> float:
    """``"initial"`` -> ``1 / ||m0 - m_F||_H^2`` (exact moments); ``"episode"`` -> that divided by
    ``task.n_steps`` (an episode of the running cost at the initial error returns -1); a positive
    number is used as is."""
    if isinstance(reward_scale, str):
        if reward_scale not in ("initial", "episode"):
            raise ValueError(f"reward_scale must be 'initial', 'episode' or a positive number, got {reward_scale!r}")
        e0 = float(rkhs_sq_error(task.initial_moments(order), task.target_moments(order), order))
        base = 1.0 / e0 if e0 > 0 else 1.0
        return base / task.n_steps if reward_scale == "episode" else base
    return check_positive(reward_scale, "reward_scale")


def check_collision_penalty(p: Any) -> float:
    if isinstance(p, bool) or not isinstance(p, numbers.Real) or not np.isfinite(p) or p < 0:
        raise ValueError(f"collision_penalty must be a finite number >= 0, got {p!r}")
    return float(p)


def step_reward(m: np.ndarray, target: np.ndarray, order: int, reward_scale: float, collision_penalty: float) -> np.ndarray:
    """Reward from moments ``(..., K)`` (see the module docstring), shape (...)."""
    cost = rkhs_sq_error(m, target, order)
    if collision_penalty > 0:
        # Remark 1: moments of total degree 2 sit at positions 2, 3, 4 of multi_indices order.
        cost = cost - collision_penalty * np.sum(m[..., 2:5] ** 2, axis=-1)
    return -reward_scale * cost


#: Residual kinds on a base signal: ``"add"`` (u = u_base + a u_max) and ``"gain"``
#: (u = u_base (1 + RESIDUAL_GAIN a): a relative speed/turn-rate correction, which is what a
#: shifted beta law calls for -- robots with beta scaled by c follow the nominal paths under
#: inputs scaled by 1 / c) and ``"full"`` (u = u_base + 2 a u_max: an additive residual that can
#: reach every input of the box from any base input, which switching to another plan needs).
RESIDUALS = ("add", "gain", "full", "plans")
RESIDUAL_GAIN = 0.5
#: ``"plans"``: the action is (speed gain, plan blend) over ``base_controls`` and a second plan
#: ``alt_controls``: ``u = g ((1 - w) u_base + w u_alt)`` with ``g = 1 + RESIDUAL_GAIN dz(a_0)``,
#: ``w = clip((a_1 - PLAN_DEAD_ZONE) / (1 - 2 PLAN_DEAD_ZONE), 0, 1)`` and ``dz`` the dead zone
#: ``sign(a) max(|a| - PLAN_DEAD_ZONE, 0) / (1 - PLAN_DEAD_ZONE)``: actions within the dead zone
#: replay the base plan EXACTLY, so an imprecise network still reproduces the design OCP
#: (measured: a 1 % error of an additive residual costs 1.3-1.8x the OCP's W2 at the design law).
PLAN_DEAD_ZONE = 0.05


def plan_gates(actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(g, w)`` of the ``"plans"`` residual for normalized actions ``(..., 2)``."""
    a = np.clip(np.asarray(actions, dtype=float), -1.0, 1.0)
    d = PLAN_DEAD_ZONE
    a0 = np.sign(a[..., 0]) * np.maximum(np.abs(a[..., 0]) - d, 0.0) / (1.0 - d)
    return 1.0 + RESIDUAL_GAIN * a0, np.clip((a[..., 1] - d) / (1.0 - 2.0 * d), 0.0, 1.0)


def warped_time(g, step: int, decided: int, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Plan time ``tau`` and rate ``r`` of a speed gain ``g`` first applied at step ``decided`` (``"plans"``, held evidence).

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


def scale_actions(actions: np.ndarray, u_max: float, v_max: float, base=None, step: int = 0,
                  residual: str = "add", alt=None, shifted=None, warp_from: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Normalized actions ``(..., 2)`` -> clipped physical ``u``, ``v`` of shape (...).

    With a ``base`` ControlSignal the action is a residual: ``u = clip(u_base[step] + a_0 u_max)``
    (``residual="add"``) or ``u = clip(u_base[step] (1 + RESIDUAL_GAIN a_0))`` (``"gain"``), and
    likewise ``v``, clipped to the bounds.

    ``residual="plans"`` with ``shifted = (slower, faster)`` (two plans for mean-shifted laws,
    :func:`momentctl.rl.robust.shifted_plans`; the functional reading, where a shifted law is not
    a speed change): the first action moves the base toward ``faster`` (``g < 1``) or ``slower``
    (``g > 1``) by ``|g - 1| / RESIDUAL_GAIN`` instead of scaling the inputs by ``g``.
    ``warp_from`` (``"plans"``; the decision step of held evidence features): a speed gain plays
    both plans on the warped time of :func:`warped_time` (the steps taken at the design speed
    before the decision are made up for).
    """
    a = np.clip(np.asarray(actions, dtype=float), -1.0, 1.0)
    u, v = a[..., 0] * u_max, a[..., 1] * v_max
    if base is not None:
        if residual == "gain":
            u = base.u[step] * (1.0 + RESIDUAL_GAIN * a[..., 0])
            v = base.v[step] * (1.0 + RESIDUAL_GAIN * a[..., 1])
        elif residual == "plans":
            g, w = plan_gates(a)
            if shifted is None and warp_from is not None and np.any(g != 1):
                tau, r = warped_time(g, step, int(warp_from), base.u.shape[0])
                (bu, bv), (au, av) = _at(base, tau), _at(alt, tau)
                u = np.where(g != 1, r * g * ((1.0 - w) * bu + w * au), (1.0 - w) * base.u[step] + w * alt.u[step])
                v = np.where(g != 1, r * g * ((1.0 - w) * bv + w * av), (1.0 - w) * base.v[step] + w * alt.v[step])
            elif shifted is None:
                u = g * ((1.0 - w) * base.u[step] + w * alt.u[step])
                v = g * ((1.0 - w) * base.v[step] + w * alt.v[step])
            else:
                s = np.clip((g - 1.0) / RESIDUAL_GAIN, -1.0, 1.0)
                lo, hi = shifted
                ub = base.u[step] + np.maximum(s, 0) * (lo.u[step] - base.u[step]) + np.maximum(-s, 0) * (hi.u[step] - base.u[step])
                vb = base.v[step] + np.maximum(s, 0) * (lo.v[step] - base.v[step]) + np.maximum(-s, 0) * (hi.v[step] - base.v[step])
                u = (1.0 - w) * ub + w * alt.u[step]
                v = (1.0 - w) * vb + w * alt.v[step]
        elif residual == "full":
            u, v = base.u[step] + 2.0 * u, base.v[step] + 2.0 * v
        else:
            u, v = base.u[step] + u, base.v[step] + v
        u = np.clip(u, -u_max, u_max)
        v = np.clip(v, -v_max, v_max)
    return u, v


def _check_action(action) -> np.ndarray:
    """One normalized action of shape (2,) (a (3,) would silently drop a value; (1,) or a scalar cannot be one)."""
    try:
        a = np.asarray(action, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"action must be an array of shape (2,) (u, v in [-1, 1]), got {type(action).__name__}") from None
    if a.shape != (2,):
        raise ValueError(f"action must have shape (2,) (u, v in [-1, 1]), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {a.tolist()}")
    return a


def check_base_controls(base, task: Task):
    """``None`` or a ControlSignal on the task's grid, clipped to its bounds."""
    if base is None:
        return None
    from ..controls import ControlSignal

    if not isinstance(base, ControlSignal):
        raise TypeError(f"base_controls must be a ControlSignal, got {type(base).__name__}")
    if base.n_steps != task.n_steps or not np.allclose(base.times, task.times):
        raise ValueError(f"base_controls must be on the task's grid ({task.n_steps} steps of {task.tau}); "
                         f"got {base.n_steps} steps (use ControlSignal.resample(task.times))")
    return base.clipped(task.u_max, task.v_max)


def predicted_moments(ensemble, signal, task: Task, order: int) -> np.ndarray:
    """Moments ``(n_steps + 1, K)`` of the infinite swarm (quadrature ``ensemble``) under the open-loop ``signal``."""
    states = ensemble.states0.copy()
    out = [ensemble.moments(states[:, :2], order)]
    for l in range(task.n_steps):  # a loop over time steps, not robots
        states = unicycle_step(states, ensemble.beta, float(signal.u[l]), float(signal.v[l]), task.tau)
        out.append(ensemble.moments(states[:, :2], order))
    return np.stack(out)


def randomized_episode(randomize, swarm, ensemble, swarm_nodes: int, rng: np.random.Generator):
    """One episode's draw: ``(swarm with the drawn beta law, infinite-swarm node betas, meas std, act std)``."""
    from dataclasses import replace

    d = randomize.draw(rng)
    swarm = replace(swarm, beta=d.beta)
    q = swarm.quadrature(swarm_nodes)
    # The law's quantile nodes carry the template ensemble's weights (see randomization.ScaledBeta).
    if q.beta.shape != ensemble.beta.shape or not np.allclose(q.weights, ensemble.weights):
        raise ValueError("randomized beta law: its quadrature does not share the task swarm's weights")
    return swarm, q.beta, d.measurement_noise, d.actuation_noise


class MomentLatentEnv(gym.Env):
    """Paper Sec. IV-B environment: fresh tracked robots per episode, moments as the state.

    Parameters
    ----------
    task : Task or str
        The pattern-control task (or a registered name such as ``"circle-to-circle"``).
    n_tracked : int, default 30
        Robots observed (and, without ``n_population``, simulated) per episode (paper: 30).
    order : int, optional
        Moment order of observation and reward (default ``task.order``).
    n_population : int, optional
        Simulate a population of this many robots of which the first ``n_tracked`` are
        observed; the rest are unobserved (their RKHS error is reported in ``info``).
    reward_scale : float, "initial" or "episode", default "initial"
        Multiplier of the cost; ``"initial"`` is ``1 / ||m0 - m_F||_H^2``.
    collision_penalty : float, default 0.0
        Remark-1 coefficient ``p`` of ``sum_{|r|=2} m_r^2``.
    reward_on : {"tracked", "population", "swarm"}, default "tracked"
        Whose moments the reward scores (see the module docstring); ``"population"`` needs
        ``n_population``.
    swarm_nodes : int, default 16
        Quadrature nodes of the infinite-swarm moments.
    base_controls : ControlSignal, optional
        Make the action a residual on this signal (on the task's grid).
    terminal_weight : float, default 0.0
        Extra weight of the final step's cost (see the module docstring).
    residual : {"add", "gain", "full", "plans"}, default "add"
        How an action modifies ``base_controls`` (see :func:`scale_actions`; ``"plans"`` needs
        ``alt_controls``).
    alt_controls : ControlSignal, optional
        The second plan of ``residual="plans"`` (on the task's grid).
    shifted_controls : (ControlSignal, ControlSignal), optional
        ``residual="plans"`` only: plans for a slower and a faster law; the first action then
        moves toward them instead of scaling the speed (see :func:`scale_actions`).
    observe_reference : bool, default False
        Also observe the deviation of the tracked moments from the moments the nominal
        infinite swarm has under ``base_controls`` (needs them; see
        :class:`ObservationScaling`'s ``reference``).
    randomize : DomainRandomization, bool or dict, optional
        Domain randomization per episode (beta law of the robots and of the infinite swarm,
        measurement and actuation noise; :mod:`momentctl.rl.randomization`). Default off.
    observe_law : bool or "evidence", default False
        Also observe the identified-law features of an online beta filter run on the tracked
        robots the policy sees (:mod:`momentctl.rl.law`): how the robots' beta law departs from
        the design law (mean, spread, confidence). ``"evidence"``: the features decided once, at
        :data:`momentctl.rl.robust.DECISION_STEP`, by a test on the tracked sample
        (:func:`momentctl.rl.robust.evidence_features`; the task's known heading), then held.
    observe_moments : bool, default True
        ``False`` drops the moment features (needs ``observe_law``): a law-conditioned residual
        that acts only on the time and the identified law.
    symmetry : None, bool, "auto", dict or Mirror, default None
        Mirror-symmetry reduction (:mod:`momentctl.rl.symmetry`): the policy acts in the
        canonical frame of a latched mirror sign (observation mirrored, turn action times the
        sign once the nominal turn integral first exceeds the threshold). ``True`` needs a mirror
        symmetric task; ``"auto"`` turns it on only there. Cold policies only (no
        ``base_controls``, no ``observe_law``).
    increments : float, optional
        Incremental inputs (:mod:`momentctl.rl.exploration`): the action changes the held input
        by ``increments`` times the bounds per decision, and the observation gains the inputs
        (two entries before the time). Cold policies only. Default None (absolute inputs).
    observe_prediction : bool or "both", default False
        Observe the moments of the INFINITE design swarm under the inputs broadcast so far (the
        quadrature ensemble, which the controller simulates itself from its own inputs and the
        design law) instead of the tracked robots' sample moments: a noiseless observation, which
        makes the policy a function of time and its own past inputs, i.e. OPEN LOOP. Cold
        policies without randomization or law features only (with ``symmetry`` the predicted
        moments are mirrored exactly, :meth:`~momentctl.rl.symmetry.MirrorLatch.canonical_moments`).
        ``"both"``: the tracked robots' moments AND the prediction (``K`` more entries after the
        moment features): a feedback policy that also knows where its own inputs should have put
        the design swarm.
    observe_state : str, dict or StateSpec, optional
        Observe the design swarm's beta-resolved state (:mod:`momentctl.rl.state_features`):
        ``"nodes"`` or ``"sensitivity"`` features, optionally ``"+prediction"``, ``"+tracked"`` or
        ``"+cv"`` (the moment block beside them; only the last two are feedback), or a dict
        ``{"features", "moments", "nodes"}``. Cold policies only (no base_controls, randomize,
        observe_law, observe_heading, symmetry, increments, observe_prediction; a ``heading_curriculum``
        offsets the nodes' headings too). Default None.
    obs_clip : float, default 10.0
        Bound of the scaled moment features.
    action_repeat : int, default 1
        Simulator steps per decision (see the module docstring); in ``[1, task.n_steps]``.
    time_features : int, default 0
        Hat features of the time in the observation (see :class:`ObservationScaling`); e.g.
        the number of decisions per episode.
    reward_transform : {"linear", "log"}, default "linear"
        ``"log"`` rewards ``-log(reward_scale * cost)`` instead of ``-reward_scale * cost`` (see
        the module docstring).
    potential_gamma : float, optional
        Potential-based reward with this discount in ``(0, 1]`` (see the module docstring);
        default None, the paper's running cost.
    terminal_horizon : bool, default False
        Report the horizon as termination instead of truncation (see the module docstring).
    observe_heading : bool, default False
        Also observe the NOMINAL heading ``theta0 + mu0 U(t)`` of the swarm, ``U`` the integral of
        the broadcast turn rate (:class:`~momentctl.rl.heading.HeadingFeature`: ``cos``, ``sin`` and,
        with ``observe_turn``, ``U / pi``); needs a fixed initial heading. The controller computes
        it from the inputs it broadcast.
    observe_turn : bool, default True
        With ``observe_heading``: also observe ``U / pi``.
    heading_curriculum : HeadingCurriculum, dict, number or bool, optional
        One-sided initial-heading offsets per episode (:class:`~momentctl.rl.heading.HeadingCurriculum`)
        at the training progress in :attr:`curriculum_progress` (set by the trainer); default
        None: every episode starts from the task's heading. A training option: evaluation
        environments are built without it.
    heading_action : float or dict, optional
        Heading-level turn actions (:mod:`momentctl.rl.heading_action`): the first action
        ``a_0`` commands the nominal heading ``theta0 + H * a_0`` (``H = heading_action``, rad, in
        (0, pi]) at the end of the decision; the turn rate held over the decision is the one that
        reaches it (clipped to ``u_max``). ``{"level": H, "hold": M}``: a new level only every
        ``M`` decisions (a maneuver of ``ceil(decisions / M)`` headings); ``"turn_first": True``:
        turn in place first (fewest whole steps, exact), then drive straight. Needs a fixed initial
        heading; cold policies only (no ``base_controls``, ``observe_law``, ``symmetry`` or
        ``increments``). Default None (turn-rate actions).
    render_mode : None
        No rendering is implemented.

    Notes
    -----
    ``info`` holds ``"rkhs_error"`` (unscaled ``||m_hat - m_F||_H^2`` of the tracked robots),
    ``"u"``, ``"v"`` (applied inputs) and, with a population, ``"population_rkhs_error"``.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        task: Task | str = "circle-to-circle",
        n_tracked: int = 30,
        order: int | None = None,
        n_population: int | None = None,
        reward_scale: float | str = "initial",
        collision_penalty: float = 0.0,
        obs_clip: float = 10.0,
        reward_on: str = "tracked",
        terminal_weight: float = 0.0,
        swarm_nodes: int = 16,
        base_controls=None,
        render_mode: str | None = None,
        randomize=None,
        observe_reference: bool = False,
        residual: str = "add",
        action_repeat: int = 1,
        reward_transform: str = "linear",
        time_features: int = 0,
        potential_gamma: float | None = None,
        terminal_horizon: bool = False,
        observe_law: bool = False,
        observe_moments: bool = True,
        alt_controls=None,
        observe_heading: bool = False,
        observe_turn: bool = True,
        heading_curriculum=None,
        symmetry=None,
        increments: float | None = None,
        observe_prediction: bool | str = False,
        shifted_controls=None,
        heading_action: float | dict | None = None,
        observe_state=None,
    ):
        super().__init__()
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (no rendering is implemented), got {render_mode!r}")
        self.render_mode = None
        self.task = resolve_task(task)
        self.n_tracked = check_positive_int(n_tracked, "n_tracked")
        if n_population is not None:
            n_population = check_positive_int(n_population, "n_population")
            if n_population < self.n_tracked:
                raise ValueError(f"n_population must be >= n_tracked={self.n_tracked}, got {n_population}")
        self.n_population = n_population
        if reward_on not in REWARD_ON:
            raise ValueError(f"reward_on must be one of {REWARD_ON}, got {reward_on!r}")
        if reward_on == "population" and n_population is None:
            raise ValueError("reward_on='population' needs n_population (the unobserved robots to score)")
        self.reward_on = reward_on
        tw = terminal_weight
        if isinstance(tw, bool) or not isinstance(tw, numbers.Real) or not np.isfinite(tw) or tw < 0:
            raise ValueError(f"terminal_weight must be a finite number >= 0, got {tw!r}")
        self.terminal_weight = float(tw)
        self.base_controls = check_base_controls(base_controls, self.task)
        if residual not in RESIDUALS:
            raise ValueError(f"residual must be one of {RESIDUALS}, got {residual!r}")
        self.residual = residual
        self.action_repeat = check_positive_int(action_repeat, "action_repeat")
        if self.action_repeat > self.task.n_steps:
            raise ValueError(f"action_repeat must be in [1, n_steps={self.task.n_steps}], got {action_repeat}")
        pg = potential_gamma
        if pg is not None and (isinstance(pg, bool) or not isinstance(pg, numbers.Real) or not 0 < pg <= 1):
            raise ValueError(f"potential_gamma must be None or a number in (0, 1], got {pg!r}")
        self.potential_gamma = None if pg is None else float(pg)
        if not isinstance(terminal_horizon, (bool, np.bool_)):
            raise TypeError(f"terminal_horizon must be a bool, got {type(terminal_horizon).__name__}")
        self.terminal_horizon = bool(terminal_horizon)
        if reward_transform not in ("linear", "log"):
            raise ValueError(f"reward_transform must be 'linear' or 'log', got {reward_transform!r}")
        if reward_transform == "log" and collision_penalty != 0:
            raise ValueError("reward_transform='log' needs collision_penalty=0 (the cost must stay >= 0)")
        self.reward_transform = reward_transform
        self._phi = 0.0
        self.alt_controls = check_base_controls(alt_controls, self.task)
        if (residual == "plans") != (self.alt_controls is not None) or (residual == "plans" and self.base_controls is None):
            raise ValueError("residual='plans' needs base_controls and alt_controls (and alt_controls needs it)")
        self.shifted_controls = None if shifted_controls is None else tuple(check_base_controls(c, self.task) for c in shifted_controls)
        if self.shifted_controls is not None and (residual != "plans" or len(self.shifted_controls) != 2):
            raise ValueError("shifted_controls needs residual='plans' and two control signals (slower, faster)")
        self.ensemble = self.task.swarm.quadrature(check_positive_int(swarm_nodes, "swarm_nodes"))
        self.swarm_states = self.ensemble.states0.copy()
        self.swarm_nodes = int(swarm_nodes)
        from .randomization import as_randomization

        self.randomize = as_randomization(randomize)
        self.swarm_beta = self.ensemble.beta
        self.measurement_noise = self.actuation_noise = 0.0
        self.scaling = ObservationScaling.for_task(self.task, order, obs_clip)
        self.order = self.scaling.order
        if observe_reference:
            if self.base_controls is None:
                raise ValueError("observe_reference=True needs base_controls (the signal whose prediction is observed)")
            self.scaling = self.scaling.with_reference(predicted_moments(self.ensemble, self.base_controls, self.task, self.order))
        self.observe_reference = bool(observe_reference)
        if time_features:
            self.scaling = self.scaling.with_time_features(time_features)
        self.time_features = self.scaling.time_features
        if observe_law not in (True, False, "evidence"):
            raise ValueError(f"observe_law must be True, False or 'evidence', got {observe_law!r}")
        self.law_evidence = observe_law == "evidence"
        from .robust import decision_step  # (light: numpy only)

        # Held evidence features: a speed gain starts at the decision step and makes up for the steps before it.
        self.warp_from = decision_step(self.task) if self.law_evidence and residual == "plans" else None
        self.observe_law, self.observe_moments = bool(observe_law), bool(observe_moments)
        if not self.observe_moments and not self.observe_law:
            raise ValueError("observe_moments=False needs observe_law=True (the policy would observe only the time)")
        from .symmetry import MirrorLatch, as_symmetry

        self.symmetry = as_symmetry(symmetry, self.task)
        if self.symmetry is not None and (self.base_controls is not None or self.observe_law):
            raise ValueError("symmetry= is for cold policies: it needs base_controls=None and observe_law=False")
        self.latch = None if self.symmetry is None else MirrorLatch(self.symmetry, 1)
        from .exploration import InputIntegrator, check_increments

        self.increments = check_increments(increments)
        if self.increments is not None and (self.base_controls is not None or observe_law):
            raise ValueError("increments= is for cold policies: it needs base_controls=None and observe_law=False")
        self.integrator = None if self.increments is None else InputIntegrator(self.increments, 1)
        if not (isinstance(observe_prediction, (bool, np.bool_)) or observe_prediction == "both"):
            raise ValueError(f"observe_prediction must be False, True or 'both', got {observe_prediction!r}")
        self.observe_prediction = "both" if observe_prediction == "both" else bool(observe_prediction)
        if self.observe_prediction and (self.base_controls is not None or observe_law or randomize):
            raise ValueError("observe_prediction=True is for cold policies without base_controls, randomize or observe_law")
        if self.observe_prediction and int(swarm_nodes) != 16:
            raise ValueError("observe_prediction=True needs swarm_nodes=16 (the ensemble PPOController predicts with)")
        self.law_tracker = None
        if self.observe_law:
            from .law import LawTracker, tracker_kwargs

            # The prior is the DESIGN law (the features say how the robots depart from it).
            self.law_tracker = LawTracker(self.task.swarm.beta, self.task.tau, **tracker_kwargs(self.task, self.law_evidence))
            self.scaling = self.scaling.with_law(self.law_tracker.n_features, self.observe_moments)
        from .heading import HeadingFeature, as_heading_curriculum

        if not isinstance(observe_heading, (bool, np.bool_)) or not isinstance(observe_turn, (bool, np.bool_)):
            raise TypeError("observe_heading and observe_turn must be bools")
        self.heading_feature = HeadingFeature.for_task(self.task, bool(observe_turn)) if observe_heading else None
        if self.heading_feature is not None and (self.symmetry is not None or self.increments is not None
                                                 or self.observe_prediction):
            # Two experimental cold options with their own observation layouts; never measured together.
            raise ValueError("observe_heading cannot be combined with symmetry, increments or observe_prediction")
        if self.heading_feature is not None:
            self.scaling = self.scaling.with_heading(self.heading_feature.n_features)
        self.heading_curriculum = as_heading_curriculum(heading_curriculum)
        from .heading_action import as_heading_action

        self.heading_action = as_heading_action(heading_action, self.task)
        if self.heading_action is not None and (self.base_controls is not None or observe_law
                                                or self.symmetry is not None or self.increments is not None):
            raise ValueError("heading_action= is for cold policies: it needs base_controls=None, observe_law=False, "
                             "symmetry=None and increments=None")
        self._levels = None if self.heading_action is None else self.heading_action.levels(1)
        from .state_features import StateTracker, as_state_spec

        self.observe_state = as_state_spec(observe_state)
        if self.observe_state is not None and (
                self.base_controls is not None or randomize or observe_law or self.heading_feature is not None
                or self.symmetry is not None or self.increments is not None or self.observe_prediction):
            raise ValueError("observe_state is for cold policies: it cannot be combined with base_controls, randomize, "
                             "observe_law, observe_heading, symmetry, increments or observe_prediction")
        self.state_tracker = None if self.observe_state is None else StateTracker(self.observe_state, self.task, 1)
        #: Training progress in [0, 1] at which the curriculum draws the next episodes' offsets.
        self.curriculum_progress = 0.0
        self._turn = 0.0  # U(t) = sum of the broadcast turn rates times tau
        self._heading_offset = 0.0  # this episode's initial-heading offset (curriculum)
        self.target_moments = self.task.target_moments(self.order)
        self.reward_scale = resolve_reward_scale(reward_scale, self.task, self.order)
        self.collision_penalty = check_collision_penalty(collision_penalty)
        if self.collision_penalty > 0 and self.order < 2:
            raise ValueError(f"collision_penalty acts on the order-2 moments and needs order >= 2, got order {self.order}")
        clip = self.scaling.obs_clip
        low = np.full(self.scaling.obs_dim, -clip, dtype=np.float32)
        high = np.full(self.scaling.obs_dim, clip, dtype=np.float32)
        low[-1], high[-1] = 0.0, 1.0
        if self.time_features:
            low[-2 - self.time_features:-1], high[-2 - self.time_features:-1] = 0.0, 1.0
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        if self.integrator is not None:
            from .exploration import augmented_space

            self.observation_space = augmented_space(self.observation_space)
        if self.observe_prediction == "both":
            K = self.scaling.n_moments
            lo, hi = self.observation_space.low, self.observation_space.high
            c = np.full(K, clip, dtype=np.float32)
            self.observation_space = spaces.Box(np.concatenate([lo[:K], -c, lo[K:]]), np.concatenate([hi[:K], c, hi[K:]]),
                                                dtype=np.float32)
        if self.state_tracker is not None:
            lo, hi = self.state_tracker.observation_bounds(self.observation_space.low, self.observation_space.high,
                                                           self.scaling.n_moments, clip)
            self.observation_space = spaces.Box(lo, hi, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.states: np.ndarray | None = None
        self.beta: np.ndarray | None = None
        self.step_index = 0

    # ------------------------------------------------------------------ helpers
    @property
    def n_decisions(self) -> int:
        """Decisions (agent steps) per episode: ``ceil(n_steps / action_repeat)``."""
        return -(-self.task.n_steps // self.action_repeat)

    @property
    def tracked_positions(self) -> np.ndarray:
        """Positions of the tracked robots, shape (n_tracked, 2)."""
        return self.states[: self.n_tracked, :2]

    def _heading(self):
        """Nominal-heading features of the current step (None without ``observe_heading``)."""
        h = self.heading_feature
        return None if h is None else h.features(self._turn, self._heading_offset)

    def set_robots(self, states: np.ndarray, beta: np.ndarray, heading_offset: float = 0.0) -> np.ndarray:
        """Start the episode from given robots (the first ``n_tracked`` tracked); returns the observation.

        ``heading_offset``: the robots' headings are the task's plus this (a curriculum episode);
        the infinite swarm's are offset likewise and the nominal-heading feature includes it.
        """
        states = np.array(states, dtype=float)
        beta = np.array(beta, dtype=float)
        if states.ndim != 2 or states.shape[1] != 3 or states.shape[0] < self.n_tracked:
            raise ValueError(f"states must have shape (n, 3) with n >= n_tracked={self.n_tracked}, got {states.shape}")
        if beta.shape != states.shape[:1]:
            raise ValueError(f"beta must have shape {states.shape[:1]}, got {beta.shape}")
        self.states, self.beta, self.step_index = states, beta, 0
        self.swarm_states = self.ensemble.states0.copy()
        self.swarm_states[:, 2] += heading_offset
        self._turn, self._heading_offset = 0.0, float(heading_offset)
        if self.latch is not None:
            self.latch.reset()
        if self.integrator is not None:
            self.integrator.reset()
        self._phi = self._potential()
        law = None if self.law_tracker is None else self.law_tracker.reset(self.tracked_positions[None])[0]
        if self.state_tracker is not None:
            self.state_tracker.reset(self.tracked_positions[None], heading_offset)
            return self.state_tracker.observe(self.scaling, self.tracked_positions[None], 0)[0]
        if self.observe_prediction is True:
            return self._augment(self.scaling.observe_moments(self.ensemble.moments(self.swarm_states[:, :2], self.order), 0))
        return self._augment(self.scaling.observe(self.tracked_positions, 0, law, self._heading()))

    def _augment(self, obs: np.ndarray) -> np.ndarray:
        """The observation with the prediction (``observe_prediction="both"``) and the held inputs (incremental
        inputs; canonical frame under a mirror latch)."""
        if self.observe_prediction == "both":
            m = self.ensemble.moments(self.swarm_states[:, :2], self.order)
            if self.latch is not None:
                m = self.latch.canonical_moments(m[None], self.order)[0]
            obs = insert_prediction(obs, self.scaling, m, self.step_index)
        if self.integrator is None:
            return obs
        from .exploration import insert_input_features

        return insert_input_features(obs, self.integrator.features(None if self.latch is None else self.latch.s)[0])

    def _reward_moments(self) -> np.ndarray:
        pos = self.states[:, :2]
        if self.reward_on == "swarm":
            return self.ensemble.moments(self.swarm_states[:, :2], self.order)
        return sample_moments(pos if self.reward_on == "population" else pos[: self.n_tracked], self.order)

    def reward_of(self, m: np.ndarray) -> np.ndarray:
        """Per-step reward of moments ``(..., K)`` (before terminal weights), shape (...).

        ``reward_transform="linear"``: ``-reward_scale * cost`` (:func:`step_reward`); ``"log"``:
        ``-log(max(reward_scale * cost, 1e-12))``.
        """
        r = step_reward(m, self.target_moments, self.order, self.reward_scale, self.collision_penalty)
        if self.reward_transform == "log":
            return -np.log(np.maximum(-r, 1e-12))
        return r

    def _potential(self) -> float:
        """``Phi(s) = -reward_scale * cost(s)`` (0 without a potential-based reward)."""
        if self.potential_gamma is None:
            return 0.0
        return float(self.reward_of(self._reward_moments()))

    # ------------------------------------------------------------------ gymnasium API
    def _observe_tracked(self, step: int, inputs: tuple[float, float] | None = None) -> np.ndarray:
        """Observation of the (noisy, when randomized) tracked positions; ``inputs`` = the step's (u, v), None at a reset."""
        if self.observe_prediction is True:
            m = self.ensemble.moments(self.swarm_states[:, :2], self.order)
            if self.latch is not None:
                m = self.latch.canonical_moments(m[None], self.order)[0]
            return self._augment(self.scaling.observe_moments(m, step))
        pos = self.tracked_positions
        if self.randomize is not None:
            pos = pos + self.measurement_noise * self.np_random.standard_normal(pos.shape)
        if self.latch is not None:
            pos = self.latch.canonical_positions(pos[None])[0]
        law = None
        if self.law_tracker is not None:
            law = (self.law_tracker.reset(pos[None]) if inputs is None else
                   self.law_tracker.update(np.array([inputs[0]]), np.array([inputs[1]]), pos[None]))[0]
        return self._augment(self.scaling.observe(pos, step, law, self._heading()))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        swarm = self.task.swarm
        if self.randomize is not None:
            swarm, self.swarm_beta, self.measurement_noise, self.actuation_noise = randomized_episode(
                self.randomize, swarm, self.ensemble, self.swarm_nodes, self.np_random)
        robots = swarm.sample(self.n_population or self.n_tracked, self.np_random)
        delta = 0.0
        if self.heading_curriculum is not None:
            delta = self.heading_curriculum.draw(self.np_random, self.curriculum_progress)
            robots.states[:, 2] += delta
        obs = self.set_robots(robots.states, robots.beta, delta)
        if self.randomize is not None:
            obs = self._observe_tracked(0)
        return obs, {}

    def step(self, action):
        if self.states is None:
            raise RuntimeError("call reset() before step()")
        if self.step_index >= self.task.n_steps:
            raise RuntimeError("episode is over (truncated at the horizon); call reset()")
        action = _check_action(action)
        if self.latch is not None:
            action = self.latch.physical_actions(action[None])[0]  # canonical -> world turn action
        if self.integrator is not None:
            action = self.integrator.apply(action[None])[0]  # increments -> the held inputs
        reward = 0.0
        n_sub = min(self.action_repeat, self.task.n_steps - self.step_index)
        if self.heading_action is not None:  # heading level -> the turn rate that reaches it
            action = self._levels.apply(action[None], self._turn, n_sub, self.step_index // self.action_repeat,
                                        self._heading_offset)[0]
        for sub in range(n_sub):
            a_sub = action if self._levels is None else self._levels.at(action[None], sub)[0]
            u, v = scale_actions(a_sub, self.task.u_max, self.task.v_max, self.base_controls, self.step_index,
                                 self.residual, self.alt_controls, self.shifted_controls, self.warp_from)
            u, v = float(u), float(v)
            ui, vi = u, v
            if self.randomize is not None:
                eps = self.actuation_noise * self.np_random.standard_normal((2, self.states.shape[0]))
                ui, vi = u * (1 + eps[0]), v * (1 + eps[1])
            self.states = unicycle_step(self.states, self.beta, ui, vi, self.task.tau)
            self.swarm_states = unicycle_step(self.swarm_states, self.swarm_beta, u, v, self.task.tau)
            if self.state_tracker is not None:
                self.state_tracker.step(u, v, self.task.tau)
            self.step_index += 1
            self._turn += u * self.task.tau
            if self.latch is not None:
                self.latch.add_turn(np.array([u]), self.task.tau)
            if self.law_tracker is not None and sub < n_sub - 1:
                # The filter follows every simulator step, also those inside a held decision.
                self._observe_tracked(self.step_index, (u, v))
            m = sample_moments(self.tracked_positions, self.order)
            m_pop = sample_moments(self.states[:, :2], self.order) if self.n_population is not None else m
            m_swarm = self.ensemble.moments(self.swarm_states[:, :2], self.order)
            m_rew = {"tracked": m, "population": m_pop, "swarm": m_swarm}[self.reward_on]
            truncated = self.step_index >= self.task.n_steps
            weight = 1.0 + self.terminal_weight if truncated else 1.0
            if self.potential_gamma is None:
                reward += weight * float(self.reward_of(m_rew))
        if self.potential_gamma is not None:
            phi = float(self.reward_of(m_rew))
            reward = self.potential_gamma * phi - self._phi + (self.terminal_weight * phi if truncated else 0.0)
            self._phi = phi
        if self.latch is not None:
            self.latch.update()
        if self.state_tracker is not None:
            obs = self.state_tracker.observe(self.scaling, self.tracked_positions[None], self.step_index)[0]
        elif self.randomize is None and self.law_tracker is None and (self.latch is None or self.latch.s[0] > 0):
            obs = self._augment(self.scaling.observe_moments(m_swarm if self.observe_prediction is True else m,
                                                             self.step_index, heading=self._heading()))
        else:
            obs = self._observe_tracked(self.step_index, (u, v))
        info = {"rkhs_error": float(rkhs_sq_error(m, self.target_moments, self.order)), "u": u, "v": v,
                "swarm_rkhs_error": float(rkhs_sq_error(m_swarm, self.target_moments, self.order))}
        if self.n_population is not None:
            info["population_rkhs_error"] = float(rkhs_sq_error(m_pop, self.target_moments, self.order))
        if self.terminal_horizon:
            return obs, reward, truncated, False, info
        return obs, reward, False, truncated, info
