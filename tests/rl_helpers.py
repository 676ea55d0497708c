"""Helpers shared by the curriculum and heading tests (tests/test_rl_curriculum.py); not a test module."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from momentctl import tasks


def short_task(name: str = "circle-to-circle", T: float = 0.5, heading: float = 0.0):
    """``tasks.get(name)`` cut to horizon ``T``, its swarm's initial heading set to ``heading`` (rad) if nonzero."""
    t = tasks.get(name).with_(T=T)
    return t if heading == 0.0 else t.with_(swarm=replace(t.swarm, heading=heading))


def mean_heading(env_like, states) -> np.ndarray:
    """Weighted mean heading of the infinite swarm's quadrature nodes (an exact E over beta)."""
    w = env_like.ensemble.weights
    return np.sum(states[..., 2] * w, axis=-1) / np.sum(w)


def closed_loop_and_training_env(task, ctrl, env_kwargs: dict, *, single: bool = False):
    """``ctrl`` in closed loop on 30 fresh robots, and its training VecEnv stepped by the same policy on them.

    Returns ``(robots, out, applied, single_env)``: the robots (``task.swarm.sample(30, default_rng(7))``; the
    closed loop then continues that generator), the closed-loop result, the VecEnv's (u, v) at the last simulator step
    of every decision (shape (n_decisions, 2)), and, with ``single=True``, a plain ``MomentLatentEnv`` stepped in
    lockstep (no auto-reset, so its final robots stay readable; else None).
    """
    from momentctl.controllers import run_closed_loop
    from momentctl.rl import MomentLatentEnv, MomentLatentVecEnv

    rng = np.random.default_rng(7)
    robots = task.swarm.sample(30, rng)
    out = run_closed_loop(task, robots, ctrl, rng, n_tracked=30)
    env = MomentLatentVecEnv(task, n_envs=1, seed=0, **env_kwargs)
    env.reset()
    obs = env.set_robots(robots.states[None], robots.beta[None])
    one = None
    if single:
        one = MomentLatentEnv(task, n_tracked=30, **env_kwargs)
        one.reset(seed=0)
        sobs = one.set_robots(robots.states, robots.beta)
    applied = []
    for _ in range(env.template.n_decisions):
        obs, _, _, info = env.step(ctrl.normalized_actions(obs))
        applied.append((info[0]["u"], info[0]["v"]))
        if one is not None:
            sobs = one.step(ctrl.normalized_actions(sobs))[0]
    return robots, out, np.array(applied), one
