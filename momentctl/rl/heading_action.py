"""Heading-level turn actions (motion-primitive style; issue 11, cold PPO).

Why (benchmarks/results/rl.md, "Cold PPO, session 4: heading-level actions")
    With the default action the policy's first component is a turn RATE held for a decision.
    PPO's i.i.d. Gaussian on it makes the nominal heading a random walk, and the maneuvers that
    cancel the beta spread of a translation (e.g. a zig: heading ``+phi`` for the first legs,
    ``-phi`` after, ``benchmarks/rl_cold_zig.py``) are a coordinated sequence of opposite rate
    pulses. Here the first action component is the heading LEVEL itself, so a zig is two
    constant action values and exploration perturbs the heading, not its increments.

What (``env_kwargs={"heading_action": H}``)
    The first action ``a_0 in [-1, 1]`` is the NOMINAL heading the swarm should have at the end
    of the decision, ``theta_cmd = theta0 + H a_0`` (rad). The turn rate held over the decision's
    ``n`` simulator steps (``n = action_repeat``, fewer in a last short decision) is

        u = clip((theta_cmd - theta_nom) / (n tau mu0), -u_max, u_max),

    ``theta_nom = theta0 + delta + mu0 U`` the nominal heading of
    :class:`~momentctl.rl.heading.HeadingFeature` (``U = sum of the broadcast u tau``,
    ``mu0 = E[beta]`` of the design law, ``delta`` a training episode's heading-curriculum offset,
    0 otherwise), so the nominal heading reaches ``theta_cmd`` exactly when ``u`` is not clipped.
    The speed action is unchanged. The controller integrates the turn rates it broadcast, so
    the closed loop needs nothing from the test swarm. Needs the task's fixed initial heading.
    Observe the nominal heading with ``observe_heading=True`` (not implied).

Maneuvers (``env_kwargs={"heading_action": {"level": H, "hold": M}}``)
    The heading level is taken from the action only at decisions ``0, M, 2M, ...`` and held
    (commanded again) at the ``M - 1`` decisions after, while the speed is decided every time:
    an episode of ``D`` decisions has ``ceil(D / M)`` heading levels (e.g. 20 decisions,
    ``M = 10``: two, the zig's ``+phi`` / ``-phi``). The turn components of the decisions in
    between are ignored (their likelihood still enters PPO's ratio, with no effect on the return).

Turn first (``{"level": H, "turn_first": True}``; motion primitive "rotate, then drive")
    Within a decision the swarm first turns in place (``v = 0``) for the fewest whole steps
    ``m = ceil(|theta_cmd - theta_nom| / (tau mu0 u_max))`` (at most the decision's ``n``), at the
    rate ``(theta_cmd - theta_nom) / (m tau mu0)`` that reaches the command exactly, then drives
    the remaining ``n - m`` steps straight (``u = 0``) at the speed action. Why: a zig turned
    while driving spreads the robots (their headings differ by ``std(beta) U`` during the turn);
    measured on circle-to-circle (``benchmarks/rl_heading_action_zig.py``), the zig reaches a
    final error ratio of 1.7e-8 at ``phi = 0.86`` turning in place (``--in-place``), but 1.4e-3 /
    3.7e-3 at ``phi = 0.8 / 0.9`` turning while driving at one speed (straight drive 4.1e-5).
    Turning first, the two legs' speeds must still match to a few percent for the zig to pay.
"""

from __future__ import annotations

import numbers
from dataclasses import asdict, dataclass

import numpy as np

from ..tasks import Task

__all__ = ["HeadingAction", "HeadingLevels", "as_heading_action"]

#: Largest heading level ``H`` (rad): beyond pi the commanded headings wrap onto each other.
MAX_LEVEL = float(np.pi)


