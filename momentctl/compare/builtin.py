"""Built-in controllers for comparisons.

* :class:`ZeroController` -- no input: the swarm keeps its initial pattern (the reference a
  controller must beat).
* :class:`CentroidController` -- what a user without this toolbox would do: turn toward the
  target's mean and drive there at nominal beta. Closed loop by default (it re-aims at the
  tracked robots' centroid every step and dead-reckons the nominal heading); open loop on
  request (one turn, one straight run, planned from the initial pattern's mean).
* :class:`OCPController` -- :func:`momentctl.ocp.solve_ocp` on ``n_robots`` sampled robots
  (``ensemble="samples"``) or on the infinite swarm (``ensemble="quadrature"``).
* :class:`OCPOracle` -- a reference, not a controller: the infinite-swarm OCP solved from t = 0
  with the evaluation swarm's TRUE beta law (``ocp-oracle``; the one controller told the law).
* :class:`PPO` -- :func:`momentctl.rl.train_ppo`, cold or warm-started from an OCP solution;
  or a pre-trained :class:`momentctl.rl.PPOController` (object or saved file) evaluated as is.
* :class:`AdaptiveMPC` -- :mod:`momentctl.mpc`: beta identification from the tracked robots and
  shrinking-horizon re-planning of the infinite-swarm OCP (closed loop).
* :class:`EnsembleSteering` -- :mod:`momentctl.steering`: Becker & Bretl's turn-then-drive
  baseline (open loop).
* :class:`APG` -- :func:`momentctl.apg.train_apg`, analytic policy gradients through the exact
  swarm model, optionally warm-started from an OCP solution; or a pre-trained
  :class:`momentctl.apg.APGController`.

The OCP, PPO and APG modules are imported only when such a controller is prepared, so this module
(and ``import momentctl.compare``) stays free of casadi and torch.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..controls import ControlSignal
from ..tasks import Task
from .core import Controller, Prepared

__all__ = [
    "ZeroController",
    "CentroidController",
    "CentroidPolicy",
    "OCPController",
    "OCPOracle",
    "presolve_shared",
    "PPO",
    "AdaptiveMPC",
    "EnsembleSteering",
    "APG",
]


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _for_seed(pretrained, seed: int, name: str):
    """A pre-trained policy, or the one for ``seed`` from a ``{seed: policy}`` mapping."""
    if not isinstance(pretrained, dict):
        return pretrained
    if seed not in pretrained:
        raise ValueError(f"{name}: no pre-trained policy for seed {seed}; have seeds {sorted(pretrained)}")
    return pretrained[seed]


def _warm_start(ws, task: Task, seed: int):
    """``(warm start, its compute time)``: an OCPController is solved for (task, seed) (its cached
    solution is reused when it is also in the comparison). The warm start's own solve is part of the
    learner's cost, even when the same OCP also appears, with that cost, in its own row."""
    if isinstance(ws, OCPController):
        ws = ws.solution(task, seed)
    extra = (
        0.0
        if isinstance(ws, ControlSignal) or ws is None
        else (float(getattr(ws, "solve_time", 0.0) or 0.0) + float(getattr(ws, "build_time", 0.0) or 0.0))
    )
    return ws, extra


def _nominal(task: Task) -> tuple[float, float]:
    """Nominal beta (the law's mean) and the circular mean of the initial heading."""
    beta = task.swarm.beta.mean()
    th, w = task.swarm.heading.quadrature(64)
    c, s = float(np.dot(w, np.cos(th))), float(np.dot(w, np.sin(th)))
    heading = float(np.arctan2(s, c)) if np.hypot(c, s) > 1e-9 else 0.0
    return float(beta), heading


class ZeroController(Controller):
    """``u = v = 0`` throughout: the final pattern is the initial one."""

    name = "zero"

    def __init__(self, name: str = "zero"):
        self.name = name

    def prepare(self, task, seed):
        return Prepared(ControlSignal.zeros(task.T, task.tau), 0.0)


