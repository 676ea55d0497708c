"""Headless top-down pictures of a physics run: MuJoCo's renderer with a matplotlib overlay.

The robots are drawn by MuJoCo (orthographic camera looking straight down, EGL by default;
set ``MUJOCO_GL=osmesa`` before the first MuJoCo import for software rendering). The axes in
paper units, the target pattern (a cloud of target samples) and the paths are drawn by
matplotlib on top. If MuJoCo cannot open a GL context, robots are drawn by matplotlib as
their footprints from the physics states, and the figure says so (``backend`` is reported).
"""

from __future__ import annotations

import io
import warnings

import numpy as np

from .._io import _UMASK, atomic_open
from .sim import Sim3DResult, TurtleBotSwarm

__all__ = ["render_topdown", "view_extent", "snapshot_figure", "save_snapshot", "save_render", "save_gif", "save_mp4"]


def view_extent(*point_sets, margin: float = 0.3, square: bool = True) -> tuple[float, float, float, float]:
    """``(xmin, xmax, ymin, ymax)`` covering all point sets (paper units) with a margin."""
    pts = np.concatenate([np.asarray(p, dtype=float).reshape(-1, 2) for p in point_sets])
    lo, hi = pts.min(0) - margin, pts.max(0) + margin
    if square:
        c, h = (lo + hi) / 2, np.max(hi - lo) / 2
        lo, hi = c - h, c + h
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def render_topdown(sim: TurtleBotSwarm, states, extent, *, width: int = 640, height: int | None = None, renderer=None):
    """MuJoCo picture of the robots posed at ``states`` seen from straight above.

    Parameters
    ----------
    sim : TurtleBotSwarm
    states : array_like, shape (n, 3)
        Paper units.
    extent : (xmin, xmax, ymin, ymax)
        Paper units; the image spans exactly this rectangle.
    width, height : int
        Pixels (height defaults to keep the extent's aspect ratio).
    renderer : mujoco.Renderer, optional
        Reuse an open renderer of this size (opening a GL context costs ~0.5 s).

    Returns
    -------
    ndarray of uint8, shape (height, width, 3)

    Raises
    ------
    RuntimeError
        If no GL context can be opened (callers fall back to matplotlib).
    """
    import os

    gl = os.environ.get("MUJOCO_GL", "").lower()
    if gl not in ("egl", "osmesa") and not os.environ.get("DISPLAY"):
        # GLFW without a display aborts the process instead of raising: do not try
        raise RuntimeError(
            f"no headless GL backend (MUJOCO_GL={gl or 'unset'}, no DISPLAY); set MUJOCO_GL=egl or osmesa "
            "before importing mujoco"
        )
    import mujoco

    x0, x1, y0, y1 = extent
    if height is None:
        height = max(1, int(round(width * (y1 - y0) / (x1 - x0))))
    m = sim.model
    cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "top")
    L = sim.scale.length
    m.cam_pos[cam] = [0.5 * (x0 + x1) * L, 0.5 * (y0 + y1) * L, 30.0]
    m.cam_fovy[cam] = (y1 - y0) * L  # orthographic: vertical extent in metres
    d = sim.pose_data(states)
    try:
        if renderer is not None:
            renderer.update_scene(d, camera="top")
            return renderer.render().copy()
        with mujoco.Renderer(m, height, width) as r:
            r.update_scene(d, camera="top")
            return r.render().copy()
    except Exception as exc:  # no EGL/OSMesa, or offscreen buffer too small
        raise RuntimeError(f"MuJoCo rendering failed ({type(exc).__name__}: {exc})") from exc


def _footprints(ax, sim: TurtleBotSwarm, states):
    """Matplotlib fallback: each robot's footprint rectangle, oriented, coloured by beta."""
    from matplotlib.patches import Polygon

    from .mjcf import _beta_rgba

    x_min, x_max, y_min, y_max = sim.spec.footprint
    corners = np.array([[x_min, y_min], [x_max, y_min], [x_max, y_max], [x_min, y_max]]) / sim.scale.length
    cols = _beta_rgba(sim.robots.beta)
    for (x, y, th), c in zip(np.asarray(states), cols):
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        ax.add_patch(Polygon(corners @ R.T + [x, y], closed=True, fc=c, ec="k", lw=0.5, zorder=3))


def _target_cloud(task, n: int = 1500) -> np.ndarray:
    return task.target.sample(n, np.random.default_rng(12345))


