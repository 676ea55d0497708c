"""End-to-end workflows behind the CLI: solve, train, compare and reproduce.

:func:`reproduce` is the main job: for each task it solves the optimal-control baseline on
30 samples and on the infinite swarm, trains PPO cold and warm-started from the OCP, scores
every controller on the same fresh swarms with :func:`momentctl.compare.compare` (with the
reachability bound where it applies), under each reading of the beta/position coupling, and
writes ``<out>/<reading>/<task>/report.md``, ``results.csv`` (plain CSV), ``metadata.json``,
figures and every realized control sequence (``controls.npz``, read with
:func:`momentctl.compare.load_controls`, re-simulable by anyone), and ``<out>/README.md`` with the
readings side by side.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ._io import atomic_open, check_out_dir, run_metadata, staged_run_dir, write_json
from ._validation import check_count, check_memory
from .tasks import Task

__all__ = ["ReproduceConfig", "reproduce", "reproduce_task", "write_comparison", "add_subparsers", "verdict_lines"]


@dataclass(frozen=True)
class ReproduceConfig:
    """Sizes of a reproduction run.

    Parameters
    ----------
    ppo_timesteps : int
        PPO budget per training run (paper: 1000 episodes x 200 steps = 200 000).
    seeds : tuple of int
        Evaluation and training seeds.
    n_eval : int
        Fresh robots in each evaluation swarm.
    w2_n : int
        W2 subsample size.
    scenarios : str or None
        Robustness scenarios for :func:`momentctl.compare.compare` (None: nominal only).
    mpc_replan_every : int
        Steps between the adaptive MPC's re-plans (default 10: half a second of swarm time).
    apg_iterations : int
        Gradient steps of the ``apg`` controller (:class:`momentctl.compare.APG`).
    readings : tuple of {"independent", "functional"}, default both
        Readings of the beta/position coupling to reproduce (:func:`momentctl.tasks.get`);
        each gets its own report folders ``<out>/<reading>/<task>/``.
    """

    ppo_timesteps: int = 200_000
    seeds: tuple[int, ...] = (0, 1, 2)
    n_eval: int = 10_000
    w2_n: int = 2000
    scenarios: str | None = None
    mpc_replan_every: int = 10
    apg_iterations: int = 30
    readings: tuple[str, ...] = ("independent", "functional")

    def __post_init__(self):
        from .tasks import READINGS

        r = tuple(self.readings)
        if not r or any(x not in READINGS for x in r) or len(set(r)) != len(r):
            raise ValueError(f"readings must be distinct values from {READINGS}, got {self.readings!r}")
        object.__setattr__(self, "readings", r)

    @classmethod
    def quick(cls, seed: int = 0) -> ReproduceConfig:
        """Minutes on 2 cores: one seed, 20k PPO steps, 2000 evaluation robots."""
        return cls(ppo_timesteps=20_000, seeds=(seed,), n_eval=2000, w2_n=500, apg_iterations=20)

    @classmethod
    def paper(cls, seed: int = 0) -> ReproduceConfig:
        """Paper scale: 200k PPO steps, three seeds, 10^4 evaluation robots."""
        return cls(seeds=(seed, seed + 1, seed + 2))


def _has_beta_scenario(scenarios) -> bool:
    from .compare.scenarios import as_scenarios

    return any(s.beta is not None for s in as_scenarios(scenarios))


def default_controllers(cfg: ReproduceConfig):
    """The built-in line-up: zero, centroid, OCP on 30 samples, OCP on the infinite swarm, PPO cold, warm and
    robust (domain-randomized warm start), adaptive MPC, ensemble steering, analytic policy gradients; and, when
    the scenarios change the beta law, the reference ``ocp-oracle`` (told the true law,
    :class:`momentctl.compare.OCPOracle`)."""
    from .compare import (
        APG,
        PPO,
        AdaptiveMPC,
        CentroidController,
        EnsembleSteering,
        OCPController,
        OCPOracle,
        ZeroController,
    )

    ocp_inf = OCPController("quadrature")
    oracle = [OCPOracle()] if _has_beta_scenario(cfg.scenarios) else []
    return [
        ZeroController(),
        CentroidController(),
        OCPController("samples", 30),
        ocp_inf,
        PPO(cfg.ppo_timesteps, name="ppo-cold", progress_bar=False),
        PPO(cfg.ppo_timesteps, warm_start=ocp_inf, name="ppo-warm", progress_bar=False),
        PPO(cfg.ppo_timesteps, warm_start=ocp_inf, name="ppo-robust", randomize=True, progress_bar=False),
        AdaptiveMPC(cfg.mpc_replan_every, initial=ocp_inf),
        EnsembleSteering(),
        APG(cfg.apg_iterations, warm_start=ocp_inf, name="apg"),
        *oracle,
    ]


#: Footnote of a report whose table holds the oracle row.
ORACLE_NOTE = (
    "\n`ocp-oracle` is a reference, not a controller: the infinite-swarm OCP solved from t = 0 with the "
    "evaluation swarm's TRUE beta law, which no other row is told (the adaptive `mpc` identifies it from "
    "the tracked robots).\n"
)


def write_comparison(
    res,
    out: Path,
    *,
    title: str,
    seed: int | None = None,
    extra_md: str = "",
    also: dict | None = None,
    sweep: dict | None = None,
    history: list | None = None,
) -> dict[str, Path]:
    """Write a :class:`~momentctl.compare.ComparisonResult`: table, controls, metadata, figures, report.

    Files in ``out``:

    * ``results.csv`` -- plain CSV, one row per controller x scenario x seed, columns
      :data:`momentctl.compare.COLUMNS` (``pandas.read_csv`` reads it as is);
    * ``controls.npz`` -- every realized control signal in one archive
      (:func:`momentctl.compare.load_controls` returns ``{(controller, scenario, seed): ControlSignal}``);
    * ``metadata.json`` -- format versions, the columns' meaning, the configuration, the
      reachability bound, notes, package versions and the command (``momentctl.RunMetadata`` v2;
      ``sweep``: what identifies the run for resuming, see :func:`reproduce_task`; ``row_history``:
      which command wrote which controllers' rows, oldest first -- ``history``, default one entry,
      this command, for every controller in the table; :func:`rerun_controllers` appends to it);
    * ``report.md`` and ``figures/``.

    The files go to a staging folder beside ``out`` that replaces ``out`` as a whole at the end
    (:func:`momentctl._io.staged_run_dir`): ``out`` always holds exactly one run, whose
    ``results.csv``, ``report.md`` and ``metadata.json`` agree, even after a kill. ``also``:
    further ``{file name: object with .save(path)}`` to write into the same run folder.
    Returns the written paths (under ``out``) by role.
    """
    with staged_run_dir(out) as stage:
        paths = _write_comparison(res, stage, title=title, seed=seed, extra_md=extra_md, sweep=sweep, history=history)
        for name, obj in (also or {}).items():
            paths[name] = obj.save(stage / name)
    out = Path(out)
    return {k: out / Path(v).relative_to(stage) for k, v in paths.items()}


def _row_history_entry(controllers, meta: dict | None = None) -> dict:
    """One ``row_history`` record: ``controllers`` (names) written by ``meta``'s command at its time
    (default: this process's command, now)."""
    meta = run_metadata() if meta is None else meta
    return {
        "command": meta.get("command", "?"),
        "time_utc": meta.get("time_utc", "?"),
        "controllers": [str(c) for c in dict.fromkeys(controllers)],
    }


def _write_comparison(
    res,
    out: Path,
    *,
    title: str,
    seed: int | None = None,
    extra_md: str = "",
    sweep: dict | None = None,
    history: list | None = None,
) -> dict[str, Path]:
    from .compare import COLUMNS, figures
    from .compare.storage import FORMAT as CONTROLS_FORMAT
    from .compare.storage import FORMAT_VERSION as CONTROLS_VERSION
    from .compare.storage import save_controls

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    paths["csv"] = out / "results.csv"
    res.to_csv(paths["csv"])
    task = res.task
    paths["controls"] = save_controls(out / "controls.npz", res.rollouts, {"task": task.name})
    fig_paths = figures.save_all(res, out / "figures")
    paths.update({f"fig:{k}": v for k, v in fig_paths.items()})
    lines = [
        f"# {title}",
        "",
        f"Task `{task.name}`: {task.notes}",
        "",
        f"Order {task.order}, T = {task.T}, tau = {task.tau}, |u| <= {task.u_max}, |v| <= {task.v_max}; "
        f"evaluated on {res.config['n_eval']} fresh robots per seed, seeds {list(res.config['seeds'])}; mean ± std over seeds.",
        "",
        *(
            ["**Nothing ran: no controller produced a result** (each one failed; see the notes below).", ""]
            if len(res.table) == 0
            else []
        ),
        res.to_markdown(),
        extra_md,
        "## Figures",
        "",
    ]
    lines += [f"![{k}](figures/{v.name})" for k, v in fig_paths.items()]
    lines += [
        "",
        "Files: `results.csv` (plain CSV, columns: see `momentctl.compare.COLUMNS` and metadata.json), "
        "`controls.npz` (every realized control sequence: `momentctl.compare.load_controls(path)[(controller, scenario, seed)]` "
        "is a ControlSignal; replay with `momentctl.simulate.simulate`), `metadata.json` (configuration, bound, versions).",
    ]
    paths["report"] = out / "report.md"
    with atomic_open(paths["report"], "w") as fh:
        fh.write("\n".join(lines) + "\n")
    config = {
        k: (list(v) if isinstance(v, tuple) else v)
        for k, v in res.config.items()
        if isinstance(v, (int, float, str, tuple, list, type(None)))
    }
    meta = run_metadata(seed)
    if history is None:
        names = list(res.table["controller"]) if len(res.table) else []
        history = [_row_history_entry(names, meta)]
    paths["metadata"] = write_json(
        out / "metadata.json",
        "momentctl.RunMetadata",
        2,
        {
            **meta,
            "row_history": list(history),
            "config": config,
            "files": {
                "results.csv": {"format": "momentctl.ComparisonTable", "format_version": 2, "columns": dict(COLUMNS)},
                "controls.npz": {"format": CONTROLS_FORMAT, "format_version": CONTROLS_VERSION},
            },
            "bound": _json_safe(res.table.attrs.get("bound")),
            "notes": list(res.notes),
            "sweep": sweep,
        },
    )
    return paths


def _mark_run_folder(out: Path) -> None:
    """Mark ``out`` (already checked by check_out_dir) as a run folder before its job files go there,
    so that resuming after a kill may replace it (its finished jobs are all it holds then)."""
    from ._io import RUN_MARKER

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / RUN_MARKER).touch()


