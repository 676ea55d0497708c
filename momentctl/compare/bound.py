"""How close can ANY broadcast controller get? A certified lower bound on the final W2.

**Why a bound exists.** With independent coupling (``Swarm(coupling="independent")``) a robot
starting at ``X_0`` with heading ``theta_0`` and factor ``beta`` ends, under any broadcast
control, at ``X_0 + Z`` with ``Z = R(theta_0) D(beta)``, where ``D`` depends on the controls but
not on ``X_0``, and ``(theta_0, beta)`` is independent of ``X_0``. So the final pattern is
``mu_0 * nu`` (a convolution) for SOME law ``nu`` of ``Z``, whatever the controller -- open or
closed loop (a feedback control depends on the tracked robots only, and conditionally on it the
untracked robots' ``Z`` is still independent of their ``X_0``; the bound is exact for the
infinite swarm, and the tracked robots are a vanishing fraction of an evaluation swarm).
Hence ``inf_nu W2(mu_0 * nu, mu_F)`` bounds from below the W2 any broadcast controller can
reach. Two computable lower bounds on it are combined (their maximum is reported):

1. **Moment (Gelbrich) bound, exact, no discretization.** For any laws,
   ``W2^2(mu, mu_F) >= |m - m_F|^2 + B^2(Sigma, Sigma_F)`` (Gelbrich 1990, ``B`` the Bures
   distance). The final covariance is ``Sigma_0 + Cov(Z)`` with ``Cov(Z) >= 0`` (isotropic if
   the initial heading is uniform over a full turn), and with a rotation-uniform heading
   ``E[Z] = 0`` so the mean cannot move. Minimizing over ``Cov(Z)`` is a small SDP (CLARABEL).
   The cheap necessary condition behind it is :func:`covariance_check`: the covariance can
   only GROW, so a target whose covariance is not ``>= Sigma_0`` cannot be formed.
2. **Transport LP bound, discretized with a stated error.** ``mu_0`` and ``mu_F`` are replaced
   by quantizations ``mu0_hat``, ``muF_hat`` (atoms and weights, :func:`quantize`, with an
   exact upper bound ``e`` on the W2 between each pattern and its quantization), and ``nu`` by
   weights on a grid of displacements of spacing ``(hx, hy)``. The LP over a transport plan
   ``pi[i, k, j]`` (initial atom i, displacement k, target atom j) with
   ``sum_j pi[i, k, j] = p_i w_k`` (independence of ``X_0`` and ``Z``),
   ``sum_{i,k} pi[i, k, j] = q_j`` and cost ``(|a_i + z_k - b_j| - delta)_+^2`` is solved by
   HiGHS, with ``delta = sqrt(hx^2 + hy^2) / 2`` the largest move of rounding a displacement
   to the grid. Certified: for the optimal ``nu`` (which can be clamped coordinate-wise into
   the box ``[lo_F - hi_0, hi_F - lo_0]`` of relevant displacements without increasing the
   cost, so the grid covering that box suffices) rounding costs at most ``delta`` per robot,
   which the hinged cost absorbs, and by the triangle inequality (convolution does not
   increase W2)::

       inf_nu W2(mu_0 * nu, mu_F) >= sqrt(LP) - e_0 - e_F.

   The LP's plain cost at its optimum also gives an achievable value on the quantized
   patterns, so ``sqrt(plain) + e_0 + e_F`` bounds the relaxation from above (reported as
   ``upper``; it is NOT a bound on what a controller can do, since not every ``nu`` is
   realizable by a unicycle swarm).

**Speed and horizon.** ``|Z| = |D(beta)| <= v_max beta T`` for every robot (the linear input is
saturated at ``v_max`` and a robot of factor ``beta`` moves at speed ``beta |v|``), and ``Z`` is
independent of ``X_0`` jointly with ``beta``. So ``nu`` is a mixture ``sum_k r_k nu_k`` over
quantile bins ``k`` of the beta law (mass ``r_k``), each ``nu_k`` supported in the disk of radius
``R_k = v_max T beta_k^+`` (``beta_k^+`` the bin's upper end). When the speed can bind (some
relevant displacement is longer than the slowest bin's reach) the LP restricts each bin's
weights to the grid nodes within ``R_k + delta`` (rounding a displacement to its node moves it
at most ``delta``); coordinate-wise clamping into the box of relevant displacements widened to
contain 0 never lengthens a displacement, so the grid may still be cut to that box. A target
farther than the fastest robot can drive then gets a bound from that distance instead of 0.

The bound does not apply to functional coupling (there ``beta`` is a function of ``X_0``, so
``Z`` and ``X_0`` are dependent): :class:`BoundNotApplicableError` says so.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from .._validation import check_positive_int
from ..patterns import Circle, Disk, Empirical, Mixture, Pattern, Rectangle, Segment
from ..tasks import Task

__all__ = [
    "BoundNotApplicableError",
    "ReachabilityWarning",
    "Quantization",
    "quantize",
    "CovarianceCheck",
    "covariance_check",
    "gelbrich_bound",
    "BoundResult",
    "reachability_bound",
    "reach_bins",
]


class BoundNotApplicableError(ValueError):
    """The reachability bound's premise (independent coupling) does not hold for this swarm."""


