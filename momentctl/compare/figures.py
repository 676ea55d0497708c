"""Figures of a comparison (matplotlib, no pyplot state: safe on headless machines).

Every function takes a :class:`~momentctl.compare.ComparisonResult`, returns a
``matplotlib.figure.Figure`` and, given ``path``, also writes it as PNG atomically. If
``matplotlib.pyplot`` is already imported the figure is a pyplot figure (``plt.show()``
shows it); otherwise it is a bare Figure with no global state (batch runs).

* :func:`patterns` -- initial / final / target scatter per controller (the paper's Figs. 2-5);
* :func:`paper_figure`, :func:`solution_figure` -- initial, final, target on one shared range;
* :func:`animate` -- a GIF (or MP4) of the swarm forming the pattern;
* :func:`rkhs_over_time` -- RKHS error at the task's order along the horizon (all robots);
* :func:`w2_over_time` -- W2 at a few times, on the kept subsample, with its sampling floor;
* :func:`controls` -- the realized broadcast inputs u(t), v(t);
* :func:`summary` -- bar chart of a metric (mean ± spread over seeds) per controller and scenario,
  with the reachability bound and the W2 floor drawn in;
* :func:`save_all` -- all of the above into a folder.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .._io import atomic_open
from .._validation import check_positive_int
from ..metrics import wasserstein2
from ..simulate import simulate

__all__ = [
    "patterns",
    "paper_figure",
    "solution_figure",
    "animate",
    "shared_limits",
    "rkhs_over_time",
    "w2_over_time",
    "controls",
    "summary",
    "save_all",
    "save_png",
]


def _figure(w: float, h: float):
    # With pyplot already in use (notebooks, scripts calling plt.show) the figure joins it;
    # otherwise a bare Figure keeps no global state (headless batch runs, Agg).
    if "matplotlib.pyplot" in sys.modules:
        return sys.modules["matplotlib.pyplot"].figure(figsize=(w, h), layout="constrained")
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), layout="constrained")


def _close(fig) -> None:
    if "matplotlib.pyplot" in sys.modules:
        sys.modules["matplotlib.pyplot"].close(fig)


def save_png(fig, path: str | os.PathLike, dpi: int = 110) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically; returns the path."""
    path = Path(path)
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=dpi)
    return path


def _pick(res, scenario: str, seed: int | None, controllers: Sequence[str] | None):
    seed = res.config["seeds"][0] if seed is None else int(seed)
    if scenario not in res.config["scenarios"]:
        raise ValueError(f"scenario {scenario!r} is not in this comparison; have {res.config['scenarios']}")
    if seed not in res.config["seeds"]:
        raise ValueError(f"seed {seed} is not in this comparison; have {res.config['seeds']}")
    if controllers is None:
        # Controllers that failed to prepare (on_error="skip") have no rollouts: leave them out.
        names = [n for n in res.config["controllers"] if (n, scenario, seed) in res.rollouts]
    else:
        names = list(controllers)
    if not names:
        raise ValueError(
            f"no controller has a rollout for scenario {scenario!r}, seed {seed} (nothing ran): no figure to draw"
        )
    for n in names:
        if n not in res.config["controllers"]:
            raise ValueError(f"controller {n!r} is not in this comparison; have {res.config['controllers']}")
    return scenario, seed, names


def shared_limits(*point_sets: np.ndarray, margin: float = 0.06) -> tuple[tuple[float, float], tuple[float, float]]:
    """One square axis range holding every point set (each (n, 2)), for panels compared by eye.

    Square, so that with equal aspect every panel has the same size and a distance looks the
    same in each; ``margin`` is the fraction of the range added on each side.
    """
    pts = np.concatenate([np.asarray(p, float).reshape(-1, 2) for p in point_sets])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    c, half = 0.5 * (lo + hi), 0.5 * max(float(np.max(hi - lo)), 1e-9) * (1.0 + 2.0 * margin)
    return (c[0] - half, c[0] + half), (c[1] - half, c[1] + half)


def _share(axes, xlim, ylim) -> None:
    for ax in axes:
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal", adjustable="box")


