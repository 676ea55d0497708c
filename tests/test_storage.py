"""Compact comparison files: the controls archive round trip, plain results.csv, metadata.json."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from momentctl import tasks
from momentctl._io import FormatError
from momentctl.compare import COLUMNS, CentroidController, ZeroController, compare, load_controls, save_controls
from momentctl.compare.storage import FORMAT
from momentctl.controls import ControlSignal
from momentctl.simulate import simulate_robots


def _signals():
    rng = np.random.default_rng(7)
    t1 = np.linspace(0.0, 10.0, 201)
    t2 = np.cumsum(np.r_[0.0, rng.uniform(0.01, 0.2, 37)])  # another, non-uniform grid
    out = {}
    for i, (ctrl, scen, seed) in enumerate(
        [("ocp-inf", "nominal", 0), ("ocp-inf", "dropout", 0), ("ppo-cold", "nominal", 2), ("zero", "nominal", 1)]
    ):
        t = t2 if ctrl == "ppo-cold" else t1
        u = rng.standard_normal(t.size - 1) * (ctrl != "zero")
        v = rng.standard_normal(t.size - 1) * 1e-300 if i == 1 else rng.uniform(-2, 2, t.size - 1)
        out[(ctrl, scen, seed)] = ControlSignal(t, u, v, {"name": ctrl, "seed": seed, "note": "é"})
    return out


def test_round_trip_is_exact(tmp_path):
    sigs = _signals()
    p = save_controls(tmp_path / "controls.npz", sigs, {"task": "circle-to-circle"})
    back = load_controls(p)
    assert list(back) == list(sigs)  # keys and order
    for k, s in sigs.items():
        b = back[k]
        for a in ("times", "u", "v"):
            # Bit for bit (also the denormal-scale values), not merely close.
            assert getattr(b, a).tobytes() == getattr(s, a).tobytes()
        assert b.metadata == s.metadata
    # Readable without momentctl: a plain npz with a JSON index, the shared grid stored once.
    with np.load(p, allow_pickle=False) as z:
        index = json.loads(str(z["index"][()]))
        assert (
            index["format"] == FORMAT
            and index["format_version"] == 1
            and index["metadata"] == {"task": "circle-to-circle"}
        )
        assert z["grids"].size == 201 + 38
    assert not [q for q in tmp_path.iterdir() if q.name.endswith(".tmp")]  # atomic write leaves no temporaries


def test_archive_is_compact_for_zero_signals(tmp_path):
    zeros = {("zero", f"s{i}", i): ControlSignal.zeros() for i in range(30)}
    p = save_controls(tmp_path / "z.npz", zeros)
    assert p.stat().st_size < 4000  # 30 all-zero signals of 200 steps: one grid and runs of zeros
    assert all(np.all(s.u == 0) and s.n_steps == 200 for s in load_controls(p).values())


def test_bad_files_are_refused(tmp_path):
    with pytest.raises(FormatError, match="not a"):
        (tmp_path / "junk.npz").write_bytes(b"not a zip")
        load_controls(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", index=np.array(json.dumps({"format": "something.else", "format_version": 1})))
    with pytest.raises(FormatError, match="expected format"):
        load_controls(tmp_path / "other.npz")
    np.savez(tmp_path / "future.npz", index=np.array(json.dumps({"format": FORMAT, "format_version": 99})))
    with pytest.raises(FormatError, match="format_version 99"):
        load_controls(tmp_path / "future.npz")
    with pytest.raises(TypeError, match="controller, scenario, seed"):
        save_controls(tmp_path / "x.npz", {"zero": ControlSignal.zeros()})
    with pytest.raises(FileNotFoundError):
        load_controls(tmp_path / "missing.npz")


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    from momentctl.workflows import write_comparison

    # 20 steps over 4 s: the speed limit does not bind, so the reachability LP stays small.
    task = tasks.get("circle-to-circle").with_(T=4.0, tau=0.2)
    res = compare(
        task,
        [ZeroController(), CentroidController()],
        n_eval=300,
        seeds=(0, 1),
        w2_n=100,
        scenarios=["nominal", "meas-noise"],
        progress=False,
    )
    out = tmp_path_factory.mktemp("cmp")
    return res, write_comparison(res, out, title="t", seed=0), out


def test_results_csv_is_plain_pandas(written):
    res, paths, out = written
    df = pd.read_csv(paths["csv"])  # no comment= needed
    assert list(df.columns) == list(COLUMNS)
    assert len(df) == len(res.table) == 2 * 2 * 2
    assert not paths["csv"].read_text().startswith("#")
    pd.testing.assert_frame_equal(df[["controller", "scenario", "seed"]], res.table[["controller", "scenario", "seed"]])
    np.testing.assert_array_equal(df["w2"].to_numpy(), res.table["w2"].to_numpy())  # repr round trip of floats
    meta = json.loads(paths["metadata"].read_text())
    assert meta["format"] == "momentctl.RunMetadata" and meta["format_version"] == 2
    assert meta["files"]["results.csv"]["columns"] == COLUMNS
    assert meta["config"]["seeds"] == [0, 1] and meta["config"]["task"] == "circle-to-circle"
    assert meta["bound"] is not None and "lower" in json.dumps(meta["bound"])


def test_archive_replays_the_table(written):
    # The archived controls reproduce the run: the closed-loop centroid controller's realized
    # inputs, replayed open loop on the same robots, give the trajectory the comparison kept.
    res, paths, out = written
    ctrls = load_controls(paths["controls"])
    assert set(ctrls) == set(res.rollouts)
    task = res.task
    for seed in (0, 1):
        robots = task.swarm.sample(300, np.random.default_rng([seed, 0]))
        traj = simulate_robots(robots, ctrls[("centroid", "nominal", seed)])
        kept = res.rollouts[("centroid", "nominal", seed)].positions  # float32
        np.testing.assert_allclose(traj[:, :, :2], kept, atol=1e-5)
        assert np.abs(traj[-1, :, :2] - traj[0, :, :2]).max() > 0.1  # it did move
    t = res.table.set_index(["controller", "scenario", "seed"])
    for k, s in ctrls.items():
        assert s.effort() == pytest.approx(t.loc[k, "effort"], rel=1e-12)
        assert s.metadata["scenario"] == k[1] and s.metadata["seed"] == k[2]
