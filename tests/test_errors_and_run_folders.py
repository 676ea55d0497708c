"""Hardening: every bad input a named one-line error, run folders consistent after a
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
from momentctl._io import FormatError, OutputError, read_json, staged_run_dir, write_json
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

    # The paper's setting: one decision per simulator step, so n_steps=100 is half an episode (the
    # cold default's action repeat is resumed bit-for-bit in test_rl_train.py).
    base = dict(
        seed=3,
        n_envs=2,
        n_steps=n_steps,
        progress_bar=False,
        eval_freq=2,
        eval_sets=2,
        batch_size=100,
        n_epochs=1,
        net_arch=(8, 8),
        config="paper",
    )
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

    for mod, name in [
        (momentctl.cli, "_tasks_figure"),
        (momentctl.ocp, "solve_ocp"),
        (momentctl.compare, "compare"),
        (momentctl.rl, "train_ppo"),
        (momentctl.workflows, "reproduce"),
        (momentctl.sim3d.sim, "place_robots"),
    ]:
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


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["sim3d", "circle-to-circle", "--robots", "0"], "--robots must be an integer in [1, 1000], got 0"),
        (["sim3d", "circle-to-circle", "--robots", "100000"], "--robots must be an integer in [1, 1000], got 100000"),
        (["sim3d", "circle-to-circle", "--length-scale", "0"], "--length-scale must be a positive finite number"),
        (["sim3d", "circle-to-circle", "--time-scale", "nan"], "--time-scale must be a positive finite number"),
        (["sim3d", "circle-to-circle", "--seed", "-1"], "--seed must be an integer >= 0, got -1"),
        (["solve", "circle-to-circle", "--seed", "-1"], "--seed must be an integer >= 0, got -1"),
        (
            ["solve", "circle-to-circle", "--n-robots", "0", "--ensemble", "samples"],
            "--n-robots must be an integer >= 1",
        ),
        (["compare", "circle-to-circle", "--seeds", "0", "-2"], "--seeds must be an integer >= 0, got -2"),
        (["compare", "circle-to-circle", "--n-eval", "1000000000"], "--n-eval 1000000000 needs about"),
        (["reproduce", "circle-to-circle", "--n-eval", "1000000000"], "--n-eval 1000000000 needs about"),
        (["train", "circle-to-circle", "--checkpoint-freq", "0"], "--checkpoint-freq must be an integer >= 1"),
        (["train", "circle-to-circle", "--resume", "no-such.zip"], "--resume 'no-such.zip': no such checkpoint file"),
    ],
)
def test_bad_options_are_named_before_any_work(argv, needle, tmp_path, capsys, no_work):
    code, err, stdout = run_main(capsys, *argv, "--out", tmp_path / "o")
    assert_one_line(code, err, needle)
    assert stdout == ""


@pytest.mark.parametrize(
    "argv",
    [
        ["compare", "circle-to-circle", "--controllers", "{sig}"],
        ["sim3d", "circle-to-circle", "--controller", "{sig}"],
        ["train", "circle-to-circle", "--warm-start", "{sig}"],
    ],
)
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
    code, err, _ = run_main(
        capsys, "compare", "circle-to-circle", "--controllers", "zero", bad, "--out", tmp_path / "o"
    )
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
    code, err, _ = run_main(
        capsys,
        "train",
        "circle-to-circle",
        "--timesteps",
        "640",
        "--checkpoint-freq",
        "320",
        "--resume",
        ck,
        "--out",
        tmp_path / "o",
    )
    assert code == 0, err
    assert seen["checkpoint_freq"] == 320 and Path(seen["resume"]) == ck and seen["steps"] == 640
    assert Path(seen["log_dir"]) == tmp_path / "o" / "log"


# ------------------------------------------------------------------------------ archives
@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    """A small untrained PPOController archive (loading, not learning, is under test)."""
    from momentctl.rl import PPOController
    from momentctl.rl.ppo import ppo_class
    from momentctl.rl.vec_env import MomentLatentVecEnv

    task = tasks.get("circle-to-circle")
    env = MomentLatentVecEnv(task, n_envs=1, seed=0)
    model = ppo_class()(
        "MlpPolicy", env, n_steps=16, batch_size=16, device="cpu", seed=0, policy_kwargs=dict(net_arch=[8])
    )
    path = tmp_path_factory.mktemp("arch") / "ppo.zip"
    PPOController(model, task, env.scaling).save(path)
    return path


def _rewrite(src, dst, meta=None, members=None):
    """Copy an archive, changing its metadata (a function of the dict) or replacing members."""
    with zipfile.ZipFile(src) as zf:
        items = {n: zf.read(n) for n in zf.namelist()}
    if meta is not None:
        items["momentctl.json"] = json.dumps(meta(json.loads(items["momentctl.json"]))).encode()
    items.update(members or {})
    with zipfile.ZipFile(dst, "w") as zf:
        for n, b in items.items():
            if b is not None:
                zf.writestr(n, b)
    return dst


def _set(d, path, value):
    *head, last = path.split(".")
    for k in head:
        d = d[k]
    if value is KeyError:
        del d[last]
    else:
        d[last] = value
    return d


def _nan_weights(src, dst):
    from momentctl.rl import PPOController

    c = PPOController.load(src)
    import torch as th

    with th.no_grad():
        next(iter(c.policy.parameters())).view(-1)[0] = float("nan")
    return c.save(dst)


CORRUPTIONS = {
    "truncated zip": (lambda s, d: d.write_bytes(s.read_bytes()[:300]) and d, "not a valid zip archive"),
    "json renamed .zip": (
        lambda s, d: d.write_text('{"format": "momentctl.PPOController"}') and d,
        "not a valid zip archive",
    ),
    "metadata an array": (
        lambda s, d: _rewrite(s, d, members={"momentctl.json": b"[1, 2]"}),
        "member momentctl.json must hold a JSON object, found list",
    ),
    "metadata not json": (
        lambda s, d: _rewrite(s, d, members={"momentctl.json": b"{nope"}),
        "member momentctl.json is not valid JSON",
    ),
    "missing member": (
        lambda s, d: _rewrite(s, d, members={"sb3_model.zip": None}),
        "not a momentctl PPOController archive",
    ),
    "missing task": (lambda s, d: _rewrite(s, d, meta=lambda m: (m.pop("task"), m)[1]), "field task is missing"),
    "missing task.tau": (
        lambda s, d: _rewrite(s, d, meta=lambda m: (_set(m, "task.tau", KeyError), m)[1]),
        "field task.tau is missing",
    ),
    "task.order a string": (
        lambda s, d: _rewrite(s, d, meta=lambda m: (_set(m, "task.order", "4"), m)[1]),
        "field task.order must be an integer >= 1",
    ),
    "missing scaling.scale": (
        lambda s, d: _rewrite(s, d, meta=lambda m: (_set(m, "scaling.scale", KeyError), m)[1]),
        "field scaling.scale is missing",
    ),
    "zero scale": (
        lambda s, d: _rewrite(
            s, d, meta=lambda m: (_set(m, "scaling.scale", [0.0] * len(m["scaling"]["scale"])), m)[1]
        ),
        "field scaling.scale must be positive",
    ),
    "n_tracked 0": (
        lambda s, d: _rewrite(s, d, meta=lambda m: (_set(m, "n_tracked", 0), m)[1]),
        "field n_tracked must be an integer >= 1",
    ),
    "format_version true": (
        lambda s, d: _rewrite(s, d, meta=lambda m: (_set(m, "format_version", True), m)[1]),
        "format_version True not supported",
    ),
    "garbage inner model": (
        lambda s, d: _rewrite(s, d, members={"sb3_model.zip": b"garbage" * 10}),
        "member sb3_model.zip is not a zip archive",
    ),
    "inner zip not a model": (
        lambda s, d: _rewrite(s, d, members={"sb3_model.zip": _zip_of({"x": b"1"})}),
        "member sb3_model.zip is not a loadable SB3 model",
    ),
    "NaN weights": (_nan_weights, "holds NaN or inf"),
}


def _zip_of(members):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for n, b in members.items():
            zf.writestr(n, b)
    return buf.getvalue()


@pytest.mark.parametrize("case", list(CORRUPTIONS))
def test_corrupt_archive_is_a_format_error_naming_file_and_field(case, archive, tmp_path):
    from momentctl.rl import PPOController

    make, needle = CORRUPTIONS[case]
    bad = tmp_path / "bad.zip"
    make(archive, bad)
    with pytest.raises(FormatError) as info:
        PPOController.load(bad)
    assert str(bad) in str(info.value) and needle in str(info.value), str(info.value)
    assert "BytesIO" not in str(info.value)


def test_intact_archive_still_loads(archive):
    from momentctl.rl import PPOController

    c = PPOController.load(archive)
    assert c.scaling.scale.min() > 0 and c.n_tracked == 30


# ------------------------------------------------------------------------------ API checks
def test_format_version_bool_is_refused(tmp_path):
    p = write_json(tmp_path / "x.json", "momentctl.Thing", 1, {})
    doc = json.loads(p.read_text())
    doc["format_version"] = True
    p.write_text(json.dumps(doc))
    with pytest.raises(FormatError, match="format_version True not supported"):
        read_json(p, "momentctl.Thing", 1)


@pytest.mark.parametrize("seeds", [[0.7], [True], [-1], ["1"]])
def test_compare_refuses_non_integer_seeds(seeds):
    from momentctl.compare import ZeroController, compare

    with pytest.raises(ValueError, match="seeds must be integers >= 0"):
        compare(_tiny(), [ZeroController()], seeds=seeds, n_eval=10, bound=False, progress=False)


def test_wasserstein2_survives_huge_and_tiny_coordinates():
    from momentctl.metrics import wasserstein2

    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(40, 2)), rng.normal(size=(40, 2)) + [1.0, 0.0]
    ref = wasserstein2(a, b, np.random.default_rng(1), n=40).value
    assert ref > 0.5
    for s in (1e160, 1e-160, 1e300):
        # Homogeneous: W2(s a, s b) = s W2(a, b); before, 1e160 gave 0.0 (POT: "infeasible").
        got = wasserstein2(a * s, b * s, np.random.default_rng(1), n=40).value
        assert got / s == pytest.approx(ref, rel=1e-12)
    assert wasserstein2(a, b, np.random.default_rng(1), n=40).value == ref  # ordinary inputs: bit-identical path


@pytest.mark.parametrize(
    "action, err",
    [
        ([0.1, 0.2, 0.3], "got shape (3,)"),
        ([0.1], "got shape (1,)"),
        (0.5, "got shape ()"),
        (None, "got shape ()"),
        ([np.nan, 0.0], "finite"),
    ],
)
def test_env_validates_the_action(action, err):
    from momentctl.rl.env import MomentLatentEnv

    env = MomentLatentEnv(_tiny())
    env.reset(seed=0)
    with pytest.raises(ValueError, match=f"action must .*{err.replace('(', '[(]').replace(')', '[)]')}"):
        env.step(action)
    env.step(np.array([0.1, 0.2], dtype=np.float32))  # a valid one still steps


def test_unknown_ipopt_option_is_named():
    from momentctl.ocp import solve_ocp

    with pytest.raises(
        ValueError,
        match=r"solver_options \['bogus_option'\]: IPOPT refused them \(No such IPOPT option: bogus_option\)",
    ):
        solve_ocp(_tiny(), solver_options={"bogus_option": 1})


class _Raises:
    """A policy that fails while acting (after its reset succeeded)."""

    def reset(self, task, rng):
        pass

    def act(self, step, t, tracked):
        if step == 3:
            raise RuntimeError("sensor died")
        return 0.0, 0.1


def test_skip_covers_rollout_failures_and_empty_results_write_a_report(tmp_path):
    from momentctl.compare import ZeroController, as_controller, compare
    from momentctl.workflows import write_comparison

    task = _tiny()
    with pytest.warns(UserWarning, match="failed in the rollout"):
        res = compare(
            task,
            {"zero": ZeroController(), "flaky": as_controller(lambda t, s: _Raises())},
            seeds=(0,),
            n_eval=20,
            w2_n=10,
            bound=False,
            progress=False,
            on_error="skip",
        )
    assert list(res.table["controller"]) == ["zero"]
    assert any("'flaky' failed in the rollout" in n and "sensor died" in n for n in res.notes)
    with pytest.raises(RuntimeError, match="sensor died"):
        compare(
            task,
            {"flaky": as_controller(lambda t, s: _Raises())},
            seeds=(0,),
            n_eval=20,
            w2_n=10,
            bound=False,
            progress=False,
        )

    def broken(t, s):
        raise RuntimeError("no solution")

    with pytest.warns(UserWarning):
        empty = compare(
            task,
            {"a": as_controller(broken), "b": as_controller(lambda t, s: _Raises())},
            seeds=(0,),
            n_eval=20,
            w2_n=10,
            bound=False,
            progress=False,
            on_error="skip",
        )
    assert len(empty.table) == 0
    paths = write_comparison(empty, tmp_path / "run", title="empty")
    report = paths["report"].read_text()
    assert "Nothing ran: no controller produced a result" in report and "no solution" in report
    assert len(pd.read_csv(paths["csv"], comment="#")) == 0
    assert not (tmp_path / "run" / "figures").exists()


# ------------------------------------------------------------------------------ kills during the write phase
def _run_state(out: Path):
    """(seed, controllers, files) of the run in ``out``, asserting its three records agree."""
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert not [f for f in files if f.endswith(".tmp")], files
    table = pd.read_csv(out / "results.csv", comment="#")
    meta = read_json(out / "metadata.json", "momentctl.RunMetadata", 2)
    report = (out / "report.md").read_text()
    seeds = sorted(set(table["seed"]))
    assert seeds == meta["config"]["seeds"] == [meta["seed"]], (seeds, meta["config"])
    assert f"seeds {seeds}" in report
    ctrls = list(table["controller"])
    assert ctrls == meta["config"]["controllers"]
    from momentctl.compare import load_controls

    assert list(load_controls(out / "controls.npz")) == [(c, "nominal", seeds[0]) for c in ctrls]
    return seeds[0], ctrls, files


def _leftovers(parent: Path):
    return sorted(p.name for p in parent.iterdir() if p.name.startswith(".")) + sorted(
        str(p) for p in parent.rglob("*.tmp")
    )


@pytest.fixture(scope="module")
def two_runs():
    from momentctl.compare import CentroidController, ZeroController, compare

    task = _tiny()
    kw = dict(n_eval=20, w2_n=10, bound=False, progress=False)
    a = compare(task, [ZeroController(), CentroidController()], seeds=(0,), **kw)
    b = compare(task, [ZeroController()], seeds=(1,), **kw)  # fewer controllers, another seed
    return a, b


def _quick_figures(monkeypatch):
    """Same figure files through the same atomic writes, without drawing them (seconds each on 2 cores)."""
    from momentctl._io import atomic_open
    from momentctl.compare import figures

    def save_all(res, folder, *, seed=None):
        out = {}
        for role in ("patterns", "rkhs_over_time", "w2_over_time", "controls", "summary_w2", "summary_rkhs_ratio"):
            with atomic_open(Path(folder) / f"{role}.png", "wb") as fh:
                fh.write(b"\x89PNG placeholder")
            out[role] = Path(folder) / f"{role}.png"
        return out

    monkeypatch.setattr(figures, "save_all", save_all)


def test_kill_at_every_write_point_leaves_one_consistent_run(tmp_path, two_runs, monkeypatch, capsys):
    from momentctl.workflows import write_comparison

    _quick_figures(monkeypatch)
    a, b = two_runs
    out = tmp_path / "run"
    write_comparison(a, out, title="A", seed=0)
    state_a = _run_state(out)
    import shutil

    import momentctl._io

    shutil.copytree(out, tmp_path / "count" / "run")
    monkeypatch.setenv("MOMENTCTL_KILL_AT", "count")
    monkeypatch.setattr(momentctl._io, "_KILL_POINTS", 0)
    write_comparison(b, tmp_path / "count" / "run", title="B", seed=1)
    points = capsys.readouterr().out.count("MOMENTCTL_KILL_POINT")  # every file, before and after the swap
    assert points >= 8
    monkeypatch.delenv("MOMENTCTL_KILL_AT")
    seen = set()
    for k in range(1, points + 1):
        pid = os.fork()
        if pid == 0:  # child: write run B and die at write point k
            try:
                momentctl._io._KILL_POINTS = 0
                os.environ["MOMENTCTL_KILL_AT"] = str(k)
                write_comparison(b, out, title="B", seed=1)
            finally:
                os._exit(0)
        _, status = os.waitpid(pid, 0)
        assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL, (k, status)
        state = _run_state(out)  # exactly one run, consistent, whichever it is
        assert state == state_a or state[:2] == (1, ["zero"]), (k, state)
        seen.add(state[0])
        if state[0] == 1:
            write_comparison(a, out, title="A", seed=0)  # back to A for the next kill point
    assert seen == {0, 1}  # killed before the swap: still A; after it: B
    # A rerun cleans what the kills left beside the folder and leaves no temporary file.
    write_comparison(b, out, title="B", seed=1)
    assert _run_state(out)[:2] == (1, ["zero"])
    shutil.rmtree(tmp_path / "count")
    assert _leftovers(tmp_path) == []


def test_failed_write_keeps_the_previous_run(tmp_path, two_runs, monkeypatch):
    from momentctl.compare.core import ComparisonResult
    from momentctl.workflows import write_comparison

    _quick_figures(monkeypatch)
    a, b = two_runs
    out = tmp_path / "run"
    write_comparison(a, out, title="A", seed=0)

    def full(self, path):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(ComparisonResult, "to_csv", full)
    with pytest.raises(OSError, match="No space"):
        write_comparison(b, out, title="B", seed=1)
    assert _run_state(out)[:2] == (0, ["zero", "centroid"])
    assert _leftovers(tmp_path) == []


def test_staged_run_dir_cleans_stale_staging_and_tmp(tmp_path):
    out = tmp_path / "run"
    with staged_run_dir(out) as s:
        (s / "a.txt").write_text("1")
    (tmp_path / ".run.staging-999999999").mkdir()  # a killed run's staging (no such process)
    (out / ".a.txt.x1.tmp").write_text("half")
    with staged_run_dir(out) as s:
        (s / "b.txt").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == [".momentctl-run", "b.txt"]
    assert _leftovers(tmp_path) == []


@pytest.mark.slow
def test_cli_compare_killed_mid_write_then_rerun(tmp_path):
    """The real command, SIGKILLed at write points of its second run into the same folder."""
    out = tmp_path / "cmp"
    cmd = [
        sys.executable,
        "-m",
        "momentctl.cli",
        "compare",
        "circle-to-circle",
        "--n-eval",
        "50",
        "--quick",
        "--out",
        str(out),
    ]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    r = subprocess.run(
        cmd + ["--controllers", "zero", "centroid", "--seeds", "0"], capture_output=True, text=True, env=env
    )
    assert r.returncode == 0, r.stderr
    for k in (1, 6, 11, 12):
        r = subprocess.run(
            cmd + ["--controllers", "zero", "--seeds", "1"],
            capture_output=True,
            text=True,
            env=dict(env, MOMENTCTL_KILL_AT=str(k)),
        )
        assert r.returncode == -signal.SIGKILL, (k, r.returncode, r.stderr[-500:])
        seed, ctrls, _ = _run_state(out)
        assert (seed, ctrls) in ((0, ["zero", "centroid"]), (1, ["zero"])), k
    r = subprocess.run(cmd + ["--controllers", "zero", "--seeds", "1"], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert _run_state(out)[:2] == (1, ["zero"]) and _leftovers(tmp_path) == []


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["compare", "circle-to-circle", "--n-eval", "1e9"], "argument --n-eval: invalid int value: '1e9'"),
        (["solve"], "the following arguments are required: task"),
        (["sim3d", "circle-to-circle", "--robots", "many", "--out", "x"], "argument --robots: invalid int value"),
    ],
)
def test_argparse_errors_are_one_line(argv, needle, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    err = [l for l in capsys.readouterr().err.splitlines() if l.strip()]
    assert info.value.code == 2 and len(err) == 1 and needle in err[0], err


@pytest.mark.slow
def test_cli_train_resume_equals_uninterrupted(tmp_path):
    import torch as th

    from momentctl.rl import PPOController

    base = ["train", "circle-to-circle", "--timesteps", "6400", "--seed", "1"]
    assert main(base + ["--checkpoint-freq", "3200", "--out", str(tmp_path / "a")]) == 0
    ckpt = tmp_path / "a" / "log" / "checkpoints" / "step_000003200.zip"
    assert main(base + ["--resume", str(ckpt), "--out", str(tmp_path / "b")]) == 0
    assert main(base[:-1] + ["2", "--resume", str(ckpt), "--out", str(tmp_path / "c")]) == 2  # another seed
    pa = PPOController.load(tmp_path / "a" / "ppo.zip").policy.state_dict()
    pb = PPOController.load(tmp_path / "b" / "ppo.zip").policy.state_dict()
    assert all(th.equal(pa[k], pb[k]) for k in pa)


def test_ppo_archive_keeps_its_reading_and_refuses_an_unknown_one(archive, tmp_path):
    from momentctl._io import FormatError
    from momentctl.rl import PPOController

    fun = _rewrite(archive, tmp_path / "fun.zip", meta=lambda m: (_set(m, "task.reading", "functional"), m)[1])
    assert PPOController.load(fun).task.reading == "functional"
    assert PPOController.load(archive).task.reading == "independent"
    bad = _rewrite(archive, tmp_path / "bad.zip", meta=lambda m: (_set(m, "task.reading", "sideways"), m)[1])
    with pytest.raises(FormatError, match="task.reading"):
        PPOController.load(bad)
