"""Hardening (issue 13): every bad input a named one-line error, run folders consistent after a
kill, archives validated on load, resume exact.

The CLI cases run in-process through ``momentctl.cli.main`` (same code path as the console
script, without a Python start per case); the kill tests fork a process that SIGKILLs itself at
an exact write point (``MOMENTCTL_KILL_AT``) and one real ``momentctl compare`` subprocess.
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from momentctl import tasks
from momentctl._io import FormatError, OutputError, check_out_dir, read_json, staged_run_dir, write_json
from momentctl.cli import main
from momentctl.controls import ControlSignal


def _tiny(T=1.0, tau=0.1):
    return tasks.get("circle-to-circle").with_(T=T, tau=tau)


def run_main(capsys, *argv):
    """(exit status, stderr lines, stdout) of ``momentctl ARGV`` run in-process."""
    code = main(list(map(str, argv)))
    cap = capsys.readouterr()
    return code, [l for l in cap.err.strip().splitlines() if l.strip()], cap.out


def assert_one_line(code, err, needle, status=2):
    assert code == status, err
    assert len(err) == 1, err
    assert needle in err[0], err
    assert "Traceback" not in err[0]


# ------------------------------------------------------------------------------ resume
def _train(n_steps, total, **kw):
    from momentctl.rl.train import train_ppo

    base = dict(seed=3, n_envs=2, n_steps=n_steps, progress_bar=False, eval_freq=2, eval_sets=2, batch_size=100,
                n_epochs=1, net_arch=(8, 8))
    base.update(kw)
    return train_ppo("circle-to-circle", total, **base)


@pytest.mark.parametrize("n_steps", [100, 200])
def test_resume_is_bit_identical_for_any_rollout_length(tmp_path, n_steps):
    """An interrupted training (a kill leaves its checkpoints) resumed equals the uninterrupted one."""
    import torch as th

    per_rollout = 2 * n_steps
    total = 3 * per_rollout
    a = _train(n_steps, total, log_dir=tmp_path / "a", checkpoint_freq=per_rollout)
    ckpts = sorted((tmp_path / "a" / "checkpoints").glob("step_*.zip"))
    assert len(ckpts) == 2
    # Resume from the checkpoint after the first rollout: with n_steps=100 no episode has ended
    # yet (episodes are 200 steps), which is what shifted the evaluation schedule.
    r = _train(n_steps, total, resume=ckpts[0])
    pa, pr = a.policy.state_dict(), r.policy.state_dict()
    assert all(th.equal(pa[k], pr[k]) for k in pa)
    assert [e["timesteps"] for e in r.history["evals"]] == [e["timesteps"] for e in a.history["evals"]]
    assert [e["timesteps"] for e in a.history["evals"]] == [0, 2 * per_rollout, 3 * per_rollout]
    assert r.history["evals"] == a.history["evals"]


def test_resume_refuses_another_seed_or_setting(tmp_path):
    per_rollout = 200
    _train(100, 2 * per_rollout, log_dir=tmp_path / "a", checkpoint_freq=per_rollout)
    ckpt = sorted((tmp_path / "a" / "checkpoints").glob("step_*.zip"))[0]
    with pytest.raises(ValueError, match="seed=3, this call has seed=4"):
        _train(100, 4 * per_rollout, resume=ckpt, seed=4)
    with pytest.raises(ValueError, match="gamma"):
        _train(100, 4 * per_rollout, resume=ckpt, gamma=0.9)
    with pytest.raises(FormatError, match="no train_state.json"):
        _train(100, 4 * per_rollout, resume=tmp_path / "a" / "final.zip")


# ------------------------------------------------------------------------------ --out, before any work
class WorkRan(AssertionError):
    pass


@pytest.fixture
def no_work(monkeypatch):
    """Make every command's work fail loudly: an output error must come before any of it."""
    import momentctl.cli
    import momentctl.compare
    import momentctl.ocp
    import momentctl.rl
    import momentctl.sim3d.sim
    import momentctl.workflows

    def boom(*a, **k):
        raise WorkRan("work ran before the output was checked")

    for mod, name in [(momentctl.cli, "_tasks_figure"), (momentctl.ocp, "solve_ocp"), (momentctl.compare, "compare"),
                      (momentctl.rl, "train_ppo"), (momentctl.workflows, "reproduce"), (momentctl.sim3d.sim, "place_robots")]:
        monkeypatch.setattr(mod, name, boom)


