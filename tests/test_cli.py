"""The momentctl command and the reproduce workflow."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from momentctl import tasks
from momentctl.cli import main
from momentctl.controls import ControlSignal
from momentctl.workflows import ReproduceConfig, reproduce_task


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "momentctl.cli", *args], capture_output=True, text=True, timeout=300)


def test_tasks_lists_the_paper_tasks(capsys):
    assert main(["tasks"]) == 0
    out = capsys.readouterr().out
    for name in tasks.names():
        assert name in out


def test_tasks_out_draws_the_patterns(tmp_path, capsys):
    assert main(["tasks", "--out", str(tmp_path)]) == 0
    png = tmp_path / "tasks.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "args, needle",
    [
        (["solve", "no-such-task", "--quick"], "unknown task 'no-such-task'"),
        (["compare", "circle-to-circle", "--controllers", "bogus", "--quick"], "unknown controller 'bogus'"),
        (["reproduce", "circle-to-circle", "not-a-task", "--quick"], "unknown task 'not-a-task'"),
        (["compare", "circle-to-circle", "--controllers", "zero", "--n-eval", "1", "--quick"], "n_eval"),
        (
            ["solve", "circle-to-circle", "--quick", "--out", "{file}/sub"],
            "is a file, so no folder can be made under it",
        ),
    ],
)
def test_bad_arguments_print_one_line_and_fail(args, needle, tmp_path):
    (tmp_path / "f").write_text("a file")
    args = [a.format(file=tmp_path / "f") for a in args]
    r = run_cli(*args, *([] if "--out" in args else ["--out", str(tmp_path / "o")]))
    assert r.returncode == 2, r.stderr
    lines = [l for l in r.stderr.strip().splitlines() if l.strip()]
    assert len(lines) == 1, r.stderr  # one clear line, no traceback
    assert needle in lines[0]
    assert "Traceback" not in r.stderr


def test_argparse_errors_exit_nonzero():
    r = run_cli("solve")  # missing TASK
    assert r.returncode != 0
    assert "Traceback" not in r.stderr


def test_compare_cli_writes_report_and_replayable_controls(tmp_path):
    out = tmp_path / "cmp"
    sig = ControlSignal.constant(0.0, 0.1, 10.0, 0.05)
    sig.save(tmp_path / "east.json")
    r = run_cli(
        "compare",
        "circle-to-circle",
        "--controllers",
        "zero",
        str(tmp_path / "east.json"),
        "--n-eval",
        "300",
        "--seeds",
        "3",
        "--quick",
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    table = pd.read_csv(out / "results.csv", comment="#")
    assert set(table["controller"]) == {"zero", "east"}
    assert (out / "report.md").read_text().count("| zero |") == 1
    from momentctl.compare import load_controls

    replay = load_controls(out / "controls.npz")[("east", "nominal", 3)]
    np.testing.assert_array_equal(replay.v, sig.v)


def _tiny_config():
    return ReproduceConfig(ppo_timesteps=640, seeds=(0,), n_eval=300, w2_n=100, apg_iterations=3)


def test_reproduce_is_deterministic(tmp_path):
    # 20 control steps keep the whole solve/train/compare pipeline to seconds; over 4 s the speed
    # limit does not bind, so the reachability LP stays small (a second, against a minute at T = 2).
    task = tasks.get("circle-to-circle").with_(T=4.0, tau=0.2)
    a = reproduce_task(task, tmp_path / "a", _tiny_config(), progress=False)
    b = reproduce_task(task, tmp_path / "b", _tiny_config(), progress=False)
    ta = pd.read_csv(a["csv"], comment="#").drop(columns=["compute_time"])
    tb = pd.read_csv(b["csv"], comment="#").drop(columns=["compute_time"])
    assert list(ta["controller"]) == [
        "zero",
        "centroid",
        "ocp-30",
        "ocp-inf",
        "ppo-cold",
        "ppo-warm",
        "ppo-robust",
        "mpc",
        "steering",
        "apg",
    ]
    pd.testing.assert_frame_equal(ta, tb)
    numeric = ta.select_dtypes("number").drop(columns=["w2_bound"])
    assert np.isfinite(numeric.to_numpy()).all()
    report = a["report"].read_text()
    assert "Reachability bound" in report and "ppo-warm" in report
    from momentctl.compare import load_controls

    assert sorted(load_controls(a["controls"])) == sorted((c, "nominal", 0) for c in ta["controller"])


def test_zero_values_are_rejected_not_ignored(tmp_path):
    r = run_cli(
        "compare", "circle-to-circle", "--controllers", "zero", "--n-eval", "0", "--quick", "--out", str(tmp_path)
    )
    assert r.returncode == 2 and "n_eval" in r.stderr
    r = run_cli("train", "circle-to-circle", "--timesteps", "0", "--quick", "--out", str(tmp_path))
    assert r.returncode == 2 and "--timesteps" in r.stderr