def _json_safe(obj):
    """Non-finite floats as None (metadata.json is strict JSON)."""
    import math

    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if hasattr(obj, "item") and callable(obj.item) and getattr(obj, "ndim", None) == 0:
        return _json_safe(obj.item())
    if obj is None or isinstance(obj, (str, int, float, bool)):
        return obj
    return str(obj)


def _sweep(task: Task, cfg: ReproduceConfig) -> dict:
    """What makes two runs of a task the same: the task's full definition (hashed) and the sizes."""
    import hashlib
    from dataclasses import asdict

    return {
        "task": task.name,
        "task_sha256": hashlib.sha256(repr(task).encode()).hexdigest(),
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
    }


def _finished(dest: Path, sweep: dict) -> dict[str, Path] | None:
    """The files of a task run written by the same sweep, or None."""
    import json

    if not ((dest / "metadata.json").exists() and (dest / "results.csv").exists()):
        return None
    try:
        done = json.loads((dest / "metadata.json").read_text()).get("sweep") == sweep
    except (OSError, ValueError):
        done = False
    if not done:
        return None
    return {
        "csv": dest / "results.csv",
        "controls": dest / "controls.npz",
        "report": dest / "report.md",
        "metadata": dest / "metadata.json",
    }


def _line_up(task: Task, cfg: ReproduceConfig) -> tuple[dict, float]:
    """The default line-up with its shared OCP solved once per seed (see presolve_shared); its seconds."""
    from .compare.builtin import presolve_shared

    line_up = default_controllers(cfg)
    return line_up, presolve_shared(line_up, task, cfg.seeds)