def _colors(n: int):
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def patterns(
    res,
    *,
    scenario: str = "nominal",
    seed: int | None = None,
    controllers: Sequence[str] | None = None,
    n_show: int = 300,
    path: str | os.PathLike | None = None,
):
    """Initial (grey), final (colour) and target (light, sampled) positions per controller.

    Parameters
    ----------
    res : ComparisonResult
    scenario : str, default "nominal"
    seed : int, optional
        Default: the first seed of the comparison.
    controllers : sequence of str, optional
        Default: all.
    n_show : int, default 300
        Robots drawn (at most the comparison's ``keep_robots``).
    path : path-like, optional
        Also write a PNG there.
    """
    scenario, seed, names = _pick(res, scenario, seed, controllers)
    task = res.task
    tgt = task.target.sample(n_show, np.random.default_rng([seed, 3]))
    ncol = min(len(names), 3)
    nrow = int(np.ceil(len(names) / ncol))
    fig = _figure(3.6 * ncol, 3.4 * nrow)
    axes = np.atleast_1d(fig.subplots(nrow, ncol, squeeze=False)).ravel()
    t = res.table.set_index(["controller", "scenario", "seed"])
    for ax, name, col in zip(axes, names, _colors(len(names))):
        pos = res.rollouts[(name, scenario, seed)].positions[:, :n_show]
        ax.scatter(tgt[:, 0], tgt[:, 1], s=6, c="k", alpha=0.18, lw=0, label="target")
        ax.scatter(pos[0, :, 0], pos[0, :, 1], s=6, c="0.5", alpha=0.6, lw=0, label="initial")
        ax.scatter(pos[-1, :, 0], pos[-1, :, 1], s=7, color=col, alpha=0.9, lw=0, label="final")
        row = t.loc[(name, scenario, seed)]
        ax.set_title(f"{name}: W2 {row['w2']:.3g} (floor {row['w2_floor']:.2g})", fontsize=9)
        ax.tick_params(labelsize=7)
    # One range for every panel: a final pattern far from the target looks far.
    lims = shared_limits(
        tgt, *(res.rollouts[(n, scenario, seed)].positions[[0, -1], :n_show].reshape(-1, 2) for n in names)
    )
    _share(axes[: len(names)], *lims)
    for ax in axes[len(names) :]:
        ax.set_visible(False)
    axes[0].legend(fontsize=7, loc="best", markerscale=2)
    fig.suptitle(f"{task.name} ({scenario}, seed {seed})", fontsize=10)
    if path is not None:
        save_png(fig, path)
    return fig


def rkhs_over_time(
    res,
    *,
    scenario: str = "nominal",
    seed: int | None = None,
    controllers: Sequence[str] | None = None,
    path: str | os.PathLike | None = None,
):
    """RKHS error ``||m_hat(t) - m_F||_H^2`` over time (log scale), all evaluation robots."""
    scenario, seed, names = _pick(res, scenario, seed, controllers)
    times = res.task.times
    fig = _figure(6.0, 3.6)
    ax = fig.subplots()
    for name, col in zip(names, _colors(len(names))):
        curve = res.rollouts[(name, scenario, seed)].rkhs_curve
        ax.semilogy(times, np.maximum(curve, 1e-16), color=col, label=name)
    ax.set_xlabel("t")
    ax.set_ylabel(f"RKHS error (order {res.task.order})")
    ax.set_title(f"{res.task.name} ({scenario}, seed {seed})", fontsize=10)
    ax.legend(fontsize=8)
    if path is not None:
        save_png(fig, path)
    return fig


def w2_over_time(
    res,
    *,
    scenario: str = "nominal",
    seed: int | None = None,
    controllers: Sequence[str] | None = None,
    n_times: int = 6,
    n: int = 300,
    path: str | os.PathLike | None = None,
):
    """W2 to the target at ``n_times`` evenly spaced times, on the kept robots (subsample ``n``).

    The grey band is the sampling floor at that subsample size; the dashed line the
    reachability bound (if any).
    """
    scenario, seed, names = _pick(res, scenario, seed, controllers)
    task = res.task
    steps = np.unique(np.linspace(0, task.n_steps, max(int(n_times), 2)).round().astype(int))
    fig = _figure(6.0, 3.6)
    ax = fig.subplots()
    floors = []
    for name, col in zip(names, _colors(len(names))):
        pos = res.rollouts[(name, scenario, seed)].positions
        vals = []
        for l in steps:
            # Same target draws for every controller at a given time.
            w = wasserstein2(
                pos[l].astype(float), task.target, np.random.default_rng([seed, 4, int(l)]), n=min(n, pos.shape[1])
            )
            vals.append(w.value)
            floors.append(w.floor)
        ax.plot(task.times[steps], vals, "o-", color=col, label=name, ms=4)
    ax.axhspan(0, float(np.mean(floors)), color="0.85", label="sampling floor")
    if res.bound is not None and res.bound.lower > 0:
        ax.axhline(res.bound.lower, color="k", ls="--", lw=1, label="reachability bound")
    ax.set_xlabel("t")
    ax.set_ylabel("W2 to target")
    ax.set_ylim(bottom=0)
    ax.set_title(
        f"{task.name} ({scenario}, seed {seed}; {min(n, res.rollouts[(names[0], scenario, seed)].positions.shape[1])} robots)",
        fontsize=10,
    )
    ax.legend(fontsize=8)
    if path is not None:
        save_png(fig, path)
    return fig


