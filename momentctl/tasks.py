"""Pattern-control tasks: a swarm, a target pattern, a moment order, a horizon and bounds.

The paper's four numerical tasks (Sec. V-B) are registered under their names; each reading of
the paper's text is stated in the task's ``notes``. Every task exists under two readings of the
beta/position coupling (``get(name, reading=...)``): ``"independent"`` (default; beta drawn
independently of the initial position) and ``"functional"`` (the paper's ``X_0(beta)``: the
initial position a function of beta through the pattern's documented layout, see
:mod:`momentctl.swarm`). A user builds a task from any swarm, pattern and order with :class:`Task`,
or writes it as a task file (:mod:`momentctl.taskfile`, docs/tasks.md): :func:`load` reads one,
:meth:`Task.save` writes one, and :func:`resolve` takes either a registered name or a file, as
every command does.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from . import taskfile
from ._validation import check_order, check_positive
from .controls import uniform_grid
from .patterns import Circle, Disk, Mixture, Pattern, Rectangle, Segment
from .swarm import Swarm
from .taskfile import TaskFileError

__all__ = [
    "Task",
    "get",
    "names",
    "all_tasks",
    "register",
    "READINGS",
    "with_reading",
    "task_record",
    "from_record",
    "load",
    "resolve",
    "TaskFileError",
]

#: The two readings of the paper's beta/position coupling.
READINGS = ("independent", "functional")

_FUNCTIONAL_NOTE = (
    "Functional reading (paper Sec. II, mu_0 = (X_0)_# lambda): each robot's initial position is a function "
    "of its beta, X_0 = layout(F_beta(beta), w) with the initial pattern's documented measure-preserving "
    "layout (momentctl.patterns); the independence-based reachability bound does not apply."
)
_INDEPENDENT_NOTE = "Independent reading: beta is drawn independently of the initial position."


@dataclass(frozen=True)
class Task:
    """Everything a solver or learner needs to know about one pattern-control problem.

    Parameters
    ----------
    name : str
    swarm : Swarm
        Initial pattern, beta law, heading, coupling.
    target : Pattern
        Desired final pattern ``mu_F``.
    order : int
        Moment order ``M`` of the latent space (the RKHS truncation).
    T : float, default 10.0
        Horizon (paper: 10).
    tau : float, default 0.05
        Control / sampling interval (paper: 0.05, i.e. 200 steps).
    u_max : float, default 3.0
        Bound on ``|u|`` (angular input).
    v_max : float, default 2.0
        Bound on ``|v|`` (linear input).
    notes : str
        How the paper's description was read.
    ocp_defaults : dict, optional
        Defaults of :func:`momentctl.ocp.solve_ocp` for this task where the caller passes none
        (``"weights"`` and ``"n_starts"`` are read); measured per task and reading, see
        benchmarks/results/functional.md.
    scenarios : tuple of dict, optional
        The task's own robustness scenarios (a task file's ``[[scenarios]]``): keyword arguments
        of :class:`momentctl.compare.Scenario`, which ``compare`` adds to the nominal one.
    """

    name: str
    swarm: Swarm
    target: Pattern
    order: int
    T: float = 10.0
    tau: float = 0.05
    u_max: float = 3.0
    v_max: float = 2.0
    notes: str = ""
    ocp_defaults: dict = field(default_factory=dict, compare=False)
    scenarios: tuple = field(
        default=(), hash=False, repr=False
    )  # not in repr: run hashes (repr-based) stay those of stored runs
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self):
        if not isinstance(self.swarm, Swarm):
            raise TypeError(f"swarm must be a Swarm, got {type(self.swarm).__name__}")
        if not isinstance(self.target, Pattern):
            raise TypeError(f"target must be a Pattern, got {type(self.target).__name__}")
        check_order(self.order)
        check_positive(self.u_max, "u_max")
        check_positive(self.v_max, "v_max")
        uniform_grid(self.T, self.tau)  # validates T and tau
        object.__setattr__(self, "scenarios", tuple(dict(s) for s in self.scenarios))

    @property
    def reading(self) -> str:
        """``"functional"`` when the initial position is a function of beta (coupling functional or monotone), else ``"independent"``."""
        return "independent" if self.swarm.coupling == "independent" else "functional"

    @property
    def n_steps(self) -> int:
        return int(round(self.T / self.tau))

    @property
    def times(self) -> np.ndarray:
        """Control grid ``0, tau, ..., T``, shape (N + 1,)."""
        return uniform_grid(self.T, self.tau)

    def target_moments(self, order: int | None = None) -> np.ndarray:
        """Exact target moments at ``order`` (default the task's), shape (K,)."""
        order = self.order if order is None else check_order(order)
        key = ("target", order)
        if key not in self._cache:
            self._cache[key] = self.target.moments(order)
        return self._cache[key]

    def initial_moments(self, order: int | None = None) -> np.ndarray:
        """Exact moments of the initial pattern, shape (K,) (monotone coupling: same pattern)."""
        order = self.order if order is None else check_order(order)
        return self.swarm.initial.moments(order)

    def with_(self, **changes) -> Task:
        """A copy with some fields changed (e.g. ``task.with_(order=8)``)."""
        return replace(self, _cache={}, **changes)

    @property
    def digest(self) -> str:
        """16 hex digits of the SHA-256 of the physical task (name, initial pattern, beta and heading laws, target,
        grid and bounds): what a control file records to be refused for another task
        (:func:`momentctl.controls.check_grid`). The reading and the order are left out: one
        control sequence drives the same robots under either reading, scored at any order."""
        sw = self.swarm
        key = repr((self.name, sw.initial, sw.beta, sw.heading, self.target, self.T, self.tau, self.u_max, self.v_max))
        return hashlib.sha256(key.encode()).hexdigest()[:16]

    def save(self, path: str | os.PathLike) -> Path:
        """Write the task as a task file (atomically); :func:`load` reads back an equal task.

        ``file`` keys (images, point clouds read from files) are written relative to the new
        file's folder. Raises :class:`TaskFileError` for a pattern, law or layout that a task
        file cannot express (checked by reading the text back before anything is written).
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)  # relative file keys are checked from it
        text = taskfile.dumps(self, path.parent)
        if _from_fields(taskfile.parse(text, path.parent, str(path))) != self:
            raise TaskFileError(
                f"{path}: task {self.name!r} cannot be written exactly as a task file (a user's own "
                "functional layout or pattern subclass?); build it in Python instead"
            )
        return taskfile.write(path, text)


_REGISTRY: dict[str, Task] = {}


def register(task: Task) -> Task:
    """Make ``task`` available through :func:`get` under ``task.name``."""
    if not isinstance(task, Task):
        raise TypeError(f"task must be a Task, got {type(task).__name__}")
    _REGISTRY[task.name] = task
    return task


def with_reading(task: Task, reading: Literal["independent", "functional"]) -> Task:
    """``task`` under the given reading of the beta/position coupling (same pattern, beta law, heading).

    A task already under ``reading`` is returned unchanged; switching rewrites the coupling and
    replaces the reading sentence of the notes.
    """
    if reading not in READINGS:
        raise ValueError(f"reading must be one of {READINGS}, got {reading!r}")
    if not isinstance(task, Task):
        raise TypeError(f"task must be a Task, got {type(task).__name__}")
    if task.reading == reading:
        return task
    # The reading sentence (and anything it added) ends the notes: cut it off before adding the other.
    base = task.notes.split(_FUNCTIONAL_NOTE)[0].replace(_INDEPENDENT_NOTE, "").rstrip()
    note = _FUNCTIONAL_NOTE if reading == "functional" else _INDEPENDENT_NOTE
    layout = None
    if reading == "functional":
        layout, extra = _isotropic_layout(task)
        note = note + extra
    swarm = replace(task.swarm, coupling=reading, layout=layout)
    defaults = dict(_OCP_DEFAULTS.get((task.name, reading), {})) if _REGISTRY.get(task.name) is not None else {}
    return task.with_(swarm=swarm, notes=(base + " " + note).strip(), ocp_defaults=defaults)


#: solve_ocp defaults per (registered task, reading), measured (benchmarks/results/functional.md):
#: under the functional reading line-to-rectangle's curve must fold through the thin rectangle,
#: which a smaller effort weight allows (W2 0.143 at 1e-4, 0.130 at 1e-5 on 10^4 fresh robots).
#: Functional line-to-cluster: the default guess stalls (300 IPOPT iterations) and single perturbed
#: starts land in a local minimum at objective 0.234 on 2 of 3 seeds (W2 ~0.54); 5 starts reached
#: 0.0058 / 0.0033 / 0.0038 on seeds 0 / 1 / 2 (benchmarks/results/functional.md).
_OCP_DEFAULTS: dict[tuple[str, str], dict] = {
    ("line-to-rectangle", "functional"): {"weights": {"effort": 1e-5}},
    ("line-to-cluster", "functional"): {"n_starts": 5},
}


def _isotropic_layout(task: Task):
    """An isotropic initial Disk has no principal axis of its own: its layout axis is taken along
    the target's principal axis (measured: cluster-to-two-clusters W2 0.163 with chords along x,
    0.100 along the target's diagonal; benchmarks/results/functional.md)."""
    init = task.swarm.initial
    if not isinstance(init, Disk):
        return None, ""
    vals, vecs = np.linalg.eigh(task.target.covariance())
    if np.isclose(vals[1], vals[0], rtol=1e-9, atol=1e-15):
        return None, ""
    e = vecs[:, 1] if vecs[0, 1] >= 0 else -vecs[:, 1]
    angle = float(np.arctan2(e[1], e[0]))
    if abs(angle) < 1e-12:
        return None, ""
    return init.rotated_layout(angle), (
        f" The initial disk is isotropic, so its layout axis (along which beta orders the robots) "
        f"is taken along the target's principal axis, {np.degrees(angle):.0f} deg from x."
    )


def get(name: str, reading: Literal["independent", "functional"] | None = None) -> Task:
    """The registered task called ``name`` (see :func:`names`) under ``reading``.

    Parameters
    ----------
    name : str or Task
        A registered name; a Task passes through (converted when ``reading`` is given).
    reading : {"independent", "functional"}, optional
        Reading of the beta/position coupling; default ``"independent"`` for a name (the
        registered tasks), the task's own for a Task.
    """
    if reading is not None and reading not in READINGS:
        raise ValueError(f"reading must be one of {READINGS}, got {reading!r}")
    if isinstance(name, Task):
        return name if reading is None else with_reading(name, reading)
    try:
        task = _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(names())}") from None
    return with_reading(task, reading or "independent")


