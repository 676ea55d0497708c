"""Controller comparison: one protocol, one evaluation loop, one table.

A controller in a comparison is anything :func:`as_controller` accepts:

* a :class:`Controller` (subclass it, set ``name`` and implement ``prepare(task, seed)``,
  which returns an open-loop :class:`~momentctl.controls.ControlSignal` or a closed-loop
  :class:`~momentctl.controllers.Policy`, or a :class:`Prepared` that also reports its own
  compute time);
* a bare ``ControlSignal`` or ``Policy`` (used as is for every seed; compute time 0);
* a plain function ``f(task, seed) -> ControlSignal | Policy`` (via :class:`FunctionController`).

:func:`compare` prepares each controller once per seed (the scenario never changes a design)
and rolls every prepared controller out with :func:`momentctl.controllers.run_closed_loop`
on the SAME evaluation swarm: for seed ``s`` the ``n_eval`` robots are drawn from the
(scenario's) swarm with ``default_rng([s, 0])``, the tracked set and all noise with
``default_rng([s, 1])`` and the W2 subsamples with ``default_rng([s, 2])``, identically for
every controller and every scenario (common random numbers: a scenario that only changes the
beta law reuses the same uniform draws, so its rows differ from the nominal ones by the law
alone, and two runs with the same final pattern get the same W2). Same seeds, same table.
"""

from __future__ import annotations

import numbers
import os
import time
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._validation import check_order, check_positive, check_positive_int
from ..controllers import Policy, run_closed_loop
from ..controls import ControlSignal, check_grid
from ..metrics import count_collisions, rkhs_error_ratio, wasserstein2
from ..moments import rkhs_sq_error, sample_moments
from ..tasks import Task
from .executors import Executor
from .scenarios import as_scenarios
from .storage import JobCache, Rollout

__all__ = [
    "Controller",
    "Prepared",
    "FunctionController",
    "as_controller",
    "Rollout",
    "ComparisonResult",
    "compare",
    "COLUMNS",
    "METRIC_COLUMNS",
]

#: Columns of :attr:`ComparisonResult.table`, in order, with their meaning.
COLUMNS: dict[str, str] = {
    "controller": "controller name",
    "scenario": "scenario name (momentctl.compare.scenarios)",
    "seed": "evaluation seed (also passed to the controller's prepare)",
    "kind": "'open-loop' (ControlSignal) or 'closed-loop' (Policy)",
    "n_eval": "robots in the evaluation swarm",
    "n_tracked": "robots the controller observed",
    "rkhs_initial": "||m_hat(0) - m_F||_H^2 at the task's order, over all n_eval robots",
    "rkhs_final": "||m_hat(T) - m_F||_H^2 at the task's order",
    "rkhs_ratio": "rkhs_final / rkhs_initial (1: no progress, 0: perfect)",
    "rkhs_initial_hi": "the same at high_order (exposes matching the controlled moments but not the pattern)",
    "rkhs_final_hi": "final RKHS error at high_order",
    "rkhs_ratio_hi": "rkhs_final_hi / rkhs_initial_hi",
    "w2": "exact W2 between w2_n final robots and w2_n target samples (length units)",
    "w2_floor": "W2 between two independent w2_n target samples: below it a controller is indistinguishable from perfect",
    "w2_n": "subsample size of w2 and w2_floor",
    "w2_bound": "certified lower bound on the W2 ANY broadcast controller can reach (momentctl.compare.bound; NaN if not applicable)",
    "effort": "int (u^2 + v^2) dt of the inputs actually commanded (after saturation)",
    "collisions": "contact onsets (centre distance < d_min) among the first collision_robots robots of the evaluation swarm",
    "collision_robots": "robots the collision count was made on (the count grows like its square)",
    "compute_time": "seconds the controller needed to be prepared (solve / training time; wall clock, shared machine), plus what a policy spent computing during this episode (MPC re-plans)",
}
METRIC_COLUMNS = [
    "rkhs_initial",
    "rkhs_final",
    "rkhs_ratio",
    "rkhs_initial_hi",
    "rkhs_final_hi",
    "rkhs_ratio_hi",
    "w2",
    "w2_floor",
    "w2_bound",
    "effort",
    "collisions",
    "compute_time",
]


