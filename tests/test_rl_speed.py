"""The fast paths of the learners' training keep results bit for bit: the plan cache (hit == miss == cache off), the cached pattern moments, the law-only observation
without sample moments, the evidence filter's features before its decision, the cloning steps' mean action."""

from __future__ import annotations

import numpy as np
import pytest

import momentctl as mc
from momentctl import ocp, tasks
from momentctl.controls import ControlSignal
from momentctl.moments import convolve_moments, sample_moments, weighted_moments

TOL = {"tol": 1e-10}


@pytest.fixture(scope="module")
def small():
    """circle-to-circle on a 20-step grid, 8 nodes: an OCP in about a second."""
    task = tasks.get("circle-to-circle").with_(T=2.0, tau=0.1)
    return task, ocp.solve_ocp(task, nodes=8, solver_options=TOL)


def test_plan_cache_hit_is_the_solved_plan(small, monkeypatch):
    from momentctl import mpc

    task, design = small
    law = mc.distributions.Uniform(0.6, 1.4)
    mpc.clear_plan_cache()
    calls = []
    real = mpc._plan_for_law
    monkeypatch.setattr(mpc, "_plan_for_law", lambda *a, **k: calls.append(k.get("seed")) or real(*a, **k))
    miss = mpc.plan_for_law(task, law, design.controls, 4, nodes=8, solver_options=TOL)
    off = mpc.plan_for_law(task, law, design.controls, 4, nodes=8, solver_options=TOL, cache=False)
    assert len(calls) == 2
    np.testing.assert_array_equal(miss.u, off.u)  # a solve is deterministic: what a hit returns is a solve's plan
    np.testing.assert_array_equal(miss.v, off.v)
    hit = mpc.plan_for_law(task, law, design.controls, 4, nodes=8, solver_options=TOL)
    # One start (the guess) converged: the seed changes nothing, so another seed hits too.
    other_seed = mpc.plan_for_law(task, law, design.controls, 4, nodes=8, solver_options=TOL, seed=5)
    assert len(calls) == 2
    for c in (hit, other_seed):
        np.testing.assert_array_equal(c.u, off.u)
        np.testing.assert_array_equal(c.v, off.v)
        np.testing.assert_array_equal(c.times, task.times)
    # Anything the plan depends on is in the key: another prefix, law or solver option is solved anew.
    mpc.plan_for_law(task, law, design.controls, 3, nodes=8, solver_options=TOL)
    mpc.plan_for_law(task, mc.distributions.Uniform(0.7, 1.3), design.controls, 4, nodes=8, solver_options=TOL)
    mpc.plan_for_law(task, law, design.controls, 4, nodes=6, solver_options=TOL)
    assert len(calls) == 5
    # Several starts: the seed picks the perturbations, so it is part of the key.
    mpc.plan_for_law(task, law, design.controls, 4, nodes=8, solver_options=TOL, n_starts=2, seed=1)
    mpc.plan_for_law(task, law, design.controls, 4, nodes=8, solver_options=TOL, n_starts=2, seed=2)
    mpc.plan_for_law(task, law, design.controls, 4, nodes=8, solver_options=TOL, n_starts=2, seed=1)
    assert calls[5:] == [1, 2]
    mpc.clear_plan_cache()
    assert not mpc._PLAN_CACHE


def test_ensemble_moments_with_cached_initial_moments_are_the_convolution(rng):
    for name in ("line-to-cluster", "circle-to-circle"):
        task = tasks.get(name)
        ens = task.swarm.quadrature()
        pos = rng.normal(size=(3, ens.n_nodes, 2))
        for order in (2, task.order):
            ref = convolve_moments(task.swarm.initial.moments(order), weighted_moments(pos, ens.weights, order), order)
            np.testing.assert_array_equal(ens.moments(pos, order), ref)
            np.testing.assert_array_equal(ens.moments(pos, order), ref)  # second call: from the cache
        with pytest.raises(ValueError):
            ens.initial_moments(order)[0] = 1.0  # read-only: a caller cannot corrupt it


def test_law_only_observation_is_the_same_without_sample_moments(rng):
    from momentctl.latent import ObservationScaling

    task = tasks.get("line-to-cluster")
    sc = ObservationScaling.for_task(task).with_law(3, moments=False)
    pos = rng.normal(size=(4, 30, 2))
    law = rng.normal(size=(4, 3))
    ref = sc.observe_moments(sample_moments(pos, sc.order), 7, law)
    np.testing.assert_array_equal(sc.observe(pos, 7, law), ref)
    with_m = ObservationScaling.for_task(task).with_law(3)
    np.testing.assert_array_equal(
        with_m.observe(pos, 7, law), with_m.observe_moments(sample_moments(pos, with_m.order), 7, law)
    )


