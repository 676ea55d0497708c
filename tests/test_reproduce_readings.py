"""reproduce under both readings: report folders per reading and task, and the side-by-side index."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from momentctl import tasks
from momentctl.workflows import ReproduceConfig, reproduce

# 20 control steps; over 4 s the speed limit does not bind, so the reachability LP stays small.
TINY = tasks.get("circle-to-circle").with_(name="tiny-circle", T=4.0, tau=0.2)
CFG = ReproduceConfig(ppo_timesteps=640, seeds=(0,), n_eval=300, w2_n=100, apg_iterations=3)


def _spy_on_line_up(mp: pytest.MonkeyPatch) -> list[str]:
    """Registers the tiny task; returns the names of the threads that will prepare a line-up."""
    import threading

    from momentctl import workflows

    mp.setitem(tasks._REGISTRY, "tiny-circle", TINY)
    names: list[str] = []
    plain = workflows._line_up

    def spy(task, cfg):
        names.append(threading.current_thread().name)
        return plain(task, cfg)

    mp.setattr(workflows, "_line_up", spy)
    return names


@pytest.fixture
def solved_in(monkeypatch):
    return _spy_on_line_up(monkeypatch)


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    """One serial reproduce of the tiny task under both readings, shared by the tests below."""
    out = tmp_path_factory.mktemp("serial")
    with pytest.MonkeyPatch.context() as mp, warnings.catch_warnings():
        names = _spy_on_line_up(mp)
        warnings.simplefilter("ignore")
        paths = reproduce(["tiny-circle"], out, CFG, progress=False)
    return out, paths, names


def test_reproduce_writes_both_readings(serial_run):
    tmp_path, out, _ = serial_run
    assert CFG.readings == ("independent", "functional")
    assert set(out) == {"independent/tiny-circle", "functional/tiny-circle"}
    ind = pd.read_csv(out["independent/tiny-circle"]["csv"], comment="#")
    fun = pd.read_csv(out["functional/tiny-circle"]["csv"], comment="#")
    assert np.isfinite(ind["w2_bound"]).all() and np.isnan(fun["w2_bound"]).all()
    rep = out["functional/tiny-circle"]["report"].read_text()
    assert "functional reading" in rep and "Functional reading" in rep and "no reachability bound" in rep
    assert out["functional/tiny-circle"]["fig:paper"].exists()  # paper-style figure, 30 robots marked
    index = (tmp_path / "README.md").read_text()
    assert "| tiny-circle | ocp-inf |" in index and "| independent | functional |" in index
    assert "functional/tiny-circle/report.md" in index


def test_reproduce_config_rejects_bad_readings():
    with pytest.raises(ValueError, match="readings"):
        ReproduceConfig(readings=("monotone",))
    with pytest.raises(ValueError, match="readings"):
        ReproduceConfig(readings=())


def test_reproduce_with_workers_solves_ahead_and_matches_serial(serial_run, solved_in, tmp_path):
    # With worker processes the next task's shared OCP is solved in a thread while this task's
    # jobs run; the tables must be those of the serial run, which solves each in turn.
    from momentctl.compare.executors import ProcessExecutor

    _, serial, serial_solved_in = serial_run
    assert serial_solved_in == ["MainThread", "MainThread"]
    with warnings.catch_warnings(), ProcessExecutor(2) as ex:
        warnings.simplefilter("ignore")
        ahead = reproduce(["tiny-circle"], tmp_path, CFG, progress=False, executor=ex)
    assert len(solved_in) == 2 and all(name.startswith("momentctl-presolve") for name in solved_in)
    for key in ("independent/tiny-circle", "functional/tiny-circle"):
        a = pd.read_csv(serial[key]["csv"], comment="#").drop(columns=["compute_time"])
        b = pd.read_csv(ahead[key]["csv"], comment="#").drop(columns=["compute_time"])
        pd.testing.assert_frame_equal(a, b)
    # A finished run is resumed without solving anything again.
    solved_in.clear()
    with ProcessExecutor(2) as ex:
        reproduce(["tiny-circle"], tmp_path, CFG, progress=False, executor=ex)
    assert solved_in == []