@dataclass(frozen=True)
class Prepared:
    """What a controller's ``prepare`` may return to report its own cost.

    Attributes
    ----------
    control : ControlSignal or Policy
    compute_time : float or None
        Seconds of solving / training; None lets :func:`compare` use the wall time of ``prepare``.
    info : dict
        Anything worth keeping (solver status, build time, ...); kept in :class:`Rollout`.
    """

    control: Any
    compute_time: float | None = None
    info: dict = field(default_factory=dict)


class Controller:
    """Base class of a controller taking part in a comparison.

    Subclass it, give it a ``name`` and implement :meth:`prepare`::

        class Spin(Controller):
            name = "spin"
            def prepare(self, task, seed):
                return ControlSignal.constant(1.0, 0.5, task.T, task.tau)

    ``prepare`` is called once per (task, seed); what it returns is evaluated under every
    scenario. Its wall time is recorded as the compute time unless it returns a
    :class:`Prepared` with its own figure.
    """

    name: str = "controller"
    #: True only for a reference that is TOLD the evaluation swarm's beta law (``ocp-oracle``):
    #: :func:`compare` then prepares it once per scenario with that scenario's law in the task.
    #: Every other controller is prepared, once per seed, with the task's design law only.
    knows_true_law: bool = False

    def prepare(self, task: Task, seed: int) -> ControlSignal | Policy | Prepared:
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


class FunctionController(Controller):
    """A controller from a function ``fn(task, seed) -> ControlSignal | Policy | Prepared``."""

    def __init__(self, name: str, fn: Callable[[Task, int], Any]):
        if not callable(fn):
            raise TypeError(f"fn must be callable, got {type(fn).__name__}")
        self.name = str(name)
        self.fn = fn

    def prepare(self, task, seed):
        return self.fn(task, seed)


class _Fixed(Controller):
    """A bare ControlSignal or Policy: the same for every seed, free of compute cost."""

    def __init__(self, name: str, control):
        self.name = name
        self.control = control

    def prepare(self, task, seed):
        return Prepared(self.control, 0.0)


def as_controller(obj, name: str | None = None) -> Controller:
    """Wrap anything the comparison accepts into a :class:`Controller`.

    Parameters
    ----------
    obj : Controller, ControlSignal, Policy or callable ``(task, seed) -> ...``
    name : str, optional
        Overrides the name (default: ``obj.name``, a signal's ``metadata["name"]`` or the class name).
    """
    if isinstance(obj, Controller):
        if name is not None and name != obj.name:
            obj = FunctionController(name, obj.prepare)
        return obj
    if isinstance(obj, ControlSignal):
        return _Fixed(name or str(obj.metadata.get("name", "signal")), obj)
    if isinstance(obj, Policy):
        return _Fixed(name or str(getattr(obj, "name", type(obj).__name__)), obj)
    if callable(obj):
        return FunctionController(name or getattr(obj, "__name__", "function"), obj)
    raise TypeError(
        f"controllers must be Controller instances, ControlSignals, Policies (reset/act) or functions (task, seed) -> "
        f"ControlSignal | Policy; got {type(obj).__name__}"
    )


def _as_controllers(controllers) -> list[Controller]:
    if isinstance(controllers, Mapping):
        out = [as_controller(c, str(k)) for k, c in controllers.items()]
    elif isinstance(controllers, (Controller, ControlSignal)) or (
        isinstance(controllers, Policy) and not isinstance(controllers, (list, tuple))
    ):
        out = [as_controller(controllers)]
    else:
        out = [as_controller(c) for c in controllers]
    if not out:
        raise ValueError("controllers must hold at least one controller")
    names = [c.name for c in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"controller names must be unique; repeated: {dup} (pass a dict name -> controller to rename)")
    return out


def _prepare(ctrl: Controller, task: Task, seed: int) -> Prepared:
    t0 = time.perf_counter()
    out = ctrl.prepare(task, seed)
    wall = time.perf_counter() - t0
    if not isinstance(out, Prepared):
        out = Prepared(out, None)
    if not isinstance(out.control, (ControlSignal, Policy)):
        raise TypeError(
            f"controller {ctrl.name!r}: prepare must return a ControlSignal or a Policy (reset/act), got {type(out.control).__name__}"
        )
    if isinstance(out.control, ControlSignal):
        check_grid(out.control, task, f"controller {ctrl.name!r}")
    ct = wall if out.compute_time is None else float(out.compute_time)
    return Prepared(out.control, ct, dict(out.info))