def reproduce_task(
    task: Task | str,
    out: Path,
    cfg: ReproduceConfig,
    *,
    progress: bool = True,
    executor=None,
    fresh: bool = False,
    line_up: tuple[dict, float] | None = None,
) -> dict[str, Path]:
    """Solve, train, compare and report one task (see the module docstring).

    Resumable: finished (controller, seed) jobs are kept in ``<out>/<task>/.jobs/`` while the
    task runs, and a task whose files were written by the same configuration is skipped;
    ``fresh=True`` starts over. ``executor``: see :func:`momentctl.compare.compare`.
    ``line_up``: the default controllers already prepared by ``_line_up`` for this task and
    configuration, with the seconds that took (:func:`reproduce` prepares the next task's while
    this one's jobs run); default: prepared here.
    """
    from . import tasks
    from .compare import compare
    from .compare.storage import JobCache

    task = tasks.get(task)
    dest = Path(out) / task.name
    sweep = _sweep(task, cfg)
    check_out_dir(dest)  # before hours of work: a folder it may replace
    cache = JobCache(dest / ".jobs")
    if fresh:
        cache.clear()
    elif (paths := _finished(dest, sweep)) is not None:
        return paths
    _mark_run_folder(dest)
    t0 = time.perf_counter()
    # One OCP solve per seed, not one per controller that starts from it.
    line_up, presolve_s = line_up if line_up is not None else _line_up(task, cfg)
    t0 -= presolve_s  # the task's time includes its shared solve, wherever it ran
    res = compare(
        task,
        line_up,
        n_eval=cfg.n_eval,
        seeds=cfg.seeds,
        scenarios=cfg.scenarios,
        w2_n=cfg.w2_n,
        progress=progress,
        executor=executor,
        resume=cache.folder,
    )
    wall = time.perf_counter() - t0
    from .compare.verdict import report_verdicts

    report = report_verdicts(task, comparison=res)
    extra = (
        f"\nReading: **{task.reading}** (coupling {task.swarm.coupling!r}).\n"
        f"\nWall time of this task (solve + train + evaluate): {wall:.0f} s.\n"
        + "".join(f"\n{line}\n" for line in ["## Verdict", *report.lines()])
    )
    if len(res.table) and "ocp-oracle" in set(res.table["controller"]):
        extra += ORACLE_NOTE
    paths = write_comparison(
        res,
        dest,
        title=f"momentctl reproduction: {task.name} ({task.reading} reading)",
        seed=cfg.seeds[0],
        extra_md=extra,
        sweep=sweep,
        also={"verdict.json": report},
    )
    cache.clear()  # the task's files are complete: its per-job files are no longer needed
    return paths


#: Settings of ReproduceConfig read by one group of the line-up only (see rerun_controllers).
_CONFIG_OWNERS = {
    "ppo_timesteps": ("ppo-cold", "ppo-warm", "ppo-robust"),
    "apg_iterations": ("apg",),
    "mpc_replan_every": ("mpc",),
}


