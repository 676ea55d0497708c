"""Optimal-control baseline: direct collocation of the swarm's moment dynamics, solved by IPOPT.

The decision variables are the broadcast inputs ``u`` (angular) and ``v`` (linear), piecewise
constant on the task's grid (paper: 200 intervals of ``tau = 0.05``), so a solution applies
unchanged to any swarm and can be replayed as PPO actions. The robots carrying the moments are
either

* ``ensemble="quadrature"`` (default): the *infinite* swarm, through the quadrature ensemble of
  :meth:`momentctl.swarm.Swarm.quadrature`. With independent coupling the virtual robots start
  at the origin and carry the displacement ``D(beta, theta_0)``; the swarm's moments are the
  binomial convolution of the initial pattern's exact moments with their weighted moments,
  which for a fixed initial pattern is the constant matrix of
  :func:`momentctl.moments.convolution_operator`: ``m = C @ [1, m_virtual]``. With functional
  coupling the virtual robots start at their real positions and their weighted moments are the
  swarm's.
* ``ensemble="samples"``: ``n_robots`` robots drawn with the seed (the paper's 30 observed
  robots of eqs. (5)-(6)); their sample moments are optimized, so the solution can overfit the
  sample.
* ``ensemble=QuadratureEnsemble(...)``: a given ensemble (any states, beta nodes, weights and
  initial pattern), e.g. the infinite swarm under an *estimated* beta law at the state it has
  reached at a re-planning time; with ``task.with_(T=remaining)`` this is the shrinking-horizon
  re-plan of :mod:`momentctl.mpc`.

**Transcription.** Direct collocation, Hermite--Simpson in compressed form, one collocation
interval per control interval. The states at the N + 1 grid times are decision variables:
every robot's position ``(x_i, y_i)`` and one shared heading integral ``phi`` with
``phi' = u``, from which every heading follows exactly, ``theta_i = theta0_i + beta_i phi``
(so the heading needs one state per grid time instead of one per robot; with 30 robots this
cuts the KKT factorization, IPOPT's dominant cost, about 3x). The collocation defects are
``phi_{l+1} - phi_l - tau u_l`` (exact, linear) and, per robot, Hermite--Simpson's
``p_{l+1} - p_l - tau/6 (f_l + 4 f_m + f_{l+1})``; because ``f`` does not depend on the position,
the Hermite midpoint state enters only through ``theta_m = theta0 + beta (phi_l + phi_{l+1})/2``.
The position error is ``O(tau^4)`` globally; at IPOPT's default tolerance the converged
defects (~1e-9 per interval) dominate it (measured on circle-to-circle, paper grid: predicted
and exactly re-simulated states agree to 1.4e-7, moments to 2e-6). The NLP is built from CasADi SX:
one robot-interval's defect and one grid point's objective are ``casadi.Function`` objects
mapped over the grid (``Function.map``), so the graph has no Python loop over robots, and IPOPT
(MUMPS) gets a sparse problem with exact derivatives. The Hessian of the Lagrangian is
assembled from the per-block Hessians (tested against CasADi's own); CasADi's generic Hessian of
the whole graph took 6 s to build for 30 robots.

**One NLP per layout.** The robots (states at the start of the horizon, beta factors, quadrature
weights) and the objective's per-grid-point coefficients are CasADi parameters, so the NLP of a
layout (grid, order, number of robots, initial pattern, target, weights) is built once per
process and cached: another seed's sample, another law's quadrature, or a re-plan from a reached
state over the remaining horizon (:func:`solve_remaining`: the past intervals dead, their inputs
fixed at 0) reuse it.

**Objective** (all weights in :class:`OCPWeights`)::

    J = w_T ||m(T) - m_F||_H^2 + w_run * mean_{l=0..N} ||m(t_l) - m_F||_H^2
        + w_u * int (u^2 + v^2) dt
        - p * mean_l sum_{|r|=2} c_r(t_l)^2          (paper Remark 1, c = central 2nd moments)
        + w_sep * mean_{l, i<j} max(0, 1 - |p_i - p_j|^2 / d_min^2)^2   (samples only)

subject to ``|u| <= u_max``, ``|v| <= v_max`` and the collocated dynamics.
"""

from __future__ import annotations

import math
import numbers
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Literal

import numpy as np

from ._validation import check_order, check_positive_int
from .controls import ControlSignal
from .moments import convolution_operator, n_moments, rkhs_weights
from .simulate import simulate
from .swarm import QuadratureEnsemble, Robots
from .tasks import Task
from .tasks import get as get_task

__all__ = [
    "OCPWeights",
    "OCPSolution",
    "OCPSolveError",
    "StartInfo",
    "solve_ocp",
    "solve_ocp_continuation",
    "solve_remaining",
    "prepare_remaining",
    "clear_nlp_cache",
    "WARM_START_OPTIONS",
    "default_initial_guess",
    "quadrature_nodes",
    "ENSEMBLES",
]

ENSEMBLES = ("quadrature", "samples")

_DEFAULT_NODES = 16
_DEFAULT_FUNCTIONAL_AREA_NODES = 8


class OCPSolveError(RuntimeError):
    """IPOPT did not converge; ``status`` holds its return status, ``solution`` the last iterate.

    Attributes
    ----------
    status : str
        IPOPT's return status, e.g. ``"Maximum_Iterations_Exceeded"``.
    solution : OCPSolution
        The (unconverged) best iterate, flagged ``success=False``; never use it as a control
        without checking.
    """

    def __init__(self, message: str, status: str, solution: OCPSolution | None = None):
        super().__init__(message)
        self.status = status
        self.solution = solution


@dataclass(frozen=True)
class OCPWeights:
    """Weights of the objective terms (see the module docstring).

    Parameters
    ----------
    final : float, default 1.0
        ``w_T`` on the final-time squared RKHS error.
    running : float, default 0.0
        ``w_run`` on the mean over the grid of the squared RKHS error. Measured on
        circle-to-circle, a running term pulls the swarm early toward a compromise shape and
        worsens the final pattern (see benchmarks/results/ocp.md), so it is off by default.
    effort : float, default 1e-4
        ``w_u`` on ``int (u^2 + v^2) dt``. Measured (benchmarks/results/ocp.md): smaller weights
        fit the final pattern more closely but leave the problem nearly degenerate, and IPOPT's
        iterations grow several-fold (line-to-cluster: 127 iterations at 1e-4, 870 at 1e-5,
        906 at 1e-6; 30-sample circle-to-circle: 45 at 1e-4, 516 at 1e-6), with effort 3-10x
        larger. 1e-4 keeps every paper task fast; for the last bit of accuracy on
        circle-to-circle (RMS displacement error over beta, an upper bound on the true W2:
        0.052 at 1e-4, 0.029 at 1e-5, 0.021 at 1e-6) pass a smaller weight or continue from
        the 1e-4 solution (:func:`solve_ocp_continuation`).
    spread : float, default 0.0
        ``p`` of paper Remark 1: reward for the squared central second moments (needs order >= 2).
    separation : float, default 0.0
        Weight of the soft pairwise-separation penalty (``ensemble="samples"`` only).
    d_min : float, default 0.1
        Contact distance used by the separation penalty (pattern length units).
    """

    final: float = 1.0
    running: float = 0.0
    effort: float = 1e-4
    spread: float = 0.0
    separation: float = 0.0
    d_min: float = 0.1

    def __post_init__(self):
        for f in fields(self):
            val = getattr(self, f.name)
            if isinstance(val, bool) or not isinstance(val, numbers.Real) or not math.isfinite(float(val)):
                raise TypeError(f"weights.{f.name} must be a finite number, got {val!r}")
            if val < 0:
                raise ValueError(f"weights.{f.name} must be >= 0, got {val}")
            object.__setattr__(self, f.name, float(val))
        if self.d_min <= 0:
            raise ValueError(f"weights.d_min must be > 0, got {self.d_min}")
        if self.final == 0 and self.running == 0:
            raise ValueError("weights.final and weights.running cannot both be 0 (nothing to steer toward)")


