"""Adaptive shrinking-horizon MPC: identify beta from the tracked robots, re-plan the infinite-swarm OCP.

The open-loop OCP (:func:`momentctl.ocp.solve_ocp`) is designed for the task's beta law; a
batch of robots with another law ends far from the target. Under broadcast inputs that are
known, each tracked robot's beta is identifiable from its own motion
(:func:`momentctl.identification.identify_beta`), the tracked robots together estimate the
swarm's law (:func:`momentctl.identification.estimate_beta_law`), and the state of the whole
(infinite) swarm at time ``t_k`` is then predictable from the inputs applied so far: the
quadrature nodes of the estimated law, simulated exactly under those inputs. Every
``replan_every`` steps :class:`AdaptiveMPCPolicy`

1. identifies the tracked robots' beta from all positions seen so far,
2. estimates the swarm's beta law (design law kept unless the data reject it),
3. re-solves the OCP over the remaining horizon ``T - t_k`` from the reached ensemble state
   (:func:`replan`) on the NLP of the first plan, cached in the process
   (:func:`momentctl.ocp.solve_remaining`), warm-started from the current plan's primal-dual point,

and applies the current plan between re-plans. A re-plan that fails (IPOPT not converged, out of
its CPU budget, any exception) is logged and the current plan is kept: the swarm never stops
because of the solver, and a solver failure is never applied.
When the estimated law is (within ``law_tol``) the one the current plan was made for, the
re-plan is skipped: by the principle of optimality it would return the remaining part of the
same plan (tested).

Both couplings work through :meth:`momentctl.swarm.Swarm.quadrature` of the swarm with the
estimated law: under independent coupling the nodes carry displacements convolved with the
initial pattern, otherwise (monotone / functional) real positions.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from ._validation import check_positive_int
from .controls import ControlSignal
from .distributions import Fixed, ScalarLaw
from .identification import BetaEstimate, EstimatedBetaLaw, estimate_beta_law, identify_beta
from .ocp import OCPSolution, prepare_remaining, quadrature_nodes, solve_ocp, solve_remaining
from .simulate import simulate
from .swarm import QuadratureEnsemble

__all__ = [
    "AdaptiveMPCPolicy",
    "ReplanRecord",
    "replan",
    "plan_for_law",
    "clear_plan_cache",
    "reached_ensemble",
    "DEFAULT_REPLAN_OPTIONS",
    "WARM_REPLAN_OPTIONS",
]

log = logging.getLogger(__name__)

#: IPOPT options of a re-plan (the first plan uses solve_ocp's defaults). A warm-started re-plan
#: starts near the optimum, so a smaller initial barrier parameter saves iterations; the
#: iteration cap bounds the time of a bad re-plan (it then fails and the plan is kept).
DEFAULT_REPLAN_OPTIONS: dict = {"max_iter": 150, "mu_init": 1e-3}

#: IPOPT options of :class:`AdaptiveMPCPolicy`'s re-plans, which start from the current plan's
#: primal-dual point (:data:`momentctl.ocp.WARM_START_OPTIONS` on top; the budget adds ``max_cpu_time``).
WARM_REPLAN_OPTIONS: dict = {"max_iter": 150}

#: Keyword arguments of :func:`momentctl.ocp.solve_remaining` that a re-plan passes on.
_REMAINING_KWARGS = {"weights", "bounds", "order", "allow_unconverged"}

#: IPOPT statuses of a re-plan stopped by its budget.
_OVERRUN_STATUSES = ("Maximum_CpuTime_Exceeded", "Maximum_WallTime_Exceeded")


@dataclass(frozen=True)
class ReplanRecord:
    """One re-planning event of an episode.

    Attributes
    ----------
    step : int
        Control step at which it happened (the new plan applies from this step on).
    compute_time : float
        Wall seconds: identification, law estimate, reached state and IPOPT.
    action : str
        ``"replanned"``, ``"skipped"`` (law unchanged), ``"overrun"`` (IPOPT ran out of the budget:
        plan kept) or ``"failed"`` (plan kept).
    status : str
        IPOPT's status, or the reason for a skip / failure.
    iterations : int
    design_weight : float
        Weight of the design law in the estimated law.
    beta_mean : float
        Mean of the estimated law.
    cpu_time : float
        CPU seconds of the same work (the steadier number on a shared machine).
    build_time : float
        Seconds spent building the NLP (0 once the layout's NLP is cached in the process).
    """

    step: int
    compute_time: float
    action: str
    status: str
    iterations: int = 0
    design_weight: float = float("nan")
    beta_mean: float = float("nan")
    cpu_time: float = float("nan")
    build_time: float = 0.0


def reached_ensemble(
    swarm, law: ScalarLaw, past: ControlSignal, nodes: int = 16, heading_nodes: int = 16, cross_nodes: int = 4
) -> QuadratureEnsemble:
    """The infinite swarm under beta law ``law``, at the end of the inputs ``past``.

    Parameters
    ----------
    swarm : Swarm
        The task's swarm (initial pattern, heading law, coupling); its beta law is replaced.
    law : ScalarLaw
    past : ControlSignal
        The inputs applied so far (any number of steps, possibly 0 intervals is not allowed:
        pass at least one).
    nodes, heading_nodes, cross_nodes : int
        Quadrature sizes (:meth:`momentctl.swarm.Swarm.quadrature`; ``cross_nodes`` only for a
        functional area layout).

    Returns
    -------
    QuadratureEnsemble
        ``states0`` are the nodes' states at ``past``'s end.
    """
    ens = replace(swarm, beta=law).quadrature(nodes, heading_nodes, cross_nodes)
    states = simulate(ens.states0, ens.beta, past)[-1]
    return QuadratureEnsemble(states, ens.beta, ens.weights, ens.initial)


def replan(
    task,
    law: ScalarLaw,
    past: ControlSignal,
    guess: ControlSignal,
    *,
    nodes: int | None = None,
    heading_nodes: int | None = None,
    solver_options: Mapping[str, Any] | None = None,
    warm: OCPSolution | None = None,
    **solve_kwargs,
):
    """Solve the OCP over the remaining horizon from the state reached under ``past``.

    The NLP is the one of the task's full grid, built once per process and layout and reused
    (:func:`momentctl.ocp.solve_remaining`: the past steps are dead intervals, the robots are
    parameters); ``warm`` starts IPOPT from a previous solution's primal-dual point.

    Parameters
    ----------
    task : Task
        The full task; the remaining horizon is ``task.T - past.times[-1]``.
    law : ScalarLaw
        Beta law to plan for.
    past : ControlSignal
        Inputs applied over steps ``0 .. k-1`` (on ``task.times[:k + 1]``).
    guess : ControlSignal
        Warm start on the remaining grid (``k`` shifted to 0).
    nodes, heading_nodes : int, optional
        Quadrature sizes; default (None) the full solve's for this task
        (:func:`momentctl.ocp.quadrature_nodes`: 8 nodes over the layout coordinate of a functional
        area layout, 16 otherwise). A fixed 16 would mean 64 virtual robots instead of 24 on
        functional cluster-to-two-clusters: 2.5x the variables and ~4x the build + solve time of the full
        solve (benchmarks/results/rl.md, re-plan quadrature).
    solver_options : dict, optional
        IPOPT options (default :data:`DEFAULT_REPLAN_OPTIONS`; with ``warm``, on top of
        :data:`momentctl.ocp.WARM_START_OPTIONS`).
    warm : OCPSolution, optional
        The previous plan's solution (the first plan's or the last re-plan's).
    **solve_kwargs
        Passed to :func:`momentctl.ocp.solve_remaining` (weights, bounds, order); with
        ``n_starts > 1`` (or another :func:`momentctl.ocp.solve_ocp` option) the re-plan is a
        multi-start :func:`~momentctl.ocp.solve_ocp` on a fresh NLP of the remaining horizon.

    Returns
    -------
    OCPSolution
        On the remaining grid (``task.n_steps - k`` intervals starting at 0).

    Raises
    ------
    OCPSolveError
        If IPOPT does not converge.
    """
    k = past.n_steps
    rest = task.n_steps - k
    if rest < 1:
        raise ValueError(f"nothing left to plan: past has {k} steps of the task's {task.n_steps}")
    nb, nh, nc = quadrature_nodes(task, order=solve_kwargs.get("order"))
    nb = nb if nodes is None else check_positive_int(nodes, "nodes")
    nh = nh if heading_nodes is None else check_positive_int(heading_nodes, "heading_nodes")
    ens = reached_ensemble(task.swarm, law, past, nb, nh, nc)
    opts = dict(DEFAULT_REPLAN_OPTIONS if solver_options is None else solver_options)
    kw = dict(solve_kwargs)
    # A single start (the guess) is what the cached NLP solves; the seed and retry count only act on
    # perturbed starts, which a re-plan without a failure never runs.
    if kw.get("n_starts") in (None, 1):
        kw.pop("n_starts", None)
        kw.pop("seed", None)
        kw.pop("retries", None)
        kw.pop("perturbation", None)
    if set(kw) <= _REMAINING_KWARGS:
        return solve_remaining(task, ens, k, guess, warm=warm, solver_options=opts, **kw)
    # Multi-start re-plans (n_starts > 1) and other solve_ocp options: a fresh NLP of the remaining horizon.
    return solve_ocp(
        task.with_(T=rest * task.tau), ensemble=ens, initial_guess=guess, solver_options=opts, **{"retries": 0, **kw}
    )


#: In-memory cache of :func:`plan_for_law` (see :func:`clear_plan_cache`): key -> ControlSignal (a private copy).
_PLAN_CACHE: dict[tuple, ControlSignal] = {}
#: Plans kept (least recently used dropped first); a plan is two arrays of ``task.n_steps`` floats.
PLAN_CACHE_SIZE = 64


def _copy_signal(c: ControlSignal) -> ControlSignal:
    import copy

    return replace(c, times=np.array(c.times), u=np.array(c.u), v=np.array(c.v), metadata=copy.deepcopy(c.metadata))


def clear_plan_cache() -> None:
    """Forget the plans :func:`plan_for_law` has cached in this process."""
    _PLAN_CACHE.clear()


def _plan_key(task, law, base: ControlSignal, prefix: int, initial_guess, solve_kwargs) -> tuple | None:
    """Cache key of a :func:`plan_for_law` call without its seed: a digest of everything else its result
    depends on (None when something cannot be serialized, e.g. a user's layout function: not cached).

    The seed is appended by the caller, or None: the quadrature ensemble does not depend on it, the
    re-plan does not use it (seed 0), and the full-horizon solve uses it only for perturbed starts,
    so a plan whose full solve ran the guess alone (one start, converged) is the same for every seed.
    """
    import hashlib
    import pickle

    def sig(c):
        return (
            None
            if c is None
            else (
                np.asarray(c.times, float).tobytes(),
                np.asarray(c.u, float).tobytes(),
                np.asarray(c.v, float).tobytes(),
            )
        )

    try:
        blob = pickle.dumps(
            _canonical((task, law, sig(base), int(prefix), sig(initial_guess), solve_kwargs)), protocol=4
        )
    except Exception:  # noqa: BLE001 -- unpicklable (lambdas, ...): not cached
        return None
    return (hashlib.sha256(blob).hexdigest(),)


def _canonical(obj):
    """A picklable value that determines ``obj``: dataclasses by their type and PUBLIC fields (a task's private
    ``_cache`` of target moments fills up as it is used and must not change the key), arrays by dtype, shape and
    bytes, containers elementwise; anything else as itself (pickled by the caller)."""
    from dataclasses import fields, is_dataclass

    if is_dataclass(obj) and not isinstance(obj, type):
        return (
            type(obj).__module__,
            type(obj).__qualname__,
            tuple((f.name, _canonical(getattr(obj, f.name))) for f in fields(obj) if not f.name.startswith("_")),
        )
    if isinstance(obj, np.ndarray):
        return ("ndarray", obj.dtype.str, obj.shape, np.ascontiguousarray(obj).tobytes())
    if isinstance(obj, dict):
        return ("dict", tuple(sorted((repr(k), _canonical(v)) for k, v in obj.items())))
    if isinstance(obj, (list, tuple)):
        return (type(obj).__name__, tuple(_canonical(v) for v in obj))
    return obj


def plan_for_law(
    task,
    law: ScalarLaw,
    base: ControlSignal,
    prefix: int,
    *,
    initial_guess: ControlSignal | None = None,
    seed: int = 0,
    cache: bool = True,
    full_solve: bool = True,
    **solve_kwargs,
) -> ControlSignal:
    """The plan for another beta law that shares ``base``'s first ``prefix`` steps (cached in memory).

    ``cache=True`` (default): solved once per process for the same task, law, ``base``, ``prefix``,
    ``initial_guess``, solver options and -- where the full solve ran more than one start --
    ``seed``; later calls return the stored inputs, bit for bit the plan a solve gives (the robust
    PPO start needs the same wide-law plan for every training seed of a task: benchmarks/results/rl.md,
    training speed). ``cache=False`` always solves. See :func:`_plan_for_law` for the plan.
    """
    key = (
        _plan_key(task, law, base, prefix, initial_guess, {**solve_kwargs, "_full_solve": bool(full_solve)})
        if cache
        else None
    )
    if key is not None:
        for k in (key + (None,), key + (int(seed),)):
            hit = _PLAN_CACHE.pop(k, None)
            if hit is not None:
                _PLAN_CACHE[k] = hit  # most recently used last
                return _copy_signal(hit)
    out, seed_free = _plan_for_law(
        task, law, base, prefix, initial_guess=initial_guess, seed=seed, full_solve=full_solve, **solve_kwargs
    )
    if key is not None:
        _PLAN_CACHE[key + (None if seed_free else int(seed),)] = _copy_signal(out)
        while len(_PLAN_CACHE) > PLAN_CACHE_SIZE:
            _PLAN_CACHE.pop(next(iter(_PLAN_CACHE)))
    return out


def _plan_for_law(
    task,
    law: ScalarLaw,
    base: ControlSignal,
    prefix: int,
    *,
    initial_guess: ControlSignal | None = None,
    seed: int = 0,
    full_solve: bool = True,
    **solve_kwargs,
) -> tuple[ControlSignal, bool]:
    """The plan for another beta law that shares ``base``'s first ``prefix`` steps.

    The infinite-swarm OCP of ``law`` over the whole horizon (from ``initial_guess``, default
    :func:`momentctl.ocp.default_initial_guess`), then -- with ``prefix > 0`` -- ``base`` for the
    first ``prefix`` steps and the OCP of ``law`` re-planned from the state they reach
    (:func:`replan`, warm-started from the full plan's tail). Why the shared prefix: a policy that
    identifies the law online has followed ``base`` until it knows the law, and a plan from scratch
    would assume other first steps than the ones the robots took. Used for the law-scheduled plans
    of the robust PPO start (:func:`momentctl.rl.robust.wide_plan`) and the APG anchors.

    Parameters
    ----------
    task : Task
    law : ScalarLaw
        Beta law to plan for.
    base : ControlSignal
        The design plan (on ``task.times``).
    prefix : int
        Steps shared with ``base`` (0: the full-horizon plan of ``law``).
    initial_guess : ControlSignal, optional
    seed : int, default 0
    full_solve : bool, default True
        ``False`` (needs ``prefix > 0`` and ``initial_guess``): skip the full-horizon solve and warm-start
        the re-plan from ``initial_guess``'s tail. Where ``initial_guess`` is ``base`` (the robust PPO
        start's wide-law plan) this gives the same plan, to 4e-9 relative on the eight paper
        task/readings from their seed-0 design plans (from two other design plans of functional
        line-to-cluster another, better one), in about half the time (benchmarks/results/rl.md, re-plan from the design plan).
    **solve_kwargs
        Passed to :func:`momentctl.ocp.solve_ocp` and :func:`replan`.

    Returns
    -------
    (ControlSignal, bool)
        The plan on ``task.times`` (the re-planned part clipped to the task's bounds, the prefix as in
        ``base``), and whether it is the same for every seed (the full solve ran one start).

    Raises
    ------
    RuntimeError
        If the full-horizon OCP does not succeed (an :class:`~momentctl.ocp.OCPSolveError` from either solve).
    """
    k = int(prefix)
    times = task.times
    if not full_solve:
        if k <= 0 or initial_guess is None:
            raise ValueError(
                f"full_solve=False needs prefix > 0 and an initial_guess, got prefix={prefix!r}, "
                f"initial_guess={'None' if initial_guess is None else 'given'}"
            )
        past = ControlSignal(times[: k + 1], base.u[:k], base.v[:k])
        guess = ControlSignal(times[k:] - times[k], initial_guess.u[k:], initial_guess.v[k:])
        rest = replan(task, law, past, guess, **solve_kwargs).controls.clipped(task.u_max, task.v_max)
        return ControlSignal(times, np.r_[base.u[:k], rest.u], np.r_[base.v[:k], rest.v]), True
    sol = solve_ocp(
        task.with_(swarm=replace(task.swarm, beta=law)),
        ensemble="quadrature",
        seed=seed,
        initial_guess=initial_guess,
        **solve_kwargs,
    )
    if not bool(getattr(sol, "success", True)):
        raise RuntimeError(f"OCP for {law} failed: {getattr(sol, 'status', '?')}")
    full = sol.controls.clipped(task.u_max, task.v_max)
    # The seed only seeds perturbed starts: one start (the guess) means any seed gives this plan.
    seed_free = len(getattr(sol, "starts", ())) == 1
    if k <= 0:
        return full, seed_free
    past = ControlSignal(times[: k + 1], base.u[:k], base.v[:k])
    guess = ControlSignal(times[k:] - times[k], full.u[k:], full.v[k:])
    rest = replan(task, law, past, guess, **solve_kwargs).controls.clipped(task.u_max, task.v_max)
    return ControlSignal(times, np.r_[base.u[:k], rest.u], np.r_[base.v[:k], rest.v]), seed_free


@dataclass
class AdaptiveMPCPolicy:
    """Closed-loop policy: beta identification + shrinking-horizon re-planning (see the module docstring).

    Parameters
    ----------
    plan : ControlSignal
        The initial plan on the task grid (the infinite-swarm OCP under the design law).
    replan_every : int, default 10
        Steps between re-plans (at steps ``replan_every, 2 replan_every, ...``): 10 steps are
        half a second of swarm time on the paper grid.
    min_remaining : int, default 10
        No re-plan when fewer steps than this remain.
    nodes, heading_nodes : int, optional
        Quadrature of the re-plans; default the full OCP's for the task (:func:`replan`).
    solver_options : dict, optional
        IPOPT options of the re-plans, on top of :data:`WARM_REPLAN_OPTIONS` (and of
        :data:`momentctl.ocp.WARM_START_OPTIONS` when a previous solution starts IPOPT).
    solve_kwargs : dict
        Further :func:`momentctl.ocp.solve_remaining` arguments of the re-plans (weights, ...).
    law_kwargs : dict
        Arguments of :func:`momentctl.identification.estimate_beta_law`.
    law_tol : float, default 2e-3
        A re-plan is skipped when the estimated law's quantiles (2 % ... 98 %) moved by less
        than this since the current plan was made (by the principle of optimality it would
        return the remaining part of the same plan).
    budget : float or None, default 3.0
        CPU seconds IPOPT may spend on one re-plan (its ``max_cpu_time``): a re-plan that runs
        out keeps the current plan and is logged (action ``"overrun"``), so a slow solve never
        holds up the loop for longer; the next re-plan starts from where it stopped (its inputs
        as the guess, never as the plan). CPU rather than wall time, so that a busy machine does
        not turn re-plans into overruns. Measured (benchmarks/results/mpc_replan.md): the first
        re-plan after the law estimate leaves the design law takes 25-40 IPOPT iterations of
        ~25 ms CPU; functional line-to-cluster, whose full solve needs 5 starts, up to ~70. None:
        no budget (``max_iter`` still bounds it).
    initial_solution : OCPSolution, optional
        The solution behind ``plan``: its primal-dual point starts the first re-plan's IPOPT.
    name : str, default "mpc"

    Attributes
    ----------
    records : list of ReplanRecord
        This episode's re-planning events.
    episode_compute_time : float
        Seconds spent re-planning in this episode, the re-plans' solver setup included (``compare``
        adds it to the compute column).
    setup_time : float
        Of which the setup in :meth:`reset`: the re-plans' NLP and IPOPT instance
        (:func:`momentctl.ocp.prepare_remaining`; nearly 0 once made in this process).
    last_estimate : BetaEstimate or None
    last_law : EstimatedBetaLaw or None
    """

    plan: ControlSignal
    replan_every: int = 10
    min_remaining: int = 10
    nodes: int | None = None
    heading_nodes: int | None = None
    solver_options: Mapping[str, Any] | None = None
    solve_kwargs: dict = field(default_factory=dict)
    law_kwargs: dict = field(default_factory=dict)
    law_tol: float = 2e-3
    budget: float | None = 3.0
    initial_solution: OCPSolution | None = field(default=None, repr=False)
    name: str = "mpc"

    def __post_init__(self):
        if not isinstance(self.plan, ControlSignal):
            raise TypeError(f"plan must be a ControlSignal, got {type(self.plan).__name__}")
        self.replan_every = check_positive_int(self.replan_every, "replan_every")
        self.min_remaining = check_positive_int(self.min_remaining, "min_remaining")
        if self.budget is not None and not (isinstance(self.budget, (int, float)) and 0 < self.budget < float("inf")):
            raise ValueError(f"budget must be a positive number of CPU seconds or None, got {self.budget!r}")
        if self.initial_solution is not None and not isinstance(self.initial_solution, OCPSolution):
            raise TypeError(
                f"initial_solution must be an OCPSolution or None, got {type(self.initial_solution).__name__}"
            )
        self.records: list[ReplanRecord] = []
        self.episode_compute_time = 0.0
        self.setup_time = 0.0
        self.last_estimate: BetaEstimate | None = None
        self.last_law: EstimatedBetaLaw | None = None

    # -- Policy protocol
    def reset(self, task, rng) -> None:
        if self.plan.n_steps != task.n_steps or not np.allclose(self.plan.times, task.times):
            raise ValueError(
                f"plan's grid ({self.plan.n_steps} steps) differs from task {task.name!r}'s ({task.n_steps} steps)"
            )
        self._task = task
        self._u = self.plan.u.copy()
        self._v = self.plan.v.copy()
        self._obs: list[np.ndarray] = []
        self._us: list[float] = []
        self._vs: list[float] = []
        self._plan_law = task.swarm.beta  # the law the current plan was made for
        self._warm = self.initial_solution  # primal-dual point of the current plan
        self._resume = None  # inputs (u, v) of an overrun re-plan's last iterate: the next one starts there
        self.records = []
        self.episode_compute_time = 0.0
        self.last_estimate = None
        self.last_law = None
        h = task.swarm.heading
        self._theta0 = h.value if isinstance(h, Fixed) else None
        x, w = task.swarm.beta.quadrature(64)
        mu = float(np.dot(w, x))
        self._prior = (mu, max(float(np.sqrt(np.dot(w, (x - mu) ** 2))), 1e-3 * mu))
        # The re-plans' NLP and IPOPT instance, made before the first step rather than in the first re-plan.
        nb, nh, nc = quadrature_nodes(task, order=self.solve_kwargs.get("order"))
        ens = task.swarm.quadrature(
            nb if self.nodes is None else self.nodes, nh if self.heading_nodes is None else self.heading_nodes, nc
        )
        kw = {k: self.solve_kwargs[k] for k in ("weights", "order") if k in self.solve_kwargs}
        self.setup_time = prepare_remaining(
            task, ens, warm=self._warm is not None, solver_options=self._options(self._warm is not None), **kw
        )
        if self._warm is not None:  # the resume after an overrun starts without multipliers
            self.setup_time += prepare_remaining(task, ens, warm=False, solver_options=self._options(False), **kw)
        self.episode_compute_time = self.setup_time

    def act(self, step, t, tracked_positions):
        task = self._task
        self._obs.append(np.array(tracked_positions, dtype=float, copy=True))
        if step > 0 and step % self.replan_every == 0 and task.n_steps - step >= self.min_remaining:
            self._replan(step)
        u = float(np.clip(self._u[step], -task.u_max, task.u_max))
        v = float(np.clip(self._v[step], -task.v_max, task.v_max))
        self._us.append(u)
        self._vs.append(v)
        return u, v

    # -- re-planning
    def _same_law(self, law: EstimatedBetaLaw) -> bool:
        """Is ``law`` the one the current plan was made for (so a re-plan would return the same plan)?"""
        old = self._plan_law
        old_design = old is self._task.swarm.beta or (isinstance(old, EstimatedBetaLaw) and old.design_weight >= 1.0)
        if law.design_weight >= 1.0:
            return old_design
        if old_design:
            return False
        q = np.linspace(0.02, 0.98, 25)
        return float(np.max(np.abs(law.ppf(q) - old.ppf(q)))) < self.law_tol

    def _options(self, warm: bool) -> dict:
        opts = dict(WARM_REPLAN_OPTIONS)
        if not warm:
            opts["mu_init"] = DEFAULT_REPLAN_OPTIONS["mu_init"]  # no multipliers to start from
        if self.budget is not None:
            opts["max_cpu_time"] = float(self.budget)
        return {**opts, **(self.solver_options or {})}

    def _replan(self, step: int) -> None:
        task = self._task
        t0, c0 = time.perf_counter(), time.process_time()
        law = None
        try:
            est = identify_beta(
                np.stack(self._obs),
                np.asarray(self._us),
                np.asarray(self._vs),
                task.tau,
                theta0=self._theta0,
                prior=self._prior,
            )
            law = estimate_beta_law(est, task.swarm.beta, **self.law_kwargs)
            self.last_estimate, self.last_law = est, law
            if self._same_law(law):
                self._record(step, t0, c0, "skipped", f"law unchanged ({law.reason})", 0, law)
                return
            past = ControlSignal(task.times[: step + 1], np.asarray(self._us), np.asarray(self._vs))
            rest = task.n_steps - step
            # After an overrun the next re-plan goes on from the inputs where IPOPT stopped (a start,
            # never a plan; primal only: the stopped iterate's multipliers are far from the small
            # barrier parameter of a warm start); else from the current plan and its multipliers.
            (u0, v0), warm = (self._resume, None) if self._resume is not None else ((self._u, self._v), self._warm)
            guess = ControlSignal(task.times[: rest + 1], u0[step:], v0[step:])
            self._resume = None
            sol = replan(
                task,
                law,
                past,
                guess,
                nodes=self.nodes,
                heading_nodes=self.heading_nodes,
                solver_options=self._options(warm is not None),
                warm=warm,
                **self.solve_kwargs,
            )
        except Exception as exc:  # never stop the swarm because of the solver: keep the plan
            status = str(getattr(exc, "status", type(exc).__name__))
            sol_it = getattr(getattr(exc, "solution", None), "iterations", 0)
            action = "overrun" if status in _OVERRUN_STATUSES else "failed"
            it = getattr(exc, "solution", None)
            if action == "overrun" and isinstance(it, OCPSolution):
                k0 = task.n_steps - it.controls.n_steps
                self._resume = (np.r_[self._u[:k0], it.controls.u], np.r_[self._v[:k0], it.controls.v])
            log.warning(
                "mpc re-plan at step %d %s (%s: %s); keeping the current plan",
                step,
                "ran out of its budget" if action == "overrun" else "failed",
                status,
                exc,
            )
            self._record(step, t0, c0, action, status, int(sol_it or 0), law)
            return
        self._u[step:] = sol.controls.u
        self._v[step:] = sol.controls.v
        self._plan_law = law
        self._warm = sol
        self._record(step, t0, c0, "replanned", sol.status, sol.iterations, law, sol.build_time)

    def _record(self, step, t0, c0, action, status, iterations, law, build_time=0.0) -> None:
        dt = time.perf_counter() - t0
        self.episode_compute_time += dt
        self.records.append(
            ReplanRecord(
                step,
                dt,
                action,
                status,
                iterations,
                float(law.design_weight) if law is not None else float("nan"),
                float(law.mean()) if law is not None else float("nan"),
                time.process_time() - c0,
                float(build_time),
            )
        )

    def episode_info(self) -> dict:
        """Summary of this episode's re-plans (kept in a comparison's Rollout.info): every record, their total
        time, and the wall time of the solved re-plans (``replan_time_median`` / ``_p95`` / ``_max``)."""
        times = [r.compute_time for r in self.records]
        solved = np.array([r.compute_time for r in self.records if r.action != "skipped"])
        q = (lambda p: float(np.percentile(solved, p))) if solved.size else (lambda p: float("nan"))
        return {
            "replans": [asdict(r) for r in self.records],
            "replan_setup_time": float(self.setup_time),
            "replan_compute_time": float(sum(times)),
            "replan_time_max": float(max(times)) if times else 0.0,
            "replan_time_median": q(50),
            "replan_time_p95": q(95),
            "n_replanned": sum(r.action == "replanned" for r in self.records),
            "n_skipped": sum(r.action == "skipped" for r in self.records),
            "n_overrun": sum(r.action == "overrun" for r in self.records),
            "n_failed": sum(r.action == "failed" for r in self.records),
        }
