"""Tests of the nominal-heading observation (momentctl.rl.features) and the initial-heading curriculum (momentctl.rl.curriculum)."""

from __future__ import annotations

import numpy as np
import pytest

from momentctl.rl import MomentLatentEnv

pytest.importorskip("stable_baselines3")

from rl_helpers import closed_loop_and_training_env  # noqa: E402
from rl_helpers import mean_heading as _mean_heading  # noqa: E402
from rl_helpers import short_task as _short  # noqa: E402


@pytest.mark.parametrize("k", [1, 3])
def test_heading_feature_is_the_nominal_heading_of_the_broadcast_inputs(k):
    """cos/sin of theta0 + mu0 U(t), U = sum of the applied turn rates times tau, = the swarm's mean heading."""
    task = _short(heading=0.4)
    env = MomentLatentEnv(task, n_tracked=7, observe_heading=True, action_repeat=k, reward_on="swarm")
    assert env.scaling.heading == 3 and env.observation_space.shape == (env.scaling.obs_dim,)
    sl = slice(env.scaling.obs_dim - 1 - 3, env.scaling.obs_dim - 1)  # before the time feature
    obs, _ = env.reset(seed=2)
    np.testing.assert_allclose(obs[sl], [np.cos(0.4), np.sin(0.4), 0.0], atol=1e-7)
    rng = np.random.default_rng(1)
    applied = []
    done = False
    while not done:
        a = rng.uniform(-1, 1, 2)
        obs, _, term, trunc, info = env.step(a)
        done = term or trunc
        applied += [info["u"]] * min(k, task.n_steps - len(applied))
        U = np.sum(applied) * task.tau
        h = 0.4 + task.swarm.beta.mean() * U
        np.testing.assert_allclose(obs[sl], [np.cos(h), np.sin(h), U / np.pi], atol=2e-6)
        # Independent reference: theta is linear in beta, so E[theta] over the law = theta0 + mu0 U.
        assert _mean_heading(env, env.swarm_states) == pytest.approx(h, abs=1e-9)
        assert len(env.observation_space.low) == obs.size and env.observation_space.contains(obs)


def test_heading_feature_needs_a_fixed_initial_heading():
    from momentctl.distributions import Uniform

    with pytest.raises(ValueError, match="fixed initial heading"):
        MomentLatentEnv(_short(heading=Uniform(-0.1, 0.1)), observe_heading=True)
    with pytest.raises(TypeError, match="observe_heading"):
        MomentLatentEnv(_short(), observe_heading="yes")


def test_curriculum_offsets_are_one_sided_annealed_and_reproducible():
    from momentctl.rl.curriculum import HeadingCurriculum, as_heading_curriculum

    c = HeadingCurriculum(max_offset=1.0, anneal_fraction=0.5, final_offset=0.1)
    assert c.bound(0.0) == 1.0 and c.bound(0.25) == pytest.approx(0.55) and c.bound(0.5) == pytest.approx(0.1)
    assert c.bound(1.0) == pytest.approx(0.1)
    rng = np.random.default_rng(0)
    for p in (0.0, 0.2, 0.7):
        d = np.array([c.draw(rng, p) for _ in range(4000)])
        assert d.min() >= 0.0 and d.max() <= c.bound(p)
        # Uniform on [0, Delta]: mean Delta / 2 (Monte Carlo, 4000 draws: std error Delta / 219)
        assert d.mean() == pytest.approx(c.bound(p) / 2, abs=4 * c.bound(p) / 219)
    z = HeadingCurriculum(max_offset=1.0, zero_fraction=0.3)
    d = np.array([z.draw(rng, 0.0) for _ in range(4000)])
    assert np.mean(d == 0.0) == pytest.approx(0.3, abs=0.03)
    neg = HeadingCurriculum(max_offset=1.0, sign=-1)
    r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
    d = np.array([neg.draw(r1, 0.1) for _ in range(50)])
    assert np.all(d <= 0) and d.min() >= -neg.bound(0.1) and np.ptp(d) > 0
    # the same generator draws the same magnitudes on either side
    assert np.array_equal(-d, [HeadingCurriculum(max_offset=1.0).draw(r2, 0.1) for _ in range(50)])
    with pytest.raises(ValueError, match="sign"):
        HeadingCurriculum(sign=0)
    assert as_heading_curriculum(0.7).max_offset == 0.7 and as_heading_curriculum(None) is None
    assert as_heading_curriculum({"anneal_fraction": 0.3}).anneal_fraction == 0.3
    for bad in (
        {"max_offset": -0.1},
        {"max_offset": 4.0},
        {"anneal_fraction": 0.0},
        {"zero_fraction": 1.5},
        {"max_offset": 0.5, "final_offset": 0.6},
    ):
        with pytest.raises(ValueError, match="heading_curriculum"):
            as_heading_curriculum(bad)
    with pytest.raises(TypeError, match="heading_curriculum"):
        as_heading_curriculum({"bogus": 1})