@dataclass(frozen=True)
class StartInfo:
    """One IPOPT run of a multi-start or continuation."""

    objective: float
    status: str
    success: bool
    iterations: int
    solve_time: float
    label: str = ""


@dataclass(frozen=True)
class OCPSolution:
    """Result of :func:`solve_ocp`.

    Attributes
    ----------
    controls : ControlSignal
        The optimal broadcast inputs on the task grid (N intervals); ``metadata`` records the
        solver, task, ensemble, order, weights, seed and IPOPT status.
    moments : ndarray, shape (N + 1, K)
        Swarm moments predicted by the transcription at the grid times (order ``order``).
    states : ndarray, shape (N + 1, q, 3)
        Predicted states of the ensemble's (virtual) robots.
    times : ndarray, shape (N + 1,)
    objective : float
        Value of the objective at the returned point.
    terms : dict[str, float]
        Unweighted objective terms: ``final_error`` (``||m(T) - m_F||_H^2``), ``running_error``
        (its mean over the grid), ``effort`` (``int u^2 + v^2 dt``), ``spread``
        (``mean_l sum c_r^2``), ``separation`` (mean soft overlap).
    weights : OCPWeights
    status : str
        IPOPT's return status (e.g. ``"Solve_Succeeded"``).
    success : bool
    iterations : int
        IPOPT iterations of the returned start.
    n_variables, n_constraints, jac_nnz : int
        Problem size: decision variables, equality constraints, nonzeros of the constraint
        Jacobian.
    build_time : float
        Seconds this call spent building the NLP and the IPOPT instance (symbolic derivatives
        included); 0 when both were already built in this process (the NLP is cached per layout).
    solve_time : float
        Seconds spent in IPOPT over all starts.
    starts : tuple of StartInfo
        Every start that was run (multi-start); :attr:`objective_spread` summarizes them.
    solve_cpu_time : float
        CPU seconds of the solves (IPOPT is single-threaded here; on a shared machine this is
        the steadier number).
    check_error : float
        ``||m(T) - m_F||_H^2`` of the returned controls re-simulated by the foundation's exact
        simulator: for ``"quadrature"`` with twice the nodes (so a value far from
        ``terms["final_error"]`` means too few nodes), for ``"samples"`` on the same robots.
    task_name, ensemble, order : str, str, int
    robots : Robots or None
        The sampled robots (``ensemble="samples"``).
    quadrature : QuadratureEnsemble or None
        The virtual robots (``ensemble="quadrature"``).
    """

    controls: ControlSignal
    moments: np.ndarray
    states: np.ndarray
    times: np.ndarray
    objective: float
    terms: dict
    weights: OCPWeights
    status: str
    success: bool
    iterations: int
    n_variables: int
    n_constraints: int
    jac_nnz: int
    build_time: float
    solve_time: float
    starts: tuple = ()
    solve_cpu_time: float = 0.0
    check_error: float = float("nan")
    task_name: str = ""
    ensemble: str = "quadrature"
    order: int = 1
    robots: Robots | None = None
    quadrature: Any = None
    _warm: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def objective_spread(self) -> dict:
        """Summary of the multi-start objectives: ``n``, ``n_success``, ``best``, ``worst``, ``median``."""
        obj = np.array([s.objective for s in self.starts if s.success])
        out = {"n": len(self.starts), "n_success": int(obj.size)}
        if obj.size:
            out.update(best=float(obj.min()), worst=float(obj.max()), median=float(np.median(obj)))
        return out

    @property
    def final_moments(self) -> np.ndarray:
        """Predicted ``m(T)``, shape (K,)."""
        return self.moments[-1]

    def summary(self) -> dict:
        """Flat dict of the scalar results (for tables and logs)."""
        return {
            "task": self.task_name,
            "ensemble": self.ensemble,
            "order": self.order,
            "objective": self.objective,
            **self.terms,
            "status": self.status,
            "success": self.success,
            "iterations": self.iterations,
            "n_variables": self.n_variables,
            "n_constraints": self.n_constraints,
            "jac_nnz": self.jac_nnz,
            "build_time": self.build_time,
            "solve_time": self.solve_time,
            "solve_cpu_time": self.solve_cpu_time,
            "check_error": self.check_error,
            **{f"starts_{k}": v for k, v in self.objective_spread.items()},
        }


# ---------------------------------------------------------------------------- argument checks
def _as_task(task) -> Task:
    if isinstance(task, Task):
        return task
    if isinstance(task, str):
        return get_task(task)
    raise TypeError(f"task must be a momentctl.tasks.Task or a registered task name, got {type(task).__name__}")


def _as_weights(weights) -> OCPWeights:
    if weights is None:
        return OCPWeights()
    if isinstance(weights, OCPWeights):
        return weights
    if isinstance(weights, Mapping):
        known = {f.name for f in fields(OCPWeights)}
        bad = set(weights) - known
        if bad:
            raise ValueError(f"unknown weight(s) {sorted(bad)}; known: {sorted(known)}")
        return OCPWeights(**weights)
    raise TypeError(f"weights must be None, an OCPWeights or a dict, got {type(weights).__name__}")


def _as_bounds(bounds, task: Task) -> tuple[float, float]:
    if bounds is None:
        return float(task.u_max), float(task.v_max)
    if isinstance(bounds, Mapping):
        bad = set(bounds) - {"u", "v", "u_max", "v_max"}
        if bad:
            raise ValueError(f"bounds keys must be 'u_max' and 'v_max', got {sorted(bad)}")
        pair = (bounds.get("u_max", bounds.get("u", task.u_max)), bounds.get("v_max", bounds.get("v", task.v_max)))
    elif isinstance(bounds, Sequence) and not isinstance(bounds, str) and len(bounds) == 2:
        pair = tuple(bounds)
    else:
        raise TypeError(f"bounds must be None, (u_max, v_max) or a dict with 'u_max'/'v_max', got {bounds!r}")
    out = []
    for name, val in zip(("u_max", "v_max"), pair):
        if isinstance(val, bool) or not isinstance(val, numbers.Real):
            raise TypeError(f"bounds {name} must be a positive number, got {val!r}")
        if not math.isfinite(float(val)) or val <= 0:
            raise ValueError(f"bounds {name} must be a positive finite number (|input| <= {name}), got {val}")
        out.append(float(val))
    return out[0], out[1]


def _as_nodes(nodes, task: Task | None = None) -> tuple[int, int]:
    nb = _DEFAULT_NODES
    if task is not None and task.swarm.coupling == "functional" and not task.swarm.initial.is_curve:
        # Area layout: the virtual robots are nodes x w-nodes; measured (benchmarks/results/functional.md),
        # 8 nodes over s reach the same fresh-robot W2 as 16 at a fraction of the solve time.
        nb = _DEFAULT_FUNCTIONAL_AREA_NODES
    if nodes is None:
        return nb, _DEFAULT_NODES
    if isinstance(nodes, Sequence) and len(nodes) == 2:
        return check_positive_int(nodes[0], "nodes[0]"), check_positive_int(nodes[1], "nodes[1]")
    return check_positive_int(nodes, "nodes"), _DEFAULT_NODES