@dataclass
class CentroidPolicy:
    """Closed-loop centroid steering (see :class:`CentroidController`).

    Each step: aim at ``target_mean - centroid(tracked)``; turn the dead-reckoned nominal
    heading toward it as fast as ``u_max`` allows; drive at ``gain * distance / (beta tau)``
    (saturated at ``v_max``) scaled by ``cos(heading error)`` and only when that error is below
    ``drive_angle``; stop inside ``tolerance``.
    """

    gain: float = 0.5
    drive_angle: float = np.pi / 6
    tolerance: float = 0.02
    name: str = "centroid"

    def reset(self, task, rng) -> None:
        self._task = task
        self._beta, self._theta = _nominal(task)
        self._goal = np.asarray(task.target.mean(), dtype=float)

    def act(self, step, t, tracked_positions):
        task, b = self._task, self._beta
        d = self._goal - np.mean(tracked_positions, axis=0)
        dist = float(np.hypot(*d))
        if dist < self.tolerance:
            return 0.0, 0.0
        err = float(_wrap(np.arctan2(d[1], d[0]) - self._theta))
        u = float(np.clip(err / (b * task.tau), -task.u_max, task.u_max))
        # Dead reckoning: the sensors see positions only, so the nominal heading is integrated.
        self._theta = float(_wrap(self._theta + b * u * task.tau))
        rem = float(_wrap(err - b * u * task.tau))
        v = 0.0
        if abs(rem) < self.drive_angle:
            v = float(np.clip(self.gain * dist * np.cos(rem) / (b * task.tau), 0.0, task.v_max))
        return u, v


