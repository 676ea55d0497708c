"""End-to-end workflows behind the CLI: solve, train, compare and reproduce.

:func:`reproduce` is the main job: for each task it solves the optimal-control baseline on
30 samples and on the infinite swarm, trains PPO cold and warm-started from the OCP, scores
every controller on the same fresh swarms with :func:`momentctl.compare.compare` (with the
reachability bound), and writes ``<out>/<task>/report.md``, ``results.csv``, figures and each
controller's realized control sequence (``controls/*.json``, re-simulable by anyone).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from ._io import atomic_open, run_metadata, write_json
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
    """

    ppo_timesteps: int = 200_000
    seeds: tuple[int, ...] = (0, 1, 2)
    n_eval: int = 10_000
    w2_n: int = 2000
    scenarios: str | None = None

    @classmethod
    def quick(cls, seed: int = 0) -> "ReproduceConfig":
        """Minutes on 2 cores: one seed, 20k PPO steps, 2000 evaluation robots."""
        return cls(ppo_timesteps=20_000, seeds=(seed,), n_eval=2000, w2_n=500)

    @classmethod
    def paper(cls, seed: int = 0) -> "ReproduceConfig":
        """Paper scale: 200k PPO steps, three seeds, 10^4 evaluation robots."""
        return cls(seeds=(seed, seed + 1, seed + 2))


def default_controllers(cfg: ReproduceConfig):
    """The built-in line-up: zero, centroid, OCP on 30 samples, OCP on the infinite swarm, PPO cold and warm."""
    from .compare import CentroidController, OCPController, PPO, ZeroController

    ocp_inf = OCPController("quadrature")
    return [
        ZeroController(),
        CentroidController(),
        OCPController("samples", 30),
        ocp_inf,
        PPO(cfg.ppo_timesteps, name="ppo-cold", progress_bar=False),
        PPO(cfg.ppo_timesteps, warm_start=ocp_inf, name="ppo-warm", progress_bar=False),
    ]


def write_comparison(res, out: Path, *, title: str, seed: int | None = None, extra_md: str = "") -> dict[str, Path]:
    """Write a :class:`~momentctl.compare.ComparisonResult`: table, report, figures, control files.

    Returns the written paths by role.
    """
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


def reproduce_task(task: Task | str, out: Path, cfg: ReproduceConfig, *, progress: bool = True) -> dict[str, Path]:
    """Solve, train, compare and report one task (see the module docstring)."""
    from . import tasks
    from .compare import compare

    task = tasks.get(task)
    t0 = time.perf_counter()
    res = compare(task, default_controllers(cfg), n_eval=cfg.n_eval, seeds=cfg.seeds, scenarios=cfg.scenarios,
                  w2_n=cfg.w2_n, progress=progress)
    wall = time.perf_counter() - t0
    extra = f"\nWall time of this task (solve + train + evaluate): {wall:.0f} s.\n"
    return write_comparison(res, Path(out) / task.name, title=f"momentctl reproduction: {task.name}", seed=cfg.seeds[0], extra_md=extra)


def reproduce(task_names: Sequence[str] | None, out: Path, cfg: ReproduceConfig, *, progress: bool = True) -> dict[str, dict[str, Path]]:
    """Run :func:`reproduce_task` for each task (default: all registered tasks) and write an index."""
    from . import tasks

    names = list(task_names) if task_names else tasks.names()
    for n in names:
        tasks.get(n)  # fail fast on a typo, before hours of work
    out = Path(out)
    results = {}
    for n in names:
        print(f"== {n}", flush=True)
        results[n] = reproduce_task(n, out, cfg, progress=progress)
        print(f"   report: {results[n]['report']}", flush=True)
    index = ["# momentctl reproduction", "", f"Config: {cfg}", ""] + [f"- [{n}]({n}/report.md)" for n in names]
    with atomic_open(out / "README.md", "w") as fh:
        fh.write("\n".join(index) + "\n")
    return results


