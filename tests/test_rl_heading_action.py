"""Tests of heading-level turn actions (momentctl.rl.heading_action)."""

from __future__ import annotations

import numpy as np
import pytest

from momentctl.rl import MomentLatentEnv

pytest.importorskip("stable_baselines3")

from rl_helpers import mean_heading as _mean_heading  # noqa: E402
from rl_helpers import closed_loop_and_training_env  # noqa: E402
from rl_helpers import short_task as _short  # noqa: E402


@pytest.mark.parametrize("k", [3, 4])
def test_commanded_heading_is_reached_exactly_when_not_clipped(k):
    """theta0 + H a_0 = the infinite swarm's mean heading (exact E over beta) after the decision, also
    for the last short decision (10 steps, k = 3 or 4); a clipped command turns at u_max."""
    task = _short(heading=0.4)
    H = 0.6
    env = MomentLatentEnv(task, n_tracked=5, action_repeat=k, heading_action=H, reward_on="swarm")
    env.reset(seed=0)
    levels = [0.5, 0.0, -0.4, -0.3][: env.n_decisions]  # heading changes 0.3, 0.3, 0.24, 0.06 rad
    for a0 in levels:
        _, _, _, _, info = env.step(np.array([a0, 0.4]))
        assert abs(info["u"]) < task.u_max  # (H = 0.6 is within one decision's reach for these levels)
        assert _mean_heading(env, env.swarm_states) == pytest.approx(0.4 + H * a0, abs=1e-12)
        assert info["v"] == pytest.approx(0.4 * task.v_max)
    # A command beyond one decision's reach: the rate saturates, in the commanded direction.
    env = MomentLatentEnv(task, n_tracked=5, action_repeat=k, heading_action=np.pi)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([-1.0, 0.0]))
    reach = k * task.tau * task.u_max * task.swarm.beta.mean()
    assert info["u"] == -task.u_max and reach < np.pi
    assert _mean_heading(env, env.swarm_states) == pytest.approx(0.4 - reach, abs=1e-12)


def test_held_levels_are_renewed_every_hold_decisions():
    """hold = 2: the turn action of decisions 1, 3 is ignored; their level is the one before (reached by then)."""
    task = _short(heading=0.2, T=1.0)
    env = MomentLatentEnv(task, n_tracked=5, action_repeat=2, heading_action={"level": 1.0, "hold": 2})
    assert env.heading_action.hold == 2
    env.reset(seed=0)
    wanted = []
    for d, a0 in enumerate([0.2, -0.9, -0.05, 0.7, 0.15]):
        level = a0 if d % 2 == 0 else level  # noqa: F821 (set at d = 0)
        _, _, _, _, info = env.step(np.array([a0, 0.5]))
        wanted.append(level)
        assert _mean_heading(env, env.swarm_states) == pytest.approx(0.2 + level, abs=1e-12)
        if d % 2:
            assert info["u"] == pytest.approx(0.0, abs=1e-12)  # already there: the held level needs no turn
    for bad in ({"level": 1.0, "hold": 0}, {"level": 1.0, "hold": 1.5}, {"hold": 2}, {"level": 1.0, "bogus": 1}):
        with pytest.raises(ValueError, match="heading_action"):
            MomentLatentEnv(task, heading_action=bad)


def test_turn_first_turns_in_place_then_drives_straight():
    """The design swarm's nodes after one decision: turned in place by the fewest whole steps (exact command),
    then driven straight for the rest, exactly (positions of every quadrature node, closed form)."""
    task = _short(heading=0.2, T=1.0)
    k, H = 5, 1.0
    env = MomentLatentEnv(task, n_tracked=5, action_repeat=k, heading_action={"level": H, "turn_first": True},
                          reward_on="swarm")
    env.reset(seed=0)
    mu0, per_step = task.swarm.beta.mean(), task.tau * task.swarm.beta.mean() * task.u_max
    beta, z0 = env.ensemble.beta, env.swarm_states.copy()
    for a0, s in ((0.35, 0.6), (0.35, -0.4), (-0.05, 0.8)):  # 3, 0, 3 turning steps of 5
        start_turn = env._turn
        _, _, _, _, info = env.step(np.array([a0, s]))
        m = int(np.ceil(abs(H * a0 - mu0 * start_turn) / per_step - 1e-9))
        assert m < k and info["u"] == 0.0 and info["v"] == pytest.approx(s * task.v_max)
        theta = 0.2 + beta * env._turn  # every node's heading after turning (then straight)
        assert _mean_heading(env, env.swarm_states) == pytest.approx(0.2 + H * a0, abs=1e-12)
        d = beta * s * task.v_max * (k - m) * task.tau
        np.testing.assert_allclose(env.swarm_states[:, 0], z0[:, 0] + d * np.cos(theta), atol=1e-12)
        np.testing.assert_allclose(env.swarm_states[:, 1], z0[:, 1] + d * np.sin(theta), atol=1e-12)
        z0 = env.swarm_states.copy()
    # a held heading needs no turning step (second decision above: m = 0, all driving)


