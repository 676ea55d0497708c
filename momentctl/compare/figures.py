"""Figures of a comparison (matplotlib, no pyplot state: safe on headless machines).

Every function takes a :class:`~momentctl.compare.ComparisonResult`, returns a
``matplotlib.figure.Figure`` and, given ``path``, also writes it as PNG atomically. If
``matplotlib.pyplot`` is already imported the figure is a pyplot figure (``plt.show()``
shows it); otherwise it is a bare Figure with no global state (batch runs).

* :func:`patterns` -- initial / final / target scatter per controller (the paper's Figs. 2-5);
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
from pathlib import Path
from typing import Sequence

import numpy as np

from .._io import atomic_open
from ..metrics import wasserstein2

__all__ = ["patterns", "rkhs_over_time", "w2_over_time", "controls", "summary", "save_all", "save_png"]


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
        raise ValueError(f"no controller has a rollout for scenario {scenario!r}, seed {seed} (nothing ran): no figure to draw")
    for n in names:
        if n not in res.config["controllers"]:
            raise ValueError(f"controller {n!r} is not in this comparison; have {res.config['controllers']}")
    return scenario, seed, names


def _colors(n: int):
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def patterns(res, *, scenario: str = "nominal", seed: int | None = None, controllers: Sequence[str] | None = None,
             n_show: int = 300, path: str | os.PathLike | None = None):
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
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=7)
    for ax in axes[len(names):]:
        ax.set_visible(False)
    axes[0].legend(fontsize=7, loc="best", markerscale=2)
    fig.suptitle(f"{task.name} ({scenario}, seed {seed})", fontsize=10)
    if path is not None:
        save_png(fig, path)
    return fig


def rkhs_over_time(res, *, scenario: str = "nominal", seed: int | None = None, controllers: Sequence[str] | None = None,
                   path: str | os.PathLike | None = None):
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


def w2_over_time(res, *, scenario: str = "nominal", seed: int | None = None, controllers: Sequence[str] | None = None,
                 n_times: int = 6, n: int = 300, path: str | os.PathLike | None = None):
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
            w = wasserstein2(pos[l].astype(float), task.target, np.random.default_rng([seed, 4, int(l)]), n=min(n, pos.shape[1]))
            vals.append(w.value)
            floors.append(w.floor)
        ax.plot(task.times[steps], vals, "o-", color=col, label=name, ms=4)
    ax.axhspan(0, float(np.mean(floors)), color="0.85", label="sampling floor")
    if res.bound is not None and res.bound.lower > 0:
        ax.axhline(res.bound.lower, color="k", ls="--", lw=1, label="reachability bound")
    ax.set_xlabel("t")
    ax.set_ylabel("W2 to target")
    ax.set_ylim(bottom=0)
    ax.set_title(f"{task.name} ({scenario}, seed {seed}; {min(n, res.rollouts[(names[0], scenario, seed)].positions.shape[1])} robots)", fontsize=10)
    ax.legend(fontsize=8)
    if path is not None:
        save_png(fig, path)
    return fig


def controls(res, *, scenario: str = "nominal", seed: int | None = None, controllers: Sequence[str] | None = None,
             path: str | os.PathLike | None = None):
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


def summary(res, *, metric: str = "w2", scenarios: Sequence[str] | None = None, log: bool | None = None,
            path: str | os.PathLike | None = None):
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
        ax.text(0.5, 0.5, "nothing ran: no controller produced a result", ha="center", va="center", transform=ax.transAxes)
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
