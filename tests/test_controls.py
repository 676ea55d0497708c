"""ControlSignal: construction, file round trip, format checks, atomic writes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from momentctl._io import FormatError, atomic_open, read_json, write_json
from momentctl.controls import ControlSignal


@pytest.fixture
def signal(rng):
    times = np.cumsum(np.r_[0.0, rng.uniform(0.01, 0.1, 40)])
    return ControlSignal(
        times,
        rng.uniform(-3, 3, 40),
        rng.uniform(-2, 2, 40),
        {"controller": "test", "seed": np.int64(3), "gain": np.float32(0.5)},
    )


def test_save_load_round_trip_is_exact(signal, tmp_path):
    path = signal.save(tmp_path / "sub" / "c.json")
    back = ControlSignal.load(path)
    np.testing.assert_array_equal(back.times, signal.times)
    np.testing.assert_array_equal(back.u, signal.u)
    np.testing.assert_array_equal(back.v, signal.v)
    assert back.metadata == {"controller": "test", "seed": 3, "gain": 0.5}
    doc = json.loads(path.read_text())
    assert doc["format"] == "momentctl.ControlSignal" and doc["format_version"] == 1


def test_no_temp_files_left_after_writes(signal, tmp_path):
    for _ in range(3):
        signal.save(tmp_path / "c.json")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json"]


def test_failed_write_keeps_old_file_and_leaves_no_temp(tmp_path):
    path = tmp_path / "x.txt"
    path.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_open(path) as fh:
            fh.write("half-written")
            raise RuntimeError("crash in the middle")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["x.txt"]
    # non-finite payloads are refused before anything is written
    with pytest.raises(ValueError):
        write_json(tmp_path / "nan.json", "f", 1, {"x": float("nan")})
    assert not (tmp_path / "nan.json").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["x.txt"]


@pytest.mark.parametrize(
    "content",
    [
        '{"format": "momentctl.ControlSignal", "format_version": 1, "times": [0, 1], "u": [0.',  # truncated
        '{"format": "something.else", "format_version": 1, "times": [0, 1], "u": [0], "v": [0]}',  # wrong format
        '{"format": "momentctl.ControlSignal", "format_version": 99, "times": [0, 1], "u": [0], "v": [0]}',  # future version
        '{"format": "momentctl.ControlSignal", "times": [0, 1], "u": [0], "v": [0]}',  # no version
        "[1, 2, 3]",  # not an object
        '{"format": "momentctl.ControlSignal", "format_version": 1, "times": [0, 1], "u": [0]}',  # missing field
        '{"format": "momentctl.ControlSignal", "format_version": 1, "times": [0, 1], "u": [0, 1], "v": [0]}',  # inconsistent
        '{"format": "momentctl.ControlSignal", "format_version": 1, "times": [0, 1], "u": ["a"], "v": [0]}',  # wrong type
    ],
)
def test_load_rejects_bad_files(tmp_path, content):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(FormatError, match="bad.json"):
        ControlSignal.load(path)


def test_load_rejects_binary_garbage(tmp_path):
    path = tmp_path / "bad.json"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00garbage")
    with pytest.raises(FormatError):
        ControlSignal.load(path)


def test_read_json_checks_format_and_version(tmp_path):
    p = write_json(tmp_path / "a.json", "fmt.a", 2, {"x": 1})
    assert read_json(p, "fmt.a", 2)["x"] == 1
    with pytest.raises(FormatError, match="format_version"):
        read_json(p, "fmt.a", 1)
    with pytest.raises(FormatError, match="expected format"):
        read_json(p, "fmt.b", 2)


def test_constructors_and_derived_quantities():
    c = ControlSignal.constant(1.0, -0.5, T=1.0, tau=0.25)
    assert c.n_steps == 4 and c.duration == pytest.approx(1.0)
    np.testing.assert_allclose(c.dt, 0.25)
    np.testing.assert_allclose(c.values, [[1.0, -0.5]] * 4)
    assert c.max_abs() == (1.0, 0.5)
    assert ControlSignal.zeros(T=10.0, tau=0.05).n_steps == 200


def test_at_resample_and_clip():
    c = ControlSignal(np.array([0.0, 1.0, 2.0]), np.array([1.0, -4.0]), np.array([3.0, 0.5]))
    np.testing.assert_allclose(c.at([0.0, 0.99, 1.0, 1.5, 2.0]), [[1, 3], [1, 3], [-4, 0.5], [-4, 0.5], [-4, 0.5]])
    fine = c.resample(np.linspace(0.0, 2.0, 9))
    np.testing.assert_allclose(fine.u, [1.0] * 4 + [-4.0] * 4)
    assert fine.effort() == pytest.approx(c.effort())  # a refinement of the same signal
    cl = c.clipped(3.0, 2.0)
    np.testing.assert_allclose(cl.u, [1.0, -3.0])
    np.testing.assert_allclose(cl.v, [2.0, 0.5])


def test_arrays_are_read_only(signal):
    with pytest.raises(ValueError):
        signal.u[0] = 1.0


def test_saved_files_get_ordinary_permissions(tmp_path):
    import os
    import stat

    from momentctl.controls import ControlSignal

    p = ControlSignal.constant(0.1, 0.2, 1.0, 0.5).save(tmp_path / "c.json")
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o666 & ~mask