@dataclass
class ComparisonResult:
    """Outcome of :func:`compare`.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per controller x scenario x seed, columns :data:`COLUMNS`.
    bound : BoundResult or None
        The reachability bound (None when not applicable; see ``notes``).
    rollouts : dict
        ``(controller, scenario, seed) -> Rollout``.
    task : Task
    config : dict
        The arguments of the call.
    notes : list of str
        Warnings raised on the way (unreachable target, bound not applicable, ...).
    """

    table: Any
    bound: Any
    rollouts: dict
    task: Task
    config: dict
    notes: list

    def aggregate(self, spread: str = "std"):
        """Mean and spread over seeds per (controller, scenario).

        Parameters
        ----------
        spread : {"std", "sem", "minmax"}, default "std"
            ``std``: sample std over seeds (ddof=1; 0 for one seed); ``sem``: std / sqrt(seeds);
            ``minmax``: half the range.

        Returns
        -------
        pandas.DataFrame
            Index (controller, scenario); columns ``<metric>_mean`` and ``<metric>_spread`` for
            every metric in :data:`METRIC_COLUMNS`, plus ``n_seeds``. Row order follows the call.
        """
        if spread not in ("std", "sem", "minmax"):
            raise ValueError(f"spread must be 'std', 'sem' or 'minmax', got {spread!r}")
        import pandas as pd

        df = self.table
        keys = ["controller", "scenario"]
        g = df.groupby(keys, sort=False)[METRIC_COLUMNS]
        mean = g.mean()
        if spread == "minmax":
            sp = (g.max() - g.min()) / 2
        else:
            sp = g.std(ddof=1).fillna(0.0)
            if spread == "sem":
                sp = sp / np.sqrt(g.size().to_numpy())[:, None]
        out = pd.concat([mean.add_suffix("_mean"), sp.add_suffix("_spread")], axis=1)
        cols = [f"{m}_{s}" for m in METRIC_COLUMNS for s in ("mean", "spread")]
        out = out[cols]
        out["n_seeds"] = g.size()
        out.attrs = dict(df.attrs)
        return out

    def summary(
        self,
        metrics: Sequence[str] = (
            "rkhs_ratio",
            "rkhs_ratio_hi",
            "w2",
            "w2_floor",
            "w2_bound",
            "effort",
            "collisions",
            "compute_time",
        ),
        digits: int = 3,
    ):
        """A compact text table ``mean ± spread`` per (controller, scenario) (pandas.DataFrame of str)."""
        agg = self.aggregate()
        import pandas as pd

        out = pd.DataFrame(index=agg.index)
        for m in metrics:
            if m not in METRIC_COLUMNS:
                raise ValueError(f"metrics must be among {METRIC_COLUMNS}, got {m!r}")
            mu, sd = agg[f"{m}_mean"], agg[f"{m}_spread"]
            out[m] = [f"{a:.{digits}g} ± {b:.2g}" for a, b in zip(mu, sd)]
        return out

    def to_markdown(self, **kw) -> str:
        """The :meth:`summary` as a markdown table, with the bound and notes below it."""
        s = self.summary(**kw).reset_index()
        lines = ["| " + " | ".join(s.columns) + " |", "|" + "---|" * len(s.columns)]
        lines += ["| " + " | ".join(str(v) for v in row) + " |" for row in s.itertuples(index=False)]
        if self.bound is not None:
            lines += ["", self.bound.describe()]
        lines += [f"- note: {n}" for n in self.notes]
        return "\n".join(lines) + "\n"

    def to_csv(self, path) -> None:
        """Write :attr:`table` as plain CSV (``pandas.read_csv`` reads it back), atomically.

        Columns: :data:`COLUMNS`; the configuration and format version go to metadata.json
        (:func:`momentctl.workflows.write_comparison`).
        """
        from .._io import atomic_open

        with atomic_open(path, "w") as fh:
            self.table.to_csv(fh, index=False)

    def controls(self, controller: str, scenario: str = "nominal", seed: int | None = None) -> ControlSignal:
        """The realized control signal of one run (default: the first seed)."""
        seed = self.config["seeds"][0] if seed is None else seed
        try:
            return self.rollouts[(controller, scenario, seed)].controls
        except KeyError:
            raise ValueError(
                f"no run ({controller!r}, {scenario!r}, seed {seed}); runs: {sorted(self.rollouts)}"
            ) from None