def test_vec_env_matches_the_single_env_and_is_reproducible():
    from momentctl.rl import MomentLatentVecEnv

    task = _short("line-to-cluster", T=1.0)
    kw = dict(n_tracked=6, action_repeat=3, heading_action={"level": 1.2, "hold": 2, "turn_first": True}, observe_heading=True, reward_on="swarm",
              reward_transform="log", potential_gamma=1.0)
    vec = MomentLatentVecEnv(task, n_envs=3, seed=5, **kw)
    singles = [MomentLatentEnv(task, **kw) for _ in range(3)]
    obs = vec.reset()
    for i, s in enumerate(singles):
        np.testing.assert_array_equal(s.reset(seed=5 + i)[0], obs[i])
    rng = np.random.default_rng(2)
    for _ in range(vec.template.n_decisions):
        a = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
        obs, r, done, infos = vec.step(a)
        for i, s in enumerate(singles):
            so, sr, _, _, si = s.step(a[i])
            assert si["u"] == pytest.approx(infos[i]["u"], abs=1e-12)
            assert sr == pytest.approx(r[i], rel=1e-5)
            if not done[i]:
                np.testing.assert_allclose(so, obs[i], atol=1e-6)
    assert done.all()


def test_options_are_validated():
    from momentctl.distributions import Uniform
    from momentctl.rl.heading_action import HeadingAction, as_heading_action

    for bad in (0.0, -1.0, 3.5, float("nan"), True, "1"):
        with pytest.raises(ValueError, match=r"heading_action .*\(0, pi\]"):
            MomentLatentEnv(_short(), heading_action=bad)
    with pytest.raises(ValueError, match="heading_action needs a fixed initial heading"):
        MomentLatentEnv(_short(heading=Uniform(-0.1, 0.1)), heading_action=1.0)
    with pytest.raises(ValueError, match="heading_action= is for cold policies"):
        MomentLatentEnv(_short(), heading_action=1.0, increments=0.25)
    ha = as_heading_action(1.0, _short())
    assert ha == HeadingAction.from_dict(ha.to_dict()) and as_heading_action(None, _short()) is None
    with pytest.raises(ValueError, match="does not match"):
        as_heading_action(HeadingAction(1.0, 2.0, 0.05, 3.0), _short())
    # The map itself: the turn rate that closes the heading error over n steps, clipped.
    np.testing.assert_allclose(ha.turn_actions(np.array([0.3, -1.0]), np.array([0.1, 0.0]), 2, 0.05),
                               [(0.3 - 0.05 - ha.mu0 * 0.1) / (2 * ha.tau * ha.mu0 * ha.u_max), -1.0])


@pytest.mark.parametrize("heading_action, extra", [(1.0, {"observe_heading": True}),
                                                   ({"level": 1.0, "hold": 2, "turn_first": True}, {"observe_heading": True}),
                                                   ({"level": 1.0, "hold": 2, "turn_first": True}, {"observe_state": "nodes+cv"})])