# ---------------------------------------------------------------------------- initial guess
def default_initial_guess(task: Task, bounds: tuple[float, float] | None = None, wiggle: float = 0.05) -> ControlSignal:
    """Turn toward the target's mean, then drive there at constant speed.

    The turn (at most 90 degrees: a target behind the swarm is reached by backing up) uses half
    the angular bound; the drive spreads the distance over the remaining time, for the mean
    factor ``E[beta]`` and the mean initial heading.

    Parameters
    ----------
    task : Task
    bounds : (u_max, v_max), optional
        Default: the task's.
    wiggle : float, default 0.05
        Amplitude, as a fraction of ``u_max``, of one period of a sine added to ``u`` to break
        the mirror symmetry of the straight drive (a saddle point of symmetric tasks).

    Returns
    -------
    ControlSignal
        On ``task.times``.
    """
    task = _as_task(task)
    u_max, v_max = _as_bounds(bounds, task)
    N, tau = task.n_steps, task.tau
    delta = np.asarray(task.target.mean(), float) - np.asarray(task.swarm.initial.mean(), float)
    dist = float(np.hypot(*delta))
    beta = task.swarm.beta.mean()
    heading = task.swarm.heading.mean()
    u = np.zeros(N)
    v = np.zeros(N)
    if dist < 1e-9:
        # No translation needed; a tiny forward speed keeps the derivatives w.r.t. u non-zero.
        v[:] = 1e-3
    else:
        turn = math.remainder(math.atan2(delta[1], delta[0]) - heading, 2 * math.pi)
        sign = 1.0
        if abs(turn) > math.pi / 2:
            turn = math.remainder(turn - math.pi, 2 * math.pi)
            sign = -1.0
        rate = 0.5 * u_max * beta
        n_turn = min(int(math.ceil(abs(turn) / (rate * tau))), N // 2) if abs(turn) > 1e-12 else 0
        if n_turn:
            u[:n_turn] = turn / (beta * n_turn * tau)
        v[n_turn:] = sign * dist / (beta * (N - n_turn) * tau)
    if wiggle:
        # A straight drive is mirror-symmetric, and for mirror-symmetric tasks that symmetric
        # point is a saddle IPOPT can stop on (circle-to-circle: W2 0.096 there, 0.063 = the
        # floor from a wiggled start); a small zero-mean wiggle in u breaks the symmetry.
        t_mid = (np.arange(N) + 0.5) * tau
        u += wiggle * u_max * np.sin(2 * np.pi * t_mid / task.T)
    u = np.clip(u, -u_max, u_max)
    v = np.clip(v, -v_max, v_max)
    return ControlSignal(task.times, u, v, {"controller": "ocp-default-guess", "task": task.name})


def _perturbed(
    guess: ControlSignal, rng: np.random.Generator, u_max: float, v_max: float, scale: float
) -> ControlSignal:
    """Guess plus smooth random noise (cubic interpolation of 9 random knots), clipped to the bounds."""
    from scipy.interpolate import CubicSpline

    t = guess.times
    mid = 0.5 * (t[:-1] + t[1:])
    knots = np.linspace(t[0], t[-1], 9)
    noise = CubicSpline(knots, rng.standard_normal((knots.size, 2)), axis=0)(mid)
    u = np.clip(guess.u + scale * u_max * noise[:, 0], -u_max, u_max)
    v = np.clip(guess.v + scale * v_max * noise[:, 1], -v_max, v_max)
    return ControlSignal(t, u, v, dict(guess.metadata))


# ---------------------------------------------------------------------------- NLP construction
@dataclass
class _Problem:
    """One NLP layout, built once and solved for any robots of that size (CasADi parameters).

    The parameters ``p`` are the ensemble (positions, headings, beta factors, weights: the
    virtual robots of any law, at any reached state) and the objective's per-grid-point
    coefficients, so a re-plan from another state under another estimated law, or over a
    shorter remaining horizon (its first ``elapsed`` intervals fixed at zero input: the state
    stays put, exactly), reuses the same NLP and its symbolic derivatives.
    """

    nlp: dict
    base_opts: dict
    n_var: int
    n_con: int
    n_par: int
    jac_nnz: int
    N: int
    tau: float
    q: int
    K: int
    weights: OCPWeights
    outputs: Any  # casadi Function (z, p) -> (moments K x N+1, node terms 3 x N+1, effort)
    build_time: float
    hess_lag: Any = None
    solvers: dict = field(default_factory=dict)

    def solver(self, ipopt_options: Mapping[str, Any]):
        """The IPOPT instance for these options (made once per options: CasADi fixes them at creation)."""
        import casadi as ca

        key = repr(sorted(ipopt_options.items()))
        hit = self.solvers.get(key)
        if hit is not None:
            return hit
        opts = {**self.base_opts, "ipopt": {**self.base_opts["ipopt"], **ipopt_options}}
        try:
            s = ca.nlpsol("ocp", "ipopt", self.nlp, opts)
        except RuntimeError as exc:
            # An unknown or ill-typed option reaches us as CasADi's raw RuntimeError: name it.
            lines = [l.strip() for l in str(exc).strip().splitlines() if l.strip()]
            last = lines[-1].split(": ", 1)[-1] if lines else str(exc)
            raise ValueError(f"solver_options {sorted(ipopt_options)}: IPOPT refused them ({last})") from exc
        self.solvers[key] = s
        return s

    def params(self, states0: np.ndarray, beta: np.ndarray, wts: np.ndarray, elapsed: int = 0) -> np.ndarray:
        """Parameter vector: robots (q, 3) at the start of the horizon, beta (q,), weights (q,) and the
        objective's coefficients of a horizon whose first ``elapsed`` intervals are dead."""
        w, N, k = self.weights, self.N, int(elapsed)
        coef = np.zeros((3, N + 1))
        live = np.r_[0, np.arange(k + 1, N + 1)]  # grid points of the remaining horizon (0 = its start)
        coef[:, live] = np.array([[w.running], [w.spread], [w.separation]]) / (N - k + 1)
        coef[0, N] += w.final
        states0 = np.asarray(states0, float)
        return np.concatenate(
            [
                states0[:, :2].ravel(),
                states0[:, 2],
                np.asarray(beta, float),
                np.asarray(wts, float),
                coef.ravel(order="F"),
            ]
        )

    def bounds(self, u_max: float, v_max: float, elapsed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Variable bounds: ``|u| <= u_max``, ``|v| <= v_max``, the first ``elapsed`` intervals' inputs fixed at 0."""
        N, k = self.N, int(elapsed)
        lbx = np.full(self.n_var, -np.inf)
        ubx = np.full(self.n_var, np.inf)
        lbx[:N], ubx[:N] = -u_max, u_max
        lbx[N : 2 * N], ubx[N : 2 * N] = -v_max, v_max
        lbx[:k] = ubx[:k] = 0.0
        lbx[N : N + k] = ubx[N : N + k] = 0.0
        return lbx, ubx


#: NLPs built in this process (see :func:`_problem`), least recently used first.
_NLP_CACHE: dict[tuple, _Problem] = {}
#: NLPs kept; one paper-task NLP holds a few MB of CasADi graph.
NLP_CACHE_SIZE = 8


def _problem(task: Task, order: int, q: int, initial, weights: OCPWeights, separation_pairs: bool) -> _Problem:
    """The NLP of this layout, built on first use and cached (the robots and the elapsed steps are parameters)."""
    C = None if initial is None else convolution_operator(initial.moments(order), order)
    key = (
        int(task.n_steps),
        float(task.tau),
        int(order),
        int(q),
        None if C is None else C.tobytes(),
        np.asarray(task.target_moments(order), float).tobytes(),
        _weights_key(weights),
        bool(separation_pairs),
    )
    hit = _NLP_CACHE.pop(key, None)
    if hit is None:
        hit = _build(task, order, q, C, weights, separation_pairs)
    _NLP_CACHE[key] = hit
    while len(_NLP_CACHE) > NLP_CACHE_SIZE:
        _NLP_CACHE.pop(next(iter(_NLP_CACHE)))
    return hit


def _weights_key(w: OCPWeights) -> tuple:
    return tuple(getattr(w, f.name) for f in fields(w))


def clear_nlp_cache() -> None:
    """Forget the NLPs built in this process (the next solve of each layout rebuilds it)."""
    _NLP_CACHE.clear()


def _cross_nodes(order: int) -> int:
    """Nodes over a functional area layout's hidden coordinate w: positions are affine in w and
    the displacement does not depend on it, so order//2 + 1 Gauss nodes integrate the objective's
    moments exactly."""
    return order // 2 + 1


def quadrature_nodes(task: Task, nodes=None, order: int | None = None) -> tuple[int, int, int]:
    """The quadrature sizes :func:`solve_ocp` uses for ``task``'s infinite swarm.

    Parameters
    ----------
    task : Task
    nodes : int or (int, int), optional
        As ``solve_ocp``'s ``nodes``; default: 16 over beta (8 over the layout coordinate of a
        functional area layout: measured, benchmarks/results/functional.md) and 16 over the heading.
    order : int, optional
        Moment order the quadrature must integrate (default ``task.order``): it sets the nodes over
        a functional area layout's hidden coordinate.

    Returns
    -------
    (n_nodes, n_heading_nodes, n_cross_nodes) : tuple of int
        The arguments of :meth:`momentctl.swarm.Swarm.quadrature`. Re-plans
        (:func:`momentctl.mpc.replan`) use the same rule, so a re-plan and the full solve see the
        same virtual robots.
    """
    nb, nh = _as_nodes(nodes, task)
    return nb, nh, _cross_nodes(task.order if order is None else check_order(order))


def _ensemble(task: Task, ensemble: str, n_robots: int, nodes, seed: int, robots: Robots | None, order: int = 8):
    """States0 (q, 3), beta (q,), weights (q,), convolution matrix or None, Robots, quadrature."""
    if isinstance(ensemble, QuadratureEnsemble):
        return (
            np.asarray(ensemble.states0, float),
            np.asarray(ensemble.beta, float),
            np.asarray(ensemble.weights, float),
            ensemble.initial,
            None,
            ensemble,
        )
    if ensemble == "quadrature":
        ens = task.swarm.quadrature(*quadrature_nodes(task, nodes, order))
        return ens.states0, ens.beta, ens.weights, ens.initial, None, ens
    if robots is None:
        robots = task.swarm.sample(check_positive_int(n_robots, "n_robots"), np.random.default_rng(seed))
    elif not isinstance(robots, Robots):
        raise TypeError(f"robots must be a momentctl.swarm.Robots, got {type(robots).__name__}")
    n = robots.n
    return np.asarray(robots.states, float), np.asarray(robots.beta, float), np.full(n, 1.0 / n), None, robots, None


def _build(
    task: Task, order: int, q: int, C: np.ndarray | None, weights: OCPWeights, separation_pairs: bool
) -> _Problem:
    """Build the NLP of ``q`` robots on ``task``'s grid; ``C``: the convolution matrix of the initial pattern
    (independent coupling) or None (the robots carry real positions). See :class:`_Problem` for the parameters."""
    import casadi as ca

    from .moments import casadi_weighted_moments

    t0 = time.perf_counter()
    N, tau = task.n_steps, float(task.tau)
    K = n_moments(order)
    n_s = 1 + 2 * q  # state per grid time: [phi, x_1, y_1, ..., x_q, y_q]
    n_z = 2 * N + n_s * N

    # ---- parameters: the robots at the start of the horizon and the objective's coefficients
    p_xy, p_th, p_beta, p_w = ca.SX.sym("xy0", 2 * q), ca.SX.sym("theta0", q), ca.SX.sym("beta", q), ca.SX.sym("w", q)
    p_coef = ca.SX.sym("coef", 3, N + 1)  # (err, spread, sep) coefficient of each grid point
    p = ca.vertcat(p_xy, p_th, p_beta, p_w, ca.vec(p_coef))

    # ---- one robot on one collocation interval (Hermite-Simpson, compressed form). The
    # heading theta_i = theta0_i + beta_i phi is carried by the one shared state phi' = u (exact,
    # a linear defect), and x, y do not enter the right-hand side, so the Hermite midpoint state
    # reduces to theta_m = theta0 + beta (phi_a + phi_b) / 2 and the position defect is Simpson's rule.
    pa, pb = ca.SX.sym("pa", 2), ca.SX.sym("pb", 2)
    phia, phib, vs, bs, th0 = (ca.SX.sym(n) for n in ("phia", "phib", "v", "beta", "theta0"))

    def f(phi):
        th = th0 + bs * phi
        return ca.vertcat(bs * vs * ca.cos(th), bs * vs * ca.sin(th))

    defect = pb - pa - (tau / 6.0) * (f(phia) + 4.0 * f(0.5 * (phia + phib)) + f(phib))
    F_int = ca.Function("hs_defect", [pa, pb, phia, phib, vs, bs, th0], [defect])
    lam2 = ca.SX.sym("lam", 2)
    loc = ca.vertcat(pa, pb, phia, phib, vs)
    H_int = ca.Function("hs_hess", [pa, pb, phia, phib, vs, bs, th0, lam2], [ca.hessian(ca.dot(lam2, defect), loc)[0]])

    # ---- one grid point's objective: c_err ||m - m_F||_H^2 - c_spread sum c_r^2 + c_sep overlap
    xs = ca.SX.sym("s", n_s)
    ws = ca.SX.sym("ws", q)
    P = ca.reshape(xs[1:], 2, q).T  # (q, 2): robot rows
    m = casadi_weighted_moments(P, ws, order)
    if C is not None:
        m = ca.DM(C[:, 0]) + ca.DM(C[:, 1:]) @ m
    e = m - ca.DM(task.target_moments(order))
    err = ca.dot(ca.DM(rkhs_weights(order)) * e, e)
    if order >= 2:
        c2 = ca.vertcat(m[2] - m[0] ** 2, m[3] - m[0] * m[1], m[4] - m[1] ** 2)
        spread = ca.sumsqr(c2)
    else:
        spread = ca.SX(0)
    if separation_pairs and q > 1:
        I, J = (ix.tolist() for ix in np.triu_indices(q, 1))
        d2 = (P[I, 0] - P[J, 0]) ** 2 + (P[I, 1] - P[J, 1]) ** 2
        sep = ca.sumsqr(ca.fmax(0, 1 - d2 / weights.d_min**2)) / len(I)
    else:
        sep = ca.SX(0)
    cw = ca.SX.sym("cw", 3)  # coefficients of (err, spread, sep) at this grid point
    psi = cw[0] * err - cw[1] * spread + cw[2] * sep
    F_node = ca.Function("node", [xs, ws], [m, ca.vertcat(err, spread, sep)])
    H_node = ca.Function("node_hess", [xs, ws, cw], [ca.hessian(psi, xs)[0]])

    # ---- decision vector z = [u (N), v (N), s_1 .. s_N]
    z = ca.SX.sym("z", n_z)
    U = z[:N].T
    V = z[N : 2 * N].T
    X = ca.horzcat(ca.vertcat(0, p_xy), ca.reshape(z[2 * N :], n_s, N))
    Phi = X[0, :]
    R = ca.reshape(X[1:, :], 2, q * (N + 1))  # column l * q + i: robot i at time l
    Pa_rep = ca.reshape(ca.repmat(Phi[:, :-1], q, 1), 1, q * N)
    Pb_rep = ca.reshape(ca.repmat(Phi[:, 1:], q, 1), 1, q * N)
    Vrep = ca.reshape(ca.repmat(V, q, 1), 1, q * N)
    Brep = ca.repmat(p_beta.T, 1, N)
    Trep = ca.repmat(p_th.T, 1, N)
    args = (R[:, : q * N], R[:, q:], Pa_rep, Pb_rep, Vrep, Brep, Trep)
    g = ca.vertcat(
        ca.vec(F_int.map(q * N)(*args)),  # ordered (l, i, component)
        (Phi[:, 1:] - Phi[:, :-1] - tau * U).T,
    )

    M, node_terms = F_node.map(N + 1)(X, p_w)  # K x (N + 1), 3 x (N + 1)
    effort = tau * (ca.sumsqr(U) + ca.sumsqr(V))
    # Grid points whose objective terms can be weighted: the final one, or all with a running term.
    # Only these enter J, so the objective's graph holds only the grid points it needs.
    per_point = weights.running > 0 or weights.spread > 0 or weights.separation > 0
    active = np.arange(1, N + 1) if per_point else np.array([N])  # variable grid points (Hessian)
    in_J = np.r_[0, active] if per_point else active  # point 0 is constant but part of the objective's value
    sgn = ca.DM([1.0, -1.0, 1.0])
    J_obj = weights.effort * effort + ca.sum1(ca.sum2(sgn * p_coef[:, in_J.tolist()] * node_terms[:, in_J.tolist()]))

    # ---- exact Hessian of the Lagrangian, assembled from the per-block Hessians. CasADi's
    # generic SX Hessian of the whole NLP takes seconds (colouring a graph of ~1e6 nodes); the
    # blocks are tiny and their structure is known, so we scatter them with one sparse product.
    lam_f = ca.SX.sym("lam_f")
    lam_g = ca.SX.sym("lam_g", g.numel())
    Lg = ca.reshape(lam_g[: 2 * q * N], 2, q * N)
    Hb = H_int.map(q * N)(*args, Lg)
    li, ii = np.divmod(np.arange(q * N), q)  # interval, robot of each block
    li, ii = li[:, None], ii[:, None]

    def sidx(l, comp):  # global index of state component comp at grid time l (-1 at l = 0: fixed)
        return np.where(l > 0, 2 * N + (l - 1) * n_s + comp, -1)

    xy = 1 + 2 * ii + np.arange(2)
    gidx = np.hstack([sidx(li, xy), sidx(li + 1, xy), sidx(li, 0), sidx(li + 1, 0), N + li])  # (qN, 7)
    blocks = [(gidx, H_int.sparsity_out(0), Hb.nz[:])]
    Hn = H_node.map(active.size)(X[:, active.tolist()], p_w, p_coef[:, active.tolist()])
    blocks.append((2 * N + (active[:, None] - 1) * n_s + np.arange(n_s), H_node.sparsity_out(0), lam_f * Hn.nz[:]))
    blocks.append(
        (np.arange(2 * N)[:, None], ca.Sparsity.dense(1, 1), lam_f * ca.DM.ones(2 * N) * (2 * tau * weights.effort))
    )
    H_triu = _scatter_triu(blocks, n_z)
    hess_lag = ca.Function(
        "nlp_hess_l", [z, p, lam_f, lam_g], [H_triu], ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]
    )

    base_opts = {
        "print_time": False,
        "hess_lag": hess_lag,
        "ipopt": {"print_level": 0, "sb": "yes", "linear_solver": "mumps", "max_iter": 300},
    }
    outputs = ca.Function("outputs", [z, p], [M, node_terms, effort])
    jac_nnz = ca.Function("g", [z, p], [g]).sparsity_jac(0, 0).nnz()
    return _Problem(
        {"x": z, "p": p, "f": J_obj, "g": g},
        base_opts,
        int(n_z),
        int(g.numel()),
        int(p.numel()),
        int(jac_nnz),
        N,
        tau,
        q,
        K,
        weights,
        outputs,
        time.perf_counter() - t0,
        hess_lag,
    )


def _scatter_triu(blocks, n: int):
    """Sum sparse symmetric blocks into one upper-triangular sparse SX matrix.

    Parameters
    ----------
    blocks : list of (gidx, sparsity, values)
        ``gidx`` (nb, b) int: global variable index of each block's b local variables (-1: not
        a variable, dropped); ``sparsity``: the b x b pattern shared by the nb blocks;
        ``values``: SX column of their nonzeros, block after block (CasADi's order).
    n : int
        Number of variables.
    """
    import casadi as ca

    rows, cols, src, vals = [], [], [], []
    offset = 0
    for gidx, sp, v in blocks:
        lr, lc = (np.asarray(a, dtype=np.int64) for a in sp.get_triplet())
        r, c = gidx[:, lr], gidx[:, lc]  # (nb, nnz of the block)
        keep = (r >= 0) & (c >= 0) & (r <= c)
        rows.append(r[keep])
        cols.append(c[keep])
        src.append(offset + np.flatnonzero(keep.ravel()))
        vals.append(v)
        offset += v.numel()
    rows, cols, src = np.concatenate(rows), np.concatenate(cols), np.concatenate(src)
    key = cols.astype(np.int64) * n + rows  # column-major order = CasADi's nonzero order
    uniq, dest = np.unique(key, return_inverse=True)
    S = ca.DM.triplet(dest.tolist(), src.tolist(), ca.DM.ones(src.size), uniq.size, offset)
    nz = ca.mtimes(S, ca.vertcat(*vals))
    sp = ca.Sparsity.triplet(n, n, (uniq % n).tolist(), (uniq // n).tolist())
    return ca.SX(sp, nz)


def _signature(N, tau, order, states0, beta) -> tuple:
    """Identity of an NLP layout and its robots: a previous iterate is reusable only if equal."""
    return (int(N), float(tau), int(order), np.asarray(states0, float).tobytes(), np.asarray(beta, float).tobytes())


def _pack(traj: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """States (L, q, 3) and heading integrals phi (L,) -> columns (1 + 2q, L): [phi, x_1, y_1, ...]."""
    return np.column_stack([phi, traj[..., :2].reshape(traj.shape[0], -1)]).T


def _unpack(cols: np.ndarray, q: int, theta0: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """Inverse of :func:`_pack`: (1 + 2q, L) -> states (L, q, 3), theta = theta0 + beta phi."""
    phi = cols[0]
    pos = cols[1:].T.reshape(-1, q, 2)
    return np.concatenate([pos, (theta0 + beta * phi[:, None])[..., None]], axis=-1)


def _z_from_controls(states0: np.ndarray, beta: np.ndarray, controls: ControlSignal) -> np.ndarray:
    """The NLP's decision vector of ``controls`` (on the NLP's grid) and the states they reach exactly."""
    traj = simulate(states0, beta, controls)
    phi = np.concatenate([[0.0], np.cumsum(controls.u * controls.dt)])
    return np.concatenate([controls.u, controls.v, _pack(traj[1:], phi[1:]).ravel(order="F")])


# ---------------------------------------------------------------------------- public solver
def solve_ocp(
    task: Task | str,
    *,
    ensemble: Literal["quadrature", "samples"] | QuadratureEnsemble = "quadrature",
    n_robots: int = 30,
    nodes: int | tuple[int, int] | None = None,
    weights: OCPWeights | Mapping[str, float] | None = None,
    bounds: tuple[float, float] | Mapping[str, float] | None = None,
    initial_guess: OCPSolution | ControlSignal | None = None,
    solver_options: Mapping[str, Any] | None = None,
    seed: int = 0,
    order: int | None = None,
    robots: Robots | None = None,
    n_starts: int | None = None,
    retries: int = 2,
    perturbation: float = 0.3,
    allow_unconverged: bool = False,
) -> OCPSolution:
    """Solve the pattern-control OCP of ``task`` by Hermite--Simpson collocation and IPOPT.

    Parameters
    ----------
    task : Task or str
        The task (or a registered name); its grid (``T``, ``tau``), bounds and order are used.
    ensemble : {"quadrature", "samples"} or QuadratureEnsemble, default "quadrature"
        Infinite swarm through quadrature nodes, or ``n_robots`` sampled robots, or a given
        ensemble (``nodes`` is then ignored): its ``states0`` (q, 3) are the states at the
        start of this task's horizon, ``beta`` (q,), ``weights`` (q,) and ``initial`` (the
        pattern the nodes' displacements are convolved with; None when the nodes carry real
        positions). To re-plan from a reached state over the remaining horizon, pass that
        ensemble and ``task.with_(T=remaining_time)``; the solution is labelled
        ``ensemble="quadrature"`` and its ``check_error`` re-simulates the same nodes.
    n_robots : int, default 30
        Sample size for ``ensemble="samples"`` (drawn with ``numpy.random.default_rng(seed)``).
    nodes : int or (int, int), optional
        Quadrature nodes over beta (and over a random initial heading); default 16 (and 16).
        With a fixed heading the ensemble has ``nodes`` virtual robots. Functional coupling on
        an area initial pattern: nodes over the layout coordinate s (default 8), each times
        ``order // 2 + 1`` nodes over the hidden coordinate w (exact for the moments).
    weights : OCPWeights or dict, optional
        Objective weights; default the task's ``ocp_defaults["weights"]`` if it has them, else
        ``OCPWeights()`` (final-time error, effort 1e-4).
    bounds : (u_max, v_max) or dict, optional
        Input bounds ``|u| <= u_max``, ``|v| <= v_max``; default the task's.
    initial_guess : OCPSolution or ControlSignal, optional
        Warm start. A ControlSignal (any grid) is resampled onto the task grid, clipped to the
        bounds, and the states are initialized by simulating it exactly. An OCPSolution of the
        same problem (grid, order, robots) also passes its iterate and multipliers to IPOPT
        (warm-start mode). Default:
        :func:`default_initial_guess`.
    solver_options : dict, optional
        IPOPT options (e.g. ``{"max_iter": 200, "tol": 1e-6}``); override the defaults
        (MUMPS, ``max_iter`` 300, silent; measured: every default-weight paper-task solve that
        converged took < 200 iterations; tiny effort weights can need more).
    seed : int, default 0
        Seeds the robot sample and the multi-start perturbations.
    order : int, optional
        Moment order (default the task's), in ``[1, MAX_ORDER]``.
    robots : Robots, optional
        Explicit robots for ``ensemble="samples"`` (overrides ``n_robots`` / ``seed`` drawing).
    n_starts : int, optional
        Number of IPOPT starts: the guess, then ``n_starts - 1`` smooth random perturbations of
        it; the best converged objective is returned and the spread reported in ``starts``.
        Default the task's ``ocp_defaults["n_starts"]`` if it has one, else 1.
    retries : int, default 2
        Extra perturbed starts tried only if none of the ``n_starts`` converged (measured:
        the 30-sample line-to-rectangle OCP, seed 0, stalls from the default guess and
        converges from a perturbed one).
    perturbation : float, default 0.3
        Size of the multi-start perturbations, as a fraction of the bounds.
    allow_unconverged : bool, default False
        Return a non-converged iterate (flagged ``success=False``) instead of raising.

    Returns
    -------
    OCPSolution

    Raises
    ------
    OCPSolveError
        If no start converged (and ``allow_unconverged`` is False); carries IPOPT's status.
    ValueError, TypeError
        On bad arguments.
    """
    task = _as_task(task)
    given = ensemble if isinstance(ensemble, QuadratureEnsemble) else None
    if given is None and ensemble not in ENSEMBLES:
        raise ValueError(f"ensemble must be one of {ENSEMBLES} or a QuadratureEnsemble, got {ensemble!r}")
    order = task.order if order is None else check_order(order)
    w = _as_weights(task.ocp_defaults.get("weights") if weights is None else weights)
    u_max, v_max = _as_bounds(bounds, task)
    n_starts = check_positive_int(task.ocp_defaults.get("n_starts", 1) if n_starts is None else n_starts, "n_starts")
    retries = check_positive_int(retries, "retries", minimum=0)
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise TypeError(f"seed must be an integer, got {type(seed).__name__}")
    if not (isinstance(perturbation, numbers.Real) and 0 <= perturbation < math.inf):
        raise ValueError(f"perturbation must be a number >= 0, got {perturbation!r}")
    if w.spread > 0 and order < 2:
        raise ValueError("weights.spread needs order >= 2 (it acts on the second central moments)")
    if w.separation > 0 and ensemble != "samples":
        raise ValueError(
            "weights.separation applies to ensemble='samples' only (virtual quadrature robots do not collide)"
        )
    ipopt_options = dict(solver_options or {})
    if initial_guess is not None and not isinstance(initial_guess, (OCPSolution, ControlSignal)):
        raise TypeError(
            f"initial_guess must be an OCPSolution, a ControlSignal or None, got {type(initial_guess).__name__}"
        )

    states0, beta, wts, initial, robots_used, quad = _ensemble(
        task, ensemble, n_robots, nodes, int(seed), robots, order
    )
    if given is not None:
        ensemble = "quadrature"

    # Warm start with multipliers only when the previous problem has the same layout and robots.
    warm = initial_guess._warm if isinstance(initial_guess, OCPSolution) else {}
    sig = _signature(task.n_steps, task.tau, order, states0, beta)
    use_mult = bool(warm) and warm.get("signature") == sig and not warm.get("elapsed", 0)
    if use_mult:
        ipopt_options = {**WARM_START_OPTIONS, **ipopt_options}
    tb = time.perf_counter()
    prob = _problem(task, order, beta.size, initial, w, w.separation > 0)
    solver = prob.solver(ipopt_options)
    build_time = time.perf_counter() - tb
    par = prob.params(states0, beta, wts)
    lbx, ubx = prob.bounds(u_max, v_max)

    if initial_guess is None:
        guess = default_initial_guess(task, (u_max, v_max))
    else:
        sig = initial_guess.controls if isinstance(initial_guess, OCPSolution) else initial_guess
        guess = sig.resample(task.times).clipped(u_max, v_max)

    rng = np.random.default_rng([int(seed), 7919])
    starts: list[StartInfo] = []
    best = None
    solve_time = solve_cpu = 0.0
    for k in range(n_starts + retries):
        if k >= n_starts and best is not None and best[1].success:
            break  # retries only when no start converged
        ctrl = guess if k == 0 else _perturbed(guess, rng, u_max, v_max, perturbation)
        args = {"x0": _z_from_controls(states0, beta, ctrl), "p": par, "lbx": lbx, "ubx": ubx, "lbg": 0.0, "ubg": 0.0}
        if k == 0 and use_mult:
            args["x0"] = np.asarray(warm["x"]) if warm["x"].size == prob.n_var else args["x0"]
            args["lam_x0"] = warm["lam_x"]
            args["lam_g0"] = warm["lam_g"]
        t0, c0 = time.perf_counter(), time.process_time()
        res = solver(**args)
        dt = time.perf_counter() - t0
        solve_time += dt
        solve_cpu += time.process_time() - c0
        st = solver.stats()
        label = "guess" if k == 0 else (f"perturbed-{k}" if k < n_starts else f"retry-{k - n_starts + 1}")
        info = StartInfo(
            float(res["f"]), str(st["return_status"]), bool(st["success"]), int(st["iter_count"]), dt, label
        )
        starts.append(info)
        # Best = converged with the lowest objective; an unconverged iterate only if none converged.
        key = (not info.success, info.objective)
        if best is None or key < best[0]:
            best = (key, info, res)

    _, info, res = best
    sol = _solution(
        task,
        prob,
        res,
        info,
        w,
        tuple(starts),
        solve_time,
        ensemble,
        order,
        robots_used,
        quad,
        seed,
        (u_max, v_max),
        states0,
        beta,
        par,
        build_time,
        sig,
    )
    sol = replace(sol, solve_cpu_time=solve_cpu, check_error=_check_error(task, sol, order, nodes, given))
    if not info.success and not allow_unconverged:
        raise OCPSolveError(
            f"IPOPT did not converge on task {task.name!r} ({ensemble}, order {order}): status {info.status!r} "
            f"after {info.iterations} iterations (best of {len(starts)} start(s)); pass allow_unconverged=True to get the "
            "iterate, or raise solver_options['max_iter'] / try other initial guesses.",
            info.status,
            sol,
        )
    return sol


#: IPOPT options of a start from a previous primal-dual solution: IPOPT takes the given multipliers,
#: pushes the point only a hair into the bounds' interior, and starts with a small barrier
#: parameter (the point is already near the central path's end).
WARM_START_OPTIONS: dict = {
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
    "mu_init": 1e-6,
}


def prepare_remaining(
    task: Task | str,
    ensemble: QuadratureEnsemble,
    *,
    warm: bool = True,
    weights: OCPWeights | Mapping[str, float] | None = None,
    order: int | None = None,
    solver_options: Mapping[str, Any] | None = None,
) -> float:
    """Build (or find in the cache) the NLP and the IPOPT instance that :func:`solve_remaining` will use.

    Why: CasADi fixes IPOPT's options when it creates the solver, so the first re-plan with
    warm-start options would create one (about as long as a few IPOPT iterations); a closed loop
    calls this before its first step instead.

    Parameters
    ----------
    task, ensemble, weights, order, solver_options
        As :func:`solve_remaining` (only the ensemble's size and initial pattern matter).
    warm : bool, default True
        Whether the re-plans will start from a previous solution (:data:`WARM_START_OPTIONS`).

    Returns
    -------
    float
        Seconds spent (0 when both were cached).
    """
    task = _as_task(task)
    order = task.order if order is None else check_order(order)
    w = _as_weights(task.ocp_defaults.get("weights") if weights is None else weights)
    t0 = time.perf_counter()
    prob = _problem(task, order, np.asarray(ensemble.beta).size, ensemble.initial, w, False)
    prob.solver({**WARM_START_OPTIONS, **(solver_options or {})} if warm else dict(solver_options or {}))
    return time.perf_counter() - t0


def solve_remaining(
    task: Task | str,
    ensemble: QuadratureEnsemble,
    elapsed: int,
    guess: ControlSignal,
    *,
    warm: OCPSolution | None = None,
    weights: OCPWeights | Mapping[str, float] | None = None,
    bounds: tuple[float, float] | Mapping[str, float] | None = None,
    order: int | None = None,
    solver_options: Mapping[str, Any] | None = None,
    allow_unconverged: bool = False,
) -> OCPSolution:
    """The OCP over the remaining horizon of ``task``'s grid, on the NLP built once for that grid.

    The same problem as :func:`solve_ocp` on ``task.with_(T=remaining)`` from ``ensemble``
    (the shrinking-horizon re-plan of :mod:`momentctl.mpc`), but posed on the full grid's
    cached NLP: the ``elapsed`` past intervals are dead (their inputs fixed at 0, so the state
    stays at ``ensemble``'s, exactly, and their effort is 0), the objective's running terms
    count only the remaining grid points, and the robots are parameters. So a re-plan builds
    nothing (after the first solve of the layout in this process) and can start from the
    previous plan's primal-dual point.

    Parameters
    ----------
    task : Task or str
        The full task (grid ``task.times``, bounds, order, target).
    ensemble : QuadratureEnsemble
        The robots at step ``elapsed``: ``states0`` (q, 3), ``beta`` (q,), ``weights`` (q,) and
        ``initial`` (as :func:`solve_ocp`'s given ensemble).
    elapsed : int
        Steps already applied, in ``[0, task.n_steps - 1]``.
    guess : ControlSignal
        Initial inputs of the remaining ``task.n_steps - elapsed`` intervals (resampled onto
        the remaining grid, clipped to the bounds); the states start as their exact simulation.
    warm : OCPSolution, optional
        A previous :func:`solve_remaining` / :func:`solve_ocp` solution of the same layout: its
        multipliers start IPOPT (with :data:`WARM_START_OPTIONS`).
    weights, bounds, order, solver_options, allow_unconverged
        As :func:`solve_ocp`.

    Returns
    -------
    OCPSolution
        On the remaining grid (``task.n_steps - elapsed`` intervals from time 0); ``build_time``
        is what this call spent building (0 when the NLP was cached).

    Raises
    ------
    OCPSolveError
        If IPOPT did not converge (e.g. ``max_cpu_time`` reached) and ``allow_unconverged`` is False.
    """
    task = _as_task(task)
    if not isinstance(ensemble, QuadratureEnsemble):
        raise TypeError(f"ensemble must be a momentctl.swarm.QuadratureEnsemble, got {type(ensemble).__name__}")
    N = task.n_steps
    k = check_positive_int(elapsed, "elapsed", minimum=0)
    if k >= N:
        raise ValueError(f"elapsed must lie in [0, {N - 1}] (the task's steps minus one), got {elapsed}")
    if not isinstance(guess, ControlSignal):
        raise TypeError(f"guess must be a ControlSignal, got {type(guess).__name__}")
    if warm is not None and not isinstance(warm, OCPSolution):
        raise TypeError(f"warm must be an OCPSolution or None, got {type(warm).__name__}")
    order = task.order if order is None else check_order(order)
    w = _as_weights(task.ocp_defaults.get("weights") if weights is None else weights)
    u_max, v_max = _as_bounds(bounds, task)
    if w.spread > 0 and order < 2:
        raise ValueError("weights.spread needs order >= 2 (it acts on the second central moments)")
    if w.separation > 0:
        raise ValueError(
            "weights.separation applies to ensemble='samples' only (virtual quadrature robots do not collide)"
        )
    states0, beta, wts = (np.asarray(a, float) for a in (ensemble.states0, ensemble.beta, ensemble.weights))
    opts = dict(solver_options or {})
    tb = time.perf_counter()
    prob = _problem(task, order, beta.size, ensemble.initial, w, False)
    prev = warm._warm if warm is not None else {}
    use_mult = bool(prev) and np.size(prev.get("x", ())) == prob.n_var and np.size(prev.get("lam_g", ())) == prob.n_con
    if use_mult:
        opts = {**WARM_START_OPTIONS, **opts}
    solver = prob.solver(opts)
    build_time = time.perf_counter() - tb
    par = prob.params(states0, beta, wts, k)
    lbx, ubx = prob.bounds(u_max, v_max, k)
    rest = guess.resample(task.times[k:] - task.times[k]).clipped(u_max, v_max)
    full = ControlSignal(task.times, np.r_[np.zeros(k), rest.u], np.r_[np.zeros(k), rest.v])
    args = {"x0": _z_from_controls(states0, beta, full), "p": par, "lbx": lbx, "ubx": ubx, "lbg": 0.0, "ubg": 0.0}
    if use_mult:
        args["lam_x0"], args["lam_g0"] = prev["lam_x"], prev["lam_g"]
    t0, c0 = time.perf_counter(), time.process_time()
    res = solver(**args)
    dt = time.perf_counter() - t0
    cpu = time.process_time() - c0
    st = solver.stats()
    info = StartInfo(
        float(res["f"]),
        str(st["return_status"]),
        bool(st["success"]),
        int(st["iter_count"]),
        dt,
        "warm" if use_mult else "guess",
    )
    sig = _signature(N, task.tau, order, states0, beta)
    sol = _solution(
        task,
        prob,
        res,
        info,
        w,
        (info,),
        dt,
        "quadrature",
        order,
        None,
        ensemble,
        0,
        (u_max, v_max),
        states0,
        beta,
        par,
        build_time,
        sig,
        elapsed=k,
    )
    sol = replace(sol, solve_cpu_time=cpu, check_error=_check_error(task, sol, order, None, ensemble))
    if not info.success and not allow_unconverged:
        raise OCPSolveError(
            f"IPOPT did not converge on the remaining {N - k} steps of task {task.name!r}: status {info.status!r} "
            f"after {info.iterations} iterations",
            info.status,
            sol,
        )
    return sol


def _solution(
    task,
    prob: _Problem,
    res,
    info: StartInfo,
    w: OCPWeights,
    starts,
    solve_time,
    ensemble,
    order,
    robots,
    quad,
    seed,
    bounds,
    states0,
    beta,
    par,
    build_time,
    signature,
    elapsed: int = 0,
) -> OCPSolution:
    """The OCPSolution of an IPOPT result on ``task``'s grid, restricted to the remaining horizon
    (grid points ``elapsed .. N``, times shifted to start at 0)."""
    z = np.asarray(res["x"]).ravel()
    N, q, k = prob.N, prob.q, int(elapsed)
    M, node_terms, effort = (np.asarray(a) for a in prob.outputs(z, par))
    u, v = z[k:N].copy(), z[N + k : 2 * N].copy()
    # IPOPT may step a hair outside the bounds (bound_relax_factor); the returned signal obeys them.
    u = np.clip(u, -bounds[0], bounds[0])
    v = np.clip(v, -bounds[1], bounds[1])
    states = np.concatenate(
        [
            np.asarray(states0, float)[None],
            _unpack(
                z[2 * N :].reshape(1 + 2 * q, N, order="F"),
                q,
                np.asarray(states0, float)[:, 2],
                np.asarray(beta, float),
            ),
        ]
    )[k:]
    live = np.r_[0, np.arange(k + 1, N + 1)]  # the remaining horizon's grid points (its start first)
    terms = np.array(
        [
            node_terms[0, N],
            node_terms[0, live].mean(),
            float(effort.ravel()[0]),
            node_terms[1, live].mean(),
            node_terms[2, live].mean(),
        ]
    )
    if ensemble == "samples" and w.separation == 0:
        # Not in the graph (it would cost build time); reported from the predicted states.
        terms[4] = _soft_overlap(states[..., :2], w.d_min)
    J = w.final * terms[0] + w.running * terms[1] + w.effort * terms[2] - w.spread * terms[3] + w.separation * terms[4]
    times = task.times[k:] - task.times[k]
    meta = {
        "controller": "ocp-ipopt-hermite-simpson",
        "task": task.name,
        "ensemble": ensemble,
        "order": order,
        "n_ensemble": q,
        "seed": int(seed),
        "weights": asdict(w),
        "status": info.status,
        "success": info.success,
        "objective": info.objective,
    }
    return OCPSolution(
        controls=ControlSignal(times, u, v, meta),
        moments=M[:, k:].T.copy(),
        states=states,
        times=times,
        objective=float(J),
        terms=dict(zip(("final_error", "running_error", "effort", "spread", "separation"), map(float, terms))),
        weights=w,
        status=info.status,
        success=info.success,
        iterations=info.iterations,
        n_variables=prob.n_var,
        n_constraints=prob.n_con,
        jac_nnz=prob.jac_nnz,
        build_time=build_time,
        solve_time=solve_time,
        starts=starts,
        task_name=task.name,
        ensemble=ensemble,
        order=order,
        robots=robots,
        quadrature=quad,
        _warm={
            "x": z,
            "lam_x": np.asarray(res["lam_x"]).ravel(),
            "lam_g": np.asarray(res["lam_g"]).ravel(),
            "signature": signature,
            "elapsed": k,
        },
    )


def _check_error(task: Task, sol: OCPSolution, order: int, nodes, given: QuadratureEnsemble | None = None) -> float:
    from .moments import sample_moments
    from .simulate import ensemble_moments, simulate_robots

    if given is not None:
        m = given.moments(simulate(given.states0, given.beta, sol.controls)[-1, :, :2], order)
    elif sol.robots is not None:
        m = sample_moments(simulate_robots(sol.robots, sol.controls)[-1, :, :2], order)
    else:
        nb, nh = _as_nodes(nodes, task)
        m = ensemble_moments(task.swarm, sol.controls, order, n_nodes=2 * nb, n_heading_nodes=2 * nh)[-1]
    e = m - task.target_moments(order)
    return float(np.sum(rkhs_weights(order) * e * e))


def _soft_overlap(pos: np.ndarray, d_min: float) -> float:
    """The separation penalty, in numpy: mean over grid times and pairs of max(0, 1 - d^2/d_min^2)^2."""
    q = pos.shape[1]
    if q < 2:
        return 0.0
    I, J = np.triu_indices(q, 1)
    d2 = np.sum((pos[:, I] - pos[:, J]) ** 2, axis=-1)
    return float(np.mean(np.maximum(0.0, 1.0 - d2 / d_min**2) ** 2))


def solve_ocp_continuation(
    task: Task | str,
    stages: Sequence[Mapping[str, Any]],
    *,
    initial_guess: OCPSolution | ControlSignal | None = None,
    **common: Any,
) -> OCPSolution:
    """Solve a sequence of OCPs, each warm-started from the previous one.

    Typical continuations: over the moment order (``[{"order": 2}, {"order": 4}]``), over the
    weights (a running term first, then final-time only) or over the node count. The last
    stage is the problem asked for; its solution is returned, with every stage's run in
    ``starts`` (labels ``stage-i``) and the total solve and build times.

    Parameters
    ----------
    task : Task or str
    stages : sequence of dict
        Keyword arguments of :func:`solve_ocp` per stage, on top of ``common``.
    initial_guess : OCPSolution or ControlSignal, optional
        Guess for the first stage.
    **common
        Keyword arguments of :func:`solve_ocp` shared by all stages.

    Returns
    -------
    OCPSolution
    """
    if not isinstance(stages, Sequence) or not stages or not all(isinstance(s, Mapping) for s in stages):
        raise TypeError("stages must be a non-empty sequence of dicts of solve_ocp keyword arguments")
    if "initial_guess" in common:
        raise TypeError("pass initial_guess as its own keyword")
    guess = initial_guess
    runs: list[StartInfo] = []
    build = solve = cpu = 0.0
    sol = None
    for i, stage in enumerate(stages):
        kwargs = {**common, **stage}
        # Intermediate stages may stop unconverged; only the last one must converge.
        last = i == len(stages) - 1
        if last:
            kwargs["allow_unconverged"] = {**common, **stage}.get("allow_unconverged", False)
        else:
            kwargs["allow_unconverged"] = stage.get("allow_unconverged", True)
        sol = solve_ocp(task, initial_guess=guess, **kwargs)
        runs.extend(replace(s, label=f"stage-{i}:{s.label}") for s in sol.starts)
        build += sol.build_time
        solve += sol.solve_time
        cpu += sol.solve_cpu_time
        guess = sol
    return replace(sol, starts=tuple(runs), build_time=build, solve_time=solve, solve_cpu_time=cpu)
