"""Paper units <-> robot units, and the Burger's command limits (saturation).

The paper's tasks live in *pattern units* (patterns of size ~1, horizon T = 10, |v| <= 2,
|u| <= 3). A :class:`Scale` maps them to the robot: ``L`` metres per pattern unit and ``S``
seconds per time unit, so

    x_robot = L x,    t_robot = S t,    v_robot = v L / S  (m/s),    u_robot = u / S  (rad/s).

Choice of the default ``L = 2 m``, ``S = 20 s``:

* Robot size vs pattern size. A Burger is 0.14 m long and 0.178 m wide (wheels included), about
  0.2 m across its corners. The paper's 10 robots start on a unit segment (line-to-cluster):
  spaced evenly, neighbours are 1/10 pattern unit apart, which must exceed the 0.14 m body
  length, so ``L > 1.4 m``; ``L = 2`` leaves 6 cm gaps and makes a robot 0.07 x 0.09 pattern
  units, i.e. ``momentctl.metrics.count_collisions``'s default ``d_min = 0.1`` is the robot's
  size. Smaller ``L`` packs robots into one another at t = 0.
* Limits. The firmware turns ``(v, u)`` into wheel speeds ``(v -+ u b / 2) / r`` that must stay
  under 6.67 rad/s, i.e. ``|v_robot| + |u_robot| b / 2 <= 0.22 m/s``. At the tasks' bounds
  (|v| = 2, |u| = 3) that is ``(2 L + 0.08 * 3) / S <= 0.22``: with ``L = 2`` it needs
  ``S >= 19.3``; ``S = 20`` gives 0.212 m/s (96 % of the limit) and 0.15 rad/s yaw rate
  (limit 2.84). So every control the paper's bounds allow runs unsaturated, and the paper's
  T = 10 lasts 200 s on the robots (its tau = 0.05 becomes a 1 s command period).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import check_positive
from .mjcf import BURGER, BurgerSpec

__all__ = ["Scale", "DEFAULT_SCALE", "Command", "robot_command", "robot_commands"]

_EPS = 1e-9


@dataclass(frozen=True)
class Scale:
    """Length and time scales from paper units to the robot's SI units.

    Parameters
    ----------
    length : float, default 2.0
        Metres per pattern length unit (``L``).
    time : float, default 20.0
        Seconds per task time unit (``S``).
    """

    length: float = 2.0
    time: float = 20.0

    def __post_init__(self):
        check_positive(self.length, "length")
        check_positive(self.time, "time")

    def to_robot(self, u, v):
        """Paper ``(u, v)`` -> robot ``(yaw rate rad/s, linear m/s)``."""
        return np.asarray(u, dtype=float) / self.time, np.asarray(v, dtype=float) * self.length / self.time

    def to_paper(self, u_robot, v_robot):
        """Inverse of :meth:`to_robot`."""
        return np.asarray(u_robot, dtype=float) * self.time, np.asarray(v_robot, dtype=float) * self.time / self.length

    def max_wheel_speed(self, u_max: float, v_max: float, spec: BurgerSpec = BURGER) -> float:
        """Largest nominal wheel speed (rad/s) any ``|u| <= u_max, |v| <= v_max`` commands."""
        ur, vr = self.to_robot(u_max, v_max)
        return float((abs(vr) + abs(ur) * spec.wheel_separation / 2) / spec.wheel_radius)

    def fits(self, u_max: float, v_max: float, spec: BurgerSpec = BURGER) -> bool:
        """Whether every control within the given paper bounds respects the robot's limits."""
        ur, vr = self.to_robot(u_max, v_max)
        return bool(
            abs(vr) <= spec.max_linear * (1 + _EPS)
            and abs(ur) <= spec.max_angular * (1 + _EPS)
            and self.max_wheel_speed(u_max, v_max, spec) <= spec.max_wheel_speed * (1 + _EPS)
        )


DEFAULT_SCALE = Scale()


@dataclass(frozen=True)
class Command:
    """One broadcast command as the robots execute it.

    Attributes
    ----------
    u, v : float
        Yaw rate (rad/s) and linear velocity (m/s) commanded, after saturation.
    wheel_left, wheel_right : float
        Wheel speeds (rad/s) sent to every robot, computed from the NOMINAL radius.
    saturated : bool
        Whether any limit was hit.
    """

    u: float
    v: float
    wheel_left: float
    wheel_right: float
    saturated: bool


