"""Mirror-symmetry reduction (canonicalization) of moment-latent policies (issue 11, cold PPO).

Why
    On a mirror-symmetric task (circle-to-circle, line-to-cluster: initial pattern and target
    both invariant under the reflection ``M`` about the line through the initial centroid along
    the common initial heading) a straight translation is a saddle of the final error: the
    maneuver that cancels the beta spread turns one way and then back, and turning left first
    or right first is worth the same. A policy that acts on world-frame observations then sees
    the advantage of "turn back now" with opposite signs in the episodes that happened to turn
    left first and in those that turned right first, and the gradient on its turn rate averages
    out. Canonicalized, every episode that turned right first is experienced as the mirror of
    one that turned left first, so the advantage of the maneuver has one sign.

What
    The controller keeps a latched sign ``s`` in ``{+1, -1}`` and the nominal turn integral
    ``U = sum u tau`` of the inputs it broadcast (``beta = 1``). ``s = +1`` until ``|U|`` first
    exceeds ``threshold`` (checked at decisions, after the decision's simulator steps), then
    ``s = sign(U)`` for the rest of the episode. The policy observes the moments of
    ``M^{(1-s)/2}`` (tracked positions), and its turn action is multiplied by ``s``. The
    unicycle dynamics are mirror equivariant (mirrored positions, headings ``2 theta0 - theta``,
    inputs ``(-u, v)``), so with ``s = -1`` the policy acts in the mirror image of the world: the
    canonical frame, in which the swarm always turned left (``U > 0``) first. Everything it needs
    is controller state (its own broadcast inputs and the task's fixed data): it runs in the
    closed loop of :func:`momentctl.controllers.run_closed_loop`.

Detection (:func:`detect_mirror`)
    The task is mirror symmetric when the initial heading is fixed and the moments (up to the
    task's order) of the initial pattern and of the target are invariant under ``M`` (checked
    exactly with the affine moment map :func:`affine_moment_matrix`); under a functional reading
    (positions a function of beta) the beta-weighted moments of the quadrature ensemble must be
    invariant too (the joint law of position and beta).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np

from ..moments import multi_indices, weighted_moments
from ..tasks import Task

__all__ = ["Mirror", "affine_moment_matrix", "detect_mirror", "as_symmetry", "MirrorLatch"]

#: Default latch threshold on the nominal turn integral |U| (radians, beta = 1): a decision of
#: 10 simulator steps at the default exploration (std 0.135 u_max) turns ~0.2 rad.
DEFAULT_THRESHOLD = 0.1
#: Relative tolerance of the invariance check (moments of degree d compared in units of L^d).
_TOL = 1e-8


def _poly_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Product of two bivariate polynomials given as coefficient arrays ``c[p, q]`` of ``x^p y^q``."""
    out = np.zeros((a.shape[0] + b.shape[0] - 1, a.shape[1] + b.shape[1] - 1))
    for p, q in zip(*np.nonzero(a)):  # construction only (degree <= the moment order)
        out[p:p + b.shape[0], q:q + b.shape[1]] += a[p, q] * b
    return out


def affine_moment_matrix(A: np.ndarray, b: np.ndarray, order: int) -> np.ndarray:
    """Matrix ``T`` with ``[1, m(A z + b)] = T [1, m(z)]`` for moments up to ``order``.

    Parameters
    ----------
    A : ndarray, shape (2, 2)
    b : ndarray, shape (2,)
    order : int

    Returns
    -------
    ndarray, shape (K + 1, K + 1)
        Row/column 0 is the constant moment 1; then :func:`momentctl.moments.multi_indices` order.
        Exact (polynomial expansion): any measure's moments map through it.
    """
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    idx = multi_indices(order)
    pos = {(0, 0): 0, **{(int(i), int(j)): k + 1 for k, (i, j) in enumerate(idx)}}
    lin = []
    for r in range(2):
        c = np.zeros((2, 2))
        c[0, 0], c[1, 0], c[0, 1] = b[r], A[r, 0], A[r, 1]
        lin.append(c)
    T = np.zeros((len(pos), len(pos)))
    T[0, 0] = 1.0
    for k, (i, j) in enumerate(idx):
        poly = np.ones((1, 1))
        for _ in range(int(i)):
            poly = _poly_mul(poly, lin[0])
        for _ in range(int(j)):
            poly = _poly_mul(poly, lin[1])
        for p, q in zip(*np.nonzero(poly)):
            T[k + 1, pos[(int(p), int(q))]] += poly[p, q]
    return T


