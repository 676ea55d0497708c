"""Nominal-heading observation and a one-sided initial-heading curriculum (issue 11, cold PPO).

Why (benchmarks/results/rl.md, "Cold PPO, session 3"): with the tasks' fixed initial heading
the straight drive toward the target is a saddle of the final error (the mirror-symmetric tasks
give left and right turns the same value, so the policy gradient of the mean turn rate is zero
at ``u = 0``), and cold PPO stays on it. Two options break that symmetry without any OCP:

* :class:`HeadingFeature` (env option ``observe_heading``): the policy also observes the
  NOMINAL heading ``theta0 + mu0 U(t)``, ``U(t) = sum_l u_l tau`` (the integral of the
  broadcast turn rate, ``mu0 = E[beta]`` of the design law, ``theta0`` the task's fixed initial
  heading), as ``(cos, sin)`` and optionally ``U / pi`` itself. The controller knows it exactly in
  closed loop (it broadcast the inputs), so the observation needs nothing from the test swarm;
  it makes a turning maneuver a function of the observed state instead of the time alone.
* :class:`HeadingCurriculum` (training option ``heading_curriculum``): each training episode
  starts with every robot's heading (and the infinite swarm's) offset by ``delta ~ U(0,
  Delta(p))`` -- ONE-SIDED, so the family of optimal maneuvers is followed on one branch --
  with ``Delta`` annealed linearly from ``max_offset`` to ``final_offset`` over the first
  ``anneal_fraction`` of training (``p`` = training progress in [0, 1]). With ``delta > 0`` the
  straight drive is not available and the first-order gradient says which way to turn;
  continuation to ``delta -> 0+`` keeps the policy on one side of the saddle. Evaluation episodes
  always start from the task's own heading.
"""

from __future__ import annotations

import numbers
from dataclasses import asdict, dataclass

import numpy as np

from ..distributions import Fixed
from ..tasks import Task

__all__ = ["HeadingFeature", "HeadingCurriculum", "as_heading_curriculum"]


@dataclass(frozen=True)
class HeadingFeature:
    """Features of the nominal heading ``theta0 + mu0 U`` (see the module docstring).

    Attributes
    ----------
    theta0 : float
        The task's fixed initial heading (rad).
    mu0 : float
        Mean of the design beta law (dimensionless).
    tau : float
        Simulator step (s): ``U`` grows by ``u tau`` per step.
    with_turn : bool, default True
        Also observe ``U / pi`` (clipped by the observation's ``obs_clip``): how far the swarm
        has turned in total, which sets the heading spread ``std(beta) |U|``.
    """

    theta0: float
    mu0: float
    tau: float
    with_turn: bool = True

    @classmethod
    def for_task(cls, task: Task, with_turn: bool = True) -> "HeadingFeature":
        """The feature of ``task``; ValueError when its initial heading is not a fixed value."""
        heading = task.swarm.heading
        if not isinstance(heading, Fixed):
            raise ValueError(f"observe_heading needs a fixed initial heading (a known theta0), task {task.name!r} has "
                             f"{heading!r}")
        return cls(float(heading.value), float(task.swarm.beta.mean()), float(task.tau), bool(with_turn))

    @property
    def n_features(self) -> int:
        return 3 if self.with_turn else 2

    def features(self, turn: np.ndarray, offset: np.ndarray | float = 0.0) -> np.ndarray:
        """Features ``(..., n_features)`` for turn integrals ``U`` (shape (...), rad / unit beta).

        ``offset`` (shape broadcastable to ``turn``): a training episode's initial-heading
        offset (0 in closed loop on the task).
        """
        turn = np.asarray(turn, dtype=float)
        h = self.theta0 + np.asarray(offset, dtype=float) + self.mu0 * turn
        parts = [np.cos(h), np.sin(h)] + ([turn / np.pi] if self.with_turn else [])
        return np.stack(np.broadcast_arrays(*parts), axis=-1)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "HeadingFeature":
        return cls(float(d["theta0"]), float(d["mu0"]), float(d["tau"]), bool(d.get("with_turn", True)))


