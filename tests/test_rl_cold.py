"""Tests of the cold-start PPO settings: action repeat (env, VecEnv, controller, budget), the rewards and the configs."""

from __future__ import annotations

import numpy as np
import pytest

from momentctl import tasks
from momentctl.rl import MomentLatentEnv

pytest.importorskip("stable_baselines3")


def _short(name="circle-to-circle", T=1.0):
    return tasks.get(name).with_(T=T)


@pytest.mark.parametrize("k", [3, 4])  # 4 does not divide the 10 steps: the last decision holds 2 steps
def test_action_repeat_equals_holding_the_action_k_steps(k):
    """An env with action_repeat=k is the k=1 env with each action held k steps and the rewards summed."""
    from momentctl.rl import MomentLatentVecEnv

    task = _short("cluster-to-two-clusters", T=0.5)  # 10 steps
    kw = dict(n_tracked=9, reward_on="swarm", terminal_weight=3.0, collision_penalty=0.1)
    n_envs, seed = 3, 5
    rep = MomentLatentVecEnv(task, n_envs=n_envs, seed=seed, action_repeat=k, **kw)
    one = MomentLatentVecEnv(task, n_envs=n_envs, seed=seed, **kw)
    single = MomentLatentEnv(task, action_repeat=k, **kw)
    assert rep.template.n_decisions == -(-task.n_steps // k)
    np.testing.assert_array_equal(rep.reset(), one.reset())
    sobs, _ = single.reset(seed=seed)
    np.testing.assert_array_equal(sobs, one._last_obs[0])
    rng = np.random.default_rng(0)
    for _episode in range(2):  # crosses an automatic reset
        for d in range(rep.template.n_decisions):
            a = rng.uniform(-1.2, 1.2, (n_envs, 2)).astype(np.float32)
            held = min(k, task.n_steps - d * k)
            total = np.zeros(n_envs)
            for _ in range(held):
                o1, r1, done1, info1 = one.step(a)
                total += r1
            o, r, done, info = rep.step(a)
            so, sr, _, strunc, sinfo = single.step(a[0])
            np.testing.assert_allclose(r, total, rtol=1e-5)
            assert sr == pytest.approx(total[0], rel=1e-5)
            np.testing.assert_array_equal(done, done1)
            assert strunc == bool(done1[0]) == (d == rep.template.n_decisions - 1)
            np.testing.assert_array_equal(o, o1)
            assert [i["swarm_rkhs_error"] for i in info] == [i["swarm_rkhs_error"] for i in info1]
            if done[0]:
                np.testing.assert_array_equal(info[0]["terminal_observation"], so)
                so, _ = single.reset()
            np.testing.assert_array_equal(so, o[0])
        np.testing.assert_array_equal(rep.states, one.states)


def test_action_repeat_validated():
    task = _short(T=0.5)
    for bad in (0, 11, 2.5):
        with pytest.raises((ValueError, TypeError), match="action_repeat"):
            MomentLatentEnv(task, action_repeat=bad)


def test_controller_holds_its_decisions_like_the_env_and_budget_counts_simulator_steps(tmp_path):
    """In closed loop the controller decides every k steps, from what it sees then, as in training."""
    from momentctl.controllers import run_closed_loop
    from momentctl.rl import MomentLatentVecEnv, PPOController
    from momentctl.rl.train import train_ppo

    task = _short(T=0.5)
    k = 3
    ctrl = train_ppo(
        task,
        120,
        seed=3,
        n_envs=4,
        progress_bar=False,
        eval_freq=0,
        batch_size=8,
        log_std_init=0.0,
        env_kwargs={"action_repeat": k},
    )
    assert ctrl.action_repeat == k
    # 120 simulator steps = 3 episodes x 4 envs x 10 steps = 3 rollouts of 4 envs x 4 decisions.
    assert ctrl.history["timesteps"] == 120 and ctrl.model.num_timesteps == 48
    rng = np.random.default_rng(7)
    robots = task.swarm.sample(30, rng)
    res = run_closed_loop(task, robots, ctrl, rng, n_tracked=30)
    u, v = res.controls.u, res.controls.v
    for start in range(0, task.n_steps, k):  # held within a block; the blocks differ
        assert np.all(u[start : start + k] == u[start]) and np.all(v[start : start + k] == v[start])
    assert len(set(np.round(u[::k], 12))) > 1
    # The same inputs as the VecEnv applies when stepping the policy on the same robots.
    env = MomentLatentVecEnv(task, n_envs=1, seed=0, action_repeat=k)
    env.reset()
    obs = env.set_robots(robots.states[None], robots.beta[None])
    applied = []
    for _ in range(env.template.n_decisions):
        obs, _, _, info = env.step(ctrl.normalized_actions(obs))
        applied.append(info[0]["u"])
    np.testing.assert_allclose(u[k - 1 :: k], applied[: len(u[k - 1 :: k])], rtol=1e-12)
    # Saved and loaded, it acts the same (action_repeat is in the archive).
    back = PPOController.load(ctrl.save(tmp_path / "c.zip"), task)
    assert back.action_repeat == k
    res2 = run_closed_loop(task, robots, back, np.random.default_rng(7), n_tracked=30)
    np.testing.assert_array_equal(res2.controls.u, u)
    with pytest.raises(ValueError, match="action_repeat"):
        from momentctl.controls import ControlSignal

        train_ppo(
            task,
            40,
            n_envs=4,
            progress_bar=False,
            eval_freq=0,
            warm_start=ControlSignal.zeros(T=0.5),
            env_kwargs={"action_repeat": 2},
        )


def test_named_configs():
    from momentctl.rl.train import CONFIGS, train_ppo

    assert {"default", "paper", "normalized"} <= set(CONFIGS)
    with pytest.raises(ValueError, match="config"):
        train_ppo(_short(T=0.5), 40, config="bogus")


@pytest.mark.parametrize("reward_on", ["swarm", "tracked"])
def test_potential_reward_telescopes_to_the_final_error(reward_on):
    """sum_t g^t r_t = g^n (1 + w / g) Phi(s_T) - Phi(s_0), Phi = -scale * error; VecEnv == single env."""
    from momentctl.rl import MomentLatentVecEnv

    task = _short("line-to-cluster", T=0.5)  # 10 steps
    g, w, k = 0.9, 2.0, 3
    kw = dict(
        n_tracked=9, reward_on=reward_on, potential_gamma=g, terminal_weight=w, action_repeat=k, terminal_horizon=True
    )
    venv = MomentLatentVecEnv(task, n_envs=2, seed=4, **kw)
    env = MomentLatentEnv(task, **kw)
    venv.reset()
    env.reset(seed=4)
    e0 = {"swarm": rkhs0(task), "tracked": None}[reward_on]
    if e0 is None:
        from momentctl.moments import rkhs_sq_error, sample_moments

        e0 = float(rkhs_sq_error(sample_moments(env.tracked_positions, task.order), task.target_moments(), task.order))
    rng = np.random.default_rng(1)
    ret, sret = np.zeros(2), 0.0
    n = env.n_decisions
    for d in range(n):
        a = rng.uniform(-1, 1, (2, 2)).astype(np.float32)
        _, r, done, info = venv.step(a)
        _, sr, term, trunc, sinfo = env.step(a[0])
        assert sr == pytest.approx(float(r[0]), rel=1e-5, abs=1e-6)
        ret += g**d * r
        sret += g**d * sr
    # Terminal horizon: terminated, not a time limit (no bootstrapping of the last value).
    assert term and not trunc and done.all() and info[0]["TimeLimit.truncated"] is False
    scale = env.reward_scale
    key = "swarm_rkhs_error" if reward_on == "swarm" else "rkhs_error"
    expect = g**n * (1 + w / g) * (-scale * sinfo[key]) + scale * e0
    assert sret == pytest.approx(expect, rel=1e-9)
    assert ret[0] == pytest.approx(expect, rel=1e-5)


def rkhs0(task):
    from momentctl.moments import rkhs_sq_error

    return float(rkhs_sq_error(task.initial_moments(), task.target_moments(), task.order))


def test_log_reward_is_the_log_of_the_linear_cost():
    """reward_transform='log': r = -log(scale * cost) step for step, on the same robots and actions."""
    from momentctl.rl import MomentLatentVecEnv

    task = _short("circle-to-circle", T=0.5)
    kw = dict(n_tracked=9, reward_on="swarm", action_repeat=1)
    lin = MomentLatentVecEnv(task, n_envs=2, seed=3, **kw)
    log = MomentLatentVecEnv(task, n_envs=2, seed=3, reward_transform="log", **kw)
    single = MomentLatentEnv(task, reward_transform="log", **kw)
    lin.reset(), log.reset(), single.reset(seed=3)
    rng = np.random.default_rng(2)
    for _ in range(task.n_steps):
        a = rng.uniform(-1, 1, (2, 2)).astype(np.float32)
        _, rl, _, info = lin.step(a)
        _, rg, _, _ = log.step(a)
        _, rs, *_ = single.step(a[0])
        np.testing.assert_allclose(rg, -np.log(-rl.astype(float)), rtol=1e-5, atol=1e-5)
        # and the cost is the infinite swarm's error, scaled by 1 / (initial error)
        np.testing.assert_allclose(rg, -np.log([i["swarm_rkhs_error"] / rkhs0(task) for i in info]), rtol=1e-5)
        assert rs == pytest.approx(float(rg[0]), rel=1e-5, abs=1e-6)
    with pytest.raises(ValueError, match="reward_transform"):
        MomentLatentEnv(task, reward_transform="sqrt")
    with pytest.raises(ValueError, match="collision_penalty"):
        MomentLatentEnv(task, reward_transform="log", collision_penalty=0.1)