class ReachabilityWarning(UserWarning):
    """The target cannot be formed exactly by any broadcast controller."""


def _check_independent(task: Task) -> None:
    if not isinstance(task, Task):
        raise TypeError(f"task must be a Task, got {type(task).__name__}")
    if task.swarm.coupling != "independent":
        raise BoundNotApplicableError(
            f"the reachability bound needs coupling='independent' (final pattern = initial * law of the displacement); "
            f"task {task.name!r} has coupling={task.swarm.coupling!r}, where beta is a function of the initial position, "
            "so the displacement depends on it and the bound does not apply"
        )


def _heading_is_rotation_uniform(task: Task) -> bool:
    """True when E[cos theta_0] = E[sin theta_0] = 0, so E[Z] = E[R(theta_0)] E[D] = 0."""
    th, w = task.swarm.heading.quadrature(64)
    return bool(abs(np.dot(w, np.cos(th))) < 1e-9 and abs(np.dot(w, np.sin(th))) < 1e-9)


def _heading_is_full_turn(task: Task) -> bool:
    """Uniform over a full turn: the law of Z is rotation invariant, Cov(Z) is isotropic."""
    from ..distributions import Uniform

    h = task.swarm.heading
    return isinstance(h, Uniform) and bool(np.isclose(h.high - h.low, 2 * np.pi))


# --------------------------------------------------------------------------- quantization
@dataclass(frozen=True)
class Quantization:
    """A discrete stand-in for a pattern.

    Attributes
    ----------
    atoms : ndarray, shape (A, 2)
    weights : ndarray, shape (A,)
        Positive, summing to 1.
    error : float
        Upper bound on W2(pattern, sum_a weights_a delta_atoms_a) (length units): the root mean
        squared distance of the map sending each point to its cell's atom.
    certified : bool
        True when ``error`` is exact arithmetic on the pattern (built-in patterns, Empirical);
        False for a user pattern quantized from a Monte Carlo sample (then ``error`` adds an
        estimate of the sampling gap).
    """

    atoms: np.ndarray
    weights: np.ndarray
    error: float
    certified: bool = True


def _q_segment(p: Segment, n: int) -> Quantization:
    s = (np.arange(n) + 0.5) / n
    L = float(np.hypot(*(np.asarray(p.end) - np.asarray(p.start))))
    return Quantization(p.curve(s), np.full(n, 1.0 / n), L / n / np.sqrt(12.0))


def _q_circle(p: Circle, n: int) -> Quantization:
    a = np.pi / n  # half-angle of each arc
    phi = 2 * np.pi * (np.arange(n) + 0.5) / n
    k = np.sin(a) / a  # arc centroid at k * r from the centre
    atoms = np.asarray(p.center) + p.radius * k * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    return Quantization(atoms, np.full(n, 1.0 / n), p.radius * np.sqrt(max(1.0 - k * k, 0.0)))


def _q_rectangle(p: Rectangle, n: int) -> Quantization:
    lo, hi = np.asarray(p.lower), np.asarray(p.upper)
    w, h = hi - lo
    nx = max(1, int(round(np.sqrt(n * w / h))))
    ny = max(1, int(round(n / nx)))
    hx, hy = w / nx, h / ny
    cx = lo[0] + hx * (np.arange(nx) + 0.5)
    cy = lo[1] + hy * (np.arange(ny) + 0.5)
    X, Y = np.meshgrid(cx, cy, indexing="ij")
    m = nx * ny
    return Quantization(
        np.column_stack([X.ravel(), Y.ravel()]), np.full(m, 1.0 / m), float(np.sqrt((hx**2 + hy**2) / 12.0))
    )


def _q_disk(p: Disk, n: int) -> Quantization:
    # Rings of equal width, each cut into sectors of about that width: near-square cells.
    R = p.radius
    nr = max(1, int(round(np.sqrt(n / np.pi))))
    edges = R * np.arange(nr + 1) / nr
    atoms, weights, err2 = [], [], 0.0
    for i in range(nr):
        ra, rb = edges[i], edges[i + 1]
        s = max(1, int(round(2 * np.pi * (i + 0.5))))
        a = np.pi / s
        ring_w = (rb**2 - ra**2) / R**2
        rc = (2.0 / 3.0) * (rb**3 - ra**3) / (rb**2 - ra**2) * (np.sin(a) / a if s > 1 else 0.0)
        phi = 2 * np.pi * (np.arange(s) + 0.5) / s
        atoms.append(np.asarray(p.center) + rc * np.stack([np.cos(phi), np.sin(phi)], axis=1))
        weights.append(np.full(s, ring_w / s))
        # E|X - c|^2 over a cell = E|X|^2 - |c|^2 (centroid), the same for every sector of a ring.
        err2 += ring_w * ((ra**2 + rb**2) / 2.0 - rc**2)
    return Quantization(np.concatenate(atoms), np.concatenate(weights), float(np.sqrt(max(err2, 0.0))))


