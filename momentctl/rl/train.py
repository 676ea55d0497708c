"""Moment-latent PPO training (paper Sec. IV-B, V-A) on stable-baselines3.

:func:`train_ppo` trains a PPO agent on a batched
:class:`~momentctl.rl.vec_env.MomentLatentVecEnv` (one fresh tracked set per environment per
episode) with the paper's settings as defaults -- actor and critic multilayer perceptrons of
three hidden layers, ``gamma = 0.995``, ``gae_lambda = 0.95``, ``clip_range = 0.2``, 1000
episodes x 200 steps = 200k steps -- and returns a :class:`~momentctl.rl.controller.PPOController`.

Optionally it starts from an OCP solution (``warm_start``), in one of two ways
(``warm_mode``): ``"residual"`` (default) -- the policy's action is added to the OCP signal and
its output layer starts at zero, so training starts from the OCP exactly, with the critic
fitted on OCP rollouts; ``"clone"`` -- behaviour cloning of the actor on OCP rollouts (with
noise injection and DAgger rounds, :mod:`momentctl.rl.warmstart`). Fine-tuning then uses a
lower exploration and learning rate, a cloning term toward the OCP actions, a reward aligned
with the OCP's objective (the infinite swarm's error, with a terminal weight), and returns
the policy of the best periodic evaluation (``select_best``) -- each of these chosen by
measurement (benchmarks/results/rl_tuning.md): fine-tuning on the paper's running reward of
the 30 tracked robots trades the OCP's final accuracy for a faster transfer.

Cold start (issue 11, measured in benchmarks/results/rl.md): the paper's setting
(``config="paper"``) leaves the critic unfitted (explained variance ~0.02: the returns are
O(10-100) and unnormalized), so the advantages are noise and the swarm barely leaves its start on
cluster-to-two-clusters; training behind SB3's ``VecNormalize`` (its observation statistics
are saved with the controller) makes the critic fit; exploring wider (``log_std_init=-1``) and rewarding the
whole swarm's pattern with a terminal weight in ``config="normalized"``: that wins on
cluster-to-two-clusters (W2 1.56 -> 0.32) but loses on circle-to-circle and line-to-cluster.
The cold default (issue 11, "Cold PPO, this session" in rl.md) instead decides every 10
simulator steps (``action_repeat=10``: 20 decisions per episode, the budget still counted in
simulator steps), and rewards the infinite swarm's progress in log error through a potential,
``r = Phi(s') - Phi(s)``, ``Phi = -log(e / e0)`` (so an episode returns ``-log`` of the FINAL
error, the OCP's objective, undiscounted, Monte Carlo advantages ``gae_lambda = 1``, the horizon
terminal): the paper's running cost makes PPO rush the swarm to the target and stop there, and
its heavy-tailed returns leave the critic unfitted. ``config="paper"`` keeps the paper's setting.

Robust warm start: ``randomize=`` trains the residual on domain-randomized episodes
(:mod:`momentctl.rl.randomization`), with a larger step and exploration and no cloning term,
so that it can learn to correct a swarm that departs from the OCP's design (optionally also
observing the deviation from the OCP's predicted moments, ``observe_reference``).

Checkpoints (``checkpoint_freq``) hold the model, its optimizer, the environments' robots and
generators and the torch / numpy generator states, taken between rollouts, so
``resume=checkpoint`` continues bit-for-bit as if training had not stopped.
"""

from __future__ import annotations

import io
import json
import os
import time
import zipfile
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .._validation import check_positive_int
from ..tasks import Task
from .controller import ObsNormalizer, PPOController
from .env import resolve_task
from .warmstart import as_control_signal, behaviour_clone, concat, ocp_rollouts

__all__ = ["train_ppo", "evaluate_policy_batch", "DEFAULTS", "CONFIGS"]

#: Defaults of :func:`train_ppo` that are not the paper's; chosen by measurement (see
#: benchmarks/results/rl.md and rl_tuning.md).
DEFAULTS = {
    "learning_rate": 1e-4,
    "log_std_init": -2.0,
    # Cold start, issue 11 session 4 (rl.md "Cold PPO, session 4: state features"): the policy also
    # observes the design swarm's beta-resolved state and the tracked moments de-noised by a control
    # variate (a feedback policy), and trains on both sides of a heading curriculum. 5 seeds, paired:
    # W2 0.103 / 0.522 / 0.156 vs 0.131 / 0.518 / 0.415 before (circle / line / two clusters; equal on
    # line-to-cluster within the seed spread). config="moments" is the cold default before it.
    "cold_env_kwargs": {"action_repeat": 10, "reward_on": "swarm", "reward_transform": "log",
                        "potential_gamma": "gamma", "terminal_horizon": True, "observe_state": "nodes+cv"},
    "cold_heading_curriculum": {"max_offset": 0.9, "anneal_fraction": 0.5, "sign": "both"},
    # The control variate and the node displacements model the independent reading only; under the
    # functional reading the cold default stays the one before (unmeasured there).
    "cold_reading_overrides": {"functional": {
        "cold_env_kwargs": {"action_repeat": 10, "reward_on": "swarm", "reward_transform": "log",
                            "potential_gamma": "gamma", "terminal_horizon": True},
        "cold_heading_curriculum": None}},
    "warm_log_std_init": -3.0,
    "warm_learning_rate": 3e-5,
    "bc_coef": 1.0,
    "warm_env_kwargs": {"reward_on": "swarm", "terminal_weight": 100.0},
    "warm_mode": "residual",
    # Cold start without normalization (issue 11, benchmarks/results/rl.md): the critic never
    # fits the unnormalized returns (explained variance ~0.02 over a whole run). config="normalized"
    # fixes that, and wins on cluster-to-two-clusters, but loses on circle-to-circle and
    # line-to-cluster (measured), so it is not the default.
    "normalize": False,
    # Warm start with randomize= (issue 11, rl.md): the cloning term and the tiny steps of the
    # plain warm start keep the residual at 0, i.e. open loop; these let it move.
    "robust_learning_rate": 1e-4,
    "robust_log_std_init": -2.5,
    "robust_bc_coef": 0.0,
    # Robust warm start, this session (rl.md "Robust warm PPO, this session"): the residual acts
    # on the identified law only (online beta filter, momentctl.rl.law) and starts from the
    # law-gated correction (momentctl.rl.robust); these apply when randomize= is given and
    # env_kwargs is left at its default.
    "robust_env_kwargs": {"observe_law": "evidence", "observe_moments": False, "residual": "plans",
                          "reward_on": "swarm", "terminal_weight": 100.0},
    "robust_warm_correction": "gated",
    # Under the functional reading a shifted mean is not exactly a speed change (the initial position
    # is a function of beta): "speed" applies the mean gate's speed gain as under the independent
    # reading, "design" keeps the design plan there, "shifted" moves to the plans of
    # momentctl.rl.robust.shifted_plans. Measured on the scoreboard (functional, beta-skewed, 3 seeds):
    # "speed" (before the evidence gates) 0.610 / 0.212 / 0.468 on line-to-cluster / two clusters /
    # line-to-rectangle, "design" (evidence gates) 0.564 / 0.337 / 0.782 (= the OCP): the speed gain
    # loses 8 % on one task and gains 37 % / 40 % on the other two (rl.md "Robust gates, session 3").
    # "checked" (session 7): the speed gain only where a model check of the identified law says it helps
    # (momentctl.rl.robust.mean_gain_check: a table over the features, computed at the start from the
    # task, the two plans and the randomization family; rl.md "Session 7").
    "robust_functional_mean": "checked",
    "robust_law_learning_rate": 3e-5,
    "robust_law_log_std_init": -3.5,
    "robust_law_bc_coef": 1.0,
    # With the gate in the policy (robust_law_gate="policy") these passes fit the critic only: 20 and 60 give the
    # same W2 within 0.2 % (rl.md "Session 6"). The regressed actor (config="cloned-gate") needs 60: 20 cost up
    # to 64 % W2 on one seed (functional line-to-cluster beta-wide, seed 2: 0.235 -> 0.385; rl.md "Session 5", 4.).
    "robust_law_bc_epochs": 20,
    # Session 6 (rl.md "Session 6"): the gate computed exactly inside the policy (momentctl.rl.gated_policy),
    # the network a residual on it; "cloned" regresses the actor onto the gate (sessions 2-5).
    "robust_law_gate": "policy",
    # IPOPT starts of the wide-law plan, solved from the design plan as its guess (None: the task's OCP default,
    # 5 on functional line-to-cluster). One start there, session 6 (rl.md "Session 6", 8.): the same plan on 2 of 3
    # seeds, W2 0.2407 -> 0.2316 (beta-wide) / 0.6142 -> 0.6147 (beta-skewed) on the third, the plan 5x faster.
    "robust_wide_plan_starts": 1,
    "n_epochs": 10,
    "n_envs": 16,
    # Every warm start, session 5 (rl.md "Session 5", 3.-4.): twice the tracked sets per batched step and
    # twice the minibatch (the same gradient steps per epoch, half the updates): PPO part ~28 -> ~17 s
    # (plain) and ~33 -> ~20 s (robust) at 200k steps; the ppo-warm scoreboard rows are unchanged (rerun).
    "warm_n_envs": 32,
    "warm_batch_size": 800,
    # Cold start (issue 11, "Cold PPO, this session" in benchmarks/results/rl.md): decide every 10
    # simulator steps (20 decisions per episode; holding the OCP's inputs 10 steps costs it <4 %
    # W2), reward the infinite swarm's final error through a potential on its log (a progress
    # reward that telescopes to -log(final error)), undiscounted, Monte Carlo advantages
    # (cold_env_kwargs above).
    "cold_gamma": 1.0,
    "cold_gae_lambda": 1.0,
    "cold_batch_size": 160,
}

