"""Tests of momentctl.rl's environments: the gymnasium env, its registration and the batched VecEnv."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

from momentctl import tasks
from momentctl.controls import ControlSignal
from momentctl.metrics import rkhs_error
from momentctl.moments import rkhs_sq_error, sample_moments
from momentctl.rl import ENV_IDS, MomentLatentEnv
from momentctl.simulate import unicycle_step

pytest.importorskip("stable_baselines3")


def _short(name="circle-to-circle", T=1.0):
    """The task on a shorter horizon (same tau), for fast tests."""
    return tasks.get(name).with_(T=T)


# ---------------------------------------------------------------------------- import and registration
def test_import_momentctl_does_not_import_torch_or_sb3():
    code = (
        "import sys, momentctl, gymnasium; "
        "assert 'momentctl/CircleToCircle-v0' in gymnasium.registry; "
        "bad = [m for m in ('torch', 'stable_baselines3') if m in sys.modules]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_env_checkers_pass_without_warnings(env_id):
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id)
        gym_check(env.unwrapped)
        sb3_check(gym.make(env_id, n_tracked=12).unwrapped, warn=True)
    assert env.unwrapped.task.name == ENV_IDS[env_id]


def test_make_passes_kwargs():
    env = gym.make("momentctl/LineToCluster-v0", n_tracked=7, order=2, collision_penalty=0.5)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (6,)  # 5 moments of order <= 2, plus time
    assert env.unwrapped.tracked_positions.shape == (7, 2)
    assert env.unwrapped.collision_penalty == 0.5


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(n_tracked=0),
        dict(order=0),
        dict(reward_scale="bogus"),
        dict(reward_scale=-1.0),
        dict(collision_penalty=-0.1),
        dict(n_tracked=10, n_population=5),
    ],
)
def test_bad_arguments_raise(kwargs):
    with pytest.raises((ValueError, TypeError)):
        MomentLatentEnv("circle-to-circle", **kwargs)


# ---------------------------------------------------------------------------- episodes
def test_reset_draws_fresh_tracked_sets():
    env = MomentLatentEnv("circle-to-circle")
    env.reset(seed=3)
    a = env.states.copy()
    env.reset(seed=3)
    assert np.array_equal(env.states, a)  # same seed, same set
    env.reset()
    assert not np.allclose(env.states[:, :2], a[:, :2])  # next episode: a fresh set
    env.reset(seed=4)
    assert not np.allclose(env.states[:, :2], a[:, :2])  # other seed, other set
    # The set is a draw from the swarm: on the initial circle, factors in [0.8, 1.2].
    r = np.linalg.norm(env.states[:, :2] - np.array([-1.0, 1.0]), axis=1)
    assert np.allclose(r, 1.0) and np.all((env.beta >= 0.8) & (env.beta <= 1.2))


def test_reward_equals_rkhs_error_and_observation_matches_moments():
    task = tasks.get("line-to-cluster")
    env = MomentLatentEnv(task, collision_penalty=0.0)
    env.reset(seed=0)
    e0 = rkhs_sq_error(task.initial_moments(), task.target_moments(), task.order)
    rng = np.random.default_rng(0)
    for _ in range(5):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        err = rkhs_error(env.tracked_positions, task.target_moments(), task.order)
        assert r == pytest.approx(-err / e0, rel=1e-12)
        assert info["rkhs_error"] == pytest.approx(err, rel=1e-12)
        m = sample_moments(env.tracked_positions, task.order)
        expected = np.clip((m - env.scaling.center) / env.scaling.scale, -10, 10)
        np.testing.assert_allclose(obs[:-1], expected, rtol=1e-5, atol=1e-6)
        assert not term and not trunc
    # The Remark-1 term: reward = -scale * (err - p * sum of raw second moments^2).
    env_p = MomentLatentEnv(task, collision_penalty=0.3, reward_scale=2.0)
    env_p.reset(seed=1)
    _, r, *_ = env_p.step(np.array([0.2, 0.5], dtype=np.float32))
    m = sample_moments(env_p.tracked_positions, task.order)
    second = m[2] ** 2 + m[3] ** 2 + m[4] ** 2  # (2,0), (1,1), (0,2)
    assert r == pytest.approx(
        -2.0 * (rkhs_error(env_p.tracked_positions, task.target_moments(), task.order) - 0.3 * second)
    )


def test_actions_scaled_and_clipped_to_bounds():
    task = tasks.get("circle-to-circle")
    env = MomentLatentEnv(task)
    env.reset(seed=0)
    s0, b = env.states.copy(), env.beta.copy()
    _, _, _, _, info = env.step(np.array([5.0, -7.0], dtype=np.float32))
    assert (info["u"], info["v"]) == (task.u_max, -task.v_max)
    np.testing.assert_allclose(env.states, unicycle_step(s0, b, task.u_max, -task.v_max, task.tau))
    s1 = env.states.copy()
    _, _, _, _, info = env.step(np.array([0.5, 0.25], dtype=np.float32))
    assert info["u"] == pytest.approx(0.5 * task.u_max) and info["v"] == pytest.approx(0.25 * task.v_max)
    np.testing.assert_allclose(env.states, unicycle_step(s1, b, 0.5 * task.u_max, 0.25 * task.v_max, task.tau))


def test_truncation_at_horizon():
    env = MomentLatentEnv(_short(T=0.5))
    env.reset(seed=0)
    flags = [env.step(np.zeros(2, dtype=np.float32))[3] for _ in range(10)]
    assert flags == [False] * 9 + [True]
    with pytest.raises(RuntimeError):
        env.step(np.zeros(2, dtype=np.float32))


def test_population_reward_and_terminal_weight():
    task = _short(T=0.5)
    env = MomentLatentEnv(
        task, n_tracked=5, n_population=60, reward_on="population", terminal_weight=4.0, reward_scale=1.0
    )
    env.reset(seed=2)
    tf = task.target_moments()
    for _step in range(task.n_steps):
        _, r, _, trunc, info = env.step(np.array([0.4, 0.6], dtype=np.float32))
        pop = rkhs_error(env.states[:, :2], tf, task.order)
        assert info["population_rkhs_error"] == pytest.approx(pop)
        assert r == pytest.approx(-(5.0 if trunc else 1.0) * pop)
    with pytest.raises(ValueError, match="n_population"):
        MomentLatentEnv(task, reward_on="population")


def test_swarm_reward_is_the_infinite_swarms_error():
    from momentctl.simulate import ensemble_moments

    task = _short("line-to-cluster", T=0.5)
    env = MomentLatentEnv(task, reward_on="swarm", reward_scale=1.0)
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    acts = rng.uniform(-1, 1, (task.n_steps, 2)).astype(np.float32)
    rewards = [env.step(a)[1] for a in acts]
    sig = ControlSignal(task.times, acts[:, 0] * task.u_max, acts[:, 1] * task.v_max)
    m = ensemble_moments(task.swarm, sig, task.order)  # independent reference: the foundation's infinite swarm
    np.testing.assert_allclose(rewards, -rkhs_sq_error(m[1:], task.target_moments(), task.order), rtol=1e-9)


def test_population_tracks_first_robots():
    env = MomentLatentEnv("circle-to-circle", n_tracked=5, n_population=50)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.3, 0.3], dtype=np.float32))
    assert env.states.shape == (50, 3)
    tf = tasks.get("circle-to-circle").target_moments()
    assert info["population_rkhs_error"] == pytest.approx(rkhs_error(env.states[:, :2], tf, 4))
    assert info["rkhs_error"] == pytest.approx(rkhs_error(env.states[:5, :2], tf, 4))


# ---------------------------------------------------------------------------- batched VecEnv
def test_vec_env_matches_single_envs_step_for_step():
    from momentctl.rl import MomentLatentVecEnv

    task = _short("cluster-to-two-clusters", T=0.5)  # 10 steps per episode
    n_envs, seed = 3, 11
    kw = dict(n_tracked=9, collision_penalty=0.1, n_population=40, reward_on="population", terminal_weight=3.0)
    venv = MomentLatentVecEnv(task, n_envs=n_envs, seed=seed, **kw)
    envs = [MomentLatentEnv(task, **kw) for _ in range(n_envs)]
    vobs = venv.reset()
    sobs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)])
    np.testing.assert_array_equal(vobs, sobs)
    rng = np.random.default_rng(0)
    for _step in range(25):  # crosses two automatic resets
        acts = rng.uniform(-1.3, 1.3, (n_envs, 2)).astype(np.float32)
        vobs, vrew, vdone, vinfo = venv.step(acts)
        for i, e in enumerate(envs):
            o, r, term, trunc, info = e.step(acts[i])
            assert vdone[i] == (term or trunc)
            assert vrew[i] == pytest.approx(r, rel=1e-6)
            if trunc:
                np.testing.assert_array_equal(vinfo[i]["terminal_observation"], o)
                assert vinfo[i]["TimeLimit.truncated"]
                o, _ = e.reset()
            np.testing.assert_array_equal(vobs[i], o)


def test_vec_env_sb3_checks():
    from stable_baselines3.common.vec_env import VecEnv

    from momentctl.rl import MomentLatentVecEnv

    venv = MomentLatentVecEnv("circle-to-circle", n_envs=4, seed=0)
    assert isinstance(venv, VecEnv)
    obs = venv.reset()
    assert obs.shape == (4, 15) and obs.dtype == np.float32
    assert venv.observation_space.contains(obs[0])
    assert venv.get_attr("n_tracked") == [30] * 4