def test_closed_loop_reproduces_the_env_saves_bit_identical_and_trains_reproducibly(tmp_path, heading_action, extra):
    from momentctl.controllers import run_closed_loop
    from momentctl.rl import PPOController
    from momentctl.rl.controller import _read_archive
    from momentctl.rl.train import evaluate_policy_batch, train_ppo

    task = _short(T=0.7, heading=0.3)  # 14 steps: 4 decisions of k = 4, the last one 2 steps
    k = 4
    ek = {"action_repeat": k, "heading_action": heading_action, **extra}
    kw = dict(seed=4, n_envs=4, progress_bar=False, eval_freq=2, eval_sets=3, batch_size=8, log_std_init=-0.5,
              env_kwargs=ek, select_best=False)
    ctrl = train_ppo(task, 224, **kw)
    hold = 1 if heading_action == 1.0 else 2
    assert ctrl.heading_action.level == 1.0 and ctrl.heading_action.hold == hold
    assert ctrl.heading_action.turn_first == (hold == 2)
    # Closed loop = the training env's inputs on the same robots (the controller integrates U itself).
    robots, out, applied, single = closed_loop_and_training_env(task, ctrl, ek, single=True)
    last = np.r_[np.arange(k - 1, task.n_steps, k), task.n_steps - 1][: len(applied)]  # each decision's last step
    np.testing.assert_allclose(out.controls.u[last], applied[:, 0], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out.controls.v[last], applied[:, 1], rtol=1e-12, atol=1e-15)
    # The same robots end in the same place (every sub-step's inputs agree, not only the last ones).
    np.testing.assert_allclose(out.trajectory[-1], single.states, atol=1e-12)
    assert np.ptp(out.controls.u) > 0
    # The controller's own evaluation env gets the option from the controller.
    res = evaluate_policy_batch(ctrl, 3, 4 + 2_000_000, action_repeat=k, **({} if "observe_state" in extra else extra))
    assert res["swarm_final_ratio"] == ctrl.history["evals"][-1]["swarm_final_ratio"]
    # Save / load: format 4, field heading_action, bit-identical closed-loop inputs.
    path = ctrl.save(tmp_path / "c.zip")
    meta = _read_archive(path)[0]
    assert meta["format_version"] == 4 and meta["heading_action"]["level"] == 1.0
    assert meta["heading_action"]["hold"] == hold
    back = PPOController.load(path, task)
    assert back.heading_action == ctrl.heading_action
    out2 = run_closed_loop(task, robots, back, np.random.default_rng(7), n_tracked=30)
    np.testing.assert_array_equal(out2.controls.u, out.controls.u)
    np.testing.assert_array_equal(out2.controls.v, out.controls.v)
    # Reproducible per seed; another seed gives another policy.
    again = train_ppo(task, 224, **kw)
    out3 = run_closed_loop(task, robots, again, np.random.default_rng(7), n_tracked=30)
    np.testing.assert_array_equal(out3.controls.u, out.controls.u)
    other = train_ppo(task, 224, **{**kw, "seed": 5})
    assert not np.array_equal(run_closed_loop(task, robots, other, np.random.default_rng(7), n_tracked=30).controls.u,
                              out.controls.u)


def test_files_without_heading_action_stay_version_3_and_bad_fields_are_refused(tmp_path):
    import json
    import zipfile

    from momentctl._io import FormatError
    from momentctl.rl import PPOController
    from momentctl.rl.controller import _read_archive
    from momentctl.rl.train import train_ppo

    ctrl = train_ppo(_short(), 40, seed=0, n_envs=4, progress_bar=False, eval_freq=0, batch_size=8,
                     env_kwargs={"action_repeat": 5})
    assert ctrl.heading_action is None
    path = ctrl.save(tmp_path / "c.zip")
    meta = _read_archive(path)[0]
    assert meta["format_version"] == 3 and "heading_action" not in meta
    # A version-3 file claiming the field is refused; so is a version-4 file with a broken one.
    with zipfile.ZipFile(path) as zf:
        model = zf.read("sb3_model.zip")
    for version, field in ((3, {"level": 1.0, "mu0": 1.0, "tau": 0.05, "u_max": 3.0}), (4, {"level": 9.0})):
        bad = tmp_path / f"bad{version}.zip"
        with zipfile.ZipFile(bad, "w") as zf:
            zf.writestr("momentctl.json", json.dumps({**meta, "format_version": version, "heading_action": field}))
            zf.writestr("sb3_model.zip", model)
        with pytest.raises(FormatError, match="heading_action"):
            PPOController.load(bad, _short())


def test_per_component_log_std_init_and_schedule():
    """log_std_init=(turn, speed) sets SB3's log-std vector; a pair schedule moves each component."""
    import torch as th
    from stable_baselines3.common.callbacks import BaseCallback

    from momentctl.rl.train import train_ppo

    seen = []

    class Spy(BaseCallback):
        def _on_rollout_start(self):
            seen.append(self.model.policy.log_std.detach().numpy().copy())

        def _on_step(self):
            return True

    kw = dict(seed=0, n_envs=4, progress_bar=False, eval_freq=0, batch_size=8, env_kwargs={"action_repeat": 5})
    ctrl = train_ppo(_short(), 40, log_std_init=(-1.0, -2.0), callback=Spy(), **kw)
    np.testing.assert_array_equal(seen[0], np.float32([-1.0, -2.0]))
    assert ctrl.history["config"]["log_std_init"] == [-1.0, -2.0]
    assert isinstance(ctrl.model.policy.log_std, th.nn.Parameter)
    seen.clear()
    # 160 steps = 4 rollouts of 4 episodes of 10 steps: progress 0, 1/4, 1/2, 3/4.
    train_ppo(_short(), 160, log_std_init=(-1.0, -2.0), log_std_final=(-2.0, -3.0), callback=Spy(), **kw)
    np.testing.assert_allclose(np.array(seen), [[-1.0 - f, -2.0 - f] for f in (0, 0.25, 0.5, 0.75)], atol=1e-6)
    for bad in ((-1.0,), (-1.0, "a"), (-1.0, 5.0), float("inf"), True):
        with pytest.raises(ValueError, match="log_std_init"):
            train_ppo(_short(), 40, log_std_init=bad, **kw)