def rerun_controllers(
    task: Task | str, out: Path, cfg: ReproduceConfig, names, *, progress: bool = True, executor=None
) -> dict[str, Path]:
    """Rerun some controllers of a finished :func:`reproduce_task` run and merge them into its files.

    Why: a paper-scale task takes tens of minutes, most of it controllers that did not change
    (the OCP, the MPC's re-plans); after a learner changes, only its rows need new numbers. The
    evaluation swarms, tracked sets and noise depend on the seed alone
    (:func:`momentctl.compare.compare`), so the rerun rows are scored on exactly the robots of the
    kept ones. The kept controllers' nominal rollouts of the first seed are replayed from their
    stored controls for the figures, and each replay must reproduce its stored RKHS ratio (else the
    stored run is not the one this code would score, and :class:`ValueError` is raised: rerun the
    whole task with ``fresh=True``).

    Parameters
    ----------
    task : Task or str
    out : Path
        The folder holding ``<task>/`` (as given to :func:`reproduce_task`).
    cfg : ReproduceConfig
        The configuration of the stored run (checked against its metadata).
    names : sequence of str
        Controllers of :func:`default_controllers` to rerun.

    Returns
    -------
    dict
        Written paths by role (as :func:`write_comparison`).
    """
    import hashlib
    import json
    from dataclasses import asdict

    import numpy as np
    import pandas as pd

    from . import tasks
    from .compare import compare
    from .compare.core import ComparisonResult, FunctionController, Prepared
    from .compare.storage import JobCache, load_controls

    task = tasks.get(task)
    dest = Path(out) / task.name
    line_up = {c.name: c for c in default_controllers(cfg)}
    names = list(dict.fromkeys(names))
    unknown = [n for n in names if n not in line_up]
    if not names or unknown:
        raise ValueError(f"names must be controllers of the line-up {list(line_up)}, got {names}")
    sweep = {
        "task": task.name,
        "task_sha256": hashlib.sha256(repr(task).encode()).hexdigest(),
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
    }
    meta_path, csv_path, npz_path = dest / "metadata.json", dest / "results.csv", dest / "controls.npz"
    if not (meta_path.exists() and csv_path.exists() and npz_path.exists()):
        raise ValueError(f"{dest} holds no finished run to update: run the whole task first")
    stored_meta = json.loads(meta_path.read_text())
    # A run written before row_history existed: its one command wrote every row it holds.
    history = list(stored_meta.get("row_history") or [])
    stored = stored_meta.get("sweep") or {}
    if {k: v for k, v in stored.items() if k != "config"} != {k: v for k, v in sweep.items() if k != "config"}:
        raise ValueError(f"{dest} was written for another task definition: rerun it whole (fresh)")
    # A setting that only the rerun controllers read may differ (e.g. the APG's iterations when
    # the APG is rerun); any other difference would mix two configurations in one table.
    for key in sorted(set(stored.get("config", {})) | set(sweep["config"])):
        if stored.get("config", {}).get(key) != sweep["config"].get(key) and not set(
            _CONFIG_OWNERS.get(key, ("?",))
        ) <= set(names):
            raise ValueError(
                f"{dest} was written with another configuration ({key}: {stored.get('config', {}).get(key)!r} "
                f"vs {sweep['config'].get(key)!r}), which controllers other than {names} use: rerun it whole (fresh)"
            )
    old = pd.read_csv(csv_path)
    kept = [n for n in line_up if n in set(old["controller"]) and n not in names]
    signals = load_controls(npz_path)
    check_out_dir(dest)
    _mark_run_folder(dest)
    cache = JobCache(dest / ".jobs")
    t0 = time.perf_counter()
    new = compare(
        task,
        [line_up[n] for n in names],
        n_eval=cfg.n_eval,
        seeds=cfg.seeds,
        scenarios=cfg.scenarios,
        w2_n=cfg.w2_n,
        progress=progress,
        executor=executor,
        resume=cache.folder,
    )
    wall = time.perf_counter() - t0
    scen = "nominal" if "nominal" in new.config["scenarios"] else new.config["scenarios"][0]
    fig_seed = int(cfg.seeds[0])
    replays = [FunctionController(n, lambda t, s, sig=signals[(n, scen, fig_seed)]: Prepared(sig, 0.0)) for n in kept]
    rep = (
        compare(
            task,
            replays,
            n_eval=cfg.n_eval,
            seeds=(fig_seed,),
            scenarios=[scen],
            w2_n=cfg.w2_n,
            bound=False,
            progress=False,
        )
        if replays
        else None
    )
    for n in kept:
        stored = old[(old["controller"] == n) & (old["scenario"] == scen) & (old["seed"] == fig_seed)]["rkhs_ratio"]
        again = rep.table[rep.table["controller"] == n]["rkhs_ratio"]
        if len(stored) != 1 or not np.isclose(float(stored.iloc[0]), float(again.iloc[0]), rtol=1e-6, atol=1e-12):
            raise ValueError(
                f"replaying {n!r}'s stored controls does not reproduce its stored RKHS ratio "
                f"({list(stored)} vs {list(again)}): the stored run is stale, rerun the task whole"
            )
    order = {n: i for i, n in enumerate(line_up)}
    table = pd.concat([old[old["controller"].isin(kept)], new.table], ignore_index=True)
    table = table.sort_values("controller", key=lambda c: c.map(order), kind="stable").reset_index(drop=True)
    table.attrs = dict(new.table.attrs)
    rollouts = {}
    for n in line_up:
        if n in kept:
            for key, sig in signals.items():
                if key[0] == n:
                    rollouts[key] = rep.rollouts.get(key, sig)
        elif n in names:
            rollouts.update({k: r for k, r in new.rollouts.items() if k[0] == n})
    notes = list(new.notes) + [
        f"Rows of {', '.join(names)} rerun by rerun_controllers ({wall:.0f} s); the rows of "
        f"{', '.join(kept)} are the earlier run's on the same swarms (figures: their stored "
        "controls replayed, checked to reproduce the stored RKHS ratio)."
    ]
    merged = ComparisonResult(
        table,
        new.bound,
        rollouts,
        task,
        dict(new.config, controllers=[n for n in line_up if n in set(table["controller"])]),
        notes,
    )
    extra = (
        f"\nReading: **{task.reading}** (coupling {task.swarm.coupling!r}).\n"
        f"\nPartial rerun: {', '.join(names)} in {wall:.0f} s (solve + train + evaluate); other rows kept.\n"
    )
    if "ocp-oracle" in set(table["controller"]):
        extra += ORACLE_NOTE
    if not history:
        history = [_row_history_entry(old["controller"], stored_meta)]
    history.append(_row_history_entry(names))
    paths = write_comparison(
        merged,
        dest,
        title=f"momentctl reproduction: {task.name} ({task.reading} reading)",
        seed=fig_seed,
        extra_md=extra,
        sweep=sweep,
        history=history,
    )
    cache.clear()
    return paths


def _w2_by_controller(table) -> dict[str, tuple[float, float]]:
    """Nominal-scenario W2 per controller of a results table: (mean over seeds, floor)."""
    t = table
    if "scenario" in t.columns and len(t):
        t = t[t["scenario"] == t["scenario"].iloc[0]]
    g = t.groupby("controller", sort=False)
    return {c: (float(d["w2"].mean()), float(d["w2_floor"].mean())) for c, d in g}


