"""Moment-latent PPO training (paper Sec. IV-B, V-A) on stable-baselines3.

:func:`train_ppo` trains a PPO agent on a batched
:class:`~momentctl.rl.vec_env.MomentLatentVecEnv` (one fresh tracked set per environment per
episode) -- actor and critic multilayer perceptrons of three hidden layers, ``clip_range = 0.2``,
1000 episodes x 200 steps = 200k steps by default -- and returns a
:class:`~momentctl.rl.controller.PPOController`. It is a dispatcher: resolve the configuration
(:mod:`momentctl.rl.config`) and the start (cold, warm residual, robust residual or the law-gated
robust start), build the environment and the model, run the start, learn.

The warm starts begin at the OCP plan exactly (:func:`_residual_start`: a residual policy whose
output layer is zero, its critic fitted on the plan's rollouts; :func:`_gated_start`: the law gate
inside the policy, its critic fitted on the gate's own rollouts) and fine-tune with a cloning term
toward the start; the policy of the best periodic evaluation is returned (``select_best``), so
the result is never worse than the start on the evaluation sets.

Checkpoints (``checkpoint_freq``) hold the model, its optimizer, the environments' robots and
generators and the torch / numpy generator states, taken between rollouts, so
``resume=checkpoint`` continues bit-for-bit as if training had not stopped
(:mod:`momentctl.rl.checkpoint`).
"""

from __future__ import annotations

import io
import os
import time
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecNormalize

from .._io import write_json
from .._validation import check_positive_int
from ..controls import ControlSignal
from ..latent import WIDE_PREFIX, decision_step, design_moments
from ..tasks import Task
from .checkpoint import check_resume_settings, read_train_state, restore_train_state
from .config import CONFIGS, PPOConfig, StartConfig, check_log_std, get_config
from .controller import PPOController
from .curriculum import as_heading_curriculum, is_both_sides
from .env import resolve_task
from .gated_policy import GatedResidualPolicy, GatePrior
from .ppo import Checkpoint, CurriculumProgress, History, evaluate_policy_batch, ppo_class, simulator_steps
from .randomization import as_randomization
from .robust import mean_gain_check, wide_plan
from .vec_env import MomentLatentVecEnv
from .warmstart import Demonstrations, as_control_signal, behaviour_clone, ocp_rollouts

__all__ = ["train_ppo", "evaluate_policy_batch", "CONFIGS", "train_both_sides"]

#: Starts of :func:`train_ppo` (the keys of a :class:`~momentctl.rl.config.PPOConfig`).
STARTS = ("cold", "warm", "robust", "robust_law")


@dataclass
class _Plans:
    """The open-loop plans a warm start acts on: the design plan, the wide-law plan and its record."""

    signal: ControlSignal | None = None
    alt: ControlSignal | None = None
    mean_check: dict | None = None
    record: dict | None = None


def _choose_start(cfg: PPOConfig, warm: bool, rand, env_kwargs, warm_correction) -> tuple[str, Any]:
    """``(start name, resolved warm_correction)`` of a call (see :mod:`momentctl.rl.config`)."""
    if warm_correction not in (None, False, "gated"):
        raise ValueError(f"warm_correction must be None, False or 'gated', got {warm_correction!r}")
    if not warm:
        if warm_correction:
            raise ValueError("warm_correction='gated' needs warm_start (the design plan the gate acts on)")
        return "cold", None
    # The robust default: randomize= with the environment left at its default.
    if rand is not None and env_kwargs is None and warm_correction is None:
        warm_correction = "gated"
    warm_correction = warm_correction or None
    if warm_correction == "gated":
        return "robust_law", warm_correction
    return ("robust" if rand is not None else "warm"), None


