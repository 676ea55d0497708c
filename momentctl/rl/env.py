"""The moment-latent environment of paper Sec. IV-B as a :class:`gymnasium.Env`.

One episode is one pass of the paper's *episodic latent space--workspace interaction*:

1. ``reset`` draws a FRESH set of ``n_tracked`` robots from the task's swarm with the seeded
   generator (optionally the first ``n_tracked`` of an unobserved population of ``n_population``);
2. each ``step`` applies one broadcast input ``(u, v)`` to every robot for ``task.tau`` with the
   exact unicycle step (:func:`momentctl.simulate.unicycle_step`);
3. the agent observes the tracked robots' sample moments (eq. (4)) up to ``order`` and the
   normalized time, and is rewarded with ``-||m_hat(t) - m_F||_H^2`` (eq. (7));
4. after ``task.n_steps`` (paper: 200) steps the episode is *truncated* (a time limit).

Action repeat (``action_repeat = k``, default 1 = the paper)
    The agent decides every ``k`` simulator steps and the action is held (the last decision for
    the remaining ``n_steps mod k`` steps): ``ceil(n_steps / k)`` decisions per episode. A
    decision's reward is the SUM of its ``k`` per-step rewards, so an episode's undiscounted
    return is the same function of the inputs as with ``k = 1``. Budgets in
    :func:`~momentctl.rl.train.train_ppo` count simulator steps, not decisions.

Observation and action (:mod:`momentctl.latent`)
    The observation is :class:`~momentctl.latent.ObservationScaling`'s: the tracked robots' scaled
    moment errors, the optional identified-law and nominal-heading features, and ``t / T``. The
    action in ``[-1, 1]^2`` maps to ``(u, v)`` by :func:`~momentctl.latent.scale_actions`: absolute
    inputs, or with ``base_controls`` a residual on an open-loop plan (``residual="add"``: action 0
    replays it) or the law gate over two plans (``residual="plans"``).

Domain randomization (``randomize``, :mod:`momentctl.rl.randomization`)
    Each episode draws a beta law (for its robots and the infinite swarm the reward scores), a
    measurement-noise std (on the observed positions) and an actuation-noise std (per robot and step).

Reward
    ``r = -reward_scale * (||m_hat(t_{l+1}) - m_F||_H^2 - p sum_{|r|=2} m_hat_r(t_{l+1})^2)``: the RKHS
    error (:func:`momentctl.moments.rkhs_sq_error`) and the Remark-1 collision term (raw second
    moments; ``p = collision_penalty``, default 0). ``m_hat`` is the tracked robots' sample moments
    (the paper's); ``reward_on="population"``: the simulated population's; ``reward_on="swarm"``: the
    INFINITE swarm's exact moments under the same inputs (:meth:`momentctl.swarm.Swarm.quadrature`,
    ``swarm_nodes`` nodes stepped alongside) -- these two no longer pay the policy for fitting the 30
    robots it sees. ``info["swarm_rkhs_error"]`` always reports the infinite swarm's error.
    ``terminal_weight = w`` (default 0) adds ``w`` times the last step's cost to the last reward (a
    final-pattern objective like the OCP's). ``reward_scale="initial"`` (default) is
    ``1 / ||m0 - m_F||_H^2`` (exact initial moments): a step at the start costs about 1 on every task.

Log reward (``reward_transform="log"``)
    ``r = -log(reward_scale * cost)`` (floored at ``1e-12``): +log(10) per step for every tenfold
    reduction. A linear cost stops paying for precision once the error is a few per cent of the
    initial one; the log pays for each decade, and a swarm driven far away costs log-many units, not
    thousands, so returns stay light-tailed.

Potential-based reward (``potential_gamma = g``, default None = the running cost above)
    With ``Phi(s) = -reward_scale * cost(s)`` a decision from ``s`` to ``s'`` is rewarded
    ``g Phi(s') - Phi(s)``, plus ``terminal_weight * Phi(s_T)`` on the last one. Discounted by ``g``,
    an episode returns ``g^n (1 + terminal_weight / g) Phi(s_T) - Phi(s_0)``: the FINAL error alone,
    the OCP's objective (Ng, Harada & Russell 1999), paid out as progress at every decision, so early
    decisions get credit without a critic of the whole horizon. Set ``g`` to the learner's discount
    (:func:`~momentctl.rl.train.train_ppo` does).

Horizon (``terminal_horizon``, default False)
    The horizon is reported as truncation (SB3 bootstraps the critic's value of the last
    observation); ``True`` reports termination: the horizon is fixed and time is observed, so
    nothing follows the last step and bootstrapping only adds the critic's error at ``t = T``.
"""

from __future__ import annotations