def _real(x, name: str, low: float, high: float, *, low_open: bool = False) -> float:
    if isinstance(x, bool) or not isinstance(x, numbers.Real) or not np.isfinite(x) or x > high or x < low or (
            low_open and x <= low):
        side = "(" if low_open else "["
        raise ValueError(f"{name} must be a number in {side}{low}, {high}], got {x!r}")
    return float(x)


@dataclass(frozen=True)
class HeadingCurriculum:
    """One-sided, annealed initial-heading offsets of training episodes (see the module docstring).

    Attributes
    ----------
    max_offset : float, default 1.2
        ``Delta`` at the start of training (rad, in [0, pi]; 1.2 rad ~ 69 degrees).
    anneal_fraction : float, default 0.5
        Fraction of training over which ``Delta`` falls linearly to ``final_offset``, in (0, 1].
    final_offset : float, default 0.0
        ``Delta`` after the anneal (rad, in [0, max_offset]); 0: the task itself.
    zero_fraction : float, default 0.0
        Probability that an episode starts from the task's own heading whatever ``Delta`` is
        (one-sided offsets mixed with ``delta = 0`` episodes), in [0, 1].
    sign : {1, -1}, default 1
        The side: offsets are ``sign * delta`` (counter-clockwise for 1). On a mirror-symmetric
        task both sides are equivalent; on another task they lead to different branches (see
        rl.md, "Cold PPO, session 3").
    """

    max_offset: float = 1.2
    anneal_fraction: float = 0.5
    final_offset: float = 0.0
    zero_fraction: float = 0.0
    sign: int = 1

    def __post_init__(self):
        if self.sign not in (1, -1) or isinstance(self.sign, bool):
            raise ValueError(f"heading_curriculum sign must be 1 or -1, got {self.sign!r}")
        object.__setattr__(self, "sign", int(self.sign))
        object.__setattr__(self, "max_offset", _real(self.max_offset, "heading_curriculum max_offset", 0.0, np.pi))
        object.__setattr__(self, "anneal_fraction",
                           _real(self.anneal_fraction, "heading_curriculum anneal_fraction", 0.0, 1.0, low_open=True))
        object.__setattr__(self, "final_offset",
                           _real(self.final_offset, "heading_curriculum final_offset", 0.0, self.max_offset))
        object.__setattr__(self, "zero_fraction", _real(self.zero_fraction, "heading_curriculum zero_fraction", 0.0, 1.0))

    def bound(self, progress: float) -> float:
        """``Delta`` at training progress ``progress`` in [0, 1] (clipped)."""
        f = min(1.0, max(0.0, float(progress)) / self.anneal_fraction)
        return self.max_offset + (self.final_offset - self.max_offset) * f

    def draw(self, rng: np.random.Generator, progress: float) -> float:
        """One episode's offset: ``sign * delta``, ``delta`` in ``[0, Delta(progress)]`` (always two draws from ``rng``)."""
        x, z = rng.random(2)
        return 0.0 if z < self.zero_fraction else float(self.sign * x * self.bound(progress))

    def to_dict(self) -> dict:
        return asdict(self)


def as_heading_curriculum(x) -> HeadingCurriculum | None:
    """``None``/``False`` -> None; ``True`` -> the default curriculum; a number -> that ``max_offset``;
    a dict -> :class:`HeadingCurriculum` keyword arguments; a curriculum passes through."""
    if x is None or x is False:
        return None
    if x is True:
        return HeadingCurriculum()
    if isinstance(x, HeadingCurriculum):
        return x
    if isinstance(x, numbers.Real) and not isinstance(x, bool):
        return HeadingCurriculum(max_offset=float(x))
    if isinstance(x, dict):
        try:
            return HeadingCurriculum(**x)
        except TypeError as exc:
            raise TypeError(f"heading_curriculum: {exc} (keys: max_offset, anneal_fraction, final_offset, "
                            "zero_fraction, sign)") from None
    raise TypeError(f"heading_curriculum must be None, a bool, a number (max offset, rad), a dict or a "
                    f"HeadingCurriculum, got {type(x).__name__}")