# ------------------------------------------------------------------------------ CLI handlers
def _resolve_controller(spec: str, cfg: ReproduceConfig, shared: dict | None = None):
    """A controller from a CLI word: a built-in name or a file (ControlSignal JSON, PPO zip).

    ``shared`` holds the infinite-swarm OCPController so that ``ocp-inf`` and ``ppo-warm`` in
    one comparison solve the OCP once per seed (its solutions are cached).
    """
    from .compare import CentroidController, OCPController, PPO, ZeroController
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
        "ppo-robust": lambda: PPO(cfg.ppo_timesteps, warm_start=ocp_inf(), name="ppo-robust", randomize=True,
                                  progress_bar=False),
    }
    if spec in builtins:
        return builtins[spec]()
    p = Path(spec)
    if p.suffix == ".json" and p.exists():
        from .compare import as_controller

        return as_controller(ControlSignal.load(p), name=p.stem)
    if p.suffix == ".zip" and p.exists():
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
        changes["n_eval"] = args.n_eval
    if getattr(args, "scenarios", None) is not None:
        changes["scenarios"] = args.scenarios
    from dataclasses import replace

    return replace(cfg, **changes)


def _cmd_solve(args) -> int:
    from . import tasks
    from .compare import Prepared, as_controller, compare
    from .ocp import solve_ocp

    task = tasks.get(args.task)
    out = Path(args.out or f"runs/solve/{task.name}")
    starts = 1 if args.quick else args.starts
    print(f"solving the OCP of {task.name} ({args.ensemble}) ...", flush=True)
    sol = solve_ocp(task, ensemble=args.ensemble, n_robots=args.n_robots, seed=args.seed, n_starts=starts)
    print(f"IPOPT: {sol.status}; build {sol.build_time:.2f} s, solve {sol.solve_time:.2f} s; objective {sol.objective:.4g}")
    sol.controls.save(out / "controls.json")
    solved = Prepared(sol.controls, sol.build_time + sol.solve_time, {"status": sol.status, "iterations": sol.iterations})
    res = compare(task, {f"ocp-{args.ensemble}": as_controller(lambda task, seed: solved)}, n_eval=2000 if args.quick else 10_000,
                  seeds=(args.seed,), w2_n=500 if args.quick else 2000, progress=False)
    paths = write_comparison(res, out, title=f"OCP ({args.ensemble}) on {task.name}", seed=args.seed)
    print(res.summary().to_string())
    print(f"wrote {out / 'controls.json'} and {paths['report']}")
    return 0


def _cmd_train(args) -> int:
    from . import tasks
    from .ocp import solve_ocp
    from .rl import train_ppo

    task = tasks.get(args.task)
    out = Path(args.out or f"runs/train/{task.name}")
    if args.timesteps is not None and args.timesteps < 1:
        raise ValueError(f"--timesteps must be >= 1, got {args.timesteps}")
    steps = args.timesteps if args.timesteps is not None else (20_000 if args.quick else 200_000)
    ws = None
    if args.warm_start == "ocp":
        print("solving the OCP for the warm start ...", flush=True)
        ws = solve_ocp(task, seed=args.seed)
    elif args.warm_start not in (None, "none"):
        from .controls import ControlSignal

        ws = ControlSignal.load(args.warm_start)
    pol = train_ppo(task, steps, warm_start=ws, seed=args.seed, log_dir=out / "log", progress_bar=True)
    path = pol.save(out / "ppo.zip")
    print(f"wrote {path}")
    return 0


def _cmd_compare(args) -> int:
    from . import tasks
    from .compare import compare

    task = tasks.get(args.task)
    cfg = _cfg(args)
    shared: dict = {}
    ctrls = [_resolve_controller(c, cfg, shared) for c in args.controllers]
    out = Path(args.out or f"runs/compare/{task.name}")
    res = compare(task, ctrls, n_eval=cfg.n_eval, seeds=cfg.seeds, scenarios=cfg.scenarios, w2_n=cfg.w2_n)
    paths = write_comparison(res, out, title=f"Comparison on {task.name}", seed=cfg.seeds[0])
    print(res.summary().to_string())
    print(f"wrote {paths['report']}")
    return 0


def _cmd_reproduce(args) -> int:
    cfg = _cfg(args)
    out = Path(args.out or ("runs/quick" if args.quick else "runs/paper"))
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
    common(sp)
    sp.set_defaults(func=_cmd_train)

    sp = sub.add_parser("compare", help="score controllers on the same fresh swarms, with the reachability bound")
    sp.add_argument("task")
    sp.add_argument("--controllers", nargs="+", default=["zero", "centroid", "ocp-inf"],
                    help="built-ins (zero centroid ocp-30 ocp-inf ppo-cold ppo-warm ppo-robust) or files (.json ControlSignal, .zip PPO)")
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
    common(sp)
    sp.set_defaults(func=_cmd_reproduce)