import numbers
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .._validation import check_positive, check_positive_int
from ..controls import ControlSignal
from ..latent import RESIDUALS, ObservationScaling, decision_step, scale_actions
from ..moments import rkhs_sq_error, sample_moments
from ..simulate import unicycle_step
from ..tasks import Task
from ..tasks import get as get_task
from .curriculum import as_heading_curriculum
from .features import ObservationFeatures
from .randomization import as_randomization
from .state_features import as_state_spec

REWARD_ON = ("tracked", "population", "swarm")

__all__ = ["MomentLatentEnv", "REWARD_ON", "resolve_task", "resolve_reward_scale", "randomized_episode"]


def resolve_task(task: Task | str) -> Task:
    """A :class:`Task` from a task or a registered task name."""
    if isinstance(task, Task):
        return task
    if isinstance(task, str):
        return get_task(task)
    raise TypeError(f"task must be a momentctl.tasks.Task or a registered task name, got {type(task).__name__}")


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


def step_reward(
    m: np.ndarray, target: np.ndarray, order: int, reward_scale: float, collision_penalty: float
) -> np.ndarray:
    """Reward from moments ``(..., K)`` (see the module docstring), shape (...)."""
    cost = rkhs_sq_error(m, target, order)
    if collision_penalty > 0:
        # Remark 1: moments of total degree 2 sit at positions 2, 3, 4 of multi_indices order.
        cost = cost - collision_penalty * np.sum(m[..., 2:5] ** 2, axis=-1)
    return -reward_scale * cost