def test_curriculum_episodes_in_the_vec_env_match_the_single_env():
    """Offsets from each env's own generator (same seed, same offsets), applied to robots and infinite swarm."""
    from momentctl.rl import MomentLatentVecEnv

    task = _short()
    cur = {"max_offset": 1.2, "anneal_fraction": 0.5}
    kw = dict(n_tracked=5, observe_heading=True, heading_curriculum=cur)
    vec = MomentLatentVecEnv(task, n_envs=3, seed=11, **kw)
    vec.curriculum_progress = 0.3
    obs = vec.reset()
    delta = vec.features.offset.copy()
    assert np.all(delta >= 0) and np.all(delta <= 1.2 * 0.4 + 1e-12) and len(set(delta)) == 3
    np.testing.assert_allclose(vec.states[..., 2], np.broadcast_to(delta[:, None], (3, 5)))
    np.testing.assert_allclose(_mean_heading(vec, vec.swarm_states), delta)
    for i in range(3):
        single = MomentLatentEnv(task, **kw)
        single.curriculum_progress = 0.3
        so, _ = single.reset(seed=11 + i)
        np.testing.assert_array_equal(so, obs[i])
        assert single.features.offset[0] == delta[i]
    again = MomentLatentVecEnv(task, n_envs=3, seed=11, **kw)
    again.curriculum_progress = 0.3
    np.testing.assert_array_equal(again.reset(), obs)
    other = MomentLatentVecEnv(task, n_envs=3, seed=12, **kw)
    other.curriculum_progress = 0.3
    other.reset()
    assert not np.array_equal(other.features.offset, delta)
    # Without a curriculum every episode starts from the task's heading.
    plain = MomentLatentVecEnv(task, n_envs=3, seed=11, n_tracked=5, observe_heading=True)
    plain.reset()
    assert np.all(plain.states[..., 2] == 0.0) and np.all(plain.features.offset == 0.0)