def _kmeans(
    points: np.ndarray, n: int, rng: np.random.Generator, iters: int = 30
) -> tuple[np.ndarray, np.ndarray, float]:
    """Lloyd's algorithm; returns atoms (cluster means), weights and the exact assignment cost (rms)."""
    from scipy.spatial import cKDTree

    c = points[rng.choice(points.shape[0], n, replace=False)].copy()
    for _ in range(iters):
        lab = cKDTree(c).query(points)[1]
        cnt = np.bincount(lab, minlength=n)
        sums = np.stack([np.bincount(lab, points[:, d], minlength=n) for d in range(2)], axis=1)
        keep = cnt > 0
        c[keep] = sums[keep] / cnt[keep, None]
    lab = cKDTree(c).query(points)[1]
    cnt = np.bincount(lab, minlength=n)
    keep = cnt > 0
    sums = np.stack([np.bincount(lab, points[:, d], minlength=n) for d in range(2)], axis=1)
    c = sums[keep] / cnt[keep, None]
    remap = -np.ones(n, dtype=int)
    remap[np.flatnonzero(keep)] = np.arange(keep.sum())
    lab = remap[lab]
    err = float(np.sqrt(np.mean(np.sum((points - c[lab]) ** 2, axis=1))))
    return c, cnt[keep] / points.shape[0], err


def quantize(pattern: Pattern, n_atoms: int = 24, *, n_mc: int = 20_000, seed: int = 0) -> Quantization:
    """Discrete approximation of a pattern with a bound on its W2 error.

    Parameters
    ----------
    pattern : Pattern
    n_atoms : int, default 24
        Approximate number of atoms (exact for Segment and Circle).
    n_mc : int, default 20_000
        Monte Carlo sample size for patterns without an exact rule (user subclasses).
    seed : int, default 0
        Seed of k-means initialization (Empirical, user patterns) and of the Monte Carlo sample.

    Returns
    -------
    Quantization
        Exact rules: Segment (equal pieces), Circle (equal arcs, atoms at arc centroids),
        Rectangle (grid), Disk (equal-width rings cut into sectors, atoms at cell centroids,
        exact cell masses), Mixture (components in proportion), Empirical (k-means of its
        points). Otherwise k-means of a sample (``certified=False``).
    """
    n = check_positive_int(n_atoms, "n_atoms")
    rng = np.random.default_rng(seed)
    if isinstance(pattern, Segment):
        return _q_segment(pattern, n)
    if isinstance(pattern, Circle):
        return _q_circle(pattern, n)
    if isinstance(pattern, Rectangle):
        return _q_rectangle(pattern, n)
    if isinstance(pattern, Disk):
        return _q_disk(pattern, n)
    if isinstance(pattern, Mixture):
        parts = [
            quantize(c, max(1, int(round(n * w))), n_mc=n_mc, seed=seed)
            for c, w in zip(pattern.components, pattern.weights)
        ]
        ws = np.asarray(pattern.weights)
        return Quantization(
            np.concatenate([q.atoms for q in parts]),
            np.concatenate([w * q.weights for q, w in zip(parts, ws)]),
            float(np.sqrt(sum(w * q.error**2 for q, w in zip(parts, ws)))),
            all(q.certified for q in parts),
        )
    if isinstance(pattern, Empirical):
        pts = np.asarray(pattern.points)
        uniq, cnt = np.unique(pts, axis=0, return_counts=True)
        if uniq.shape[0] <= n:
            return Quantization(uniq, cnt / pts.shape[0], 0.0)
        a, w, e = _kmeans(pts, n, rng)
        return Quantization(a, w, e)
    if not isinstance(pattern, Pattern):
        raise TypeError(f"pattern must be a Pattern, got {type(pattern).__name__}")
    n_mc = check_positive_int(n_mc, "n_mc", minimum=n)
    pts = pattern.sample(n_mc, rng)
    a, w, e = _kmeans(pts, n, rng)
    from ..metrics import wasserstein2

    # Sampling gap estimate: W2 between two independent samples of the pattern.
    gap = wasserstein2(pattern.sample(1000, rng), pattern, rng, n=1000).value
    return Quantization(a, w, e + gap, certified=False)