_RECORD_FIELDS = ("order", "T", "tau", "u_max", "v_max")


def task_record(task: Task) -> dict:
    """What a saved controller stores of its task: the registered name, the reading and the grid/bounds/order.

    :func:`from_record` rebuilds the task from it (the patterns come from the registry).
    """
    return {"name": task.name, "reading": task.reading, **{k: getattr(task, k) for k in _RECORD_FIELDS}}


def from_record(record: dict, source: object = "the file") -> Task:
    """The task a :func:`task_record` describes: the registered task under its reading, with the stored
    order, horizon, step and bounds. Records written before the reading was stored are independent.

    Raises ValueError naming ``source`` when the name is not registered.
    """
    try:
        base = get(record["name"], reading=record.get("reading", "independent"))
    except ValueError:
        raise ValueError(
            f"{source}: task {record['name']!r} (reading {record.get('reading', 'independent')!r}) is not "
            "registered; pass task="
        ) from None
    changes = {k: record[k] for k in _RECORD_FIELDS if getattr(base, k) != record[k]}
    return base.with_(**changes) if changes else base


def _from_fields(f: dict) -> Task:
    """The task of :func:`momentctl.taskfile.parse`'s fields (under the file's reading)."""
    swarm = Swarm(f["initial"], beta=f["beta"], heading=f["heading"])
    task = Task(
        f["name"],
        swarm,
        f["target"],
        f["order"],
        T=f["T"],
        tau=f["tau"],
        u_max=f["u_max"],
        v_max=f["v_max"],
        notes=f["notes"],
        scenarios=f["scenarios"],
    )
    # The functional reading's sentence is (re)written by with_reading, so saved notes read back the same.
    return with_reading(task, f["reading"])