def controls(
    res,
    *,
    scenario: str = "nominal",
    seed: int | None = None,
    controllers: Sequence[str] | None = None,
    path: str | os.PathLike | None = None,
):
    """The broadcast inputs actually commanded, u(t) (angular) and v(t) (linear)."""
    scenario, seed, names = _pick(res, scenario, seed, controllers)
    task = res.task
    fig = _figure(6.5, 4.6)
    ax_u, ax_v = fig.subplots(2, 1, sharex=True)
    for name, col in zip(names, _colors(len(names))):
        sig = res.rollouts[(name, scenario, seed)].controls
        ax_u.stairs(sig.u, sig.times, color=col, label=name)
        ax_v.stairs(sig.v, sig.times, color=col, label=name)
    for ax, lab, lim in ((ax_u, "u (angular)", task.u_max), (ax_v, "v (linear)", task.v_max)):
        ax.set_ylabel(lab)
        ax.axhline(lim, color="0.6", lw=0.8, ls=":")
        ax.axhline(-lim, color="0.6", lw=0.8, ls=":")
    ax_v.set_xlabel("t")
    ax_u.legend(fontsize=7, ncol=3)
    ax_u.set_title(f"{task.name} ({scenario}, seed {seed})", fontsize=10)
    if path is not None:
        save_png(fig, path)
    return fig


def summary(
    res,
    *,
    metric: str = "w2",
    scenarios: Sequence[str] | None = None,
    log: bool | None = None,
    path: str | os.PathLike | None = None,
):
    """Bar chart of ``metric`` (mean ± spread over seeds) per controller, grouped by scenario.

    For ``metric="w2"`` the reachability bound (dashed) and the mean sampling floor (grey)
    are drawn; ``log`` defaults to True for the RKHS metrics.
    """
    from .core import METRIC_COLUMNS

    if metric not in METRIC_COLUMNS:
        raise ValueError(f"metric must be one of {METRIC_COLUMNS}, got {metric!r}")
    agg = res.aggregate()
    scen = list(res.config["scenarios"]) if scenarios is None else list(scenarios)
    names = [n for n in res.config["controllers"] if n in set(res.table["controller"])]
    log = metric.startswith("rkhs") if log is None else bool(log)
    fig = _figure(max(6.0, 1.1 * len(scen) * max(len(names), 2) * 0.45 + 2), 3.8)
    ax = fig.subplots()
    if not names:  # every controller failed (on_error="skip"): say so instead of dividing by zero
        ax.text(
            0.5, 0.5, "nothing ran: no controller produced a result", ha="center", va="center", transform=ax.transAxes
        )
        ax.set_axis_off()
        if path is not None:
            save_png(fig, path)
        return fig
    width = 0.8 / len(names)
    x = np.arange(len(scen))
    for i, (name, col) in enumerate(zip(names, _colors(len(names)))):
        mu = np.array([agg.loc[(name, s), f"{metric}_mean"] for s in scen])
        sd = np.array([agg.loc[(name, s), f"{metric}_spread"] for s in scen])
        ax.bar(x + (i - (len(names) - 1) / 2) * width, mu, width, yerr=sd, color=col, label=name, capsize=2)
    if metric == "w2":
        ax.axhspan(0, float(res.table["w2_floor"].mean()), color="0.85", zorder=0, label="sampling floor")
        if res.bound is not None and res.bound.lower > 0:
            ax.axhline(res.bound.lower, color="k", ls="--", lw=1, label="reachability bound")
    if log:
        ax.set_yscale("log")
    ax.set_xticks(x, scen, rotation=30 if len(scen) > 3 else 0, ha="right" if len(scen) > 3 else "center", fontsize=8)
    ax.set_ylabel(metric)
    ax.set_title(f"{res.task.name}: {metric} (mean ± spread over {len(res.config['seeds'])} seeds)", fontsize=10)
    ax.legend(fontsize=7, ncol=2)
    if path is not None:
        save_png(fig, path)
    return fig