# --------------------------------------------------------------------------- covariance check
@dataclass(frozen=True)
class CovarianceCheck:
    """The necessary condition ``Sigma_F - Sigma_0 >= 0`` (and a fixed mean for random headings).

    Attributes
    ----------
    reachable : bool
        False when the target is certainly unreachable (up to ``tol``).
    min_eig : float
        Smallest eigenvalue of ``Sigma_F - Sigma_0`` (negative: the variance would have to fall).
    direction : ndarray, shape (2,)
        Its eigenvector.
    initial_var, target_var : float
        Variances of the initial and target patterns along ``direction``.
    mean_fixed : bool
        True when the initial heading is rotation-uniform (``E[Z] = 0``): the centroid cannot move.
    mean_shift : float
        ``|m_F - m_0|``.
    message : str
    """

    reachable: bool
    min_eig: float
    direction: np.ndarray
    initial_var: float
    target_var: float
    mean_fixed: bool
    mean_shift: float
    message: str


def covariance_check(task: Task, tol: float = 1e-9, warn: bool = False) -> CovarianceCheck:
    """Cheap necessary condition for reachability (independent coupling).

    ``Z`` is independent of ``X_0``, so ``Cov(X_T) = Cov(X_0) + Cov(Z)`` can only grow: if
    ``Sigma_F - Sigma_0`` has a negative eigenvalue, no broadcast controller can form the
    target. With a rotation-uniform initial heading ``E[Z] = 0``: the mean cannot move either.

    Parameters
    ----------
    task : Task
    tol : float, default 1e-9
        Tolerance on the eigenvalue and the mean shift (length^2 and length units).
    warn : bool, default False
        Also emit a :class:`ReachabilityWarning` when unreachable.

    Raises
    ------
    BoundNotApplicableError
        For functional coupling (the task's position is a function of beta).
    """
    _check_independent(task)
    S0, SF = task.swarm.initial.covariance(), task.target.covariance()
    ev, evec = np.linalg.eigh(SF - S0)
    d = evec[:, 0]
    v0, vF = float(d @ S0 @ d), float(d @ SF @ d)
    m0, mF = np.asarray(task.swarm.initial.mean()), np.asarray(task.target.mean())
    shift = float(np.hypot(*(mF - m0)))
    fixed = _heading_is_rotation_uniform(task)
    msgs = []
    if ev[0] < -tol:
        msgs.append(
            f"target of task {task.name!r} is unreachable by any broadcast controller: along direction "
            f"({d[0]:.3g}, {d[1]:.3g}) the variance would have to fall from {v0:.4g} to {vF:.4g}, but with independent "
            "coupling the final covariance is Cov(X_0) + Cov(Z) >= Cov(X_0)"
        )
    if fixed and shift > tol:
        msgs.append(
            f"target of task {task.name!r} is unreachable: the initial headings are rotation-uniform, so E[Z] = 0 and the "
            f"centroid cannot move, but the target mean is {shift:.4g} away"
        )
    ok = not msgs
    msg = "; ".join(msgs) if msgs else f"covariance check passed for task {task.name!r} (necessary condition only)"
    if warn and not ok:
        warnings.warn(msg, ReachabilityWarning, stacklevel=2)
    return CovarianceCheck(ok, float(ev[0]), d, v0, vF, fixed, shift, msg)


def gelbrich_bound(task: Task) -> float:
    """Exact lower bound on ``inf_nu W2(mu_0 * nu, mu_F)`` from means and covariances.

    ``min_{C >= 0} |m - m_F|^2 + B^2(Sigma_0 + C, Sigma_F)``, with ``C = c I`` when the heading is
    uniform over a full turn and ``m = m_0`` when it is rotation-uniform (otherwise ``m`` is free).
    ``B^2(S, Sigma_F) = tr S + tr Sigma_F - 2 max{tr K : [[S, K], [K^T, Sigma_F]] >= 0}``, a small SDP.

    Returns
    -------
    float
        Length units; 0 when the moment condition is satisfiable.
    """
    import cvxpy as cp

    _check_independent(task)
    S0, SF = task.swarm.initial.covariance(), task.target.covariance()
    m0, mF = np.asarray(task.swarm.initial.mean()), np.asarray(task.target.mean())
    mean_term = float(np.sum((mF - m0) ** 2)) if _heading_is_rotation_uniform(task) else 0.0
    K = cp.Variable((2, 2))
    if _heading_is_full_turn(task):
        c = cp.Variable(nonneg=True)
        S = S0 + c * np.eye(2)
        cons = []
    else:
        C = cp.Variable((2, 2), PSD=True)
        S = S0 + C
        cons = []
    # Symmetric block matrix [[S, K], [K^T, SF]] >= 0; SF is data, S affine.
    M = cp.bmat([[S, K], [K.T, SF]])
    cons.append(0.5 * (M + M.T) >> 0)
    prob = cp.Problem(cp.Minimize(cp.trace(S) + np.trace(SF) - 2 * cp.trace(K)), cons)
    prob.solve(solver="CLARABEL")
    if prob.status not in ("optimal", "optimal_inaccurate"):
        raise RuntimeError(f"Gelbrich SDP failed: solver status {prob.status!r}")
    # Solver tolerance: subtract a small margin so the bound stays a bound.
    b2 = max(float(prob.value) - 1e-7, 0.0)
    return float(np.sqrt(mean_term + b2))


