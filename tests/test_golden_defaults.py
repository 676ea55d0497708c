"""Golden values of the default learners: W2 / RKHS / effort at reduced scale, pinned to 1e-9 relative.

Every default learner of the controller line-up (:func:`momentctl.workflows.default_controllers`)
-- cold PPO (``config="default"`` and ``config="paper"``), the warm residual start, the robust
gated start (``randomize=True``) and APG -- is trained at a reduced scale (short horizon, few
timesteps, few environments) on two tasks under both readings, and evaluated by
:func:`momentctl.compare.compare` on a small swarm. The numbers must stay what they were when
``tests/data/golden_defaults.json`` was written: a refactor of the learners that changes a default
result fails here. Torch runs single-threaded and everything is seeded, so the values are
reproducible to rounding.

Regenerate (only when a default is changed on purpose, and say so in the commit)::

    python tests/test_golden_defaults.py --regen
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data" / "golden_defaults.json"
TASKS = ("circle-to-circle", "cluster-to-two-clusters")
READINGS = ("independent", "functional")
LEARNERS = ("ppo-cold", "ppo-paper", "ppo-warm", "ppo-robust", "apg")
METRICS = ("rkhs_final", "rkhs_ratio", "rkhs_ratio_hi", "w2", "effort")
RTOL = 1e-9


def _task(name: str, reading: str):
    from momentctl import tasks

    return tasks.get(name, reading=reading).with_(T=1.0)


def _signal(task):
    """A smooth deterministic open-loop plan (the warm start; an OCP solve is not needed to pin the learners)."""
    from momentctl.controls import ControlSignal

    t = task.times[:-1] / task.T
    return ControlSignal(
        task.times, 0.6 * task.u_max * np.sin(2 * np.pi * t), 0.5 * task.v_max * (1.0 + 0.2 * np.cos(np.pi * t))
    )


def _train(learner: str, task):
    """The learner's default training at reduced scale (the budgets shrink, the settings stay the defaults)."""
    import torch

    from momentctl.apg import train_apg
    from momentctl.rl import train_ppo

    torch.set_num_threads(1)
    small = dict(seed=0, progress_bar=False, n_envs=2, eval_sets=2)
    if learner == "ppo-cold":
        return train_ppo(task, 160, **small)
    if learner == "ppo-paper":
        return train_ppo(task, 80, config="paper", **small)
    if learner == "ppo-warm":
        return train_ppo(task, 80, warm_start=_signal(task), bc_n_sets=4, bc_epochs=2, **small)
    if learner == "ppo-robust":
        return train_ppo(task, 80, warm_start=_signal(task), randomize=True, bc_n_sets=4, bc_epochs=2, **small)
    if learner == "apg":
        return train_apg(task, 2, warm_start=_signal(task), batch=2, nodes=6, eval_every=1, eval_batch=2, seed=0)
    raise ValueError(learner)


def compute(task_name: str, reading: str) -> dict:
    """``{learner: {metric: value}}`` of the default learners on one task and reading."""
    from momentctl.compare import compare

    task = _task(task_name, reading)
    pols = {name: _train(name, task) for name in LEARNERS}
    res = compare(
        task,
        {n: (lambda p: lambda task, seed: p)(p) for n, p in pols.items()},
        n_eval=300,
        seeds=(0,),
        w2_n=100,
        bound=False,
        progress=False,
        keep_robots=1,
        collision_robots=2,
    )
    table = res.table.set_index("controller")
    return {n: {m: float(table.loc[n, m]) for m in METRICS} for n in LEARNERS}


def _stored() -> dict:
    return json.loads(DATA.read_text(encoding="utf-8"))


@pytest.mark.parametrize("reading", READINGS)
@pytest.mark.parametrize("task_name", TASKS)
def test_default_learners_unchanged(task_name, reading):
    pytest.importorskip("torch")
    want = _stored()["values"][f"{task_name}/{reading}"]
    got = compute(task_name, reading)
    for learner in LEARNERS:
        for m in METRICS:
            w, g = want[learner][m], got[learner][m]
            assert np.isclose(g, w, rtol=RTOL, atol=0.0), f"{learner} {m} on {task_name}/{reading}: {g!r} != {w!r}"


def _regen() -> None:
    from momentctl._io import write_json

    values = {f"{t}/{r}": compute(t, r) for t in TASKS for r in READINGS}
    write_json(DATA, "momentctl.tests.golden_defaults", 1, {"values": values})
    print(f"wrote {DATA}")


if __name__ == "__main__":
    if sys.argv[1:] != ["--regen"]:
        raise SystemExit("usage: python tests/test_golden_defaults.py --regen")
    _regen()