def reproduce(
    task_names: Sequence[str] | None,
    out: Path,
    cfg: ReproduceConfig,
    *,
    progress: bool = True,
    executor=None,
    fresh: bool = False,
) -> dict[str, dict[str, Path]]:
    """Run :func:`reproduce_task` for each reading and task (default: all registered tasks) and write an index.

    Reports go to ``<out>/<reading>/<task>/``; ``<out>/README.md`` links them and puts the
    readings' W2 side by side. Returns the written paths keyed ``"<reading>/<task>"``.
    ``executor`` (a name or an :class:`~momentctl.compare.executors.Executor`) is made once
    and serves every task; ``fresh=True`` starts every task over instead of resuming.
    """
    from . import tasks
    from .compare.executors import Executor, make_executor

    specs = list(task_names) if task_names else tasks.names()
    by_spec = {spec: tasks.resolve(spec) for spec in specs}  # fail fast on a typo or a bad file, before hours of work
    names = [t.name for t in by_spec.values()]
    out = Path(out)
    import pandas as pd

    results: dict[str, dict[str, Path]] = {}
    w2: dict[tuple[str, str], dict[str, tuple[float, float]]] = {}
    ex = make_executor(executor)
    runs = [
        (reading, n, tasks.with_reading(by_spec[spec], reading))
        for reading in cfg.readings
        for spec, n in zip(specs, names)
    ]

    def prepare(k: int):
        reading, _, task = runs[k]
        if not fresh and _finished(out / reading / task.name, _sweep(task, cfg)) is not None:
            return None  # skipped by reproduce_task: nothing to solve
        return _line_up(task, cfg)

    # While a task's jobs run in worker processes this process only waits: it solves the next
    # task's shared OCP meanwhile (IPOPT releases the GIL), so no core idles during that solve.
    # Not with the serial executor, whose jobs solve OCPs in this process (the NLP cache is not
    # shared across threads).
    ahead = ex.name != "serial"
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="momentctl-presolve")
    try:
        nxt = pool.submit(prepare, 0) if ahead and runs else None
        for k, (reading, n, task) in enumerate(runs):
            print(f"== {n} ({reading} reading)", flush=True)
            line_up = nxt.result() if nxt is not None else None
            nxt = pool.submit(prepare, k + 1) if ahead and k + 1 < len(runs) else None
            paths = reproduce_task(
                task, out / reading, cfg, progress=progress, executor=ex, fresh=fresh, line_up=line_up
            )
            results[f"{reading}/{n}"] = paths
            w2[(reading, n)] = _w2_by_controller(pd.read_csv(paths["csv"]))
            print(f"   report: {paths['report']}", flush=True)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        if not isinstance(executor, Executor):
            ex.close()
    index = [
        "# momentctl reproduction",
        "",
        f"Config: {cfg}",
        "",
        "Readings of the beta/position coupling: **independent** (beta drawn independently of the initial "
        "position) and **functional** (the paper's X_0(beta): the initial position a function of beta through the "
        "pattern's documented layout; no reachability bound applies there).",
        "",
    ]
    for reading in cfg.readings:
        index += [f"- {reading}: " + ", ".join(f"[{n}]({reading}/{n}/report.md)" for n in names)]
    ctrls = list(dict.fromkeys(c for d in w2.values() for c in d))
    index += [
        "",
        "## W2 of the final pattern (mean over seeds; floor in brackets), readings side by side",
        "",
        "| task | controller | " + " | ".join(cfg.readings) + " |",
        "|---|---|" + "---|" * len(cfg.readings),
    ]
    for n in names:
        for c in ctrls:
            cells = []
            for reading in cfg.readings:
                v = w2[(reading, n)].get(c)
                cells.append("—" if v is None else f"{v[0]:.3f} ({v[1]:.3f})")
            index.append(f"| {n} | {c} | " + " | ".join(cells) + " |")
    with atomic_open(out / "README.md", "w") as fh:
        fh.write("\n".join(index) + "\n")
    return results


# ------------------------------------------------------------------------------ CLI handlers
def _resolve_controller(spec: str, cfg: ReproduceConfig, shared: dict | None = None, task: Task | None = None):
    """A controller from a CLI word: a built-in name or a file (ControlSignal JSON, PPO zip).

    ``shared`` holds the infinite-swarm OCPController so that ``ocp-inf`` and ``ppo-warm`` in
    one comparison solve the OCP once per seed (its solutions are cached).
    """
    from .compare import (
        APG,
        PPO,
        AdaptiveMPC,
        CentroidController,
        EnsembleSteering,
        OCPController,
        OCPOracle,
        ZeroController,
    )
    from .controls import ControlSignal

    shared = {} if shared is None else shared

    def ocp_inf():
        return shared.setdefault("ocp-inf", OCPController("quadrature"))

    builtins = {
        "zero": lambda: ZeroController(),
        "centroid": lambda: CentroidController(),
        "ocp-30": lambda: OCPController("samples", 30),
        "ocp-inf": ocp_inf,
        "ocp-oracle": lambda: OCPOracle(),
        "ppo-cold": lambda: PPO(cfg.ppo_timesteps, name="ppo-cold", progress_bar=False),
        "ppo-warm": lambda: PPO(cfg.ppo_timesteps, warm_start=ocp_inf(), name="ppo-warm", progress_bar=False),
        "mpc": lambda: AdaptiveMPC(cfg.mpc_replan_every, initial=ocp_inf()),
        "steering": lambda: EnsembleSteering(),
        "apg": lambda: APG(cfg.apg_iterations, warm_start=ocp_inf(), name="apg"),
        "apg-cold": lambda: APG(cfg.apg_iterations, name="apg-cold"),
        "ppo-robust": lambda: PPO(
            cfg.ppo_timesteps, warm_start=ocp_inf(), name="ppo-robust", randomize=True, progress_bar=False
        ),
    }
    if spec in builtins:
        return builtins[spec]()
    p = Path(spec)
    if p.suffix == ".json" and p.exists() and '"momentctl.APGController"' in p.read_text(encoding="utf-8")[:200]:
        return APG(pretrained=str(p), name=p.stem)
    if p.suffix == ".json" and p.exists():
        from .compare import as_controller

        sig = ControlSignal.load(p)
        if task is not None:  # refused before anything is solved or trained, not mid-comparison
            from .controls import check_grid

            check_grid(sig, task, f"--controllers {spec}")
        return as_controller(sig, name=p.stem)
    if p.suffix == ".zip" and p.exists():
        from .rl.controller import _read_archive

        _read_archive(p)  # a corrupt archive is refused now, not after the other controllers ran
        return PPO(pretrained=str(p), name=p.stem)
    raise ValueError(
        f"unknown controller {spec!r}: use one of {', '.join(builtins)} or a ControlSignal .json / PPO .zip file"
    )