def robot_command(
    u_robot: float, v_robot: float, spec: BurgerSpec = BURGER, *, saturate: bool = True, where: str = ""
) -> Command:
    """Turn a robot-unit command into wheel speeds as the TurtleBot3 firmware does.

    The firmware clips the linear velocity to ``max_linear`` and the yaw rate to
    ``max_angular``, then computes ``omega_{L,R} = (v -+ u b / 2) / r_nominal``. If a wheel
    would still exceed ``max_wheel_speed``, both wheel speeds are scaled down by the same
    factor (the turning radius is kept; clipping each wheel alone would bend the path).
    Because every robot uses the nominal radius, a robot whose wheels are ``beta r`` moves at
    ``beta v`` and turns at ``beta u``: eq. (1).

    Parameters
    ----------
    u_robot, v_robot : float
        Requested yaw rate (rad/s) and linear velocity (m/s).
    spec : BurgerSpec
    saturate : bool, default True
        If False, a request beyond a limit raises ValueError instead of being saturated.
    where : str
        Context for the error message (e.g. ``"step 12"``).

    Returns
    -------
    Command
    """
    u, v = float(u_robot), float(v_robot)
    if not (np.isfinite(u) and np.isfinite(v)):
        raise ValueError(f"command{(' at ' + where) if where else ''} is not finite: u={u}, v={v}")
    uu, vv, wl, wr, over = robot_commands(u, v, spec, saturate=saturate, where=where)
    return Command(float(uu[0]), float(vv[0]), float(wl[0]), float(wr[0]), bool(over[0]))


def robot_commands(
    u_robot, v_robot, spec: BurgerSpec = BURGER, *, saturate: bool = True, where: str = ""
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`robot_command` for many commands at once (one per robot, or per time step).

    Parameters
    ----------
    u_robot, v_robot : array_like, broadcastable to shape (n,)
        Requested yaw rates (rad/s) and linear velocities (m/s).
    spec : BurgerSpec
    saturate : bool, default True
        If False, any request beyond a limit raises ValueError (naming the first one).
    where : str
        Context for the error message.

    Returns
    -------
    u, v, wheel_left, wheel_right : ndarray, shape (n,)
        Commanded yaw rate (rad/s), linear velocity (m/s) after the limits, and the wheel speeds
        (rad/s) from the NOMINAL radius.
    saturated : ndarray of bool, shape (n,)
    """
    u, v = np.broadcast_arrays(
        np.atleast_1d(np.asarray(u_robot, dtype=float)), np.atleast_1d(np.asarray(v_robot, dtype=float))
    )
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(v))):
        raise ValueError(f"command{(' at ' + where) if where else ''} is not finite")
    b2, r = spec.wheel_separation / 2, spec.wheel_radius
    wheel = (np.abs(v) + np.abs(u) * b2) / r
    over = (
        (np.abs(v) > spec.max_linear * (1 + _EPS))
        | (np.abs(u) > spec.max_angular * (1 + _EPS))
        | (wheel > spec.max_wheel_speed * (1 + _EPS))
    )
    if np.any(over) and not saturate:
        k = int(np.flatnonzero(over)[0])
        raise ValueError(
            f"command{(' at ' + where) if where else ''}{f' (row {k})' if u.size > 1 else ''} exceeds the Burger's "
            f"limits: linear {v[k]:.4g} m/s (limit {spec.max_linear}), yaw rate {u[k]:.4g} rad/s (limit "
            f"{spec.max_angular}), wheel speed {wheel[k]:.4g} rad/s (limit {spec.max_wheel_speed:.4g}); use "
            "saturate=True or a larger time scale"
        )
    v = np.clip(v, -spec.max_linear, spec.max_linear)
    u = np.clip(u, -spec.max_angular, spec.max_angular)
    wl, wr = (v - u * b2) / r, (v + u * b2) / r
    # a wheel beyond its limit scales both wheels together: the turning radius is kept
    k = np.minimum(1.0, spec.max_wheel_speed / np.maximum(np.maximum(np.abs(wl), np.abs(wr)), 1e-300))
    return u * k, v * k, wl * k, wr * k, over
