"""Task files: one pattern-control problem in a versioned TOML file (format ``"momentctl.Task"``, version 1).

Read with the standard library's :mod:`tomllib`; written by :func:`dumps` (a small writer for the
few value kinds the format uses: strings, numbers, arrays and inline tables). Every key is
validated, and every problem is a :class:`TaskFileError` whose message is one line naming the file
and the key path, e.g. ``letter-T.toml: target.parts[1].upper: must be > lower in both
coordinates``. docs/tasks.md describes the format key by key.

This module turns text into the parts of a task (patterns, laws, numbers) and back;
:mod:`momentctl.tasks` builds the :class:`~momentctl.tasks.Task` from them (``tasks.load``,
``tasks.resolve``, ``Task.save``).
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # the same parser, before it joined the standard library
    import tomli as tomllib

from ._io import atomic_open
from ._validation import MAX_ORDER
from .distributions import Discrete, Fixed, ScalarLaw, ScaledBeta, TruncatedNormal, Uniform
from .patterns import (
    IMAGE_DENSITIES,
    Circle,
    Disk,
    Empirical,
    Image,
    Mixture,
    Pattern,
    Polygon,
    Rectangle,
    Segment,
    Text,
    Union,
)

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "TaskFileError",
    "read",
    "parse",
    "parse_law",
    "dumps",
    "write",
    "template",
    "SHAPES",
    "LAWS",
]

FORMAT = "momentctl.Task"
FORMAT_VERSION = 1

#: Shapes of ``[initial]`` / ``[target]`` (and of mixture / union parts), with their keys.
SHAPES = {
    "circle": ("center", "radius"),
    "segment": ("start", "end"),
    "disk": ("center", "radius"),
    "rectangle": ("lower", "upper"),
    "polygon": ("vertices",),
    "text": ("text", "center", "height"),
    "image": ("file", "pixels", "extent", "threshold", "density"),
    "points": ("file", "points"),
    "mixture": ("parts", "weights"),
    "union": ("parts",),
}
#: Laws of ``swarm.beta`` / ``swarm.heading`` / ``scenarios[i].beta``, with their keys.
LAWS = {
    "uniform": ("low", "high"),
    "truncnorm": ("mean", "std", "low", "high"),
    "beta": ("a", "b", "low", "high"),
    "fixed": ("value",),
    "discrete": ("values", "probs"),
}
_TOP = (
    "format",
    "format_version",
    "name",
    "notes",
    "T",
    "tau",
    "order",
    "reading",
    "u_max",
    "v_max",
    "swarm",
    "initial",
    "target",
    "scenarios",
)
_SCENARIO_KEYS = (
    "name",
    "beta",
    "measurement_noise",
    "actuation_noise",
    "n_tracked",
    "dropout_fraction",
    "description",
)
_READINGS = ("independent", "functional")
#: Defaults of the optional top-level keys (those of :class:`momentctl.tasks.Task`).
DEFAULTS = {"T": 10.0, "tau": 0.05, "u_max": 3.0, "v_max": 2.0, "reading": "independent", "notes": ""}


class TaskFileError(ValueError):
    """A task file that cannot be read: one line naming the file and the key path."""


# ------------------------------------------------------------------------------ reading
class _Reader:
    """Typed access to one TOML table with key paths in every message; :meth:`done` refuses unknown keys."""

    def __init__(self, table: Any, path: str, source: str):
        self.source, self.path = source, path
        if not isinstance(table, dict):
            self.fail(f"must be a table, got {_kind(table)}")
        self.table = table

    def key(self, k: str) -> str:
        return f"{self.path}.{k}" if self.path else k

    def fail(self, msg: str, key: str | None = None):
        where = self.path if key is None else self.key(key)
        raise TaskFileError(" ".join(f"{self.source}: {where}: {msg}".split()))

    def has(self, k: str) -> bool:
        return k in self.table

    def raw(self, k: str, default: Any = ...) -> Any:
        if k not in self.table:
            if default is ...:
                self.fail("missing (required)", k)
            return default
        return self.table[k]

    def number(
        self, k: str, default: Any = ..., *, positive: bool = False, lo: float | None = None, hi: float | None = None
    ) -> float:
        if k not in self.table and default is not ...:
            return default
        v = self.raw(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(f"must be a number, got {_kind(v)}", k)
        v = float(v)
        if not math.isfinite(v):
            self.fail(f"must be finite, got {v}", k)
        if positive and not v > 0:
            self.fail(f"must be > 0, got {_num(v)}", k)
        if lo is not None and v < lo:
            self.fail(f"must be >= {_num(lo)}, got {_num(v)}", k)
        if hi is not None and v > hi:
            self.fail(f"must be <= {_num(hi)}, got {_num(v)}", k)
        return v

    def integer(self, k: str, default: Any = ..., *, lo: int = 1, hi: int | None = None) -> int:
        if k not in self.table and default is not ...:
            return default
        v = self.raw(k)
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(f"must be an integer, got {_kind(v)}", k)
        if v < lo or (hi is not None and v > hi):
            self.fail(
                f"must be an integer in [{lo}, {hi}], got {v}"
                if hi is not None
                else f"must be an integer >= {lo}, got {v}",
                k,
            )
        return int(v)

    def string(self, k: str, default: Any = ..., *, choices: tuple | None = None) -> str:
        if k not in self.table and default is not ...:
            return default
        v = self.raw(k)
        if not isinstance(v, str):
            self.fail(f"must be a string, got {_kind(v)}", k)
        if choices is not None and v not in choices:
            self.fail(f"must be one of {', '.join(map(repr, choices))}, got {v!r}", k)
        return v

    def point(self, k: str, default: Any = ...) -> tuple[float, float]:
        if k not in self.table and default is not ...:
            return default
        v = self.raw(k)
        return tuple(self.numbers(v, self.key(k), length=2))

    def numbers(self, v: Any, where: str, length: int | None = None) -> list[float]:
        if not isinstance(v, list) or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
            raise TaskFileError(f"{self.source}: {where}: must be an array of numbers, got {_kind(v)}")
        if length is not None and len(v) != length:
            raise TaskFileError(f"{self.source}: {where}: must hold {length} numbers, got {len(v)}")
        if not all(math.isfinite(float(x)) for x in v):
            raise TaskFileError(f"{self.source}: {where}: must hold finite numbers")
        return [float(x) for x in v]

    def points(self, k: str, min_count: int = 1) -> np.ndarray:
        v = self.raw(k)
        if not isinstance(v, list) or len(v) < min_count:
            self.fail(
                f"must be an array of at least {min_count} points [x, y], got {_kind(v)}"
                + (f" of length {len(v)}" if isinstance(v, list) else ""),
                k,
            )
        return np.array([self.numbers(p, f"{self.key(k)}[{i}]", length=2) for i, p in enumerate(v)])

    def done(self, allowed: tuple[str, ...]) -> None:
        """Refuse the first key that is not in ``allowed`` (the table's keys)."""
        extra = [k for k in self.table if k not in allowed]
        if extra:
            self.fail(f"unknown key (allowed here: {', '.join(allowed)})", extra[0])


def _kind(v: Any) -> str:
    if isinstance(v, bool):
        return f"a boolean ({str(v).lower()})"
    if isinstance(v, (int, float)):
        return f"a number ({v})"
    if isinstance(v, str):
        return f"a string ({v!r})"
    if isinstance(v, list):
        return "an array"
    if isinstance(v, dict):
        return "a table"
    return type(v).__name__


def _num(v: float) -> str:
    return f"{v:g}"


def _law(v: Any, where: str, source: str, *, number_ok: bool = True) -> ScalarLaw:
    """A law from a number (a fixed value) or a table ``{ law = ..., ... }``."""
    if number_ok and not isinstance(v, bool) and isinstance(v, (int, float)):
        if not math.isfinite(float(v)):
            raise TaskFileError(f"{source}: {where}: must be finite, got {v}")
        return Fixed(float(v))
    r = _Reader(v, where, source)
    kind = r.string("law", choices=tuple(LAWS))
    if kind == "uniform":
        lo, hi = r.number("low"), r.number("high")
        if not hi >= lo:
            r.fail(f"must be >= low ({_num(lo)}), got {_num(hi)}", "high")
        law = Uniform(lo, hi)
    elif kind == "truncnorm":
        mean, std, lo, hi = r.number("mean"), r.number("std", positive=True), r.number("low"), r.number("high")
        if not hi > lo:
            r.fail(f"must be > low ({_num(lo)}), got {_num(hi)}", "high")
        law = TruncatedNormal(mean, std, lo, hi)
    elif kind == "beta":
        a, b, lo, hi = r.number("a", positive=True), r.number("b", positive=True), r.number("low"), r.number("high")
        if not hi > lo:
            r.fail(f"must be > low ({_num(lo)}), got {_num(hi)}", "high")
        law = ScaledBeta(a, b, lo, hi)
    elif kind == "fixed":
        law = Fixed(r.number("value"))
    else:
        values = r.numbers(r.raw("values"), r.key("values"))
        if not values:
            r.fail("must hold at least one value", "values")
        probs = r.raw("probs", None)
        if probs is not None:
            probs = r.numbers(probs, r.key("probs"), length=len(values))
            if any(p < 0 for p in probs) or not math.isclose(sum(probs), 1.0, rel_tol=0.0, abs_tol=1e-12):
                r.fail(f"must be {len(values)} non-negative numbers summing to 1", "probs")
        law = Discrete(tuple(values), None if probs is None else tuple(probs))
    r.done(("law", *LAWS[kind]))
    return law


def parse_law(text: str, where: str = "law") -> ScalarLaw:
    """A law from a command-line word ``KIND:P1:P2...`` in the order of :data:`LAWS`
    (``uniform:0.7:1.3``, ``truncnorm:1.1:0.08:0.8:1.2``, ``beta:2:5:0.8:1.2``, ``fixed:1``; a bare number is fixed).

    Raises TaskFileError naming ``where``.
    """
    kind, *vals = str(text).strip().split(":")
    try:
        nums = [float(v) for v in vals]
        if not vals:
            return Fixed(float(kind))
    except ValueError:
        raise TaskFileError(f"{where}: {text!r} is not KIND:NUMBER:... (e.g. uniform:0.7:1.3)") from None
    if kind not in LAWS or kind == "discrete":
        raise TaskFileError(f"{where}: law must be one of uniform, truncnorm, beta, fixed; got {kind!r}")
    keys = LAWS[kind]
    if len(nums) != len(keys):
        raise TaskFileError(f"{where}: {kind} takes {len(keys)} numbers ({':'.join(keys)}), got {len(nums)}")
    return _law({"law": kind, **dict(zip(keys, nums))}, "", where)


def _file(r: _Reader, k: str, folder: Path) -> Path:
    name = r.string(k)
    p = Path(name)
    p = p if p.is_absolute() else folder / p
    if not p.is_file():
        r.fail(f"no such file {name!r} (relative paths are taken from the task file's folder)", k)
    return p.resolve()  # the pattern remembers where it came from, whatever the working folder is later


def _shape(v: Any, where: str, source: str, folder: Path) -> Pattern:
    """A pattern from a shape table (see :data:`SHAPES`)."""
    r = _Reader(v, where, source)
    kind = r.string("shape", choices=tuple(SHAPES))
    try:
        pattern = _build_shape(r, kind, where, source, folder)
    except TaskFileError:
        raise
    except (TypeError, ValueError, OSError) as exc:  # a constructor's own check (e.g. a self-crossing polygon)
        r.fail(str(exc))
    r.done(("shape", *SHAPES[kind]))
    return pattern


def _build_shape(r: _Reader, kind: str, where: str, source: str, folder: Path) -> Pattern:
    if kind in ("circle", "disk"):
        center, radius = r.point("center"), r.number("radius", positive=True)
        return (Circle if kind == "circle" else Disk)(center, radius)
    if kind == "segment":
        a, b = r.point("start"), r.point("end")
        if a == b:
            r.fail("must differ from start (a segment of zero length)", "end")
        return Segment(a, b)
    if kind == "rectangle":
        lo, hi = r.point("lower"), r.point("upper")
        if not (hi[0] > lo[0] and hi[1] > lo[1]):
            r.fail(f"must be > lower in both coordinates, got lower = {list(lo)}, upper = {list(hi)}", "upper")
        return Rectangle(lo, hi)
    if kind == "polygon":
        return Polygon(r.points("vertices", min_count=3))
    if kind == "text":
        text = r.string("text")
        if not text.strip():
            r.fail("must be a non-blank string", "text")
        return Text(text, r.point("center", (0.0, 0.0)), r.number("height", 1.0, positive=True))
    if kind == "image":
        extent = r.numbers(r.raw("extent"), r.key("extent"), length=4)
        if not (extent[1] > extent[0] and extent[3] > extent[2]):
            r.fail(f"must be [xmin, xmax, ymin, ymax] with xmax > xmin and ymax > ymin, got {extent}", "extent")
        threshold = r.number("threshold", 0.5, lo=0.0, hi=1.0)
        density = r.string("density", "binary", choices=IMAGE_DENSITIES)
        if r.has("file") == r.has("pixels"):
            r.fail("needs exactly one of file (a picture) or pixels (rows of darkness in [0, 1])")
        if r.has("file"):
            src: Any = _file(r, "file", folder)
        else:
            rows = r.raw("pixels")
            if not isinstance(rows, list) or not rows:
                r.fail("must be an array of rows of darkness values", "pixels")
            src = np.array(
                [
                    r.numbers(
                        row, f"{r.key('pixels')}[{i}]", length=len(rows[0]) if isinstance(rows[0], list) else None
                    )
                    for i, row in enumerate(rows)
                ]
            )
        try:
            return Image(src, extent, threshold, density)
        except ValueError as exc:
            r.fail(str(exc), "file" if r.has("file") else "pixels")
    if kind == "points":
        if r.has("file") == r.has("points"):
            r.fail("needs exactly one of file (CSV or NPY of x, y) or points (an array of [x, y])")
        if r.has("file"):
            try:
                return Empirical.from_file(_file(r, "file", folder))
            except (OSError, ValueError) as exc:
                r.fail(str(exc).replace(str(folder.resolve()) + os.sep, ""), "file")
        return Empirical(r.points("points"))
    # mixture, union
    parts_raw = r.raw("parts")
    if not isinstance(parts_raw, list) or not parts_raw:
        r.fail("must be a non-empty array of shape tables", "parts")
    parts = [_shape(p, f"{r.key('parts')}[{i}]", source, folder) for i, p in enumerate(parts_raw)]
    if kind == "union":
        try:
            return Union(parts)
        except ValueError as exc:
            r.fail(str(exc).replace("parts[", f"{r.key('parts')}["), "parts")
    weights = r.raw("weights", None)
    if weights is None:
        return Mixture(tuple(parts))
    w = r.numbers(weights, r.key("weights"), length=len(parts))
    if any(x < 0 for x in w) or not math.isclose(sum(w), 1.0, rel_tol=0.0, abs_tol=1e-12):
        r.fail(
            f'must be {len(parts)} non-negative numbers summing to 1, got {w} (shape = "union" weights disjoint parts by area)',
            "weights",
        )
    return Mixture(tuple(parts), tuple(w))


def _scenario(v: Any, where: str, source: str) -> dict:
    """Keyword arguments of :class:`momentctl.compare.Scenario` from a ``[[scenarios]]`` table."""
    r = _Reader(v, where, source)
    out: dict[str, Any] = {"name": r.string("name")}
    if not out["name"] or out["name"] == "nominal":
        r.fail("must be a non-empty name other than 'nominal'", "name")
    if r.has("beta"):
        out["beta"] = _law(r.raw("beta"), r.key("beta"), source)
        if not out["beta"].low > 0:
            r.fail(f"must lie in (0, inf), got low = {out['beta'].low:g}", "beta")
    for k in ("measurement_noise", "actuation_noise"):
        if r.has(k):
            out[k] = r.number(k, lo=0.0)
    if r.has("n_tracked"):
        out["n_tracked"] = r.integer("n_tracked", lo=1)
    if r.has("dropout_fraction"):
        out["dropout_fraction"] = r.number("dropout_fraction", lo=0.0)
        if not out["dropout_fraction"] < 1:
            r.fail(f"must be < 1, got {out['dropout_fraction']:g}", "dropout_fraction")
    if r.has("description"):
        out["description"] = r.string("description")
    r.done(_SCENARIO_KEYS)
    return out


def parse(text: str, folder: str | os.PathLike = ".", source: str = "<task file>") -> dict:
    """The parts of a task from task-file text.

    Parameters
    ----------
    text : str
        TOML text of format ``"momentctl.Task"``.
    folder : path-like
        Folder that relative ``file`` paths are taken from (the task file's).
    source : str
        What messages call the file.

    Returns
    -------
    dict
        ``name, notes, T, tau, order, u_max, v_max`` (numbers and strings), ``reading``,
        ``initial`` and ``target`` (:class:`~momentctl.patterns.Pattern`), ``beta`` and
        ``heading`` (:class:`~momentctl.distributions.ScalarLaw`) and ``scenarios`` (a tuple of
        keyword dicts of :class:`momentctl.compare.Scenario`).

    Raises
    ------
    TaskFileError
        One line naming ``source`` and the key path.
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise TaskFileError(f"{source}: not valid TOML: {' '.join(str(exc).split())}") from None
    folder = Path(folder)
    r = _Reader(doc, "", source)
    fmt = r.raw("format")
    if fmt != FORMAT:
        r.fail(f"must be {FORMAT!r}, got {fmt!r}", "format")
    ver = r.raw("format_version")
    if isinstance(ver, bool) or not isinstance(ver, int) or not 1 <= ver <= FORMAT_VERSION:
        r.fail(f"{ver!r} not supported (1..{FORMAT_VERSION})", "format_version")
    out: dict[str, Any] = {"name": r.string("name")}
    if not out["name"].strip() or any(c in out["name"] for c in "/\\\n") or out["name"].startswith("."):
        # Run folders are named after the task (runs/solve/<name>): a path in a name would escape them.
        r.fail(f"must be a non-empty name without '/', '\\' or a leading '.', got {out['name']!r}", "name")
    out["notes"] = r.string("notes", DEFAULTS["notes"])
    out["T"] = r.number("T", DEFAULTS["T"], positive=True)
    out["tau"] = r.number("tau", DEFAULTS["tau"], positive=True)
    n = round(out["T"] / out["tau"])
    if n < 1 or abs(n * out["tau"] - out["T"]) > 1e-9 * max(1.0, out["T"]):
        r.fail(f"T / tau must be a positive integer, got T = {out['T']:g}, tau = {out['tau']:g}", "tau")
    out["order"] = r.integer("order", lo=1, hi=MAX_ORDER)
    out["reading"] = r.string("reading", DEFAULTS["reading"], choices=_READINGS)
    out["u_max"] = r.number("u_max", DEFAULTS["u_max"], positive=True)
    out["v_max"] = r.number("v_max", DEFAULTS["v_max"], positive=True)
    sw = _Reader(r.raw("swarm", {}), "swarm", source)
    out["beta"] = _law(sw.raw("beta", {"law": "uniform", "low": 0.8, "high": 1.2}), "swarm.beta", source)
    if not out["beta"].low > 0:
        sw.fail(f"must lie in (0, inf) (a wheel-radius factor), got low = {out['beta'].low:g}", "beta")
    if out["reading"] == "functional" and not (out["beta"].continuous and out["beta"].high > out["beta"].low):
        sw.fail("the functional reading needs a continuous law with low < high (uniform, truncnorm, beta)", "beta")
    out["heading"] = _law(sw.raw("heading", 0.0), "swarm.heading", source)
    sw.done(("beta", "heading"))
    out["initial"] = _shape(r.raw("initial"), "initial", source, folder)
    if out["reading"] == "functional":
        try:
            out["initial"].layout(np.array([0.5]), np.array([0.5]))
        except ValueError:
            r.fail(
                f'a {r.table["initial"].get("shape")} start has no functional layout (reading = "functional" needs circle, '
                "segment, disk, rectangle, image, points, or a mixture / union of these)",
                "initial",
            )
    out["target"] = _shape(r.raw("target"), "target", source, folder)
    scen = r.raw("scenarios", [])
    if not isinstance(scen, list):
        r.fail("must be an array of tables ([[scenarios]])", "scenarios")
    out["scenarios"] = tuple(_scenario(s, f"scenarios[{i}]", source) for i, s in enumerate(scen))
    names = [s["name"] for s in out["scenarios"]]
    if len(set(names)) != len(names):
        r.fail(f"names must be unique, got {names}", "scenarios")
    r.done(_TOP)
    return out


def read(path: str | os.PathLike) -> dict:
    """:func:`parse` of the file at ``path`` (relative ``file`` keys from its folder)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise TaskFileError(f"{path}: not a text (UTF-8) file") from None
    except OSError as exc:
        raise TaskFileError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    return parse(text, path.parent, str(path))


# ------------------------------------------------------------------------------ writing
def _value(v: Any) -> str:
    """One TOML value: strings, finite/inf/nan floats (repr: the shortest text that reads back the same
    float), integers, booleans, arrays and inline tables."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)  # JSON's escapes (\", \\, \n, \uXXXX) are TOML basic-string escapes
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if math.isnan(f):
            return "nan"
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return repr(f)
    if isinstance(v, np.ndarray):
        return _value(v.tolist())
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _law_table(law: ScalarLaw, where: str) -> Any:
    if isinstance(law, Fixed):
        return law.value
    if isinstance(law, Uniform):
        return {"law": "uniform", "low": law.low, "high": law.high}
    if isinstance(law, TruncatedNormal):
        return {
            "law": "truncnorm",
            "mean": float(law.loc),
            "std": float(law.std),
            "low": float(law.low),
            "high": float(law.high),
        }
    if isinstance(law, ScaledBeta):
        return {"law": "beta", "a": law.a, "b": law.b, "low": law.low, "high": law.high}
    if isinstance(law, Discrete):
        return {"law": "discrete", "values": list(law.values), "probs": list(law.probs)}
    raise TaskFileError(f"{where}: a {type(law).__name__} law has no task-file form (laws: {', '.join(LAWS)})")


def _file_ref(source: str, folder: Path) -> str:
    """``source`` relative to the folder of the file being written where it can be (portable), else absolute."""
    src = Path(source).resolve()
    try:
        return Path(os.path.relpath(src, folder.resolve())).as_posix()
    except ValueError:  # another drive (Windows)
        return src.as_posix()


def _shape_table(p: Pattern, where: str, folder: Path) -> dict:
    if isinstance(p, Circle):
        return {"shape": "circle", "center": list(p.center), "radius": p.radius}
    if isinstance(p, Disk):
        return {"shape": "disk", "center": list(p.center), "radius": p.radius}
    if isinstance(p, Segment):
        return {"shape": "segment", "start": list(p.start), "end": list(p.end)}
    if isinstance(p, Rectangle):
        return {"shape": "rectangle", "lower": list(p.lower), "upper": list(p.upper)}
    if isinstance(p, Polygon):
        return {"shape": "polygon", "vertices": p.vertices.tolist()}
    if isinstance(p, Text):
        return {"shape": "text", "text": p.text, "center": list(p.center), "height": p.height}
    if isinstance(p, Image):
        # A file still holding the same picture is referred to; otherwise the pixels go inline.
        same = p.source is not None and Path(p.source).is_file() and _same_image(p)
        src = {"file": _file_ref(p.source, folder)} if same else {"pixels": p.darkness.tolist()}
        return {"shape": "image", **src, "extent": list(p.extent), "threshold": p.threshold, "density": p.density}
    if isinstance(p, Empirical):
        same = p.source is not None and Path(p.source).is_file() and _same_points(p)
        return {"shape": "points", **({"file": _file_ref(p.source, folder)} if same else {"points": p.points.tolist()})}
    if isinstance(p, Union):
        return {
            "shape": "union",
            "parts": [_shape_table(c, f"{where}.parts[{i}]", folder) for i, c in enumerate(p.components)],
        }
    if isinstance(p, Mixture):
        return {
            "shape": "mixture",
            "parts": [_shape_table(c, f"{where}.parts[{i}]", folder) for i, c in enumerate(p.components)],
            "weights": list(p.weights),
        }
    raise TaskFileError(f"{where}: a {type(p).__name__} pattern has no task-file form (shapes: {', '.join(SHAPES)})")


def _same_image(p: Image) -> bool:
    try:
        return Image(p.source, p.extent, p.threshold, p.density) == p
    except ValueError:
        return False


def _same_points(p: Empirical) -> bool:
    try:
        return Empirical.from_file(p.source) == p
    except (OSError, ValueError):
        return False


def _table_lines(header: str, table: dict) -> list[str]:
    lines = [f"[{header}]"]
    for k, v in table.items():
        if isinstance(v, list) and len(v) > 8 and all(isinstance(x, list) for x in v):
            # Long arrays of points or pixel rows: one entry per line (arrays may span lines in TOML).
            lines.append(f"{k} = [")
            lines += [f"  {_value(x)}," for x in v]
            lines.append("]")
        else:
            lines.append(f"{k} = {_value(v)}")
    return lines


def dumps(task: Any, folder: str | os.PathLike = ".") -> str:
    """Task-file text of ``task`` (a :class:`momentctl.tasks.Task`); ``file`` keys relative to ``folder``.

    Raises TaskFileError for a pattern or law without a task-file form, or a user's own
    functional layout.
    """
    folder = Path(folder)
    sw = task.swarm
    head: dict[str, Any] = {"format": FORMAT, "format_version": FORMAT_VERSION, "name": task.name}
    if task.notes:
        head["notes"] = task.notes
    head.update(
        {
            "T": float(task.T),
            "tau": float(task.tau),
            "order": int(task.order),
            "reading": task.reading,
            "u_max": float(task.u_max),
            "v_max": float(task.v_max),
        }
    )
    lines = [
        "# momentctl task file: the format key by key is in docs/tasks.md",
        *(f"{k} = {_value(v)}" for k, v in head.items()),
        "",
    ]
    lines += _table_lines(
        "swarm", {"beta": _law_table(sw.beta, "swarm.beta"), "heading": _law_table(sw.heading, "swarm.heading")}
    )
    for name in ("initial", "target"):
        pat = sw.initial if name == "initial" else task.target
        lines += ["", *_table_lines(name, _shape_table(pat, name, folder))]
    for i, s in enumerate(getattr(task, "scenarios", ())):
        table = {k: (_law_table(v, f"scenarios[{i}].beta") if k == "beta" else v) for k, v in s.items()}
        lines += ["", "[[scenarios]]", *(f"{k} = {_value(v)}" for k, v in table.items())]
    return "\n".join(lines) + "\n"


def write(path: str | os.PathLike, text: str) -> Path:
    """Write task-file ``text`` to ``path`` atomically (a kill leaves the old file or the new one)."""
    path = Path(path)
    with atomic_open(path, "w") as fh:
        fh.write(text)
    return path


def template(name: str) -> str:
    """A commented task file for ``name`` that loads as it is (a line to a letter T): the start of a user's own."""
    return f"""# A momentctl task file (TOML). Every key is documented in docs/tasks.md.
# Solve it and get a scored report:  momentctl solve THIS_FILE.toml --out runs/mine
format = "momentctl.Task"
format_version = 1
name = {_value(name)}
notes = "A line of robots forming a letter T (two rectangles)."
T = 10.0             # horizon (time units)
tau = 0.05           # control period; T / tau must be an integer
order = 4            # moment order M of the latent space (1..{MAX_ORDER})
reading = "independent"   # or "functional": the initial position a function of beta
u_max = 3.0          # bound on |u| (angular input)
v_max = 2.0          # bound on |v| (linear input)

[swarm]
# The wheel-radius factor beta: uniform (low, high), truncnorm (mean, std, low, high),
# beta (a, b, low, high), discrete (values, probs) or fixed (value); a number is fixed.
beta = {{ law = "uniform", low = 0.9, high = 1.1 }}
heading = 0.0        # initial heading (rad): a number or a law table like beta

[initial]
# Shapes: circle (center, radius), segment (start, end), disk (center, radius),
# rectangle (lower, upper), polygon (vertices), text (text, center, height),
# image (file, extent, threshold, density), points (file or points),
# mixture (parts, weights), union (parts: disjoint, weighted by area).
shape = "segment"
start = [-2.0, -1.0]
end = [2.0, -1.0]

[target]
shape = "union"
parts = [ {{ shape = "rectangle", lower = [-1.0, 1.8], upper = [1.0, 2.2] }},
          {{ shape = "rectangle", lower = [-0.2, 0.0], upper = [0.2, 1.8] }} ]

# Optional robustness scenarios for `momentctl compare` (besides the nominal one):
# [[scenarios]]
# name = "batch-B"
# beta = {{ law = "truncnorm", mean = 1.05, std = 0.05, low = 0.9, high = 1.2 }}
# measurement_noise = 0.05   # std of the noise on each tracked position
# actuation_noise = 0.0      # relative std of the noise on (u, v)
"""