@dataclass(frozen=True)
class HeadingAction:
    """Map from heading-level actions to held turn rates (see the module docstring).

    Attributes
    ----------
    level : float
        ``H`` (rad, in (0, pi]): ``a_0 = +-1`` commands the nominal heading ``theta0 +- H``.
    mu0 : float
        Mean of the design beta law (dimensionless, > 0).
    tau : float
        Simulator step (s).
    u_max : float
        Turn-rate bound (rad/s).
    hold : int, default 1
        Decisions per heading level (see the module docstring, "Maneuvers"); 1: a new level
        every decision.
    turn_first : bool, default False
        Turn in place first, then drive straight, within each decision (module docstring).
    """

    level: float
    mu0: float
    tau: float
    u_max: float
    hold: int = 1
    turn_first: bool = False

    def __post_init__(self):
        object.__setattr__(self, "level", check_level(self.level))
        for name in ("mu0", "tau", "u_max"):
            x = getattr(self, name)
            if isinstance(x, bool) or not isinstance(x, numbers.Real) or not np.isfinite(x) or x <= 0:
                raise ValueError(f"HeadingAction {name} must be a positive finite number, got {x!r}")
            object.__setattr__(self, name, float(x))
        object.__setattr__(self, "hold", check_hold(self.hold))
        if not isinstance(self.turn_first, (bool, np.bool_)):
            raise ValueError(f"heading_action turn_first must be True or False, got {self.turn_first!r}")
        object.__setattr__(self, "turn_first", bool(self.turn_first))

    @classmethod
    def for_task(cls, task: Task, level: float, hold: int = 1, turn_first: bool = False) -> "HeadingAction":
        """The map of ``task``; ValueError when its initial heading is not a fixed value."""
        from .heading import HeadingFeature

        try:
            feature = HeadingFeature.for_task(task)
        except ValueError as exc:
            raise ValueError(f"heading_action needs {str(exc).split(' needs ', 1)[-1]}") from None
        return cls(level, feature.mu0, feature.tau, float(task.u_max), hold, turn_first)

    def turn_actions(self, a0: np.ndarray, turn: np.ndarray, n_sub: int, offset: np.ndarray | float = 0.0) -> np.ndarray:
        """Normalized turn-rate actions ``u / u_max`` in [-1, 1], shape of ``a0``.

        Parameters
        ----------
        a0 : array, shape (...)
            Heading-level actions (clipped to [-1, 1]).
        turn : array, shape broadcastable to ``a0``
            ``U`` at the decision (rad / unit beta): the broadcast turn rates' integral so far.
        n_sub : int
            Simulator steps the decision is held for.
        offset : array or float
            Initial-heading offset of a curriculum episode (rad; 0 on the task itself).
        """
        return self._turn_plan(a0, turn, n_sub, offset)[0]

    def _turn_plan(self, a0, turn, n_sub: int, offset=0.0) -> tuple[np.ndarray, np.ndarray]:
        """(normalized turn rates, turning steps): all ``n_sub`` steps, or the fewest (turn first)."""
        a0 = np.clip(np.asarray(a0, dtype=float), -1.0, 1.0)
        error = self.level * a0 - np.asarray(offset, dtype=float) - self.mu0 * np.asarray(turn, dtype=float)
        per_step = self.tau * self.mu0 * self.u_max  # the most one step can turn the nominal heading
        if not self.turn_first:
            steps = np.full(np.shape(error), int(n_sub))
        else:
            # (the tolerance keeps a heading already reached, up to rounding, from costing a step)
            steps = np.clip(np.ceil(np.abs(error) / per_step - 1e-9), 0, int(n_sub)).astype(int)
        rate = np.clip(np.divide(error, np.maximum(steps, 1) * per_step), -1.0, 1.0)
        return np.where(steps > 0, rate, 0.0), steps

    def apply(self, actions: np.ndarray, turn, n_sub: int, offset=0.0) -> np.ndarray:
        """Actions ``(..., 2)`` with the heading level replaced by its turn-rate action (a copy)."""
        out = np.array(actions, dtype=float)
        out[..., 0] = self.turn_actions(out[..., 0], turn, n_sub, offset)
        return out

    def levels(self, n: int = 1) -> "HeadingLevels":
        """The held levels of ``n`` episodes under this map."""
        return HeadingLevels(self, n)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "HeadingAction":
        return cls(d["level"], d["mu0"], d["tau"], d["u_max"], d.get("hold", 1), d.get("turn_first", False))


