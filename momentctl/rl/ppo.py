"""The PPO learner of momentctl on stable-baselines3: the model class, its callbacks, batched evaluation.

* :func:`ppo_class` -- SB3's PPO with an optional behaviour-cloning term interleaved with the PPO
  epochs (the warm starts pull the residual toward the OCP with it);
* :class:`History` -- the learning curve and the periodic deterministic evaluations, keeping the
  best evaluated policy (``select_best``); :class:`Checkpoint` -- resumable checkpoints;
* :func:`evaluate_policy_batch` -- deterministic episodes of a controller on many tracked sets in
  one batched pass;
* :class:`ObsNormalizer` -- frozen observation statistics of SB3's ``VecNormalize``.

Imports torch and stable-baselines3.
"""

from __future__ import annotations

import copy
from functools import cache
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback

from ..moments import rkhs_sq_error
from .checkpoint import save_checkpoint
from .vec_env import MomentLatentVecEnv
from .warmstart import policy_mean_action

__all__ = [
    "ObsNormalizer",
    "ppo_class",
    "evaluate_policy_batch",
    "History",
    "Checkpoint",
    "CurriculumProgress",
    "simulator_steps",
]


class ObsNormalizer:
    """Frozen observation statistics of SB3's ``VecNormalize``: ``clip((obs - mean) / sqrt(var + eps))``.

    The same float64 arithmetic and float32 cast as ``VecNormalize.normalize_obs``, so a
    policy acts bit-identically on a live ``VecNormalize`` and on a loaded archive.
    """

    def __init__(self, mean, var, count: float, clip_obs: float, epsilon: float):
        self.mean = np.array(mean, dtype=np.float64)
        self.var = np.array(var, dtype=np.float64)
        self.count, self.clip_obs, self.epsilon = float(count), float(clip_obs), float(epsilon)

    @classmethod
    def from_vec_normalize(cls, vn) -> ObsNormalizer:
        """A frozen copy of a ``VecNormalize``'s current observation statistics."""
        return cls(vn.obs_rms.mean, vn.obs_rms.var, vn.obs_rms.count, vn.clip_obs, vn.epsilon)

    @classmethod
    def frozen(cls, normalizer) -> ObsNormalizer:
        """``normalizer`` itself if frozen, else a frozen copy of the live ``VecNormalize``."""
        return normalizer if isinstance(normalizer, cls) else cls.from_vec_normalize(normalizer)

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        return np.clip((obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip_obs, self.clip_obs).astype(
            np.float32
        )

    def to_dict(self) -> dict:
        # JSON floats round-trip exactly (shortest repr), so loading gives the same actions bit for bit.
        return {
            "mean": self.mean.tolist(),
            "var": self.var.tolist(),
            "count": self.count,
            "clip_obs": self.clip_obs,
            "epsilon": self.epsilon,
        }

    @classmethod
    def from_dict(cls, d: dict) -> ObsNormalizer:
        return cls(d["mean"], d["var"], d["count"], d["clip_obs"], d["epsilon"])


@cache
def ppo_class():
    """PPO with an optional behaviour-cloning term, interleaved with the PPO epochs.

    After every PPO ``train()`` call, ``bc_steps`` minibatch steps of
    ``bc_coef * mean ||mu(obs) - a_OCP||^2`` are taken on the demonstrations with the PPO
    optimizer: the clipped surrogate moves the policy where the advantage points, the cloning
    term pulls it back toward the OCP where the advantage is flat or noisy.
    """

    class MomentPPO(PPO):
        bc_obs = None
        bc_actions = None
        bc_coef = 0.0
        bc_steps = 0
        bc_batch_size = 512
        bc_rng = None

        def _excluded_save_params(self):
            return super()._excluded_save_params() + ["bc_obs", "bc_actions", "bc_rng"]

        def set_cloning(self, obs, actions, coef, steps, batch_size, seed):
            self.bc_obs = th.as_tensor(obs)
            self.bc_actions = th.as_tensor(actions)
            self.bc_coef, self.bc_steps, self.bc_batch_size = float(coef), int(steps), int(batch_size)
            self.bc_rng = np.random.default_rng(seed)

        def train(self) -> None:
            super().train()
            if self.bc_obs is None or self.bc_coef <= 0 or self.bc_steps <= 0:
                return
            self.policy.set_training_mode(True)
            n = self.bc_obs.shape[0]
            losses = []
            mean_action = policy_mean_action(self.policy)
            for _ in range(self.bc_steps):
                idx = th.as_tensor(self.bc_rng.integers(0, n, self.bc_batch_size))
                mean = mean_action(self.bc_obs[idx])
                loss = self.bc_coef * th.mean((mean - self.bc_actions[idx]) ** 2)
                self.policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
                losses.append(loss.item())
            self.policy.set_training_mode(False)
            self.logger.record("train/bc_loss", float(np.mean(losses)))

    return MomentPPO


def evaluate_policy_batch(
    controller, n_sets: int = 32, seed: int = 10_000, *, n_population: int | None = None, **env_kwargs
) -> dict:
    """Deterministic episodes of ``controller`` on ``n_sets`` tracked sets in one batched pass.

    Parameters
    ----------
    controller : PPOController
        The policy (its task, tracked robots, base plans and observation options).
    n_sets : int, default 32
        Episodes (environment ``i`` seeded ``seed + i``).
    seed : int, default 10_000
    n_population : int, optional
        Simulate this many robots per episode, of which the controller sees ``n_tracked``;
        the population's final error is then reported too.
    **env_kwargs
        Other :class:`~momentctl.rl.env.MomentLatentEnv` options (reward definition).

    Returns
    -------
    dict
        ``mean_return``, ``returns`` (per set), ``final_ratio`` (mean over sets of the tracked
        robots' ``||m_hat(T) - m_F||^2 / ||m0 - m_F||^2``, exact ``m0``), ``final_ratio_median``
        ``swarm_final_ratio`` (mean over sets of the INFINITE swarm's final error ratio under the
        inputs the controller chose, exact by quadrature) and, with a population,
        ``population_final_ratio``.
    """
    env_kwargs = {**env_kwargs, "action_repeat": env_kwargs.get("action_repeat", controller.action_repeat)}
    if getattr(controller, "observe_state", None) is not None:
        env_kwargs.setdefault("observe_state", controller.observe_state)
    env = MomentLatentVecEnv(
        controller.task,
        n_envs=n_sets,
        seed=seed,
        n_tracked=controller.n_tracked,
        n_population=n_population,
        base_controls=controller.base_controls,
        alt_controls=controller.alt_controls,
        **env_kwargs,
    )
    obs = env.reset()
    ret = np.zeros(n_sets)
    t = env.template
    for _ in range(env.template.n_decisions):
        obs, r, _, infos = env.step(controller.normalized_actions(obs, deterministic=True))
        ret += r
    e0 = float(rkhs_sq_error(controller.task.initial_moments(t.order), t.target_moments, t.order))
    final = np.array([i["rkhs_error"] for i in infos]) / e0
    out = {
        "mean_return": float(ret.mean()),
        "returns": ret.tolist(),
        "final_ratio": float(final.mean()),
        "final_ratio_median": float(np.median(final)),
        "swarm_final_ratio": float(np.mean([i["swarm_rkhs_error"] for i in infos]) / e0),
    }
    if n_population is not None:
        out["population_final_ratio"] = float(np.mean([i["population_rkhs_error"] for i in infos]) / e0)
    return out


def simulator_steps(decisions: int, controller) -> int:
    """Simulator steps of ``decisions`` agent steps (exact for whole episodes): ``n_steps / n_decisions`` each."""
    n = controller.task.n_steps
    return int(round(int(decisions) * n / -(-n // controller.action_repeat)))


class History(BaseCallback):
    """Learning curve: training returns per rollout, deterministic evaluations every ``eval_freq`` rollouts.

    Each evaluation runs ``eval_sets`` fixed tracked sets; with ``select_best`` the policy
    parameters of the evaluation with the lowest final error of the infinite swarm (under the
    inputs chosen from the tracked robots) are kept and restored at the end.
    """

    def __init__(
        self,
        controller,
        eval_freq: int,
        eval_sets: int,
        eval_seed: int,
        env_kwargs: dict,
        history: dict,
        select_best: bool,
    ):
        super().__init__()
        self.controller, self.eval_freq, self.eval_sets, self.eval_seed = controller, eval_freq, eval_sets, eval_seed
        self.env_kwargs = env_kwargs
        self.select_best = select_best
        self.h = history
        self.h.setdefault("rollouts", [])
        self.h.setdefault("evals", [])
        self._returns: list[float] = []
        # Counted, not len(rollouts): a rollout shorter than an episode ends no episode and adds
        # no entry there, and a resumed run must keep the evaluation schedule of the original.
        self._n_rollouts = int(self.h.get("n_rollouts", len(self.h["rollouts"])))

    def _sim_steps(self) -> int:
        # SB3 counts decisions; budgets and curves count simulator steps (action repeat k).
        return simulator_steps(self.num_timesteps, self.controller)

    def _eval(self):
        if self.eval_freq > 0:
            res = evaluate_policy_batch(self.controller, self.eval_sets, self.eval_seed, **self.env_kwargs)
            res.pop("returns")
            self.h["evals"].append({"timesteps": self._sim_steps(), **res})
            # Into SB3's logger (TensorBoard when enabled): written with the next dump.
            for k, val in res.items():
                self.logger.record(f"eval/{k}", val)
            score = res["swarm_final_ratio"]
            best = getattr(self.controller, "_best", None)
            if self.select_best and (best is None or score < best[0]):
                # Kept on the controller so checkpoints carry it (resume selects the same policy).
                self.controller._best = (score, self._sim_steps(), copy.deepcopy(self.controller.policy.state_dict()))
                # The policy acts on normalized observations: keep the statistics it was evaluated with.
                n = self.controller.obs_normalizer
                self.controller._best_normalizer = None if n is None else ObsNormalizer.frozen(n).to_dict()

    def _on_training_start(self):
        if not self.h["evals"]:
            self._eval()

    def _on_step(self):
        for info in self.locals.get("infos", ()):
            ep = info.get("episode")
            if ep is not None:
                self._returns.append(ep["r"])
        return True

    def _on_rollout_end(self):
        self._n_rollouts += 1
        self.h["n_rollouts"] = self._n_rollouts
        if self._returns:
            self.h["rollouts"].append({"timesteps": self._sim_steps(), "mean_return": float(np.mean(self._returns))})
        self._returns = []

    def _on_rollout_start(self):
        # Evaluations happen between rollouts, i.e. after the previous PPO update.
        if self.eval_freq > 0 and self._n_rollouts > 0 and self._n_rollouts % self.eval_freq == 0:
            if not self.h["evals"] or self.h["evals"][-1]["timesteps"] != self._sim_steps():
                self._eval()

    def _on_training_end(self):
        if self.eval_freq > 0 and (not self.h["evals"] or self.h["evals"][-1]["timesteps"] != self._sim_steps()):
            self._eval()
            self.logger.dump(step=self.num_timesteps)  # no rollout follows to dump it
        best = getattr(self.controller, "_best", None)
        if self.controller.obs_normalizer is not None:
            # Freeze the statistics: the returned controller acts the same whatever the env does next.
            self.controller.obs_normalizer = ObsNormalizer.frozen(self.controller.obs_normalizer)
        if self.select_best and best is not None:
            self.controller.policy.load_state_dict(best[2])
            self.h["selected"] = {"timesteps": best[1], "swarm_final_ratio": best[0]}
            bn = getattr(self.controller, "_best_normalizer", None)
            if bn is not None:
                self.controller.obs_normalizer = ObsNormalizer.from_dict(bn)


class Checkpoint(BaseCallback):
    """Save a resumable checkpoint between rollouts every ``freq`` timesteps."""

    def __init__(self, controller, folder: Path, freq: int, config: dict):
        super().__init__()
        self.controller, self.folder, self.freq, self.config = controller, folder, freq, config
        self._last = None

    def _on_training_start(self):
        self._last = self.num_timesteps

    def _on_rollout_start(self):
        # freq and file names in simulator steps
        if simulator_steps(self.num_timesteps - self._last, self.controller) >= self.freq:
            self._last = self.num_timesteps
            steps = simulator_steps(self.num_timesteps, self.controller)
            save_checkpoint(self.controller, self.folder / f"step_{steps:09d}.zip", self.config)

    def _on_step(self):
        return True


class CurriculumProgress(BaseCallback):
    """Set ``vec_env.curriculum_progress = num_timesteps / total_decisions`` before every rollout (the episodes
    reset at the end of a rollout draw at the progress of its start; a resumed run follows the same schedule)."""

    def __init__(self, vec_env, total_decisions: int):
        super().__init__()
        self.vec_env, self.total = vec_env, max(1, int(total_decisions))

    def _set(self):
        self.vec_env.curriculum_progress = min(1.0, self.num_timesteps / self.total)

    def _on_training_start(self):
        self._set()

    def _on_rollout_start(self):
        self._set()

    def _on_step(self):
        return True