def progress_callback(vec_env, total_decisions: int):
    """SB3 callback setting ``vec_env.curriculum_progress = num_timesteps / total_decisions`` before
    every rollout (the episodes reset at the end of a rollout draw at the progress of its start; a
    resumed run follows the same schedule)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class CurriculumProgress(BaseCallback):
        def _set(self):
            vec_env.curriculum_progress = min(1.0, self.num_timesteps / max(1, int(total_decisions)))

        def _on_training_start(self):
            self._set()

        def _on_rollout_start(self):
            self._set()

        def _on_step(self):
            return True

    return CurriculumProgress()


def is_both_sides(x) -> bool:
    """Whether ``heading_curriculum`` asks for both sides (``{"sign": "both", ...}``)."""
    return isinstance(x, dict) and x.get("sign") == "both"


def train_both_sides(train, task, total_timesteps: int, curriculum: dict, kwargs: dict):
    """Continuation on BOTH sides, half the budget each; the side whose policy scores better wins.

    ``train`` is :func:`~momentctl.rl.train.train_ppo`; each side gets ``total_timesteps // 2``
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
    from pathlib import Path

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
        from .train import _read_train_state

        if not Path(resume).is_file():
            raise ValueError(f"resume {str(resume)!r}: no such checkpoint file")
        saved = (_read_train_state(resume)["config"].get("heading_curriculum") or {}).get("sign")
        if saved not in (1, -1):
            raise ValueError(f"resume {resume}: not a checkpoint of a two-sided heading curriculum run (no side stored)")
        resumed_sign = int(saved)
        if log_dir is None:  # the checkpoint sits in log_dir/side<s>/checkpoints
            log_dir = Path(resume).resolve().parent.parent.parent
    half = int(total_timesteps) // 2
    steps = {1: half, -1: int(total_timesteps) - half}
    out, scores = {}, {}
    for sign in (1, -1):
        side_dir = None if log_dir is None else Path(log_dir) / f"side{sign:+d}"
        side_tb = tb if tb is False or tb is None else (True if tb is True else Path(tb) / f"side{sign:+d}")
        if sign == resumed_sign:
            ctrl = train(task, steps[sign], heading_curriculum={**curriculum, "sign": sign}, log_dir=side_dir,
                         resume=resume, tensorboard=side_tb, **kwargs)
        elif resume is not None and side_dir is not None and (side_dir / "final.zip").is_file():
            from .controller import PPOController

            ctrl = PPOController.load(side_dir / "final.zip", task)
        else:
            ctrl = train(task, steps[sign], heading_curriculum={**curriculum, "sign": sign}, log_dir=side_dir,
                         tensorboard=side_tb, **kwargs)
        sel = ctrl.history.get("selected")
        if final_only:
            from .train import evaluate_policy_batch

            scores[sign] = float(evaluate_policy_batch(ctrl, int(kwargs.get("eval_sets", 16)),
                                                       int(kwargs.get("seed", 0)) + 2_000_000)["swarm_final_ratio"])
        else:
            scores[sign] = float(sel["swarm_final_ratio"] if sel else ctrl.history["evals"][-1]["swarm_final_ratio"])
        out[sign] = ctrl
    best = min(scores, key=lambda s: (scores[s], -s))
    ctrl = out[best]
    ctrl.history["sides"] = {"scores": {str(s): v for s, v in scores.items()}, "chosen": best,
                             "timesteps": {"1": half, "-1": int(total_timesteps) - half},
                             "wall_s": sum(c.history.get("wall_s", 0.0) for c in out.values()),
                             "timing": {str(s): c.history.get("timing", {}) for s, c in out.items()}}
    # The call trained both sides: its time split is the sum of theirs.
    keys = {k for c in out.values() for k, v in c.history.get("timing", {}).items() if isinstance(v, (int, float))}
    ctrl.history["timing"] = {k: sum(float(c.history.get("timing", {}).get(k) or 0.0) for c in out.values()) for k in keys}
    if log_dir is not None:
        from .._io import write_json

        ctrl.save(Path(log_dir) / "final.zip")
        write_json(Path(log_dir) / "history.json", "momentctl.rl.history", 1, {"history": ctrl.history})
    return ctrl
