"""Physics runs of TurtleBot3 Burger swarms in MuJoCo: replay, closed loop, and the
physics-vs-kinematics comparison.

Everything a caller passes in or gets back is in the paper's units (pattern length units,
task time units, radians); :class:`~momentctl.sim3d.scale.Scale` converts to metres and
seconds at the boundary to the physics. A physics trajectory has the same layout as
:func:`momentctl.simulate.simulate`'s, (N + 1, n, 3) ``[x, y, theta]`` at the control grid
times, with ``theta`` unwrapped (continuous), so the metrics score both alike.

MuJoCo is imported when a simulator is built, not when this module is imported.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._io import read_json, write_json
from .._validation import check_finite_array, check_positive, check_positive_int
from ..controllers import OpenLoopPolicy, Policy
from ..controls import ControlSignal
from ..swarm import Robots, Swarm
from .mjcf import BURGER, BurgerSpec, swarm_mjcf
from .scale import DEFAULT_SCALE, Scale, robot_command, robot_commands

__all__ = [
    "TurtleBotSwarm",
    "Sim3DResult",
    "Deviation",
    "place_robots",
    "replay",
    "run_policy",
    "compare_kinematic",
    "ROBOT_SIZE",
    "PhysicsCheckError",
    "check_physics",
    "default_max_gap",
    "MAX_GAP_FRACTION",
]

ROBOT_SIZE = 0.2
"""Centre distance (m) below which two Burgers touch or nearly so (their corner-to-corner size),
used as ``d_min`` for :func:`momentctl.metrics.count_collisions` after scaling."""

MAX_GAP_FRACTION = 0.05
"""Default physics check: the final RMS gap to the kinematic model may be this fraction of the
target pattern's size (the larger side of its bounding box). The rolling physics alone stays
far below (0.3-3.5 cm on the paper's tasks, benchmarks/results/sim3d.md); a pile-up that turns
robots goes far above (7-35 m)."""

_FORMAT = "momentctl.Sim3DResult"
_VERSION = 1


def _mujoco():
    import os

    # headless rendering; MuJoCo picks its GL backend when first imported (osmesa: set MUJOCO_GL)
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        import mujoco
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("momentctl.sim3d needs MuJoCo: pip install 'momentctl[sim3d]' (mujoco>=3.1)") from exc
    return mujoco


class PhysicsCheckError(RuntimeError):
    """The physics replay departs from the plan: robots touched or ended far from the kinematic model.

    Attributes
    ----------
    contact_onsets : int
    gap_m : float
        Final RMS position gap to the kinematic model (m).
    max_gap_m : float
        The allowed gap (m).
    """

    def __init__(self, message: str, contact_onsets: int, gap_m: float, max_gap_m: float):
        super().__init__(message)
        self.contact_onsets, self.gap_m, self.max_gap_m = int(contact_onsets), float(gap_m), float(max_gap_m)


def default_max_gap(task, scale: Scale) -> float:
    """:data:`MAX_GAP_FRACTION` of the target's size (larger side of its bounding box), in metres."""
    lo, hi = task.target.bounds()
    return float(MAX_GAP_FRACTION * np.max(np.asarray(hi) - np.asarray(lo)) * scale.length)


def check_physics(task, scale: Scale, contact_onsets: int, gap_m: float, max_gap_m: float | None = None) -> float:
    """Raise :class:`PhysicsCheckError` (one line, naming ``--separate``) unless the physics run
    had no contact onset and a final RMS gap to the kinematic model of at most ``max_gap_m``.

    Parameters
    ----------
    task : Task
    scale : Scale
    contact_onsets : int
        Robot pairs that came into physical contact.
    gap_m : float
        Final RMS gap physics vs kinematic model (m).
    max_gap_m : float, optional
        Default :func:`default_max_gap`.

    Returns
    -------
    float
        The limit used (m).
    """
    limit = default_max_gap(task, scale) if max_gap_m is None else float(max_gap_m)
    if not (np.isfinite(limit) and limit > 0):
        raise ValueError(f"max_gap_m (--max-gap) must be a positive number of metres, got {max_gap_m}")
    if contact_onsets > 0 or not gap_m <= limit:
        raise PhysicsCheckError(
            f"physics check failed: {contact_onsets} contact onsets, final RMS gap to the kinematic model "
            f"{gap_m:.3f} m (limit {limit:.3f} m); the plan drives robots into each other: re-plan with --separate "
            "(on a roomy scale, e.g. --length-scale 4 --time-scale 40)",
            contact_onsets,
            gap_m,
            limit,
        )
    return limit


def _check_robots(robots) -> Robots:
    if not isinstance(robots, Robots):
        raise TypeError(f"robots must be a momentctl.swarm.Robots, got {type(robots).__name__}")
    beta = check_finite_array(robots.beta, "beta", ndim=1)
    if beta.size == 0:
        raise ValueError("robots must hold at least one robot (N >= 1), got 0")
    if np.any(beta <= 0):
        raise ValueError(f"beta must be > 0 for every robot (wheel-radius factor), got min {beta.min():.4g}")
    states = check_finite_array(robots.states, "states", shape_tail=(3,), ndim=2)
    if states.shape[0] != beta.size:
        raise ValueError(f"robots.states must have shape ({beta.size}, 3), got {states.shape}")
    return Robots(states, beta)


def place_robots(
    swarm: Swarm,
    n: int,
    rng: np.random.Generator,
    *,
    scale: Scale = DEFAULT_SCALE,
    min_distance: float = ROBOT_SIZE,
    method: str = "auto",
    max_tries: int = 200,
) -> Robots:
    """Draw ``n`` physical robots from a swarm so that no two bodies overlap at t = 0.

    An i.i.d. sample of 10 points on a unit segment puts some robots into each other (the
    Burger is 0.07 pattern units long at the default scale); a real deployment places them
    apart. Beta and headings follow the swarm's laws.

    Parameters
    ----------
    swarm : Swarm
    n : int
    rng : numpy.random.Generator
    scale : Scale, default DEFAULT_SCALE
    min_distance : float, default ROBOT_SIZE (0.2 m)
        Smallest centre distance in METRES.
    method : {"auto", "stratified", "sample"}, default "auto"
        ``"stratified"`` (curve patterns only): positions at the curve parameters
        ``(i + U) / n`` for a closed curve (random rotation U) and ``(i + 0.5) / n`` for an open
        one; with monotone coupling beta follows the position. ``"sample"``: i.i.d. draws,
        redrawing any robot closer than ``min_distance`` to one already placed. ``"auto"``:
        stratified for curves, sample otherwise.
    max_tries : int, default 200
        Redraws per robot before giving up.

    Returns
    -------
    Robots
        In paper units.
    """
    from ..patterns import Circle

    if not isinstance(swarm, Swarm):
        raise TypeError(f"swarm must be a Swarm, got {type(swarm).__name__}")
    n = check_positive_int(n, "n")
    if method not in ("auto", "stratified", "sample"):
        raise ValueError(f"method must be 'auto', 'stratified' or 'sample', got {method!r}")
    d = check_positive(min_distance, "min_distance") / scale.length
    pattern = swarm.initial
    if method == "auto":
        method = "stratified" if pattern.is_curve else "sample"
    if method == "stratified":
        if not pattern.is_curve:
            raise ValueError(
                f"method='stratified' needs a curve pattern (Circle, Segment), got {type(pattern).__name__}"
            )
        closed = isinstance(pattern, Circle)
        s = ((np.arange(n) + rng.uniform()) / n) % 1.0 if closed else (np.arange(n) + 0.5) / n
        if swarm.coupling != "independent" and swarm.layout is None:
            beta = swarm.beta.ppf(s)  # functional / monotone reading on a curve: X_0 = curve(F_beta(beta))
        else:
            beta = swarm.beta.sample(n, rng)
        pos = pattern.curve(s)
        if n > 1:
            gaps = np.linalg.norm(pos[:, None] - pos[None], axis=-1)[np.triu_indices(n, 1)]
            if gaps.min() < d * (1 - 1e-9):
                raise ValueError(
                    f"{n} robots on this {type(pattern).__name__} are {gaps.min() * scale.length:.3f} m apart, "
                    f"less than min_distance={min_distance} m; use fewer robots or a larger length scale"
                )
    else:
        if swarm.coupling != "independent":
            raise ValueError(
                "method='sample' is for independent coupling; under the functional reading beta fixes the "
                "position (use method='stratified' on a curve pattern; area layouts are not placed in 3-D yet)"
            )
        pos = np.empty((n, 2))
        for i in range(n):
            for _ in range(max_tries):
                p = pattern.sample(1, rng)[0]
                if i == 0 or np.min(np.linalg.norm(pos[:i] - p, axis=1)) >= d:
                    break
            else:
                raise ValueError(
                    f"could not place robot {i + 1} of {n} at least {min_distance} m from the others in "
                    f"{max_tries} draws; the pattern is too small for {n} robots at length scale "
                    f"{scale.length} m per unit"
                )
            pos[i] = p
        beta = swarm.beta.sample(n, rng)
    theta = swarm.heading.sample(n, rng)
    return Robots(np.column_stack([pos, theta]), np.asarray(beta, dtype=float))


class TurtleBotSwarm:
    """N Burgers on a floor in MuJoCo, addressed in paper units.

    Parameters
    ----------
    robots : Robots
        Initial states (paper units) and wheel-radius factors (> 0).
    scale : Scale, default DEFAULT_SCALE
    spec : BurgerSpec, default BURGER
    timestep : float, default 0.005
        Physics step (s).
    target_points : array_like, shape (m, 2), optional
        Paper-unit points drawn as floor markers (for renders).
    robot_contacts : bool, default True
        False: robots pass through each other ("ghost" robots), all other physics unchanged.
    calibrate_tyres : bool, default True
        Compensate the soft contact's resting penetration so the rolling radius is exactly
        ``0.033 beta`` (see :meth:`_calibrate_tyres`); ``tyre_penetration`` holds the depth.

    Attributes
    ----------
    model, data : mujoco.MjModel, mujoco.MjData
    """

    def __init__(
        self,
        robots: Robots,
        *,
        scale: Scale = DEFAULT_SCALE,
        spec: BurgerSpec = BURGER,
        timestep: float = 0.005,
        target_points=None,
        robot_contacts: bool = True,
        calibrate_tyres: bool = True,
    ):
        mujoco = _mujoco()
        robots = _check_robots(robots)
        if not isinstance(scale, Scale):
            raise TypeError(f"scale must be a Scale, got {type(scale).__name__}")
        self.robots, self.scale, self.spec = robots, scale, spec
        L = scale.length
        world = robots.states.copy()
        world[:, :2] *= L
        tp = (
            None
            if target_points is None
            else check_finite_array(target_points, "target_points", shape_tail=(2,), ndim=2) * L
        )
        lo = np.min(world[:, :2], axis=0) if tp is None else np.minimum(world[:, :2].min(0), tp.min(0))
        hi = np.max(world[:, :2], axis=0) if tp is None else np.maximum(world[:, :2].max(0), tp.max(0))
        floor = float(max(20.0, 2 * np.max(np.abs(np.concatenate([lo, hi]))) + 5))
        self.xml = swarm_mjcf(
            robots.beta,
            world,
            spec=spec,
            timestep=timestep,
            floor_half_size=floor,
            target_points=tp,
            robot_contacts=robot_contacts,
        )
        self.robot_contacts = bool(robot_contacts)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m, n = self.model, self.n
        name = lambda kind, s: mujoco.mj_name2id(m, kind, s)
        J = mujoco.mjtObj.mjOBJ_JOINT
        self._qadr = np.array([m.jnt_qposadr[name(J, f"robot{i}_root")] for i in range(n)])
        self._vadr = np.array([m.jnt_dofadr[name(J, f"robot{i}_root")] for i in range(n)])
        A = mujoco.mjtObj.mjOBJ_ACTUATOR
        self._act_l = np.array([name(A, f"robot{i}_left") for i in range(n)])
        self._act_r = np.array([name(A, f"robot{i}_right") for i in range(n)])
        # geom -> robot index (-1: floor), to read robot-robot contacts
        body_robot = np.full(m.nbody, -1)
        for i in range(n):
            b = name(mujoco.mjtObj.mjOBJ_BODY, f"robot{i}")
            body_robot[b] = i
            body_robot[np.flatnonzero(m.body_parentid == b)] = i
        self._geom_robot = body_robot[m.geom_bodyid]
        self.tyre_penetration = self._calibrate_tyres() if calibrate_tyres else 0.0
        mujoco.mj_forward(m, self.data)

    def _calibrate_tyres(self) -> float:
        """Enlarge the tyre spheres by their resting contact penetration; returns it (m).

        MuJoCo's contacts are soft: a loaded tyre sinks ~0.1 mm (5 ms step) to ~0.3 mm (10 ms)
        into the floor, which would make the rolling radius, hence every distance, 0.3-1 %
        short of ``0.033 beta``. Settling the robots once at rest and growing the tyres by the
        measured depth restores the nominal rolling radius.
        """
        mujoco = _mujoco()
        m, d = self.model, self.data
        tyres = np.array(
            [
                mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"robot{i}_{side}_tyre")
                for i in range(self.n)
                for side in ("left", "right")
            ]
        )
        mujoco.mj_step(m, d, nstep=max(1, int(round(0.3 / m.opt.timestep))))
        g = np.asarray(d.contact.geom[: d.ncon])
        dist = np.asarray(d.contact.dist[: d.ncon])
        on = np.isin(g, tyres).any(axis=1)
        depth = float(max(0.0, -np.median(dist[on]))) if on.any() else 0.0
        m.geom_size[tyres, 0] += depth
        m.geom_rbound[tyres] += depth
        # start with the tyres touching: lift every robot by the same amount
        m.qpos0[self._qadr + 2] += depth
        mujoco.mj_resetData(m, d)
        return depth

    @property
    def n(self) -> int:
        return self.robots.n

    @property
    def timestep(self) -> float:
        return float(self.model.opt.timestep)

    def reset(self) -> None:
        """Back to the initial states, wheels at rest."""
        mujoco = _mujoco()
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)

    def command(self, wheel_left: float, wheel_right: float) -> None:
        """Send the same wheel speeds (rad/s) to every robot (the broadcast)."""
        self.data.ctrl[self._act_l] = wheel_left
        self.data.ctrl[self._act_r] = wheel_right

    def advance(self, n_steps: int) -> None:
        """Integrate ``n_steps`` physics steps under the current command."""
        _mujoco().mj_step(self.model, self.data, nstep=int(n_steps))

    def _quat(self, qpos) -> np.ndarray:
        return qpos[self._qadr[:, None] + np.arange(3, 7)]

    def states(self) -> np.ndarray:
        """Current ``[x, y, yaw]`` in paper units, yaw in (-pi, pi]; shape (n, 3)."""
        q = self.data.qpos
        xy = q[self._qadr[:, None] + np.arange(2)] / self.scale.length
        w, x, y, z = self._quat(q).T
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return np.column_stack([xy, yaw])

    def uprightness(self) -> np.ndarray:
        """z-component of each robot's up axis (1 = upright, < 0.87 = tilted past 30 deg); shape (n,)."""
        w, x, y, z = self._quat(self.data.qpos).T
        return 1 - 2 * (x * x + y * y)

    def contact_pairs(self) -> np.ndarray:
        """Robot pairs ``i < j`` in physical contact now, as keys ``i * n + j``; shape (k,)."""
        d = self.data
        if d.ncon == 0:
            return np.empty(0, dtype=np.int64)
        g = np.asarray(d.contact.geom[: d.ncon])
        ri = self._geom_robot[g]
        ok = (ri[:, 0] >= 0) & (ri[:, 1] >= 0) & (ri[:, 0] != ri[:, 1])
        a, b = np.sort(ri[ok], axis=1).T
        return np.unique(a.astype(np.int64) * self.n + b)

    def pose_data(self, states):
        """A fresh MjData with the robots posed at ``states`` (paper units, (n, 3)), for rendering."""
        mujoco = _mujoco()
        states = check_finite_array(states, "states", shape_tail=(3,), ndim=2)
        if states.shape[0] != self.n:
            raise ValueError(f"states must have shape ({self.n}, 3), got {states.shape}")
        d = mujoco.MjData(self.model)
        q = d.qpos
        q[self._qadr] = states[:, 0] * self.scale.length
        q[self._qadr + 1] = states[:, 1] * self.scale.length
        q[self._qadr + 2] = self.model.qpos0[self._qadr + 2]
        q[self._qadr[:, None] + np.arange(3, 7)] = np.column_stack(
            [np.cos(states[:, 2] / 2), np.zeros(self.n), np.zeros(self.n), np.sin(states[:, 2] / 2)]
        )
        mujoco.mj_forward(self.model, d)
        return d


