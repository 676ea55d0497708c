"""Analytic policy gradients: train a feedback policy by backpropagating through the exact swarm.

Each iteration rolls out ``batch`` episodes of the task at once, all in one float64 torch graph:

1. each episode gets a beta law (the task's, or with ``randomize`` one drawn from a family of
   Uniform and TruncatedNormal laws, :data:`APG_FAMILY`), FRESH tracked robots drawn
   from the swarm under that law (:meth:`momentctl.swarm.Swarm.sample`) and the law's
   quadrature ensemble of the infinite swarm (:meth:`momentctl.swarm.Swarm.quadrature`);
2. every step the policy sees the tracked robots' sample moments (PPO's observation, optionally
   with measurement noise), with ``observe_law`` the identified-law features of an online
   beta filter run on those observations (:class:`momentctl.identification.OnlineBetaFilter`),
   and time, and broadcasts one ``(u, v)`` to the tracked robots and
   the quadrature nodes, which all advance by the exact unicycle step;
3. the episode's cost is the infinite swarm's final squared RKHS error to the target (quadrature
   moments, convolved with the initial pattern's exact moments under independent coupling) plus
   ``EFFORT * sum (u^2 + v^2) tau`` (the OCP's effort term), divided by the initial error
   ``||m0 - m_F||_H^2``; the loss is the batch mean of the cost;
4. one Adam step on the gradient of the batch mean, clipped to ``MAX_GRAD_NORM``.

Every ``eval_every`` iterations the policy is scored on a fixed validation batch (same draws
every time) and the best one is returned: with a warm start the result is never worse on
validation than the start.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import torch
from tqdm.auto import tqdm

from .._validation import check_positive_int
from ..controls import ControlSignal
from ..distributions import ScalarLaw, Uniform
from ..latent import ObservationScaling, decision_step, design_moments
from ..moments import rkhs_sq_error
from ..mpc import plan_for_law
from ..rl.randomization import APG_FAMILY, DomainRandomization, as_randomization
from ..simulate import ensemble_moments
from ..tasks import Task
from .controller import APGController, make_law_filter
from .policy import BASE_CLIP, APGNet
from .torch_sim import SwarmMoments, step_xyt

__all__ = [
    "APG_FAMILY",
    "Randomization",
    "default_anchors",
    "train_apg",
    "EFFORT",
    "MAX_GRAD_NORM",
    "DESIGN_LOG_ODDS",
    "LOSS_POWER",
]


def Randomization(
    centre=(0.9, 1.1),
    halfwidth=(0.1, 0.35),
    std=(0.04, 0.2),
    truncnormal_fraction: float = 0.5,
    nominal_fraction: float = 0.25,
    measurement_noise: float = 0.0,
    pool: int = 64,
) -> DomainRandomization:
    """The old spelling of APG's family: :data:`APG_FAMILY` with these fields (deprecated).

    Use :class:`momentctl.rl.randomization.DomainRandomization` (``center``, ``half_width``, a
    ``measurement_noise`` range) with ``laws="uniform-truncnormal"``.
    """
    warnings.warn(
        "momentctl.apg.Randomization(centre, halfwidth, ...) is deprecated: use "
        "momentctl.rl.DomainRandomization(center, half_width, laws='uniform-truncnormal', ...)",
        DeprecationWarning,
        stacklevel=2,
    )
    return replace(
        APG_FAMILY,
        center=centre,
        half_width=halfwidth,
        std=std,
        truncnormal_fraction=truncnormal_fraction,
        nominal_fraction=nominal_fraction,
        measurement_noise=(0.0, measurement_noise),
        pool=pool,
    )


def _as_family(randomize) -> DomainRandomization | None:
    """``randomize`` of :func:`train_apg`: True is :data:`APG_FAMILY` (PPO's True is its own default family)."""
    if randomize is True:
        return APG_FAMILY
    if isinstance(randomize, dict) and ("centre" in randomize or "halfwidth" in randomize):
        return Randomization(**randomize)
    return as_randomization(randomize)


def _base_signal(warm_start, task: Task) -> ControlSignal | None:
    if warm_start is None:
        return None
    sig = warm_start if isinstance(warm_start, ControlSignal) else getattr(warm_start, "controls", None)
    if not isinstance(sig, ControlSignal):
        raise TypeError(f"warm_start must be None, a ControlSignal or an OCPSolution, got {type(warm_start).__name__}")
    if sig.n_steps != task.n_steps or not np.allclose(sig.times, task.times):
        raise ValueError(
            f"warm_start must be on the task's grid ({task.n_steps} steps of {task.tau}), got {sig.n_steps} steps"
        )
    return sig


class _Episodes:
    """Draws batches of episodes (tracked robots + quadrature ensemble) as torch tensors."""

    def __init__(
        self,
        task: Task,
        laws: list[ScalarLaw],
        nominal_fraction: float,
        n_tracked: int,
        nodes: int,
        noise: tuple[float, float],
    ):
        self.torch = torch
        self.task, self.n_tracked, self.nodes = task, n_tracked, nodes
        self.noise = (float(noise[0]), float(noise[1]))
        self.swarms = [task.swarm] + [replace(task.swarm, beta=law) for law in laws]
        self.nominal_fraction = nominal_fraction if laws else 1.0
        ens = [s.quadrature(nodes) for s in self.swarms]
        self.q_states = torch.as_tensor(np.stack([e.states0 for e in ens]))
        self.q_beta = torch.as_tensor(np.stack([e.beta for e in ens]))
        self.q_w = torch.as_tensor(np.stack([e.weights for e in ens]))
        self.initial = ens[0].initial

    def draw(self, batch: int, rng: np.random.Generator, nominal=None):
        """Tensors (states, beta, node weights, noise) of ``batch`` episodes; ``nominal`` (bool, (batch,)) forces the task's law."""
        torch = self.torch
        if nominal is None:
            nominal = rng.random(batch) < self.nominal_fraction
        idx = (
            np.where(nominal, 0, rng.integers(1, len(self.swarms), batch))
            if len(self.swarms) > 1
            else np.zeros(batch, int)
        )
        robots = [self.swarms[i].sample(self.n_tracked, rng) for i in idx]
        states = torch.as_tensor(np.stack([r.states for r in robots]))
        beta = torch.as_tensor(np.stack([r.beta for r in robots]))
        lo, hi = self.noise
        sig = torch.as_tensor(rng.uniform(lo, hi, batch) if hi > 0 else np.zeros(batch))
        noise = (
            sig[:, None, None]
            * torch.as_tensor(rng.standard_normal((batch, self.task.n_steps, self.n_tracked, 2)).transpose(1, 0, 2, 3))
            if hi > 0
            else None
        )
        it = torch.as_tensor(idx)
        return (
            torch.cat([states, self.q_states[it]], dim=1),
            torch.cat([beta, self.q_beta[it]], dim=1),
            self.q_w[it],
            noise,
        )


def default_anchors(law: ScalarLaw, reading: str = "independent") -> list[ScalarLaw]:
    """The anchor laws of ``anchors="auto"``: Uniform laws around the design law ``law`` (mean ``m``, std ``s``).

    A wider one (same mean, 1.4 s), a faster and a slower one (mean ``m +- 0.7 s``, std ``s``):
    the directions a batch of robots departs in (wheel wear, a different tyre batch), at a
    distance the tracked robots' sample tells apart from the design law (mean: 3.8 standard
    errors of 30 robots, spread: 4.9). Under the ``"functional"`` reading only the wider one:
    there a mean-shifted law is another map from initial position to beta, and the plans of
    mean-shifted laws measured worse than the design plan on a batch with a shifted mean
    (line-to-cluster beta-skewed: 0.54-0.55 against 0.497; docs/experiments.md).
    """
    m, s = design_moments(law)
    h = np.sqrt(3.0) * s
    wider = Uniform(m - 1.4 * h, m + 1.4 * h)
    if reading == "functional":
        return [wider]
    return [wider, Uniform(m + 0.7 * s - h, m + 0.7 * s + h), Uniform(m - 0.7 * s - h, m - 0.7 * s + h)]


def _logits(task: Task, u, v) -> np.ndarray:
    """Inputs ``u``, ``v`` (n_steps,) as base logits of the policy, (n_steps, 2): saturated, then ``atanh``."""
    u, v = np.clip(u, -task.u_max, task.u_max), np.clip(v, -task.v_max, task.v_max)
    return np.arctanh(np.clip(np.column_stack([u / task.u_max, v / task.v_max]), -BASE_CLIP, BASE_CLIP))


def _replay(task: Task, logits) -> ControlSignal:
    """The inputs base logits (n_steps, 2) stand for."""
    return ControlSignal(task.times, task.u_max * np.tanh(logits[:, 0]), task.v_max * np.tanh(logits[:, 1]))


def _anchor_plans(task: Task, anchors, base_logits, anchor_shared_steps: int = 5):
    """Law features ``(A, 2)`` and OCP plans as logits ``(A, n_steps, 2)`` of the anchor laws."""
    f = make_law_filter(task)
    # The filter reports nothing before the robots have moved: the first `shared` steps of every
    # anchor plan are the design plan's, and the rest is planned from the state they reach (a plan
    # from scratch would assume other first steps than the ones the robots took).
    shared = min(anchor_shared_steps, task.n_steps - 1)
    feats, logits = [], []
    for law in anchors:
        m, s = design_moments(law)
        feats.append([(m - f.mu0) / f.s0, (s - f.s0) / f.s0])
        plan = plan_for_law(task, law, _replay(task, base_logits), shared)
        logits.append(_logits(task, plan.u, plan.v))
    return np.array(feats), np.stack(logits)


def rollout_loss(
    net,
    swarm_moments,
    task: Task,
    batch_tensors,
    n_tracked: int,
    e0: float,
    effort: float,
    power: float = 0.5,
    law_filter=None,
):
    """Mean loss of a batch of episodes (see the module docstring) and the final errors (unscaled), shape (batch,).

    ``power`` is the exponent applied to each episode's cost (0: its logarithm); ``law_filter``
    (a fresh :class:`~momentctl.identification.OnlineBetaFilter` for the batch, or None) is
    run on the detached observed positions and the applied inputs, and its law features join
    the observation (no gradient flows through them).
    """
    S, b, w, noise = batch_tensors
    X, Y, TH = S[..., 0], S[..., 1], S[..., 2]
    N, tau, n = task.n_steps, task.tau, n_tracked
    eff = torch.zeros(S.shape[0], dtype=S.dtype)
    prev = None
    for l in range(N):
        ox, oy = X[:, :n], Y[:, :n]
        if noise is not None:
            ox, oy = ox + noise[l, ..., 0], oy + noise[l, ..., 1]
        law = None
        if law_filter is not None:
            seen = torch.stack([ox.detach(), oy.detach()], dim=-1).numpy()
            if prev is None:
                law_filter.reset(seen)
            else:
                law_filter.update(prev[:, 0], prev[:, 1], seen)
            law = torch.as_tensor(law_filter.law_features())
        a = net(net.observe_xy(ox, oy, l, law), l)
        prev = a.detach().numpy()
        X, Y, TH = step_xyt(X, Y, TH, b, a[:, 0:1], a[:, 1:2], tau)
        eff = eff + (a * a).sum(-1) * tau
    final = swarm_moments.sq_error(swarm_moments.moments_xy(X[:, n:], Y[:, n:], w))
    cost = (final + effort * eff) / e0
    return (torch.log(cost) if power == 0 else cost**power).mean(), final.detach()


#: Fixed settings of :func:`train_apg` (measured, docs/experiments.md): the OCP's effort weight on
#: ``sum (u^2 + v^2) tau``, the gradient clip, the log prior odds of the design law against each anchor in the
#: choice of the plan (:mod:`momentctl.apg.policy`), and the power of the episode cost the batch mean is taken of.
EFFORT = 1e-4
MAX_GRAD_NORM = 1.0
DESIGN_LOG_ODDS = 2.0
LOSS_POWER = 1.0


def _check_args(args) -> None:
    """Refuse the invalid arguments of a :func:`train_apg` call (``args``), naming the argument."""
    if not isinstance(args.task, Task):
        raise TypeError(f"task must be a momentctl.tasks.Task, got {type(args.task).__name__}")
    it = args.iterations
    if isinstance(it, bool) or not isinstance(it, (int, np.integer)) or it < 0:
        raise ValueError(f"iterations must be an integer >= 0, got {it!r}")
    for name in ("batch", "n_tracked", "nodes", "eval_every", "eval_batch"):
        check_positive_int(getattr(args, name), name)
    if not (np.isfinite(args.lr) and args.lr > 0):
        raise ValueError(f"lr must be a finite number > 0, got {args.lr}")
    tol = args.nominal_tolerance
    if tol is not None and not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"nominal_tolerance must be a finite number >= 0, got {tol}")
    if args.feedback not in ("deviation", "observation"):
        raise ValueError(f"feedback must be 'deviation' or 'observation', got {args.feedback!r}")
    law, moments = args.observe_law, args.observe_moments
    if not isinstance(law, (bool, np.bool_)) or not isinstance(moments, (bool, np.bool_)):
        raise TypeError(f"observe_law and observe_moments must be bools, got {law!r}, {moments!r}")
    if not law and not moments:
        raise ValueError("observe_moments=False needs observe_law=True (the policy must observe something)")