def _environment_kwargs(start: StartConfig, env_kwargs: dict | None, gamma: float, rand) -> dict:
    """The environment options of the run: the start's unless given, the discount in, the family recorded."""
    env_kwargs = dict(start.env_kwargs if env_kwargs is None else env_kwargs)
    if env_kwargs.get("potential_gamma") == "gamma":
        # A potential-based reward keeps its optimum only when shaped with the learner's own discount.
        env_kwargs["potential_gamma"] = float(gamma)
    if "n_tracked" in env_kwargs:
        raise TypeError("pass n_tracked as train_ppo's own argument, not in env_kwargs")
    if "heading_curriculum" in env_kwargs:
        # env_kwargs also build the evaluation environments, which must start from the task itself.
        raise TypeError("pass heading_curriculum as train_ppo's own argument, not in env_kwargs")
    if rand is not None:
        env_kwargs["randomize"] = rand.to_dict()
    return env_kwargs


def _robust_plans(task: Task, plans: _Plans, rand, env_kwargs: dict, start: StartConfig, seed: int) -> None:
    """The second plan of the law gate (the family's widest law, re-planned after the identification
    steps) and, under the functional reading, the model check of its speed gain."""
    evidence = env_kwargs.get("observe_law") == "evidence"
    t0 = time.perf_counter()
    # With held evidence features the policy departs from the design plan at the decision step at the earliest.
    prefix = decision_step(task) if evidence else WIDE_PREFIX
    starts = start.wide_plan_starts
    try:
        wide_law, plans.alt = wide_plan(
            task,
            plans.signal,
            rand,
            seed=seed,
            prefix=prefix,
            **({} if starts is None else {"n_starts": check_positive_int(starts, "wide_plan_starts")}),
        )
        plans.record = {"law": [wide_law.center, wide_law.half_width, wide_law.a], "status": "ok"}
    except RuntimeError as exc:  # OCPSolveError included: the gate then has nothing to switch to
        plans.alt = plans.signal.clipped(task.u_max, task.v_max)
        plans.record = {"law": None, "status": f"failed, the second plan is the design plan ({exc})"[:300]}
        warnings.warn(
            f"wide-law plan failed ({exc}); the robust policy's second plan is the design plan",
            RuntimeWarning,
            stacklevel=3,
        )
    if evidence and task.reading == "functional":
        # Under the functional reading the speed gain is not exact: applied only where the model says it helps.
        plans.mean_check = mean_gain_check(task, plans.signal, plans.alt, rand)
    plans.record["solve_s"] = time.perf_counter() - t0


def _tensorboard_dir(tensorboard, log_dir: Path | None) -> str | None:
    if tensorboard is False or tensorboard is None:
        return None
    if tensorboard is True and log_dir is None:
        raise ValueError("tensorboard=True needs log_dir (the logs go to log_dir/tb); or pass tensorboard=<folder>")
    if not (isinstance(tensorboard, (str, os.PathLike)) or tensorboard is True):
        raise TypeError(f"tensorboard must be a bool or a folder, got {type(tensorboard).__name__}")
    try:
        import tensorboard as _tb  # noqa: F401  (an optional extra: checked before training starts)
    except ImportError:
        raise ImportError(
            "tensorboard=True needs the 'tensorboard' package, which is not installed (pip install tensorboard)"
        ) from None
    return str(log_dir / "tb") if tensorboard is True else os.fspath(tensorboard)


@dataclass
class _Run:
    """The resolved settings of one :func:`train_ppo` call (its start, hyperparameters, environment, plans)."""

    name: str
    warm_correction: str | None
    normalize: bool
    n_envs: int
    gamma: float
    ppo: dict
    log_std: float | tuple[float, float]
    bc: dict
    env_kwargs: dict
    curriculum: Any
    log_dir: Path | None
    checkpoint_freq: int | None
    plans: _Plans