def paper_figure(
    res,
    *,
    controller: str | None = None,
    scenario: str = "nominal",
    seed: int | None = None,
    n_highlight: int = 30,
    path: str | os.PathLike | None = None,
):
    """The paper's Figs. 2-5 style: initial, final and target patterns, ``n_highlight`` robots marked.

    The kept robots of one rollout (default controller ``ocp-inf`` if present, else the first)
    are drawn small over the swarm, the first ``n_highlight`` large and coloured by their
    index, so the same robot has the same colour in the initial and the final panel (under the
    functional reading the colours follow beta along the layout). The title says the reading.
    """
    names = list(dict.fromkeys(k[0] for k in res.rollouts))
    if controller is None:
        controller = "ocp-inf" if "ocp-inf" in names else names[0]
    scenario, seed, _ = _pick(res, scenario, seed, [controller])
    task = res.task
    pos = res.rollouts[(controller, scenario, seed)].positions
    k = min(int(n_highlight), pos.shape[1])
    tgt = task.target.sample(pos.shape[1], np.random.default_rng([seed, 3]))
    fig = _figure(10.5, 3.6)
    axes = fig.subplots(1, 3)
    import matplotlib

    cmap = matplotlib.colormaps["viridis"]
    # Colour the marked robots by their rank along the initial pattern's first coordinate, so that
    # neighbours share colours and the reshuffle (or its absence) between panels shows.
    rank = np.argsort(np.argsort(pos[0, :k, 0] + 1e-3 * pos[0, :k, 1]))
    cols = cmap(rank / max(k - 1, 1))
    for ax, pts, title, marked in (
        (axes[0], pos[0], "initial", True),
        (axes[1], pos[-1], f"final ({controller})", True),
        (axes[2], tgt, "target", False),
    ):
        ax.scatter(pts[:, 0], pts[:, 1], s=5, c="0.6", alpha=0.5, lw=0)
        if marked:
            ax.scatter(pts[:k, 0], pts[:k, 1], s=28, c=cols, edgecolors="k", linewidths=0.4, zorder=3)
        ax.set_title(title, fontsize=9)
        ax.tick_params(labelsize=7)
    # The paper's figures share one range: how far the final pattern is from the target shows.
    _share(axes, *shared_limits(pos[0], pos[-1], tgt))
    reading = getattr(task, "reading", "independent")
    fig.suptitle(f"{task.name} ({reading} reading, seed {seed}): {pos.shape[1]} robots, {k} marked", fontsize=10)
    if path is not None:
        save_png(fig, path)
    return fig


def solution_figure(
    task,
    controls,
    *,
    n_robots: int = 600,
    seed: int = 0,
    title: str | None = None,
    path: str | os.PathLike | None = None,
):
    """Initial, final and target patterns of ``controls`` on ``task`` (fresh robots), one shared range.

    Parameters
    ----------
    task : Task
    controls : ControlSignal
    n_robots : int, default 600
        Robots drawn (simulated final-state only).
    seed : int, default 0
        Draws the robots (``[seed, 0]``) and the target samples (``[seed, 3]``).
    title : str, optional
    path : path-like, optional
        Also write a PNG there.
    """
    robots = task.swarm.sample(int(n_robots), np.random.default_rng([seed, 0]))
    fin = simulate(robots.states, robots.beta, controls, keep="final")[:, :2]
    tgt = task.target.sample(int(n_robots), np.random.default_rng([seed, 3]))
    fig = _figure(10.5, 3.6)
    axes = fig.subplots(1, 3)
    for ax, pts, name, col in (
        (axes[0], robots.positions, "initial", "0.45"),
        (axes[1], fin, "final", "tab:blue"),
        (axes[2], tgt, "target", "k"),
    ):
        ax.scatter(pts[:, 0], pts[:, 1], s=5, c=col, alpha=0.6, lw=0)
        ax.set_title(name, fontsize=9)
        ax.tick_params(labelsize=7)
    _share(axes, *shared_limits(robots.positions, fin, tgt))
    fig.suptitle(title or f"{task.name} ({task.reading} reading): {n_robots} robots", fontsize=10)
    if path is not None:
        save_png(fig, path)
    return fig


