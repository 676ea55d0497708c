"""rerun_controllers: a partial rerun merges into a finished reproduce_task run, on the same swarms."""

import numpy as np
import pandas as pd
import pytest

from momentctl import tasks, workflows
from momentctl.compare import CentroidController, EnsembleSteering, ZeroController, load_controls


@pytest.fixture
def small_line_up(monkeypatch):
    monkeypatch.setattr(
        workflows, "default_controllers", lambda cfg: [ZeroController(), CentroidController(), EnsembleSteering()]
    )


def _cfg():
    return workflows.ReproduceConfig(
        ppo_timesteps=1000,
        seeds=(0, 1),
        n_eval=300,
        w2_n=200,
        scenarios=["nominal", "beta-skewed"],
        readings=("independent",),
    )


def test_rerun_reproduces_rows_and_keeps_the_others(tmp_path, small_line_up):
    task = tasks.get("circle-to-circle")
    cfg = _cfg()
    workflows.reproduce_task(task, tmp_path, cfg, progress=False)
    before = pd.read_csv(tmp_path / task.name / "results.csv")
    workflows.rerun_controllers(task, tmp_path, cfg, ["centroid"], progress=False)
    after = pd.read_csv(tmp_path / task.name / "results.csv")
    assert list(after["controller"].unique()) == ["zero", "centroid", "steering"]  # the line-up's order
    assert len(after) == len(before)
    cols = ["rkhs_ratio", "w2", "effort", "collisions"]
    key = ["controller", "scenario", "seed"]
    before, after = before.sort_values(key, ignore_index=True), after.sort_values(key, ignore_index=True)
    assert before[key].equals(after[key])
    # same swarms, same deterministic controller: the rerun rows equal the first run's
    np.testing.assert_allclose(after[cols].to_numpy(float), before[cols].to_numpy(float), rtol=1e-12)
    sig = load_controls(tmp_path / task.name / "controls.npz")
    assert {k[0] for k in sig} == {"zero", "centroid", "steering"} and len(sig) == len(before)


def test_row_history_names_the_command_of_every_row(tmp_path, small_line_up, monkeypatch):
    import json
    import sys

    task = tasks.get("circle-to-circle")
    cfg = _cfg()
    monkeypatch.setattr(sys, "argv", ["run.py", "--all"])
    workflows.reproduce_task(task, tmp_path, cfg, progress=False)
    monkeypatch.setattr(sys, "argv", ["run.py", "--controllers", "centroid"])
    workflows.rerun_controllers(task, tmp_path, cfg, ["centroid"], progress=False)
    monkeypatch.setattr(sys, "argv", ["run.py", "--controllers", "steering"])
    workflows.rerun_controllers(task, tmp_path, cfg, ["steering"], progress=False)
    meta = json.loads((tmp_path / task.name / "metadata.json").read_text())
    hist = meta["row_history"]
    assert [e["command"] for e in hist] == [
        "run.py --all",
        "run.py --controllers centroid",
        "run.py --controllers steering",
    ]
    assert [e["controllers"] for e in hist] == [["zero", "centroid", "steering"], ["centroid"], ["steering"]]
    assert meta["command"] == "run.py --controllers steering"  # the last writer, as before
    # A run written before row_history existed: its command is taken as the writer of all its rows.
    del meta["row_history"]
    (tmp_path / task.name / "metadata.json").write_text(json.dumps(meta))
    monkeypatch.setattr(sys, "argv", ["run.py", "--controllers", "zero"])
    workflows.rerun_controllers(task, tmp_path, cfg, ["zero"], progress=False)
    hist = json.loads((tmp_path / task.name / "metadata.json").read_text())["row_history"]
    assert [e["command"] for e in hist] == ["run.py --controllers steering", "run.py --controllers zero"]
    assert hist[0]["controllers"] == ["zero", "centroid", "steering"] and hist[1]["controllers"] == ["zero"]


def test_rerun_refuses_a_stale_or_missing_run(tmp_path, small_line_up):
    task = tasks.get("circle-to-circle")
    cfg = _cfg()
    with pytest.raises(ValueError, match="no finished run"):
        workflows.rerun_controllers(task, tmp_path, cfg, ["zero"], progress=False)
    workflows.reproduce_task(task, tmp_path, cfg, progress=False)
    with pytest.raises(ValueError, match="line-up"):
        workflows.rerun_controllers(task, tmp_path, cfg, ["nope"], progress=False)
    from dataclasses import replace

    with pytest.raises(ValueError, match="n_eval"):
        workflows.rerun_controllers(task, tmp_path, replace(cfg, n_eval=400), ["zero"], progress=False)
    # a setting only a rerun controller reads may change; one another controller reads may not
    with pytest.raises(ValueError, match="mpc_replan_every"):
        workflows.rerun_controllers(task, tmp_path, replace(cfg, mpc_replan_every=7), ["zero"], progress=False)
    # a stored row that this code would not reproduce is refused, not merged
    csv = tmp_path / task.name / "results.csv"
    df = pd.read_csv(csv)
    df.loc[(df["controller"] == "steering") & (df["scenario"] == "nominal") & (df["seed"] == 0), "rkhs_ratio"] *= 1.5
    df.to_csv(csv, index=False)
    with pytest.raises(ValueError, match="stale"):
        workflows.rerun_controllers(task, tmp_path, cfg, ["zero"], progress=False)


def test_results_md_lists_each_rows_latest_command():
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "comparisons_run", Path(__file__).parents[1] / "comparisons" / "run.py"
    )
    run = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(run)
    full = {"command": "run.py", "time_utc": "t1", "controllers": ["zero", "ocp-inf", "ppo"]}
    metas = [
        {"row_history": [full, {"command": "run.py --controllers ppo", "time_utc": "t3", "controllers": ["ppo"]}]},
        {
            "row_history": [
                dict(full, time_utc="t2"),
                {"command": "run.py --controllers ppo", "time_utc": "t4", "controllers": ["ppo"]},
            ]
        },
        {"command": "old.py", "time_utc": "t0"},
    ]
    lines = run._provenance(["a", "b", "c"], metas)
    assert lines == [
        "* `run.py --controllers ppo` (t3 .. t4) -- a: ppo; b: ppo",
        "* `run.py` (t1 .. t2) -- a: zero, ocp-inf; b: zero, ocp-inf",
        "* `old.py` (t0) -- c: (all rows)",
    ]
