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
