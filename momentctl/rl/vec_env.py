"""Many moment-latent environments stepped in ONE numpy call (a stable-baselines3 VecEnv).

The robots of all environments are one array of shape ``(n_envs, n_robots, 3)``; a step is
one :func:`momentctl.simulate.unicycle_step` with per-environment inputs of shape
``(n_envs, 1)`` and one batched :func:`momentctl.moments.sample_moments`. Environment ``i``
is the same as a :class:`~momentctl.rl.env.MomentLatentEnv` seeded with ``seed + i`` (the
SB3 convention): it draws the same tracked sets, episode after episode, and produces the same
observations and rewards (up to float32 rounding of the observation, identical in practice).

With ``action_repeat = k`` one VecEnv step is one decision: ``k`` simulator steps (unicycle
steps only; the moments are computed where the reward needs them and after the last step).

Every environment has the same horizon, so all of them end their episodes on the same step;
they are then reset automatically (each from its own generator) and the last observation of
the finished episode is returned in ``infos[i]["terminal_observation"]`` with
``infos[i]["TimeLimit.truncated"] = True``, as SB3 expects.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from .._validation import check_positive_int
from ..latent import scale_actions
from ..moments import rkhs_sq_error, sample_moments
from ..simulate import unicycle_step
from ..tasks import Task
from .env import MomentLatentEnv, randomized_episode
from .features import ObservationFeatures

__all__ = ["MomentLatentVecEnv"]

#: The per-environment arrays a checkpoint stores (robots, the infinite swarm's nodes, the episodes' noise).
_STATE_ARRAYS = ("states", "beta", "swarm_states", "swarm_beta", "measurement_noise", "actuation_noise")


class MomentLatentVecEnv(VecEnv):
    """Batched :class:`~momentctl.rl.env.MomentLatentEnv` (all keyword arguments are the env's).

    Parameters
    ----------
    task : Task or str
    n_envs : int, default 16
        Number of parallel environments (tracked sets per batch).
    seed : int, optional
        Environment ``i`` is seeded with ``seed + i`` at the first reset (like
        :meth:`VecEnv.seed`); without a seed, fresh OS entropy.
    **env_kwargs
        The options of :class:`~momentctl.rl.env.MomentLatentEnv` (``n_tracked``, ``order``,
        ``reward_on``, ``base_controls``, ``residual``, ``randomize``, ``observe_law``, ...); the
        observation options are batched over the ``n_envs`` episodes
        (:class:`~momentctl.rl.features.ObservationFeatures`).
    """

    def __init__(
        self, task: Task | str = "circle-to-circle", n_envs: int = 16, seed: int | None = None, **env_kwargs: Any
    ):
        n_envs = check_positive_int(n_envs, "n_envs")
        # One template env validates the arguments and holds the spaces, scaling and reward.
        self.template = MomentLatentEnv(task, **env_kwargs)
        self.render_mode = None
        super().__init__(n_envs, self.template.observation_space, self.template.action_space)
        t = self.template
        self.task, self.n_tracked, self.order = t.task, t.n_tracked, t.order
        self.n_robots = t.n_population or t.n_tracked
        self.features = ObservationFeatures(
            self.task,
            t.features.scaling,
            n_envs,
            observe_law="evidence" if t.law_evidence else t.observe_law,
            observe_moments=t.observe_moments,
            observe_heading=t.observe_heading,
            observe_state=t.observe_state,
        )
        self.scaling = t.scaling
        self._rngs: list[np.random.Generator] = [None] * n_envs  # type: ignore[list-item]
        self.states = np.zeros((n_envs, self.n_robots, 3))
        self.beta = np.ones((n_envs, self.n_robots))
        self.ensemble = t.ensemble
        self.swarm_states = np.broadcast_to(t.ensemble.states0, (n_envs,) + t.ensemble.states0.shape).copy()
        self.randomize = t.randomize
        self.swarm_beta = np.broadcast_to(t.ensemble.beta, (n_envs,) + t.ensemble.beta.shape).copy()
        self.measurement_noise = np.zeros(n_envs)
        self.actuation_noise = np.zeros(n_envs)
        self.step_index = 0
        self._actions: np.ndarray | None = None
        self._returns = np.zeros(n_envs)
        self._phi = np.zeros(n_envs)  # potential of the current states (potential-based reward)
        self.heading_curriculum = t.heading_curriculum
        #: Training progress in [0, 1] of the curriculum's next draws (the trainer sets it per rollout).
        self.curriculum_progress = 0.0
        if seed is not None:
            self.seed(seed)

    # ------------------------------------------------------------------ episodes
    def _draw(self, i: int) -> None:
        swarm = self.task.swarm
        if self.randomize is not None:
            swarm, self.swarm_beta[i], self.measurement_noise[i], self.actuation_noise[i] = randomized_episode(
                self.randomize, swarm, self.ensemble, self.template.swarm_nodes, self._rngs[i]
            )
        robots = swarm.sample(self.n_robots, self._rngs[i])
        self.states[i] = robots.states
        self.beta[i] = robots.beta
        self.swarm_states[i] = self.ensemble.states0
        self.features.offset[i] = 0.0
        if self.heading_curriculum is not None:
            # Drawn after the robots, from the same generator as a single env's reset.
            delta = self.heading_curriculum.draw(self._rngs[i], self.curriculum_progress)
            self.states[i, :, 2] += delta
            self.swarm_states[i, :, 2] += delta
            self.features.offset[i] = delta

    def _reward_moments(self) -> np.ndarray:
        t = self.template
        if t.reward_on == "swarm":
            return self.ensemble.moments(self.swarm_states[..., :2], self.order)
        if t.reward_on == "population":
            return sample_moments(self.states[..., :2], self.order)
        return sample_moments(self.states[:, : self.n_tracked, :2], self.order)

    def _potential(self) -> np.ndarray:
        t = self.template
        if t.potential_gamma is None:
            return np.zeros(self.num_envs)
        return t.reward_of(self._reward_moments())

    def _observed_positions(self) -> np.ndarray:
        """The tracked positions the policies see ``(n_envs, n_tracked, 2)`` (noisy when randomized)."""
        pos = self.states[:, : self.n_tracked, :2]
        if self.randomize is not None:
            # Each environment's noise from its own generator (the order of a single env's draws).
            noise = np.stack([r.standard_normal((self.n_tracked, 2)) for r in self._rngs])
            pos = pos + self.measurement_noise[:, None, None] * noise
        return pos

    def _start(self) -> np.ndarray:
        """Observations at the episodes' start (the filter and the design state start from what is seen now)."""
        pos = self._observed_positions()
        self.features.reset(pos)
        self._last_obs = self.features.observe(pos, self.step_index)
        return self._last_obs

    def set_robots(self, states: np.ndarray, beta: np.ndarray) -> np.ndarray:
        """Start all environments from given robots ``(n_envs, n, 3)``, ``(n_envs, n)``; returns observations."""
        states = np.array(states, dtype=float)
        beta = np.array(beta, dtype=float)
        if states.shape != self.states.shape or beta.shape != self.beta.shape:
            raise ValueError(
                f"states/beta must have shapes {self.states.shape}/{self.beta.shape}, got {states.shape}/{beta.shape}"
            )
        self.states, self.beta, self.step_index = states, beta, 0
        self.swarm_states[:] = self.ensemble.states0
        self.features.offset[:] = 0.0
        self._phi = self._potential()
        return self._start()

    def reset(self) -> np.ndarray:
        for i in range(self.num_envs):
            if self._seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(self._seeds[i])
            self._draw(i)
        self._reset_seeds()
        self._reset_options()
        self.step_index = 0
        self._returns[:] = 0.0
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._phi = self._potential()
        return self._start()

    # ------------------------------------------------------------------ stepping
    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def _simulate(self, actions: np.ndarray):
        """The decision's simulator steps; returns ``(rewards, u, v, m, m_pop, m_swarm)`` (moments after the last)."""
        t, f = self.template, self.features
        rewards = np.zeros(self.num_envs)
        # Action repeat: the decision is held for up to k simulator steps, their rewards summed.
        n_sub = min(t.action_repeat, self.task.n_steps - self.step_index)
        for sub in range(n_sub):
            u, v = scale_actions(
                actions,
                self.task.u_max,
                self.task.v_max,
                t.base_controls,
                self.step_index,
                t.residual,
                t.alt_controls,
                t.warp_from,
            )
            ui, vi = u[:, None], v[:, None]
            if self.randomize is not None:
                eps = self.actuation_noise[:, None, None] * np.stack(
                    [r.standard_normal((2, self.n_robots)) for r in self._rngs]
                )
                ui, vi = ui * (1 + eps[:, 0]), vi * (1 + eps[:, 1])
            self.states = unicycle_step(self.states, self.beta, ui, vi, self.task.tau)
            self.swarm_states = unicycle_step(self.swarm_states, self.swarm_beta, u[:, None], v[:, None], self.task.tau)
            f.advance(u, v)
            self.step_index += 1
            if f.observes_law and sub < n_sub - 1:
                f.filter(u, v, self._observed_positions())  # the filter follows every simulator step
            done = self.step_index >= self.task.n_steps
            # Only the moments the reward needs at intermediate steps; all of them after the last.
            running = t.potential_gamma is None  # a running cost needs the moments of every step
            last = done or self.step_index % t.action_repeat == 0
            m = m_pop = m_swarm = None
            if (running and t.reward_on == "tracked") or last:
                m = sample_moments(self.states[:, : self.n_tracked, :2], self.order)
            if t.n_population is not None and ((running and t.reward_on == "population") or last):
                m_pop = sample_moments(self.states[..., :2], self.order)
            if (running and t.reward_on == "swarm") or last:
                m_swarm = self.ensemble.moments(self.swarm_states[..., :2], self.order)
            if running:
                m_rew = {"tracked": m, "population": m_pop, "swarm": m_swarm}[t.reward_on]
                weight = 1.0 + t.terminal_weight if done else 1.0
                rewards += weight * t.reward_of(m_rew)
        if t.potential_gamma is not None:
            m_rew = {"tracked": m, "population": m_pop, "swarm": m_swarm}[t.reward_on]
            phi = t.reward_of(m_rew)
            rewards = t.potential_gamma * phi - self._phi + (t.terminal_weight * phi if done else 0.0)
            self._phi = phi
        return rewards, u, v, m, m if m_pop is None else m_pop, m_swarm

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_async must be called before step_wait")
        t, f = self.template, self.features
        if self._rngs[0] is None:
            raise RuntimeError("call reset() before step()")
        actions = self._actions.reshape(self.num_envs, 2)
        self._actions = None
        rewards, u, v, m, m_pop, m_swarm = self._simulate(actions)
        rewards = rewards.astype(np.float32)
        done = self.step_index >= self.task.n_steps
        if self.randomize is None and not f.observes_law:
            obs = f.observe(self.states[:, : self.n_tracked, :2], self.step_index, m)
        else:
            pos = self._observed_positions()
            f.filter(u, v, pos)
            obs = f.observe(pos, self.step_index)
        self._last_obs = obs
        self._returns += rewards
        errors = rkhs_sq_error(m, t.target_moments, self.order)
        sw_errors = rkhs_sq_error(m_swarm, t.target_moments, self.order)
        infos: list[dict] = [
            {"rkhs_error": float(e), "u": float(a), "v": float(b), "swarm_rkhs_error": float(es)}
            for e, a, b, es in zip(errors, u, v, sw_errors)
        ]
        if t.n_population is not None:
            for info, e in zip(infos, rkhs_sq_error(m_pop, t.target_moments, self.order)):
                info["population_rkhs_error"] = float(e)
        dones = np.full(self.num_envs, done)
        if done:
            for i in range(self.num_envs):
                infos[i]["terminal_observation"] = obs[i]
                # A time limit (SB3 bootstraps the last observation's value) unless the horizon is terminal.
                infos[i]["TimeLimit.truncated"] = not t.terminal_horizon
                # What SB3's Monitor wrapper would add (episode statistics for the logger).
                infos[i]["episode"] = {"r": float(self._returns[i]), "l": self.step_index, "t": 0.0}
                self._draw(i)
            self.step_index = 0
            self._returns[:] = 0.0
            self._phi = self._potential()
            obs = self._start()
        return obs, rewards, dones, infos

    # ------------------------------------------------------------------ VecEnv plumbing
    def close(self) -> None:
        pass

    def _indices(self, indices: VecEnvIndices) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        # Every sub-environment shares the template's configuration.
        if attr_name == "render_mode":
            return [None for _ in self._indices(indices)]
        return [getattr(self.template, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError("MomentLatentVecEnv sub-environments share one configuration; build a new VecEnv instead")

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        raise AttributeError("MomentLatentVecEnv has no per-environment objects to call methods on")

    def env_is_wrapped(self, wrapper_class, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self):
        raise NotImplementedError("MomentLatentVecEnv does not render")

    # Generator state, for checkpoints that resume bit-for-bit.
    def get_state(self) -> dict:
        return {
            "rng": [r.bit_generator.state if r is not None else None for r in self._rngs],
            **{k: getattr(self, k).tolist() for k in _STATE_ARRAYS},
            "step_index": self.step_index,
            "returns": self._returns.tolist(),
            # A noisy observation cannot be recomputed without drawing again: store it.
            "last_obs": self._last_obs.tolist(),
            "curriculum_progress": self.curriculum_progress,
            # The filter's state is rebuilt by replaying what it saw since the episodes began.
            "features": self.features.get_state(),
        }

    def set_state(self, state: dict) -> np.ndarray:
        for i, s in enumerate(state["rng"]):
            if s is not None:
                self._rngs[i] = np.random.Generator(np.random.PCG64())
                self._rngs[i].bit_generator.state = s
        for k in _STATE_ARRAYS:
            setattr(self, k, np.array(state[k], dtype=float))
        self.step_index = int(state["step_index"])
        self._returns = np.array(state["returns"], dtype=float)
        self.curriculum_progress = float(state["curriculum_progress"])
        self._phi = self._potential()  # a function of the states
        self.features.set_state(state["features"])
        self._last_obs = np.array(state["last_obs"], dtype=np.float32)
        return self._last_obs