def _panel(ax, sim, states, extent, task, title, backend, width):
    used = backend
    if backend in ("auto", "mujoco"):
        try:
            img = render_topdown(sim, states, extent, width=width)
            ax.imshow(img, extent=extent, origin="upper", interpolation="bilinear", zorder=1)
            used = "mujoco"
        except RuntimeError as exc:
            if backend == "mujoco":
                raise
            warnings.warn(f"{exc}; drawing robot footprints with matplotlib instead", RuntimeWarning, stacklevel=3)
            used = "matplotlib"
    if used == "matplotlib":
        _footprints(ax, sim, states)
    if task is not None:
        cloud = _target_cloud(task)
        ax.scatter(cloud[:, 0], cloud[:, 1], s=1, c="tab:green", alpha=0.25, lw=0, zorder=2, label="target")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.tick_params(labelsize=7)
    return used


def snapshot_figure(
    result: Sim3DResult,
    task=None,
    *,
    kinematic=None,
    title: str | None = None,
    backend: str = "auto",
    width: int = 520,
    sim: TurtleBotSwarm | None = None,
):
    """Three panels in the style of the paper's Figs. 6-7: initial pattern, final pattern, paths.

    Parameters
    ----------
    result : Sim3DResult
    task : Task, optional
        Its target is drawn as a cloud of samples (green).
    kinematic : ndarray (N + 1, n, 3), optional
        The kinematic model's trajectory of the same robots (dashed in the paths panel, open
        circles in the final panel).
    title : str, optional
    backend : {"auto", "mujoco", "matplotlib"}, default "auto"
    width : int, default 520
        Pixels of each MuJoCo render.
    sim : TurtleBotSwarm, optional
        Reuse a built model (else one is built from ``result.robots``).

    Returns
    -------
    fig : matplotlib Figure
    backend_used : str
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if backend not in ("auto", "mujoco", "matplotlib"):
        raise ValueError(f"backend must be 'auto', 'mujoco' or 'matplotlib', got {backend!r}")
    if sim is None:
        sim = TurtleBotSwarm(result.robots, scale=result.scale, calibrate_tyres=False)
    traj = result.trajectory
    sets = [traj[..., :2]] + ([_target_cloud(task, 400)] if task is not None else [])
    if kinematic is not None:
        sets.append(np.asarray(kinematic)[..., :2])
    extent = view_extent(*sets, margin=0.3)
    fig, axes = plt.subplots(1, 3, figsize=(11.5, 4.0), dpi=100)
    T = result.applied.times[-1]
    used = _panel(axes[0], sim, traj[0], extent, task, "t = 0 (initial)", backend, width)
    _panel(axes[1], sim, traj[-1], extent, task, f"t = T = {T:g} (final, physics)", used, width)
    if kinematic is not None:
        kin = np.asarray(kinematic)
        axes[1].scatter(
            kin[-1, :, 0],
            kin[-1, :, 1],
            s=40,
            facecolors="none",
            edgecolors="k",
            lw=0.8,
            zorder=4,
            label="kinematic model",
        )
        axes[1].legend(loc="lower right", fontsize=7, markerscale=1)
    ax = axes[2]
    from .mjcf import _beta_rgba

    cols = _beta_rgba(result.robots.beta)
    for i in range(traj.shape[1]):
        ax.plot(traj[:, i, 0], traj[:, i, 1], "-", c=cols[i], lw=1.2)
        if kinematic is not None:
            ax.plot(kin[:, i, 0], kin[:, i, 1], "--", c="k", lw=0.6, alpha=0.6)
    ax.scatter(traj[0, :, 0], traj[0, :, 1], s=8, c="k", marker="o", zorder=3)
    ax.scatter(traj[-1, :, 0], traj[-1, :, 1], s=14, c=cols, marker="s", zorder=3)
    if task is not None:
        cloud = _target_cloud(task)
        ax.scatter(cloud[:, 0], cloud[:, 1], s=1, c="tab:green", alpha=0.25, lw=0, zorder=1)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)
    ax.set_title("paths: physics (colour = beta), kinematic (dashed)" if kinematic is not None else "paths", fontsize=9)
    L, S = result.scale.length, result.scale.time
    fig.suptitle(
        (title + "\n" if title else "") + f"{traj.shape[1]} TurtleBot3 Burgers in MuJoCo; 1 unit = {L:g} m, "
        f"1 time unit = {S:g} s; saturated steps {result.n_saturated}; renderer: {used}",
        fontsize=9,
    )
    fig.tight_layout()
    return fig, used


def save_snapshot(fig, path, dpi: int = 100) -> None:
    """Write a matplotlib figure as PNG atomically (and close it)."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    with atomic_open(path, "wb") as fh:
        fh.write(buf.getvalue())