class CentroidController(Controller):
    """Naive steering of the swarm's centroid to the target's mean, at nominal beta.

    Parameters
    ----------
    closed_loop : bool, default True
        True: :class:`CentroidPolicy`, feedback on the tracked robots' centroid (with a
        dead-reckoned nominal heading: the robots' headings are not observed). False: an open
        loop plan from the exact initial mean -- turn at ``u_max`` to face the target mean
        (nominal beta), then drive the distance at ``v_max``, then stop.
    gain : float, default 0.5
        Closed loop: fraction of the remaining distance covered per step (before saturation).
    name : str, default "centroid" (closed loop) / "centroid-open" (open loop)
    """

    def __init__(self, closed_loop: bool = True, gain: float = 0.5, name: str | None = None):
        self.closed_loop = bool(closed_loop)
        if not 0 < gain <= 1:
            raise ValueError(f"gain must lie in (0, 1], got {gain}")
        self.gain = float(gain)
        self.name = name or ("centroid" if self.closed_loop else "centroid-open")

    def prepare(self, task, seed):
        if self.closed_loop:
            return Prepared(CentroidPolicy(gain=self.gain, name=self.name), 0.0)
        t0 = time.perf_counter()
        sig = self.plan(task)
        return Prepared(sig, time.perf_counter() - t0)

    @staticmethod
    def plan(task: Task) -> ControlSignal:
        """The open-loop turn-then-drive signal for ``task`` (nominal beta, exact initial mean)."""
        b, th0 = _nominal(task)
        d = np.asarray(task.target.mean()) - np.asarray(task.swarm.initial.mean())
        N, tau = task.n_steps, task.tau
        u, v = np.zeros(N), np.zeros(N)
        dist = float(np.hypot(*d))
        if dist > 0:
            turn = float(_wrap(np.arctan2(d[1], d[0]) - th0))
            # Whole steps at u_max, then one partial step: the nominal robot ends exactly aligned.
            rate = task.u_max * b * tau
            n_full = int(abs(turn) // rate)
            l = min(n_full, N)
            u[:l] = np.sign(turn) * task.u_max
            rest = abs(turn) - n_full * rate
            if l < N and rest > 1e-12:
                u[l] = np.sign(turn) * rest / (b * tau)
                l += 1
            step = task.v_max * b * tau
            n_drive = int(dist // step)
            e = min(l + n_drive, N)
            v[l:e] = task.v_max
            rest = dist - (e - l) * step
            if e < N and rest > 1e-12:
                v[e] = rest / (b * tau)
        return ControlSignal(task.times, u, v, {"name": "centroid-open"})


class OCPController(Controller):
    """The optimal-control baseline, :func:`momentctl.ocp.solve_ocp`.

    Parameters
    ----------
    ensemble : {"samples", "quadrature"}, default "samples"
        ``"samples"``: the OCP on ``n_robots`` robots drawn with the prepare seed;
        ``"quadrature"``: on the infinite swarm (beta integrated by quadrature).
    n_robots : int, default 30
    name : str, optional
        Default ``"ocp-30"`` / ``"ocp-inf"``.
    **solve_kwargs
        Passed to ``solve_ocp``.

    Notes
    -----
    The compute time is ``build_time + solve_time`` reported by the solver. The solution of
    each (task, seed) is kept in :attr:`solutions` so that :class:`PPO` can warm-start from it
    without solving twice.
    """

    def __init__(self, ensemble: str = "samples", n_robots: int = 30, name: str | None = None, **solve_kwargs):
        if ensemble not in ("samples", "quadrature"):
            raise ValueError(f"ensemble must be 'samples' or 'quadrature', got {ensemble!r}")
        self.ensemble = ensemble
        self.n_robots = int(n_robots)
        self.solve_kwargs = solve_kwargs
        self.name = name or (f"ocp-{self.n_robots}" if ensemble == "samples" else "ocp-inf")
        self.solutions: dict = {}

    def solution(self, task: Task, seed: int):
        """The (cached) OCPSolution for ``(task, seed)``.

        Looked up by the task object's identity, which survives pickling together with the
        comparison's task: a solution computed before the jobs were sent to worker processes
        (:func:`presolve_shared`) is found there.
        """
        key = (id(task), int(seed))
        hit = self.solutions.get(key)
        if hit is not None and hit[0] is task:
            return hit[1]
        for (_, s), (t, sol) in self.solutions.items():
            if s == int(seed) and t is task:
                return sol
        from ..ocp import solve_ocp  # lazy: casadi

        sol = solve_ocp(task, ensemble=self.ensemble, n_robots=self.n_robots, seed=int(seed), **self.solve_kwargs)
        self.solutions[key] = (task, sol)
        return sol

    def prepare(self, task, seed):
        sol = self.solution(task, seed)
        info = {
            "solve_time": float(getattr(sol, "solve_time", np.nan)),
            "build_time": float(getattr(sol, "build_time", np.nan)),
        }
        for attr in ("status", "success", "objective"):
            if hasattr(sol, attr):
                val = getattr(sol, attr)
                info[attr] = val if isinstance(val, (str, bool, int, float)) else str(val)
        ct = np.nansum([info["solve_time"], info["build_time"]])
        return Prepared(sol.controls, float(ct), info)


def presolve_shared(controllers, task: Task, seeds) -> float:
    """Solve, once per seed in this process, every OCPController that several ``controllers`` start from.

    Why: the jobs of a comparison run in separate worker processes, each with its own copy of the
    controllers, so ``ocp-inf`` and the controllers warm-started from it (``mpc``, ``ppo-warm``,
    ``ppo-robust``, ``apg``) would each solve the same OCP again. Solved here, the solutions travel
    with the controllers to the workers (:meth:`OCPController.solution`); every controller's
    compute column still carries the OCP's build and solve time, as before.

    Returns
    -------
    float
        Wall seconds spent.
    """
    t0 = time.perf_counter()
    users: dict[int, list] = {}
    for c in controllers:
        for ref in (c, getattr(c, "warm_start", None), getattr(c, "initial", None)):
            if isinstance(ref, OCPController) and not getattr(ref, "knows_true_law", False):
                users.setdefault(id(ref), [ref, 0])[1] += 1
                break
    for ref, n in users.values():
        if n > 1:
            for s in seeds:
                ref.solution(task, int(s))
    return time.perf_counter() - t0


class OCPOracle(OCPController):
    """REFERENCE ONLY, told the true law: the infinite-swarm OCP solved from t = 0 for the beta law the
    evaluation swarm is actually drawn from (CLI ``ocp-oracle``).

    No real controller knows the batch's law (the adaptive MPC must identify it from the tracked
    robots); this row shows what knowing it from the start is worth, i.e. the W2 an adaptive
    controller can at best approach. :attr:`knows_true_law` makes :func:`momentctl.compare.compare`
    prepare it once per scenario with that scenario's law (under the nominal scenario it is
    ``ocp-inf``); no other built-in controller has it.

    Parameters
    ----------
    name : str, default "ocp-oracle"
    **solve_kwargs
        Passed to ``solve_ocp``.
    """

    knows_true_law = True

    def __init__(self, name: str = "ocp-oracle", **solve_kwargs):
        super().__init__("quadrature", name=name, **solve_kwargs)

    def prepare(self, task, seed):
        out = super().prepare(task, seed)
        return Prepared(
            out.control, out.compute_time, {**out.info, "knows_true_law": True, "law": repr(task.swarm.beta)}
        )


class PPO(Controller):
    """Moment-latent PPO (:func:`momentctl.rl.train_ppo`), trained per seed or pre-trained.

    Parameters
    ----------
    total_timesteps : int, default 200_000
        Training budget per seed (paper: 1000 episodes of 200 steps).
    warm_start : None, OCPController, OCPSolution or ControlSignal, default None
        None: cold start. An :class:`OCPController` is solved for the same (task, seed) (its
        cached solution is reused if it is also in the comparison).
    pretrained : PPOController, path, or dict seed -> (PPOController or path), optional
        Skip training and evaluate this policy (its compute time is 0, or the training time it
        recorded as ``train_time``).
    name : str, optional
        Default ``"ppo-cold"`` / ``"ppo-warm"`` / ``"ppo-robust"`` (warm with ``randomize``) /
        ``"ppo"`` (pre-trained).
    randomize : DomainRandomization, bool or dict, optional
        Domain-randomized training (``train_ppo``'s ``randomize``; :mod:`momentctl.rl.randomization`).
    **train_kwargs
        Passed to ``train_ppo``.

    Notes
    -----
    The compute time of a warm-started PPO is its training wall time plus the warm-start
    OCP's ``build_time + solve_time`` (an OCPSolution's; 0 for a bare ControlSignal), also when
    that OCP is in the comparison too (it is solved once and cached, see
    :attr:`OCPController.solutions`). ``info`` splits the two.
    """

    def __init__(
        self,
        total_timesteps: int = 200_000,
        warm_start: Any = None,
        pretrained: Any = None,
        name: str | None = None,
        randomize: Any = None,
        **train_kwargs,
    ):
        self.total_timesteps = int(total_timesteps)
        self.warm_start = warm_start
        self.pretrained = pretrained
        if randomize is not None and randomize is not False:
            train_kwargs["randomize"] = randomize
        self.train_kwargs = train_kwargs
        kind = "ppo-cold" if warm_start is None else ("ppo-robust" if "randomize" in train_kwargs else "ppo-warm")
        self.name = name or ("ppo" if pretrained is not None else kind)

    @staticmethod
    def _load(obj):
        if isinstance(obj, (str, os.PathLike)):
            from ..rl import PPOController  # lazy: torch

            return PPOController.load(obj)
        return obj

    def prepare(self, task, seed):
        if self.pretrained is not None:
            pre = self.pretrained
            pol = self._load(_for_seed(pre, seed, self.name))
            wall = (getattr(pol, "history", None) or {}).get("wall_s", 0.0)  # recorded by train_ppo
            return Prepared(pol, float(wall or 0.0), {"pretrained": True})
        from ..rl import train_ppo  # lazy: torch, stable_baselines3

        ws, extra = _warm_start(self.warm_start, task, seed)
        t0 = time.perf_counter()
        pol = train_ppo(task, self.total_timesteps, warm_start=ws, seed=int(seed), **self.train_kwargs)
        wall = time.perf_counter() - t0
        return Prepared(
            pol, wall + extra, {"train_time": wall, "warm_start_time": extra, "total_timesteps": self.total_timesteps}
        )


class AdaptiveMPC(Controller):
    """Adaptive shrinking-horizon MPC (:class:`momentctl.mpc.AdaptiveMPCPolicy`, CLI ``mpc``).

    ``prepare`` solves the infinite-swarm OCP under the design law (the first plan); the
    returned policy identifies the tracked robots' beta, estimates the swarm's law and
    re-plans the remaining horizon every ``replan_every`` steps (see :mod:`momentctl.mpc`).

    Parameters
    ----------
    replan_every : int, default 10
        Steps between re-plans (200-step episode of tau = 0.05: every half second of swarm time).
        A re-plan reuses the NLP of the first plan and starts from the current plan's
        primal-dual point (:func:`momentctl.mpc.replan`); timings in benchmarks/results/mpc.md.
    initial : OCPController, optional
        Source of the first plan (share the comparison's ``ocp-inf`` to solve it once per seed);
        default a private ``OCPController("quadrature")``.
    name : str, default "mpc"
    **policy_kwargs
        Passed to :class:`~momentctl.mpc.AdaptiveMPCPolicy` (``nodes``, ``solver_options``,
        ``min_remaining``, ``law_kwargs``, ``solve_kwargs``, ``budget``).

    Notes
    -----
    The compute column is the first plan's ``build_time + solve_time`` plus, per episode, the
    re-plans' wall time (:func:`compare` adds the policy's ``episode_compute_time``); each
    re-plan's time is in the rollout's ``info["replans"]``.
    """

    def __init__(
        self, replan_every: int = 10, initial: OCPController | None = None, name: str = "mpc", **policy_kwargs
    ):
        self.replan_every = int(replan_every)
        if self.replan_every < 1:
            raise ValueError(f"replan_every must be a positive integer, got {replan_every}")
        self.initial = initial if initial is not None else OCPController("quadrature")
        self.name = name
        self.policy_kwargs = policy_kwargs

    def prepare(self, task, seed):
        from ..mpc import AdaptiveMPCPolicy
        from ..ocp import OCPSolution

        sol = self.initial.solution(task, seed)
        ct = float(getattr(sol, "solve_time", 0.0) or 0.0) + float(getattr(sol, "build_time", 0.0) or 0.0)
        pol = AdaptiveMPCPolicy(
            sol.controls,
            replan_every=self.replan_every,
            name=self.name,
            initial_solution=sol if isinstance(sol, OCPSolution) else None,
            **self.policy_kwargs,
        )
        return Prepared(pol, ct, {"initial_plan_time": ct, "replan_every": self.replan_every})


class EnsembleSteering(Controller):
    """Becker & Bretl's turn-then-drive ensemble steering (:func:`momentctl.steering.ensemble_steering`, CLI ``steering``).

    Parameters
    ----------
    name : str, default "steering"
    **kwargs
        Passed to ``ensemble_steering`` (``n_primitives``, ``turn_angle``, ``nodes``, ``ridge``).
    """

    def __init__(self, name: str = "steering", **kwargs):
        self.name = name
        self.kwargs = kwargs

    def prepare(self, task, seed):
        from ..steering import ensemble_steering

        t0 = time.perf_counter()
        sol = ensemble_steering(task, **self.kwargs)
        return Prepared(
            sol.controls,
            time.perf_counter() - t0,
            {"residual_rms": sol.residual, "ridge": sol.ridge, "steps_used": sol.steps_used},
        )


class APG(Controller):
    """Analytic policy gradients through the exact swarm (:func:`momentctl.apg.train_apg`).

    Parameters
    ----------
    iterations : int, default 30
        Gradient steps per seed.
    warm_start : None, OCPController, OCPSolution or ControlSignal, default None
        Open-loop base of the policy; an :class:`OCPController` is solved for the same
        (task, seed) (its cached solution is reused when it is also in the comparison).
    pretrained : APGController, path, or dict seed -> (APGController or path), optional
        Skip training and evaluate this policy.
    name : str, optional
        Default ``"apg"`` (warm), ``"apg-cold"`` or ``"apg"`` (pre-trained).
    **train_kwargs
        Passed to ``train_apg`` (``randomize``, ``batch``, ``lr``, ...).

    Notes
    -----
    The compute time is the training wall time plus the warm-start OCP's build and solve time.
    """

    def __init__(
        self,
        iterations: int = 30,
        warm_start: Any = None,
        pretrained: Any = None,
        name: str | None = None,
        **train_kwargs,
    ):
        self.iterations = int(iterations)
        self.warm_start = warm_start
        self.pretrained = pretrained
        self.train_kwargs = train_kwargs
        self.name = name or ("apg-cold" if warm_start is None and pretrained is None else "apg")

    def prepare(self, task, seed):
        if self.pretrained is not None:
            pre = _for_seed(self.pretrained, seed, self.name)
            if isinstance(pre, (str, os.PathLike)):
                from ..apg import APGController  # lazy: torch

                pre = APGController.load(pre)
            return Prepared(
                pre, float((getattr(pre, "history", None) or {}).get("wall_s", 0.0) or 0.0), {"pretrained": True}
            )
        from ..apg import train_apg  # lazy: torch

        ws, extra = _warm_start(self.warm_start, task, seed)
        t0 = time.perf_counter()
        pol = train_apg(task, self.iterations, warm_start=ws, seed=int(seed), **self.train_kwargs)
        wall = time.perf_counter() - t0
        return Prepared(
            pol,
            wall + extra,
            {
                "train_time": wall,
                "warm_start_time": extra,
                "iterations": self.iterations,
                "best_iteration": pol.history.get("best_iteration"),
                "train_cpu_s": pol.history.get("cpu_s"),
                "anchor_cpu_s": pol.history.get("anchor_cpu_s"),
            },
        )