def _cfg(args) -> ReproduceConfig:
    cfg = ReproduceConfig.quick(args.seed) if args.quick else ReproduceConfig.paper(args.seed)
    changes = {}
    # `is not None`, not truthiness: an explicit 0 must reach the validators and fail there.
    if getattr(args, "seeds", None) is not None:
        changes["seeds"] = tuple(args.seeds)
    if getattr(args, "timesteps", None) is not None:
        if args.timesteps < 1:
            raise ValueError(f"--timesteps must be >= 1, got {args.timesteps}")
        changes["ppo_timesteps"] = args.timesteps
    if getattr(args, "n_eval", None) is not None:
        if args.n_eval < 2:
            raise ValueError(f"--n-eval (n_eval) must be an integer >= 2, got {args.n_eval}")
        changes["n_eval"] = args.n_eval
    if getattr(args, "scenarios", None) is not None:
        changes["scenarios"] = args.scenarios
    if getattr(args, "reading", None) is not None:
        changes["readings"] = ("independent", "functional") if args.reading == "both" else (args.reading,)
    from dataclasses import replace

    return replace(cfg, **changes)


def _executor(args):
    from .compare.executors import make_executor

    if args.jobs is not None and args.jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {args.jobs}")
    return make_executor(args.executor, jobs=args.jobs, address=args.address)


def _executor_options(sp) -> None:
    """--executor / --address / --jobs / --fresh of the sweep commands (compare, reproduce)."""
    sp.add_argument(
        "--executor",
        choices=("serial", "processes", "ray"),
        default="processes",
        help="where the (controller, seed) jobs run (default processes; ray needs momentctl[distributed])",
    )
    sp.add_argument(
        "--address", default=None, help="Ray cluster address for --executor ray ('auto', 'ray://HOST:10001')"
    )
    sp.add_argument("--jobs", type=int, default=None, help="worker processes / local Ray CPUs (default: all cores)")
    sp.add_argument("--fresh", action="store_true", help="start over instead of resuming the finished jobs in --out")


def _check_sizes(cfg: ReproduceConfig, task_list) -> None:
    """Refuse an --n-eval whose trajectories (float64 states, kept positions) cannot fit in memory."""
    steps = max(t.n_steps for t in task_list) + 1
    check_memory(cfg.n_eval * steps * (3 + 2) * 8 * 2, f"--n-eval {cfg.n_eval}")


def _task_of(args) -> Task:
    """The task a command names: a registered name or a task file (``--reading``, ``--order``, ``--T`` applied).

    The one place where a command turns its task argument into a :class:`Task`
    (:func:`momentctl.tasks.resolve`); a bad file is a one-line error before any work.
    """
    from . import tasks

    reading = getattr(args, "reading", None)
    task = tasks.resolve(args.task, reading=None if reading == "both" else reading)
    out = task
    for opt, key in (("--order", "order"), ("--T", "T")):
        value = getattr(args, key, None)
        if value is not None:
            try:
                out = out.with_(**{key: value})
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{opt} {value}: {exc}") from None
    return out


def verdict_lines(task: Task, **results) -> list[str]:
    """The reachability / quality verdict of ``task`` as lines of text (empty when no verdict applies).

    The one place where ``tasks show``, ``solve`` and ``compare`` get the verdict they print
    and put in their reports; ``results`` (e.g. ``solution=``, ``comparison=``) are what the
    command has measured so far.
    """
    from .compare.verdict import report_verdicts

    return report_verdicts(task, **results).lines()


def _with_task_record(signal, task: Task):
    """``signal`` with its task recorded in the metadata (refused for another task by check_grid)."""
    from .controls import ControlSignal
    from .tasks import task_record

    return ControlSignal(
        signal.times, signal.u, signal.v, {**signal.metadata, "task": {**task_record(task), "digest": task.digest}}
    )


def _task_file_or_none(task: Task) -> dict:
    """``{"task.toml": task}`` for :func:`write_comparison`'s ``also`` when the task has a task-file form, else {}."""
    from . import taskfile
    from .tasks import TaskFileError

    try:
        taskfile.dumps(task)
    except TaskFileError:
        return {}
    return {"task.toml": task}