def test_train_ppo_curriculum_anneals_evaluates_on_the_task_and_saves_bit_identical(tmp_path):
    from stable_baselines3.common.callbacks import BaseCallback

    from momentctl.controllers import run_closed_loop
    from momentctl.rl import PPOController
    from momentctl.rl.controller import _read_archive
    from momentctl.rl.train import evaluate_policy_batch, train_ppo

    task = _short(T=0.5, heading=0.3)  # 10 steps
    seen = []

    class Spy(BaseCallback):
        def _on_rollout_start(self):
            e = self.training_env
            seen.append(
                (e.curriculum_progress, e.heading_curriculum.bound(e.curriculum_progress), e.features.offset.copy())
            )

        def _on_step(self):
            return True

    k = 2
    ek = {"action_repeat": k, "observe_heading": True}
    cur = {"max_offset": 1.0, "anneal_fraction": 0.5}
    ctrl = train_ppo(
        task,
        400,
        seed=4,
        n_envs=4,
        progress_bar=False,
        eval_freq=2,
        eval_sets=3,
        batch_size=8,
        log_std_init=-0.5,
        env_kwargs=ek,
        heading_curriculum=cur,
        select_best=False,
        callback=Spy(),
    )
    assert ctrl.heading is not None and ctrl.heading.theta0 == 0.3
    assert ctrl.history["config"]["heading_curriculum"]["max_offset"] == 1.0
    assert "heading_curriculum" not in ctrl.history["config"]["env_kwargs"]
    # 400 steps = 10 rollouts of 4 episodes; progress 0, 0.1, ..., 0.9; bound 1 -> 0 by progress 0.5.
    prog = [s[0] for s in seen]
    np.testing.assert_allclose(prog, np.arange(10) / 10)
    np.testing.assert_allclose([s[1] for s in seen], np.maximum(0.0, 1.0 - 2 * np.arange(10) / 10))
    offs = np.array([s[2] for s in seen])
    assert np.all(offs >= 0) and np.any(offs[:3] > 0.05)
    # (episodes of rollout r are drawn at the end of rollout r - 1, at its progress)
    assert np.all(offs[1:] <= np.array([s[1] for s in seen[:-1]])[:, None] + 1e-12)
    assert np.all(offs[7:] == 0.0)
    # The periodic evaluations face the task's own start (no offset): re-evaluating the final policy agrees.
    res = evaluate_policy_batch(ctrl, 3, 4 + 2_000_000, **ctrl.history["config"]["env_kwargs"])
    assert res["swarm_final_ratio"] == ctrl.history["evals"][-1]["swarm_final_ratio"]
    # Closed loop = the training env's inputs on the same robots (the controller integrates U itself).
    robots, out, applied, _ = closed_loop_and_training_env(task, ctrl, ek)
    np.testing.assert_allclose(out.controls.u[k - 1 :: k], applied[:, 0], rtol=1e-12)
    assert np.ptp(out.controls.u) > 0
    # Save / load: format 4, bit-identical closed-loop inputs.
    path = ctrl.save(tmp_path / "c.zip")
    assert _read_archive(path)[0]["format_version"] == 4
    back = PPOController.load(path, task)
    assert back.heading == ctrl.heading and back.scaling.heading == 3
    out2 = run_closed_loop(task, robots, back, np.random.default_rng(7), n_tracked=30)
    np.testing.assert_array_equal(out2.controls.u, out.controls.u)
    np.testing.assert_array_equal(out2.controls.v, out.controls.v)
    with pytest.raises(TypeError, match="heading_curriculum"):
        train_ppo(task, 40, n_envs=4, progress_bar=False, env_kwargs={"heading_curriculum": 0.5})


def test_policies_without_the_heading_feature_keep_format_3(tmp_path):
    from momentctl.rl.controller import _read_archive
    from momentctl.rl.train import train_ppo

    ctrl = train_ppo(
        _short(), 40, seed=0, n_envs=4, progress_bar=False, eval_freq=0, batch_size=8, env_kwargs={"action_repeat": 5}
    )
    assert ctrl.heading is None and ctrl.scaling.heading == 0
    assert _read_archive(ctrl.save(tmp_path / "c.zip"))[0]["format_version"] == 3


def test_both_sides_trains_each_side_on_half_the_budget_and_keeps_the_better():
    from types import SimpleNamespace

    from momentctl.rl.train import train_both_sides

    calls = []

    def fake_train(task, steps, heading_curriculum, **kw):
        calls.append((steps, heading_curriculum["sign"], kw["seed"]))
        score = {1: 0.3, -1: 0.1}[heading_curriculum["sign"]]
        return SimpleNamespace(history={"selected": {"swarm_final_ratio": score}, "evals": [], "wall_s": 1.0})

    ctrl = train_both_sides(fake_train, "circle-to-circle", 201, {"max_offset": 0.9, "sign": "both"}, {"seed": 5})
    assert calls == [(100, 1, 5), (101, -1, 5)]
    assert ctrl.history["sides"]["chosen"] == -1 and ctrl.history["sides"]["scores"] == {"1": 0.3, "-1": 0.1}
    for bad, needle in (({"resume": "x.zip"}, "no such checkpoint"), ({"checkpoint_freq": 10}, "needs log_dir")):
        with pytest.raises(ValueError, match=needle):
            train_both_sides(fake_train, "circle-to-circle", 200, {"sign": "both"}, {"seed": 0, **bad})
