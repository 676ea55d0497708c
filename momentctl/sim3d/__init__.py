"""TurtleBot3 Burger swarms in MuJoCo (paper Sec. V-C): the physics check of eq. (1).

Import explicitly (``import momentctl.sim3d``); ``import momentctl`` does not load MuJoCo, and
neither does importing this package: MuJoCo is imported when a simulator is built.

* :mod:`.mjcf` writes the robots' MJCF from the Burger's figures, each robot with its own
  wheel radius ``0.033 beta`` m;
* :mod:`.scale` maps paper units to metres and seconds and applies the firmware's limits;
* :mod:`.sim` replays a :class:`~momentctl.controls.ControlSignal`, runs a closed-loop
  :class:`~momentctl.controllers.Policy`, and compares a physics run with the kinematic model;
* :mod:`.plan` plans broadcast controls for the actual robots that keep them apart (Fig. 7);
* :mod:`.render` draws headless top-down snapshots and videos (GIF, MP4);
* :mod:`.cli` is the ``momentctl sim3d`` subcommand.
"""

import os as _os

# Headless rendering: MuJoCo picks its GL backend once, when it is first imported, so this must
# be set before that import (set MUJOCO_GL=osmesa yourself for software rendering without EGL).
_os.environ.setdefault("MUJOCO_GL", "egl")

from .mjcf import BURGER, BurgerSpec, swarm_mjcf
from .plan import ROOMY_SCALE, SeparationPlan, min_separation, plan_separated
from .scale import DEFAULT_SCALE, Command, Scale, robot_command, robot_commands
from .sim import (
    ROBOT_SIZE,
    Deviation,
    PhysicsCheckError,
    Sim3DResult,
    TurtleBotSwarm,
    check_physics,
    compare_kinematic,
    default_max_gap,
    place_robots,
    replay,
    run_policy,
)

__all__ = [
    "BURGER",
    "BurgerSpec",
    "swarm_mjcf",
    "DEFAULT_SCALE",
    "Scale",
    "Command",
    "robot_command",
    "robot_commands",
    "ROBOT_SIZE",
    "TurtleBotSwarm",
    "Sim3DResult",
    "Deviation",
    "replay",
    "run_policy",
    "compare_kinematic",
    "place_robots",
    "ROOMY_SCALE",
    "SeparationPlan",
    "plan_separated",
    "min_separation",
    "PhysicsCheckError",
    "check_physics",
    "default_max_gap",
]
