"""Beta-resolved state features of the design swarm for cold PPO (the cold default's observation).

Why (benchmarks/results/rl.md, "Cold default: state features of the design swarm"): under the
independent reading a robot with factor ``beta`` ends at ``z0 + beta D(beta)``, ``D(beta) = int v
e^{i(theta0 + beta U)} dt``, ``U`` the integral of the broadcast turn rate. A straight drive spreads
the swarm along the drive by ``std(beta) |dz/dbeta|``, which the OCP cancels by turning; the moments
of the positions do not show it (they are not a Markov state of the task). These features do:

``features="nodes"``
    The design swarm's state on ``G`` quadrature nodes ``beta_g`` of the design law: per node the
    displacement ``d_g = beta_g D(beta_g)`` over the task's centroid distance ``L`` and the heading
    ``(cos, sin)(theta0 + beta_g U)``: ``4 G`` features, an exact Markov state of the design swarm.
``features="sensitivity"``
    Its summary: ``E[d]`` (2), the beta sensitivity ``S = Cov(d, beta) / Var(beta)`` (2; 0 when the
    spread along beta is cancelled), both over ``L``, and the nominal heading (2): 6 features.

Both follow from the inputs broadcast and the task's design law and fixed initial heading only (a
policy on them ALONE is open loop). The moment block beside them (``moments=``) decides whether the
policy sees the robots: ``"none"`` (open loop), ``"prediction"`` (the design swarm's predicted
moments; open loop), ``"tracked"`` (the tracked robots' sample moments) or ``"cv"`` (those de-noised
by a control variate: ``m_hat - m_same + m_pred``, ``m_same`` the moments the SAME tracked robots
would have under the design prediction from their own step-0 positions, ``m_pred`` the infinite
design swarm's; unbiased, and only the sampling noise of the robots' betas is left).
``"prediction"`` and ``"cv"`` convolve with the initial pattern's exact moments (the independent
reading); every option needs a fixed initial heading.

Env option: ``env_kwargs={"observe_state": "sensitivity+cv"}`` (``"FEATURES"`` alone: ``moments="none"``)
or ``{"features": ..., "moments": ..., "nodes": G}``. Observation layout: ``[moment block (K, if any),
state features, time]``.
"""

from __future__ import annotations

import numbers
from dataclasses import asdict, dataclass

import numpy as np

from ..distributions import Fixed
from ..moments import convolve_moments, sample_moments, weighted_moments
from ..simulate import unicycle_step
from ..tasks import Task

__all__ = ["StateSpec", "StateTracker", "as_state_spec", "STATE_FEATURES", "STATE_MOMENTS"]

STATE_FEATURES = ("nodes", "sensitivity")
STATE_MOMENTS = ("none", "prediction", "tracked", "cv")


@dataclass(frozen=True)
class StateSpec:
    """What the policy observes (see the module docstring).

    Attributes
    ----------
    features : {"nodes", "sensitivity"}
        The beta-resolved node state (``4 nodes`` features) or its summary (6 features).
    moments : {"none", "prediction", "tracked", "cv"}, default "none"
        The moment block beside them; ``"tracked"`` and ``"cv"`` make the policy a feedback policy.
    nodes : int, default 8
        Gauss quadrature nodes ``G`` over the design beta law, in [2, 64].
    """

    features: str
    moments: str = "none"
    nodes: int = 8

    def __post_init__(self):
        if self.features not in STATE_FEATURES:
            raise ValueError(f"observe_state features must be one of {STATE_FEATURES}, got {self.features!r}")
        if self.moments not in STATE_MOMENTS:
            raise ValueError(f"observe_state moments must be one of {STATE_MOMENTS}, got {self.moments!r}")
        n = self.nodes
        if isinstance(n, bool) or not isinstance(n, numbers.Integral) or not 2 <= n <= 64:
            raise ValueError(f"observe_state nodes must be an integer in [2, 64], got {n!r}")

    @property
    def feedback(self) -> bool:
        """Whether the observation depends on the tracked robots (else the policy is open loop)."""
        return self.moments in ("tracked", "cv")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> StateSpec:
        return cls(str(d["features"]), str(d.get("moments", "none")), int(d.get("nodes", 8)))