@dataclass(frozen=True)
class Mirror:
    """Reflection about the line through ``origin`` along ``heading`` (radians).

    Attributes
    ----------
    origin : ndarray, shape (2,)
    heading : float
    threshold : float
        Latch threshold on the nominal turn integral ``|U|`` (radians).
    """

    origin: np.ndarray
    heading: float
    threshold: float = DEFAULT_THRESHOLD

    @property
    def matrix(self) -> np.ndarray:
        """The linear part ``R = 2 e e^T - I``, shape (2, 2)."""
        e = np.array([np.cos(self.heading), np.sin(self.heading)])
        return 2.0 * np.outer(e, e) - np.eye(2)

    def apply(self, positions: np.ndarray) -> np.ndarray:
        """Mirrored positions ``(..., 2)``."""
        o = np.asarray(self.origin, dtype=float)
        return (np.asarray(positions, dtype=float) - o) @ self.matrix.T + o

    def moment_matrix(self, order: int) -> np.ndarray:
        """:func:`affine_moment_matrix` of the reflection, shape (K + 1, K + 1)."""
        R = self.matrix
        return affine_moment_matrix(R, np.asarray(self.origin) - R @ np.asarray(self.origin), order)

    def to_dict(self) -> dict:
        return {"origin": [float(x) for x in self.origin], "heading": float(self.heading), "threshold": float(self.threshold)}

    @classmethod
    def from_dict(cls, d: dict) -> "Mirror":
        return cls(np.array(d["origin"], dtype=float), float(d["heading"]), float(d.get("threshold", DEFAULT_THRESHOLD)))


def _invariant(T: np.ndarray, m: np.ndarray, deg: np.ndarray, L: float) -> bool:
    mm = T[1:, 0] + T[1:, 1:] @ m
    return bool(np.all(np.abs(mm - m) <= _TOL * np.maximum(1.0, L) ** deg))


def detect_mirror(task: Task, threshold: float = DEFAULT_THRESHOLD) -> Mirror | None:
    """The task's mirror (see the module docstring), or None when the task is not mirror symmetric.

    Parameters
    ----------
    task : Task
    threshold : float, default 0.1
        Latch threshold stored on the returned :class:`Mirror`.
    """
    from ..distributions import Fixed

    heading = task.swarm.heading
    if not isinstance(heading, Fixed):
        return None
    order = task.order
    m0 = task.initial_moments(order)
    mF = task.target_moments(order)
    deg = multi_indices(order).sum(axis=1)
    lo0, hi0 = task.swarm.initial.bounds()
    loF, hiF = task.target.bounds()
    L = float(np.max(np.abs(np.concatenate([lo0, hi0, loF, hiF]))))
    mirror = Mirror(np.array(m0[:2], dtype=float), float(heading.value), threshold)
    T = mirror.moment_matrix(order)
    if not (_invariant(T, m0, deg, L) and _invariant(T, mF, deg, L)):
        return None
    ens = task.swarm.quadrature(16)
    if ens.initial is None:
        # Functional coupling: the joint law of (position, beta) must be mirror invariant.
        pos = ens.states0[:, :2]
        for j in (1, 2):
            w = ens.weights * ens.beta**j
            if not _invariant(T, weighted_moments(pos, w / w.sum(), order), deg, L):
                return None
    return mirror


