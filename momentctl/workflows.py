"""End-to-end workflows behind the CLI: solve, train, compare and reproduce.

:func:`reproduce` is the main job: for each task it solves the optimal-control baseline on
30 samples and on the infinite swarm, trains PPO cold and warm-started from the OCP, scores
every controller on the same fresh swarms with :func:`momentctl.compare.compare` (with the
reachability bound where it applies), under each reading of the beta/position coupling, and
writes ``<out>/<reading>/<task>/report.md``, ``results.csv``, figures and each controller's
realized control sequence (``controls/*.json``, re-simulable by anyone), and ``<out>/README.md``
with the readings side by side.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from ._io import atomic_open, check_out_dir, run_metadata, staged_run_dir, write_json
from .tasks import Task

__all__ = ["ReproduceConfig", "reproduce", "reproduce_task", "write_comparison", "add_subparsers"]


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
        Steps between the adaptive MPC's re-plans (quick: 100, i.e. one re-plan per episode).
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
    mpc_replan_every: int = 40
    apg_iterations: int = 60
    readings: tuple[str, ...] = ("independent", "functional")

    def __post_init__(self):
        from .tasks import READINGS

        r = tuple(self.readings)
        if not r or any(x not in READINGS for x in r) or len(set(r)) != len(r):
            raise ValueError(f"readings must be distinct values from {READINGS}, got {self.readings!r}")
        object.__setattr__(self, "readings", r)

    @classmethod
    def quick(cls, seed: int = 0) -> "ReproduceConfig":
        """Minutes on 2 cores: one seed, 20k PPO steps, 2000 evaluation robots."""
        return cls(ppo_timesteps=20_000, seeds=(seed,), n_eval=2000, w2_n=500, mpc_replan_every=100, apg_iterations=20)

    @classmethod
    def paper(cls, seed: int = 0) -> "ReproduceConfig":
        """Paper scale: 200k PPO steps, three seeds, 10^4 evaluation robots."""
        return cls(seeds=(seed, seed + 1, seed + 2))


def default_controllers(cfg: ReproduceConfig):
    """The built-in line-up: zero, centroid, OCP on 30 samples, OCP on the infinite swarm, PPO cold and warm, adaptive MPC, ensemble steering."""
    from .compare import AdaptiveMPC, CentroidController, EnsembleSteering, OCPController, PPO, ZeroController

    ocp_inf = OCPController("quadrature")
    return [
        ZeroController(),
        CentroidController(),
        OCPController("samples", 30),
        ocp_inf,
        PPO(cfg.ppo_timesteps, name="ppo-cold", progress_bar=False),
        PPO(cfg.ppo_timesteps, warm_start=ocp_inf, name="ppo-warm", progress_bar=False),
        AdaptiveMPC(cfg.mpc_replan_every, initial=ocp_inf),
        EnsembleSteering(),
    ]


def write_comparison(res, out: Path, *, title: str, seed: int | None = None, extra_md: str = "",
                     also: dict | None = None) -> dict[str, Path]:
    """Write a :class:`~momentctl.compare.ComparisonResult`: table, report, figures, control files.

    The files go to a staging folder beside ``out`` that replaces ``out`` as a whole at the end
    (:func:`momentctl._io.staged_run_dir`): ``out`` always holds exactly one run, whose
    ``results.csv``, ``report.md`` and ``metadata.json`` agree, even after a kill. ``also``:
    further ``{file name: object with .save(path)}`` to write into the same run folder.
    Returns the written paths (under ``out``) by role.
    """
    with staged_run_dir(out) as stage:
        paths = _write_comparison(res, stage, title=title, seed=seed, extra_md=extra_md)
        for name, obj in (also or {}).items():
            paths[name] = obj.save(stage / name)
    out = Path(out)
    return {k: out / Path(v).relative_to(stage) for k, v in paths.items()}


def _write_comparison(res, out: Path, *, title: str, seed: int | None = None, extra_md: str = "") -> dict[str, Path]:
    from .compare import figures

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    paths["csv"] = out / "results.csv"
    res.to_csv(paths["csv"])
    for (ctrl, scen, s), ro in res.rollouts.items():
        p = out / "controls" / f"{ctrl}__{scen}__seed{s}.json"
        ro.controls.save(p)
    fig_paths = figures.save_all(res, out / "figures")
    paths.update({f"fig:{k}": v for k, v in fig_paths.items()})
    task = res.task
    lines = [
        f"# {title}",
        "",
        f"Task `{task.name}`: {task.notes}",
        "",
        f"Order {task.order}, T = {task.T}, tau = {task.tau}, |u| <= {task.u_max}, |v| <= {task.v_max}; "
        f"evaluated on {res.config['n_eval']} fresh robots per seed, seeds {list(res.config['seeds'])}; mean ± std over seeds.",
        "",
        *(["**Nothing ran: no controller produced a result** (each one failed; see the notes below).", ""]
          if len(res.table) == 0 else []),
        res.to_markdown(),
        extra_md,
        "## Figures",
        "",
    ]
    lines += [f"![{k}](figures/{v.name})" for k, v in fig_paths.items()]
    lines += ["", "Columns: see `momentctl.compare.COLUMNS`. Control files: `controls/<controller>__<scenario>__seed<s>.json` "
              "(momentctl.ControlSignal JSON: replay with `momentctl.simulate.simulate`)."]
    paths["report"] = out / "report.md"
    with atomic_open(paths["report"], "w") as fh:
        fh.write("\n".join(lines) + "\n")
    paths["metadata"] = write_json(out / "metadata.json", "momentctl.RunMetadata", 1,
                                   {**run_metadata(seed), "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in res.config.items() if isinstance(v, (int, float, str, tuple, list, type(None)))}})
    return paths


def _reproduce_task(task: Task | str, out: Path, cfg: ReproduceConfig, progress: bool):
    from . import tasks
    from .compare import compare

    task = tasks.get(task)
    t0 = time.perf_counter()
    res = compare(task, default_controllers(cfg), n_eval=cfg.n_eval, seeds=cfg.seeds, scenarios=cfg.scenarios,
                  w2_n=cfg.w2_n, progress=progress)
    wall = time.perf_counter() - t0
    extra = (f"\nReading: **{task.reading}** (coupling {task.swarm.coupling!r}).\n"
             f"\nWall time of this task (solve + train + evaluate): {wall:.0f} s.\n")
    paths = write_comparison(res, Path(out) / task.name, title=f"momentctl reproduction: {task.name} ({task.reading} reading)",
                             seed=cfg.seeds[0], extra_md=extra)
    return paths, res, wall


def reproduce_task(task: Task | str, out: Path, cfg: ReproduceConfig, *, progress: bool = True) -> dict[str, Path]:
    """Solve, train, compare and report one task (see the module docstring) into ``out/<task>/``."""
    return _reproduce_task(task, out, cfg, progress)[0]


def _w2_by_controller(res) -> dict[str, tuple[float, float]]:
    """Nominal-scenario W2 per controller: (mean over seeds, floor)."""
    t = res.table
    if "scenario" in t.columns:
        t = t[t["scenario"] == t["scenario"].iloc[0]]
    g = t.groupby("controller", sort=False)
    return {c: (float(d["w2"].mean()), float(d["w2_floor"].mean())) for c, d in g}


def reproduce(task_names: Sequence[str] | None, out: Path, cfg: ReproduceConfig, *, progress: bool = True) -> dict[str, dict[str, Path]]:
    """Run :func:`reproduce_task` for each reading and task (default: all registered tasks) and write an index.

    Reports go to ``<out>/<reading>/<task>/``; ``<out>/README.md`` links them and puts the
    readings' W2 side by side. Returns the written paths keyed ``"<reading>/<task>"``.
    """
    from . import tasks

    names = list(task_names) if task_names else tasks.names()
    for n in names:
        tasks.get(n)  # fail fast on a typo, before hours of work
    out = Path(out)
    results: dict[str, dict[str, Path]] = {}
    w2: dict[tuple[str, str], dict[str, tuple[float, float]]] = {}
    walls: dict[tuple[str, str], float] = {}
    for reading in cfg.readings:
        for n in names:
            print(f"== {n} ({reading} reading)", flush=True)
            paths, res, wall = _reproduce_task(tasks.get(n, reading=reading), out / reading, cfg, progress)
            results[f"{reading}/{n}"] = paths
            w2[(reading, n)] = _w2_by_controller(res)
            walls[(reading, n)] = wall
            print(f"   report: {paths['report']}", flush=True)
    index = ["# momentctl reproduction", "", f"Config: {cfg}", "",
             "Readings of the beta/position coupling: **independent** (beta drawn independently of the initial "
             "position) and **functional** (the paper's X_0(beta): the initial position a function of beta through the "
             "pattern's documented layout; no reachability bound applies there).", ""]
    for reading in cfg.readings:
        index += [f"- {reading}: " + ", ".join(f"[{n}]({reading}/{n}/report.md)" for n in names)]
    ctrls = list(dict.fromkeys(c for d in w2.values() for c in d))
    index += ["", "## W2 of the final pattern (mean over seeds; floor in brackets), readings side by side", "",
              "| task | controller | " + " | ".join(cfg.readings) + " |", "|---|---|" + "---|" * len(cfg.readings)]
    for n in names:
        for c in ctrls:
            cells = []
            for reading in cfg.readings:
                v = w2[(reading, n)].get(c)
                cells.append("—" if v is None else f"{v[0]:.3f} ({v[1]:.3f})")
            index.append(f"| {n} | {c} | " + " | ".join(cells) + " |")
    index += ["", "Wall time per task (s): " + ", ".join(f"{r}/{n} {walls[(r, n)]:.0f}" for r in cfg.readings for n in names)
              + f"; total {sum(walls.values()):.0f} s."]
    with atomic_open(out / "README.md", "w") as fh:
        fh.write("\n".join(index) + "\n")
    return results


# ------------------------------------------------------------------------------ CLI handlers
def _resolve_controller(spec: str, cfg: ReproduceConfig, shared: dict | None = None, task: Task | None = None):
    """A controller from a CLI word: a built-in name or a file (ControlSignal JSON, PPO zip).

    ``shared`` holds the infinite-swarm OCPController so that ``ocp-inf`` and ``ppo-warm`` in
    one comparison solve the OCP once per seed (its solutions are cached).
    """
    from .compare import APG, AdaptiveMPC, CentroidController, EnsembleSteering, OCPController, PPO, ZeroController
    from .controls import ControlSignal

    shared = {} if shared is None else shared

    def ocp_inf():
        return shared.setdefault("ocp-inf", OCPController("quadrature"))

    builtins = {
        "zero": lambda: ZeroController(),
        "centroid": lambda: CentroidController(),
        "ocp-30": lambda: OCPController("samples", 30),
        "ocp-inf": ocp_inf,
        "ppo-cold": lambda: PPO(cfg.ppo_timesteps, name="ppo-cold", progress_bar=False),
        "ppo-warm": lambda: PPO(cfg.ppo_timesteps, warm_start=ocp_inf(), name="ppo-warm", progress_bar=False),
        "mpc": lambda: AdaptiveMPC(cfg.mpc_replan_every, initial=ocp_inf()),
        "steering": lambda: EnsembleSteering(),
        "apg": lambda: APG(cfg.apg_iterations, warm_start=ocp_inf(), name="apg"),
        "apg-cold": lambda: APG(cfg.apg_iterations, name="apg-cold"),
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
    raise ValueError(f"unknown controller {spec!r}: use one of {', '.join(builtins)} or a ControlSignal .json / PPO .zip file")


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


def _check_sizes(cfg: ReproduceConfig, task_list) -> None:
    """Refuse an --n-eval whose trajectories (float64 states, kept positions) cannot fit in memory."""
    from .cli import check_memory

    steps = max(t.n_steps for t in task_list) + 1
    check_memory(cfg.n_eval * steps * (3 + 2) * 8 * 2, f"--n-eval {cfg.n_eval}")


def _cmd_solve(args) -> int:
    from . import tasks
    from .compare import Prepared, as_controller, compare
    from .ocp import solve_ocp

    from .cli import check_count

    task = tasks.get(args.task)
    check_count(args.n_robots, "--n-robots")
    check_count(args.starts, "--starts")
    out = check_out_dir(args.out or f"runs/solve/{task.name}")  # before the solve, not after it
    starts = 1 if args.quick else args.starts
    print(f"solving the OCP of {task.name} ({args.ensemble}) ...", flush=True)
    sol = solve_ocp(task, ensemble=args.ensemble, n_robots=args.n_robots, seed=args.seed, n_starts=starts)
    print(f"IPOPT: {sol.status}; build {sol.build_time:.2f} s, solve {sol.solve_time:.2f} s; objective {sol.objective:.4g}")
    solved = Prepared(sol.controls, sol.build_time + sol.solve_time, {"status": sol.status, "iterations": sol.iterations})
    res = compare(task, {f"ocp-{args.ensemble}": as_controller(lambda task, seed: solved)}, n_eval=2000 if args.quick else 10_000,
                  seeds=(args.seed,), w2_n=500 if args.quick else 2000, progress=False)
    paths = write_comparison(res, out, title=f"OCP ({args.ensemble}) on {task.name}", seed=args.seed,
                             also={"controls.json": sol.controls})
    print(res.summary().to_string())
    print(f"wrote {out / 'controls.json'} and {paths['report']}")
    return 0


def _cmd_train(args) -> int:
    from . import tasks
    from .ocp import solve_ocp
    from .rl import train_ppo

    from ._io import clean_temp_files
    from .cli import check_count

    task = tasks.get(args.task)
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
        stale = [out / "ppo.zip", out / "log" / "final.zip", out / "log" / "history.json",
                 *(out / "log" / "checkpoints").glob("step_*.zip")]
        for old in stale:
            old.unlink(missing_ok=True)
    if args.warm_start == "ocp":
        print("solving the OCP for the warm start ...", flush=True)
        ws = solve_ocp(task, seed=args.seed)
    pol = train_ppo(task, steps, warm_start=ws, seed=args.seed, log_dir=out / "log", progress_bar=True,
                    checkpoint_freq=args.checkpoint_freq, resume=resume)
    path = pol.save(out / "ppo.zip")
    print(f"wrote {path}")
    return 0


def _cmd_compare(args) -> int:
    from . import tasks
    from .compare import compare

    task = tasks.get(args.task)
    cfg = _cfg(args)
    _check_sizes(cfg, [task])
    out = check_out_dir(args.out or f"runs/compare/{task.name}")  # before any controller is prepared
    shared: dict = {}
    ctrls = [_resolve_controller(c, cfg, shared, task) for c in args.controllers]
    res = compare(task, ctrls, n_eval=cfg.n_eval, seeds=cfg.seeds, scenarios=cfg.scenarios, w2_n=cfg.w2_n)
    paths = write_comparison(res, out, title=f"Comparison on {task.name}", seed=cfg.seeds[0])
    print(res.summary().to_string())
    print(f"wrote {paths['report']}")
    return 0


def _cmd_reproduce(args) -> int:
    from . import tasks

    cfg = _cfg(args)
    _check_sizes(cfg, [tasks.get(n) for n in (args.tasks or tasks.names())])
    # The folder holds one staged run folder per task and README.md: it is not swapped as a whole.
    out = check_out_dir(args.out or ("runs/quick" if args.quick else "runs/paper"), replace=False)
    for reading in cfg.readings:
        for n in args.tasks or tasks.names():
            check_out_dir(out / reading / tasks.get(n).name)
    reproduce(args.tasks, out, cfg)
    print(f"wrote {out / 'README.md'}")
    return 0


def add_subparsers(sub, common) -> None:
    """Add ``solve``, ``train``, ``compare`` and ``reproduce`` to an argparse subparsers object."""
    sp = sub.add_parser("solve", help="solve the optimal-control baseline (CasADi + IPOPT) and score it")
    sp.add_argument("task")
    sp.add_argument("--ensemble", choices=("quadrature", "samples"), default="quadrature")
    sp.add_argument("--n-robots", type=int, default=30, help="robots for --ensemble samples (default 30)")
    sp.add_argument("--starts", type=int, default=1, help="multi-start count (default 1)")
    common(sp)
    sp.set_defaults(func=_cmd_solve)

    sp = sub.add_parser("train", help="train moment-latent PPO (optionally warm-started from the OCP)")
    sp.add_argument("task")
    sp.add_argument("--timesteps", type=int, default=None, help="PPO steps (default 200000; --quick 20000)")
    sp.add_argument("--warm-start", default="none", help="'none', 'ocp', or a ControlSignal .json file")
    sp.add_argument("--checkpoint-freq", type=int, default=None,
                    help="save a resumable checkpoint every N timesteps under OUT/log/checkpoints/")
    sp.add_argument("--resume", default=None,
                    help="continue from such a checkpoint (same task, seed, --warm-start and settings; checked)")
    common(sp)
    sp.set_defaults(func=_cmd_train)

    sp = sub.add_parser("compare", help="score controllers on the same fresh swarms, with the reachability bound")
    sp.add_argument("task")
    sp.add_argument("--controllers", nargs="+", default=["zero", "centroid", "ocp-inf"],
                    help="built-ins (zero centroid ocp-30 ocp-inf ppo-cold ppo-warm mpc steering) or files (.json ControlSignal, .zip PPO)")
    sp.add_argument("--seeds", type=int, nargs="+", default=None)
    sp.add_argument("--n-eval", type=int, default=None)
    sp.add_argument("--scenarios", default=None, help="'all' or a scenario name (momentctl.compare.scenarios)")
    sp.add_argument("--timesteps", type=int, default=None)
    common(sp)
    sp.set_defaults(func=_cmd_compare)

    sp = sub.add_parser("reproduce", help="MAIN JOB: solve, train, compare and report the paper's tasks")
    sp.add_argument("tasks", nargs="*", help="task names (default: all)")
    sp.add_argument("--seeds", type=int, nargs="+", default=None)
    sp.add_argument("--timesteps", type=int, default=None)
    sp.add_argument("--n-eval", type=int, default=None)
    sp.add_argument("--scenarios", default=None)
    sp.add_argument("--reading", choices=("independent", "functional", "both"), default="both",
                    help="reading of the beta/position coupling (default both: reports in OUT/<reading>/<task>/)")
    common(sp)
    sp.set_defaults(func=_cmd_reproduce)