# --------------------------------------------------------------------------- transport LP
@dataclass(frozen=True)
class BoundResult:
    """The reachability bound and everything needed to read it.

    Attributes
    ----------
    lower : float
        Certified lower bound on the final W2 of ANY broadcast controller (length units):
        ``max(gelbrich, lp_lower)``.
    gelbrich : float
        Exact moment bound (:func:`gelbrich_bound`).
    lp_lower : float
        ``max(0, sqrt(lp_value) - e_initial - e_target)``.
    lp_value : float
        Optimum of the discretized LP (hinged squared cost), length^2.
    lp_plain : float
        Plain squared cost of the LP's optimal plan: ``sqrt`` of it is the W2 achieved on the
        quantized patterns by the best grid law ``nu``.
    upper : float
        ``sqrt(lp_plain) + e_initial + e_target``: the relaxation's optimum is at most this
        (no statement about realizable controls).
    e_initial, e_target : float
        Quantization errors (W2 upper bounds).
    delta : float
        Half-diagonal of the displacement grid cell (absorbed by the hinged cost).
    grid_shape : tuple of int
        Displacement grid (nx, ny).
    n_initial_atoms, n_target_atoms : int
    n_variables : int
        LP size.
    solve_time : float
        Seconds (wall clock).
    status : str
        LP solver status.
    certified : bool
        False when a quantization relied on Monte Carlo (user patterns).
    check : CovarianceCheck
    nu_atoms, nu_weights : ndarray
        The LP's optimal displacement law (support, shape (G', 2), and weights).
    speed_limited : bool
        True when the LP restricted displacements to each beta bin's reach (the speed limit can
        bind for this task); False when every relevant displacement is within every robot's reach.
    reach : float
        ``v_max * T * beta_max``: the farthest any robot can drive (length units).
    """

    lower: float
    gelbrich: float
    lp_lower: float
    lp_value: float
    lp_plain: float
    upper: float
    e_initial: float
    e_target: float
    delta: float
    grid_shape: tuple
    n_initial_atoms: int
    n_target_atoms: int
    n_variables: int
    solve_time: float
    status: str
    certified: bool
    check: CovarianceCheck
    nu_atoms: np.ndarray = field(repr=False)
    nu_weights: np.ndarray = field(repr=False)
    speed_limited: bool = False
    reach: float = float("inf")

    def describe(self) -> str:
        """One paragraph for reports."""
        s = (
            f"Reachability bound: no broadcast controller can bring W2 below {self.lower:.4g} "
            f"(moment/Gelbrich bound {self.gelbrich:.4g}; transport LP {self.lp_lower:.4g} = sqrt({self.lp_value:.4g}) - "
            f"quantization errors {self.e_initial:.3g} (initial) + {self.e_target:.3g} (target), displacement grid "
            f"{self.grid_shape[0]}x{self.grid_shape[1]} with rounding {self.delta:.3g} absorbed; LP relaxation optimum "
            f"<= {self.upper:.4g}; {self.n_variables} variables, {self.solve_time:.2g} s, status {self.status})"
        )
        if self.speed_limited:
            s += (
                f"; displacements limited to the reach v_max T beta per beta bin (at most {self.reach:.4g}), "
                "the target lies beyond part of it"
            )
        if not self.certified:
            s += " [quantization from a Monte Carlo sample: not certified]"
        if not self.check.reachable:
            s += f". {self.check.message}"
        return s + "."

    def to_dict(self) -> dict:
        return {
            "lower": self.lower,
            "gelbrich": self.gelbrich,
            "lp_lower": self.lp_lower,
            "lp_value": self.lp_value,
            "lp_plain": self.lp_plain,
            "upper": self.upper,
            "e_initial": self.e_initial,
            "e_target": self.e_target,
            "delta": self.delta,
            "grid_shape": list(self.grid_shape),
            "n_initial_atoms": self.n_initial_atoms,
            "n_target_atoms": self.n_target_atoms,
            "n_variables": self.n_variables,
            "solve_time": self.solve_time,
            "status": self.status,
            "certified": self.certified,
            "reachable_by_covariance": self.check.reachable,
            "covariance_message": self.check.message,
            "speed_limited": self.speed_limited,
            "reach": self.reach,
        }