class HeadingLevels:
    """The heading levels ``(n,)`` of ``n`` episodes, renewed every ``hold`` decisions (controller state)."""

    def __init__(self, action: HeadingAction, n: int = 1):
        self.action = action
        self.a0 = np.zeros(n)
        self.turn_steps = np.zeros(n, dtype=int)  # turning steps of the current decision (turn first)

    def apply(self, actions: np.ndarray, turn, n_sub: int, decision: int, offset=0.0) -> np.ndarray:
        """Policy actions ``(n, 2)`` at decision number ``decision`` (0, 1, ...) -> the decision's normalized
        (turn rate, speed) ``(n, 2)``; the inputs of its sub-steps are :meth:`at`."""
        out = np.array(actions, dtype=float).reshape(self.a0.shape + (2,))
        if int(decision) % self.action.hold == 0:
            self.a0 = np.clip(out[:, 0], -1.0, 1.0)
        out[:, 0], self.turn_steps = self.action._turn_plan(self.a0, turn, n_sub, offset)
        return out

    def at(self, plan: np.ndarray, sub: int) -> np.ndarray:
        """Normalized inputs ``(n, 2)`` of sub-step ``sub`` of the decision :meth:`apply` planned: the plan
        itself, or (turn first) its turn rate with speed 0 for the turning steps, then its speed with rate 0."""
        if not self.action.turn_first:
            return plan
        turning = int(sub) < self.turn_steps
        return np.stack([np.where(turning, plan[:, 0], 0.0), np.where(turning, 0.0, plan[:, 1])], axis=-1)

    def get_state(self) -> list:
        return self.a0.tolist()

    def set_state(self, state) -> None:
        self.a0 = np.array(state, dtype=float)


def check_level(level) -> float:
    """``H`` as a float; ValueError unless it is a number in (0, pi]."""
    if isinstance(level, bool) or not isinstance(level, numbers.Real) or not np.isfinite(level) or not (
            0 < level <= MAX_LEVEL):
        raise ValueError(f"heading_action must be None or a heading level H in (0, pi] (rad), got {level!r}")
    return float(level)


def check_hold(hold) -> int:
    """``hold`` as an int; ValueError unless it is an integer >= 1."""
    if isinstance(hold, bool) or not isinstance(hold, numbers.Integral) or hold < 1:
        raise ValueError(f"heading_action hold must be an integer >= 1 (decisions per heading level), got {hold!r}")
    return int(hold)


def as_heading_action(level, task: Task) -> HeadingAction | None:
    """``None`` -> None (turn-rate actions); a number ``H`` -> the task's :class:`HeadingAction`;
    a dict ``{"level": H, "hold": M, "turn_first": b}`` -> the same with held levels / turning first; a :class:`HeadingAction`
    passes through (it must match the task's design law, step and bound)."""
    if level is None:
        return None
    if isinstance(level, HeadingAction):
        ref = HeadingAction.for_task(task, level.level, level.hold, level.turn_first)
        if ref != level:
            raise ValueError(f"heading_action {level} does not match task {task.name!r} ({ref})")
        return level
    if isinstance(level, dict):
        if set(level) - {"level", "hold", "turn_first"} or "level" not in level:
            raise ValueError(f"heading_action as a dict needs the key 'level' (optional: 'hold', 'turn_first'), "
                             f"got {level!r}")
        return HeadingAction.for_task(task, check_level(level["level"]), check_hold(level.get("hold", 1)),
                                      level.get("turn_first", False))
    return HeadingAction.for_task(task, check_level(level))
