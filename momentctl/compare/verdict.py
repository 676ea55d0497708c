"""Reachability and quality verdicts: what a user should know before and after a solve.

Before a solve, :func:`task_verdict` says whether the target can be formed at all, with a
certified lower bound on the final W2 of ANY broadcast controller where one applies:

* **Speed and horizon (any reading).** A robot of factor ``beta`` drives at most
  ``v_max beta T``, so every final position lies within ``R = v_max beta_max T`` of its start.
  For any final coupling, glueing with the initial one gives
  ``W2(mu_T, mu_F)^2 >= inf_{pi in Pi(mu_0, mu_F)} E (|X_0 - Y| - R)_+^2`` (:func:`reach_bound`).
  It is solved exactly (a transport LP, HiGHS) between the quantizations of both patterns;
  the hinged cost is 1-Lipschitz in each point, so the quantization errors ``e_0 + e_F`` come
  off the root and the result stays a bound (certified when both quantizations are exact).
* **Independent reading.** :func:`momentctl.compare.bound.reachability_bound`: the
  covariance/Gelbrich bound and the transport LP over laws of the displacement, with the speed
  limit per quantile bin of the beta law where it can bind (tighter than the first item).
* **Functional reading, curve start, area target.** The initial position is a function of
  ``beta`` alone (a curve pattern with its own layout and a fixed heading), and a broadcast
  control maps the curve ``beta -> X_0(beta)`` to the curve ``beta -> X_T(beta)``: the swarm
  stays a curve. With ``D(beta)`` the displacement, ``|dD/dbeta| <= V + beta W`` (``V = int |v|``,
  ``W = int |v(t)| |int_0^t u|``), so its length is at most
  ``L = L_0 + (b_1 - b_0) V + (b_1^2 - b_0^2) W / 2`` (a priori ``V <= v_max T``,
  ``W <= v_max u_max T^2 / 2``). The ``eps``-neighbourhood of a curve of length ``L`` has area at
  most ``2 eps L + pi eps^2``, so for a target of density at most ``rho``
  ``P(dist(Y, C) <= eps) <= rho (2 eps L + pi eps^2)`` and every target point must be carried
  to the curve: ``W2^2 >= E dist(Y, C)^2 >= eps*^2 - rho (4 L eps*^3 / 3 + pi eps*^4 / 2)``
  (``eps*`` where the probability bound reaches 1) -- :func:`curve_bound`. A priori ``L`` is
  large (the curve can wind through the target), so the bound is weak before a solve; after
  a solve the solution's own ``L`` gives a bound for that solution's curve.

After a solve, :func:`solution_verdict` scores the controls on a fresh swarm (RKHS ratio, W2
against the target's sampling floor, both from a final-state chunked simulation) and warns
when a "successful" solve leaves the target far: the error not reduced, an RKHS ratio above
0.5, or the swarm driven at full speed for the whole horizon.

No bound is shown where its assumptions do not hold (the independence LP under a functional
reading, the curve bound for an area start, a random heading or a user layout).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from .._io import write_json
from .._validation import check_positive_int
from ..controls import ControlSignal
from ..metrics import rkhs_error_ratio, wasserstein2
from ..moments import rkhs_sq_error, sample_moments
from ..patterns import Circle, Disk, Mixture, Pattern, Rectangle, Segment
from ..simulate import simulate_final_moments
from ..tasks import Task
from .bound import BoundResult, quantize, reachability_bound

__all__ = [
    "Verdict",
    "VerdictReport",
    "task_verdict",
    "solution_verdict",
    "comparison_verdicts",
    "report_verdicts",
    "reach_bound",
    "curve_bound",
    "curve_length_bound",
    "density_max",
    "RATIO_WARN",
    "FAR_OVER_FLOOR",
    "FUNCTIONAL_EXAMPLE",
]

#: RKHS error ratio above which a solve is reported as leaving the target far.
RATIO_WARN = 0.5
#: W2 above this multiple of the sampling floor is reported as leaving the target far.
FAR_OVER_FLOOR = 10.0
#: A bound below this (length units) is reported as no obstruction.
_TOL = 1e-6
#: The measured cost of a curve start under the functional reading, on the paper's rectangle
#: (benchmarks/results/functional.md: OCP-inf W2 on 10^4 fresh robots, 3 seeds).
FUNCTIONAL_EXAMPLE = (
    "the paper's line-to-rectangle under this reading: OCP W2 0.132 at 5.0x its sampling floor 0.026, "
    "line-to-cluster 0.265 at 5.2x (benchmarks/results/functional.md)"
)


@dataclass(frozen=True)
class Verdict:
    """What can be said about a task (before a solve) or a solution (after one).

    Attributes
    ----------
    kind : str
        Before a solve: ``"unreachable"`` (a certified bound > 0), ``"curve-to-area"`` (functional
        reading, the swarm stays a curve, the target is an area), ``"no-obstruction"`` (no
        bound applies or it is 0: the target may be reachable). After a solve: ``"formed"``
        (W2 within 1.5x the sampling floor), ``"approximate"``, or ``"far"`` (a warning fired).
    stage : {"task", "solution"}
    task : str
    reading : {"independent", "functional"}
    lower : float or None
        Certified lower bound on the final W2 of any broadcast controller (length units);
        None where no bound applies.
    certified : bool
        True when ``lower`` is set: only bounds on exact arithmetic go into it (a bound from a
        Monte Carlo quantization of a user shape is a message, not ``lower``).
    bounds : dict of str to float
        Every bound that applies, by name.
    figures : dict of str to float
        Measured figures (after a solve: ``rkhs_ratio``, ``w2``, ``w2_floor``, ...).
    messages : tuple of str
        Sentences for a person.
    warnings : tuple of str
        What a person must not miss.
    """

    kind: str
    stage: str
    task: str
    reading: str
    lower: float | None = None
    certified: bool = True
    bounds: dict = field(default_factory=dict)
    figures: dict = field(default_factory=dict)
    messages: tuple = ()
    warnings: tuple = ()

    def lines(self) -> list[str]:
        """Text for the CLI and reports: a headline, the messages, then the warnings."""
        head = f"verdict ({self.stage}, {self.reading} reading): {self.kind}"
        if self.lower is not None and self.lower > _TOL:
            head += f"; no broadcast controller gets W2 below {self.lower:.3g}" + (
                "" if self.certified else " (not certified)"
            )
        return [head] + [f"  {m}" for m in self.messages] + [f"  WARNING: {w}" for w in self.warnings]

    def to_dict(self) -> dict:
        """JSON-able fields."""
        return {
            "kind": self.kind,
            "stage": self.stage,
            "task": self.task,
            "reading": self.reading,
            "lower": self.lower,
            "certified": self.certified,
            "bounds": dict(self.bounds),
            "figures": dict(self.figures),
            "messages": list(self.messages),
            "warnings": list(self.warnings),
        }


# --------------------------------------------------------------------------- bounds
def reach_bound(
    task: Task, n_initial_atoms: int = 128, n_target_atoms: int = 128, seed: int = 0
) -> tuple[float, float, bool]:
    """Speed-and-horizon bound, valid under any reading (module docstring).

    Returns
    -------
    lower : float
        ``max(0, sqrt(OT_hinge(q_0, q_F)) - e_0 - e_F)``, length units.
    reach : float
        ``R = v_max beta_max T``.
    certified : bool
        Both quantizations exact (built-in patterns).
    """
    R = float(task.v_max * task.T * task.swarm.beta.high)
    q0 = quantize(task.swarm.initial, check_positive_int(n_initial_atoms, "n_initial_atoms"), seed=seed)
    qF = quantize(task.target, check_positive_int(n_target_atoms, "n_target_atoms"), seed=seed)
    d = np.sqrt(np.sum((q0.atoms[:, None, :] - qF.atoms[None, :, :]) ** 2, axis=-1))
    cost = np.maximum(d - R, 0.0) ** 2
    if not np.any(cost > 0):
        return 0.0, R, bool(q0.certified and qF.certified)
    A, B = cost.shape
    # Transport LP (HiGHS): row sums the initial weights, column sums the target weights.
    rows = sp.vstack([sp.kron(sp.eye(A), np.ones((1, B))), sp.kron(np.ones((1, A)), sp.eye(B))]).tocsr()
    rhs = np.concatenate([q0.weights / q0.weights.sum(), qF.weights / qF.weights.sum()])
    res = linprog(cost.ravel(), A_eq=rows, b_eq=rhs, bounds=(0, None), method="highs")
    if res.status != 0:
        raise RuntimeError(f"reach-bound transport LP not solved: HiGHS status {res.status} ({res.message})")
    # Solver tolerance: a small margin keeps the optimum's value on the safe side.
    val = max(float(res.fun) - 1e-9, 0.0)
    return max(0.0, float(np.sqrt(val)) - q0.error - qF.error), R, bool(q0.certified and qF.certified)


def density_max(pattern: Pattern) -> float | None:
    """Upper bound on the density of an area pattern (1 / length^2); None for curves and point clouds."""
    if isinstance(pattern, Disk):
        return 1.0 / (np.pi * pattern.radius**2)
    if isinstance(pattern, Rectangle):
        return 1.0 / float(np.prod(np.subtract(pattern.upper, pattern.lower)))
    darkness = getattr(pattern, "darkness", None)
    if darkness is not None and hasattr(pattern, "extent"):
        # A picture: piecewise constant on its pixels.
        mass = np.where(darkness >= pattern.threshold, 1.0 if pattern.density == "binary" else darkness, 0.0)
        x0, x1, y0, y1 = pattern.extent
        cell = (x1 - x0) * (y1 - y0) / darkness.size
        return float(mass.max() / (mass.sum() * cell))
    if isinstance(pattern, Mixture):
        area = getattr(pattern, "area", None)
        if isinstance(area, float):  # uniform on a union of disjoint parts
            return 1.0 / area
        parts = [density_max(c) for c in pattern.components]
        if any(p is None for p in parts):
            return None
        dens = [w * p for w, p in zip(pattern.weights, parts)]
        try:
            boxes = [c.bounds() for c in pattern.components]
        except NotImplementedError:
            boxes = None
        if boxes is not None and all(_apart(boxes[i], boxes[j]) for i in range(len(boxes)) for j in range(i)):
            return float(max(dens))
        # Overlapping parts add up, so the sum bounds the density everywhere.
        return float(sum(dens))
    area = getattr(pattern, "area", None)
    if isinstance(area, float) and area > 0:  # uniform region (polygon, text)
        return 1.0 / area
    return None


def _apart(a, b) -> bool:
    """Two boxes ``(lower, upper)`` share no interior."""
    return bool(np.any(np.asarray(a[1]) <= np.asarray(b[0])) or np.any(np.asarray(b[1]) <= np.asarray(a[0])))


def _is_curve_swarm(task: Task) -> bool:
    """The initial positions are a function of beta alone: functional reading, a built-in curve, a fixed heading."""
    sw = task.swarm
    heading_fixed = not hasattr(sw.heading, "high") or sw.heading.high == sw.heading.low
    return (
        task.reading == "functional"
        and isinstance(sw.initial, (Segment, Circle))
        and sw.layout is None
        and heading_fixed
    )


def curve_length_bound(task: Task, controls: ControlSignal | None = None) -> float:
    """Upper bound on the length of the final curve ``beta -> X_T(beta)`` (length units).

    ``L_0 + (b_1 - b_0) V + (b_1^2 - b_0^2) W / 2`` with ``V = int |v| dt`` and
    ``W = int |v(t)| |int_0^t u| dt`` of ``controls`` (bounded per step by the larger end value
    of the linear ``int u``), or their a priori maxima ``v_max T`` and ``v_max u_max T^2 / 2``.
    """
    init = task.swarm.initial
    L0 = float(np.hypot(*np.subtract(init.end, init.start))) if isinstance(init, Segment) else 2 * np.pi * init.radius
    b0, b1 = float(task.swarm.beta.low), float(task.swarm.beta.high)
    if controls is None:
        V, W = task.v_max * task.T, task.v_max * task.u_max * task.T**2 / 2.0
    else:
        dt, u, v = controls.dt, controls.u, np.abs(controls.v)
        U = np.concatenate([[0.0], np.cumsum(u * dt)])
        V = float(np.sum(v * dt))
        W = float(np.sum(v * dt * np.maximum(np.abs(U[:-1]), np.abs(U[1:]))))
    return L0 + (b1 - b0) * V + (b1**2 - b0**2) * W / 2.0


def curve_bound(length: float, rho: float) -> float:
    """Lower bound on W2 from any measure on a curve of length ``length`` to a law of density <= ``rho``."""
    L, r = float(length), float(rho)
    eps = (-r * L + np.sqrt(r * r * L * L + np.pi * r)) / (np.pi * r)
    return float(np.sqrt(max(eps**2 - r * (4.0 * L * eps**3 / 3.0 + np.pi * eps**4 / 2.0), 0.0)))


# --------------------------------------------------------------------------- verdicts
def task_verdict(
    task: Task, *, seed: int = 0, bound: BoundResult | None = None, bound_kwargs: dict | None = None
) -> Verdict:
    """The verdict before any solve (module docstring).

    Parameters
    ----------
    task : Task
    seed : int, default 0
        For quantizations that need random draws (user patterns).
    bound : BoundResult, optional
        The task's reachability bound, already computed (e.g. by ``compare``): not solved again.
    bound_kwargs : dict, optional
        Passed to :func:`~momentctl.compare.bound.reachability_bound` (independent reading).

    Returns
    -------
    Verdict
    """
    if not isinstance(task, Task):
        raise TypeError(f"task must be a Task, got {type(task).__name__}")
    bounds: dict = {}
    msgs: list[str] = []
    rb, R, cert = reach_bound(task, seed=seed)
    bounds["reach"] = rb
    # Which bounds rest on exact arithmetic (a Monte Carlo quantization of a user shape does not).
    exact = {"reach": cert, "gelbrich": True, "curve": True}
    if rb > _TOL:
        msgs.append(
            f"the target lies beyond the reach of the swarm: a robot drives at most v_max beta_max T = {R:.3g}, "
            f"so W2 >= {rb:.3g} under any controller and either reading"
        )
    kind = "no-obstruction"
    if task.reading == "independent":
        b = bound if bound is not None else reachability_bound(task, seed=seed, warn=False, **(bound_kwargs or {}))
        bounds.update(gelbrich=b.gelbrich, transport_lp=b.lp_lower)
        exact["transport_lp"] = b.certified
        if b.lp_lower > _TOL or b.gelbrich > _TOL:
            src = (
                "covariance/Gelbrich"
                if b.gelbrich >= b.lp_lower
                else ("transport LP with the speed limit per beta bin" if b.speed_limited else "transport LP")
            )
            word = "certified unreachable" if b.gelbrich >= b.lp_lower or b.certified else "unreachable (not certified)"
            msgs.append(f"{word} under the independent reading ({src} bound {max(b.gelbrich, b.lp_lower):.3g})")
        if not b.check.reachable:
            msgs.append(b.check.message)
    else:
        msgs.append("functional reading: the independence-based covariance/transport bound does not apply")
        if _is_curve_swarm(task):
            rho = density_max(task.target)
            if rho is not None:
                kind = "curve-to-area"
                L = curve_length_bound(task)
                cb = curve_bound(L, rho)
                bounds["curve"] = cb
                msgs.append(
                    f"the swarm stays a curve (each robot's position is a function of its beta, and a broadcast control "
                    f"maps a curve to a curve), and a curve cannot fill an area target; a priori its length is at most "
                    f"{L:.3g}, so W2 >= {cb:.2g} (weak before a solve: the curve can wind through the target)"
                )
                msgs.append(f"what it costs in practice: {FUNCTIONAL_EXAMPLE}")
    sure = [v for k, v in bounds.items() if exact[k]]
    lower = max(sure) if sure else None
    guess = max(bounds.values()) if bounds else 0.0
    if guess > max(lower or 0.0, _TOL) + 1e-12:
        msgs.append(f"a bound from a Monte Carlo quantization of the patterns (not certified) is {guess:.3g}")
    certified = lower is not None
    if lower is not None and lower > _TOL and kind == "no-obstruction":
        kind = "unreachable"
    if kind == "no-obstruction":
        msgs.append(
            "no certified obstruction (the estimate above is not a proof)"
            if guess > _TOL
            else "no obstruction found (the bounds are necessary conditions only: the target may still be hard to form)"
        )
    return Verdict(kind, "task", task.name, task.reading, lower, certified, bounds, {}, tuple(msgs), ())


def solution_verdict(
    task: Task,
    controls: ControlSignal,
    *,
    seed: int = 0,
    n_robots: int = 10_000,
    w2_n: int = 2000,
    objective_start: float | None = None,
    objective_end: float | None = None,
    prior: Verdict | None = None,
    chunk: int | None = None,
) -> Verdict:
    """The verdict after a solve: the controls scored on a fresh swarm, with warnings.

    Parameters
    ----------
    task : Task
    controls : ControlSignal
        On the task's grid.
    seed : int, default 0
        Draws the fresh swarm (``[seed, 0]``) and the W2 target samples (``[seed, 2]``).
    n_robots : int, default 10_000
        Fresh robots; simulated final-state only, in chunks (any size fits in memory).
    w2_n : int, default 2000
        W2 subsample (the first ``w2_n`` robots: i.i.d., so a random subsample).
    objective_start, objective_end : float, optional
        The solver's objective at its initial guess and at its solution: a warning when it did
        not decrease.
    prior : Verdict, optional
        The task's verdict (:func:`task_verdict`), whose bound the W2 is set against.
    chunk : int, optional
        Robots per simulation chunk.

    Returns
    -------
    Verdict
    """
    if not isinstance(task, Task):
        raise TypeError(f"task must be a Task, got {type(task).__name__}")
    if not isinstance(controls, ControlSignal):
        raise TypeError(f"controls must be a ControlSignal, got {type(controls).__name__}")
    n_robots = check_positive_int(n_robots, "n_robots", minimum=2)
    order = task.order
    robots = task.swarm.sample(n_robots, np.random.default_rng([seed, 0]))
    mF = task.target_moments()
    m0 = sample_moments(robots.positions, order)
    m1, kept = simulate_final_moments(robots, controls, order, chunk=chunk, n_keep=w2_n)
    w2 = wasserstein2(kept, task.target, np.random.default_rng([seed, 2]), n=w2_n)
    figures = {
        "rkhs_initial": float(rkhs_sq_error(m0, mF, order)),
        "rkhs_final": float(rkhs_sq_error(m1, mF, order)),
        "n_robots": n_robots,
    }
    return _quality(
        task,
        controls,
        rkhs_error_ratio(m1, m0, mF, order),
        w2.value,
        w2.floor,
        w2.n,
        figures,
        prior,
        objective_start,
        objective_end,
    )


def _quality(
    task: Task,
    controls: ControlSignal,
    ratio: float,
    w2: float,
    floor: float,
    w2_n: int,
    figures: dict,
    prior: Verdict | None,
    objective_start: float | None = None,
    objective_end: float | None = None,
    label: str = "",
) -> Verdict:
    """The after-solve verdict from measured figures (shared by :func:`solution_verdict` and :func:`comparison_verdicts`)."""
    full = np.abs(controls.v) >= task.v_max * (1.0 - 1e-6)
    figures = {
        **figures,
        "rkhs_ratio": float(ratio),
        "w2": float(w2),
        "w2_floor": float(floor),
        "w2_over_floor": float(w2 / floor) if floor > 0 else float("inf"),
        "w2_n": int(w2_n),
        "full_speed_fraction": float(np.mean(full)),
    }
    who = f"{label}: " if label else ""
    n = figures.get("n_robots")
    msgs = [
        f"{who}{'fresh swarm of ' + str(n) + ' robots: ' if n else ''}RKHS error ratio {ratio:.3g}, W2 {w2:.3g} against "
        f"the target's sampling floor {floor:.3g} ({figures['w2_over_floor']:.2g}x, {w2_n}-point samples)"
    ]
    warns = []
    if objective_start is not None and objective_end is not None:
        figures.update(objective_start=float(objective_start), objective_end=float(objective_end))
        if not objective_end < objective_start:
            warns.append(f"{who}the solver's objective was not reduced ({objective_start:.4g} -> {objective_end:.4g})")
    if ratio >= 1.0:
        warns.append(
            f"{who}the final moments are no closer to the target's than the initial ones (RKHS ratio {ratio:.3g})"
        )
    elif ratio > RATIO_WARN:
        warns.append(f"{who}RKHS error ratio {ratio:.3g} > {RATIO_WARN}: the final moments are far from the target's")
    if np.all(full):
        warns.append(
            f"{who}the swarm drove at full speed v_max = {task.v_max:g} for the whole horizon: the target is probably "
            "beyond its reach"
        )
    if not warns and floor > 0 and w2 > FAR_OVER_FLOOR * floor:
        warns.append(
            f"{who}W2 {w2:.3g} is {w2 / floor:.2g}x the sampling floor: the pattern is not formed"
            + (
                f", although the order-{task.order} moments nearly match (RKHS ratio {ratio:.2g})"
                if ratio < 0.05
                else ""
            )
        )
    bounds = dict(prior.bounds) if prior is not None else {}
    lower = prior.lower if prior is not None else None
    certified = prior.certified if prior is not None else True
    if lower is not None and lower > max(_TOL, floor):
        msgs.append(
            f"{who}certified lower bound {lower:.3g}: this W2 is {w2 / lower:.3g}x it (no broadcast controller can do "
            "better than the bound)"
        )
    if _is_curve_swarm(task) and density_max(task.target) is not None:
        L = curve_length_bound(task, controls)
        cb = curve_bound(L, density_max(task.target))
        figures["curve_length_bound"] = L
        figures["curve_bound_solution"] = cb
        msgs.append(
            f"{who}the final swarm lies on a curve of length <= {L:.3g}: no swarm on such a curve is closer than "
            f"W2 {cb:.2g} to the target"
        )
    if warns:
        kind = "far"
    elif w2 <= 1.5 * floor:
        kind = "formed"
    else:
        kind = "approximate"
    return Verdict(
        kind, "solution", task.name, task.reading, lower, certified, bounds, figures, tuple(msgs), tuple(warns)
    )


def comparison_verdicts(res, prior: Verdict | None = None, scenario: str = "nominal") -> list[Verdict]:
    """One after-solve verdict per controller of a :class:`~momentctl.compare.ComparisonResult`.

    Read from its table (mean over seeds of ``scenario``, else the first scenario) and the first
    seed's realized controls; nothing is simulated again.
    """
    table = res.table
    if len(table) == 0:
        return []
    scen = scenario if scenario in set(table["scenario"]) else table["scenario"].iloc[0]
    out = []
    for name in dict.fromkeys(table["controller"]):
        rows = table[(table["controller"] == name) & (table["scenario"] == scen)]
        if len(rows) == 0:
            continue
        key = (name, scen, int(rows["seed"].iloc[0]))
        if key not in res.rollouts:
            continue
        figures = {"n_robots": int(rows["n_eval"].iloc[0]), "n_seeds": len(rows)}
        out.append(
            _quality(
                res.task,
                res.rollouts[key].controls,
                float(rows["rkhs_ratio"].mean()),
                float(rows["w2"].mean()),
                float(rows["w2_floor"].mean()),
                int(rows["w2_n"].iloc[0]),
                figures,
                prior,
                label=str(name),
            )
        )
    return out


@dataclass(frozen=True)
class VerdictReport:
    """The task's verdict and the verdicts of its solutions, as written next to a run.

    Attributes
    ----------
    verdicts : tuple of Verdict
        The task's first, then one per solution / controller.
    """

    verdicts: tuple

    def lines(self) -> list[str]:
        return [line for v in self.verdicts for line in v.lines()]

    def to_dict(self) -> dict:
        return {"verdicts": [v.to_dict() for v in self.verdicts]}

    def save(self, path) -> Path:
        """Write ``verdict.json`` (format ``momentctl.Verdict`` v1) atomically; returns the path."""
        return write_json(path, "momentctl.Verdict", 1, self.to_dict())


def report_verdicts(task: Task, *, solution=None, comparison=None, bound: BoundResult | None = None) -> VerdictReport:
    """The verdicts a command prints and writes: the task's, then the solution's or every compared controller's.

    Parameters
    ----------
    task : Task
    solution : OCPSolution or ControlSignal, optional
        Scored on a fresh swarm (:func:`solution_verdict`) unless ``comparison`` already scored it.
    comparison : ComparisonResult, optional
        Its table gives each controller's verdict (:func:`comparison_verdicts`); its
        reachability bound is reused.
    bound : BoundResult, optional
        A reachability bound already computed for ``task``.
    """
    if bound is None and comparison is not None and isinstance(getattr(comparison, "bound", None), BoundResult):
        bound = comparison.bound
    pv = task_verdict(task, bound=bound)
    vs = [pv]
    if comparison is not None:
        vs += comparison_verdicts(comparison, pv)
    elif solution is not None:
        controls = solution if isinstance(solution, ControlSignal) else solution.controls
        vs.append(solution_verdict(task, controls, prior=pv))
    return VerdictReport(tuple(vs))