def _anchor_laws(anchors, task: Task, base, observe_law: bool) -> list[ScalarLaw]:
    if isinstance(anchors, str):
        if anchors != "auto":
            raise ValueError(f"anchors must be None, 'auto' or a sequence of beta laws, got {anchors!r}")
        anchors = default_anchors(task.swarm.beta, task.reading) if base is not None and observe_law else None
    anchors = [] if anchors is None else list(anchors)
    if anchors and (base is None or not observe_law):
        raise ValueError("anchors need a warm_start and observe_law=True")
    if not all(isinstance(a, ScalarLaw) for a in anchors):
        raise TypeError("anchors must be momentctl.distributions laws (ScalarLaw)")
    return anchors


def _build_net(task: Task, base, scaling, anchors, args):
    """The policy network on its base plan (and the anchor plans); returns ``(net, (anchor wall s, anchor cpu s))``."""
    base_logits = ref = None
    if base is not None:
        base_logits = _logits(task, base.u, base.v)
    if base is not None and args.feedback == "deviation":
        m_ref = ensemble_moments(task.swarm, _replay(task, base_logits), scaling.order, n_nodes=args.nodes)[:-1]
        ref = np.clip((m_ref - scaling.center) / scaling.scale, -scaling.obs_clip, scaling.obs_clip)
        if not args.observe_moments:
            ref = ref[:, :0]
    n_law = make_law_filter(task).n_features if args.observe_law else 0
    ta, ca = time.perf_counter(), time.process_time()
    a_feat, a_logits = _anchor_plans(task, anchors, base_logits, args.anchor_shared_steps) if anchors else (None, None)
    anchor_time = (time.perf_counter() - ta, time.process_time() - ca)
    x, w = task.swarm.beta.quadrature(64)
    m = float(w @ x)
    kurt = float(w @ (x - m) ** 4) / float(w @ (x - m) ** 2) ** 2
    # Standard errors of n robots' sample mean and sample std, in units of the design std.
    a_scale = (1.0 / np.sqrt(args.n_tracked), np.sqrt(max(kurt - 1.0, 1e-3) / (4.0 * args.n_tracked)))
    net = APGNet(
        scaling.center,
        scaling.scale,
        scaling.obs_clip,
        scaling.order,
        task.n_steps,
        task.u_max,
        task.v_max,
        args.hidden,
        base_logits,
        ref,
        n_law=n_law,
        observe_moments=args.observe_moments,
        anchor_features=a_feat,
        anchor_logits=a_logits,
        anchor_scale=a_scale,
        design_log_odds=DESIGN_LOG_ODDS,
    )
    return net, anchor_time