def _resolve(task: Task, cfg: PPOConfig, a: dict) -> _Run:
    """The call's settings: the start's (:mod:`momentctl.rl.config`) where ``a`` (the call's arguments) leaves
    None, validated; the robust start's plans solved."""
    warm = a["warm_start"] is not None
    rand = as_randomization(a["randomize"])
    name, warm_correction = _choose_start(cfg, warm, rand, a["env_kwargs"], a["warm_correction"])
    start: StartConfig = getattr(cfg, name)
    pick = lambda key, default: default if a[key] is None else a[key]  # noqa: E731
    gamma = float(pick("gamma", start.gamma))
    ppo = dict(
        learning_rate=pick("learning_rate", start.learning_rate),
        batch_size=check_positive_int(pick("batch_size", start.batch_size), "batch_size"),
        n_epochs=check_positive_int(pick("n_epochs", cfg.n_epochs), "n_epochs"),
        gamma=gamma,
        gae_lambda=float(pick("gae_lambda", start.gae_lambda)),
        clip_range=a["clip_range"],
        seed=a["seed"],
        verbose=a["verbose"],
    )
    bc = {
        "coef": float(pick("bc_coef", start.bc_coef)),
        "steps": a["bc_steps"],
        "n_sets": a["bc_n_sets"],
        "epochs": check_positive_int(pick("bc_epochs", start.bc_epochs), "bc_epochs"),
    }
    env_kwargs = _environment_kwargs(start, a["env_kwargs"], gamma, rand)
    log_dir = Path(a["log_dir"]) if a["log_dir"] is not None else None
    checkpoint_freq = a["checkpoint_freq"]
    if checkpoint_freq is not None:
        checkpoint_freq = check_positive_int(checkpoint_freq, "checkpoint_freq")
        if log_dir is None:
            raise ValueError("checkpoint_freq needs log_dir (the checkpoints go to log_dir/checkpoints)")
    ppo["tensorboard_log"] = _tensorboard_dir(a["tensorboard"], log_dir)
    plans = _Plans(as_control_signal(a["warm_start"], task) if warm else None)
    if env_kwargs.get("residual") == "plans":
        if (warm_correction != "gated" and a["resume"] is None) or rand is None or not warm:
            raise ValueError(
                "residual='plans' is the law-gated robust start: pass warm_start, randomize and warm_correction='gated'"
            )
        _robust_plans(task, plans, rand, env_kwargs, start, a["seed"])
    if warm_correction == "gated" and (
        rand is None or not env_kwargs.get("observe_law") or env_kwargs.get("residual", "add") != "plans"
    ):
        raise ValueError(
            "warm_correction='gated' needs warm_start, randomize and env_kwargs with observe_law=True "
            "and residual='plans'"
        )
    return _Run(
        name,
        warm_correction,
        (cfg.normalize and not warm) if a["normalize"] is None else bool(a["normalize"]),
        check_positive_int(pick("n_envs", start.n_envs), "n_envs"),
        gamma,
        ppo,
        check_log_std(pick("log_std_init", start.log_std_init)),
        bc,
        env_kwargs,
        as_heading_curriculum(a["heading_curriculum"]),
        log_dir,
        checkpoint_freq,
        plans,
    )