def reach_bins(task: Task, n_bins: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Largest distance a robot can drive over the horizon, per quantile bin of its beta law.

    Parameters
    ----------
    task : Task
    n_bins : int, default 8
        Quantile bins of a continuous beta law (a discrete law uses its own atoms).

    Returns
    -------
    radii : ndarray, shape (k,)
        ``v_max * T * beta_k^+`` (length units), ``beta_k^+`` the bin's upper end, increasing.
    masses : ndarray, shape (k,)
        Probability of each bin, summing to 1.
    """
    law = task.swarm.beta
    if law.continuous:
        q = np.arange(1, n_bins + 1) / n_bins
        ub = np.asarray(law.ppf(q), dtype=float)
        ub[-1] = law.high
        masses = np.full(n_bins, 1.0 / n_bins)
    else:
        ub, masses = law.quadrature(64)
        ub, inv = np.unique(np.asarray(ub, float), return_inverse=True)
        masses = np.bincount(inv.ravel(), np.asarray(masses, float))
    return task.v_max * task.T * ub, masses


def _axes(lo0, hi0, loF, hiF, shift, n_grid: int, reach: float | None = None):
    """Per-axis displacement nodes ``shift[d] + h_d * j`` covering ``[loF - hi0, hiF - lo0]``.

    With ``reach`` (the fastest robot's range) the interval is widened to contain 0 and cut to
    ``[-reach, reach]`` (see the module docstring: clamping into it never lengthens a displacement).
    Returns (axes, spacings, first indices); an axis of zero extent has one node and spacing 0.
    """
    zlo, zhi = np.asarray(loF) - np.asarray(hi0), np.asarray(hiF) - np.asarray(lo0)
    if reach is not None:
        zlo = np.maximum(np.minimum(zlo, 0.0), -reach)
        zhi = np.minimum(np.maximum(zhi, 0.0), reach)
    span = zhi - zlo
    h = np.max(span) / max(n_grid - 1, 1)
    axes, hs, j0s = [], [], []
    for d in range(2):
        if span[d] <= 1e-12:
            axes.append(np.array([0.5 * (zlo[d] + zhi[d])]))
            hs.append(0.0)
            j0s.append(0)
            continue
        hd = span[d] / max(int(np.ceil(span[d] / h)), 1)
        # Nearest-node rounding of any displacement in [zlo, zhi] then moves it <= hd / 2.
        j0 = int(np.floor((zlo[d] - shift[d]) / hd + 1e-9))
        j1 = int(np.ceil((zhi[d] - shift[d]) / hd - 1e-9))
        axes.append(shift[d] + hd * np.arange(j0, j1 + 1))
        hs.append(hd)
        j0s.append(j0)
    return axes, hs, j0s


def _snap(q: Quantization, hs) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Move atoms to the lattice ``h_d * Z`` (per axis); merge duplicates.

    Atoms are cell centroids, so by Pythagoras the map X -> snapped atom of X's cell has
    mean squared displacement ``error^2 + sum_i p_i |a_i - snapped_i|^2``.

    Returns integer lattice indices (m, 2), lattice points (m, 2), weights (m,), new error.
    """
    idx = np.zeros(q.atoms.shape, dtype=np.int64)
    pts = q.atoms.copy()
    for d in range(2):
        if hs[d] > 0:
            idx[:, d] = np.round(q.atoms[:, d] / hs[d]).astype(np.int64)
            pts[:, d] = idx[:, d] * hs[d]
        else:
            # Zero-extent axis: every atom of this pattern has the same coordinate (the box is flat).
            pts[:, d] = q.atoms[0, d]
    err2 = q.error**2 + float(np.sum(q.weights * np.sum((q.atoms - pts) ** 2, axis=1)))
    uniq, inv = np.unique(idx, axis=0, return_inverse=True)
    inv = inv.ravel()
    w = np.bincount(inv, q.weights)
    p = np.zeros((uniq.shape[0], 2))
    p[inv] = pts
    return uniq, p, w, float(np.sqrt(err2))


def _bounds(pattern: Pattern, rng) -> tuple[np.ndarray, np.ndarray]:
    try:
        lo, hi = pattern.bounds()
        return np.asarray(lo, float), np.asarray(hi, float)
    except NotImplementedError:
        pts = pattern.sample(20_000, rng)
        return pts.min(axis=0), pts.max(axis=0)


def reachability_bound(
    task: Task,
    *,
    n_initial_atoms: int = 256,
    n_target_atoms: int = 64,
    n_grid: int = 30,
    solver: str = "HIGHS",
    seed: int = 0,
    warn: bool = True,
    speed_limit: bool = True,
    n_beta_bins: int = 16,
    max_variables: int = 250_000,
) -> BoundResult:
    """Certified lower bound on the final W2 that any broadcast controller can reach.

    See the module docstring for the argument. The initial quantization is snapped to the
    displacement grid's lattice, so ``mu0_hat * nu_hat`` lives on one lattice and the plan
    ``pi[i, k, j]`` aggregates exactly to ``pi[l, j]`` over lattice points ``l = a_i + z_k``
    (the cost depends on the sum only): the LP has ``L * B + G`` variables instead of
    ``A * G * B``. Defaults solve in seconds; errors shrink like 1/atoms and 1/n_grid.

    Parameters
    ----------
    task : Task
        Independent coupling required.
    n_initial_atoms : int, default 256
        Quantization size of mu_0 before snapping to the lattice (:func:`quantize`).
    n_target_atoms : int, default 64
        Quantization size of mu_F (the LP grows linearly in it).
    n_grid : int, default 30
        Displacement grid nodes along the longer side of the box of relevant displacements.
    solver : str, default "HIGHS"
        cvxpy LP solver ("HIGHS" or "CLARABEL").
    seed : int, default 0
        For quantizations that need random draws (Empirical, user patterns).
    warn : bool, default True
        Emit a :class:`ReachabilityWarning` when the covariance check fails.
    speed_limit : bool, default True
        Use the speed and horizon limit ``|Z| <= v_max beta T`` where it can bind (module docstring).
    n_beta_bins : int, default 16
        Quantile bins of a continuous beta law for the per-bin reach. Where the limit binds the
        grid has ``2 n_grid`` nodes along its longer side: the reach disk is usually much longer
        than the target, and the rounding ``delta`` comes straight off the bound.
    max_variables : int, default 250000
        Where the limit binds, the doubled grid is coarsened (never below ``n_grid`` nodes) until
        the LP has at most this many variables: the LP's time grows faster than its size
        (circle-to-circle over T = 2 s: 511,497 variables in 68 s uncapped, 205,681 in 13 s
        capped, on 2 cores), while the bound stays certified (only ``delta`` grows).

    Returns
    -------
    BoundResult

    Raises
    ------
    BoundNotApplicableError
        Monotone coupling.
    RuntimeError
        The LP solver did not report an optimal solution (its status is in the message).
    """
    import cvxpy as cp
    import scipy.sparse as sp

    _check_independent(task)
    n_grid = check_positive_int(n_grid, "n_grid", minimum=2)
    if solver not in ("HIGHS", "CLARABEL"):
        raise ValueError(f"solver must be 'HIGHS' or 'CLARABEL', got {solver!r}")
    check = covariance_check(task)
    if warn and not check.reachable:
        warnings.warn(check.message, ReachabilityWarning, stacklevel=2)
    gel = gelbrich_bound(task)

    rng = np.random.default_rng(seed)
    mu0, muF = task.swarm.initial, task.target
    q0 = quantize(mu0, n_initial_atoms, seed=seed)
    qF = quantize(muF, n_target_atoms, seed=seed)
    lo0, hi0 = _bounds(mu0, rng)
    loF, hiF = _bounds(muF, rng)
    # Aligning the grid with the mean shift makes the pure translation a node.
    shift = np.asarray(muF.mean()) - np.asarray(mu0.mean())
    radii, masses = reach_bins(task, check_positive_int(n_beta_bins, "n_beta_bins"))
    corners = np.array([[a, b] for a in (loF[0] - hi0[0], hiF[0] - lo0[0]) for b in (loF[1] - hi0[1], hiF[1] - lo0[1])])
    # Every relevant displacement within the slowest robot's reach: the limit cannot bind and the
    # plain LP (clamped into the box) is the same problem.
    limited = bool(speed_limit) and float(np.max(np.hypot(corners[:, 0], corners[:, 1]))) > radii[0]
    max_variables = check_positive_int(max_variables, "max_variables")
    n_nodes = 2 * n_grid if limited else n_grid
    while True:
        axes, hs, j0s = _axes(lo0, hi0, loF, hiF, shift, n_nodes, reach=float(radii[-1]) if limited else None)
        ia, pa, p, e0 = _snap(q0, hs)
        gshape = (axes[0].size, axes[1].size)
        # Displacement k = (kx, ky) sits at shift + h * (j0 + k); initial atom at h * ia (+ flat coords).
        KX, KY = np.meshgrid(np.arange(gshape[0]), np.arange(gshape[1]), indexing="ij")
        kidx = np.column_stack([KX.ravel(), KY.ravel()])
        G = kidx.shape[0]
        # Lattice of sums l = ia + k (integer offsets per axis).
        lmin = ia.min(axis=0)
        ext = ia.max(axis=0) - lmin + np.array(gshape)
        lid = (ia[:, None, :] - lmin) + kidx[None, :, :]  # (A', G, 2)
        flat = lid[..., 0] * ext[1] + lid[..., 1]  # (A', G)
        used, inv = np.unique(flat.ravel(), return_inverse=True)
        L = used.size
        if n_nodes <= n_grid or L * qF.atoms.shape[0] + G <= max_variables:
            break
        n_nodes = max(n_grid, int(0.8 * n_nodes))
    delta = 0.5 * float(np.hypot(*hs))
    Zg = np.column_stack([axes[0][kidx[:, 0]], axes[1][kidx[:, 1]]])
    # Lattice point coordinates: initial atom + displacement (any (i, k) mapping to l gives the same point).
    pts_all = (pa[:, None, :] + Zg[None, :, :]).reshape(-1, 2)
    lpts = np.zeros((L, 2))
    lpts[inv.ravel()] = pts_all
    Ap = p.size
    # r_l = sum_{(i,k) -> l} p_i w_k : the convolution mu0_hat * nu_hat, linear in w.
    Cconv = sp.csr_matrix((np.repeat(p, G), (inv.ravel(), np.tile(np.arange(G), Ap))), shape=(L, G))
    B = qF.atoms.shape[0]
    dist = np.sqrt(np.sum((lpts[:, None, :] - qF.atoms[None, :, :]) ** 2, axis=-1))  # (L, B)
    c_plain = (dist**2).ravel()
    c_hinge = (np.maximum(dist - delta, 0.0) ** 2).ravel()
    nv = L * B
    M_l = sp.csr_matrix((np.ones(nv), (np.repeat(np.arange(L), B), np.arange(nv))), shape=(L, nv))
    M_j = sp.csr_matrix((np.ones(nv), (np.tile(np.arange(B), L), np.arange(nv))), shape=(B, nv))
    x = cp.Variable(nv, nonneg=True)
    if limited:
        # Bin k's weights live on the nodes it can reach; nu = sum of the bins' weights.
        zlen = np.hypot(Zg[:, 0], Zg[:, 1])
        bins, nodes = np.nonzero(zlen[None, :] <= radii[:, None] + delta + 1e-12)
        if np.any(np.bincount(bins, minlength=radii.size) == 0):
            raise RuntimeError("reachability LP: a beta bin reaches no displacement node (grid too coarse)")
        wb = cp.Variable(bins.size, nonneg=True)
        agg = sp.csr_matrix((np.ones(bins.size), (nodes, np.arange(bins.size))), shape=(G, bins.size))
        per_bin = sp.csr_matrix((np.ones(bins.size), (bins, np.arange(bins.size))), shape=(radii.size, bins.size))
        w = agg @ wb
        cons = [M_l @ x - Cconv @ w == 0, M_j @ x == qF.weights, per_bin @ wb == masses]
    else:
        w = cp.Variable(G, nonneg=True)
        cons = [M_l @ x - Cconv @ w == 0, M_j @ x == qF.weights]
    prob = cp.Problem(cp.Minimize(c_hinge @ x), cons)
    t0 = time.perf_counter()
    from .._io import quiet_c_stdout

    try:
        with quiet_c_stdout():
            prob.solve(solver=solver)
    except cp.error.SolverError as exc:
        raise RuntimeError(f"reachability LP failed in {solver}: {exc}") from exc
    dt = time.perf_counter() - t0
    if prob.status != "optimal":
        raise RuntimeError(f"reachability LP not solved: solver {solver} status {prob.status!r}")
    xv = np.maximum(np.asarray(x.value), 0.0)
    # Solver tolerance: a small margin keeps the optimum's value on the safe side.
    lp = max(float(prob.value) - 1e-7, 0.0)
    plain = float(c_plain @ xv)
    lp_lower = max(0.0, float(np.sqrt(lp)) - e0 - qF.error)
    if warn and limited and lp_lower > 1e-6:
        warnings.warn(
            f"target of task {task.name!r} lies beyond the reach of the swarm (a robot drives at most "
            f"v_max beta T <= {radii[-1]:.4g}): no broadcast controller gets W2 below {lp_lower:.4g}",
            ReachabilityWarning,
            stacklevel=2,
        )
    wv = np.maximum(np.asarray(w.value), 0.0)
    keep = wv > 1e-9
    return BoundResult(
        lower=max(gel, lp_lower),
        gelbrich=gel,
        lp_lower=lp_lower,
        lp_value=lp,
        lp_plain=plain,
        upper=float(np.sqrt(plain)) + e0 + qF.error,
        e_initial=e0,
        e_target=qF.error,
        delta=delta,
        grid_shape=gshape,
        n_initial_atoms=Ap,
        n_target_atoms=B,
        n_variables=nv + G,
        solve_time=dt,
        status=str(prob.status),
        certified=q0.certified and qF.certified,
        check=check,
        nu_atoms=Zg[keep],
        nu_weights=wv[keep] / wv[keep].sum(),
        speed_limited=limited,
        reach=float(radii[-1]),
    )