def as_symmetry(spec, task: Task) -> Mirror | None:
    """``symmetry=`` option of the environments -> a :class:`Mirror` or None.

    ``None`` / ``False``: off. ``True``: the task's mirror (ValueError when the task is not
    mirror symmetric). ``"auto"``: the mirror when there is one, else off. A dict
    ``{"mode": True | "auto", "threshold": t}`` sets the latch threshold. A :class:`Mirror` or
    its ``to_dict()`` (with ``"origin"``) is used as is.
    """
    if spec is None or spec is False:
        return None
    if isinstance(spec, Mirror):
        return spec
    threshold = DEFAULT_THRESHOLD
    mode = spec
    if isinstance(spec, dict):
        if "origin" in spec:
            return Mirror.from_dict(spec)
        unknown = set(spec) - {"mode", "threshold"}
        if unknown:
            raise ValueError(f"symmetry dict keys must be 'mode' and 'threshold', got {sorted(unknown)}")
        mode = spec.get("mode", True)
        threshold = spec.get("threshold", DEFAULT_THRESHOLD)
    if isinstance(threshold, bool) or not isinstance(threshold, numbers.Real) or not np.isfinite(threshold) or threshold < 0:
        raise ValueError(f"symmetry threshold must be a finite number >= 0 (radians), got {threshold!r}")
    if mode is True:
        mirror = detect_mirror(task, float(threshold))
        if mirror is None:
            raise ValueError(f"symmetry=True: task {task.name!r} is not mirror symmetric about its initial heading "
                             "(use symmetry='auto' to switch it off there)")
        return mirror
    if mode == "auto":
        return detect_mirror(task, float(threshold))
    raise ValueError(f"symmetry must be None, False, True, 'auto', a dict or a Mirror, got {spec!r}")


class MirrorLatch:
    """The latched sign of ``n`` episodes at once (arrays of shape (n,)).

    ``U`` is the nominal turn integral of the applied turn rates; ``s`` the sign (+1 until
    latched); ``latched`` whether it is fixed for the episode.
    """

    def __init__(self, mirror: Mirror, n: int = 1):
        self.mirror = mirror
        self.U = np.zeros(n)
        self.s = np.ones(n)
        self.latched = np.zeros(n, dtype=bool)

    def reset(self, idx=slice(None)) -> None:
        self.U[idx], self.s[idx], self.latched[idx] = 0.0, 1.0, False

    def physical_actions(self, actions: np.ndarray) -> np.ndarray:
        """Canonical normalized actions ``(n, 2)`` -> world actions (turn action times ``s``)."""
        a = np.array(actions, dtype=float).reshape(self.s.shape + (2,))
        a[:, 0] *= self.s
        return a

    def add_turn(self, u: np.ndarray, tau: float) -> None:
        """Account one simulator step of applied turn rates ``u`` (n,)."""
        self.U = self.U + np.asarray(u, dtype=float) * tau

    def update(self) -> None:
        """At a decision: latch the episodes whose ``|U|`` first exceeds the threshold."""
        new = ~self.latched & (np.abs(self.U) > self.mirror.threshold)
        self.s = np.where(new, np.sign(self.U), self.s)
        self.latched = self.latched | new

    def canonical_positions(self, positions: np.ndarray) -> np.ndarray:
        """Positions ``(n, m, 2)`` seen in the canonical frame (mirrored where ``s = -1``)."""
        pos = np.asarray(positions, dtype=float)
        flip = self.s < 0
        if not np.any(flip):
            return pos
        out = pos.copy()
        out[flip] = self.mirror.apply(pos[flip])
        return out

    def canonical_moments(self, m: np.ndarray, order: int) -> np.ndarray:
        """Moments ``(n, K)`` seen in the canonical frame (those of the mirrored measure where ``s = -1``)."""
        m = np.asarray(m, dtype=float)
        flip = self.s < 0
        if not np.any(flip):
            return m
        T = getattr(self, "_T", None)
        if T is None or T.shape[0] != m.shape[-1] + 1:
            T = self._T = self.mirror.moment_matrix(order)
        out = m.copy()
        out[flip] = T[1:, 0] + m[flip] @ T[1:, 1:].T
        return out

    def get_state(self) -> dict:
        return {"U": self.U.tolist(), "s": self.s.tolist(), "latched": self.latched.tolist()}

    def set_state(self, state: dict) -> None:
        self.U = np.array(state["U"], dtype=float)
        self.s = np.array(state["s"], dtype=float)
        self.latched = np.array(state["latched"], dtype=bool)