def _build_env(task: Task, run: _Run, a: dict):
    """The training VecEnv (behind ``VecNormalize`` when asked), the raw one, and the settings a checkpoint and
    ``history["config"]`` record: ``(env, raw_env, env_config, settings)``."""
    warm = run.plans.signal is not None
    raw_env = env = MomentLatentVecEnv(
        task,
        n_envs=run.n_envs,
        seed=a["seed"],
        n_tracked=a["n_tracked"],
        base_controls=run.plans.signal,
        alt_controls=run.plans.alt,
        heading_curriculum=run.curriculum,
        **run.env_kwargs,
    )
    repeat = raw_env.template.action_repeat
    if warm and repeat > 1:
        raise ValueError(
            f"action_repeat={repeat} is for cold starts; a warm start replays the OCP per simulator step "
            "(pass env_kwargs without action_repeat, or action_repeat=1)"
        )
    ppo = run.ppo
    ppo["n_steps"] = (
        raw_env.template.n_decisions if a["n_steps"] is None else check_positive_int(a["n_steps"], "n_steps")
    )
    if run.normalize:
        env = VecNormalize(env, norm_obs=True, norm_reward=True, clip_obs=10.0, clip_reward=10.0, gamma=run.gamma)
    # A minibatch larger than the rollout would only be truncated (and SB3 warns).
    ppo["batch_size"] = min(ppo["batch_size"], run.n_envs * ppo["n_steps"])
    env_config = {
        "task": task.name,
        "n_envs": run.n_envs,
        "n_tracked": a["n_tracked"],
        "env_kwargs": run.env_kwargs,
        "seed": a["seed"],
        "warm_start": warm,
        "n_steps": ppo["n_steps"],
        "heading_curriculum": None if run.curriculum is None else run.curriculum.to_dict(),
    }
    lr, log_std = ppo["learning_rate"], run.log_std
    settings = {
        **env_config,
        "learning_rate": lr if not callable(lr) else "schedule",
        # (pairs as lists: the settings are compared with their JSON copy on resume)
        "log_std_init": list(log_std) if isinstance(log_std, tuple) else log_std,
        "net_arch": list(a["net_arch"]),
        "batch_size": ppo["batch_size"],
        "n_epochs": ppo["n_epochs"],
        "gamma": run.gamma,
        "gae_lambda": ppo["gae_lambda"],
        "clip_range": a["clip_range"],
        "bc_coef": run.bc["coef"] if warm else None,
        "config_name": a["config"],
        "normalize": run.normalize,
        "start": run.name,
        "warm_correction": run.warm_correction,
    }
    return env, raw_env, env_config, settings


def _new_model(env, raw_env, task, run: _Run, n_tracked: int, net_arch, ppo_kwargs: dict):
    """A fresh PPO model (with the law gate inside the policy for the robust start)."""
    log_std = run.log_std
    per_component = isinstance(log_std, tuple)
    policy_kwargs = dict(
        net_arch=dict(pi=list(net_arch), vf=list(net_arch)), log_std_init=log_std[0] if per_component else log_std
    )
    policy_kwargs.update(ppo_kwargs.pop("policy_kwargs", {}))
    policy = "MlpPolicy"
    if run.name == "robust_law":
        law = raw_env.scaling.law_slice
        evidence = raw_env.template.law_evidence
        policy, policy_kwargs["gate"] = (
            GatedResidualPolicy,
            GatePrior(
                law.start,
                law.stop,
                *design_moments(task.swarm.beta),
                n_tracked,
                tested=evidence,
                mean_check=run.plans.mean_check,
            ).to_dict(),
        )
    model = ppo_class()(policy, env, device="cpu", policy_kwargs=policy_kwargs, **run.ppo, **ppo_kwargs)
    if per_component:
        with th.no_grad():  # (the optimizer holds the parameter itself: set it in place)
            model.policy.log_std.copy_(th.as_tensor(log_std, dtype=model.policy.log_std.dtype))
    return model


def _controller(task: Task, run: _Run, env, raw_env, settings: dict, a: dict) -> tuple[PPOController, dict | None]:
    """The controller being trained, on a new model or on the checkpoint's; ``(controller, resume state or None)``."""
    history, resume_state = {}, None
    if a["resume"] is not None:
        resume_state = read_train_state(a["resume"])
        ctrl = PPOController.load(
            a["resume"], task, env=env, tensorboard_log=run.ppo["tensorboard_log"], verbose=a["verbose"]
        )
        check_resume_settings(a["resume"], resume_state["config"], ctrl.history.get("config") or {}, settings)
        model, history = ctrl.model, ctrl.history
    else:
        model = _new_model(env, raw_env, task, run, a["n_tracked"], a["net_arch"], a["ppo_kwargs"])
    t = raw_env.template
    ctrl = PPOController(
        model,
        task,
        raw_env.scaling,
        a["n_tracked"],
        history=history,
        base_controls=run.plans.signal,
        obs_normalizer=env if run.normalize else None,
        residual=t.residual,
        action_repeat=t.action_repeat,
        alt_controls=run.plans.alt,
        heading=t.features.heading,
        law_evidence=t.law_evidence,
        observe_state=t.observe_state,
    )
    if run.plans.record is not None:
        ctrl.history.setdefault("wide_plan", run.plans.record)
    ctrl.history.setdefault("config", settings)
    return ctrl, resume_state


