"""Warm start of moment-latent PPO from an open-loop OCP solution.

1. :func:`ocp_rollouts` replays the OCP's broadcast signal on many freshly drawn tracked
   sets (one batched :class:`~momentctl.rl.vec_env.MomentLatentVecEnv` pass) and records, at
   every step, the observation the policy would see, the OCP's action there (normalized to
   [-1, 1]^2) and the discounted return that follows.
2. :func:`behaviour_clone` fits the actor's MEAN action to the OCP actions (mean squared
   error) and the critic to the returns, so PPO starts from a policy that reproduces the OCP
   and a critic that already knows its values (an untrained critic gives garbage advantages
   that wreck a cloned actor in the first PPO updates).

The critic targets match what PPO bootstraps at the truncated horizon: the return inside
the horizon plus ``gamma^(N - l) r_{N-1} / (1 - gamma)`` (the final step's cost held forever),
because SB3 adds ``gamma V(terminal observation)`` at a time-limit truncation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch as th
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from tqdm.auto import tqdm

from .._validation import check_positive_int
from ..controls import ControlSignal
from ..tasks import Task
from .vec_env import MomentLatentVecEnv

__all__ = ["Demonstrations", "as_control_signal", "ocp_rollouts", "behaviour_clone", "discounted_returns"]


@dataclass(frozen=True)
class Demonstrations:
    """OCP rollouts on ``S`` tracked sets of ``N`` steps.

    Attributes
    ----------
    obs : ndarray, float32, shape (S, N, D)
        Observation before each step.
    actions : ndarray, float32, shape (S, N, 2)
        The OCP's normalized action at each step (same for every set: it is open loop).
    rewards : ndarray, shape (S, N)
    returns : ndarray, shape (S, N)
        Critic targets (see the module docstring).
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    returns: np.ndarray

    @property
    def n_samples(self) -> int:
        return self.obs.shape[0] * self.obs.shape[1]

    def flat(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(obs (S N, D), actions (S N, 2), returns (S N,))``."""
        d = self.obs.shape[-1]
        return self.obs.reshape(-1, d), self.actions.reshape(-1, 2), self.returns.reshape(-1).astype(np.float32)


def as_control_signal(warm_start, task: Task) -> ControlSignal:
    """A ControlSignal on ``task.times`` from a ControlSignal or an object with ``.controls`` (OCPSolution)."""
    signal = warm_start
    if not isinstance(signal, ControlSignal) and hasattr(signal, "controls"):
        signal = signal.controls
    if not isinstance(signal, ControlSignal):
        raise TypeError(
            f"warm_start must be a ControlSignal or have a .controls ControlSignal (e.g. an OCPSolution), "
            f"got {type(warm_start).__name__}"
        )
    if signal.n_steps != task.n_steps or not np.allclose(signal.times, task.times):
        signal = signal.resample(task.times)
    return signal


def discounted_returns(rewards: np.ndarray, gamma: float, terminal_weight: float = 0.0) -> np.ndarray:
    """Critic targets from rewards ``(S, N)`` with the truncation tail; shape (S, N).

    The tail holds the last step's RUNNING cost (its reward without the terminal weight) forever.
    """
    S, N = rewards.shape
    out = np.empty_like(rewards, dtype=float)
    g = rewards[:, -1] / (1.0 + terminal_weight) / (1.0 - gamma) if gamma < 1 else np.zeros(S)
    for l in range(N - 1, -1, -1):  # a loop over time steps, not robots
        g = rewards[:, l] + gamma * g
        out[:, l] = g
    return out


def ocp_rollouts(
    task: Task,
    signal: ControlSignal,
    n_sets: int = 256,
    *,
    seed: int = 0,
    gamma: float = 0.995,
    action_noise: float = 0.0,
    policy=None,
    **env_kwargs,
) -> Demonstrations:
    """Run ``n_sets`` fresh tracked sets and label every visited observation with the OCP's action.

    By default the OCP signal itself is executed; with ``action_noise`` the OCP's action plus
    Gaussian noise (the data then cover a neighbourhood of the OCP trajectories); with ``policy``
    that policy (one DAgger round: the critic of a start is fitted on the rollouts of the policy
    PPO starts from). The labels stay the OCP's.

    Parameters
    ----------
    task : Task
    signal : ControlSignal
        Open-loop inputs on ``task.times`` (see :func:`as_control_signal`).
    n_sets : int, default 256
        Tracked sets (episodes); environment ``i`` is seeded ``seed + i``.
    seed : int, default 0
    gamma : float, default 0.995
        Discount of the critic targets.
    action_noise : float, default 0
        Std of the noise added to executed actions (normalized units).
    policy : callable, optional
        Observations ``(S, D)`` -> normalized actions ``(S, 2)``, executed instead of the OCP.
    **env_kwargs
        ``n_tracked``, ``order``, ... of :class:`~momentctl.rl.env.MomentLatentEnv`.

    Returns
    -------
    Demonstrations
        Rewards and returns are those of the executed actions.
    """
    n_sets = check_positive_int(n_sets, "n_sets")
    env = MomentLatentVecEnv(task, n_envs=n_sets, seed=seed, **env_kwargs)
    N = task.n_steps
    if signal.n_steps != N:
        raise ValueError(f"signal has {signal.n_steps} steps, task {task.name!r} needs {N}")
    acts = np.clip(np.stack([signal.u / task.u_max, signal.v / task.v_max], axis=1), -1.0, 1.0).astype(np.float32)
    obs = env.reset()
    all_obs = np.empty((n_sets, N, obs.shape[1]), dtype=np.float32)
    rewards = np.empty((n_sets, N))
    noise_rng = np.random.default_rng([seed, 1])
    for l in range(N):
        all_obs[:, l] = obs
        if policy is not None:
            executed = policy(obs)
        else:
            executed = np.broadcast_to(acts[l], (n_sets, 2))
            if action_noise > 0:
                executed = executed + action_noise * noise_rng.standard_normal((n_sets, 2))
        obs, r, _, _ = env.step(executed)
        rewards[:, l] = r
    actions = np.broadcast_to(acts, (n_sets, N, 2)).copy()
    return Demonstrations(all_obs, actions, rewards, discounted_returns(rewards, gamma, env.template.terminal_weight))


def policy_mean_action(policy):
    """``obs -> mean action`` of an SB3 actor-critic policy without building its distribution: the same
    operations as ``policy.get_distribution(obs).distribution.mean`` (bit-identical values and gradients),
    which the cloning steps call tens of thousands of times."""
    if type(policy).get_distribution is not ActorCriticPolicy.get_distribution or not isinstance(
        policy.action_dist, DiagGaussianDistribution
    ):
        return lambda o: policy.get_distribution(o).distribution.mean

    def mean_action(o):
        # What ActorCriticPolicy.get_distribution computes before wrapping the mean in a Normal.
        features = BasePolicy.extract_features(policy, o, policy.pi_features_extractor)
        return policy.action_net(policy.mlp_extractor.forward_actor(features))

    return mean_action


def behaviour_clone(
    model,
    demos: Demonstrations,
    *,
    epochs: int = 30,
    batch_size: int = 512,
    learning_rate: float = 1e-3,
    critic: bool = True,
    actor: bool = True,
    seed: int = 0,
    progress_bar: bool = False,
) -> dict:
    """Fit the actor's mean action to the OCP actions and (optionally) the critic to the returns.

    Parameters
    ----------
    model : stable_baselines3.PPO
        Model whose ``policy`` is trained in place (its PPO optimizer is not touched).
    demos : Demonstrations
    epochs : int, default 30
        Passes over the data.
    batch_size : int, default 512
    learning_rate : float, default 1e-3
        Adam step size of the cloning optimizer.
    critic : bool, default True
        Also fit the value network (its output bias is first set to the mean return, so the
        fit does not spend its steps on the offset).
    actor : bool, default True
        Fit the actor (``False``: critic only).
    seed : int, default 0
        Shuffling seed.
    progress_bar : bool, default False

    Returns
    -------
    dict
        ``actor_mse`` and ``critic_mse`` after the last epoch (on the whole data set) and
        ``actor_mse_start``.
    """
    policy = model.policy
    obs, acts, rets = demos.flat()
    obs_t = th.as_tensor(obs)
    acts_t = th.as_tensor(acts)
    rets_t = th.as_tensor(rets)
    params = list(policy.parameters())
    # foreach: the same Adam arithmetic per tensor (bit-identical, tested) with less Python per step.
    opt = th.optim.Adam(params, lr=learning_rate, foreach=True)
    rng = np.random.default_rng(seed)
    mean_action = policy_mean_action(policy)

    def full_losses():
        with th.no_grad():
            a = float(th.mean((mean_action(obs_t) - acts_t) ** 2))
            c = float(th.mean((policy.predict_values(obs_t).flatten() - rets_t) ** 2))
        return a, c

    a0, _ = full_losses()
    if critic:
        with th.no_grad():
            policy.value_net.bias.fill_(float(rets_t.mean()))
    n = obs.shape[0]
    it = range(check_positive_int(epochs, "epochs"))
    if progress_bar:
        it = tqdm(it, desc="behaviour cloning")
    # The critic loss's scale, a constant of the data (it was recomputed per minibatch).
    ret_scale = max(1.0, float(rets_t.var()))
    policy.set_training_mode(True)
    for _ in it:
        perm = rng.permutation(n)
        for start in range(0, n, batch_size):
            idx = th.as_tensor(perm[start : start + batch_size])
            loss = th.mean((mean_action(obs_t[idx]) - acts_t[idx]) ** 2) if actor else 0.0
            if critic:
                loss = loss + th.mean((policy.predict_values(obs_t[idx]).flatten() - rets_t[idx]) ** 2) / ret_scale
            opt.zero_grad()
            loss.backward()
            opt.step()
    policy.set_training_mode(False)
    a, c = full_losses()
    return {"actor_mse_start": a0, "actor_mse": a, "critic_mse": c, "return_var": float(rets_t.var())}