def load(path: str | os.PathLike) -> Task:
    """The task of a task file (:mod:`momentctl.taskfile`; format key by key in docs/tasks.md).

    Raises
    ------
    TaskFileError
        A ValueError whose message is one line naming the file and the key path.
    """
    f = taskfile.read(path)
    try:
        return _from_fields(f)
    except (TypeError, ValueError) as exc:  # a check across keys (e.g. a functional layout) made by Task / Swarm
        raise TaskFileError(f"{path}: {' '.join(str(exc).split())}") from None


def resolve(spec: str | os.PathLike | Task, reading: Literal["independent", "functional"] | None = None) -> Task:
    """The task a user names: a registered name, a path to a ``.toml`` task file, or a Task.

    Parameters
    ----------
    spec : str, path-like or Task
    reading : {"independent", "functional"}, optional
        Reading of the beta/position coupling; default: a registered name's ``"independent"``,
        a file's own ``reading`` key, a Task's own.

    Raises
    ------
    ValueError
        An unknown name (the message lists the registered ones); :class:`TaskFileError` for a bad file.
    """
    if reading is not None and reading not in READINGS:
        raise ValueError(f"reading must be one of {READINGS}, got {reading!r}")
    if isinstance(spec, Task):
        return get(spec, reading)
    if not isinstance(spec, (str, os.PathLike)):
        raise TypeError(f"task must be a registered name, a task file path or a Task, got {type(spec).__name__}")
    text = os.fspath(spec)
    if text in _REGISTRY:
        return get(text, reading)
    if text.endswith(".toml") or Path(text).is_file():
        if not Path(text).is_file():
            raise TaskFileError(f"{text}: no such task file")
        task = load(text)
        return task if reading is None else with_reading(task, reading)
    raise ValueError(
        f"unknown task {text!r}: use a registered name ({', '.join(names())}) or a path to a .toml task file "
        "(momentctl tasks new NAME --out FILE writes one)"
    )