@dataclass
class _JobContext:
    """What every job of one comparison needs; picklable (sent to worker processes / Ray)."""

    task: Task
    ctrls: list
    scen: list
    n_eval: int
    n_tracked: int
    w2_n: int
    collision_robots: int
    d_min: float
    high_order: int
    keep_robots: int
    w2_bound: float
    on_error: str


@dataclass
class _JobResult:
    """One (controller, seed) job: a row and a Rollout per scenario (in scenario order), or a failure note."""

    controller: str
    seed: int
    rows: list  # per scenario; None where its rollout failed (on_error="skip")
    rollouts: list
    note: str | None
    scenario_notes: list | None = None  # per scenario: why its row is missing, else None


def _run_job(ctx: _JobContext, job: tuple[int, int]) -> _JobResult:
    """Prepare controller ``ctrls[ci]`` for ``seed`` and evaluate it under every scenario.

    Runs in whichever process the executor chose; returns only plain data (rows, Rollouts of
    ControlSignals and arrays), never the solver or the policy.
    """
    ci, seed = job
    c, task, order = ctx.ctrls[ci], ctx.task, ctx.task.order
    oracle = bool(getattr(c, "knows_true_law", False))
    try:
        p = _prepare(c, task, seed)
    except Exception as exc:
        if ctx.on_error == "raise":
            raise
        status = getattr(exc, "status", None)
        msg = (
            f"controller {c.name!r} failed to prepare for seed {seed} ({type(exc).__name__}: {exc}"
            + (f"; solver status {status!r})" if status is not None else ")")
            + "; its rows are left out"
        )
        return _JobResult(c.name, seed, [], [], msg)
    mF, mF_hi = task.target_moments(), task.target_moments(ctx.high_order)
    rows, rollouts = [], []
    scen_notes: list = [None] * len(ctx.scen)
    floor = None
    for sc in ctx.scen:
        # Common random numbers: every job draws the same robots / noise / subsamples per seed.
        swarm = sc.eval_swarm(task.swarm)
        robots = swarm.sample(ctx.n_eval, np.random.default_rng([seed, 0]))
        kw = sc.loop_kwargs(ctx.n_tracked)
        m0 = sample_moments(robots.positions, order)
        m0_hi = sample_moments(robots.positions, ctx.high_order)
        # Only the first robots' trajectories are kept (figures, collisions); the RKHS curve is
        # accumulated step by step, so memory is O(n_eval) and 10^6 robots fit in about 1 GB.
        curve = np.empty(task.n_steps + 1)

        def _curve(l, states, curve=curve):
            curve[l] = rkhs_sq_error(sample_moments(states[:, :2], order), mF, order)

        p_sc = p
        try:
            if oracle and sc.beta is not None:
                p_sc = _prepare(c, task.with_(swarm=swarm), seed)  # the one controller told the true law
            res = run_closed_loop(
                task,
                robots,
                p_sc.control,
                np.random.default_rng([seed, 1]),
                keep=max(ctx.keep_robots, ctx.collision_robots),
                on_step=_curve,
                **kw,
            )
        except Exception as exc:
            # A policy that raises while acting is a failed controller too.
            if ctx.on_error == "raise":
                raise
            scen_notes[len(rows)] = (
                f"controller {c.name!r} failed in the rollout of scenario {sc.name!r}, seed {seed} "
                f"({type(exc).__name__}: {exc}); its row is left out"
            )
            rows.append(None)
            rollouts.append(None)
            continue
        # A policy that computes during the episode (re-planning MPC) reports that time too.
        episode_ct = float(getattr(p_sc.control, "episode_compute_time", 0.0) or 0.0)
        episode_info = p_sc.control.episode_info() if hasattr(p_sc.control, "episode_info") else {}
        traj = res.trajectory
        fin = res.final[:, :2]
        m1, m1_hi = sample_moments(fin, order), sample_moments(fin, ctx.high_order)
        # The floor depends only on the target, w2_n and this seed's stream, not on the
        # controller or the scenario: solve it once (identical numbers, half the transport cost).
        w2 = wasserstein2(fin, task.target, np.random.default_rng([seed, 2]), n=ctx.w2_n, floor=floor)
        floor = w2.floor
        coll = count_collisions(traj[:, : ctx.collision_robots], ctx.d_min)
        rows.append(
            {
                "controller": c.name,
                "scenario": sc.name,
                "seed": seed,
                "kind": "open-loop" if isinstance(p_sc.control, ControlSignal) else "closed-loop",
                "n_eval": ctx.n_eval,
                "n_tracked": len(res.tracked),
                "rkhs_initial": float(rkhs_sq_error(m0, mF, order)),
                "rkhs_final": float(rkhs_sq_error(m1, mF, order)),
                "rkhs_ratio": rkhs_error_ratio(m1, m0, mF, order),
                "rkhs_initial_hi": float(rkhs_sq_error(m0_hi, mF_hi, ctx.high_order)),
                "rkhs_final_hi": float(rkhs_sq_error(m1_hi, mF_hi, ctx.high_order)),
                "rkhs_ratio_hi": rkhs_error_ratio(m1_hi, m0_hi, mF_hi, ctx.high_order),
                "w2": w2.value,
                "w2_floor": w2.floor,
                "w2_n": w2.n,
                "w2_bound": ctx.w2_bound,
                "effort": res.controls.effort(),
                "collisions": coll.count,
                "collision_robots": coll.n_robots,
                "compute_time": p_sc.compute_time + episode_ct,
            }
        )
        rollouts.append(
            Rollout(
                c.name,
                sc.name,
                seed,
                ControlSignal(
                    res.controls.times,
                    res.controls.u,
                    res.controls.v,
                    {"name": c.name, "task": task.name, "scenario": sc.name, "seed": seed},
                ),
                curve,
                traj[:, : ctx.keep_robots, :2].astype(np.float32),
                {**p_sc.info, **episode_info},
            )
        )
    return _JobResult(c.name, seed, rows, rollouts, None, scen_notes)