def _cmd_solve(args) -> int:
    from .compare import Prepared, as_controller, compare
    from .ocp import solve_ocp

    task = _task_of(args)
    check_count(args.n_robots, "--n-robots")
    if args.starts is not None:
        check_count(args.starts, "--starts")
    out = check_out_dir(args.out or f"runs/solve/{task.name}")  # before the solve, not after it
    starts = 1 if args.quick and args.starts is None else args.starts  # None: the task's default
    print(f"solving the OCP of {task.name} ({args.ensemble}) ...", flush=True)
    sol = solve_ocp(task, ensemble=args.ensemble, n_robots=args.n_robots, seed=args.seed, n_starts=starts)
    print(
        f"IPOPT: {sol.status}; build {sol.build_time:.2f} s, solve {sol.solve_time:.2f} s; objective {sol.objective:.4g}"
    )
    controls = _with_task_record(sol.controls, task)
    solved = Prepared(controls, sol.build_time + sol.solve_time, {"status": sol.status, "iterations": sol.iterations})
    res = compare(
        task,
        {f"ocp-{args.ensemble}": as_controller(lambda task, seed: solved)},
        n_eval=2000 if args.quick else 10_000,
        seeds=(args.seed,),
        w2_n=500 if args.quick else 2000,
        progress=False,
    )
    from .compare.verdict import report_verdicts

    report = report_verdicts(task, solution=sol, comparison=res)
    verdict = report.lines()
    extra = "".join(f"\n{line}\n" for line in (["## Verdict", *verdict] if verdict else []))
    paths = write_comparison(
        res,
        out,
        title=f"OCP ({args.ensemble}) on {task.name}",
        seed=args.seed,
        extra_md=extra,
        also={"controls.json": controls, "verdict.json": report, **_task_file_or_none(task)},
    )
    print(res.summary().to_string())
    for line in verdict:
        print(line)
    if getattr(args, "animate", False):
        from .compare.figures import animate

        print(f"wrote {animate(task, controls, out / 'animation.gif', seed=args.seed)}")
    print(f"wrote {out / 'controls.json'} and {paths['report']}")
    return 0


def _cmd_train(args) -> int:
    from ._io import clean_temp_files
    from .ocp import solve_ocp
    from .rl import train_ppo

    task = _task_of(args)
    if args.timesteps is not None and args.timesteps < 1:
        raise ValueError(f"--timesteps must be >= 1, got {args.timesteps}")
    check_count(args.checkpoint_freq, "--checkpoint-freq")
    # Not swapped as a whole: its checkpoints must survive a kill so that --resume can use them.
    out = check_out_dir(args.out or f"runs/train/{task.name}", replace=False)
    resume = None
    if args.resume is not None:
        resume = Path(args.resume)
        if not resume.is_file():
            raise ValueError(f"--resume {str(resume)!r}: no such checkpoint file")
    steps = args.timesteps if args.timesteps is not None else (20_000 if args.quick else 200_000)
    ws = None
    if args.warm_start not in (None, "none", "ocp"):
        from .controls import ControlSignal, check_grid

        ws = check_grid(ControlSignal.load(args.warm_start), task, f"--warm-start {args.warm_start}")
    clean_temp_files(out)
    if resume is None:
        # A fresh run: the previous run's model and checkpoints would mix two runs in one folder.
        stale = [
            out / "ppo.zip",
            *(
                p
                for d in (out / "log", *(out / "log").glob("side[+-]1"))
                for p in (d / "final.zip", d / "history.json", *(d / "checkpoints").glob("step_*.zip"))
            ),
        ]
        for old in stale:
            old.unlink(missing_ok=True)
    if args.warm_start == "ocp":
        print("solving the OCP for the warm start ...", flush=True)
        ws = solve_ocp(task, seed=args.seed)
    pol = train_ppo(
        task,
        steps,
        warm_start=ws,
        seed=args.seed,
        log_dir=out / "log",
        progress_bar=True,
        checkpoint_freq=args.checkpoint_freq,
        resume=resume,
    )
    path = pol.save(out / "ppo.zip")
    print(f"wrote {path}")
    return 0


def _scenarios_of(args, task: Task):
    """The scenarios of ``compare``: ``--scenarios`` (built-in names or 'all'; default nominal), then the
    task file's own ``[[scenarios]]``, then one ``custom`` scenario from ``--beta`` / ``--meas-noise`` /
    ``--act-noise`` when any is given. None: the nominal scenario only."""
    from . import taskfile
    from .compare.scenarios import Scenario, as_scenarios

    extra = [Scenario(**kw) for kw in task.scenarios]
    custom = {}
    if getattr(args, "beta", None) is not None:
        custom["beta"] = taskfile.parse_law(args.beta, "--beta")
    if getattr(args, "meas_noise", None) is not None:
        custom["measurement_noise"] = args.meas_noise
    if getattr(args, "act_noise", None) is not None:
        custom["actuation_noise"] = args.act_noise
    if custom:
        try:
            extra.append(Scenario("custom", description="from the command line", **custom))
        except ValueError as exc:
            raise ValueError(f"--beta / --meas-noise / --act-noise: {exc}") from None
    if not extra:
        return args.scenarios
    return as_scenarios([*as_scenarios(args.scenarios), *extra])


def _cmd_compare(args) -> int:
    from .compare import compare

    task = _task_of(args)
    cfg = _cfg(args)
    _check_sizes(cfg, [task])
    out = check_out_dir(args.out or f"runs/compare/{task.name}")  # before any controller is prepared
    shared: dict = {}
    ctrls = [_resolve_controller(c, cfg, shared, task) for c in args.controllers]
    from .compare.storage import JobCache

    cache = JobCache(out / ".jobs")
    if args.fresh:
        cache.clear()
    _mark_run_folder(out)
    scenarios = _scenarios_of(args, task)
    with _executor(args) as ex:
        res = compare(
            task,
            ctrls,
            n_eval=cfg.n_eval,
            seeds=cfg.seeds,
            scenarios=scenarios,
            w2_n=cfg.w2_n,
            executor=ex,
            resume=cache.folder,
        )
    from .compare.verdict import report_verdicts

    report = report_verdicts(task, comparison=res)
    verdict = report.lines()
    extra = "".join(f"\n{line}\n" for line in (["## Verdict", *verdict] if verdict else []))
    paths = write_comparison(
        res,
        out,
        title=f"Comparison on {task.name}",
        seed=cfg.seeds[0],
        extra_md=extra,
        also={"verdict.json": report, **_task_file_or_none(task)},
    )
    cache.clear()
    print(res.summary().to_string())
    for line in verdict:
        print(line)
    print(f"wrote {paths['report']}")
    return 0