def _check_action(action) -> np.ndarray:
    """One normalized action of shape (2,) (a (3,) would silently drop a value; (1,) or a scalar cannot be one)."""
    try:
        a = np.asarray(action, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(
            f"action must be an array of shape (2,) (u, v in [-1, 1]), got {type(action).__name__}"
        ) from None
    if a.shape != (2,):
        raise ValueError(f"action must have shape (2,) (u, v in [-1, 1]), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {a.tolist()}")
    return a


def check_base_controls(base, task: Task):
    """``None`` or a ControlSignal on the task's grid, clipped to its bounds."""
    if base is None:
        return None
    if not isinstance(base, ControlSignal):
        raise TypeError(f"base_controls must be a ControlSignal, got {type(base).__name__}")
    if base.n_steps != task.n_steps or not np.allclose(base.times, task.times):
        raise ValueError(
            f"base_controls must be on the task's grid ({task.n_steps} steps of {task.tau}); "
            f"got {base.n_steps} steps (use ControlSignal.resample(task.times))"
        )
    return base.clipped(task.u_max, task.v_max)


def randomized_episode(randomize, swarm, ensemble, swarm_nodes: int, rng: np.random.Generator):
    """One episode's draw: ``(swarm with the drawn beta law, infinite-swarm node betas, meas std, act std)``."""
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
        Simulate this many robots, of which the first ``n_tracked`` are observed.
    reward_scale : float, "initial" or "episode", default "initial"
        Multiplier of the cost; ``"initial"`` is ``1 / ||m0 - m_F||_H^2``.
    collision_penalty : float, default 0.0
        Remark-1 coefficient ``p`` of ``sum_{|r|=2} m_r^2``.
    obs_clip : float, default 10.0
        Bound of the scaled moment features.
    reward_on : {"tracked", "population", "swarm"}, default "tracked"
        Whose moments the reward scores (module docstring); ``"population"`` needs ``n_population``.
    terminal_weight : float, default 0.0
        Extra weight of the final step's cost.
    swarm_nodes : int, default 16
        Quadrature nodes of the infinite-swarm moments.
    base_controls : ControlSignal, optional
        Make the action a residual on this signal (on the task's grid).
    render_mode : None
        No rendering is implemented.
    randomize : DomainRandomization, bool or dict, optional
        Domain randomization per episode (:mod:`momentctl.rl.randomization`). Default off.
    residual : {"add", "plans"}, default "add"
        How an action modifies ``base_controls`` (:func:`momentctl.latent.scale_actions`; ``"plans"``
        needs ``alt_controls``).
    action_repeat : int, default 1
        Simulator steps per decision, in ``[1, task.n_steps]``.
    reward_transform : {"linear", "log"}, default "linear"
        ``"log"`` rewards ``-log(reward_scale * cost)`` instead of ``-reward_scale * cost``.
    potential_gamma : float, optional
        Potential-based reward with this discount in ``(0, 1]``; default None, the paper's running cost.
    terminal_horizon : bool, default False
        Report the horizon as termination instead of truncation.
    observe_law : bool or "evidence", default False
        Also observe the identified-law features of an online beta filter run on the tracked robots
        (:class:`~momentctl.rl.features.ObservationFeatures`); ``"evidence"``: decided once, at
        :func:`momentctl.latent.decision_step`, by a test on the tracked sample, then held.
    observe_moments : bool, default True
        ``False`` drops the moment features (needs ``observe_law``).
    alt_controls : ControlSignal, optional
        The second plan of ``residual="plans"`` (on the task's grid).
    observe_heading : bool, default False
        Also observe the nominal heading (:class:`~momentctl.rl.features.HeadingFeature`); needs a
        fixed initial heading.
    heading_curriculum : HeadingCurriculum, dict, number or bool, optional
        Initial-heading offsets per episode (:class:`~momentctl.rl.curriculum.HeadingCurriculum`) at
        the training progress :attr:`curriculum_progress`; a training option (None: the task's heading).
    observe_state : str, dict or StateSpec, optional
        Observe the design swarm's beta-resolved state (:mod:`momentctl.rl.state_features`), e.g.
        ``"nodes+cv"``; cold policies only. Default None.

    Notes
    -----
    ``info`` holds ``"rkhs_error"`` (unscaled ``||m_hat - m_F||_H^2`` of the tracked robots),
    ``"swarm_rkhs_error"``, ``"u"``, ``"v"`` (applied inputs) and, with a population,
    ``"population_rkhs_error"``.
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
        base_controls: ControlSignal | None = None,
        render_mode: str | None = None,
        randomize=None,
        residual: str = "add",
        action_repeat: int = 1,
        reward_transform: str = "linear",
        potential_gamma: float | None = None,
        terminal_horizon: bool = False,
        observe_law: bool | str = False,
        observe_moments: bool = True,
        alt_controls: ControlSignal | None = None,
        observe_heading: bool = False,
        heading_curriculum=None,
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
        self._check_reward(
            reward_on, terminal_weight, potential_gamma, terminal_horizon, reward_transform, collision_penalty
        )
        self.base_controls = check_base_controls(base_controls, self.task)
        if residual not in RESIDUALS:
            raise ValueError(f"residual must be one of {RESIDUALS}, got {residual!r}")
        self.residual = residual
        self.action_repeat = check_positive_int(action_repeat, "action_repeat")
        if self.action_repeat > self.task.n_steps:
            raise ValueError(f"action_repeat must be in [1, n_steps={self.task.n_steps}], got {action_repeat}")
        self.alt_controls = check_base_controls(alt_controls, self.task)
        if (residual == "plans") != (self.alt_controls is not None) or (
            residual == "plans" and self.base_controls is None
        ):
            raise ValueError("residual='plans' needs base_controls and alt_controls (and alt_controls needs it)")
        self.ensemble = self.task.swarm.quadrature(check_positive_int(swarm_nodes, "swarm_nodes"))
        self.swarm_states = self.ensemble.states0.copy()
        self.swarm_nodes = int(swarm_nodes)
        self.randomize = as_randomization(randomize)
        if self.randomize is not None and (self.randomize.laws != "scaled-beta" or self.randomize.nominal_fraction):
            raise ValueError(
                "randomize: PPO draws a ScaledBeta law every episode (its quadrature shares the task's "
                "weights); pass laws='scaled-beta' and nominal_fraction=0"
            )
        self.swarm_beta = self.ensemble.beta
        self.measurement_noise = self.actuation_noise = 0.0
        if as_state_spec(observe_state) is not None and (self.base_controls is not None or randomize):
            raise ValueError(
                "observe_state is for cold policies: it cannot be combined with base_controls or randomize"
            )
        #: Observation options, as the trainer and the controller build them (one episode here).
        self.features = ObservationFeatures(
            self.task,
            ObservationScaling.for_task(self.task, order, obs_clip),
            1,
            observe_law=observe_law,
            observe_moments=observe_moments,
            observe_heading=observe_heading,
            observe_state=observe_state,
        )
        self.scaling = self.features.scaling
        self.order = self.scaling.order
        self.observe_law, self.observe_moments = bool(observe_law), bool(observe_moments)
        self.law_evidence = self.features.law_evidence
        self.observe_heading = bool(observe_heading)
        self.observe_state = self.features.spec
        # Held evidence features: a speed gain starts at the decision step and makes up for the steps before it.
        self.warp_from = decision_step(self.task) if self.law_evidence and residual == "plans" else None
        self.heading_curriculum = as_heading_curriculum(heading_curriculum)
        #: Training progress in [0, 1] at which the curriculum draws the next episodes' offsets.
        self.curriculum_progress = 0.0
        self.target_moments = self.task.target_moments(self.order)
        self.reward_scale = resolve_reward_scale(reward_scale, self.task, self.order)
        if self.collision_penalty > 0 and self.order < 2:
            raise ValueError(
                f"collision_penalty acts on the order-2 moments and needs order >= 2, got order {self.order}"
            )
        low, high = self.features.bounds()
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.states: np.ndarray | None = None
        self.beta: np.ndarray | None = None
        self.step_index = 0
        self._phi = 0.0

    def _check_reward(
        self, reward_on, terminal_weight, potential_gamma, terminal_horizon, reward_transform, collision_penalty
    ) -> None:
        if reward_on not in REWARD_ON:
            raise ValueError(f"reward_on must be one of {REWARD_ON}, got {reward_on!r}")
        if reward_on == "population" and self.n_population is None:
            raise ValueError("reward_on='population' needs n_population (the unobserved robots to score)")
        self.reward_on = reward_on
        tw = terminal_weight
        if isinstance(tw, bool) or not isinstance(tw, numbers.Real) or not np.isfinite(tw) or tw < 0:
            raise ValueError(f"terminal_weight must be a finite number >= 0, got {tw!r}")
        self.terminal_weight = float(tw)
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
        self.collision_penalty = check_collision_penalty(collision_penalty)

    # ------------------------------------------------------------------ helpers
    @property
    def n_decisions(self) -> int:
        """Decisions (agent steps) per episode: ``ceil(n_steps / action_repeat)``."""
        return -(-self.task.n_steps // self.action_repeat)

    @property
    def tracked_positions(self) -> np.ndarray:
        """Positions of the tracked robots, shape (n_tracked, 2)."""
        return self.states[: self.n_tracked, :2]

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
        self._phi = self._potential()
        pos = self.tracked_positions[None]
        self.features.reset(pos, float(heading_offset))
        return self.features.observe(pos, 0)[0]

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

    def _observed_positions(self) -> np.ndarray:
        """The tracked positions the policy sees ``(1, n_tracked, 2)`` (with measurement noise when randomized)."""
        pos = self.tracked_positions
        if self.randomize is not None:
            pos = pos + self.measurement_noise * self.np_random.standard_normal(pos.shape)
        return pos[None]

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        swarm = self.task.swarm
        if self.randomize is not None:
            swarm, self.swarm_beta, self.measurement_noise, self.actuation_noise = randomized_episode(
                self.randomize, swarm, self.ensemble, self.swarm_nodes, self.np_random
            )
        robots = swarm.sample(self.n_population or self.n_tracked, self.np_random)
        delta = 0.0
        if self.heading_curriculum is not None:
            delta = self.heading_curriculum.draw(self.np_random, self.curriculum_progress)
            robots.states[:, 2] += delta
        obs = self.set_robots(robots.states, robots.beta, delta)
        if self.randomize is not None:
            pos = self._observed_positions()
            self.features.reset(pos)
            obs = self.features.observe(pos, 0)[0]
        return obs, {}

    def step(self, action):
        if self.states is None:
            raise RuntimeError("call reset() before step()")
        if self.step_index >= self.task.n_steps:
            raise RuntimeError("episode is over (truncated at the horizon); call reset()")
        action = _check_action(action)
        reward = 0.0
        n_sub = min(self.action_repeat, self.task.n_steps - self.step_index)
        f = self.features
        for sub in range(n_sub):
            u, v = scale_actions(
                action,
                self.task.u_max,
                self.task.v_max,
                self.base_controls,
                self.step_index,
                self.residual,
                self.alt_controls,
                self.warp_from,
            )
            u, v = float(u), float(v)
            ui, vi = u, v
            if self.randomize is not None:
                eps = self.actuation_noise * self.np_random.standard_normal((2, self.states.shape[0]))
                ui, vi = u * (1 + eps[0]), v * (1 + eps[1])
            self.states = unicycle_step(self.states, self.beta, ui, vi, self.task.tau)
            self.swarm_states = unicycle_step(self.swarm_states, self.swarm_beta, u, v, self.task.tau)
            f.advance(np.array([u]), np.array([v]))
            self.step_index += 1
            if f.observes_law and sub < n_sub - 1:
                # The filter follows every simulator step, also those inside a held decision.
                f.filter(np.array([u]), np.array([v]), self._observed_positions())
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
        if self.randomize is None and not f.observes_law:
            obs = f.observe(self.tracked_positions[None], self.step_index, m[None])[0]
        else:
            pos = self._observed_positions()
            f.filter(np.array([u]), np.array([v]), pos)
            obs = f.observe(pos, self.step_index)[0]
        info = {
            "rkhs_error": float(rkhs_sq_error(m, self.target_moments, self.order)),
            "u": u,
            "v": v,
            "swarm_rkhs_error": float(rkhs_sq_error(m_swarm, self.target_moments, self.order)),
        }
        if self.n_population is not None:
            info["population_rkhs_error"] = float(rkhs_sq_error(m_pop, self.target_moments, self.order))
        if self.terminal_horizon:
            return obs, reward, truncated, False, info
        return obs, reward, False, truncated, info
