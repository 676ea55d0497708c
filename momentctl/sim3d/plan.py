"""Collision-aware broadcast plans for a few physical robots (paper Fig. 7 without pile-ups).

Why the infinite-swarm OCP piles Burgers up on line-to-cluster (measured, benchmarks/results/sim3d.md):
the robots start nose to tail on the segment, and under a broadcast input two robots with wheel
factors ``beta_i != beta_j`` drift apart by ``|beta_i - beta_j|`` times the ~20 units of path, so
neighbours MUST pass each other; the infinite-swarm controls do not know where the 10 actual
robots are, and their kinematic paths already bring centres within 0.05-0.1 m. A larger length
scale alone does not remove it (4 m and 40 s per unit: 6-22 contact onsets per seed; 6 m, 60 s:
1-3), because the crossings are in the paths themselves.

What works: plan for the ACTUAL robots (their beta and start poses are known before the run)
with :func:`momentctl.ocp.solve_ocp`'s pairwise separation penalty (``ensemble="samples"``),
warm-started from the infinite-swarm solution, on a scale with room for a clearance larger than
the start spacing: :data:`ROOMY_SCALE` (4 m and 40 s per unit keep today's wheel speeds and
double the spacing to 0.4 m), clearance 0.3 m between axle centres.

Why it needs an effort weight of 1e-2 (measured, line-to-cluster, 10 robots, seed 0,
benchmarks/results/sim3d_separation.md): with the OCP's default 1e-4 IPOPT stops at 300
iterations; its log shows the iterates creeping along a flat valley (barrier parameter at its
floor, inertia correction at every step, line searches cutting the step 10-30x). Ten robots'
order-6 moments (28 numbers) fix far fewer directions than the 400 controls, so the Hessian is
nearly singular along the rest, and the penalty ``max(0, 1 - d^2/d_min^2)^2`` has a second
derivative that jumps where a pair reaches ``d_min``. The effort term ``w_u int (u^2 + v^2) dt`` is
the one strictly convex term: at 1e-2 the solve converges in a few hundred iterations. From a
warm start whose paths run robots through each other the bounded penalty can keep the crossing
(converged, neighbours 0.2 m apart): then the OCP's default guess is tried (no crossings).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import check_positive, check_positive_int
from ..controls import ControlSignal
from ..swarm import Robots
from .scale import Scale

__all__ = [
    "ROOMY_SCALE",
    "SEPARATION_EFFORT",
    "SEPARATION_TOLERANCE",
    "SeparationPlan",
    "plan_separated",
    "min_separation",
]

SEPARATION_EFFORT = 1e-2
"""Effort weight of :func:`plan_separated` (the OCP's default is 1e-4; see the module docstring)."""

SEPARATION_TOLERANCE = 0.9
"""A separated plan must keep kinematic centre distances >= this fraction of the clearance (the
penalty is soft: converged plans keep 0.295-0.300 m at 0.3 m)."""

ROOMY_SCALE = Scale(length=4.0, time=40.0)
"""4 m per pattern unit and 40 s per time unit: the same wheel speeds as the default scale
(``v L / S`` unchanged, yaw rates halved) and twice the room: 10 Burgers on line-to-cluster's
unit segment start 0.4 m apart instead of 0.2 m; T = 10 lasts 400 s, commands every 2 s."""


def min_separation(trajectory) -> tuple[float, int, tuple[int, int]]:
    """Smallest pairwise centre distance over a trajectory (same units), its step and pair.

    Parameters
    ----------
    trajectory : array_like, shape (N + 1, n, 2 or 3)
    """
    x = np.asarray(trajectory, dtype=float)[..., :2]
    n = x.shape[1]
    if n < 2:
        return float("inf"), 0, (0, 0)
    i, j = np.triu_indices(n, 1)
    d = np.linalg.norm(x[:, i] - x[:, j], axis=-1)  # (N + 1, pairs)
    k = int(np.argmin(d))
    step, p = divmod(k, d.shape[1])
    return float(d.flat[k]), int(step), (int(i[p]), int(j[p]))


@dataclass(frozen=True)
class SeparationPlan:
    """A broadcast plan for specific robots that keeps them apart.

    Attributes
    ----------
    controls : ControlSignal
        Paper units, on the task's grid.
    min_distance_m : float
        Smallest centre distance of the kinematic model under ``controls`` (m).
    min_distance_initial_m : float
        The same under the warm start (e.g. the infinite-swarm controls).
    clearance_m : float
        Requested clearance.
    status : str
        IPOPT's status; ``success`` whether it converged (only ``allow_unconverged=True``
        returns an unconverged plan).
    iterations : int
        Over all guesses tried.
    solve_time : float
        Seconds (build + solve), all guesses.
    final_error : float
        ``||m_hat(T) - m_F||_H^2`` of the robots' final empirical moments.
    guesses : int
        1: the given guess reached the clearance; 2: the fallback guess was needed.
    solve_cpu_time : float
        CPU seconds of IPOPT, all guesses (on a loaded machine the comparable figure).
    """

    controls: ControlSignal
    min_distance_m: float
    min_distance_initial_m: float
    clearance_m: float
    status: str
    success: bool
    iterations: int
    solve_time: float
    final_error: float
    guesses: int = 1
    solve_cpu_time: float = float("nan")


def plan_separated(
    task,
    robots: Robots,
    *,
    scale: Scale = ROOMY_SCALE,
    clearance: float = 0.3,
    weight: float = 1e4,
    effort: float = SEPARATION_EFFORT,
    initial_guess: ControlSignal | None = None,
    max_iter: int = 1000,
    allow_unconverged: bool = False,
) -> SeparationPlan:
    """Broadcast controls for these robots that reach the task's pattern and keep them apart.

    Solves :func:`momentctl.ocp.solve_ocp` on the robots themselves (``ensemble="samples"``:
    their moments, not the infinite swarm's) with the soft pairwise separation penalty
    ``weight * mean_{t, pairs} max(0, 1 - d^2 / d_min^2)^2``, ``d_min = clearance / L``, and
    the effort weight ``effort`` (see the module docstring for why it is not the OCP's 1e-4).

    Parameters
    ----------
    task : Task
    robots : Robots
        Start states (paper units) and beta of the physical robots.
    scale : Scale, default ROOMY_SCALE (4 m, 40 s per unit)
        Only its length matters here (it turns ``clearance`` into pattern units).
    clearance : float, default 0.3
        Centre distance (m) the penalty keeps robots beyond: a Burger is 0.2 m across its
        corners, plus a margin for the physics' slip. Must be below the start spacing.
    weight : float, default 1e4
        Penalty weight (measured: 300 leaves neighbours 0.12 m apart at 2 m per unit).
    effort : float, default 1e-2
        Weight of ``int (u^2 + v^2) dt``.
    initial_guess : ControlSignal, optional
        Warm start (default: the infinite-swarm OCP, :func:`solve_ocp` defaults). If the plan
        from it leaves robots closer than ``SEPARATION_TOLERANCE * clearance``, the OCP's
        default guess (turn toward the target, drive there: no crossings,
        :func:`momentctl.ocp.default_initial_guess`) is tried.
    max_iter : int, default 1000
        IPOPT iterations per guess (measured: 127-563 over both guesses on line-to-cluster's seeds,
        benchmarks/results/sim3d_closed_loop.md).
    allow_unconverged : bool, default False
        Return IPOPT's last iterate (``success=False``) instead of raising.

    Returns
    -------
    SeparationPlan

    Raises
    ------
    momentctl.ocp.OCPSolveError
        IPOPT did not converge (its status in the message and in ``.status``), or no guess
        reached :data:`SEPARATION_TOLERANCE` x ``clearance`` (status ``Separation_Not_Reached``).
    """
    from ..ocp import OCPSolveError, default_initial_guess, solve_ocp
    from ..simulate import simulate

    if not isinstance(robots, Robots):
        raise TypeError(f"robots must be a momentctl.swarm.Robots, got {type(robots).__name__}")
    if robots.n < 2:
        raise ValueError(f"plan_separated needs at least 2 robots, got {robots.n}")
    clearance = check_positive(clearance, "clearance")
    weight = check_positive(weight, "weight")
    effort = check_positive(effort, "effort")
    max_iter = check_positive_int(max_iter, "max_iter")
    d0, _, pair = min_separation(robots.states[None])
    if clearance >= d0 * scale.length:
        raise ValueError(
            f"clearance={clearance} m is not below the robots' start spacing "
            f"({d0 * scale.length:.3f} m, robots {pair}); use a larger length scale or a smaller clearance"
        )
    if initial_guess is None:
        initial_guess = solve_ocp(task).controls
    w = {"separation": weight, "d_min": clearance / scale.length, "effort": effort}
    # The penalty is bounded (1 at d = 0): from a guess whose paths run robots THROUGH each other a
    # local solver can keep the crossing and only shorten it (measured on line-to-cluster: 4 of 5
    # seeds end below 0.9 x the clearance from the infinite-swarm plan,
    # benchmarks/results/sim3d_closed_loop.md). The OCP's default guess (turn toward the target, drive there) moves
    # the formation as a whole, without crossings, so the penalty acts like a barrier from the start
    # (measured: 0.30 m on the seeds where the OCP guess stayed at 0.15-0.2 m); it is the fallback.
    guesses = [initial_guess, default_initial_guess(task)]
    tries, best = [], None
    for guess in guesses:
        sol = solve_ocp(
            task,
            ensemble="samples",
            robots=robots,
            initial_guess=guess,
            weights=w,
            solver_options={"max_iter": max_iter},
            allow_unconverged=True,
            retries=0,
        )
        d = min_separation(simulate(robots.states, robots.beta, sol.controls))[0] * scale.length
        tries.append((sol, d))
        if best is None or (sol.success, d >= SEPARATION_TOLERANCE * clearance) > (
            best[0].success,
            best[1] >= SEPARATION_TOLERANCE * clearance,
        ):
            best = (sol, d)
        if sol.success and d >= SEPARATION_TOLERANCE * clearance:
            break
    sol, m_after = best
    seconds = float(sum(t.build_time + t.solve_time for t, _ in tries))
    if not sol.success and not allow_unconverged:
        raise OCPSolveError(
            f"plan_separated: IPOPT did not converge (status {sol.status!r} after {sol.iterations} "
            f"iterations, {len(tries)} guess(es), {seconds:.0f} s)",
            sol.status,
            sol,
        )
    if m_after < SEPARATION_TOLERANCE * clearance and not allow_unconverged:
        raise OCPSolveError(
            f"plan_separated: converged ({sol.status}) but robots come {m_after:.3f} m close, below "
            f"{SEPARATION_TOLERANCE:g} x the clearance {clearance} m, from {len(tries)} guesses",
            "Separation_Not_Reached",
            sol,
        )
    c = sol.controls
    c = ControlSignal(
        c.times,
        c.u,
        c.v,
        {
            **c.metadata,
            "planner": "momentctl.sim3d.plan.plan_separated",
            "clearance_m": clearance,
            "scale_length": scale.length,
            "separation_weight": weight,
            "effort_weight": effort,
            "guess": ["given", "default_initial_guess"][len(tries) - 1],
        },
    )
    m_before = min_separation(simulate(robots.states, robots.beta, initial_guess))[0] * scale.length
    return SeparationPlan(
        c,
        m_after,
        m_before,
        clearance,
        sol.status,
        bool(sol.success),
        int(sum(t.iterations for t, _ in tries)),
        seconds,
        float(sol.terms["final_error"]),
        len(tries),
        float(sum(t.solve_cpu_time for t, _ in tries)),
    )
