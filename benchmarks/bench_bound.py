"""Benchmark of the reachability bound (momentctl.compare.bound).

1. Size and solve time of the lattice-aggregated transport LP (``reachability_bound``) against
   the direct formulation over ``pi[i, k, j]`` (initial atom x displacement x target atom), on
   the SAME discretization, side by side in one run (ratios; the machine is shared, so absolute
   seconds are noisy). Both must give the same LP optimum.
2. How the certified bound tightens as the discretization is refined, on the paper's four
   tasks and a disk-to-ring task (where only the LP, not the moment bound, is informative).

Run:  .venv/bin/python benchmarks/bench_bound.py   (writes benchmarks/results/bench_bound.md)
"""

from __future__ import annotations

import os
import platform
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from momentctl import Circle, Disk, Swarm, tasks  # noqa: E402
from momentctl._io import atomic_open  # noqa: E402
from momentctl.compare import bound as B  # noqa: E402


def direct_lp(task, n_initial_atoms, n_target_atoms, n_grid):
    """The un-aggregated LP on the same snapped atoms, grid and hinged cost."""
    import cvxpy as cp
    import scipy.sparse as sp

    rng = np.random.default_rng(0)
    mu0, muF = task.swarm.initial, task.target
    q0, qF = B.quantize(mu0, n_initial_atoms), B.quantize(muF, n_target_atoms)
    lo0, hi0 = B._bounds(mu0, rng)
    loF, hiF = B._bounds(muF, rng)
    shift = np.asarray(muF.mean()) - np.asarray(mu0.mean())
    axes, hs, _ = B._axes(lo0, hi0, loF, hiF, shift, n_grid)
    delta = 0.5 * float(np.hypot(*hs))
    _, pa, p, _ = B._snap(q0, hs)
    X, Y = np.meshgrid(axes[0], axes[1], indexing="ij")
    Z = np.column_stack([X.ravel(), Y.ravel()])
    A, G, Bn = p.size, Z.shape[0], qF.weights.size
    d = np.sqrt(np.sum((pa[:, None, None, :] + Z[None, :, None, :] - qF.atoms[None, None, :, :]) ** 2, -1))
    c = (np.maximum(d - delta, 0.0) ** 2).ravel()
    nv = A * G * Bn
    M_ik = sp.csr_matrix((np.ones(nv), (np.repeat(np.arange(A * G), Bn), np.arange(nv))), shape=(A * G, nv))
    M_j = sp.csr_matrix((np.ones(nv), (np.tile(np.arange(Bn), A * G), np.arange(nv))), shape=(Bn, nv))
    P = sp.kron(sp.csr_matrix(p[:, None]), sp.identity(G), format="csr")
    x, w = cp.Variable(nv, nonneg=True), cp.Variable(G, nonneg=True)
    prob = cp.Problem(cp.Minimize(c @ x), [M_ik @ x - P @ w == 0, M_j @ x == qF.weights])
    t0 = time.perf_counter()
    prob.solve(solver="HIGHS")
    return float(prob.value), nv + G, time.perf_counter() - t0, prob.status


def main() -> None:
    warnings.simplefilter("ignore", B.ReachabilityWarning)
    lines = [
        "# Reachability bound benchmark",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores shared with other jobs (timings noisy; compare ratios "
        f"within a row). Python {platform.python_version()}.",
        "",
        "## 1. Lattice-aggregated LP vs direct LP (same discretization)",
        "",
        "| task | atoms (init snapped, target) | grid | direct vars | lattice vars | direct s | lattice s | speed-up | LP values (direct, lattice) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, (na, nt, ng) in {
        "circle-to-circle": (32, 24, 12),
        "line-to-rectangle": (32, 24, 12),
        "cluster-to-two-clusters": (32, 24, 12),
    }.items():
        task = tasks.get(name)
        v_d, n_d, t_d, st = direct_lp(task, na, nt, ng)
        b = B.reachability_bound(task, n_initial_atoms=na, n_target_atoms=nt, n_grid=ng, warn=False)
        lines.append(
            f"| {name} | {b.n_initial_atoms}, {b.n_target_atoms} | {b.grid_shape[0]}x{b.grid_shape[1]} | {n_d} | "
            f"{b.n_variables} | {t_d:.2f} | {b.solve_time:.2f} | {t_d / b.solve_time:.1f}x | {v_d:.6g}, {b.lp_value + 1e-7:.6g} |"
        )
        print(lines[-1], flush=True)

    lines += [
        "",
        "## 2. Certified bound vs discretization",
        "",
        "`lower` = max(Gelbrich, LP lower); LP lower = sqrt(LP) - e_init - e_target (grid rounding absorbed in the cost). "
        "`upper` bounds the relaxation's optimum from above (not a statement about realizable controls).",
        "",
        "| task | init atoms | target atoms | n_grid | Gelbrich | LP lower | lower | upper | e_init | e_target | delta | variables | s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    ring = tasks.Task("disk-to-ring", Swarm(Disk((0.0, 0.0), 1.0)), Circle((1.0, 0.0), 2.0), order=4)
    cases = [(64, 32, 15), (256, 64, 30), (512, 96, 40)]
    for task in [*tasks.all_tasks(), ring]:
        for na, nt, ng in cases:
            b = B.reachability_bound(task, n_initial_atoms=na, n_target_atoms=nt, n_grid=ng, warn=False)
            lines.append(
                f"| {task.name} | {na} | {nt} | {ng} | {b.gelbrich:.4f} | {b.lp_lower:.4f} | {b.lower:.4f} | "
                f"{b.upper:.4f} | {b.e_initial:.4f} | {b.e_target:.4f} | {b.delta:.4f} | {b.n_variables} | {b.solve_time:.2f} |"
            )
            print(lines[-1], flush=True)
    lines += ["", "Command: `.venv/bin/python benchmarks/bench_bound.py`", ""]
    out = Path(__file__).resolve().parent / "results" / "bench_bound.md"
    with atomic_open(out, "w") as fh:
        fh.write("\n".join(lines))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
