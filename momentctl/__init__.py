"""momentctl: pattern control of robot swarms through their moments.

The flow of the package follows its modules:

pattern (:mod:`momentctl.patterns`) -> swarm (:mod:`momentctl.swarm`, :mod:`momentctl.distributions`)
-> simulation (:mod:`momentctl.simulate`) -> moments (:mod:`momentctl.moments`,
:mod:`momentctl.dynamics`) -> controller (:mod:`momentctl.ocp`, :mod:`momentctl.rl`) ->
evaluation (:mod:`momentctl.metrics`, :mod:`momentctl.compare`).
"""

from . import distributions, dynamics, metrics, moments, patterns, simulate, swarm, taskfile, tasks
from .controls import ControlSignal
from .distributions import Discrete, Fixed, ScaledBeta, TruncatedNormal, Uniform
from .moments import multi_indices, rkhs_sq_error, rkhs_weights, sample_moments
from .patterns import Circle, Disk, Empirical, Image, Mixture, Pattern, Polygon, Rectangle, Segment, Text, Union
from .rl import registration as _rl_registration  # gymnasium ids; imports gymnasium only
from .simulate import ensemble_moments
from .simulate import simulate as simulate_states
from .swarm import Robots, Swarm
from .tasks import Task

__version__ = "0.1.0"

__all__ = [
    "ControlSignal",
    "Task",
    "Swarm",
    "Robots",
    "Pattern",
    "Circle",
    "Disk",
    "Segment",
    "Rectangle",
    "Mixture",
    "Empirical",
    "Polygon",
    "Text",
    "Image",
    "Union",
    "Uniform",
    "TruncatedNormal",
    "ScaledBeta",
    "Discrete",
    "Fixed",
    "multi_indices",
    "rkhs_weights",
    "sample_moments",
    "rkhs_sq_error",
    "ensemble_moments",
    "simulate_states",
    "distributions",
    "dynamics",
    "metrics",
    "moments",
    "patterns",
    "simulate",
    "swarm",
    "taskfile",
    "tasks",
]