def _cmd_reproduce(args) -> int:
    from . import tasks

    cfg = _cfg(args)
    task_list = [tasks.resolve(n) for n in (args.tasks or tasks.names())]
    _check_sizes(cfg, task_list)
    # The folder holds one staged run folder per task and README.md: it is not swapped as a whole.
    out = check_out_dir(args.out or ("runs/quick" if args.quick else "runs/paper"), replace=False)
    for reading in cfg.readings:
        for t in task_list:
            check_out_dir(out / reading / t.name)
    with _executor(args) as ex:
        reproduce(args.tasks, out, cfg, executor=ex, fresh=args.fresh)
    print(f"wrote {out / 'README.md'}")
    return 0


def add_subparsers(sub, common) -> None:
    """Add ``solve``, ``train``, ``compare`` and ``reproduce`` to an argparse subparsers object."""
    task_help = "a registered task name (momentctl tasks) or a task file (.toml, docs/tasks.md)"

    def task_options(sp, both: bool = False):
        sp.add_argument(
            "--reading",
            choices=("independent", "functional", *(("both",) if both else ())),
            default=None,
            help="reading of the beta/position coupling (default: the task file's, or independent)",
        )

    sp = sub.add_parser("solve", help="solve the optimal-control baseline (CasADi + IPOPT) and score it")
    sp.add_argument("task", help=task_help)
    task_options(sp)
    sp.add_argument("--order", type=int, default=None, help="moment order M (default: the task's)")
    sp.add_argument("--T", type=float, default=None, help="horizon (default: the task's; T / tau must be an integer)")
    sp.add_argument("--ensemble", choices=("quadrature", "samples"), default="quadrature")
    sp.add_argument("--n-robots", type=int, default=30, help="robots for --ensemble samples (default 30)")
    sp.add_argument(
        "--starts",
        type=int,
        default=None,
        help="multi-start count (default: the task's ocp_defaults, usually 1; --quick: 1)",
    )
    sp.add_argument(
        "--animate", action="store_true", help="also write OUT/animation.gif: the swarm forming the pattern"
    )
    common(sp)
    sp.set_defaults(func=_cmd_solve)

    sp = sub.add_parser("train", help="train moment-latent PPO (optionally warm-started from the OCP)")
    sp.add_argument("task", help=task_help)
    task_options(sp)
    sp.add_argument("--timesteps", type=int, default=None, help="PPO steps (default 200000; --quick 20000)")
    sp.add_argument("--warm-start", default="none", help="'none', 'ocp', or a ControlSignal .json file")
    sp.add_argument(
        "--checkpoint-freq",
        type=int,
        default=None,
        help="save a resumable checkpoint every N timesteps under OUT/log/checkpoints/",
    )
    sp.add_argument(
        "--resume",
        default=None,
        help="continue from such a checkpoint (same task, seed, --warm-start and settings; checked)",
    )
    common(sp)
    sp.set_defaults(func=_cmd_train)

    sp = sub.add_parser("compare", help="score controllers on the same fresh swarms, with the reachability bound")
    sp.add_argument("task", help=task_help)
    task_options(sp)
    sp.add_argument(
        "--beta",
        default=None,
        metavar="LAW",
        help="a custom scenario's beta law, e.g. uniform:0.7:1.3, truncnorm:MEAN:STD:LOW:HIGH, beta:A:B:LOW:HIGH, fixed:V",
    )
    sp.add_argument("--meas-noise", type=float, default=None, help="a custom scenario's measurement noise (std)")
    sp.add_argument("--act-noise", type=float, default=None, help="a custom scenario's actuation noise (relative std)")
    sp.add_argument(
        "--controllers",
        nargs="+",
        default=["zero", "centroid", "ocp-inf"],
        help="built-ins (zero centroid ocp-30 ocp-inf ppo-cold ppo-warm ppo-robust mpc steering apg apg-cold) or files (.json ControlSignal / APGController, .zip PPO)",
    )
    sp.add_argument("--seeds", type=int, nargs="+", default=None)
    sp.add_argument("--n-eval", type=int, default=None)
    sp.add_argument(
        "--scenarios",
        default=None,
        help="'all' or a scenario name (momentctl.compare.scenarios); a task file's [[scenarios]] are added",
    )
    sp.add_argument("--timesteps", type=int, default=None)
    _executor_options(sp)
    common(sp)
    sp.set_defaults(func=_cmd_compare)

    sp = sub.add_parser("reproduce", help="MAIN JOB: solve, train, compare and report the paper's tasks")
    sp.add_argument("tasks", nargs="*", help="task names or task files (default: all registered tasks)")
    sp.add_argument("--seeds", type=int, nargs="+", default=None)
    sp.add_argument("--timesteps", type=int, default=None)
    sp.add_argument("--n-eval", type=int, default=None)
    sp.add_argument("--scenarios", default=None)
    sp.add_argument(
        "--reading",
        choices=("independent", "functional", "both"),
        default="both",
        help="reading of the beta/position coupling (default both: reports in OUT/<reading>/<task>/)",
    )
    _executor_options(sp)
    common(sp)
    sp.set_defaults(func=_cmd_reproduce)
