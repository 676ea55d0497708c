"""The logic of a closed-loop ROS 2 swarm node, free of ROS so that it can be tested here.

A node (``scripts/ros2_swarm_node.py``) receives every robot's pose in metres from an external
tracker (motion capture, an overhead camera: NOT the robots' odometry, which integrates the
NOMINAL wheel radius and so reports the commanded motion, not the ``beta``-scaled one eq. (1)
is about), and once per command period publishes ONE command to every robot's ``cmd_vel``:

    poses (n, 3) in metres, world frame
      -> tracked robots' positions in pattern units (``/ scale.length``)
      -> ``policy.act(step, t, tracked_positions)`` (paper units)
      -> the task's bounds, then ``scale.to_robot`` and the Burger's firmware limits
         (:func:`momentctl.sim3d.scale.robot_command`)
      -> Twist ``linear.x = v`` (m/s), ``angular.z = u`` (rad/s), the same for every robot.

That is exactly what :func:`momentctl.sim3d.run_policy` does between the physics steps, so
a node fed the simulator's poses sends the simulator's applied controls (tested).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import check_finite_array, check_positive_int
from ..controllers import OpenLoopPolicy, Policy
from ..controls import ControlSignal
from ..sim3d.mjcf import BURGER, BurgerSpec
from ..sim3d.scale import DEFAULT_SCALE, Scale, robot_command

__all__ = ["BroadcastTwist", "twist_for", "SwarmCommander"]


@dataclass(frozen=True)
class BroadcastTwist:
    """One command for every robot, in ROS units.

    Attributes
    ----------
    linear_x : float
        ``geometry_msgs/Twist.linear.x`` (m/s), after the firmware's limits.
    angular_z : float
        ``geometry_msgs/Twist.angular.z`` (rad/s), after the firmware's limits.
    u, v : float
        The same command in paper units (what the kinematic model applies).
    saturated : bool
        Whether a Burger limit was hit.
    step : int
        Control interval the command belongs to (``-1``: stop, past the horizon).
    """

    linear_x: float
    angular_z: float
    u: float
    v: float
    saturated: bool
    step: int


def twist_for(u: float, v: float, *, scale: Scale = DEFAULT_SCALE, spec: BurgerSpec = BURGER,
              saturate: bool = True, step: int = 0) -> BroadcastTwist:
    """Paper-unit broadcast ``(u, v)`` -> the Twist every robot receives (firmware limits applied).

    Parameters
    ----------
    u, v : float
        Yaw rate and speed in paper units.
    scale : Scale
    spec : BurgerSpec
    saturate : bool, default True
        If False, a command beyond the Burger's limits raises ValueError.
    step : int
        Recorded in the result and in error messages.
    """
    ur, vr = scale.to_robot(u, v)
    cmd = robot_command(float(ur), float(vr), spec, saturate=saturate, where=f"step {step}")
    up, vp = scale.to_paper(cmd.u, cmd.v)
    return BroadcastTwist(float(cmd.v), float(cmd.u), float(up), float(vp), cmd.saturated, int(step))


class SwarmCommander:
    """Closed-loop broadcast controller of a physical swarm: poses in, one Twist out.

    Parameters
    ----------
    task : Task
        Grid (``tau``, ``n_steps``) and bounds of the policy.
    policy : Policy or ControlSignal
        A closed-loop policy (e.g. :class:`momentctl.rl.PPOController`) or an open-loop signal.
    n_robots : int
        Robots in the swarm (rows of the pose arrays).
    tracked : array_like of int, optional
        Indices of the robots the policy observes (default: all, in order).
    scale : Scale, default DEFAULT_SCALE
    spec : BurgerSpec, default BURGER
    saturate : bool, default True
        Saturate commands beyond the Burger's limits; False raises ValueError instead.
    rng : numpy.random.Generator, optional
        Passed to ``policy.reset`` (default: seed 0).

    Notes
    -----
    Poses are ``[x, y, yaw]`` in metres and radians in the frame the task's patterns live in
    (scaled by ``scale.length``). Only positions are used, as in :func:`run_policy`.
    """

    def __init__(self, task, policy: Policy | ControlSignal, n_robots: int, *, tracked=None,
                 scale: Scale = DEFAULT_SCALE, spec: BurgerSpec = BURGER, saturate: bool = True,
                 rng: np.random.Generator | None = None):
        if isinstance(policy, ControlSignal):
            policy = OpenLoopPolicy(policy)
        if not isinstance(policy, Policy):
            raise TypeError(f"policy must be a ControlSignal or implement reset/act, got {type(policy).__name__}")
        if not isinstance(scale, Scale):
            raise TypeError(f"scale must be a Scale, got {type(scale).__name__}")
        self.n = check_positive_int(n_robots, "n_robots")
        if tracked is None:
            tracked = np.arange(self.n)
        tracked = np.asarray(tracked)
        if tracked.ndim != 1 or tracked.size == 0 or not np.issubdtype(tracked.dtype, np.integer):
            raise ValueError(f"tracked must be a non-empty 1-D array of robot indices, got {tracked!r}")
        if tracked.min() < 0 or tracked.max() >= self.n or np.unique(tracked).size != tracked.size:
            raise ValueError(f"tracked must hold distinct indices in [0, {self.n - 1}], got {tracked.tolist()}")
        self.task, self.policy, self.tracked = task, policy, tracked
        self.scale, self.spec, self.saturate = scale, spec, bool(saturate)
        self.period = float(task.tau * scale.time)
        self.n_steps = int(task.n_steps)
        self.policy.reset(task, np.random.default_rng(0) if rng is None else rng)
        self._last: BroadcastTwist | None = None

    def step_at(self, elapsed_s: float) -> int:
        """Control interval at ``elapsed_s`` seconds after the start; ``-1`` past the horizon."""
        if not np.isfinite(elapsed_s) or elapsed_s < 0:
            raise ValueError(f"elapsed_s must be a finite number >= 0, got {elapsed_s}")
        l = int(np.floor(elapsed_s / self.period + 1e-9))
        return l if l < self.n_steps else -1

    def command(self, step: int, poses_m) -> BroadcastTwist:
        """The broadcast Twist for control interval ``step`` given every robot's pose.

        Parameters
        ----------
        step : int
            Interval index in ``[0, n_steps)``; ``-1`` (past the horizon) returns the stop command.
        poses_m : array_like, shape (n_robots, 3) or (n_robots, 2)
            ``[x, y(, yaw)]`` in metres.

        Returns
        -------
        BroadcastTwist
        """
        step = int(step)
        if step == -1:
            return BroadcastTwist(0.0, 0.0, 0.0, 0.0, False, -1)
        if not 0 <= step < self.n_steps:
            raise ValueError(f"step must lie in [0, {self.n_steps - 1}] or be -1 (stop), got {step}")
        poses = check_finite_array(poses_m, "poses_m", ndim=2)
        if poses.shape[0] != self.n or poses.shape[1] not in (2, 3):
            raise ValueError(f"poses_m must have shape ({self.n}, 3) or ({self.n}, 2), got {poses.shape}")
        obs = poses[self.tracked, :2] / self.scale.length
        u, v = self.policy.act(step, float(self.task.times[step]), obs)
        u, v = float(u), float(v)
        if not (np.isfinite(u) and np.isfinite(v)):
            raise ValueError(f"policy returned a non-finite input at step {step}: u={u}, v={v}")
        u = float(np.clip(u, -self.task.u_max, self.task.u_max))
        v = float(np.clip(v, -self.task.v_max, self.task.v_max))
        return twist_for(u, v, scale=self.scale, spec=self.spec, saturate=self.saturate, step=step)

    def __call__(self, elapsed_s: float, poses_m) -> BroadcastTwist:
        """:meth:`command` at the interval ``elapsed_s`` falls in (the node's timer callback).

        The policy is asked once per interval, with the poses of the first call in it; later
        calls in the same interval repeat that command (a node republishes faster than the
        command period so that a ``cmd_vel`` watchdog does not stop the robots).
        """
        step = self.step_at(elapsed_s)
        if self._last is None or self._last.step != step:
            self._last = self.command(step, poses_m)
        return self._last