@dataclass(frozen=True)
class Sim3DResult:
    """A physics run.

    Attributes
    ----------
    trajectory : ndarray, shape (N + 1, n, 3)
        ``[x, y, theta]`` of every robot at the control grid times, paper units, theta unwrapped.
    requested : ControlSignal
        The controls asked for (paper units; closed loop: after the task's bounds).
    applied : ControlSignal
        The controls the robots executed after the Burger's limits (paper units).
    saturated : ndarray of bool, shape (N,)
        Intervals where a limit was hit.
    robots : Robots
        Initial states and beta (paper units).
    scale : Scale
    tracked : ndarray of int or None
        Robots a closed-loop policy observed.
    contact_onsets : int
        Robot pairs coming into physical contact (checked at every control time).
    tipped : ndarray of bool, shape (n,)
        Robots tilted past 30 degrees at any control time.
    wall_time : float
        Seconds spent simulating (excluding model build).
    physics_steps : int
    """

    trajectory: np.ndarray
    requested: ControlSignal
    applied: ControlSignal
    saturated: np.ndarray
    robots: Robots
    scale: Scale
    tracked: np.ndarray | None = None
    contact_onsets: int = 0
    tipped: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    wall_time: float = 0.0
    physics_steps: int = 0

    @property
    def n_saturated(self) -> int:
        """Number of control intervals where the Burger's limits saturated the command."""
        return int(np.count_nonzero(self.saturated))

    @property
    def robot_seconds(self) -> float:
        """Simulated duration on the robots (s)."""
        return self.applied.duration * self.scale.time

    @property
    def real_time_factor(self) -> float:
        """Simulated robot seconds per wall-clock second."""
        return self.robot_seconds / self.wall_time if self.wall_time > 0 else float("inf")

    def save(self, path) -> Path:
        """Write the run as versioned JSON (atomically)."""
        return write_json(
            path,
            _FORMAT,
            _VERSION,
            {
                "description": "physics run of TurtleBot3 Burgers (MuJoCo); trajectory (N+1, n, 3) [x, y, theta] in paper "
                "units at the control grid times; controls in paper units",
                "scale": {"length_m_per_unit": self.scale.length, "time_s_per_unit": self.scale.time},
                "times": self.applied.times.tolist(),
                "trajectory": self.trajectory.tolist(),
                "beta": self.robots.beta.tolist(),
                "requested_u": self.requested.u.tolist(),
                "requested_v": self.requested.v.tolist(),
                "applied_u": self.applied.u.tolist(),
                "applied_v": self.applied.v.tolist(),
                "saturated": self.saturated.astype(int).tolist(),
                "tracked": None if self.tracked is None else self.tracked.tolist(),
                "contact_onsets": self.contact_onsets,
                "tipped": self.tipped.astype(int).tolist(),
                "wall_time": self.wall_time,
                "physics_steps": self.physics_steps,
                "metadata": dict(self.requested.metadata),
            },
        )

    @classmethod
    def load(cls, path) -> Sim3DResult:
        doc = read_json(path, _FORMAT, _VERSION)
        traj = np.array(doc["trajectory"], dtype=float)
        times = np.array(doc["times"])
        return cls(
            traj,
            ControlSignal(times, np.array(doc["requested_u"]), np.array(doc["requested_v"]), doc.get("metadata") or {}),
            ControlSignal(times, np.array(doc["applied_u"]), np.array(doc["applied_v"])),
            np.array(doc["saturated"], dtype=bool),
            Robots(traj[0].copy(), np.array(doc["beta"], dtype=float)),
            Scale(doc["scale"]["length_m_per_unit"], doc["scale"]["time_s_per_unit"]),
            None if doc["tracked"] is None else np.array(doc["tracked"], dtype=int),
            int(doc["contact_onsets"]),
            np.array(doc["tipped"], dtype=bool),
            float(doc["wall_time"]),
            int(doc["physics_steps"]),
        )