#: Named settings of :func:`train_ppo` (``config=``): ``"default"`` is :data:`DEFAULTS`;
#: ``"paper"`` pins the paper's cold setting (the default before issue 11's cold changes);
#: ``"normalized"`` is issue 11's normalized cold start.
CONFIGS = {
    "default": {},
    "paper": {"learning_rate": 1e-4, "log_std_init": -2.0, "normalize": False, "n_epochs": 10,
              "cold_env_kwargs": {}, "cold_gamma": 0.995, "cold_gae_lambda": 0.95,
              "cold_batch_size": 400, "cold_heading_curriculum": None, "cold_reading_overrides": {},
              "warm_n_envs": 16, "warm_batch_size": 400},
    # The cold default of issue 11's sessions 2-3 (moments of the tracked robots only, one side).
    "moments": {"cold_env_kwargs": {"action_repeat": 10, "reward_on": "swarm", "reward_transform": "log",
                                    "potential_gamma": "gamma", "terminal_horizon": True},
                "cold_heading_curriculum": None, "cold_reading_overrides": {}},
    # VecNormalize (its observation statistics saved with the controller), wider exploration and
    # the whole swarm's final pattern as reward: cluster-to-two-clusters W2 1.56 -> 0.32 at 200k
    # steps, but circle-to-circle 0.12 -> 0.40 and line-to-cluster 0.53 -> 1.44 (rl.md).
    "normalized": {"normalize": True, "log_std_init": -1.0, "learning_rate": 1e-4, "n_epochs": 10,
                   "cold_env_kwargs": {"reward_on": "swarm", "terminal_weight": 10.0},
                   "cold_gamma": 0.995, "cold_gae_lambda": 0.95, "cold_batch_size": 400,
                   "cold_heading_curriculum": None, "cold_reading_overrides": {}},
    # Issue 11, session 4 (rl.md "Cold PPO, session 4: state features"): the default cold setting plus the
    # design swarm's beta-resolved state with control-variate moments (a feedback policy) and the two-sided
    # heading curriculum. 5 seeds, paired: 0.103 / 0.522 / 0.156 vs the default's 0.131 / 0.518 / 0.415; the
    # default since session 4 (under the independent reading), kept by name.
    # The robust start of sessions 2-5: the actor regressed onto the law gate (60 passes) instead of the gate in the policy.
    "cloned-gate": {"robust_law_gate": "cloned", "robust_law_bc_epochs": 60},
    # The functional robust learner of sessions 3-6: the speed gain wherever the mean is evidence (no model check).
    "speed-gain": {"robust_functional_mean": "speed"},
    "state": {"cold_env_kwargs": {"action_repeat": 10, "reward_on": "swarm", "reward_transform": "log",
                                  "potential_gamma": "gamma", "terminal_horizon": True, "observe_state": "nodes+cv"},
              "cold_heading_curriculum": {"max_offset": 0.9, "anneal_fraction": 0.5, "sign": "both"}},
}


def _config(config: str, task) -> dict:
    """:data:`DEFAULTS` updated by ``CONFIGS[config]`` and then by its overrides for ``task``'s reading."""
    if config not in CONFIGS:
        raise ValueError(f"config must be one of {sorted(CONFIGS)}, got {config!r}")
    cfg = {**DEFAULTS, **CONFIGS[config]}
    cfg.update(cfg.get("cold_reading_overrides", {}).get(task.reading, {}))
    return cfg


@lru_cache(maxsize=None)
def _ppo_class():
    """PPO with an optional behaviour-cloning term, interleaved with the PPO epochs.

    After every PPO ``train()`` call, ``bc_steps`` minibatch steps of
    ``bc_coef * mean ||mu(obs) - a_OCP||^2`` are taken on the demonstrations with the PPO
    optimizer: the clipped surrogate moves the policy where the advantage points, the cloning
    term pulls it back toward the OCP where the advantage is flat or noisy.
    """
    import torch as th
    from stable_baselines3 import PPO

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
            from .warmstart import policy_mean_action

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