def save_render(sim: TurtleBotSwarm, states, extent, path, *, width: int = 640) -> None:
    """Write a plain MuJoCo top-down render (PNG) of the robots at ``states``, atomically."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(render_topdown(sim, states, extent, width=width)).save(buf, format="PNG", optimize=True)
    with atomic_open(path, "wb") as fh:
        fh.write(buf.getvalue())


def _frames(
    result: Sim3DResult,
    task=None,
    *,
    every: int = 4,
    width: int = 320,
    sim: TurtleBotSwarm | None = None,
    even: bool = False,
) -> list:
    """MuJoCo top-down frames (uint8 (h, w, 3)) every ``every`` control steps, the last one included."""
    if sim is None:
        sim = TurtleBotSwarm(
            result.robots,
            scale=result.scale,
            calibrate_tyres=False,
            target_points=None if task is None else _target_cloud(task, 300),
        )
    traj = result.trajectory
    sets = [traj[..., :2]] + ([_target_cloud(task, 400)] if task is not None else [])
    extent = view_extent(*sets, margin=0.3)
    idx = list(range(0, traj.shape[0], max(1, int(every))))
    if idx[-1] != traj.shape[0] - 1:
        idx.append(traj.shape[0] - 1)
    import mujoco

    height = max(1, int(round(width * (extent[3] - extent[2]) / (extent[1] - extent[0]))))
    if even:  # H.264 in yuv420p needs even sides; 16 avoids the encoder's resize
        width, height = max(16, 16 * round(width / 16)), max(16, 16 * round(height / 16))
        c, h = (extent[2] + extent[3]) / 2, (extent[1] - extent[0]) * height / width / 2
        extent = (extent[0], extent[1], c - h, c + h)
    with mujoco.Renderer(sim.model, height, width) as r:
        return [render_topdown(sim, traj[k], extent, width=width, height=height, renderer=r) for k in idx]


def save_gif(
    result: Sim3DResult,
    path,
    task=None,
    *,
    every: int = 4,
    width: int = 320,
    fps: int = 12,
    sim: TurtleBotSwarm | None = None,
) -> int:
    """Animated top-down GIF of a run (MuJoCo frames every ``every`` control steps). Returns frames written."""
    from PIL import Image

    frames = [
        Image.fromarray(f).convert("P", palette=Image.ADAPTIVE)
        for f in _frames(result, task, every=every, width=width, sim=sim)
    ]
    buf = io.BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0)
    with atomic_open(path, "wb") as fh:
        fh.write(buf.getvalue())
    return len(frames)


def save_mp4(
    result: Sim3DResult,
    path,
    task=None,
    *,
    every: int = 1,
    width: int = 480,
    fps: int = 20,
    sim: TurtleBotSwarm | None = None,
    frames: list | None = None,
) -> int:
    """Top-down MP4 video (H.264, yuv420p) of a run through imageio-ffmpeg, written atomically.

    Parameters
    ----------
    result : Sim3DResult
    path : path-like
    task : Task, optional
        Draws the target cloud on the floor.
    every : int, default 1
        A frame every ``every`` control steps (the last state always included).
    width : int, default 480
        Pixels; rounded to a multiple of 16 (so is the height), as H.264 in yuv420p needs.
    fps : int, default 20
        At the default scale and ``every=1`` (1 s command period) that is 20x real time.
    sim : TurtleBotSwarm, optional
        Reuse a built model.
    frames : list of ndarray, optional
        Frames already rendered (all the same even size); ``every``/``width``/``sim`` are ignored.

    Returns
    -------
    int
        Frames written.
    """
    import os
    import tempfile
    from pathlib import Path

    try:
        import imageio.v2 as iio
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("MP4 video needs imageio and imageio-ffmpeg: pip install 'momentctl[video]'") from exc
    if frames is None:
        frames = _frames(result, task, every=every, width=width, sim=sim, even=True)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".mp4")
    os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600 files; give what a plain open() would
    os.close(fd)
    try:
        with iio.get_writer(
            tmp,
            format="FFMPEG",
            mode="I",
            fps=fps,
            codec="libx264",
            pixelformat="yuv420p",
            macro_block_size=16,
            ffmpeg_log_level="error",
        ) as w:
            for f in frames:
                w.append_data(f)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return len(frames)