def _start_demonstrations(ctrl: PPOController, task: Task, run: _Run, a: dict) -> Demonstrations:
    """Zero the actor's output layer, so that the policy starts exactly at its base (the OCP plan, or the law gate
    of the robust start), and fit the critic on rollouts of that start.

    Returns the rollouts labelled with the cloning targets: residual 0 (the plan), or the gate's actions (the
    cloning term of PPO then pulls the residual back to 0)."""
    model, seed, gated = ctrl.model, a["seed"], run.name == "robust_law"
    with th.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.zero_()
    if gated:
        th.manual_seed(seed)  # (PPO's action noise afterwards starts from the seed, as after the residual start)
        policy = lambda o: ctrl.normalized_actions(o, deterministic=True)  # noqa: E731
    else:
        policy = lambda o: np.zeros((o.shape[0], 2), dtype=np.float32)  # noqa: E731
    d = ocp_rollouts(
        task,
        run.plans.signal,
        run.bc["n_sets"],
        seed=seed + (1_500_000 if gated else 1_000_000),
        gamma=run.gamma,
        policy=policy,
        n_tracked=a["n_tracked"],
        base_controls=run.plans.signal,
        alt_controls=run.plans.alt,
        **run.env_kwargs,
    )
    if not gated:
        d = replace(d, actions=np.zeros_like(d.actions))
        th.manual_seed(seed)
    ctrl.history["bc_critic"] = behaviour_clone(
        model, d, epochs=run.bc["epochs"], seed=seed + (99 if gated else 0), actor=False, progress_bar=a["progress_bar"]
    )
    return replace(d, actions=model.policy.mlp_extractor.gate(d.obs)) if gated else d


def _start_cloning(ctrl: PPOController, task: Task, run: _Run, a: dict) -> None:
    """The cloning data of a warm start (the checkpoint's on resume); nothing for a cold start."""
    if run.name == "cold":
        return
    if a["resume"] is None:
        obs, acts, _ = _start_demonstrations(ctrl, task, run, a).flat()
    else:
        with zipfile.ZipFile(a["resume"]) as zf:
            if "bc_data.npz" not in zf.namelist():
                return
            with np.load(io.BytesIO(zf.read("bc_data.npz"))) as d:
                obs, acts = d["obs"], d["actions"]
    ctrl.model.set_cloning(obs, acts, run.bc["coef"], run.bc["steps"], 512, a["seed"])


def _run_start(ctrl: PPOController, task: Task, run: _Run, a: dict) -> dict:
    """The start before PPO (:func:`_start_cloning`); returns the ``timing`` record it begins."""
    t0 = time.perf_counter()
    _start_cloning(ctrl, task, run, a)
    # Where a training's time goes (benchmarks/bench_rl.py --train-speed): the learner's own OCP solves,
    # its warm start (rollouts + critic fit), PPO itself (rollouts, updates, periodic evaluations).
    return {
        "plans_s": float(run.plans.record["solve_s"]) if run.plans.record is not None else 0.0,
        "warm_start_s": time.perf_counter() - t0,
        "learn_s": 0.0,
    }