def _substeps(times: np.ndarray, scale: Scale, max_timestep: float) -> tuple[float, np.ndarray]:
    """Physics step and steps per interval so that every control interval is a whole number of steps."""
    dt = np.diff(times) * scale.time
    n0 = int(np.ceil(dt[0] / max_timestep - 1e-9))
    h = dt[0] / n0
    k = np.rint(dt / h).astype(int)
    if np.any(k < 1) or np.any(np.abs(k * h - dt) > 1e-6 * dt):
        raise ValueError(
            "the control grid must be uniform (every interval a whole number of physics steps); "
            "resample the signal with ControlSignal.resample onto a uniform grid"
        )
    return h, k


def _run(
    sim: TurtleBotSwarm,
    times: np.ndarray,
    decide,
    *,
    saturate: bool,
    substeps: np.ndarray,
    progress: bool,
    metadata: dict,
    robots: Robots | None = None,
    gain: np.ndarray | None = None,
) -> Sim3DResult:
    """Shared loop: ``decide(l, t, states) -> (u, v)`` in paper units, then the firmware, then physics.

    ``gain`` (n,): each robot's command is scaled by its own factor before the firmware's limits
    (``--emulate-beta``: identical robots driven as if their wheels were ``beta`` times larger);
    ``robots`` is what the result reports (the emulated beta), ``sim.robots`` what MuJoCo models.
    """
    scale, spec = sim.scale, sim.spec
    robots = sim.robots if robots is None else robots
    N, n = times.size - 1, sim.n
    traj = np.empty((N + 1, n, 3))
    traj[0] = sim.robots.states
    req = np.empty((N, 2))
    app = np.empty((N, 2))
    sat = np.zeros(N, dtype=bool)
    tipped = np.zeros(n, dtype=bool)
    prev_pairs = sim.contact_pairs()
    onsets = 0
    it = range(N)
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(it, desc="sim3d", unit="step", leave=False)
    t0 = _time.perf_counter()
    for l in it:
        u, v = decide(l, float(times[l]), traj[l])
        req[l] = u, v
        ur, vr = scale.to_robot(u, v)
        where = f"step {l} (t={times[l]:.4g})"
        if gain is None:
            cmd = robot_command(ur, vr, spec, saturate=saturate, where=where)
            sat[l] = cmd.saturated
            app[l] = scale.to_paper(cmd.u, cmd.v)
            sim.command(cmd.wheel_left, cmd.wheel_right)
        else:
            # per-robot commands: what a robot of factor beta would do under the broadcast, unless saturated
            _, _, wl, wr, over = robot_commands(gain * ur, gain * vr, spec, saturate=saturate, where=where)
            sat[l] = bool(over.any())
            app[l] = u, v
            sim.command(wl, wr)
        sim.advance(substeps[l])
        s = sim.states()
        # unwrap the heading against the previous sample (|turn per interval| << pi)
        s[:, 2] = traj[l, :, 2] + (s[:, 2] - traj[l, :, 2] + np.pi) % (2 * np.pi) - np.pi
        traj[l + 1] = s
        tipped |= sim.uprightness() < np.cos(np.pi / 6)
        pairs = sim.contact_pairs()
        onsets += int(pairs.size - np.count_nonzero(np.isin(pairs, prev_pairs, assume_unique=True)))
        prev_pairs = pairs
    wall = _time.perf_counter() - t0
    if not np.all(np.isfinite(traj)):
        raise RuntimeError("the physics diverged (non-finite state); try a smaller timestep")
    meta = dict(metadata)
    meta.update(scale_length=scale.length, scale_time=scale.time, saturated_steps=int(sat.sum()))
    return Sim3DResult(
        traj,
        ControlSignal(times, req[:, 0], req[:, 1], meta),
        ControlSignal(times, app[:, 0], app[:, 1]),
        sat,
        robots,
        scale,
        None,
        onsets,
        tipped,
        wall,
        int(np.sum(substeps)),
    )