def evaluate_policy_batch(controller: PPOController, n_sets: int = 32, seed: int = 10_000, *,
                          n_population: int | None = None, **env_kwargs) -> dict:
    """Deterministic episodes of ``controller`` on ``n_sets`` tracked sets in one batched pass.

    Parameters
    ----------
    controller : PPOController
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
    from ..moments import rkhs_sq_error
    from .vec_env import MomentLatentVecEnv

    env_kwargs = {**env_kwargs, "action_repeat": env_kwargs.get("action_repeat", controller.action_repeat)}
    if getattr(controller, "symmetry", None) is not None:
        env_kwargs.setdefault("symmetry", controller.symmetry)
    if getattr(controller, "increments", None) is not None:
        env_kwargs.setdefault("increments", controller.increments)
    if getattr(controller, "observe_prediction", False):
        env_kwargs.setdefault("observe_prediction", controller.observe_prediction)
    if getattr(controller, "heading_action", None) is not None:
        env_kwargs.setdefault("heading_action", controller.heading_action)
    if getattr(controller, "observe_state", None) is not None:
        env_kwargs.setdefault("observe_state", controller.observe_state)
    env = MomentLatentVecEnv(controller.task, n_envs=n_sets, seed=seed, n_tracked=controller.n_tracked,
                             n_population=n_population, base_controls=controller.base_controls,
                             alt_controls=controller.alt_controls, shifted_controls=controller.shifted_controls, **env_kwargs)
    obs = env.reset()
    ret = np.zeros(n_sets)
    t = env.template
    for _ in range(env.template.n_decisions):
        obs, r, _, infos = env.step(controller.normalized_actions(obs, deterministic=True))
        ret += r
    e0 = float(rkhs_sq_error(controller.task.initial_moments(t.order), t.target_moments, t.order))
    final = np.array([i["rkhs_error"] for i in infos]) / e0
    out = {"mean_return": float(ret.mean()), "returns": ret.tolist(), "final_ratio": float(final.mean()),
           "final_ratio_median": float(np.median(final)),
           "swarm_final_ratio": float(np.mean([i["swarm_rkhs_error"] for i in infos]) / e0)}
    if n_population is not None:
        out["population_final_ratio"] = float(np.mean([i["population_rkhs_error"] for i in infos]) / e0)
    return out


def _callbacks():
    from stable_baselines3.common.callbacks import BaseCallback

    class History(BaseCallback):
        """Learning curve: training returns per rollout, deterministic evaluations every ``eval_freq`` rollouts.

        Each evaluation runs ``eval_sets`` fixed tracked sets; with ``select_best`` the policy
        parameters of the evaluation with the lowest final error of the infinite swarm (under the
        inputs chosen from the tracked robots) are kept and restored at the end.
        """

        def __init__(self, controller: PPOController, eval_freq: int, eval_sets: int, eval_seed: int, env_kwargs: dict,
                     history: dict, select_best: bool):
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
            return _simulator_steps(self.num_timesteps, self.controller)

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
                    import copy

                    # Kept on the controller so checkpoints carry it (resume selects the same policy).
                    self.controller._best = (score, self._sim_steps(), copy.deepcopy(self.controller.policy.state_dict()))
                    # The policy acts on normalized observations: keep the statistics it was evaluated with.
                    n = self.controller.obs_normalizer
                    self.controller._best_normalizer = (None if n is None else
                                                        (n if isinstance(n, ObsNormalizer) else ObsNormalizer.from_vec_normalize(n)).to_dict())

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
            if self.controller.obs_normalizer is not None and not isinstance(self.controller.obs_normalizer, ObsNormalizer):
                # Freeze the statistics: the returned controller acts the same whatever the env does next.
                self.controller.obs_normalizer = ObsNormalizer.from_vec_normalize(self.controller.obs_normalizer)
            if self.select_best and best is not None:
                self.controller.policy.load_state_dict(best[2])
                self.h["selected"] = {"timesteps": best[1], "swarm_final_ratio": best[0]}
                bn = getattr(self.controller, "_best_normalizer", None)
                if bn is not None:
                    self.controller.obs_normalizer = ObsNormalizer.from_dict(bn)

    class Checkpoint(BaseCallback):
        """Save a resumable checkpoint between rollouts every ``freq`` timesteps."""

        def __init__(self, controller: PPOController, folder: Path, freq: int, config: dict):
            super().__init__()
            self.controller, self.folder, self.freq, self.config = controller, folder, freq, config
            self._last = None

        def _on_training_start(self):
            self._last = self.num_timesteps

        def _on_rollout_start(self):
            # freq and file names in simulator steps
            if _simulator_steps(self.num_timesteps - self._last, self.controller) >= self.freq:
                self._last = self.num_timesteps
                steps = _simulator_steps(self.num_timesteps, self.controller)
                save_checkpoint(self.controller, self.folder / f"step_{steps:09d}.zip", self.config)

        def _on_step(self):
            return True

    class StdSchedule(BaseCallback):
        """Exploration schedule: the policy's log std set to ``start + (end - start) * progress`` before every
        rollout (progress = timesteps / total, so a resumed run follows the same schedule)."""

        def __init__(self, start: float, end: float, total_decisions: int):
            super().__init__()
            # (float, float) pairs: one schedule per action component.
            self.start, self.end, self.total = np.asarray(start, float), np.asarray(end, float), max(1, int(total_decisions))

        def _set(self):
            import torch as th

            frac = min(1.0, self.num_timesteps / self.total)
            value = self.start + (self.end - self.start) * frac
            with th.no_grad():
                if value.ndim == 0:
                    self.model.policy.log_std.fill_(float(value))
                else:
                    self.model.policy.log_std.copy_(th.as_tensor(value, dtype=self.model.policy.log_std.dtype))

        def _on_training_start(self):
            self._set()

        def _on_rollout_start(self):
            self._set()

        def _on_step(self):
            return True

    return History, Checkpoint, StdSchedule


def _simulator_steps(decisions: int, controller: PPOController) -> int:
    """Simulator steps of ``decisions`` agent steps (exact for whole episodes): ``n_steps / n_decisions`` each."""
    n = controller.task.n_steps
    return int(round(int(decisions) * n / -(-n // controller.action_repeat)))


def save_checkpoint(controller: PPOController, path: Path, config: dict) -> Path:
    """Controller archive plus ``train_state.json`` (env, generators, config) -- see :func:`train_ppo`'s ``resume``."""
    import torch as th

    from .._io import atomic_open

    model = controller.model
    state = {
        "num_timesteps": int(model.num_timesteps),
        "env": model.get_env().get_state(),
        "last_episode_starts": np.asarray(model._last_episode_starts, dtype=bool).tolist(),
        "torch_rng": th.get_rng_state().tolist(),
        "numpy_global_rng": _np_global_state(),
        "bc_rng": model.bc_rng.bit_generator.state if getattr(model, "bc_rng", None) is not None else None,
        "config": config,
        "vec_normalize": _vec_normalize_state(model.get_env()),
        "best_obs_normalization": getattr(controller, "_best_normalizer", None),
    }
    # Write the controller to memory, then add the training state, then move into place atomically.
    buf = io.BytesIO()
    controller.save_to(buf)
    with zipfile.ZipFile(buf, "a", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("train_state.json", json.dumps(state))
        best = getattr(controller, "_best", None)
        if best is not None:
            pt = io.BytesIO()
            th.save({"score": best[0], "timesteps": best[1], "state_dict": best[2]}, pt)
            zf.writestr("best_policy.pt", pt.getvalue())
        if getattr(model, "bc_obs", None) is not None:
            # The cloning data include DAgger rounds of the cloned policy, which a resume cannot re-create.
            npz = io.BytesIO()
            np.savez(npz, obs=model.bc_obs.numpy(), actions=model.bc_actions.numpy())
            zf.writestr("bc_data.npz", npz.getvalue())
    with atomic_open(path, "wb") as fh:
        fh.write(buf.getvalue())
    return path


_TRAIN_STATE_KEYS = ("num_timesteps", "env", "torch_rng", "numpy_global_rng", "config")


def _read_train_state(path) -> dict:
    """``train_state.json`` of a checkpoint, its keys checked (FormatError naming the file and field)."""
    from .._io import FormatError

    try:
        with zipfile.ZipFile(path) as zf:
            if "train_state.json" not in zf.namelist():
                raise FormatError(f"{path}: not a training checkpoint (no train_state.json; a final controller "
                                  "archive cannot be resumed)")
            state = json.loads(zf.read("train_state.json"))
    except (zipfile.BadZipFile, EOFError) as exc:
        raise FormatError(f"{path}: not a valid zip archive ({exc})") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FormatError(f"{path}: member train_state.json is not valid JSON ({exc})") from exc
    if not isinstance(state, dict):
        raise FormatError(f"{path}: member train_state.json must hold an object, found {type(state).__name__}")
    for k in _TRAIN_STATE_KEYS:
        if k not in state:
            raise FormatError(f"{path}: field train_state.{k} is missing")
    if not isinstance(state["config"], dict) or not isinstance(state["env"], dict):
        raise FormatError(f"{path}: fields train_state.config and train_state.env must be objects")
    n = state["num_timesteps"]
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise FormatError(f"{path}: field train_state.num_timesteps must be an integer >= 0, got {n!r}")
    return state


def _check_resume_settings(path, saved_config: dict, saved_settings: dict, settings: dict) -> None:
    """A resume continues ONE run: refuse another seed, environment or hyperparameter, naming it."""
    saved = {**saved_settings, **saved_config}
    for key, value in settings.items():
        if key not in saved:
            continue  # a checkpoint written before this setting was stored
        from ..controls import _jsonable

        old, value = saved[key], json.loads(json.dumps(_jsonable(value)))
        same = old == value
        if not same and isinstance(old, (int, float)) and isinstance(value, (int, float)):
            same = float(old) == float(value)
        if not same:
            raise ValueError(f"resume {path}: the checkpoint was trained with {key}={old!r}, this call has "
                             f"{key}={value!r}; pass the same settings to continue it")


def _vec_normalize_state(env):
    """Running statistics of a ``VecNormalize`` wrapper (None without one), for exact resumes."""
    if not hasattr(env, "obs_rms") or not hasattr(env, "ret_rms"):
        return None
    o, r = env.obs_rms, env.ret_rms
    return {"obs": [o.mean.tolist(), o.var.tolist(), float(o.count)], "ret": [float(r.mean), float(r.var), float(r.count)],
            "returns": env.returns.tolist()}


def _set_vec_normalize_state(env, s) -> None:
    env.obs_rms.mean, env.obs_rms.var, env.obs_rms.count = np.array(s["obs"][0]), np.array(s["obs"][1]), s["obs"][2]
    env.ret_rms.mean, env.ret_rms.var, env.ret_rms.count = np.float64(s["ret"][0]), np.float64(s["ret"][1]), s["ret"][2]
    env.returns = np.array(s["returns"])


def _np_global_state():
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return [name, keys.tolist(), int(pos), int(has_gauss), float(cached)]


def _set_np_global_state(s):
    np.random.set_state((s[0], np.array(s[1], dtype=np.uint32), s[2], s[3], s[4]))


def _clone(model, ctrl, task, signal, seed, gamma, n_tracked, env_kwargs, n_sets, epochs, dagger, noise, history, *,
           progress_bar: bool):
    """Cloning data (OCP, OCP + noise, then ``dagger`` rounds of the cloned policy) and the fits."""
    import torch as th

    base = seed + 1_000_000
    kw = dict(gamma=gamma, n_tracked=n_tracked, **env_kwargs)
    half = max(1, n_sets // 2)
    parts = [ocp_rollouts(task, signal, half, seed=base, **kw),
             ocp_rollouts(task, signal, half, seed=base + half, action_noise=noise, **kw)]
    th.manual_seed(seed)
    history["bc"] = behaviour_clone(model, concat(parts), epochs=epochs, seed=seed, critic=False, progress_bar=progress_bar)
    for r in range(dagger):
        pol = lambda o: ctrl.normalized_actions(o, deterministic=True)  # noqa: E731
        parts.append(ocp_rollouts(task, signal, half, seed=base + (2 + r) * half, policy=pol, **kw))
        history[f"bc_dagger_{r + 1}"] = behaviour_clone(model, concat(parts), epochs=max(1, epochs // 2),
                                                        seed=seed + r + 1, critic=False, progress_bar=progress_bar)
    # The critic learns the values of the policy PPO starts from: the cloned policy's own rollouts
    # (the last DAgger round) and the clean OCP's, not the noise-injected ones.
    critic_parts = [parts[0]] + (parts[-1:] if dagger else [])
    history["bc_critic"] = behaviour_clone(model, concat(critic_parts), epochs=epochs, seed=seed + 99, actor=False,
                                           progress_bar=progress_bar)
    return concat(parts)


def _residual_start(model, task, signal, seed, gamma, n_tracked, env_kwargs, n_sets, epochs, history, *,
                    progress_bar: bool, alt=None, shifted=None):
    """Zero the actor's output layer (the residual policy starts as the OCP) and fit the critic on OCP rollouts."""
    import torch as th

    from .warmstart import Demonstrations

    _zero_action_net(model)
    zeros = lambda o: np.zeros((o.shape[0], 2), dtype=np.float32)  # noqa: E731
    if shifted is not None:
        env_kwargs = {**env_kwargs, "shifted_controls": shifted}
    d = ocp_rollouts(task, signal, n_sets, seed=seed + 1_000_000, gamma=gamma, policy=zeros, n_tracked=n_tracked,
                     base_controls=signal, alt_controls=alt, **env_kwargs)
    d = Demonstrations(d.obs, np.zeros_like(d.actions), d.rewards, d.returns)  # residual labels: 0 = the OCP
    th.manual_seed(seed)
    history["bc_critic"] = behaviour_clone(model, d, epochs=epochs, seed=seed, actor=False, progress_bar=progress_bar)
    return d


def _speed_start(model, ctrl, task, signal, seed, gamma, n_tracked, env_kwargs, n_sets, epochs, history, *,
                 progress_bar: bool, kind: str = "speed", alt=None, shifted=None, shift_means=None,
                 mean_gate: bool = True, mean_check: dict | None = None):
    """Residual start, then regress the residual on the law-conditioned correction (:mod:`momentctl.rl.robust`)."""
    from .robust import plan_labels, speed_labels
    from .warmstart import Demonstrations

    d = _residual_start(model, task, signal, seed, gamma, n_tracked, env_kwargs, n_sets, epochs, history,
                        progress_bar=progress_bar, alt=alt, shifted=shifted)
    if shifted is not None:
        env_kwargs = {**env_kwargs, "shifted_controls": shifted}
    law = d.obs[..., ctrl.scaling.law_slice]
    labels = speed_labels(law, task.swarm.beta) if kind == "speed" else \
        plan_labels(law, task.swarm.beta, n_tracked, tested=env_kwargs.get("observe_law") == "evidence",
                    shift_means=shift_means, mean_gate=mean_gate, mean_check=mean_check)
    d = Demonstrations(d.obs, labels, d.rewards, d.returns)
    history["bc"] = behaviour_clone(model, d, epochs=epochs, seed=seed, critic=False, progress_bar=progress_bar)
    # The critic learns the values of the corrected policy PPO starts from (its own rollouts).
    _fit_critic_on_own_rollouts(model, ctrl, task, signal, seed, gamma, n_tracked, env_kwargs, n_sets, epochs, history,
                                progress_bar=progress_bar, alt=alt)
    return d


def _zero_action_net(model) -> None:
    """Zero the actor's output layer: a residual policy then starts exactly at its base."""
    import torch as th

    with th.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.zero_()


def _fit_critic_on_own_rollouts(model, ctrl, task, signal, seed, gamma, n_tracked, env_kwargs, n_sets, epochs, history, *,
                                progress_bar: bool, alt=None):
    """Roll out the policy PPO starts from on ``n_sets`` fresh sets and fit the critic to its returns; returns the rollouts."""
    pol = lambda o: ctrl.normalized_actions(o, deterministic=True)  # noqa: E731
    own = ocp_rollouts(task, signal, n_sets, seed=seed + 1_500_000, gamma=gamma, policy=pol, n_tracked=n_tracked,
                       base_controls=signal, alt_controls=alt, **env_kwargs)
    history["bc_critic"] = behaviour_clone(model, own, epochs=epochs, seed=seed + 99, actor=False,
                                           progress_bar=progress_bar)
    return own


def _gated_start(model, ctrl, task, signal, seed, gamma, n_tracked, env_kwargs, n_sets, epochs, history, *,
                 progress_bar: bool, alt=None, shifted=None):
    """Robust start with the gate in the policy: zero residual (the policy is the gate), critic fit on its own rollouts.

    Returns the rollouts labelled with the gate's actions (the cloning term of PPO then pulls the
    residual back to 0, as the regressed start's term pulled the actor back to its labels)."""
    import torch as th

    from .warmstart import Demonstrations

    _zero_action_net(model)
    if shifted is not None:
        env_kwargs = {**env_kwargs, "shifted_controls": shifted}
    th.manual_seed(seed)  # (PPO's action noise afterwards starts from the seed, as after the residual start)
    own = _fit_critic_on_own_rollouts(model, ctrl, task, signal, seed, gamma, n_tracked, env_kwargs, n_sets, epochs,
                                      history, progress_bar=progress_bar, alt=alt)
    return Demonstrations(own.obs, model.policy.mlp_extractor.gate(own.obs), own.rewards, own.returns)


def train_ppo(
    task: Task | str,
    total_timesteps: int = 200_000,
    *,
    warm_start=None,
    seed: int = 0,
    n_envs: int | None = None,
    callback=None,
    progress_bar: bool = True,
    log_dir: str | os.PathLike | None = None,
    checkpoint_freq: int | None = None,
    resume: str | os.PathLike | None = None,
    tensorboard: bool | str | os.PathLike = False,
    n_tracked: int = 30,
    env_kwargs: dict | None = None,
    learning_rate: float | Callable | None = None,
    log_std_init: float | tuple[float, float] | None = None,
    log_std_final: float | tuple[float, float] | None = None,
    net_arch: tuple[int, ...] = (64, 64, 64),
    n_steps: int | None = None,
    batch_size: int | None = None,
    n_epochs: int | None = None,
    gamma: float | None = None,
    gae_lambda: float | None = None,
    clip_range: float = 0.2,
    bc_coef: float | None = None,
    bc_n_sets: int = 256,
    bc_epochs: int | None = None,
    bc_steps: int = 20,
    bc_dagger: int = 2,
    bc_action_noise: float = 0.1,
    warm_mode: str | None = None,
    eval_freq: int = 4,
    eval_sets: int = 16,
    select_best: bool = True,
    verbose: int = 0,
    config: str = "default",
    normalize: bool | None = None,
    randomize=None,
    warm_correction: str | None = None,
    heading_curriculum=None,
    target_curriculum: dict | float | None = None,
    **ppo_kwargs: Any,
) -> PPOController:
    """Train moment-latent PPO on ``task``.

    Parameters
    ----------
    task : Task or str
    total_timesteps : int, default 200_000
        Simulator steps (paper: 1000 episodes x 200 steps), whatever the action repeat (SB3
        counts decisions: ``total_timesteps / action_repeat`` of them). Rounded up to whole
        rollouts of ``n_envs * n_steps``.
    warm_start : ControlSignal or OCPSolution, optional
        Open-loop OCP inputs to clone before PPO (see :mod:`momentctl.rl.warmstart`).
    seed : int, default 0
        Seeds PPO (torch, numpy, action sampling) and the environments (env ``i``: ``seed + i``).
    n_envs : int, optional
        Tracked sets stepped together in the batched VecEnv; default ``DEFAULTS["n_envs"]`` (16),
        ``DEFAULTS["warm_n_envs"]`` (32) after a warm start.
    callback : SB3 callback, optional
        Extra callback(s) passed to ``PPO.learn``.
    progress_bar : bool, default True
    log_dir : path-like, optional
        Folder for checkpoints, TensorBoard logs, ``final.zip`` and ``history.json``.
    checkpoint_freq : int, optional
        Save a resumable checkpoint every this many timesteps (needs ``log_dir``), under
        ``log_dir/checkpoints/step_<timesteps>.zip``.
    resume : path-like, optional
        Continue from such a checkpoint up to ``total_timesteps`` (pass the same task, seed,
        ``warm_start`` and hyperparameters: they are not stored, except the environment
        configuration, which is checked).
    tensorboard : bool or path-like, default False
        TensorBoard logging (needs the ``tensorboard`` package, extra ``momentctl[tensorboard]``):
        SB3's scalars (``rollout/``, ``train/``) plus the swarm metrics of every periodic
        evaluation (``eval/swarm_final_ratio``: the infinite swarm's final RKHS error ratio,
        ``eval/final_ratio``, ``eval/mean_return``, ...). True logs to ``log_dir/tb``; a path
        logs there (``log_dir`` not needed). Its step axis is SB3's count of decisions
        (simulator steps / ``action_repeat``); ``history`` counts simulator steps. Runs appear as ``<dir>/ppo_<n>``:
        ``tensorboard --logdir <dir>``.
    n_tracked : int, default 30
        Robots tracked per episode (paper: 30).
    env_kwargs : dict, optional
        Further :class:`~momentctl.rl.env.MomentLatentEnv` options (``order``,
        ``reward_scale``, ``collision_penalty``, ``n_population``, ``reward_on``,
        ``terminal_weight``, ``obs_clip``, ``residual``, ``observe_reference``, ``action_repeat``,
        ``reward_transform``, ``potential_gamma``, ``terminal_horizon``, ``time_features``, ``observe_state``;
        ``"potential_gamma": "gamma"`` is replaced by this call's ``gamma``). Default:
        ``DEFAULTS["cold_env_kwargs"]`` = ``{"action_repeat": 10, "reward_on": "swarm",
        "reward_transform": "log", "potential_gamma": "gamma", "terminal_horizon": True,
        "observe_state": "nodes+cv"}`` cold (functional reading: without ``observe_state``)
        (``config="paper"``: ``{}``, the paper's environment, reward from the tracked robots' running
        error), and ``DEFAULTS["warm_env_kwargs"]`` =
        ``{"reward_on": "swarm", "terminal_weight": 100}`` after a warm start: the OCP
        minimizes the FINAL error of the whole swarm, and fine-tuning it on the paper's running
        reward of the 30 tracked robots trades final accuracy for a faster transfer (measured:
        that is what destroys the warm start); the aligned reward keeps and improves it.
    learning_rate : float or schedule, optional
        Adam step size; default ``DEFAULTS["learning_rate"]`` (1e-4) cold and
        ``DEFAULTS["warm_learning_rate"]`` (3e-5) after a warm start.
    log_std_init : float or (float, float), optional
        Initial log standard deviation of the Gaussian policy (in normalized action units);
        default ``DEFAULTS["log_std_init"]`` (-2; ``config="normalized"``: -1) cold and ``DEFAULTS["warm_log_std_init"]``
        (-3) after a warm start. SB3's own default 0 is a Gaussian as wide as the action box.
        A pair ``(turn, speed)`` sets each action component's own initial log std (SB3's log std
        is a vector parameter), e.g. ``(-1, -2)``: wider exploration of the turn (or heading
        level, ``env_kwargs["heading_action"]``) only; each value in [-20, 2].
    log_std_final : float or (float, float), optional
        Exploration schedule: the log std goes linearly from ``log_std_init`` to this value over
        ``total_timesteps`` (set before every rollout; PPO's own updates of it are overwritten).
        Default None: learned by PPO from ``log_std_init`` (SB3's behaviour). A pair schedules
        each component.
    net_arch : tuple of int, default (64, 64, 64)
        Hidden layers of both the actor and the critic (separate networks, tanh).
    n_steps : int, optional
        Decisions per environment per rollout; default one episode (``task.n_steps`` divided by
        the action repeat, rounded up).
    batch_size : int, optional
        PPO minibatch size; default ``DEFAULTS["cold_batch_size"]`` (160: two minibatches of a
        rollout of 16 x 20 decisions) cold and ``DEFAULTS["warm_batch_size"]`` (800) after a warm
        start (``config="paper"``: 400 both).
    n_epochs : int, optional
        Default ``DEFAULTS["n_epochs"]``.
    gamma : float, optional
        Discount per decision; default ``DEFAULTS["cold_gamma"]`` (1.0) cold (``config="paper"``:
        0.995) and 0.995 after a warm start.
    gae_lambda : float, optional
        Default ``DEFAULTS["cold_gae_lambda"]`` (1.0: Monte Carlo returns minus the critic's
        baseline) cold (``config="paper"``: 0.95) and 0.95 after a warm start.
    clip_range : float, default 0.2
    bc_coef : float, optional
        Weight of the cloning term during fine-tuning (warm start only); default
        ``DEFAULTS["bc_coef"]``; 0 disables it.
    bc_n_sets : int, default 256
        Tracked sets of OCP rollouts to clone from.
    bc_epochs : int, optional
        Cloning passes over those rollouts; default 30 (``DEFAULTS["robust_law_bc_epochs"]``, 20, for the
        law-gated robust start, where with the gate in the policy only the critic is fitted;
        ``config="cloned-gate"``: 60).
    bc_steps : int, default 20
        Cloning minibatch steps after every PPO update.
    bc_dagger : int, default 2
        DAgger rounds: roll out the cloned policy on ``bc_n_sets / 2`` fresh sets, label the
        visited observations with the OCP's actions, add them and refit (``bc_epochs / 2``).
    bc_action_noise : float, default 0.1
        Half of the first cloning sets execute the OCP's action plus this much Gaussian noise.
    warm_mode : {"clone", "residual"}, optional
        How ``warm_start`` enters: ``"clone"`` -- behaviour cloning of the actor (and DAgger),
        the policy then acts alone; ``"residual"`` -- the policy's action is ADDED to the OCP
        signal (its output layer starts at zero, so the start is the OCP exactly), the critic is
        fitted on the OCP's rollouts and the cloning term pulls the residual toward 0. Default
        ``DEFAULTS["warm_mode"]``.
    eval_freq : int, default 4
        Deterministic evaluation on ``eval_sets`` fixed tracked sets every this many rollouts
        (0: never); stored in ``controller.history["evals"]``.
    eval_sets : int, default 16
        Fixed tracked sets of each evaluation.
    select_best : bool, default True
        Return the policy of the evaluation with the lowest final error of the infinite swarm
        ``||m(T) - m_F||^2 / ||m0 - m_F||^2`` (exact by quadrature under the inputs the policy
        chose from its tracked robots; the warm start's own evaluation at step 0 included),
        not necessarily the last one: PPO's updates near a good policy are mostly
        noise, and this makes "never worse than where it started, on the evaluation sets" hold
        by construction. Needs ``eval_freq > 0``.
    verbose : int, default 0
    config : {"default", "paper", "moments", "normalized", "state", "cloned-gate", "speed-gain"}, default "default"
        Named defaults (:data:`CONFIGS`) for the arguments left at None; explicit arguments
        override them. The default cold start (independent reading) observes
        ``env_kwargs["observe_state"] = "nodes+cv"`` (:mod:`momentctl.rl.state_features`) and, when
        ``heading_curriculum`` and ``env_kwargs`` are left at None, trains on both sides of the heading
        curriculum ``{"max_offset": 0.9, "anneal_fraction": 0.5, "sign": "both"}``; under the functional
        reading (which the control variate does not model) the cold default is ``"moments"``.
        ``"state"``: the same as the default, by name. ``"moments"``: the cold default before issue 11's
        session 4 (tracked moments only, one side). ``"paper"``: the paper's setting.
        Robust start (``randomize=``): ``"cloned-gate"`` the actor regressed onto the law gate (sessions
        2-5); ``"speed-gain"`` the functional reading's speed gain without the model check of
        :func:`momentctl.rl.robust.mean_gain_check` (sessions 3-6).
    normalize : bool, optional
        Train behind SB3's ``VecNormalize`` (running observation mean/variance and running
        discounted-return scale of the reward; clip 10). The observation statistics are frozen
        into the controller (:class:`~momentctl.rl.controller.ObsNormalizer`, saved in its
        archive). Default ``DEFAULTS["normalize"]`` (False; ``config="normalized"``: True) cold, False after a warm start (the
        residual start's critic is fitted in raw units).
    randomize : DomainRandomization, bool or dict, optional
        Train (and evaluate for ``select_best``) on domain-randomized episodes
        (:mod:`momentctl.rl.randomization`: beta law, measurement and actuation noise drawn per
        episode from a documented family; ``True`` = the default family). Stored in
        ``env_kwargs["randomize"]`` as a dict.
    warm_correction : {None, False, "gated", "speed"}, optional
        Law-conditioned start of the robust residual (:mod:`momentctl.rl.robust`; needs
        ``warm_start``, ``randomize`` and ``env_kwargs["observe_law"]``). ``"gated"``
        (``residual="plans"``: the action is a speed gain and a blend weight between the design
        plan and a second plan, :func:`~momentctl.rl.env.plan_gates`): the design plan, scaled by ``mu0 / mean_hat`` where the identified
        mean is more than 3 standard errors off (under the functional reading, where that gain is
        not exact, only where the model check :func:`~momentctl.rl.robust.mean_gain_check` of the
        identified law says it helps: ``DEFAULTS["robust_functional_mean"] = "checked"``), and
        switched to the family's widest law's plan
        (re-planned after the filter's identification steps) where the identified spread is
        clearly wider; ``"speed"`` (``residual="gain"``): the mean-speed scaling alone. The
        actor is regressed on these labels, then PPO fine-tunes it; except ``"gated"`` with
        ``DEFAULTS["robust_law_gate"] = "policy"`` (the default; ``config="cloned-gate"`` regresses):
        the gate is computed exactly inside the policy (:class:`~momentctl.rl.gated_policy.GatedResidualPolicy`),
        the network starts as a zero residual on it and only the critic is fitted. Default None: ``"gated"``
        with ``DEFAULTS["robust_env_kwargs"]`` (law-only observation, ``residual="plans"``, swarm
        reward, terminal weight 100) and the ``robust_law_*`` step size, exploration, cloning
        weight and cloning epochs when ``randomize`` is given with ``env_kwargs`` left at None;
        otherwise (or ``False``) the residual starts at zero (the design OCP).
    heading_curriculum : HeadingCurriculum, dict, number or bool, optional
        Start each TRAINING episode with the robots' (and the infinite swarm's) headings offset by
        a one-sided ``delta ~ U(0, Delta)``, ``Delta`` annealed from ``max_offset`` to
        ``final_offset`` over ``anneal_fraction`` of the budget (:class:`~momentctl.rl.heading.HeadingCurriculum`;
        a number is ``max_offset`` in rad, ``True`` the default curriculum). Periodic evaluations
        and the returned controller face the task's own start. Use with
        ``env_kwargs["observe_heading"]`` so the policy sees the offset. ``{"sign": "both", ...}``
        trains one policy per side on half the budget each and returns the one whose periodic
        evaluation scores better (:func:`~momentctl.rl.heading.train_both_sides`). Default None (off).
    target_curriculum : dict or float, optional
        Cold starts only: a target-distance curriculum (:mod:`momentctl.rl.curriculum`), e.g.
        ``{"start": 0.0, "until": 0.5}``: the training episodes' target is the task's target
        translated toward the initial pattern (centroid fraction ``alpha`` of the way), ``alpha``
        rising linearly from ``start`` to 1 over the first ``until`` of the budget. Evaluations
        and the returned controller use the task's own target. Default None (off).
    **ppo_kwargs
        Passed to ``stable_baselines3.PPO`` (e.g. ``ent_coef``, ``vf_coef``, ``max_grad_norm``,
        ``target_kl``).

    Returns
    -------
    PPOController
        ``controller.history`` holds the learning curve (``rollouts``, ``evals``), the cloning
        losses and the wall time.
    """
    from .heading import is_both_sides

    task = resolve_task(task)
    cfg = _config(config, task)
    if heading_curriculum is None and warm_start is None and randomize is None and env_kwargs is None:
        # A configuration's cold curriculum goes with its cold environment (an explicit env_kwargs replaces both).
        heading_curriculum = cfg.get("cold_heading_curriculum")
    if is_both_sides(heading_curriculum):
        kw = {k: v for k, v in locals().items() if k not in ("task", "total_timesteps", "ppo_kwargs", "heading_curriculum",
                                                               "is_both_sides", "cfg")}
        from .heading import train_both_sides

        return train_both_sides(train_ppo, task, check_positive_int(total_timesteps, "total_timesteps"),
                                dict(heading_curriculum), {**kw, **ppo_kwargs})
    import torch as th

    from .vec_env import MomentLatentVecEnv

    t_start = time.perf_counter()
    th.set_num_threads(1)
    total_timesteps = check_positive_int(total_timesteps, "total_timesteps")
    warm = warm_start is not None
    from .curriculum import check_curriculum, target_curriculum_callback

    target_cur = check_curriculum(target_curriculum)
    if target_cur is not None and warm:
        raise ValueError("target_curriculum is for cold starts (no warm_start)")
    config_name = config  # `config` is reused below for the checkpoint's environment configuration
    if normalize is None:
        normalize = bool(cfg["normalize"]) and not warm
    n_epochs = cfg["n_epochs"] if n_epochs is None else check_positive_int(n_epochs, "n_epochs")
    # A warm start has its own rollout/minibatch size (session 5, rl.md "Session 5").
    if n_envs is None:
        n_envs = cfg["warm_n_envs"] if warm else cfg["n_envs"]
    n_envs = check_positive_int(n_envs, "n_envs")
    if batch_size is None:
        batch_size = cfg["warm_batch_size"] if warm else cfg["cold_batch_size"]
    batch_size = check_positive_int(batch_size, "batch_size")
    # The paper's discount for warm starts (their critic is fitted on OCP rollouts with it).
    gamma = (0.995 if warm else cfg["cold_gamma"]) if gamma is None else float(gamma)
    gae_lambda = (0.95 if warm else cfg["cold_gae_lambda"]) if gae_lambda is None else float(gae_lambda)
    from .randomization import as_randomization

    rand = as_randomization(randomize)
    # The robust default (randomize= with the environment left at its default): law-observing
    # residual from the law-gated warm start; an explicit env_kwargs keeps the earlier robust setting.
    robust_law = warm and rand is not None and env_kwargs is None and warm_correction is None
    if env_kwargs is None:
        env_kwargs = dict(cfg["robust_env_kwargs"] if robust_law else cfg["warm_env_kwargs"] if warm
                          else cfg["cold_env_kwargs"])
    env_kwargs = dict(env_kwargs)
    if env_kwargs.get("potential_gamma") == "gamma":
        # A potential-based reward keeps its optimum only when shaped with the learner's own discount.
        env_kwargs["potential_gamma"] = float(gamma)
    if "n_tracked" in env_kwargs:
        raise TypeError("pass n_tracked as train_ppo's own argument, not in env_kwargs")
    if "heading_curriculum" in env_kwargs:
        # env_kwargs also build the evaluation environments, which must start from the task itself.
        raise TypeError("pass heading_curriculum as train_ppo's own argument, not in env_kwargs")
    from .heading import as_heading_curriculum

    curriculum = as_heading_curriculum(heading_curriculum)
    if robust_law:
        warm_correction = cfg["robust_warm_correction"]
    if warm_correction is False:
        warm_correction = None
    if rand is not None:
        env_kwargs["randomize"] = rand.to_dict()
    pre = ("robust_law_" if warm_correction == "gated" else "robust_" if rand is not None else "warm_") if warm else ""
    bc_epochs = (cfg["robust_law_bc_epochs"] if pre == "robust_law_" else 30) if bc_epochs is None else \
        check_positive_int(bc_epochs, "bc_epochs")
    lr = learning_rate if learning_rate is not None else cfg[pre + "learning_rate"]
    from .exploration import check_log_std

    log_std = check_log_std(log_std_init if log_std_init is not None else cfg[pre + "log_std_init"])
    if log_std_final is None and not warm:
        log_std_final = cfg.get("log_std_final")
    log_std_final = check_log_std(log_std_final, "log_std_final")
    bc_coef = (cfg[pre + "bc_coef"] if pre.startswith("robust") else cfg["bc_coef"]) if bc_coef is None else float(bc_coef)
    n_steps = None if n_steps is None else check_positive_int(n_steps, "n_steps")
    log_dir = Path(log_dir) if log_dir is not None else None
    if checkpoint_freq is not None:
        checkpoint_freq = check_positive_int(checkpoint_freq, "checkpoint_freq")
        if log_dir is None:
            raise ValueError("checkpoint_freq needs log_dir (the checkpoints go to log_dir/checkpoints)")
    tb_log = None
    if tensorboard is not False and tensorboard is not None:
        if tensorboard is True and log_dir is None:
            raise ValueError("tensorboard=True needs log_dir (the logs go to log_dir/tb); or pass tensorboard=<folder>")
        if not (isinstance(tensorboard, (str, os.PathLike)) or tensorboard is True):
            raise TypeError(f"tensorboard must be a bool or a folder, got {type(tensorboard).__name__}")
        try:
            import tensorboard as _tb  # noqa: F401
        except ImportError:
            raise ImportError("tensorboard=True needs the 'tensorboard' package, which is not installed "
                              "(pip install tensorboard)") from None
        tb_log = str(log_dir / "tb") if tensorboard is True else os.fspath(tensorboard)

    warm_mode = (warm_mode or DEFAULTS["warm_mode"]) if warm else None
    if warm_mode not in (None, "clone", "residual"):
        raise ValueError(f"warm_mode must be 'clone' or 'residual', got {warm_mode!r}")
    signal = as_control_signal(warm_start, task) if warm else None
    base = signal if warm_mode == "residual" else None
    alt = shifted = shift_means = mean_check = None
    # (functional reading, held evidence, "design": the labels keep the mean gate closed)
    if cfg["robust_functional_mean"] not in ("speed", "design", "shifted", "checked"):
        raise ValueError("robust_functional_mean must be 'speed', 'design', 'shifted' or 'checked', "
                         f"got {cfg['robust_functional_mean']!r}")
    mean_gate = not (env_kwargs.get("observe_law") == "evidence" and task.reading == "functional"
                     and cfg["robust_functional_mean"] == "design")
    evidence = env_kwargs.get("observe_law") == "evidence"
    if env_kwargs.get("residual") == "plans":
        if (warm_correction != "gated" and resume is None) or rand is None or signal is None:
            raise ValueError("residual='plans' is the law-gated robust start: pass warm_start, randomize and "
                             "warm_correction='gated'")
        # The second plan: the family's widest law's, re-planned after the identification steps (momentctl.rl.robust).
        from .robust import WIDE_PREFIX, decision_step, shifted_laws, shifted_plans, wide_plan

        t0 = time.perf_counter()
        # With held evidence features the policy departs from the design plan at DECISION_STEP at the earliest.
        prefix = decision_step(task) if evidence else WIDE_PREFIX
        if evidence and task.reading == "functional" and cfg["robust_functional_mean"] == "shifted":
            # Under the functional reading a shifted law is not a speed change (rl.md "Robust gates, session 3").
            shifted = shifted_plans(task, signal, rand, seed=seed, prefix=prefix)
            shift_means = tuple(law.center for law in shifted_laws(task.swarm.beta, rand))
        try:
            starts = cfg["robust_wide_plan_starts"]
            wide_law, alt = wide_plan(task, signal, rand, seed=seed, prefix=prefix,
                                      **({} if starts is None else {"n_starts": check_positive_int(starts, "robust_wide_plan_starts")}))
            history_wide = {"law": [wide_law.center, wide_law.half_width, wide_law.a], "status": "ok"}
        except RuntimeError as exc:  # OCPSolveError included: the gate then has nothing to switch to
            alt = signal.clipped(task.u_max, task.v_max)
            history_wide = {"law": None, "status": f"failed, the second plan is the design plan ({exc})"[:300]}
            import warnings

            warnings.warn(f"wide-law plan failed ({exc}); the robust policy's second plan is the design plan",
                          RuntimeWarning, stacklevel=2)
        if evidence and task.reading == "functional" and cfg["robust_functional_mean"] == "checked":
            from .robust import mean_gain_check

            mean_check = mean_gain_check(task, signal, alt, rand)
        history_wide["solve_s"] = time.perf_counter() - t0
    if warm_correction not in (None, "speed", "gated"):
        raise ValueError(f"warm_correction must be None, 'speed' or 'gated', got {warm_correction!r}")
    want = {"speed": "gain", "gated": "plans"}.get(warm_correction)
    if warm_correction is not None and (warm_mode != "residual" or rand is None or not env_kwargs.get("observe_law")
                                        or env_kwargs.get("residual", "add") != want):
        raise ValueError(f"warm_correction={warm_correction!r} needs warm_start (residual), randomize and env_kwargs with "
                         f"observe_law=True and residual={want!r}")
    # The law gate inside the policy (momentctl.rl.gated_policy) instead of an actor regressed onto it.
    if cfg["robust_law_gate"] not in ("policy", "cloned"):
        raise ValueError(f"robust_law_gate must be 'policy' or 'cloned', got {cfg['robust_law_gate']!r}")
    gate_in_policy = warm_correction == "gated" and cfg["robust_law_gate"] == "policy"
    env = MomentLatentVecEnv(task, n_envs=n_envs, seed=seed, n_tracked=n_tracked, base_controls=base, alt_controls=alt,
                             heading_curriculum=curriculum, shifted_controls=shifted, **env_kwargs)
    raw_env = env
    repeat = raw_env.template.action_repeat
    if warm and repeat > 1:
        raise ValueError(f"action_repeat={repeat} is for cold starts; a warm start replays the OCP per simulator step "
                         "(pass env_kwargs without action_repeat, or action_repeat=1)")
    if n_steps is None:
        n_steps = raw_env.template.n_decisions  # one episode per environment per rollout
    if normalize:
        from stable_baselines3.common.vec_env import VecNormalize

        env = VecNormalize(env, norm_obs=True, norm_reward=True, clip_obs=10.0, clip_reward=10.0, gamma=gamma)
    config = {"task": task.name, "n_envs": n_envs, "n_tracked": n_tracked, "env_kwargs": env_kwargs, "seed": seed,
              "warm_start": warm, "warm_mode": warm_mode, "n_steps": n_steps,
              "heading_curriculum": None if curriculum is None else curriculum.to_dict()}
    cls = _ppo_class()
    history: dict = {}
    resume_state = None
    # A minibatch larger than the rollout would only be truncated (and SB3 warns).
    batch_size = min(batch_size, n_envs * n_steps)
    settings = {**config, "learning_rate": lr if not callable(lr) else "schedule",
                # (pairs as lists: the settings are compared with their JSON copy on resume)
                "log_std_init": list(log_std) if isinstance(log_std, tuple) else log_std,
                "log_std_final": list(log_std_final) if isinstance(log_std_final, tuple) else log_std_final,
                "net_arch": list(net_arch), "batch_size": batch_size, "n_epochs": n_epochs,
                "gamma": gamma, "gae_lambda": gae_lambda, "clip_range": clip_range,
                "bc_coef": bc_coef if warm else None, "config_name": config_name, "normalize": normalize,
                "warm_correction": warm_correction,
                "robust_law_gate": cfg["robust_law_gate"] if warm_correction == "gated" else None,
                "heading_curriculum": None if curriculum is None else curriculum.to_dict(),
                "robust_functional_mean": cfg["robust_functional_mean"] if task.reading == "functional" else None}
    if resume is not None:
        resume_state = _read_train_state(resume)
        ctrl = PPOController.load(resume, task, env=env, tensorboard_log=tb_log, verbose=verbose)
        _check_resume_settings(resume, resume_state["config"], ctrl.history.get("config") or {}, settings)
        model = ctrl.model
        history = ctrl.history
    else:
        per_component = isinstance(log_std, tuple)
        policy_kwargs = dict(net_arch=dict(pi=list(net_arch), vf=list(net_arch)),
                             log_std_init=log_std[0] if per_component else log_std)
        policy_kwargs.update(ppo_kwargs.pop("policy_kwargs", {}))
        policy = "MlpPolicy"
        if gate_in_policy:
            from .gated_policy import GatedResidualPolicy, GatePrior
            from .robust import design_moments

            law = raw_env.scaling.law_slice
            policy, policy_kwargs["gate"] = GatedResidualPolicy, GatePrior(
                law.start, law.stop, *design_moments(task.swarm.beta), n_tracked, tested=evidence,
                shift_means=shift_means, mean_gate=mean_gate, mean_check=mean_check).to_dict()
        model = cls(policy, env, learning_rate=lr, n_steps=n_steps, batch_size=batch_size, n_epochs=n_epochs,
                    gamma=gamma, gae_lambda=gae_lambda, clip_range=clip_range, seed=seed, device="cpu",
                    policy_kwargs=policy_kwargs, tensorboard_log=tb_log, verbose=verbose, **ppo_kwargs)
        if per_component:
            import torch as th

            with th.no_grad():  # (the optimizer holds the parameter itself: set it in place)
                model.policy.log_std.copy_(th.as_tensor(log_std, dtype=model.policy.log_std.dtype))
    scaling = raw_env.scaling
    ctrl = PPOController(model, task, scaling, n_tracked, history=history, base_controls=base,
                         obs_normalizer=env if normalize else None, residual=raw_env.template.residual,
                         action_repeat=repeat, alt_controls=alt, heading=raw_env.template.heading_feature,
                         symmetry=raw_env.template.symmetry, increments=raw_env.template.increments,
                         observe_prediction=raw_env.template.observe_prediction, law_evidence=evidence,
                         shifted_controls=shifted, heading_action=raw_env.template.heading_action,
                         observe_state=raw_env.template.observe_state)
    history = ctrl.history
    if alt is not None:
        history.setdefault("wide_plan", history_wide)
    history.setdefault("config", settings)

    t_warm = time.perf_counter()
    if gate_in_policy and resume is None:
        demos = _gated_start(model, ctrl, task, signal, seed, gamma, n_tracked, env_kwargs, bc_n_sets, bc_epochs,
                             history, progress_bar=progress_bar, alt=alt, shifted=shifted)
        obs, acts, _ = demos.flat()
        model.set_cloning(obs, acts, bc_coef, bc_steps, 512, seed)
    elif warm_correction is not None and resume is None:
        demos = _speed_start(model, ctrl, task, signal, seed, gamma, n_tracked, env_kwargs, bc_n_sets, bc_epochs,
                             history, progress_bar=progress_bar, kind=warm_correction, alt=alt, shifted=shifted,
                             shift_means=shift_means, mean_gate=mean_gate, mean_check=mean_check)
        obs, acts, _ = demos.flat()
        model.set_cloning(obs, acts, bc_coef, bc_steps, 512, seed)
    elif warm_mode == "residual" and resume is None:
        demos = _residual_start(model, task, signal, seed, gamma, n_tracked, env_kwargs, bc_n_sets, bc_epochs, history,
                                progress_bar=progress_bar)
        obs, acts, _ = demos.flat()
        model.set_cloning(obs, acts, bc_coef, bc_steps, 512, seed)
    elif warm and resume is None:
        demos = _clone(model, ctrl, task, signal, seed, gamma, n_tracked, env_kwargs, bc_n_sets, bc_epochs, bc_dagger,
                       bc_action_noise, history, progress_bar=progress_bar)
        obs, acts, _ = demos.flat()
        model.set_cloning(obs, acts, bc_coef, bc_steps, 512, seed)
    elif warm:
        with zipfile.ZipFile(resume) as zf:
            if "bc_data.npz" in zf.namelist():
                with np.load(io.BytesIO(zf.read("bc_data.npz"))) as d:
                    model.set_cloning(d["obs"], d["actions"], bc_coef, bc_steps, 512, seed)

    # Where a training's time goes (benchmarks/bench_rl.py --train-speed): the learner's own OCP solves,
    # its warm start (rollouts + cloning), PPO itself (rollouts, updates, periodic evaluations).
    timing = {"plans_s": float(history_wide["solve_s"]) if alt is not None else 0.0,
              "warm_start_s": time.perf_counter() - t_warm, "learn_s": 0.0}
    if resume_state is not None:
        obs = env.set_state(resume_state["env"])
        if normalize:
            _set_vec_normalize_state(env, resume_state["vec_normalize"])
            obs = env.normalize_obs(obs)
        model._last_obs = obs
        starts = resume_state.get("last_episode_starts")
        model._last_episode_starts = np.ones(n_envs, dtype=bool) if starts is None else np.array(starts, dtype=bool)
        model.num_timesteps = int(resume_state["num_timesteps"])
        th.set_rng_state(th.tensor(resume_state["torch_rng"], dtype=th.uint8))
        with zipfile.ZipFile(resume) as zf:
            if "best_policy.pt" in zf.namelist():
                b = th.load(io.BytesIO(zf.read("best_policy.pt")), weights_only=True)
                ctrl._best = (float(b["score"]), int(b["timesteps"]), b["state_dict"])
                ctrl._best_normalizer = resume_state.get("best_obs_normalization")
        _set_np_global_state(resume_state["numpy_global_rng"])
        if resume_state.get("bc_rng") is not None and getattr(model, "bc_rng", None) is not None:
            model.bc_rng.bit_generator.state = resume_state["bc_rng"]

    if target_cur is not None:
        history["config"]["target_curriculum"] = target_cur
    History, Checkpoint, StdSchedule = _callbacks()
    eval_seed = seed + 2_000_000
    cbs = [History(ctrl, eval_freq, eval_sets, eval_seed, env_kwargs, history, select_best)]
    if curriculum is not None:
        from .heading import progress_callback

        cbs.insert(0, progress_callback(raw_env, -(-total_timesteps * raw_env.template.n_decisions // task.n_steps)))
    if log_std_final is not None:
        n_dec = raw_env.template.n_decisions
        cbs.insert(0, StdSchedule(log_std, log_std_final, -(-total_timesteps * n_dec // task.n_steps)))
    if target_cur is not None:
        n_dec = raw_env.template.n_decisions
        cbs.insert(0, target_curriculum_callback(target_cur, raw_env, -(-total_timesteps * n_dec // task.n_steps)))
    if checkpoint_freq is not None:
        cbs.append(Checkpoint(ctrl, log_dir / "checkpoints", checkpoint_freq, config))
    if callback is not None:
        cbs.extend(callback if isinstance(callback, list) else [callback])
    done = _simulator_steps(model.num_timesteps, ctrl)
    # total_timesteps counts simulator steps; SB3 counts decisions (n_steps / n_decisions simulator steps each).
    n_dec = raw_env.template.n_decisions
    remaining = -(-max(0, total_timesteps - done) * n_dec // task.n_steps)
    if remaining > 0:
        t_learn = time.perf_counter()
        model.learn(remaining, callback=cbs, progress_bar=progress_bar, reset_num_timesteps=resume is None,
                    tb_log_name="ppo")
        timing["learn_s"] = time.perf_counter() - t_learn
    history["timing"] = timing
    history["wall_s"] = history.get("wall_s", 0.0) + time.perf_counter() - t_start
    history["timesteps"] = _simulator_steps(model.num_timesteps, ctrl)
    if log_dir is not None:
        ctrl.save(log_dir / "final.zip")
        from .._io import write_json

        write_json(log_dir / "history.json", "momentctl.rl.history", 1, {"history": history})
    return ctrl