def as_state_spec(spec) -> StateSpec | None:
    """``None``/``False`` -> None; ``"sensitivity"``, ``"nodes+cv"``, a dict or a :class:`StateSpec` -> the spec."""
    if spec is None or spec is False:
        return None
    if isinstance(spec, StateSpec):
        return spec
    if isinstance(spec, str):
        feats, _, moms = spec.partition("+")
        return StateSpec(feats, moms or "none")
    if isinstance(spec, dict):
        unknown = set(spec) - {"features", "moments", "nodes"}
        if unknown or "features" not in spec:
            raise ValueError(
                f"observe_state dict needs 'features' and may have 'moments', 'nodes'; got keys {sorted(spec)}"
            )
        return StateSpec(spec["features"], spec.get("moments", "none"), spec.get("nodes", 8))
    raise ValueError(
        f"observe_state must be None, a string such as 'sensitivity+cv', a dict or a StateSpec, got {spec!r}"
    )


class StateTracker:
    """The node state of ``n`` episodes at once, stepped under their broadcast inputs.

    Parameters
    ----------
    spec : StateSpec
    task : Task
        Needs a fixed initial heading; ``"prediction"`` / ``"cv"`` need the independent reading.
    n : int, default 1
        Episodes (environments) tracked in parallel.
    """

    def __init__(self, spec: StateSpec, task: Task, n: int = 1):
        if not isinstance(task.swarm.heading, Fixed):
            raise ValueError(
                f"observe_state needs a fixed initial heading, task {task.name!r} has {task.swarm.heading!r}"
            )
        if spec.moments in ("prediction", "cv") and task.swarm.coupling != "independent":
            raise ValueError(
                f"observe_state moments={spec.moments!r} convolves with the initial pattern (the independent "
                f"reading); task {task.name!r} has coupling {task.swarm.coupling!r}: use 'none' or 'tracked'"
            )
        self.spec, self.task, self.n = spec, task, int(n)
        self.order = task.order
        self.beta, self.weights = (np.asarray(a, dtype=float) for a in task.swarm.beta.quadrature(spec.nodes))
        self.theta0 = float(task.swarm.heading.value)
        self.mu = float(np.sum(self.weights * self.beta))
        self.var = float(np.sum(self.weights * (self.beta - self.mu) ** 2))
        c0 = task.initial_moments(1)
        cF = task.target_moments(1)
        # The length the swarm has to travel: displacements and sensitivities are O(1) at the end.
        self.length = max(float(np.hypot(*(np.asarray(cF) - np.asarray(c0)))), 0.1)
        self._initial_moments = task.swarm.initial.moments(self.order) if spec.moments in ("prediction", "cv") else None
        self.reset()

    @property
    def n_features(self) -> int:
        return 4 * self.spec.nodes if self.spec.features == "nodes" else 6

    def reset(self, tracked0: np.ndarray | None = None, offset=0.0) -> None:
        """Start every episode: nodes at the origin with heading ``theta0 + offset``; ``tracked0`` ``(n, n_tracked, 2)``
        the tracked robots' initial positions (``moments="cv"`` needs them); ``offset`` (scalar or (n,)) a training
        episode's initial-heading offset (:class:`~momentctl.rl.curriculum.HeadingCurriculum`; 0 in closed loop)."""
        self.offset = np.broadcast_to(np.asarray(offset, dtype=float), (self.n,)).copy()
        self.states = np.zeros((self.n, self.spec.nodes, 3))
        self.states[..., 2] = self.theta0 + self.offset[:, None]
        self.turn = np.zeros(self.n)  # U = sum u tau (a node with factor beta has turned beta U)
        self.tracked0 = None
        if self.spec.moments == "cv" and tracked0 is not None:
            self.tracked0 = np.array(tracked0, dtype=float).reshape(self.n, -1, 2)

    def step(self, u, v, tau: float) -> None:
        """One simulator step of inputs ``u``, ``v`` (scalars or shape (n,))."""
        u = np.broadcast_to(np.asarray(u, dtype=float), (self.n,))[:, None]
        v = np.broadcast_to(np.asarray(v, dtype=float), (self.n,))[:, None]
        self.states = unicycle_step(self.states, self.beta, u, v, tau)
        self.turn = self.turn + u[:, 0] * tau

    def get_state(self) -> dict:
        return {
            "states": self.states.tolist(),
            "turn": self.turn.tolist(),
            "offset": self.offset.tolist(),
            "tracked0": None if self.tracked0 is None else self.tracked0.tolist(),
        }

    def set_state(self, d: dict) -> None:
        self.states = np.array(d["states"], dtype=float)
        self.turn = np.array(d["turn"], dtype=float)
        self.offset = np.array(d["offset"], dtype=float)
        self.tracked0 = None if d.get("tracked0") is None else np.array(d["tracked0"], dtype=float)

    # ------------------------------------------------------------------ features
    @property
    def displacements(self) -> np.ndarray:
        """Node displacements ``d_g`` (n, G, 2) (the nodes start at the origin)."""
        return self.states[..., :2]

    def mean_displacement(self) -> np.ndarray:
        """``E[d]`` over the design law, (n, 2)."""
        return np.einsum("g,ngk->nk", self.weights, self.displacements)

    def sensitivity(self) -> np.ndarray:
        """``S = Cov(d, beta) / Var(beta)`` (n, 2): the first-order change of the displacement with beta."""
        return np.einsum("g,ngk->nk", self.weights * (self.beta - self.mu), self.displacements) / self.var

    def features(self) -> np.ndarray:
        """State features ``(n, n_features)`` (see the module docstring)."""
        if self.spec.features == "nodes":
            th = self.states[..., 2]
            d = self.displacements / self.length
            return np.concatenate([d[..., 0], d[..., 1], np.cos(th), np.sin(th)], axis=-1)
        h = self.theta0 + self.offset + self.mu * self.turn
        return np.concatenate(
            [
                self.mean_displacement() / self.length,
                self.sensitivity() / self.length,
                np.stack([np.cos(h), np.sin(h)], axis=-1),
            ],
            axis=-1,
        )

    def predicted_moments(self) -> np.ndarray:
        """The infinite design swarm's moments (n, K) on the G nodes (independent reading)."""
        return convolve_moments(
            self._initial_moments, weighted_moments(self.displacements, self.weights, self.order), self.order
        )

    def same_robots_moments(self) -> np.ndarray:
        """``(1/n_t) sum_i E_beta[phi(z0_i + d(beta))]``, (n, K): the tracked robots' expected moments given their start."""
        z = self.tracked0[:, :, None, :] + self.displacements[:, None, :, :]  # (n, n_t, G, 2)
        n_t = z.shape[1]
        w = np.tile(self.weights, n_t) / n_t
        return weighted_moments(z.reshape(self.n, n_t * self.spec.nodes, 2), w, self.order)

    def moment_block(self, tracked: np.ndarray | None) -> np.ndarray | None:
        """Moments ``(n, K)`` of the observation's moment block for tracked positions ``(n, n_t, 2)``; None for "none"."""
        mode = self.spec.moments
        if mode == "none":
            return None
        if mode == "prediction":
            return self.predicted_moments()
        m = sample_moments(np.asarray(tracked, dtype=float).reshape(self.n, -1, 2), self.order)
        if mode == "tracked":
            return m
        if self.tracked0 is None:
            raise ValueError("observe_state moments='cv' needs the tracked robots' initial positions (reset(tracked0))")
        return m - self.same_robots_moments() + self.predicted_moments()

    def observe(self, scaling, tracked: np.ndarray | None, step) -> np.ndarray:
        """The observation ``(n, D)`` (float32) at ``step`` from the tracked positions ``(n, n_t, 2)``."""
        m = self.moment_block(tracked)
        K = scaling.n_moments
        base = scaling.observe_moments(np.zeros((self.n, K)) if m is None else m, step)
        f = np.clip(self.features(), -scaling.obs_clip, scaling.obs_clip).astype(np.float32)
        head = [] if m is None else [base[:, :K]]
        return np.concatenate(head + [f, base[:, K:]], axis=-1).astype(np.float32)

    def observation_bounds(
        self, low: np.ndarray, high: np.ndarray, K: int, clip: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Observation-space bounds from the moment observation's ``low``/``high`` (moments first, then time)."""
        c = np.full(self.n_features, clip, dtype=np.float32)
        head = self.spec.moments != "none"
        lo = np.concatenate(([low[:K]] if head else []) + [-c, low[K:]])
        hi = np.concatenate(([high[:K]] if head else []) + [c, high[K:]])
        return lo.astype(np.float32), hi.astype(np.float32)