def _fit(net, task: Task, eps: _Episodes, rng, nominal_cap_factor, new_filter, args) -> tuple[dict, tuple]:
    """Adam on the batch loss with periodic validation; returns the history and ``(best loss, iteration, state)``."""
    ens = task.swarm.quadrature(eps.nodes)
    sm = SwarmMoments(
        None if ens.initial is None else ens.initial.moments(task.order), task.target_moments(), task.order
    )
    e0 = float(rkhs_sq_error(task.initial_moments(), task.target_moments(), task.order)) or 1.0
    # Validation: fixed draws, the first half under the task's own law (the nominal check).
    val_nominal = np.arange(args.eval_batch) < max(1, args.eval_batch // 2)
    val = eps.draw(args.eval_batch, np.random.default_rng([args.seed, 1]), nominal=val_nominal)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(args.iterations, 1))

    hist = {"loss": [], "final_error": [], "grad_norm": [], "val_iteration": [], "val_loss": [], "val_nominal": []}

    def validate(it: int) -> tuple[float, float]:
        with torch.no_grad():
            loss, final = rollout_loss(
                net, sm, task, val, args.n_tracked, e0, EFFORT, power=LOSS_POWER, law_filter=new_filter()
            )
        vl, vn = float(loss), float(final[torch.as_tensor(val_nominal)].mean()) / e0
        for key, value in (("val_iteration", it), ("val_loss", vl), ("val_nominal", vn)):
            hist[key].append(value)
        return vl, vn

    vl, vn = validate(0)
    nominal_cap = np.inf if nominal_cap_factor is None else vn * nominal_cap_factor
    best = (vl, 0, {k: v.clone() for k, v in net.state_dict().items()})
    bar = tqdm(total=args.iterations, desc=f"apg {task.name}") if args.progress else None
    for it in range(1, args.iterations + 1):
        episodes = eps.draw(args.batch, rng)
        loss, final = rollout_loss(
            net, sm, task, episodes, args.n_tracked, e0, EFFORT, power=LOSS_POWER, law_filter=new_filter()
        )
        opt.zero_grad()
        loss.backward()
        gn = float(torch.nn.utils.clip_grad_norm_(net.parameters(), MAX_GRAD_NORM))
        opt.step()
        sched.step()
        hist["loss"].append(float(loss.detach()))
        hist["final_error"].append(float(final.mean()))
        hist["grad_norm"].append(gn)
        if it % args.eval_every == 0 or it == args.iterations:
            vl, vn = validate(it)
            if vl < best[0] and vn <= nominal_cap:
                best = (vl, it, {k: v.clone() for k, v in net.state_dict().items()})
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{float(loss):.3g}", best=f"{best[0]:.3g}")
    if bar is not None:
        bar.close()
    return hist, best


