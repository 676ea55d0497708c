"""Identification of the wheel factor beta from tracked robots, and of the swarm's beta law.

Under broadcast inputs that are known, a robot's trajectory depends on its own parameters only:
with initial position ``x0``, heading ``theta0`` and factor ``beta``, its position after ``l``
steps is ``x0 + D_l(beta, theta0)`` with ``D`` the exact unicycle flow of
:func:`momentctl.simulate.simulate` (heading ``theta0 + beta phi_l``, displacement scaled by
``beta``). From observed positions ``p_0 ... p_L`` (with noise) :func:`identify_beta` fits, per
robot and vectorized over robots,

    min_{beta, x0 [, theta0]}  sum_l |p_l - x0 - D_l(beta, theta0)|^2 / sigma^2 + (beta - mu0)^2 / s0^2

``x0`` (and an unknown ``theta0``, by 2-D Procrustes) is profiled out in closed form, so the fit
is one-dimensional in beta: a grid over a widened support, then golden-section refinement. The
Gaussian prior ``N(mu0, s0^2)`` (the design law's mean and std) only matters where the motion
carries no information (``v = 0`` so far, a pure turn): there the estimate is ``mu0`` with
posterior std ``s0``, instead of an arbitrary point of a flat objective. ``sigma`` is the
measurement noise, estimated from the pooled residuals when not given.

:func:`estimate_beta_law` turns the per-robot estimates into a law of the whole swarm
(:class:`EstimatedBetaLaw`): a mixture of the design law and a Gaussian-kernel smoothing of
the estimates, weighted by how strongly the data reject the design law (see its docstring for
why).

:class:`OnlineBetaFilter` is the recursive form of the same fit for feedback policies: batched
over episodes x robots, updated once per step from running sums (no trajectory is stored), it
gives per-robot estimates and three features of the swarm's law (mean, spread, confidence)
that a learned policy observes beside the tracked moments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validation import check_finite_array
from .controls import ControlSignal
from .distributions import Fixed, ScalarLaw
from .latent import DECISION_STEP, decision_step
from .simulate import simulate

__all__ = [
    "BetaEstimate",
    "identify_beta",
    "EstimatedBetaLaw",
    "estimate_beta_law",
    "OnlineBetaFilter",
    "EVIDENCE_Z",
    "evidence_features",
    "EvidenceFilter",
    "LawTracker",
]

_GOLDEN = 0.5 * (np.sqrt(5.0) - 1.0)
_SIGMA_FLOOR = 1e-6  # position units: below it the prior's pull on an informative fit is < 1e-8


@dataclass(frozen=True)
class BetaEstimate:
    """Result of :func:`identify_beta`.

    Attributes
    ----------
    beta : ndarray, shape (n,)
        MAP estimate of each tracked robot's factor.
    std : ndarray, shape (n,)
        Posterior std (Gauss--Newton: ``(I / sigma^2 + 1 / s0^2)^(-1/2)`` with ``I`` the
        information of the trajectory about beta); ``s0`` for a robot that has not moved.
    information : ndarray, shape (n,)
        ``sum_l |d D_l / d beta|^2`` (centred over time: ``x0`` is unknown), length^2.
    noise_std : float
        The measurement noise used (given, or estimated from the pooled residuals).
    theta0 : ndarray, shape (n,)
        Initial headings (given, or estimated).
    x0 : ndarray, shape (n, 2)
        Fitted initial positions.
    residual_rms : ndarray, shape (n,)
        Per-robot RMS fit residual per coordinate (length units); far above ``noise_std``
        means the robot did not follow the model (stopped, slipped, collided).
    """

    beta: np.ndarray
    std: np.ndarray
    information: np.ndarray
    noise_std: float
    theta0: np.ndarray
    x0: np.ndarray
    residual_rms: np.ndarray | None = None


def _profile(b, obs, ctrl: ControlSignal, theta0):
    """RSS of the best (x0 [, theta0]) for each beta; b (..., n) -> rss (..., n), D (L+1, ..., n, 2), theta (..., n)."""
    known = theta0 is not None
    th = np.broadcast_to(theta0 if known else 0.0, b.shape)
    s0 = np.zeros(b.shape + (3,))
    s0[..., 2] = th
    D = simulate(s0, b, ctrl)[..., :2]  # (L+1, ..., n, 2)
    P = obs.reshape((obs.shape[0],) + (1,) * (b.ndim - 1) + obs.shape[1:])
    Pc = P - P.mean(axis=0)
    Dc = D - D.mean(axis=0)
    if known:
        rss = np.sum((Pc - Dc) ** 2, axis=(0, -1))
        return rss, D, th
    # 2-D Procrustes: the rotation that best maps the centred displacement onto the observation.
    dot = np.sum(Dc[..., 0] * Pc[..., 0] + Dc[..., 1] * Pc[..., 1], axis=0)
    crs = np.sum(Dc[..., 0] * Pc[..., 1] - Dc[..., 1] * Pc[..., 0], axis=0)
    rss = np.sum(Pc**2, axis=(0, -1)) + np.sum(Dc**2, axis=(0, -1)) - 2.0 * np.hypot(dot, crs)
    return np.maximum(rss, 0.0), D, np.arctan2(crs, dot)


def _fit(obs, ctrl, theta0, grid, sigma, mu0, s0, iters):
    def obj(b):
        rss = _profile(b, obs, ctrl, theta0)[0]
        return rss / sigma**2 + ((b - mu0) / s0) ** 2

    n = obs.shape[1]
    G = np.broadcast_to(grid[:, None], (grid.size, n))
    f = obj(np.ascontiguousarray(G))
    k = np.argmin(f, axis=0)
    lo = np.maximum(grid[np.maximum(k - 1, 0)], grid[0])
    hi = np.minimum(grid[np.minimum(k + 1, grid.size - 1)], grid[-1])
    lo = np.where(k == 0, grid[0], lo)
    hi = np.where(k == grid.size - 1, grid[-1], hi)
    # Vectorized golden-section search on each robot's bracket (one local minimum at grid scale).
    c = hi - _GOLDEN * (hi - lo)
    d = lo + _GOLDEN * (hi - lo)
    fc, fd = obj(c), obj(d)
    for _ in range(iters):
        left = fc < fd
        hi = np.where(left, d, hi)
        lo = np.where(left, lo, c)
        new_c = hi - _GOLDEN * (hi - lo)
        new_d = lo + _GOLDEN * (hi - lo)
        c, d = np.where(left, new_c, d), np.where(left, c, new_d)
        fnew = obj(np.where(left, c, d))
        fc, fd = np.where(left, fnew, fd), np.where(left, fc, fnew)
        if np.all(hi - lo < 1e-12):
            break
    return 0.5 * (lo + hi)


def identify_beta(
    positions: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    tau: float,
    *,
    theta0: float | np.ndarray | None = 0.0,
    prior: tuple[float, float] = (1.0, 0.2),
    noise_std: float | None = None,
    beta_range: tuple[float, float] | None = None,
    grid_points: int = 81,
) -> BetaEstimate:
    """Least-squares (MAP) estimate of each robot's beta from its observed positions.

    Parameters
    ----------
    positions : ndarray, shape (L + 1, n, 2)
        Observed positions of the n robots at steps 0..L (noisy measurements allowed).
    u, v : ndarray, shape (L,)
        Broadcast inputs applied over steps 0..L-1 (after saturation).
    tau : float
        Step length (s).
    theta0 : float, ndarray (n,) or None, default 0.0
        Known initial headings (rad); None estimates them too (Procrustes).
    prior : (mean, std), default (1.0, 0.2)
        Gaussian prior on beta, typically the design law's mean and std; it decides the
        estimate only where the motion is uninformative.
    noise_std : float, optional
        Std of the position noise (length units). Default: estimated from the pooled residuals
        of a first, prior-free fit (floored at 1e-6).
    beta_range : (low, high), optional
        Search interval; default ``prior mean -+ 5 prior std`` (clipped to beta > 0.01).
    grid_points : int, default 81
        Grid over the search interval before the golden-section refinement.

    Returns
    -------
    BetaEstimate

    Notes
    -----
    Accuracy (tests/test_identification.py): without noise the estimate is exact to < 1e-6
    (golden section to a 1e-12 bracket); with noise the error is Gaussian with the reported
    ``std`` to first order.
    """
    obs = check_finite_array(positions, "positions", shape_tail=(2,))
    if obs.ndim != 3:
        raise ValueError(f"positions must have shape (L + 1, n, 2), got {obs.shape}")
    L = obs.shape[0] - 1
    u = check_finite_array(u, "u", ndim=1)
    v = check_finite_array(v, "v", ndim=1)
    if u.shape != (L,) or v.shape != (L,):
        raise ValueError(f"u and v must have shape ({L},) to match positions {obs.shape}, got {u.shape}, {v.shape}")
    if not (np.isfinite(tau) and tau > 0):
        raise ValueError(f"tau must be a positive number, got {tau}")
    mu0, s0 = float(prior[0]), float(prior[1])
    if not (mu0 > 0 and s0 > 0):
        raise ValueError(f"prior must be (mean > 0, std > 0), got {prior}")
    n = obs.shape[1]
    th = None if theta0 is None else np.broadcast_to(np.asarray(theta0, float), (n,)).copy()
    if L == 0:
        return BetaEstimate(
            np.full(n, mu0), np.full(n, s0), np.zeros(n), float("nan"), np.zeros(n) if th is None else th, obs[0].copy()
        )
    lo, hi = beta_range if beta_range is not None else (max(mu0 - 5 * s0, 0.01), mu0 + 5 * s0)
    if not 0 < lo < hi:
        raise ValueError(f"beta_range must satisfy 0 < low < high, got ({lo}, {hi})")
    grid = np.linspace(lo, hi, int(grid_points))
    ctrl = ControlSignal(np.arange(L + 1) * float(tau), u, v)
    dof = max(2 * (L + 1) - (3 if th is not None else 4), 1)  # per robot
    if noise_std is None:
        b1 = _fit(obs, ctrl, th, grid, _SIGMA_FLOOR, mu0, 1e12, 80)
        rss = _profile(b1, obs, ctrl, th)[0]
        # Median over robots: a robot that stopped (dropout) must not inflate the noise estimate.
        sigma = float(np.sqrt(np.median(rss) / dof))
    else:
        sigma = float(noise_std)
        if not (np.isfinite(sigma) and sigma >= 0):
            raise ValueError(f"noise_std must be a finite number >= 0, got {noise_std}")
    sig = max(sigma, _SIGMA_FLOOR)
    b = _fit(obs, ctrl, th, grid, sig, mu0, s0, 80)
    th_hat = _profile(b, obs, ctrl, th)[2]
    D = _profile(b, obs, ctrl, th_hat)[1]
    # Information by central differences of the centred displacement (x0 is profiled out).
    h = 1e-6
    Dp = _profile(b + h, obs, ctrl, th_hat)[1]
    Dm = _profile(b - h, obs, ctrl, th_hat)[1]
    dD = (Dp - Dm) / (2 * h)
    dD = dD - dD.mean(axis=0)
    info = np.sum(dD**2, axis=(0, -1))
    std = 1.0 / np.sqrt(info / sig**2 + 1.0 / s0**2)
    x0 = np.mean(obs - D, axis=0)
    rms = np.sqrt(np.sum((obs - x0 - D) ** 2, axis=(0, -1)) / (2 * dof))
    return BetaEstimate(b, std, info, sigma, th_hat, x0, rms)


@dataclass(frozen=True, eq=False)
class EstimatedBetaLaw(ScalarLaw):
    """A beta law estimated from tracked robots: ``pi * design + (1 - pi) * smoothed empirical``.

    The smoothed empirical part is a Gaussian kernel density of the informative estimates,
    truncated to ``[min - h, max + h]`` (``h`` the bandwidth). Quadrature: the design law's own
    rule and Gauss--Legendre against the kernel density, half the nodes each (each weighted by
    its component's share); only the needed component when ``pi`` is 0 or 1, so ``pi = 1``
    reproduces the design law's quadrature exactly.

    Attributes
    ----------
    design : ScalarLaw
    design_weight : float
        ``pi`` in [0, 1].
    samples : ndarray, shape (m,)
        The informative per-robot estimates used.
    bandwidth : float
    p_value : float
        Kolmogorov--Smirnov p-value of the samples under the design law (NaN if not tested).
    reason : str
        Why this ``pi``.
    """

    design: ScalarLaw
    design_weight: float
    samples: np.ndarray
    bandwidth: float
    p_value: float = float("nan")
    reason: str = ""

    def __post_init__(self):
        lo, hi = float(self.design.low), float(self.design.high)
        if self.design_weight < 1 and self.samples.size:
            klo = max(float(self.samples.min()) - self.bandwidth, 1e-3)
            khi = float(self.samples.max()) + self.bandwidth
            lo = klo if self.design_weight == 0 else min(lo, klo)
            hi = khi if self.design_weight == 0 else max(hi, khi)
            object.__setattr__(self, "_klo", klo)
            object.__setattr__(self, "_khi", khi)
        object.__setattr__(self, "low", lo)
        object.__setattr__(self, "high", hi)

    # -- kernel part
    def _kpdf(self, x):
        z = (np.asarray(x, float)[..., None] - self.samples) / self.bandwidth
        p = np.exp(-0.5 * z * z).sum(-1)
        inside = (x >= self._klo) & (x <= self._khi)
        return np.where(inside, p, 0.0)

    def _kcdf(self, x):
        from scipy.special import ndtr

        def raw(t):
            return ndtr((np.asarray(t, float)[..., None] - self.samples) / self.bandwidth).mean(-1)

        a, b = raw(self._klo), raw(self._khi)
        return np.clip((raw(np.clip(x, self._klo, self._khi)) - a) / (b - a), 0.0, 1.0)

    def _kquad(self, n):
        x, w = np.polynomial.legendre.leggauss(n)
        x = self._klo + (self._khi - self._klo) * 0.5 * (x + 1.0)
        w = w * self._kpdf(x)
        return x, w / w.sum()

    def _quadrature(self, n):
        pi = self.design_weight
        if pi >= 1.0 or self.samples.size == 0:
            return self.design.quadrature(n)
        if pi <= 0.0:
            return self._kquad(n)
        m = max((n + 1) // 2, 1)
        xd, wd = self.design.quadrature(m)
        xk, wk = self._kquad(m)
        x = np.concatenate([xd, xk])
        w = np.concatenate([pi * wd, (1 - pi) * wk])
        order = np.argsort(x, kind="stable")
        return x[order], w[order]

    def cdf(self, x):
        x = np.asarray(x, float)
        pi = self.design_weight
        out = np.zeros(x.shape)
        if pi > 0:
            out = out + pi * np.asarray(self.design.cdf(x), float)
        if pi < 1 and self.samples.size:
            out = out + (1 - pi) * self._kcdf(x)
        return out

    def ppf(self, q):
        q = np.asarray(q, float)
        if self.design_weight >= 1.0 or self.samples.size == 0:
            return self.design.ppf(q)
        grid = np.linspace(self.low, self.high, 4001)
        F = np.maximum.accumulate(self.cdf(grid))
        return np.interp(q, F, grid)

    def _sample(self, n, rng):
        return self.ppf(rng.random(n))


def estimate_beta_law(
    est: BetaEstimate,
    design: ScalarLaw,
    *,
    alpha: float = 0.05,
    min_informative: int = 5,
    informative_std: float = 0.25,
) -> EstimatedBetaLaw:
    """The swarm's beta law from the tracked robots' estimates, with the design law as prior.

    Why a design-law prior and this weighting: the tracked robots are a sample of ~30, so any
    law fitted to them carries a sampling error of its own (its mean is off by ~std/sqrt(30),
    ~0.02 for U(0.8, 1.2), which moves a 3-unit displacement by ~0.06, as much as the OCP's
    whole nominal W2). Planning on a fitted law when the design law is right therefore costs
    accuracy (the OCP on 30 samples overfits them: W2 0.279 vs 0.183 on circle-to-circle).
    So the design law is kept unless the data reject it: ``pi = 1`` while the
    Kolmogorov--Smirnov p-value of the estimates under the design law is >= ``alpha``, falling
    linearly to 0 as the p-value falls to 0, and ``pi = 0`` at once if an estimate lies outside
    the design support by more than 3 of its posterior std (impossible under the design law:
    the wider batch of the ``beta-wide`` scenario is caught this way even when the KS test,
    with 30 samples, is not yet sure). The empirical part is a Gaussian kernel density
    (Silverman's bandwidth) of the informative estimates, so the re-planned OCP sees a smooth
    law rather than 30 atoms.

    Parameters
    ----------
    est : BetaEstimate
    design : ScalarLaw
        The task's beta law.
    alpha : float, default 0.05
        KS level below which the design law starts to be abandoned.
    min_informative : int, default 5
        Fewer informative estimates than this keep the design law.
    informative_std : float, default 0.25
        An estimate is informative when its posterior std is below this fraction of the design
        law's std (robots that barely moved say nothing about beta). Robots whose fit residual
        exceeds twice the noise level (not following the model) are left out as well.

    Returns
    -------
    EstimatedBetaLaw
    """
    if not isinstance(est, BetaEstimate):
        raise TypeError(f"est must be a BetaEstimate, got {type(est).__name__}")
    if not isinstance(design, ScalarLaw):
        raise TypeError(f"design must be a ScalarLaw, got {type(design).__name__}")
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha}")
    x, w = design.quadrature(64)
    s_design = float(np.sqrt(np.dot(w, (x - np.dot(w, x)) ** 2)))
    keep = est.std < informative_std * max(s_design, 1e-12)
    if est.residual_rms is not None and np.isfinite(est.noise_std):
        # Robots that did not follow the unicycle model (residual far above the noise: stopped,
        # collided) say nothing about the swarm's law. Measured on cluster-to-two-clusters,
        # dropout scenario: without this the frozen tracked robots read as slow ones.
        keep &= est.residual_rms <= 2.0 * max(est.noise_std, 1e-6) + 1e-9
    b, s = est.beta[keep], est.std[keep]
    if b.size < min_informative:
        return EstimatedBetaLaw(
            design, 1.0, b, 0.0, reason=f"{b.size} informative estimates (< {min_informative}): design law kept"
        )
    sd = float(np.std(b, ddof=1))
    iqr = float(np.subtract(*np.percentile(b, [75, 25])))
    spread = min(sd, iqr / 1.34) if iqr > 0 else sd
    h = max(0.9 * spread * b.size ** (-0.2), 1e-3 * float(np.mean(b)))
    outside = (b < design.low - 3 * s - 1e-9) | (b > design.high + 3 * s + 1e-9)
    if np.any(outside):
        return EstimatedBetaLaw(
            design, 0.0, b, h, reason=f"{int(outside.sum())} estimate(s) outside the design support"
        )
    if not design.continuous or not design.high > design.low:
        return EstimatedBetaLaw(design, 1.0, b, h, reason="design law not continuous: kept (support consistent)")
    from scipy import stats

    p = float(stats.kstest(b, lambda t: np.asarray(design.cdf(t), float)).pvalue)
    pi = float(min(1.0, p / alpha))
    if pi < 0.01:  # a sliver of the design law would cost half the quadrature nodes
        pi = 0.0
    return EstimatedBetaLaw(design, pi, b, h, p_value=p, reason=f"KS p-value {p:.3g} under the design law")


class OnlineBetaFilter:
    """Recursive grid estimate of each tracked robot's beta, batched over episodes.

    The fit of :func:`identify_beta` (same model, same Gaussian prior, ``x0`` and an unknown
    ``theta0`` profiled out by Procrustes) evaluated on a fixed grid of beta values from running
    sums, so one update costs ``O(B n G)`` and nothing grows with the episode. For grid value
    ``g`` and robot ``i`` (positions as complex numbers ``p_l``, relative to the first one; ``D_l(g)``
    the displacement of a robot with factor ``g`` and heading ``theta0`` under the inputs so far)::

        RSS(g) = S_pp - |S_p|^2 / L + S_DD - |S_D|^2 / L - 2 |S_pD - S_p conj(S_D) / L|

    (``Re`` instead of ``| |`` when the heading is known), with ``S_p = sum p_l``,
    ``S_pp = sum |p_l|^2``, ``S_D``, ``S_DD`` likewise and ``S_pD = sum p_l conj(D_l(g))``. The
    negative log posterior ``RSS / sigma^2 + ((g - mu0) / s0)^2`` is minimized on the grid and refined
    by a parabola through the three grid values around the minimum; its curvature gives the
    posterior std. ``sigma`` is the median over each episode's robots of the per-robot noise
    estimate ``sqrt(min RSS / dof)`` (a robot that stopped must not inflate it), unless given.

    Why a grid and not :func:`identify_beta` every step: the learners call this once per
    simulator step for a batch of episodes (PPO: millions of calls); re-fitting the whole
    trajectory would cost ``O(L)`` per step.

    Parameters
    ----------
    prior : ScalarLaw
        The design law of beta (the task's); its mean and std are the prior and the
        normalization of :meth:`law_features`.
    tau : float
        Step length (s).
    theta0 : float or None, default None
        The robots' common initial heading when it is known (a fixed heading law); None
        estimates each robot's heading.
    noise_std : float, optional
        Position-measurement noise std (length units); default: estimated from the residuals.
    grid_points : int, default 121
        Grid over ``mu0 -+ 5 s0`` (clipped to beta > 0.01).
    """

    n_features = 3
    _MIN_DOF = 4  # fewer residual degrees of freedom than this: the noise level is not estimated yet

    def __init__(
        self,
        prior: ScalarLaw,
        tau: float,
        *,
        theta0: float | None = None,
        noise_std: float | None = None,
        grid_points: int = 121,
    ):
        if not isinstance(prior, ScalarLaw):
            raise TypeError(f"prior must be a momentctl.distributions law, got {type(prior).__name__}")
        if not (np.isfinite(tau) and tau > 0):
            raise ValueError(f"tau must be a positive number, got {tau}")
        if theta0 is not None and not np.isfinite(theta0):
            raise ValueError(f"theta0 must be a finite number or None, got {theta0}")
        if noise_std is not None and not (np.isfinite(noise_std) and noise_std >= 0):
            raise ValueError(f"noise_std must be a finite number >= 0 or None, got {noise_std}")
        if int(grid_points) < 5:
            raise ValueError(f"grid_points must be >= 5, got {grid_points}")
        x, w = prior.quadrature(64)
        self.mu0 = float(np.dot(w, x))
        self.s0 = float(np.sqrt(np.dot(w, (x - self.mu0) ** 2)))
        if not self.s0 > 0:
            raise ValueError("prior must have a positive spread (a fixed beta needs no identification)")
        self.tau = float(tau)
        self.theta0 = None if theta0 is None else float(theta0)
        self.noise_std = None if noise_std is None else float(noise_std)
        self.grid = np.linspace(max(self.mu0 - 5 * self.s0, 0.01), self.mu0 + 5 * self.s0, int(grid_points))
        self._h = float(self.grid[1] - self.grid[0])
        self._prior_pen = ((self.grid - self.mu0) / self.s0) ** 2
        self._L = 0

    @classmethod
    def for_task(cls, task, **kwargs) -> OnlineBetaFilter:
        """The filter for ``task``'s design law, step and (when it is fixed) initial heading."""
        from .distributions import Fixed

        h = task.swarm.heading
        kwargs.setdefault("theta0", float(h.value) if isinstance(h, Fixed) else None)
        return cls(task.swarm.beta, task.tau, **kwargs)

    def reset(self, positions: np.ndarray) -> None:
        """Start B episodes from the tracked robots' positions ``(B, n, 2)`` at step 0."""
        p = check_finite_array(positions, "positions", shape_tail=(2,))
        if p.ndim != 3:
            raise ValueError(f"positions must have shape (B, n, 2), got {p.shape}")
        B, n = p.shape[:2]
        G = self.grid.size
        self._p0 = p[..., 0] + 1j * p[..., 1]
        self._D = np.zeros((B, G), complex)
        self._th = np.full((B, G), 0.0 if self.theta0 is None else self.theta0)
        self._Sp = np.zeros((B, n), complex)
        self._Spp = np.zeros((B, n))
        self._SD = np.zeros((B, G), complex)
        self._SDD = np.zeros((B, G))
        self._SpD = np.zeros((B, n, G), complex)
        self._L = 1  # the first position is the origin of p and D: it adds nothing to the sums
        self._cache = None

    def update(self, u, v, positions: np.ndarray) -> None:
        """Account for one step: inputs ``u, v`` (scalars or shape (B,)) applied, then ``positions`` (B, n, 2)."""
        if self._L == 0:
            raise RuntimeError("call reset(positions) before update()")
        p = check_finite_array(positions, "positions", shape_tail=(2,))
        if p.shape != self._Sp.shape + (2,):
            raise ValueError(f"positions must have shape {self._Sp.shape + (2,)}, got {p.shape}")
        B = p.shape[0]
        u = np.broadcast_to(np.asarray(u, float), (B,))[:, None]
        v = np.broadcast_to(np.asarray(v, float), (B,))[:, None]
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(v))):
            raise ValueError("u and v must be finite")
        w_h = self.grid * u * self.tau
        self._D = self._D + self.grid * v * self.tau * np.sinc(w_h / (2 * np.pi)) * np.exp(1j * (self._th + 0.5 * w_h))
        self._th = self._th + w_h
        z = p[..., 0] + 1j * p[..., 1] - self._p0
        self._Sp += z
        self._Spp += np.abs(z) ** 2
        self._SD += self._D
        self._SDD += np.abs(self._D) ** 2
        self._SpD += z[:, :, None] * np.conj(self._D)[:, None, :]
        self._L += 1
        self._cache = None

    @property
    def steps(self) -> int:
        """Updates since the last reset."""
        return max(self._L - 1, 0)

    def _rss(self) -> np.ndarray:
        L = self._L
        C = self._SpD - self._Sp[:, :, None] * np.conj(self._SD)[:, None, :] / L
        fit = np.abs(C) if self.theta0 is None else C.real
        rss = (
            (self._Spp - np.abs(self._Sp) ** 2 / L)[:, :, None]
            + (self._SDD - np.abs(self._SD) ** 2 / L)[:, None, :]
            - 2 * fit
        )
        return np.maximum(rss, 0.0)  # (B, n, G)

    def _estimate(self):
        if self._cache is not None:
            return self._cache
        if self._L == 0:
            raise RuntimeError("call reset(positions) first")
        B, n = self._Sp.shape
        dof = 2 * self._L - (4 if self.theta0 is None else 3)
        if dof < self._MIN_DOF and self.noise_std is None:
            beta, std = np.full((B, n), self.mu0), np.full((B, n), self.s0)
            self._cache = (beta, std, np.full(B, np.nan))
            return self._cache
        rss = self._rss()
        if self.noise_std is None:
            sig = np.sqrt(np.median(rss.min(axis=2), axis=1) / dof)  # (B,)
        else:
            sig = np.full(B, self.noise_std)
        s2 = np.maximum(sig, _SIGMA_FLOOR)[:, None, None] ** 2
        f = rss / s2 + self._prior_pen  # 2 x negative log posterior
        G = self.grid.size
        k = np.clip(np.argmin(f, axis=2), 1, G - 2)[..., None]
        fm, f0, fp = (np.take_along_axis(f, k + d, axis=2)[..., 0] for d in (-1, 0, 1))
        curv = np.maximum(fm - 2 * f0 + fp, 1e-300)
        off = np.clip(0.5 * (fm - fp) / curv, -1.0, 1.0)
        beta = self.grid[k[..., 0]] + off * self._h
        # f'' = curv / h^2 and f = -2 log p: the posterior variance is 2 / f''.
        std = np.minimum(np.sqrt(2.0 / curv) * self._h, self.s0)
        self._cache = (beta, std, sig)
        return self._cache

    @property
    def beta(self) -> np.ndarray:
        """Per-robot estimates, shape (B, n)."""
        return self._estimate()[0]

    @property
    def std(self) -> np.ndarray:
        """Per-robot posterior std, shape (B, n) (``s0`` before any information)."""
        return self._estimate()[1]

    @property
    def sigma(self) -> np.ndarray:
        """Noise level used per episode, shape (B,) (NaN while too few steps to estimate it)."""
        return self._estimate()[2]

    def law_features(self) -> np.ndarray:
        """Features of the swarm's beta law, shape (B, 3), normalized by the design law.

        ``[(m - mu0) / s0, (s - s0) / s0, c]`` with ``m`` the mean of the per-robot estimates,
        ``s`` the law's std by the law of total variance (``Var`` of the estimates plus their mean
        posterior variance: ``s = s0`` before any information, the sample std once every beta
        is pinned) and ``c = 1 - mean(std^2) / s0^2`` in [0, 1] the fraction of the prior's
        variance the data removed. All three are 0 before any motion.
        """
        beta, std, _ = self._estimate()
        n = beta.shape[1]
        m = beta.mean(axis=1)
        ev = np.mean(std**2, axis=1)
        var = (beta.var(axis=1, ddof=1) if n > 1 else np.zeros(beta.shape[0])) + ev
        c = np.clip(1.0 - ev / self.s0**2, 0.0, 1.0)
        return np.stack([(m - self.mu0) / self.s0, (np.sqrt(var) - self.s0) / self.s0, c], axis=1)


#: z-score (standard errors of the tracked sample) from which a law feature counts as evidence (a
#: hard threshold: a partial weight would apply a partial correction; 0.3 % false openings per
#: feature for a normal statistic).
EVIDENCE_Z = 3.0


def evidence_features(law_features: np.ndarray, prior: ScalarLaw, n_tracked) -> np.ndarray:
    """Law features ``(..., 3)`` with the mean and spread features kept only where the tracked sample is evidence.

    ``[m0 f0, m1 f1, c]``: ``m0 = 1`` where ``|z0|`` reaches the Student-t quantile (``n - 1`` degrees
    of freedom) of a ``EVIDENCE_Z``-sigma normal test, else 0, ``z0 = f0 sqrt(n) / (1 + f1)`` (the
    standard error of a mean of ``n`` robots is ``s / sqrt(n)``, ``s`` the sample's std),
    and ``m1 = 1`` where ``|z1| >= EVIDENCE_Z``, ``z1 = f1 / se1``, ``se1 = sqrt(kurt - 1) / (2 sqrt(n))`` the
    standard error of the sample std of ``n`` robots under the design law (relative to ``s0``;
    ``kurt`` the design law's kurtosis), with ``n = n_tracked`` the robots ACTUALLY observed
    (5 robots: a 3-sigma spread departure is +0.6 s0 for a uniform design law, 30: +0.25 s0).
    Features at the design law come out as exactly 0 (the design plan) unless the sample rejects it.
    """
    from scipy.stats import norm  # lazy: scipy.stats costs ~1 s at import, and only the evidence filter needs it
    from scipy.stats import t as student_t

    f = np.array(law_features, dtype=float, copy=True)
    x, w = prior.quadrature(64)
    m = float(w @ x)
    kurt = float(w @ (x - m) ** 4) / float(w @ (x - m) ** 2) ** 2
    n = np.maximum(np.asarray(n_tracked, dtype=float), 2.0)
    # The mean's ratio uses the sample's own spread (a narrower batch, like beta-skewed, is tested
    # on its own std): a t statistic, so its threshold is Student's t quantile of n - 1 degrees of
    # freedom at the level of a EVIDENCE_Z normal test (30 robots: 3.2; 5 robots: 7.2 -- with a
    # normal threshold, 5 robots' small sample stds opened the gate in 6 % of design-law episodes).
    z0 = f[..., 0] * np.sqrt(n) / np.maximum(1.0 + f[..., 1], 0.1)
    t0 = student_t.ppf(norm.cdf(EVIDENCE_Z), n - 1.0)
    z1 = f[..., 1] * 2.0 * np.sqrt(n) / np.sqrt(max(kurt - 1.0, 1e-3))
    f[..., 0] *= np.abs(z0) >= t0
    f[..., 1] *= np.abs(z1) >= EVIDENCE_Z
    return f


def _task_heading(task) -> float | None:
    """The task's fixed initial heading (what :meth:`OnlineBetaFilter.for_task` uses), or None."""
    h = task.swarm.heading
    return float(h.value) if isinstance(h, Fixed) else None


class EvidenceFilter:
    """An online beta filter whose :meth:`law_features` are evidence, decided once and held.

    Same API as :class:`OnlineBetaFilter` (``reset``, ``update``, ``law_features``, ``n_features``,
    ``beta``, ``steps``); the features are ``0`` (the design law) for the first ``decision_step``
    updates, then the :func:`evidence_features` of the filter's features at that update for the
    ``n`` robots actually tracked, held for the rest of the episode. Why held: see
    :data:`momentctl.latent.DECISION_STEP` (a dropout or actuation noise must not switch plans
    mid-course). Used by the robust PPO policy (``observe_law="evidence"``) and APG
    (``law_evidence=True``).

    Parameters
    ----------
    inner : OnlineBetaFilter
    prior : ScalarLaw
        The design law.
    decision_step : int
        Updates before the features are decided (>= 1).
    """

    def __init__(self, inner: OnlineBetaFilter, prior: ScalarLaw, decision_step: int):
        self.inner, self.prior = inner, prior
        self.decision_step = int(decision_step)
        if self.decision_step < 1:
            raise ValueError(f"decision_step must be >= 1, got {decision_step}")
        self.n_features = int(inner.n_features)
        self._held: np.ndarray | None = None
        self._shape: tuple | None = None

    @classmethod
    def for_task(cls, task) -> EvidenceFilter:
        """The task's filter (design law, step, known heading) with :func:`momentctl.latent.decision_step`."""
        return cls(OnlineBetaFilter.for_task(task), task.swarm.beta, decision_step(task))

    def reset(self, positions: np.ndarray) -> None:
        """Start B episodes from the tracked positions ``(B, n, 2)``."""
        self.inner.reset(positions)
        self._held = None
        # (B, n) of the episodes: before the decision the features are zeros of this shape, and asking
        # the filter for its estimates only to learn the shape cost a posterior fit per step.
        self._shape = np.shape(positions)[:-1]

    def update(self, u, v, positions: np.ndarray) -> None:
        """Follow one step: inputs ``u``, ``v`` of shape (B,), positions ``(B, n, 2)`` after it."""
        if self._held is None:  # after the decision the features no longer depend on the data
            self.inner.update(u, v, positions)

    @property
    def steps(self) -> int:
        return self.inner.steps

    @property
    def beta(self) -> np.ndarray:
        return self.inner.beta

    @property
    def mu0(self) -> float:
        return self.inner.mu0

    @property
    def s0(self) -> float:
        return self.inner.s0

    def law_features(self) -> np.ndarray:
        """Held evidence features, shape (B, 3) (zeros before the decision step)."""
        if self._held is None:
            if self.inner.steps < self.decision_step:
                B = self.inner.beta.shape[0] if self._shape is None else self._shape[0]
                return np.zeros((B, self.n_features))
            B, n = self.inner.beta.shape
            self._held = evidence_features(self.inner.law_features(), self.prior, n)
        return self._held.copy()


class LawTracker:
    """The law filter of a batch of ``B`` learner episodes plus what a bit-for-bit replay needs.

    ``reset(positions (B, n, 2))`` starts the episodes, ``update(u (B,), v (B,), positions)``
    follows each step; ``features`` is the ``(B, n_features)`` observation block. The inputs
    and positions seen since the last reset are kept so that a checkpointed environment can
    rebuild the filter's state exactly (:meth:`get_state`, :meth:`set_state`).

    Parameters
    ----------
    prior : ScalarLaw
        The DESIGN law (the features say how the robots depart from it).
    tau : float
        Step length (s).
    theta0 : float, optional
        Known initial heading (None: estimated per robot).
    evidence : bool, default False
        Held, tested features (:class:`EvidenceFilter`) instead of the raw ones.
    decision_step : int, optional
        Default :data:`momentctl.latent.DECISION_STEP`.
    """

    def __init__(
        self,
        prior: ScalarLaw,
        tau: float,
        *,
        theta0: float | None = None,
        evidence: bool = False,
        decision_step: int | None = None,
    ):
        self.prior, self.tau = prior, float(tau)
        self.theta0 = None if theta0 is None else float(theta0)
        self.evidence = bool(evidence)
        self.decision_step = DECISION_STEP if decision_step is None else int(decision_step)
        self.filter = self._new_filter()
        self.n_features = int(self.filter.n_features)
        self._positions: list[np.ndarray] = []
        self._inputs: list[tuple[np.ndarray, np.ndarray]] = []

    @classmethod
    def for_task(cls, task, evidence: bool) -> LawTracker:
        """The tracker of ``task``'s design law: with ``evidence`` the held features with the task's known heading."""
        kw = {"theta0": _task_heading(task), "evidence": True, "decision_step": decision_step(task)} if evidence else {}
        return cls(task.swarm.beta, task.tau, **kw)

    def _new_filter(self):
        f = OnlineBetaFilter(self.prior, self.tau, theta0=self.theta0)
        return EvidenceFilter(f, self.prior, self.decision_step) if self.evidence else f

    def reset(self, positions: np.ndarray) -> np.ndarray:
        positions = np.asarray(positions, dtype=float)
        self.filter.reset(positions)
        self._positions, self._inputs = [positions.copy()], []
        return self.features

    def update(self, u, v, positions: np.ndarray) -> np.ndarray:
        positions = np.asarray(positions, dtype=float)
        u = np.atleast_1d(np.asarray(u, dtype=float))
        v = np.atleast_1d(np.asarray(v, dtype=float))
        self.filter.update(u, v, positions)
        self._positions.append(positions.copy())
        self._inputs.append((u.copy(), v.copy()))
        return self.features

    @property
    def features(self) -> np.ndarray:
        return np.asarray(self.filter.law_features(), dtype=float)

    def get_state(self) -> dict:
        return {
            "positions": [p.tolist() for p in self._positions],
            "inputs": [[u.tolist(), v.tolist()] for u, v in self._inputs],
        }

    def set_state(self, state: dict) -> np.ndarray:
        pos = [np.array(p, dtype=float) for p in state["positions"]]
        self.filter = self._new_filter()
        self.reset(pos[0])
        for p, (u, v) in zip(pos[1:], state["inputs"]):
            self.update(np.array(u), np.array(v), p)
        return self.features