def _physical(robots: Robots, emulate_beta: bool) -> tuple[Robots, np.ndarray | None]:
    """The robots MuJoCo models and the per-robot command gain: with ``emulate_beta`` identical
    Burgers (nominal wheels) whose commands are scaled by their beta; otherwise wheels of radius
    ``0.033 beta`` and one broadcast."""
    if not emulate_beta:
        return robots, None
    return Robots(robots.states, np.ones(robots.n)), np.asarray(robots.beta, dtype=float)


def replay(
    robots: Robots,
    signal: ControlSignal,
    *,
    scale: Scale = DEFAULT_SCALE,
    spec: BurgerSpec = BURGER,
    saturate: bool = True,
    max_timestep: float = 0.005,
    target_points=None,
    robot_contacts: bool = True,
    progress: bool = False,
    emulate_beta: bool = False,
) -> Sim3DResult:
    """Replay a broadcast :class:`ControlSignal` open loop on physical Burgers.

    Parameters
    ----------
    robots : Robots
        Initial states (paper units) and beta (> 0), n >= 1.
    signal : ControlSignal
        Paper-unit controls on a uniform grid.
    scale : Scale, default DEFAULT_SCALE (2 m, 20 s per unit)
    spec : BurgerSpec, default BURGER
    saturate : bool, default True
        Saturate commands beyond the Burger's limits (counted in ``n_saturated``); if False,
        such a signal raises ValueError before anything runs.
    max_timestep : float, default 0.005
        Largest physics step (s); the step used divides the control interval.
    target_points : array_like (m, 2), optional
        Paper-unit target samples drawn as floor markers.
    robot_contacts : bool, default True
        False: robots pass through each other (isolates the effect of collisions).
    progress : bool, default False
        tqdm bar.
    emulate_beta : bool, default False
        Identical Burgers (nominal wheels), robot ``i``'s command scaled by ``beta_i`` before the
        firmware's limits (what ``export-ros2 --emulate-beta`` sends): the heterogeneity of eq. (1)
        on a lab's identical robots. ``saturated`` then marks steps where any robot hit a limit.

    Returns
    -------
    Sim3DResult
    """
    robots = _check_robots(robots)
    if not isinstance(signal, ControlSignal):
        raise TypeError(f"signal must be a ControlSignal, got {type(signal).__name__}")
    body, gain = _physical(robots, emulate_beta)
    if not saturate:  # fail before building anything
        g = np.ones(1) if gain is None else gain
        for l, (u, v) in enumerate(zip(*scale.to_robot(signal.u, signal.v))):  # over time steps, not robots
            robot_commands(g * u, g * v, spec, saturate=False, where=f"step {l} (t={signal.times[l]:.4g})")
    h, k = _substeps(signal.times, scale, check_positive(max_timestep, "max_timestep"))
    sim = TurtleBotSwarm(
        body, scale=scale, spec=spec, timestep=h, target_points=target_points, robot_contacts=robot_contacts
    )
    return _run(
        sim,
        signal.times,
        lambda l, t, s: (signal.u[l], signal.v[l]),
        saturate=saturate,
        substeps=k,
        progress=progress,
        metadata={
            **signal.metadata,
            "mode": "open-loop replay",
            "robot_contacts": bool(robot_contacts),
            "emulate_beta": bool(emulate_beta),
        },
        robots=robots,
        gain=gain,
    )