def train_apg(
    task: Task,
    iterations: int = 30,
    *,
    warm_start=None,
    randomize=True,
    batch: int = 16,
    n_tracked: int = 30,
    nodes: int = 16,
    lr: float = 1e-3,
    hidden: tuple[int, ...] = (64, 64),
    feedback: str = "deviation",
    observe_law: bool = True,
    observe_moments: bool = False,
    anchors="auto",
    anchor_shared_steps: int | None = None,
    law_evidence: bool = True,
    eval_every: int = 10,
    eval_batch: int = 32,
    nominal_tolerance: float | None = None,
    seed: int = 0,
    progress: bool = False,
):
    """Train an :class:`~momentctl.apg.APGController` on ``task`` by analytic policy gradients.

    Parameters
    ----------
    task : Task
    iterations : int, default 30
        Gradient steps (each on ``batch`` episodes of ``task.n_steps`` steps); 0 returns the
        warm-started policy untrained (with anchors: the law-scheduled OCP plans).
    warm_start : None, ControlSignal or OCPSolution
        Open-loop base of the policy (see :mod:`momentctl.apg.policy`): with a zero last layer
        the untrained policy replays it. None: cold start from ``u = v = 0``.
    randomize : bool, DomainRandomization or dict, default True
        Train under randomized beta laws (and measurement noise), a family of
        :class:`momentctl.rl.randomization.DomainRandomization`; True: :data:`APG_FAMILY`; False:
        the task's law only.
    batch : int, default 16
        Episodes per gradient step.
    n_tracked : int, default 30
        Tracked robots per episode (fresh each episode).
    nodes : int, default 16
        Quadrature nodes over beta of the infinite swarm.
    lr : float, default 1e-3
        Adam step size (cosine-decayed to 0 over ``iterations``).
    hidden : tuple of int, default (64, 64)
    feedback : {"observation", "deviation"}, default "deviation"
        With a warm start, ``"deviation"`` feeds the network the deviation of the observation
        from what the base signal produces on the infinite swarm and makes the correction zero
        at zero deviation (pure feedback, see :mod:`momentctl.apg.policy`); ``"observation"``
        feeds PPO's observation as is. Without a warm start it is always ``"observation"``.
    observe_law : bool, default True
        Add the identified-law features of an :class:`~momentctl.identification.OnlineBetaFilter`
        (prior: the task's beta law), run online on the observed tracked positions and the
        applied inputs, to the observation. The controller runs the same filter in the closed loop.
    observe_moments : bool, default False
        Keep the tracked robots' sample-moment features in the observation (False: the
        identified law and time only; needs ``observe_law``).
    anchors : "auto", sequence of ScalarLaw or None, default "auto"
        With a warm start and ``observe_law``: beta laws for which the plan is solved as well (its
        time counts as training); the policy's base becomes the plan of the law (design or anchor)
        nearest to the identified one (see :mod:`momentctl.apg.policy`), and the network learns the
        correction on top of it.
    anchor_shared_steps : int, optional
        Each anchor plan starts with this many steps of the warm start and is re-planned from the
        state they reach under the anchor law (:func:`momentctl.mpc.plan_for_law`). Default: the
        decision step (:func:`momentctl.latent.decision_step`) with ``law_evidence``, else 5.
    law_evidence : bool, default True
        Observe the held evidence features of :class:`momentctl.identification.EvidenceFilter`: the
        anchor choice is made once, on evidence. False: the raw features of every step.
    eval_every, eval_batch : int
        Validation period and size (fixed draws, half of them under the task's own law); the
        best validated policy is returned.
    nominal_tolerance : float, optional
        With a warm start, a checkpoint is eligible only if its mean final error on the nominal
        half of the validation batch is at most this multiple of the warm start's (randomized
        training traded a ~100x larger nominal RKHS error for a 5-8x smaller one under shifted
        laws). None: no cap.
    seed : int, default 0
        Seeds the initialization and every draw: same seed, identical weights.
    progress : bool, default False
        Show a tqdm bar.

    Returns
    -------
    APGController
        ``history`` holds the losses, validation scores, ``wall_s`` and ``cpu_s`` (process CPU time; training
        runs on one thread), and of these ``anchor_wall_s`` / ``anchor_cpu_s`` for the anchor plans' solves.
    """
    args = SimpleNamespace(**locals())  # the call's arguments, as the steps below read them
    _check_args(args)
    args.iterations = int(iterations)
    rnd = _as_family(randomize)
    if rnd is not None and rnd.actuation_noise != (0.0, 0.0):
        raise ValueError("randomize: APG does not simulate actuation noise; pass actuation_noise=(0, 0)")
    base = _base_signal(warm_start, task)
    anchors = _anchor_laws(anchors, task, base, observe_law)
    if anchor_shared_steps is None:
        args.anchor_shared_steps = decision_step(task) if law_evidence else 5
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        rng = np.random.default_rng(seed)
        gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
        scaling = ObservationScaling.for_task(task)
        net, anchor_time = _build_net(task, base, scaling, anchors, args)
        new_filter = (lambda: make_law_filter(task, law_evidence)) if observe_law else (lambda: None)
        net.init_weights(gen, last_scale=0.0 if base is not None else 0.1)
        laws = rnd.draw_laws(rng) if rnd is not None else []
        noise = rnd.measurement_noise if rnd else (0.0, 0.0)
        eps = _Episodes(task, laws, rnd.nominal_fraction if rnd else 1.0, n_tracked, nodes, noise)
        hist, best = _fit(net, task, eps, rng, nominal_tolerance if base is not None else None, new_filter, args)
        net.load_state_dict(best[2])
    finally:
        torch.set_num_threads(threads)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    hist.update(_record(args, base, rnd, anchors, best, anchor_time, wall, cpu))
    return APGController(net, task, scaling, n_tracked, history=hist, law_evidence=law_evidence and bool(observe_law))


def _record(args, base, rnd, anchors, best, anchor_time, wall: float, cpu: float) -> dict:
    """What ``history`` records of a training: its selection, costs and settings."""
    return {
        "best_iteration": best[1],
        "best_val_loss": best[0],
        "wall_s": wall,
        "cpu_s": cpu,
        "seed": int(args.seed),
        "iterations": args.iterations,
        "batch": args.batch,
        "randomize": None if rnd is None else rnd.to_dict(),
        "warm_start": base is not None,
        "lr": args.lr,
        "effort": EFFORT,
        "loss_power": LOSS_POWER,
        "nominal_tolerance": args.nominal_tolerance,
        "feedback": args.feedback if base is not None else "observation",
        "observe_law": bool(args.observe_law),
        "observe_moments": bool(args.observe_moments),
        "anchors": [repr(a) for a in anchors],
        "design_log_odds": DESIGN_LOG_ODDS,
        "anchor_wall_s": anchor_time[0],
        "anchor_cpu_s": anchor_time[1],
        "law_evidence": bool(args.law_evidence),
        "anchor_shared_steps": args.anchor_shared_steps,
    }
