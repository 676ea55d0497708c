"""The controller protocol shared by every solver, learner and the comparison layer.

A controller is either an open-loop :class:`~momentctl.controls.ControlSignal` or a
closed-loop :class:`Policy` that, at each step, sees only the positions of the ``n_tracked``
robots tracked in this episode (a fresh random subset per episode, paper Sec. IV-B) and
returns one broadcast input ``(u, v)`` for the whole swarm. :func:`run_closed_loop` is the
one loop that applies either kind to a swarm, with the disturbances the robustness scenarios
need (measurement noise, actuation noise, robots dropping out).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from ._validation import check_positive_int
from .controls import ControlSignal
from .simulate import unicycle_step
from .swarm import Robots

__all__ = ["Policy", "OpenLoopPolicy", "ClosedLoopResult", "run_closed_loop"]


@runtime_checkable
class Policy(Protocol):
    """A closed-loop broadcast controller.

    ``reset`` is called once per episode, ``act`` once per control interval with the tracked
    robots' measured positions (shape (n_tracked, 2)); it returns ``(u, v)`` (before the task's
    saturation, which the loop applies).
    """

    def reset(self, task, rng: np.random.Generator) -> None: ...

    def act(self, step: int, t: float, tracked_positions: np.ndarray) -> tuple[float, float]: ...


@dataclass
class OpenLoopPolicy:
    """Adapter: a ControlSignal as a (blind) :class:`Policy`."""

    signal: ControlSignal

    def reset(self, task, rng) -> None:
        if self.signal.n_steps != task.n_steps or not np.allclose(self.signal.times, task.times):
            raise ValueError(
                f"signal's grid ({self.signal.n_steps} steps over [{self.signal.times[0]:g}, {self.signal.times[-1]:g}]) "
                f"differs from task {task.name!r}'s ({task.n_steps} steps of {task.tau:g} up to {task.T:g}); "
                "use ControlSignal.resample(task.times)"
            )

    def act(self, step, t, tracked_positions):
        return float(self.signal.u[step]), float(self.signal.v[step])


@dataclass(frozen=True)
class ClosedLoopResult:
    """Outcome of :func:`run_closed_loop`.

    Attributes
    ----------
    trajectory : ndarray, shape (N + 1, n, 3)
        States of all robots (dropped-out robots keep their last state); with ``keep=k`` only
        those of the first ``k`` robots, shape (N + 1, k, 3).
    controls : ControlSignal
        The broadcast inputs actually commanded (after saturation).
    tracked : ndarray of int, shape (n_tracked,)
        Indices of the robots the policy observed.
    active : ndarray of bool, shape (n,)
        Robots still running at the end.
    final : ndarray, shape (n, 3)
        States of all robots at ``T``.
    """

    trajectory: np.ndarray
    controls: ControlSignal
    tracked: np.ndarray
    active: np.ndarray
    final: np.ndarray | None = None


def run_closed_loop(
    task,
    robots: Robots,
    policy: Policy | ControlSignal,
    rng: np.random.Generator,
    *,
    n_tracked: int = 30,
    measurement_noise: float = 0.0,
    actuation_noise: float = 0.0,
    dropout_fraction: float = 0.0,
    dropout_step: int | None = None,
    keep: int | None = None,
    on_step: Callable[[int, np.ndarray], None] | None = None,
) -> ClosedLoopResult:
    """Drive ``robots`` with ``policy`` over the task's horizon.

    Parameters
    ----------
    task : Task
        Supplies the grid (``tau``, ``n_steps``) and the saturation bounds.
    robots : Robots
        The swarm being controlled (n robots).
    policy : Policy or ControlSignal
    rng : numpy.random.Generator
        Draws the tracked set and all noise.
    n_tracked : int, default 30
        Robots observed by the policy, drawn once for the episode.
    measurement_noise : float, default 0
        Std of Gaussian noise added to each observed position (pattern units).
    actuation_noise : float, default 0
        Relative std of per-robot, per-step multiplicative noise on (u, v): robot i receives
        ``u (1 + eps_i)``, modelling wheel slip.
    dropout_fraction : float in [0, 1), default 0
        Fraction of robots that stop (freeze) at ``dropout_step`` (default: half-time).
        Tracked robots that drop out remain tracked (the sensor still sees them).
    keep : int, optional
        Keep the trajectory of the first ``keep`` robots only (all by default): memory is then
        ``O(n + N keep)`` instead of ``O(N n)``, with the same numbers (the loop steps every
        robot's current state; the tracked robots are read from it).
    on_step : callable (l, states) -> None, optional
        Called with the states of all robots (n, 3) at every grid time ``l = 0..N`` (read only),
        e.g. to accumulate moments without keeping the trajectory.

    Returns
    -------
    ClosedLoopResult
    """
    if isinstance(policy, ControlSignal):
        policy = OpenLoopPolicy(policy)
    if not isinstance(policy, Policy):
        raise TypeError(f"policy must be a ControlSignal or implement reset/act, got {type(policy).__name__}")
    n = robots.n
    n_tracked = min(check_positive_int(n_tracked, "n_tracked"), n)
    for name, val in (("measurement_noise", measurement_noise), ("actuation_noise", actuation_noise)):
        if not np.isfinite(val) or val < 0:
            raise ValueError(f"{name} must be a finite number >= 0, got {val}")
    if not 0.0 <= dropout_fraction < 1.0:
        raise ValueError(f"dropout_fraction must lie in [0, 1), got {dropout_fraction}")
    N, tau = task.n_steps, task.tau
    dropout_step = N // 2 if dropout_step is None else int(dropout_step)
    if dropout_fraction > 0 and not 0 <= dropout_step < N:
        raise ValueError(f"dropout_step must lie in [0, {N - 1}] (the task's steps), got {dropout_step}")

    n_keep = n if keep is None else min(check_positive_int(keep, "keep"), n)
    tracked = rng.choice(n, n_tracked, replace=False)
    active = np.ones(n, dtype=bool)
    traj = np.empty((N + 1, n_keep, 3))
    cur = np.array(robots.states, dtype=float)
    traj[0] = cur[:n_keep]
    if on_step is not None:
        on_step(0, cur)
    us, vs = np.empty(N), np.empty(N)
    policy.reset(task, rng)
    for l in range(N):
        if l == dropout_step and dropout_fraction > 0:
            active[rng.choice(n, int(round(dropout_fraction * n)), replace=False)] = False
        obs = cur[tracked, :2]
        if measurement_noise > 0:
            obs = obs + measurement_noise * rng.standard_normal(obs.shape)
        u, v = policy.act(l, l * tau, obs)
        u = float(np.clip(u, -task.u_max, task.u_max))
        v = float(np.clip(v, -task.v_max, task.v_max))
        if not (np.isfinite(u) and np.isfinite(v)):
            raise ValueError(f"policy returned a non-finite input at step {l}: u={u}, v={v}")
        us[l], vs[l] = u, v
        if actuation_noise > 0:
            eps = actuation_noise * rng.standard_normal((2, n))
            ui, vi = u * (1 + eps[0]), v * (1 + eps[1])
        else:
            ui, vi = u, v
        nxt = unicycle_step(cur, robots.beta, ui, vi, tau)
        cur = np.where(active[:, None], nxt, cur)
        traj[l + 1] = cur[:n_keep]
        if on_step is not None:
            on_step(l + 1, cur)
    return ClosedLoopResult(traj, ControlSignal(task.times, us, vs), np.sort(tracked), active, cur)