def run_policy(
    task,
    robots: Robots,
    policy: Policy | ControlSignal,
    rng: np.random.Generator,
    *,
    n_tracked: int = 30,
    measurement_noise: float = 0.0,
    scale: Scale = DEFAULT_SCALE,
    spec: BurgerSpec = BURGER,
    saturate: bool = True,
    max_timestep: float = 0.005,
    target_points=None,
    robot_contacts: bool = True,
    progress: bool = False,
    emulate_beta: bool = False,
) -> Sim3DResult:
    """Run a closed-loop :class:`~momentctl.controllers.Policy` that observes robots in the physics.

    Mirrors :func:`momentctl.controllers.run_closed_loop`: ``n_tracked`` robots are drawn once
    (all of them when fewer exist), the policy gets their measured positions in paper units,
    its output is clipped to the task's bounds, then the Burger's limits apply.

    Parameters
    ----------
    task : Task
        Grid (``tau``, ``T``) and bounds.
    robots : Robots
    policy : Policy or ControlSignal
    rng : numpy.random.Generator
        Draws the tracked set and the measurement noise.
    n_tracked : int, default 30
    measurement_noise : float, default 0
        Std of Gaussian noise on observed positions (paper units).
    scale, spec, saturate, max_timestep, target_points, robot_contacts, progress, emulate_beta
        As in :func:`replay`.

    Returns
    -------
    Sim3DResult
    """
    robots = _check_robots(robots)
    if isinstance(policy, ControlSignal):
        policy = OpenLoopPolicy(policy)
    if not isinstance(policy, Policy):
        raise TypeError(f"policy must be a ControlSignal or implement reset/act, got {type(policy).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if not (np.isfinite(measurement_noise) and measurement_noise >= 0):
        raise ValueError(f"measurement_noise must be a finite number >= 0, got {measurement_noise}")
    n = robots.n
    tracked = np.sort(rng.choice(n, min(check_positive_int(n_tracked, "n_tracked"), n), replace=False))
    times = task.times
    h, k = _substeps(times, scale, check_positive(max_timestep, "max_timestep"))
    body, gain = _physical(robots, emulate_beta)
    sim = TurtleBotSwarm(
        body, scale=scale, spec=spec, timestep=h, target_points=target_points, robot_contacts=robot_contacts
    )
    policy.reset(task, rng)

    def decide(l, t, states):
        obs = states[tracked, :2]
        if measurement_noise > 0:
            obs = obs + measurement_noise * rng.standard_normal(obs.shape)
        u, v = policy.act(l, t, obs)
        u, v = float(u), float(v)
        if not (np.isfinite(u) and np.isfinite(v)):
            raise ValueError(f"policy returned a non-finite input at step {l}: u={u}, v={v}")
        return float(np.clip(u, -task.u_max, task.u_max)), float(np.clip(v, -task.v_max, task.v_max))

    res = _run(
        sim,
        times,
        decide,
        saturate=saturate,
        substeps=k,
        progress=progress,
        metadata={
            "mode": "closed loop",
            "policy": type(policy).__name__,
            "task": task.name,
            "robot_contacts": bool(robot_contacts),
            "emulate_beta": bool(emulate_beta),
        },
        robots=robots,
        gain=gain,
    )
    return Sim3DResult(
        res.trajectory,
        res.requested,
        res.applied,
        res.saturated,
        res.robots,
        res.scale,
        tracked,
        res.contact_onsets,
        res.tipped,
        res.wall_time,
        res.physics_steps,
    )


@dataclass(frozen=True)
class Deviation:
    """Physics vs the kinematic model of eq. (1) for the same robots and the same applied controls.

    Attributes
    ----------
    rms_final : float
        RMS over robots of the final position gap (paper units); ``rms_final_m`` in metres.
    max_final : float
        Largest final position gap (paper units).
    heading_rms : float
        RMS final heading gap (rad).
    rkhs_physics, rkhs_kinematic : float
        ``||m_hat(T) - m_F||_H^2`` of the final positions at the task's order.
    rkhs_initial : float
        The same at t = 0 (both start there).
    w2_physics, w2_kinematic : W2Result
        W2 of the final positions to the target, with the sampling floor of n robots, both
        means over the same target draws.
    collisions_physics, collisions_kinematic : CollisionCount
        Centre-distance contact onsets at ``d_min = ROBOT_SIZE / L``.
    contact_onsets : int
        Physical body contacts in the physics run.
    n_saturated : int
    kinematic_trajectory : ndarray, shape (N + 1, n, 3)
        The kinematic run the physics was compared with.
    """

    rms_final: float
    rms_final_m: float
    max_final: float
    heading_rms: float
    rkhs_physics: float
    rkhs_kinematic: float
    rkhs_initial: float
    w2_physics: object
    w2_kinematic: object
    collisions_physics: object
    collisions_kinematic: object
    contact_onsets: int
    n_saturated: int
    kinematic_trajectory: np.ndarray = field(repr=False, default=None)

    def as_dict(self) -> dict:
        return {
            "final_rms_gap": self.rms_final,
            "final_rms_gap_m": self.rms_final_m,
            "final_max_gap": self.max_final,
            "final_heading_rms": self.heading_rms,
            "rkhs_initial": self.rkhs_initial,
            "rkhs_physics": self.rkhs_physics,
            "rkhs_kinematic": self.rkhs_kinematic,
            "w2_physics": self.w2_physics.value,
            "w2_kinematic": self.w2_kinematic.value,
            "w2_floor": self.w2_physics.floor,
            "collisions_physics": self.collisions_physics.count,
            "collisions_kinematic": self.collisions_kinematic.count,
            "contact_onsets_physics": self.contact_onsets,
            "saturated_steps": self.n_saturated,
        }


def _w2_mean(points, target, seeds, n):
    from ..metrics import W2Result, wasserstein2

    rs = [wasserstein2(points, target, np.random.default_rng(s), n=n) for s in seeds]
    return W2Result(float(np.mean([r.value for r in rs])), float(np.mean([r.floor for r in rs])), rs[0].n)


def compare_kinematic(
    result: Sim3DResult, task, rng: np.random.Generator, *, n_w2: int = 2000, w2_draws: int = 20, policy=None
) -> Deviation:
    """Run the same robots (beta, initial states) through :func:`momentctl.simulate.simulate`
    under the controls the physics applied, and score both runs.

    Parameters
    ----------
    result : Sim3DResult
    task : Task
        Target pattern and moment order.
    rng : numpy.random.Generator
        Seeds the W2 target samples; both runs are scored against the SAME target draws.
    n_w2 : int, default 2000
        W2 subsample cap (n robots are fewer, so n is used).
    w2_draws : int, default 20
        W2 of 10 robots against 10 target samples varies by tens of percent from draw to
        draw; the value and floor reported are means over this many target draws.
    policy : Policy, optional
        For a closed-loop run: rerun this policy closed loop on the kinematic model
        (:func:`momentctl.controllers.run_closed_loop`, same robots, as many tracked robots;
        the tracked SET is redrawn unless every robot is tracked). Default: the kinematic model
        replays the controls the physics applied, which isolates the physics from feedback.

    Returns
    -------
    Deviation
    """
    from ..metrics import count_collisions, rkhs_error
    from ..simulate import simulate

    if not isinstance(result, Sim3DResult):
        raise TypeError(f"result must be a Sim3DResult, got {type(result).__name__}")
    seeds = rng.integers(0, 2**63 - 1, size=check_positive_int(w2_draws, "w2_draws"))
    if policy is None:
        kin = simulate(result.robots.states, result.robots.beta, result.applied)
    else:
        from ..controllers import run_closed_loop

        n_tr = result.robots.n if result.tracked is None else result.tracked.size
        kin = run_closed_loop(
            task, result.robots, policy, np.random.default_rng(int(seeds[0])), n_tracked=n_tr
        ).trajectory
    phys = result.trajectory
    gap = np.linalg.norm(phys[-1, :, :2] - kin[-1, :, :2], axis=1)
    dth = (phys[-1, :, 2] - kin[-1, :, 2] + np.pi) % (2 * np.pi) - np.pi
    mF = task.target_moments()
    d_min = ROBOT_SIZE / result.scale.length
    return Deviation(
        rms_final=float(np.sqrt(np.mean(gap**2))),
        rms_final_m=float(np.sqrt(np.mean(gap**2)) * result.scale.length),
        max_final=float(gap.max()),
        heading_rms=float(np.sqrt(np.mean(dth**2))),
        rkhs_physics=float(rkhs_error(phys[-1, :, :2], mF, task.order)),
        rkhs_kinematic=float(rkhs_error(kin[-1, :, :2], mF, task.order)),
        rkhs_initial=float(rkhs_error(phys[0, :, :2], mF, task.order)),
        w2_physics=_w2_mean(phys[-1, :, :2], task.target, seeds, n_w2),
        w2_kinematic=_w2_mean(kin[-1, :, :2], task.target, seeds, n_w2),
        collisions_physics=count_collisions(phys, d_min),
        collisions_kinematic=count_collisions(kin, d_min),
        contact_onsets=result.contact_onsets,
        n_saturated=result.n_saturated,
        kinematic_trajectory=kin,
    )