def animate(
    task,
    controls,
    path: str | os.PathLike,
    *,
    n_robots: int = 400,
    seed: int = 0,
    n_frames: int = 40,
    fps: int = 15,
    dpi: int = 80,
) -> Path:
    """Animation of the swarm forming the pattern: a GIF (Pillow), or an MP4 when ``path`` ends in .mp4.

    The target (light grey) is drawn under the moving robots; every frame has the same range
    (initial, every intermediate and the target positions) and equal aspect. Written
    atomically.

    Parameters
    ----------
    task : Task
    controls : ControlSignal
    path : path-like
        ``.gif`` (Pillow) or ``.mp4`` (needs imageio-ffmpeg).
    n_robots : int, default 400
        Robots drawn (their whole trajectory is kept: n_robots x N states).
    seed : int, default 0
    n_frames : int, default 40
        Frames, evenly spaced over the horizon (the last one at T).
    fps : int, default 15
    dpi : int, default 80

    Returns
    -------
    Path
    """
    import tempfile

    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter
    from matplotlib.figure import Figure

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"path must end in .gif or .mp4, got {path.name!r}")
    robots = task.swarm.sample(check_positive_int(n_robots, "n_robots"), np.random.default_rng([seed, 0]))
    traj = simulate(robots.states, robots.beta, controls)[..., :2]
    tgt = task.target.sample(int(n_robots), np.random.default_rng([seed, 3]))
    steps = np.unique(
        np.linspace(0, traj.shape[0] - 1, check_positive_int(n_frames, "n_frames", minimum=2)).round().astype(int)
    )
    fig = Figure(figsize=(4.6, 4.8), layout="constrained")
    ax = fig.subplots()
    ax.scatter(tgt[:, 0], tgt[:, 1], s=6, c="k", alpha=0.15, lw=0, label="target")
    dots = ax.scatter(traj[0, :, 0], traj[0, :, 1], s=7, c="tab:blue", lw=0, label="swarm")
    _share([ax], *shared_limits(traj.reshape(-1, 2), tgt))
    ax.legend(fontsize=7, loc="upper right")
    ax.tick_params(labelsize=7)
    title = ax.set_title("", fontsize=9)
    times = controls.times

    def draw(k):
        dots.set_offsets(traj[steps[k]])
        title.set_text(f"{task.name}: t = {times[steps[k]]:.2f} / {times[-1]:g}")
        return dots, title

    anim = FuncAnimation(fig, draw, frames=len(steps), blit=False)
    if suffix == ".mp4":
        try:
            import imageio_ffmpeg
            import matplotlib

            matplotlib.rcParams["animation.ffmpeg_path"] = imageio_ffmpeg.get_ffmpeg_exe()
        except ImportError as exc:
            raise ValueError(
                "an .mp4 animation needs imageio-ffmpeg (pip install imageio-ffmpeg); write a .gif instead"
            ) from exc
        writer = FFMpegWriter(fps=fps)
    else:
        writer = PillowWriter(fps=fps)
    path.parent.mkdir(parents=True, exist_ok=True)
    # The writers need a real file name: write beside the target, then rename over it.
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        anim.save(tmp, writer=writer, dpi=dpi)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def save_all(res, folder: str | os.PathLike, *, seed: int | None = None) -> dict[str, Path]:
    """Write every figure of ``res`` as PNG under ``folder``; returns ``{role: path}``.

    Per-run figures use the nominal scenario if present (else the first) and ``seed``
    (default the first); a summary chart is written for W2 and for the RKHS ratio. A result
    without any rollout (every controller failed) has no figures: ``{}``.
    """
    folder = Path(folder)
    scen = "nominal" if "nominal" in res.config["scenarios"] else res.config["scenarios"][0]
    out = {}
    if not res.rollouts:
        return out  # nothing ran (every controller failed): no figure to draw
    jobs = {
        "patterns": lambda p: patterns(res, scenario=scen, seed=seed, path=p),
        "paper": lambda p: paper_figure(res, scenario=scen, seed=seed, path=p),
        "rkhs_over_time": lambda p: rkhs_over_time(res, scenario=scen, seed=seed, path=p),
        "w2_over_time": lambda p: w2_over_time(res, scenario=scen, seed=seed, path=p),
        "controls": lambda p: controls(res, scenario=scen, seed=seed, path=p),
        "summary_w2": lambda p: summary(res, metric="w2", path=p),
        "summary_rkhs_ratio": lambda p: summary(res, metric="rkhs_ratio", path=p),
    }
    for role, job in jobs.items():
        p = folder / f"{role}.png"
        _close(job(p))
        out[role] = p
    return out
