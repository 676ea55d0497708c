"""Executors: the same table from serial, local processes and Ray; failures named; resumable sweeps."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from momentctl import tasks
from momentctl.compare import (
    CentroidController,
    Controller,
    JobError,
    OCPController,
    ProcessExecutor,
    SerialExecutor,
    ZeroController,
    compare,
    make_executor,
)
from momentctl.controls import ControlSignal

# Short horizon: the OCP builds and solves in a second, evaluations in milliseconds.
TASK = tasks.get("circle-to-circle").with_(T=2.0, tau=0.1)
KW = dict(n_eval=300, seeds=(0, 1), w2_n=100, scenarios=["nominal", "meas-noise"], bound=False, progress=False)


def _controllers():
    # A lambda too: jobs travel with cloudpickle, so plain functions are fine controllers.
    return {
        "zero": ZeroController(),
        "centroid": CentroidController(),
        "ocp-inf": OCPController("quadrature"),
        "east": lambda task, seed: ControlSignal.constant(0.0, 0.2 + 0.1 * seed, task.T, task.tau),
    }


@pytest.fixture(scope="module")
def serial_result():
    return compare(TASK, _controllers(), executor="serial", **KW)


@pytest.fixture(scope="module")
def process_executor():
    # One pool for the module: spawning workers (and their imports) is the slow part.
    with ProcessExecutor(jobs=2) as ex:
        yield ex


@pytest.fixture(scope="module")
def ray_executor():
    pytest.importorskip("ray")
    from momentctl.compare import RayExecutor

    ex = RayExecutor(jobs=2)
    yield ex
    ex.close()


def _same(a, b):
    # Identical tables except the wall-clock compute time, in the same row order.
    pd.testing.assert_frame_equal(a.table.drop(columns="compute_time"), b.table.drop(columns="compute_time"))
    assert list(a.rollouts) == list(b.rollouts)
    for k, ra in a.rollouts.items():
        rb = b.rollouts[k]
        np.testing.assert_array_equal(ra.controls.u, rb.controls.u)
        np.testing.assert_array_equal(ra.controls.v, rb.controls.v)
        np.testing.assert_array_equal(ra.positions, rb.positions)
        np.testing.assert_array_equal(ra.rkhs_curve, rb.rkhs_curve)


def test_serial_table_is_the_per_seed_loop(serial_result):
    t = serial_result.table
    assert len(t) == 4 * 2 * 2
    # Row order: seed, then scenario, then controller (the call's order).
    assert list(t["controller"][:4]) == ["zero", "centroid", "ocp-inf", "east"]
    assert list(t["scenario"][:8]) == ["nominal"] * 4 + ["meas-noise"] * 4
    assert list(t["seed"]) == [0] * 8 + [1] * 8
    # An independent check of one row: the east signal's effort is v^2 T.
    east = t[(t["controller"] == "east") & (t["seed"] == 1)]
    np.testing.assert_allclose(east["effort"], 0.3**2 * TASK.T)
    # Common random numbers across jobs: the W2 floor is one number per seed.
    assert t.groupby("seed")["w2_floor"].nunique().eq(1).all()


def test_processes_equal_serial(serial_result, process_executor):
    res = compare(TASK, _controllers(), executor=process_executor, **KW)
    _same(serial_result, res)


def test_ray_equals_serial(serial_result, ray_executor):
    res = compare(TASK, _controllers(), executor=ray_executor, **KW)
    _same(serial_result, res)


class _Fails(Controller):
    name = "fails"

    def prepare(self, task, seed):
        if seed == 1:
            err = RuntimeError("IPOPT gave up")
            err.status = "Maximum_Iterations_Exceeded"
            raise err
        return ControlSignal.zeros(task.T, task.tau)


@pytest.mark.parametrize("kind", ["processes", "ray"])
def test_failed_job_is_named_or_skipped(kind, request):
    ex = request.getfixturevalue(f"{'ray' if kind == 'ray' else 'process'}_executor")
    with pytest.warns(UserWarning, match="Maximum_Iterations_Exceeded"):
        res = compare(TASK, [ZeroController(), _Fails()], executor=ex, on_error="skip", **KW)
    # Last: a failed job stops the pool's other jobs (the executor starts a fresh pool if used again).
    with pytest.raises(JobError, match=r"controller .fails., seed 1.*IPOPT gave up.*Maximum_Iterations_Exceeded"):
        compare(TASK, [ZeroController(), _Fails()], executor=ex, **KW)
    serial = compare(TASK, [ZeroController(), _Fails()], executor="serial", on_error="skip", **KW)
    _same(serial, res)
    assert res.notes == serial.notes and len(res.notes) == 1
    assert ("fails", "nominal", 1) not in res.rollouts and ("fails", "nominal", 0) in res.rollouts


# ------------------------------------------------------------------------------------- resume
CALLS: list = []
KILL_AT_SEED: list = [None]


class _Killed(BaseException):
    """Stands for SIGKILL: not an Exception, so on_error cannot swallow it."""


class _Counting(Controller):
    def __init__(self, name, v):
        self.name, self.v = name, v

    def prepare(self, task, seed):
        if KILL_AT_SEED[0] == seed:
            raise _Killed
        CALLS.append((self.name, seed))
        return ControlSignal.constant(0.3, self.v + 0.05 * seed, task.T, task.tau)


def _counting():
    return [_Counting("a", 0.1), _Counting("b", 0.2)]


def test_resume_after_killed_sweep_equals_uninterrupted(tmp_path):
    kw = {**KW, "seeds": (0, 1, 2)}
    whole = compare(TASK, _counting(), **kw)
    CALLS.clear()
    KILL_AT_SEED[0] = 1
    with pytest.raises(_Killed):
        compare(TASK, _counting(), resume=tmp_path / "jobs", **kw)  # dies at the first seed-1 job
    assert CALLS == [("a", 0), ("b", 0)]
    assert len(list((tmp_path / "jobs").glob("*.npz"))) == 2
    KILL_AT_SEED[0] = None
    CALLS.clear()
    resumed = compare(TASK, _counting(), resume=tmp_path / "jobs", **kw)
    assert CALLS == [("a", 1), ("b", 1), ("a", 2), ("b", 2)]  # the finished jobs were not redone
    _same(whole, resumed)
    # Everything finished: a third run does no work at all.
    CALLS.clear()
    again = compare(TASK, _counting(), resume=tmp_path / "jobs", **kw)
    assert CALLS == []
    pd.testing.assert_frame_equal(again.table, resumed.table)


def test_resume_reruns_jobs_whose_inputs_changed(tmp_path):
    compare(TASK, _counting(), resume=tmp_path, **KW)
    CALLS.clear()
    res = compare(TASK, [_Counting("a", 0.1), _Counting("b", 0.25)], resume=tmp_path, **KW)
    assert sorted(CALLS) == [("b", 0), ("b", 1)]  # b's parameter changed; a is reused
    CALLS.clear()
    compare(TASK, _counting(), resume=tmp_path, **{**KW, "n_eval": 200})
    assert len(CALLS) == 4  # another evaluation size: nothing reusable
    b = res.table[res.table["controller"] == "b"]
    np.testing.assert_allclose(b["effort"].to_numpy(), [(0.3**2 + (0.25 + 0.05 * s) ** 2) * TASK.T for s in b["seed"]])


def test_make_executor_validates():
    assert isinstance(make_executor(None), SerialExecutor)
    with pytest.raises(ValueError, match="executor must be one of"):
        make_executor("threads")
    with pytest.raises(ValueError, match="address"):
        make_executor("processes", address="auto")
    with pytest.raises(ValueError, match="jobs"):
        make_executor("processes", jobs=0)
    with pytest.raises(ValueError, match="executor must be one of"):
        compare(TASK, [ZeroController()], executor="gpu", **KW)


def test_reproduce_task_resumes_skips_and_starts_fresh(tmp_path, monkeypatch):
    from momentctl import workflows

    monkeypatch.setattr(workflows, "default_controllers", lambda cfg: _counting())
    cfg = workflows.ReproduceConfig(ppo_timesteps=1, seeds=(0, 1), n_eval=300, w2_n=100)
    # Over 4 s the speed limit does not bind, so the reachability LP of each run stays small.
    task = TASK.with_(T=4.0, tau=0.2)
    run = lambda **kw: workflows.reproduce_task(task, tmp_path, cfg, progress=False, **kw)  # noqa: E731
    KILL_AT_SEED[0] = 1
    CALLS.clear()
    try:
        with pytest.raises(_Killed):
            run()
    finally:
        KILL_AT_SEED[0] = None
    CALLS.clear()
    paths = run()
    assert CALLS == [("a", 1), ("b", 1)]
    assert not (tmp_path / task.name / ".jobs").exists()  # per-job files go once the task's files are written
    assert len(pd.read_csv(paths["csv"])) == 4
    CALLS.clear()
    run()
    assert CALLS == []  # written by the same configuration: skipped
    run(fresh=True)
    assert len(CALLS) == 4
