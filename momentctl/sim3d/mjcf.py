"""MJCF (MuJoCo XML) for a swarm of differential-drive TurtleBot3 Burger robots.

The model is written from the ROBOTIS figures of the Burger (no model file is copied):
wheel radius 0.033 m, wheel separation 0.160 m, base about 0.14 x 0.14 m, a rear ball caster,
total mass about 1 kg, wheel motors limited to about 6.67 rad/s (0.22 m/s at the rim).

Robot ``i`` gets its own wheel radius ``0.033 * beta_i`` (the paper's parameter, eq. (1)). Its
frame origin is the midpoint of the wheel axle, which is the point whose motion is the
unicycle of eq. (1) and the position momentctl reports. Geometry in the robot frame
(x forward, y left, z up; metres):

* base box 0.14 x 0.14 x 0.10, centred 0.032 m behind the axle (as on the Burger, whose axle
  sits near the front of the base), bottom 0.01 m above the floor;
* two wheels at y = +-0.080, each a sphere of the wheel radius for the floor contact (one
  contact point straight below the axle, so rolling is clean) and a drawn 0.018 m wide
  cylinder;
* a frictionless ball caster of radius 0.01 m, 0.081 m behind the axle, touching the floor;
* an invisible box hull over the whole footprint (base and wheels, 0.142 x 0.178 m at
  beta = 1) that carries the robot-robot contacts.

Contacts: wheels and caster touch only the floor; hulls touch other robots' hulls (and the
base the floor, should a robot tip). Wheels are hinges with Coulomb friction
(``frictionloss``) driven by velocity actuators ``torque = kv (omega_cmd - omega)`` (optionally clipped to a
motor torque, see ``BurgerSpec.motor_torque``). Friction cones are elliptic: the default pyramidal cone is
anisotropic (its edges follow the world axes), which turns a robot driving off-axis by a few
milliradians at every start. The caster is frictionless (``condim=1`` with a higher ``priority``
than the floor, so its contact ignores the floor's friction).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import check_finite_array, check_positive

__all__ = ["BurgerSpec", "BURGER", "swarm_mjcf"]


@dataclass(frozen=True)
class BurgerSpec:
    """Physical figures of one TurtleBot3 Burger (SI units).

    Parameters
    ----------
    wheel_radius : float, default 0.033
        Nominal wheel radius (m); robot ``i`` has ``wheel_radius * beta_i``.
    wheel_separation : float, default 0.160
        Distance between the wheel contact points (m).
    wheel_width : float, default 0.018
    base_size : (float, float, float), default (0.14, 0.14, 0.10)
        Length, width, height of the base box (m).
    base_offset : float, default -0.032
        x of the base centre relative to the axle (m).
    base_clearance : float, default 0.010
        Height of the base's bottom above the floor (m).
    caster_x, caster_radius : float, default -0.081, 0.010
    base_mass, wheel_mass : float, default 0.90, 0.05 (kg)
    max_wheel_speed : float, default 0.22 / 0.033
        Motor speed limit (rad/s), the Burger's 0.22 m/s at the nominal rim.
    max_linear : float, default 0.22
        Firmware limit on the commanded linear velocity (m/s).
    max_angular : float, default 2.84
        Firmware limit on the commanded yaw rate (rad/s).
    motor_kv : float, default 5.0
        Velocity-loop gain of the wheel actuators (N m s / rad).
    motor_torque : float or None, default None
        Torque limit of the wheel motors (N m; the Burger's XL430 stalls at about 1.4 N m).
        None (default): unlimited. MuJoCo integrates the stiff velocity loop implicitly, but a
        clamped actuator force falls out of that implicit treatment and the loop then chatters
        between the limits; with the default gains a wheel needs well under 1 N m except while
        slipping, where friction (about 0.08 N m per wheel) bounds what reaches the floor anyway.
    wheel_friction : float, default 1.0
        Sliding friction coefficient wheel-floor.
    joint_friction : float, default 0.002
        Coulomb friction torque of each wheel hinge (N m).
    robot_friction : float, default 0.3
        Sliding friction between robots' bodies.
    motor_armature : float, default 0.005
        Reflected rotor inertia of each wheel motor (kg m^2): a geared servo's rotor seen
        through its ~260:1 gearbox dominates the wheel's own inertia, and it keeps the stiff
        velocity loop stable at a 5 ms step.
    """

    wheel_radius: float = 0.033
    wheel_separation: float = 0.160
    wheel_width: float = 0.018
    base_size: tuple[float, float, float] = (0.14, 0.14, 0.10)
    base_offset: float = -0.032
    base_clearance: float = 0.010
    caster_x: float = -0.081
    caster_radius: float = 0.010
    base_mass: float = 0.90
    wheel_mass: float = 0.05
    max_wheel_speed: float = 0.22 / 0.033
    max_linear: float = 0.22
    max_angular: float = 2.84
    motor_kv: float = 5.0
    motor_torque: float | None = None
    wheel_friction: float = 1.0
    joint_friction: float = 0.002
    robot_friction: float = 0.3
    motor_armature: float = 0.005

    def __post_init__(self):
        for name in (
            "wheel_radius",
            "wheel_separation",
            "wheel_width",
            "base_clearance",
            "caster_radius",
            "base_mass",
            "wheel_mass",
            "max_wheel_speed",
            "max_linear",
            "max_angular",
            "motor_kv",
            "wheel_friction",
            "robot_friction",
            "motor_armature",
        ):
            check_positive(getattr(self, name), name)
        if len(self.base_size) != 3:
            raise ValueError(f"base_size must be (length, width, height), got {self.base_size}")
        for s in self.base_size:
            check_positive(s, "base_size")
        if self.motor_torque is not None:
            check_positive(self.motor_torque, "motor_torque")
        if self.joint_friction < 0:
            raise ValueError(f"joint_friction must be >= 0, got {self.joint_friction}")

    @property
    def footprint(self) -> tuple[float, float, float, float]:
        """Body outline in the robot frame: (x_min, x_max, y_min, y_max) in metres (beta = 1)."""
        L, W, _ = self.base_size
        half_w = max(W / 2, self.wheel_separation / 2 + self.wheel_width / 2)
        x_min = self.base_offset - L / 2
        x_max = max(self.base_offset + L / 2, self.wheel_radius)
        return (x_min, x_max, -half_w, half_w)


BURGER = BurgerSpec()
"""The default TurtleBot3 Burger."""


def _f(x: float) -> str:
    return f"{float(x):.6g}"


def _beta_rgba(beta: np.ndarray) -> np.ndarray:
    """Colour each robot by its beta on [0.8, 1.2]: blue (small wheels), green (1), red (large)."""
    s = np.clip((beta - 0.8) / 0.4, 0.0, 1.0)[:, None]
    lo, mid, hi = np.array([0.15, 0.35, 0.95]), np.array([0.15, 0.75, 0.3]), np.array([0.95, 0.25, 0.1])
    rgb = np.where(s < 0.5, lo + (mid - lo) * 2 * s, mid + (hi - mid) * (2 * s - 1))
    return np.column_stack([rgb, np.ones(len(s))])


def swarm_mjcf(
    beta,
    states,
    *,
    spec: BurgerSpec = BURGER,
    timestep: float = 0.005,
    floor_half_size: float = 20.0,
    target_points=None,
    target_marker_radius: float = 0.03,
    camera_height: float = 30.0,
    robot_contacts: bool = True,
) -> str:
    """MJCF text of ``n`` Burgers on a floor.

    Parameters
    ----------
    beta : array_like, shape (n,)
        Wheel-radius factors, each > 0.
    states : array_like, shape (n, 3)
        Initial ``[x, y, theta]`` of each axle midpoint in METRES and radians (world frame).
    spec : BurgerSpec, default BURGER
    timestep : float, default 0.005
        Physics step (s).
    floor_half_size : float, default 20.0
        Half side of the drawn floor (m); contacts use the infinite plane.
    target_points : array_like, shape (m, 2), optional
        World positions (m) marked on the floor with flat discs (sites, no physics), to show a
        target pattern in renders.
    target_marker_radius : float, default 0.03
    camera_height : float, default 30.0
        Height of the top-down orthographic camera ``"top"`` (m); render code moves it.
    robot_contacts : bool, default True
        False makes robots pass through each other (they still roll on the floor), to separate
        the effect of collisions from the rest of the physics.

    Returns
    -------
    str
    """
    beta = check_finite_array(beta, "beta", ndim=1)
    n = beta.size
    if n < 1:
        raise ValueError("beta must hold at least one robot (N >= 1), got 0")
    if np.any(beta <= 0):
        raise ValueError(f"beta must be > 0 for every robot, got min {beta.min()}")
    states = check_finite_array(states, "states", shape_tail=(3,), ndim=2)
    if states.shape[0] != n:
        raise ValueError(f"states must have shape ({n}, 3) to match beta, got {states.shape}")
    timestep = check_positive(timestep, "timestep")
    rgba = _beta_rgba(beta)
    # contype/conaffinity bits: bit 0 = floor contact, bit 1 = robot-robot contact
    hull_bits = 'contype="2" conaffinity="2"' if robot_contacts else 'contype="0" conaffinity="0"'
    x_min, _, _, y_max = spec.footprint
    L, W, H = spec.base_size
    y_w = spec.wheel_separation / 2

    out = [
        '<mujoco model="turtlebot3_burger_swarm">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{_f(timestep)}" integrator="implicitfast" cone="elliptic"/>',
        "  <visual>",
        '    <global offwidth="1600" offheight="1600"/>',
        '    <headlight ambient="0.55 0.55 0.55" diffuse="0.5 0.5 0.5" specular="0.05 0.05 0.05"/>',
        '    <quality shadowsize="0"/>',
        "  </visual>",
        "  <asset>",
        '    <texture name="grid" type="2d" builtin="checker" width="256" height="256" rgb1="0.93 0.93 0.93" '
        'rgb2="0.87 0.87 0.87" mark="edge" markrgb="0.75 0.75 0.75"/>',
        f'    <material name="floor" texture="grid" texrepeat="{_f(floor_half_size)} {_f(floor_half_size)}"/>',
        "  </asset>",
        "  <default>",
        f'    <joint damping="0" frictionloss="{_f(spec.joint_friction)}" armature="{_f(spec.motor_armature)}"/>',
        "  </default>",
        "  <worldbody>",
        f'    <camera name="top" mode="fixed" pos="0 0 {_f(camera_height)}" xyaxes="1 0 0 0 1 0" '
        'projection="orthographic" fovy="10"/>',
        f'    <geom name="floor" type="plane" size="{_f(floor_half_size)} {_f(floor_half_size)} 0.1" material="floor" '
        'contype="1" conaffinity="0" friction="1 0.005 0.0001"/>',
    ]
    if target_points is not None:
        tp = check_finite_array(target_points, "target_points", shape_tail=(2,), ndim=2)
        for j, (x, y) in enumerate(tp):
            out.append(
                f'    <site name="target{j}" type="cylinder" size="{_f(target_marker_radius)} 0.0005" '
                f'pos="{_f(x)} {_f(y)} 0.0006" rgba="0.1 0.7 0.2 0.55"/>'
            )
    for i in range(n):
        r = spec.wheel_radius * beta[i]
        x, y, th = states[i]
        c = " ".join(_f(c) for c in rgba[i])
        qw, qz = np.cos(th / 2), np.sin(th / 2)
        base_z = spec.base_clearance + H / 2 - r  # base centre relative to the axle
        x_hi = max(spec.base_offset + L / 2, r)  # front of the base or of the wheels
        out += [
            f'    <body name="robot{i}" pos="{_f(x)} {_f(y)} {_f(r)}" quat="{_f(qw)} 0 0 {_f(qz)}">',
            f'      <freejoint name="robot{i}_root"/>',
            f'      <geom name="robot{i}_base" type="box" size="{_f(L / 2)} {_f(W / 2)} {_f(H / 2)}" '
            f'pos="{_f(spec.base_offset)} 0 {_f(base_z)}" mass="{_f(spec.base_mass)}" rgba="{c}" '
            'contype="0" conaffinity="1"/>',
            # one box hull over the whole footprint (base and wheels) for robot-robot contacts:
            # box-box is MuJoCo's cheapest convex pair, so pile-ups of robots stay fast
            f'      <geom name="robot{i}_hull" type="box" size="{_f((x_hi - x_min) / 2)} {_f(y_max)} {_f(H / 2)}" '
            f'pos="{_f((x_hi + x_min) / 2)} 0 {_f(base_z)}" mass="0" group="3" rgba="1 1 1 0" {hull_bits} '
            f'friction="{_f(spec.robot_friction)} 0.005 0.0001"/>',
            # heading marker and the LDS lidar turret: drawn only
            f'      <geom type="box" size="0.012 0.05 0.003" pos="{_f(spec.base_offset + L / 2 - 0.015)} 0 '
            f'{_f(base_z + H / 2 + 0.003)}" rgba="0.1 0.1 0.1 1" contype="0" conaffinity="0" mass="0"/>',
            f'      <geom type="cylinder" size="0.035 0.015" pos="{_f(spec.base_offset)} 0 {_f(base_z + H / 2 + 0.015)}" '
            'rgba="0.2 0.2 0.2 1" contype="0" conaffinity="0" mass="0"/>',
            f'      <geom name="robot{i}_caster" type="sphere" size="{_f(spec.caster_radius)}" '
            f'pos="{_f(spec.caster_x)} 0 {_f(-r + spec.caster_radius)}" mass="0.01" contype="0" conaffinity="1" '
            'condim="1" priority="1" rgba="0.3 0.3 0.3 1"/>',
        ]
        for side, sy in (("left", y_w), ("right", -y_w)):
            out += [
                f'      <body name="robot{i}_{side}" pos="0 {_f(sy)} 0">',
                f'        <joint name="robot{i}_{side}" type="hinge" axis="0 1 0"/>',
                f'        <geom name="robot{i}_{side}_tyre" type="sphere" size="{_f(r)}" mass="{_f(spec.wheel_mass)}" '
                f'contype="0" conaffinity="1" condim="3" priority="1" solref="{_f(2 * timestep)} 1" friction="{_f(spec.wheel_friction)} 0.005 0.0001" '
                'group="3"/>',
                f'        <geom name="robot{i}_{side}_wheel" type="cylinder" size="{_f(r)} {_f(spec.wheel_width / 2)}" '
                f'zaxis="0 1 0" mass="0" contype="0" conaffinity="0" rgba="0.12 0.12 0.12 1"/>',
                "      </body>",
            ]
        out.append("    </body>")
    out += ["  </worldbody>", "  <actuator>"]
    w = spec.max_wheel_speed
    tq = "" if spec.motor_torque is None else f' forcerange="{_f(-spec.motor_torque)} {_f(spec.motor_torque)}"'
    for i in range(n):
        for side in ("left", "right"):
            out.append(
                f'    <velocity name="robot{i}_{side}" joint="robot{i}_{side}" kv="{_f(spec.motor_kv)}" '
                f'ctrlrange="{_f(-w)} {_f(w)}"{tq}/>'
            )
    out += ["  </actuator>", "</mujoco>"]
    return "\n".join(out)