def _callbacks(ctrl: PPOController, raw_env, task: Task, run: _Run, env_config: dict, total: int, a: dict) -> list:
    """Periodic evaluations (and the best policy's selection), the curriculum's progress, checkpoints, the caller's."""
    cbs = [
        History(
            ctrl, a["eval_freq"], a["eval_sets"], a["seed"] + 2_000_000, run.env_kwargs, ctrl.history, a["select_best"]
        )
    ]
    if run.curriculum is not None:
        cbs.insert(0, CurriculumProgress(raw_env, -(-total * raw_env.template.n_decisions // task.n_steps)))
    if run.checkpoint_freq is not None:
        cbs.append(Checkpoint(ctrl, run.log_dir / "checkpoints", run.checkpoint_freq, env_config))
    callback = a["callback"]
    if callback is not None:
        cbs.extend(callback if isinstance(callback, list) else [callback])
    return cbs


def _learn(ctrl: PPOController, raw_env, task: Task, total_timesteps: int, callbacks: list, a: dict) -> float:
    """PPO up to ``total_timesteps`` simulator steps (SB3 counts decisions); returns its wall time."""
    model = ctrl.model
    done = simulator_steps(model.num_timesteps, ctrl)
    remaining = -(-max(0, total_timesteps - done) * raw_env.template.n_decisions // task.n_steps)
    if remaining <= 0:
        return 0.0
    t0 = time.perf_counter()
    model.learn(
        remaining,
        callback=callbacks,
        progress_bar=a["progress_bar"],
        reset_num_timesteps=a["resume"] is None,
        tb_log_name="ppo",
    )
    return time.perf_counter() - t0


def _finish(ctrl: PPOController, run: _Run, timing: dict, t_start: float) -> PPOController:
    """Record the run's time and length in ``history`` and save it to ``log_dir``."""
    history = ctrl.history
    history["timing"] = timing
    history["wall_s"] = history.get("wall_s", 0.0) + time.perf_counter() - t_start
    history["timesteps"] = simulator_steps(ctrl.model.num_timesteps, ctrl)
    if run.log_dir is not None:
        _save_run(ctrl, run.log_dir)
    return ctrl


def _save_run(ctrl: PPOController, log_dir) -> None:
    """``final.zip`` and ``history.json`` of a run in ``log_dir``."""
    ctrl.save(Path(log_dir) / "final.zip")
    write_json(Path(log_dir) / "history.json", "momentctl.rl.history", 1, {"history": ctrl.history})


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
    eval_freq: int = 4,
    eval_sets: int = 16,
    select_best: bool = True,
    verbose: int = 0,
    config: str = "default",
    normalize: bool | None = None,
    randomize=None,
    warm_correction: str | bool | None = None,
    heading_curriculum=None,
    **ppo_kwargs: Any,
) -> PPOController:
    """Train moment-latent PPO on ``task`` (docs/learners.md: the starts, their settings, save and load).

    Parameters
    ----------
    task : Task or str
    total_timesteps : int, default 200_000
        Simulator steps, whatever the action repeat; rounded up to whole rollouts.
    warm_start : ControlSignal or OCPSolution, optional
        The plan of a warm start (a residual policy on it); None: cold start.
    seed : int, default 0
        Seeds PPO (torch, numpy, action sampling) and the environments (env ``i``: ``seed + i``).
    n_envs, learning_rate, log_std_init, batch_size, n_epochs, gamma, gae_lambda, bc_coef, bc_epochs : optional
        Override the start's :class:`~momentctl.rl.config.StartConfig` (None: the configuration's);
        ``log_std_init`` may be a pair ``(turn, speed)``, each in [-20, 2].
    callback : SB3 callback or list, optional
    progress_bar : bool, default True
    log_dir : path-like, optional
        Folder for checkpoints, TensorBoard logs, ``final.zip`` and ``history.json``.
    checkpoint_freq : int, optional
        A resumable checkpoint every this many timesteps under ``log_dir/checkpoints``.
    resume : path-like, optional
        Continue such a checkpoint (same task, seed, warm start and settings: checked) up to ``total_timesteps``.
    tensorboard : bool or path-like, default False
        SB3's scalars and every periodic evaluation (True: ``log_dir/tb``; needs ``tensorboard``).
    n_tracked : int, default 30
        Robots tracked per episode (paper: 30).
    env_kwargs : dict, optional
        :class:`~momentctl.rl.env.MomentLatentEnv` options; default the start's.
    net_arch : tuple of int, default (64, 64, 64)
        Hidden layers of the actor and of the critic (separate tanh networks).
    n_steps : int, optional
        Decisions per environment per rollout; default one episode.
    clip_range : float, default 0.2
    bc_n_sets, bc_steps : int, default 256, 20
        Tracked sets of the start's rollouts; cloning minibatch steps after every PPO update (warm starts).
    eval_freq, eval_sets : int, default 4, 16
        A deterministic evaluation on ``eval_sets`` fixed tracked sets every ``eval_freq`` rollouts (0: never).
    select_best : bool, default True
        Return the policy of the evaluation with the lowest final error of the infinite swarm (the
        start's own evaluation included; needs ``eval_freq > 0``).
    verbose : int, default 0
    config : {"default", "paper", "moments", "normalized"}, default "default"
        Named settings (:data:`momentctl.rl.config.CONFIGS`).
    normalize : bool, optional
        Train behind SB3's ``VecNormalize`` (cold starts; default the configuration's).
    randomize : DomainRandomization, bool or dict, optional
        Domain-randomized training episodes (:mod:`momentctl.rl.randomization`; True: the default family).
    warm_correction : {None, False, "gated"}, optional
        ``"gated"``: the law-gated robust start (needs ``warm_start``, ``randomize`` and ``env_kwargs`` with
        ``observe_law`` and ``residual="plans"``); None: ``"gated"`` when ``randomize`` is given with
        ``env_kwargs`` left at None; False: the residual start.
    heading_curriculum : HeadingCurriculum, dict, number or bool, optional
        Initial-heading curriculum (:mod:`momentctl.rl.curriculum`); ``{"sign": "both", ...}`` trains both
        sides (:func:`train_both_sides`). Default: the configuration's cold curriculum when nothing else is given.
    **ppo_kwargs
        Passed to ``stable_baselines3.PPO`` (``ent_coef``, ``vf_coef``, ``max_grad_norm``, ...).

    Returns
    -------
    PPOController
        ``history`` holds the learning curve (``rollouts``, ``evals``), the start's fits, the settings,
        the wall time and where it went (``timing``).
    """
    call = dict(locals())
    task = resolve_task(task)
    total_timesteps = check_positive_int(total_timesteps, "total_timesteps")
    cfg = get_config(config, task.reading)
    if heading_curriculum is None and warm_start is None and randomize is None and env_kwargs is None:
        # A configuration's cold curriculum goes with its cold environment (an explicit env_kwargs replaces both).
        heading_curriculum = cfg.cold.heading_curriculum
    if is_both_sides(heading_curriculum):
        kw = {k: v for k, v in call.items() if k not in ("task", "total_timesteps", "ppo_kwargs", "heading_curriculum")}
        return train_both_sides(train_ppo, task, total_timesteps, dict(heading_curriculum), {**kw, **ppo_kwargs})
    t_start = time.perf_counter()
    th.set_num_threads(1)
    run = _resolve(task, cfg, {**call, "heading_curriculum": heading_curriculum})
    env, raw_env, env_config, settings = _build_env(task, run, call)
    ctrl, resume_state = _controller(task, run, env, raw_env, settings, call)
    timing = _run_start(ctrl, task, run, call)
    if resume_state is not None:
        restore_train_state(ctrl.model, ctrl, env, resume, resume_state, run.normalize, run.n_envs)
    callbacks = _callbacks(ctrl, raw_env, task, run, env_config, total_timesteps, call)
    timing["learn_s"] = _learn(ctrl, raw_env, task, total_timesteps, callbacks, call)
    return _finish(ctrl, run, timing, t_start)


def train_both_sides(train, task, total_timesteps: int, curriculum: dict, kwargs: dict):
    """Continuation on BOTH sides, half the budget each; the side whose policy scores better wins.

    ``train`` is :func:`train_ppo`; each side gets ``total_timesteps // 2``
    simulator steps (the second the remainder) and the curriculum with ``sign`` +1 or -1, same
    seed. The score is the training's own periodic evaluation on the task's start (the selected
    evaluation's infinite-swarm final error ratio, or the last one without ``select_best``): no
    test swarm is used; with ``eval_freq=0`` each side's final policy is evaluated once on the same
    tracked sets instead. The winner's ``history["sides"]`` records both scores.

    With ``log_dir`` each side logs to its own sub-folder ``log_dir/side+1`` / ``log_dir/side-1``
    (checkpoints, TensorBoard, ``final.zip``, ``history.json``), and the winner is written to
    ``log_dir/final.zip`` and ``log_dir/history.json`` as a one-sided run would. ``resume`` (a
    checkpoint of one side; the side is read from the checkpoint) continues that side, then
    reuses the other side's ``final.zip`` where it finished, else trains it: the same two
    policies and the same choice as the uninterrupted run.
    """
    kwargs = dict(kwargs)
    # Without periodic evaluations each side's returned policy is evaluated once, on the tracked sets the
    # periodic evaluations would have used (train_ppo's seed + 2_000_000).
    final_only = kwargs.get("eval_freq", 4) is not None and kwargs.get("eval_freq", 4) <= 0
    log_dir = kwargs.pop("log_dir", None)
    resume = kwargs.pop("resume", None)
    if kwargs.get("checkpoint_freq") is not None and log_dir is None:
        raise ValueError("checkpoint_freq needs log_dir (the checkpoints go to log_dir/side+1|-1/checkpoints)")
    tb = kwargs.pop("tensorboard", False)
    resumed_sign = None
    if resume is not None:
        if not Path(resume).is_file():
            raise ValueError(f"resume {str(resume)!r}: no such checkpoint file")
        saved = (read_train_state(resume)["config"].get("heading_curriculum") or {}).get("sign")
        if saved not in (1, -1):
            raise ValueError(
                f"resume {resume}: not a checkpoint of a two-sided heading curriculum run (no side stored)"
            )
        resumed_sign = int(saved)
        if log_dir is None:  # the checkpoint sits in log_dir/side<s>/checkpoints
            log_dir = Path(resume).resolve().parent.parent.parent
    half = int(total_timesteps) // 2
    steps = {1: half, -1: int(total_timesteps) - half}
    out, scores = {}, {}
    for sign in (1, -1):
        side_dir = None if log_dir is None else Path(log_dir) / f"side{sign:+d}"
        side_tb = tb if tb is False or tb is None else (True if tb is True else Path(tb) / f"side{sign:+d}")
        if sign != resumed_sign and resume is not None and side_dir is not None and (side_dir / "final.zip").is_file():
            ctrl = PPOController.load(side_dir / "final.zip", task)
        else:
            ctrl = train(
                task,
                steps[sign],
                heading_curriculum={**curriculum, "sign": sign},
                log_dir=side_dir,
                resume=resume if sign == resumed_sign else None,
                tensorboard=side_tb,
                **kwargs,
            )
        if final_only:
            seed = int(kwargs.get("seed", 0)) + 2_000_000
            scores[sign] = float(
                evaluate_policy_batch(ctrl, int(kwargs.get("eval_sets", 16)), seed)["swarm_final_ratio"]
            )
        else:
            sel = ctrl.history.get("selected") or ctrl.history["evals"][-1]
            scores[sign] = float(sel["swarm_final_ratio"])
        out[sign] = ctrl
    best = min(scores, key=lambda s: (scores[s], -s))
    ctrl = out[best]
    ctrl.history["sides"] = {
        "scores": {str(s): v for s, v in scores.items()},
        "chosen": best,
        "timesteps": {"1": half, "-1": int(total_timesteps) - half},
        "wall_s": sum(c.history.get("wall_s", 0.0) for c in out.values()),
        "timing": {str(s): c.history.get("timing", {}) for s, c in out.items()},
    }
    # The call trained both sides: its time split is the sum of theirs.
    keys = {k for c in out.values() for k, v in c.history.get("timing", {}).items() if isinstance(v, (int, float))}
    ctrl.history["timing"] = {
        k: sum(float(c.history.get("timing", {}).get(k) or 0.0) for c in out.values()) for k in keys
    }
    if log_dir is not None:
        _save_run(ctrl, log_dir)
    return ctrl