def test_evidence_filter_features_before_and_at_the_decision():
    """Zeros of the batch's shape before the decision step, then the evidence of the filter's features there, held."""
    from momentctl.identification import EvidenceFilter, OnlineBetaFilter, evidence_features

    task = tasks.get("line-to-cluster").with_(T=1.0)
    robots = task.swarm.sample(5 * 30, np.random.default_rng(3))
    st, beta = robots.states.reshape(5, 30, 3), robots.beta.reshape(5, 30)
    f = EvidenceFilter(OnlineBetaFilter.for_task(task), task.swarm.beta, 4)
    ref = OnlineBetaFilter.for_task(task)
    f.reset(st[..., :2])
    ref.reset(st[..., :2])
    u, v = np.full(5, 0.5), np.full(5, 0.8)
    for k in range(7):
        if k < 4:
            np.testing.assert_array_equal(f.law_features(), np.zeros((5, 3)))
        elif k == 4:
            decided = evidence_features(ref.law_features(), task.swarm.beta, 30)
            assert np.any(decided != 0)
        if k >= 4:
            np.testing.assert_array_equal(f.law_features(), decided)
        st = mc.simulate.unicycle_step(st, beta, u[:, None], v[:, None], task.tau)
        f.update(u, v, st[..., :2])
        ref.update(u, v, st[..., :2])


def test_cloning_mean_action_is_the_distribution_mean_with_the_same_gradients():
    pytest.importorskip("stable_baselines3")
    import torch as th

    from momentctl.rl import MomentLatentVecEnv
    from momentctl.rl.ppo import ppo_class
    from momentctl.rl.warmstart import policy_mean_action

    env = MomentLatentVecEnv(tasks.get("circle-to-circle").with_(T=0.5), n_envs=2, seed=0)
    model = ppo_class()(
        "MlpPolicy",
        env,
        n_steps=8,
        batch_size=8,
        seed=0,
        device="cpu",
        policy_kwargs=dict(net_arch=dict(pi=[16, 16], vf=[16, 16]), log_std_init=-2.0),
    )
    pol = model.policy
    obs = th.as_tensor(np.random.default_rng(0).normal(size=(32, env.observation_space.shape[0])).astype(np.float32))
    grads = []
    for f in (lambda o: pol.get_distribution(o).distribution.mean, policy_mean_action(pol)):
        pol.zero_grad()
        out = f(obs)
        (out**2).sum().backward()
        grads.append((out.detach().clone(), [p.grad.clone() for p in pol.parameters() if p.grad is not None]))
    assert th.equal(grads[0][0], grads[1][0])
    assert len(grads[0][1]) == len(grads[1][1]) and all(th.equal(a, b) for a, b in zip(grads[0][1], grads[1][1]))


def test_robust_training_from_a_cached_plan_is_bit_identical(monkeypatch):
    """Cache miss (first training) and hit (second, same seed): the same wide plan and the same policy."""
    pytest.importorskip("stable_baselines3")
    import torch as th

    from momentctl import mpc
    from momentctl.rl.train import train_ppo

    task = tasks.get("line-to-cluster").with_(T=0.5)
    t = task.times[:-1] / task.T
    fast = ControlSignal(task.times, 0.8 * np.sin(2 * np.pi * t), 0.8 + 0.1 * np.cos(np.pi * t))
    kw = dict(
        seed=0,
        n_envs=2,
        progress_bar=False,
        eval_freq=1,
        eval_sets=2,
        batch_size=20,
        n_epochs=2,
        randomize=True,
        warm_start=fast,
        bc_n_sets=8,
        bc_epochs=4,
    )
    mpc.clear_plan_cache()
    solves = []
    real = mpc._plan_for_law
    monkeypatch.setattr(mpc, "_plan_for_law", lambda *a, **k: solves.append(1) or real(*a, **k))
    a = train_ppo(task, 40, **kw)
    assert len(solves) == 1 and len(mpc._PLAN_CACHE) == 1
    b = train_ppo(task, 40, **kw)
    assert len(solves) == 1  # the second training's wide plan came from the cache
    np.testing.assert_array_equal(a.alt_controls.u, b.alt_controls.u)
    pa, pb = a.policy.state_dict(), b.policy.state_dict()
    assert all(th.equal(pa[k], pb[k]) for k in pa)
    assert a.history["evals"] == b.history["evals"]
    obs = np.random.default_rng(1).normal(size=(16, a.scaling.obs_dim)).astype(np.float32)
    np.testing.assert_array_equal(
        a.normalized_actions(obs, deterministic=True), b.normalized_actions(obs, deterministic=True)
    )
    mpc.clear_plan_cache()