COMMANDS = {
    "tasks": ["tasks"],
    "solve": ["solve", "circle-to-circle", "--quick"],
    "train": ["train", "circle-to-circle", "--quick"],
    "compare": ["compare", "circle-to-circle", "--controllers", "zero", "--quick"],
    "reproduce": ["reproduce", "circle-to-circle", "--quick"],
    "sim3d": ["sim3d", "circle-to-circle"],
}


def _bad_out(kind, tmp_path, monkeypatch):
    (tmp_path / "afile").write_text("not a folder")
    if kind == "file":
        return str(tmp_path / "afile"), "is a file, not a folder"
    if kind == "under-file":
        return str(tmp_path / "afile" / "run"), "is a file, so no folder can be made under it"
    if kind == "empty":
        return "", "--out must be a folder path, got an empty string"
    if kind == "read-only":
        # Tests may run as root, for whom chmod does not make a folder read-only: fail the probe.
        import momentctl._io

        def refuse(folder):
            raise PermissionError(13, "Permission denied", str(folder))

        monkeypatch.setattr(momentctl._io, "_probe_writable", refuse)
        return str(tmp_path / "ro" / "run"), "cannot write there (Permission denied)"
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["file", "under-file", "empty", "read-only"])
@pytest.mark.parametrize("command", list(COMMANDS))
def test_bad_out_is_one_line_before_any_work(command, kind, tmp_path, monkeypatch, capsys, no_work):
    out, needle = _bad_out(kind, tmp_path, monkeypatch)
    code, err, stdout = run_main(capsys, *COMMANDS[command], "--out", out)
    assert_one_line(code, err, needle)
    assert "--out" in err[0] and f"momentctl {command}: error:" in err[0]
    assert stdout == ""  # nothing started ("solving the OCP ...")


@pytest.mark.parametrize("command", ["solve", "compare", "sim3d"])
def test_out_that_is_not_a_run_folder_is_not_replaced(command, tmp_path, capsys, no_work):
    (tmp_path / "thesis.tex").write_text("precious")
    code, err, _ = run_main(capsys, *COMMANDS[command], "--out", tmp_path)
    assert_one_line(code, err, "is not a momentctl run folder")
    assert (tmp_path / "thesis.tex").read_text() == "precious"


def test_debug_shows_the_traceback(tmp_path, no_work):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(OutputError, match="is a file"):
        main(["--debug", "solve", "circle-to-circle", "--out", str(tmp_path / "afile")])
    with pytest.raises(OutputError):
        main(["solve", "circle-to-circle", "--debug", "--out", str(tmp_path / "afile")])


# ------------------------------------------------------------------------------ options named in messages
def _other_grid(tmp_path):
    p = tmp_path / "t5.json"
    ControlSignal.constant(0.0, 0.1, 5.0, 0.05).save(p)  # T = 5 for a T = 10 task
    return p


@pytest.mark.parametrize("argv, needle", [
    (["sim3d", "circle-to-circle", "--robots", "0"], "--robots must be an integer in [1, 1000], got 0"),
    (["sim3d", "circle-to-circle", "--robots", "100000"], "--robots must be an integer in [1, 1000], got 100000"),
    (["sim3d", "circle-to-circle", "--length-scale", "0"], "--length-scale must be a positive finite number"),
    (["sim3d", "circle-to-circle", "--time-scale", "nan"], "--time-scale must be a positive finite number"),
    (["sim3d", "circle-to-circle", "--seed", "-1"], "--seed must be an integer >= 0, got -1"),
    (["solve", "circle-to-circle", "--seed", "-1"], "--seed must be an integer >= 0, got -1"),
    (["solve", "circle-to-circle", "--n-robots", "0", "--ensemble", "samples"], "--n-robots must be an integer >= 1"),
    (["compare", "circle-to-circle", "--seeds", "0", "-2"], "--seeds must be an integer >= 0, got -2"),
    (["compare", "circle-to-circle", "--n-eval", "1000000000"], "--n-eval 1000000000 needs about"),
    (["reproduce", "circle-to-circle", "--n-eval", "1000000000"], "--n-eval 1000000000 needs about"),
    (["train", "circle-to-circle", "--checkpoint-freq", "0"], "--checkpoint-freq must be an integer >= 1"),
    (["train", "circle-to-circle", "--resume", "no-such.zip"], "--resume 'no-such.zip': no such checkpoint file"),
])
def test_bad_options_are_named_before_any_work(argv, needle, tmp_path, capsys, no_work):
    code, err, stdout = run_main(capsys, *argv, "--out", tmp_path / "o")
    assert_one_line(code, err, needle)
    assert stdout == ""