def names() -> list[str]:
    """Names of the registered tasks, paper tasks first."""
    return list(_REGISTRY)


def all_tasks() -> list[Task]:
    """Every registered task, in registration order (the paper's four first)."""
    return list(_REGISTRY.values())


register(
    Task(
        "circle-to-circle",
        Swarm(Circle((-1.0, 1.0), 1.0)),
        Circle((0.0, 1.0), 1.0),
        order=4,
        notes="Sec. V-B.1: uniform on the unit circle at (-1, 1) -> unit circle at (0, 1); moments up to order 4. "
        + _INDEPENDENT_NOTE,
    )
)
register(
    Task(
        "line-to-cluster",
        Swarm(Segment((-2.0, 1.0), (-1.0, 1.0))),
        Disk((1.0, 1.0), 1.0),
        order=6,
        notes="Sec. V-B.2: uniform on {-2 <= x <= -1, y = 1} -> uniform on the unit disk at (1, 1); order 6. "
        + _INDEPENDENT_NOTE,
    )
)
register(
    Task(
        "cluster-to-two-clusters",
        Swarm(Disk((0.0, -2.0), 1.0)),
        Mixture((Disk((-0.5, 0.5), 1.0), Disk((0.5, 1.5), 1.0)), (0.5, 0.5)),
        order=4,
        notes="Sec. V-B.3: unit disk at (0, -2) -> the paper's 'uniform distribution on the disjoint union' of the unit "
        "disks at (-0.5, 0.5) and (0.5, 1.5). These disks overlap as sets (centre distance sqrt(2) < 2), so the union "
        "is not disjoint; read as the 50/50 mixture of the two uniform disks (the overlap has double density). Order 4. "
        + _INDEPENDENT_NOTE,
    )
)
register(
    Task(
        "line-to-rectangle",
        Swarm(Segment((-1.2, -1.0), (1.8, -1.0))),
        Rectangle((0.8, 0.0), (1.2, 1.5)),
        order=6,
        notes="Sec. V-B.4: segment [-1.2, 1.8] x {-1} -> the paper's garbled '[0.8, 0] x [1.2, 1.5]', read as the "
        "rectangle with corners (0.8, 0) and (1.2, 1.5), i.e. [0.8, 1.2] x [0, 1.5]. Order 6. With independent coupling "
        "and a common initial heading this target is unreachable (the x-variance would have to fall from 0.75 to 0.013); "
        "see momentctl.compare's reachability bound. " + _INDEPENDENT_NOTE,
    )
)
