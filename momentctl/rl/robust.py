"""Law-conditioned warm start of the robust residual policy (issue 11).

Measured (benchmarks/results/rl.md, "Robust warm PPO, this session"): the infinite-swarm OCP
solved for the swarm's TRUE beta law removes 53-75 % of the design OCP's W2 under the
comparison's shifted laws, and a PPO residual started at zero does not find that correction
in 200k steps. So the robust policy starts from a *library* of OCPs instead of one:

1. :func:`law_library` solves the OCP for a grid of laws of the randomization family (each
   warm-started from the design OCP, so all lie in its basin; none is a test scenario's law:
   the family holds none);
2. :func:`library_rollouts` replays each law's OCP on episodes of that law (with the family's
   measurement and actuation noise), records the policy's observation -- the identified-law
   features of the online beta filter and the time (:mod:`momentctl.rl.law`) -- and labels it
   with the residual that turns the design signal into that law's OCP signal;
3. :func:`momentctl.rl.warmstart.behaviour_clone` regresses the residual actor on those
   labels (and the critic on the returns). Where the features cannot tell the laws apart yet
   (no motion, confidence 0) the regression returns their average; as the tracked robots
   reveal their law, the residual moves toward that law's OCP. PPO then fine-tunes it.
"""

from __future__ import annotations

import numpy as np

from ..controls import ControlSignal
from ..tasks import Task
from .randomization import DomainRandomization, ScaledBeta

__all__ = ["law_grid", "law_library", "library_rollouts"]


def law_grid(randomize: DomainRandomization, grid: tuple[int, int] = (3, 3)) -> list[ScaledBeta]:
    """``grid = (n_centers, n_half_widths)`` laws of the family, evenly spaced over its ranges (ends included)."""
    try:
        nc, nh = (int(x) for x in grid)
    except (TypeError, ValueError):
        raise ValueError(f"grid must be a pair of positive integers (centers, half-widths), got {grid!r}") from None
    if nc < 1 or nh < 1:
        raise ValueError(f"grid must be a pair of positive integers (centers, half-widths), got {grid!r}")
    cs = np.linspace(*randomize.center, nc) if nc > 1 else [float(np.mean(randomize.center))]
    hs = np.linspace(*randomize.half_width, nh) if nh > 1 else [float(np.mean(randomize.half_width))]
    return [ScaledBeta(float(c), float(h), randomize.shape) for c in cs for h in hs]


def law_library(task: Task, signal: ControlSignal, laws, *, seed: int = 0, progress_bar: bool = False,
                **solve_kwargs) -> list[tuple[ScaledBeta, ControlSignal]]:
    """The infinite-swarm OCP of ``task`` under each law in ``laws``, warm-started from ``signal``.

    A law whose solve fails keeps the design ``signal`` (its residual label is then 0), so the
    library never teaches a failed solve; ``solve_kwargs`` go to :func:`momentctl.ocp.solve_ocp`.
    """
    from dataclasses import replace

    from ..ocp import solve_ocp

    out = []
    it = laws
    if progress_bar:
        from tqdm.auto import tqdm

        it = tqdm(laws, desc="OCP library")
    for law in it:
        t = task.with_(swarm=replace(task.swarm, beta=law))
        sol = solve_ocp(t, ensemble="quadrature", seed=seed, initial_guess=signal, **solve_kwargs)
        ok = bool(getattr(sol, "success", True))
        out.append((law, sol.controls.clipped(task.u_max, task.v_max) if ok else signal))
    return out


def library_rollouts(task: Task, base: ControlSignal, library, randomize: DomainRandomization, *, n_sets: int = 16,
                     seed: int = 0, gamma: float = 0.995, **env_kwargs):
    """Demonstrations of every library OCP on ``n_sets`` episodes of its own law, labelled as residuals on ``base``.

    ``env_kwargs`` configure the environment (``observe_law``, ``observe_moments``,
    ``reward_on``, ...); its ``randomize`` is replaced by the family pinned at each law (noise
    ranges kept). Additive residual only: the label is ``(u_law - u_base) / u_max`` (and ``v``).
    """
    from .warmstart import concat, ocp_rollouts

    if env_kwargs.get("residual", "add") != "add":
        raise ValueError("the law-library warm start needs residual='add' (a gain cannot turn u_base = 0 into u_law)")
    demos = []
    for k, (law, sig) in enumerate(library):
        pinned = DomainRandomization(center=(law.center, law.center), half_width=(law.half_width, law.half_width),
                                     shape=randomize.shape, measurement_noise=randomize.measurement_noise,
                                     actuation_noise=randomize.actuation_noise)
        res = ControlSignal(base.times, sig.u - base.u, sig.v - base.v)
        kw = {**env_kwargs, "randomize": pinned, "base_controls": base}
        demos.append(ocp_rollouts(task, res, n_sets, seed=seed + k * n_sets, gamma=gamma, **kw))
    return concat(demos)
