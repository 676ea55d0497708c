"""Trade-off probe for APG: train once and print the infinite swarm's final RKHS ratio under three beta laws.

Usage: .venv/bin/python benchmarks/bench_apg_tradeoff.py TASK ITERATIONS '{"batch": 16, ...}'   (train_apg kwargs as JSON)

Prints, for the warm start (the OCP on the infinite swarm) and the trained APG policy, the mean
||m(T) - m_F||^2 / ||m(0) - m_F||^2 of the infinite swarm (quadrature, 16 nodes) over 64 fixed
episodes (fresh 30 tracked robots each) under the task's law, TruncatedNormal(1.1, 0.08) on
[0.8, 1.2] and Uniform(0.7, 1.3), plus the training wall time and the validation history.
"""

import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import json
import time

import numpy as np
import torch

torch.set_num_threads(1)
import momentctl as mc
from momentctl.apg import train_apg
from momentctl.apg.controller import make_law_filter
from momentctl.apg.torch_sim import SwarmMoments
from momentctl.apg.train import _Episodes, rollout_loss
from momentctl.distributions import TruncatedNormal, Uniform
from momentctl.moments import rkhs_sq_error
from momentctl.ocp import solve_ocp

name, its = sys.argv[1], int(sys.argv[2])
kw = json.loads(sys.argv[3]) if len(sys.argv) > 3 else {}
task = mc.tasks.get(name)
t0 = time.time()
sol = solve_ocp(task)
print("ocp", round(time.time() - t0, 1), flush=True)
t0 = time.time()
pol = train_apg(task, its, warm_start=sol, **kw)
wall = time.time() - t0
ocp0 = train_apg(task, 0, warm_start=sol, eval_batch=2, anchors=None, observe_law=False, observe_moments=True)
ens = task.swarm.quadrature(16)
sm = SwarmMoments(ens.initial.moments(task.order), task.target_moments(), task.order)
e0 = float(rkhs_sq_error(task.initial_moments(), task.target_moments(), task.order))
out = {
    "wall": round(wall, 1),
    "best_it": pol.history["best_iteration"],
    "vn": ["%.1e" % x for x in pol.history["val_nominal"]],
    "vl": ["%.3f" % x for x in pol.history["val_loss"]],
}
for lab, law in [("nom", None), ("skew", TruncatedNormal(1.1, 0.08, 0.8, 1.2)), ("wide", Uniform(0.7, 1.3))]:
    eps = _Episodes(task, [] if law is None else [law], 0.0, 30, 16, (0.0, 0.0))
    bt = eps.draw(64, np.random.default_rng(123))
    with torch.no_grad():
        r = []
        for p in (ocp0, pol):
            _, fin = rollout_loss(
                p.net,
                sm,
                task,
                bt,
                30,
                e0,
                0.0,
                power=1.0,
                law_filter=make_law_filter(task) if p.observes_law else None,
            )
            r.append(float((fin / e0).mean()))
    out[lab] = "ocp %.2e apg %.2e" % tuple(r)
print(kw, its, out, flush=True)