def _fingerprint(obj, depth: int = 0):
    """A JSON-able description of a controller / setting, for telling a resumable job's inputs apart."""
    import hashlib

    if depth > 4:
        return type(obj).__qualname__
    if obj is None or isinstance(obj, (str, bool, int, float)):
        return obj
    if isinstance(obj, (np.integer, np.floating)):
        return obj.item()
    if isinstance(obj, (list, tuple)):
        return [_fingerprint(v, depth + 1) for v in obj]
    if isinstance(obj, Mapping):
        return {str(k): _fingerprint(v, depth + 1) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if isinstance(obj, np.ndarray):
        return hashlib.sha256(np.ascontiguousarray(obj).tobytes()).hexdigest()
    if isinstance(obj, ControlSignal):
        return [_fingerprint(obj.times), _fingerprint(obj.u), _fingerprint(obj.v)]
    if callable(obj) and not isinstance(obj, Controller) and hasattr(obj, "__qualname__"):
        return f"{getattr(obj, '__module__', '')}.{obj.__qualname__}"
    state = getattr(obj, "__dict__", None)
    if state is None:
        return repr(obj)
    # Caches (OCPController.solutions) and private state are not inputs.
    return {
        "type": f"{type(obj).__module__}.{type(obj).__qualname__}",
        **{
            k: _fingerprint(v, depth + 1)
            for k, v in sorted(state.items())
            if not k.startswith("_") and k != "solutions"
        },
    }


def _hash(*parts) -> str:
    import hashlib
    import json

    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=repr).encode()).hexdigest()[:16]