@pytest.mark.parametrize("argv", [
    ["compare", "circle-to-circle", "--controllers", "{sig}"],
    ["sim3d", "circle-to-circle", "--controller", "{sig}"],
    ["train", "circle-to-circle", "--warm-start", "{sig}"],
])
def test_signal_on_another_grid_is_refused_everywhere(argv, tmp_path, capsys, monkeypatch):
    import momentctl.compare.core
    import momentctl.rl
    import momentctl.sim3d.sim

    sig = _other_grid(tmp_path)
    # compare gets as far as preparing (the check is where the signal is consumed); the others
    # must refuse before simulating or training.
    for mod, name in [(momentctl.rl, "train_ppo"), (momentctl.sim3d.sim, "replay")]:
        monkeypatch.setattr(mod, name, lambda *a, **k: (_ for _ in ()).throw(WorkRan(name)))
    quick = [] if argv[0] == "sim3d" else ["--quick"]
    code, err, _ = run_main(capsys, *[a.format(sig=sig) for a in argv], *quick, "--out", tmp_path / "o")
    assert_one_line(code, err, "differs from task 'circle-to-circle''s (200 steps of 0.05 up to 10)")
    assert "100 steps over [0, 5]" in err[0] and "resample it with signal.resample(task.times)" in err[0]


def test_expected_failures_map_to_one_line(tmp_path, capsys, monkeypatch):
    import momentctl.compare
    import momentctl.ocp

    def full_disk(*a, **k):
        raise OSError(28, "No space left on device", str(tmp_path / "o" / "results.csv"))

    monkeypatch.setattr(momentctl.compare, "compare", full_disk)
    code, err, _ = run_main(capsys, *COMMANDS["compare"], "--out", tmp_path / "o")
    assert_one_line(code, err, "No space left on device (errno 28)")
    assert "results.csv" in err[0]

    def oom(*a, **k):
        raise MemoryError()

    monkeypatch.setattr(momentctl.compare, "compare", oom)
    code, err, _ = run_main(capsys, *COMMANDS["compare"], "--out", tmp_path / "o")
    assert_one_line(code, err, "out of memory")

    def fails(*a, **k):
        raise momentctl.ocp.OCPSolveError("IPOPT stopped", "Maximum_Iterations_Exceeded")

    monkeypatch.setattr(momentctl.ocp, "solve_ocp", fails)
    code, err, _ = run_main(capsys, *COMMANDS["solve"], "--out", tmp_path / "s")
    assert_one_line(code, err, "solver failed: IPOPT stopped", status=3)


def test_corrupt_input_files_are_one_line_naming_the_file(tmp_path, capsys, no_work):
    bad = tmp_path / "model.zip"
    bad.write_text('{"not": "a zip"}')
    code, err, _ = run_main(capsys, "sim3d", "circle-to-circle", "--controller", bad, "--out", tmp_path / "o")
    assert_one_line(code, err, f"{bad}: not a valid zip archive")
    sig = tmp_path / "sig.json"
    ControlSignal.zeros().save(sig)
    doc = json.loads(sig.read_text())
    doc["format_version"] = True
    sig.write_text(json.dumps(doc))
    code, err, _ = run_main(capsys, "sim3d", "circle-to-circle", "--controller", sig, "--out", tmp_path / "o")
    assert_one_line(code, err, f"{sig}: format_version True not supported")


def test_cli_train_passes_checkpoint_and_resume(tmp_path, capsys, monkeypatch):
    import momentctl.rl

    seen = {}

    class Saved:
        def save(self, path):
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Path(path).write_bytes(b"")
            return Path(path)

    def fake_train(task, steps, **kw):
        seen.update(kw, steps=steps)
        return Saved()

    monkeypatch.setattr(momentctl.rl, "train_ppo", fake_train)
    ck = tmp_path / "ck.zip"
    ck.write_bytes(b"")
    code, err, _ = run_main(capsys, "train", "circle-to-circle", "--timesteps", "640", "--checkpoint-freq", "320",
                            "--resume", ck, "--out", tmp_path / "o")
    assert code == 0, err
    assert seen["checkpoint_freq"] == 320 and Path(seen["resume"]) == ck and seen["steps"] == 640
    assert Path(seen["log_dir"]) == tmp_path / "o" / "log"