def compare(
    task: Task | str,
    controllers,
    *,
    n_eval: int = 10_000,
    seeds: Iterable[int] = (0, 1, 2),
    scenarios=None,
    n_tracked: int = 30,
    w2_n: int = 2000,
    collision_robots: int = 200,
    d_min: float = 0.1,
    high_order: int = 8,
    bound: Any = True,
    bound_kwargs: dict | None = None,
    keep_robots: int = 300,
    on_error: str = "raise",
    progress: bool = True,
    executor: str | Executor | None = None,
    resume: str | os.PathLike | None = None,
) -> ComparisonResult:
    """Evaluate controllers on the same swarms under the same scenarios.

    Parameters
    ----------
    task : Task or str
        The task (or a registered task's name).
    controllers : sequence or mapping
        Anything :func:`as_controller` accepts; a mapping ``name -> controller`` renames.
        Names must be unique.
    n_eval : int, default 10_000
        Robots in each evaluation swarm (drawn afresh per seed, identical across controllers).
    seeds : iterable of int, default (0, 1, 2)
        Evaluation seeds; each is also the seed given to ``prepare``.
    scenarios : None, "all", str, Scenario or sequence, default None
        Robustness scenarios (:mod:`momentctl.compare.scenarios`); None: nominal only.
    n_tracked : int, default 30
        Robots a closed-loop policy observes (a scenario may override it).
    w2_n : int, default 2000
        Subsample size of the exact W2 (cost ~ w2_n^3; 2000 takes about a second).
    collision_robots : int, default 200
        Collisions are counted among the first ``collision_robots`` robots of the evaluation
        swarm (robots are i.i.d., so this is a random subsample, the same for every controller).
    d_min : float, default 0.1
        Contact distance for the collision count (length units).
    high_order : int, default 8
        Order of the second RKHS score.
    bound : bool or BoundResult, default True
        True computes :func:`momentctl.compare.bound.reachability_bound` (once per call);
        False skips it (the ``w2_bound`` column is then NaN); a BoundResult is reused.
    bound_kwargs : dict, optional
        Passed to :func:`~momentctl.compare.bound.reachability_bound`.
    keep_robots : int, default 300
        Robots whose whole trajectory is kept in each :class:`Rollout` (figures).
    on_error : {"raise", "skip"}, default "raise"
        What to do when a controller's ``prepare`` raises (e.g. a solver failure): re-raise, or
        leave that controller's rows for that seed out, with the error (and the solver's
        status, if it carries one) in ``notes`` and a warning. ``"skip"`` also covers a
        policy that raises during a rollout (that row is left out).
    progress : bool, default True
        Show a tqdm progress bar over the finished (controller, seed) jobs.
    executor : {"serial", "processes", "ray"} or Executor, default "serial"
        Where the jobs (prepare one controller for one seed, evaluate it under every scenario)
        run (:mod:`momentctl.compare.executors`); the table is the same for all (except
        ``compute_time``), in the same order. An executor passed in is left open.
    resume : path-like, optional
        Folder where each finished job's rows and rollouts are stored as it finishes; a later
        call with the same folder loads the jobs whose inputs (task, settings, controller
        parameters, seed) are unchanged instead of rerunning them (failed jobs are rerun).

    Returns
    -------
    ComparisonResult
        ``.table`` (pandas.DataFrame, columns :data:`COLUMNS`), ``.aggregate()``, ``.bound``,
        ``.rollouts``. ``table.attrs`` holds the configuration and the bound's summary.
    """
    import pandas as pd
    from tqdm.auto import tqdm

    from .. import tasks as _tasks
    from .bound import BoundNotApplicableError, BoundResult, covariance_check, reachability_bound

    task = _tasks.get(task)
    if not isinstance(task, Task):
        raise TypeError(f"task must be a Task or a registered task name, got {type(task).__name__}")
    ctrls = _as_controllers(controllers)
    scen = as_scenarios(scenarios)
    n_eval = check_positive_int(n_eval, "n_eval", minimum=2)
    seeds = list(seeds)
    for s in seeds:
        # int(0.7) would silently be seed 0.
        if isinstance(s, bool) or not isinstance(s, numbers.Integral) or s < 0:
            raise ValueError(f"seeds must be integers >= 0, got {s!r}")
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds must hold at least one seed")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct, got {seeds}")
    n_tracked = check_positive_int(n_tracked, "n_tracked")
    w2_n = check_positive_int(w2_n, "w2_n", minimum=2)
    collision_robots = min(check_positive_int(collision_robots, "collision_robots", minimum=2), n_eval)
    d_min = check_positive(d_min, "d_min")
    high_order = check_order(high_order, "high_order")
    keep_robots = min(check_positive_int(keep_robots, "keep_robots"), n_eval)
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip', got {on_error!r}")

    notes: list[str] = []
    bres = None
    if isinstance(bound, BoundResult) and task.swarm.coupling != "independent":
        # A bound computed under independence would lie here: never show it (w2_bound NaN).
        msg = (
            f"no reachability bound: the given bound assumes coupling='independent', but task {task.name!r} has "
            f"coupling={task.swarm.coupling!r} (functional reading); w2_bound is NaN"
        )
        notes.append(msg)
        warnings.warn(msg, stacklevel=2)
    elif isinstance(bound, BoundResult):
        bres = bound
    elif bound is True:
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                bres = reachability_bound(task, **(bound_kwargs or {}))
            for w in caught:
                notes.append(str(w.message))
                warnings.warn(w.message, w.category, stacklevel=2)
        except BoundNotApplicableError as exc:
            notes.append(f"no reachability bound: {exc}")
            warnings.warn(f"no reachability bound: {exc}", stacklevel=2)
    elif bound is not False:
        raise TypeError(f"bound must be True, False or a BoundResult, got {type(bound).__name__}")
    if bres is None and task.swarm.coupling == "independent" and bound is False:
        try:
            chk = covariance_check(task)
            if not chk.reachable:
                notes.append(chk.message)
        except BoundNotApplicableError:
            pass
    w2_bound = float(bres.lower) if bres is not None else float("nan")

    order = task.order
    ctx = _JobContext(
        task, ctrls, scen, n_eval, n_tracked, w2_n, collision_robots, d_min, high_order, keep_robots, w2_bound, on_error
    )
    jobs = [(ci, seed) for seed in seeds for ci in range(len(ctrls))]
    labels = [f"(controller {ctrls[ci].name!r}, seed {seed})" for ci, seed in jobs]
    results: dict[int, _JobResult] = {}
    cache = None
    if resume is not None:
        cache = JobCache(resume)
        base = _fingerprint(
            {
                k: getattr(ctx, k)
                for k in (
                    "n_eval",
                    "n_tracked",
                    "w2_n",
                    "collision_robots",
                    "d_min",
                    "high_order",
                    "keep_robots",
                    "w2_bound",
                )
            }
            | {"task": repr(task), "scenarios": [repr(s) for s in scen]}
        )
        keys = [f"{ctrls[ci].name}__seed{seed}" for ci, seed in jobs]
        prints = [_hash(base, _fingerprint(ctrls[ci]), seed) for ci, seed in jobs]
        for i in range(len(jobs)):
            hit = cache.load(keys[i], prints[i])
            if hit is not None:
                results[i] = _JobResult(*hit)
    todo = [i for i in range(len(jobs)) if i not in results]
    from .executors import make_executor

    ex = make_executor(executor)
    bar = tqdm(
        total=len(jobs),
        initial=len(results),
        desc=f"compare {task.name} ({ex.name})",
        disable=not progress,
        leave=False,
    )
    try:
        for k, res_k in ex.run(_run_job, ctx, [jobs[i] for i in todo], [labels[i] for i in todo]):
            i = todo[k]
            results[i] = res_k
            if cache is not None and res_k.note is None and not any(res_k.scenario_notes or ()):
                cache.save(keys[i], prints[i], (res_k.controller, res_k.seed, res_k.rows, res_k.rollouts, None))
            bar.set_postfix_str(f"done {res_k.controller} seed {res_k.seed}", refresh=False)
            bar.update(1)
    finally:
        bar.close()
        if not isinstance(executor, Executor):
            ex.close()  # made here: release its pool (a caller's executor stays open for its next comparison)
    # Deterministic order whatever finished first: seed, then scenario, then controller.
    rows, rollouts = [], {}
    by_job = {jobs[i]: results[i] for i in range(len(jobs))}
    for seed in seeds:
        for ci in range(len(ctrls)):
            note = by_job[(ci, seed)].note
            if note is not None:
                notes.append(note)
                warnings.warn(note, stacklevel=2)
        for si in range(len(scen)):
            for ci in range(len(ctrls)):
                r = by_job[(ci, seed)]
                sn = (r.scenario_notes or [None] * len(scen))[si]
                if sn is not None:
                    notes.append(sn)
                    warnings.warn(sn, stacklevel=2)
                elif r.note is None:
                    rows.append(r.rows[si])
                    ro = r.rollouts[si]
                    rollouts[(ro.controller, ro.scenario, ro.seed)] = ro
    table = pd.DataFrame(rows, columns=list(COLUMNS))
    config = dict(
        task=task.name,
        n_eval=n_eval,
        seeds=seeds,
        scenarios=[s.name for s in scen],
        n_tracked=n_tracked,
        w2_n=w2_n,
        collision_robots=collision_robots,
        d_min=d_min,
        high_order=high_order,
        order=order,
        controllers=[c.name for c in ctrls],
    )
    table.attrs = {"config": config, "bound": bres.to_dict() if bres is not None else None, "notes": list(notes)}
    return ComparisonResult(table, bres, rollouts, task, config, notes)
