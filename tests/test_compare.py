"""Tests of momentctl.compare: protocol, table, scenarios, reachability bound, figures."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from momentctl import Circle, ControlSignal, Disk, Robots, Segment, Swarm, Uniform, tasks
from momentctl.compare import (
    COLUMNS,
    BoundNotApplicableError,
    CentroidController,
    Controller,
    Prepared,
    ReachabilityWarning,
    ZeroController,
    compare,
    covariance_check,
    gelbrich_bound,
    quantize,
    reachability_bound,
)
from momentctl.compare.scenarios import Scenario
from momentctl.metrics import wasserstein2
from momentctl.simulate import simulate_robots

QUICK = dict(n_eval=2000, w2_n=300, seeds=(0, 1), progress=False)
C2C = tasks.get("circle-to-circle")
L2R = tasks.get("line-to-rectangle")


class Spin(Controller):
    """A user's controller in a few lines: a constant turn-and-drive."""

    name = "spin"

    def prepare(self, task, seed):
        return ControlSignal.constant(0.5, 1.0, task.T, task.tau)


@pytest.fixture(scope="module")
def quick_c2c():
    return compare(C2C, [ZeroController(), CentroidController(), Spin()], **QUICK)


@pytest.fixture(scope="module")
def quick_l2r():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ReachabilityWarning)
        return compare(
            L2R, [ZeroController(), CentroidController(), CentroidController(closed_loop=False), Spin()], **QUICK
        )


def test_columns_documented_and_finite(quick_c2c):
    t = quick_c2c.table
    assert list(t.columns) == list(COLUMNS)
    assert len(t) == 3 * 2  # controllers x seeds (nominal scenario only)
    num = t.select_dtypes("number")
    assert np.all(np.isfinite(num.to_numpy(dtype=float)))
    assert set(t["kind"]) == {"open-loop", "closed-loop"}
    assert (t["collision_robots"] == 200).all() and (t["w2_n"] == 300).all()
    agg = quick_c2c.aggregate()
    assert agg.loc[("spin", "nominal"), "n_seeds"] == 2
    # Aggregate mean is the mean over seeds of the table.
    rows = t[t.controller == "centroid"]
    assert agg.loc[("centroid", "nominal"), "w2_mean"] == pytest.approx(rows["w2"].mean())
    assert agg.loc[("centroid", "nominal"), "w2_spread"] == pytest.approx(rows["w2"].std(ddof=1))
    md = quick_c2c.to_markdown()
    assert "spin" in md and "Reachability bound" in md


def test_user_controller_matches_independent_simulation(quick_c2c):
    # The rollout of a bare open-loop signal equals the exact simulator on the same robots.
    r = quick_c2c.rollouts[("spin", "nominal", 0)]
    robots = C2C.swarm.sample(2000, np.random.default_rng([0, 0]))
    ref = simulate_robots(robots, ControlSignal.constant(0.5, 1.0, C2C.T, C2C.tau))
    np.testing.assert_allclose(r.positions, ref[:, :300, :2].astype(np.float32), atol=1e-5)
    row = quick_c2c.table.query("controller == 'spin' and seed == 0").iloc[0]
    assert row["effort"] == pytest.approx((0.5**2 + 1.0**2) * C2C.T)
    # Other ways to plug in: a bare ControlSignal, a function, a Prepared with its own cost.
    sig = ControlSignal.constant(0.5, 1.0, C2C.T, C2C.tau)
    res = compare(C2C, {"bare": sig, "fn": lambda task, seed: Prepared(sig, 1.5)}, bound=False, **QUICK)
    t = res.table.set_index(["controller", "seed"])
    assert t.loc[("fn", 0), "compute_time"] == 1.5 and t.loc[("bare", 0), "compute_time"] == 0.0
    assert t.loc[("bare", 1), "w2"] == pytest.approx(
        quick_c2c.table.set_index(["controller", "seed"]).loc[("spin", 1), "w2"]
    )
    assert np.isnan(t["w2_bound"]).all()


def test_bad_controllers_rejected():
    with pytest.raises(TypeError, match="controllers must be"):
        compare(C2C, [42], **QUICK)
    with pytest.raises(ValueError, match="unique"):
        compare(C2C, [ZeroController(), ZeroController()], **QUICK)
    with pytest.raises(ValueError, match="steps"):
        compare(C2C, {"short": ControlSignal.zeros(T=1.0)}, bound=False, **QUICK)
    with pytest.raises(ValueError, match="unknown scenario"):
        compare(C2C, [ZeroController()], scenarios=["nope"], **QUICK)


def test_zero_controller_keeps_initial_pattern(quick_c2c):
    t = quick_c2c.table
    z = t[t.controller == "zero"]
    assert (z["rkhs_ratio"] == 1.0).all() and (z["rkhs_ratio_hi"] == 1.0).all() and (z["effort"] == 0).all()
    r = quick_c2c.rollouts[("zero", "nominal", 0)]
    np.testing.assert_array_equal(r.positions[-1], r.positions[0])
    # Its final pattern is the initial pattern: W2 against the initial pattern is at the sampling floor.
    robots = C2C.swarm.sample(2000, np.random.default_rng([0, 0]))
    w = wasserstein2(robots.positions, C2C.swarm.initial, np.random.default_rng(5), n=300)
    assert 0.5 * w.floor < w.value < 1.6 * w.floor
    # ... and far from the target (unit shift).
    assert z["w2"].min() > 0.8


def test_same_seed_same_table():
    a = compare(C2C, [ZeroController(), CentroidController()], bound=False, **QUICK).table
    b = compare(C2C, [ZeroController(), CentroidController()], bound=False, **QUICK).table
    pd.testing.assert_frame_equal(a.drop(columns="compute_time"), b.drop(columns="compute_time"))
    c = compare(C2C, [ZeroController(), CentroidController()], bound=False, **{**QUICK, "seeds": (2, 3)}).table
    assert not np.allclose(a["w2"].to_numpy(), c["w2"].to_numpy())


def test_centroid_open_loop_moves_nominal_robot_to_target_mean():
    for name in tasks.names():
        task = tasks.get(name)
        sig = CentroidController.plan(task)
        beta = task.swarm.beta.mean()
        start = np.array([[*task.swarm.initial.mean(), 0.0]])
        end = simulate_robots(Robots(start, np.array([beta])), sig)[-1, 0, :2]
        np.testing.assert_allclose(end, task.target.mean(), atol=1e-9)
        assert np.all(np.abs(sig.u) <= task.u_max + 1e-12) and np.all(np.abs(sig.v) <= task.v_max + 1e-12)


def test_centroid_beats_zero(quick_c2c):
    agg = quick_c2c.aggregate()
    assert agg.loc[("centroid", "nominal"), "w2_mean"] < 0.5 * agg.loc[("zero", "nominal"), "w2_mean"]
    assert agg.loc[("centroid", "nominal"), "rkhs_ratio_mean"] < 0.2


# --------------------------------------------------------------------------- scenarios
def test_scenarios_apply_to_open_and_closed_loop():
    scen = ["nominal", "beta-wide", "act-noise", "tracked-5", "dropout"]
    res = compare(
        C2C,
        [ZeroController(), CentroidController(), CentroidController(closed_loop=False), Spin()],
        scenarios=scen,
        bound=False,
        **{**QUICK, "seeds": (0,)},
    )
    t = res.table.set_index(["controller", "scenario"])
    assert len(t) == 4 * len(scen)
    # Zero input: no scenario can move the swarm.
    assert np.allclose(t.loc["zero", "rkhs_ratio"], 1.0)
    # A beta shift changes the evaluation swarm, not the open-loop design.
    assert t.loc[("centroid-open", "beta-wide"), "w2"] != t.loc[("centroid-open", "nominal"), "w2"]
    assert np.array_equal(res.controls("centroid-open", "beta-wide").u, res.controls("centroid-open", "nominal").u)
    assert t.loc[("centroid", "tracked-5"), "n_tracked"] == 5 and t.loc[("centroid", "nominal"), "n_tracked"] == 30
    # Dropout: 20 % of the robots freeze at half time.
    r = res.rollouts[("spin", "dropout", 0)]
    frozen = np.all(r.positions[-1] == r.positions[C2C.n_steps // 2 + 1], axis=1)
    assert 0.1 < frozen.mean() < 0.3
    with pytest.raises(ValueError, match="dropout_fraction"):
        Scenario("bad", dropout_fraction=1.5)


# --------------------------------------------------------------------------- bound
def test_bound_below_every_controller(quick_l2r):
    t = quick_l2r.table
    b = quick_l2r.bound
    assert b.lower > 0.5
    assert (t["w2"] >= t["w2_bound"]).all()
    assert np.allclose(t["w2_bound"], b.lower)
    # Gelbrich bound for segment [-1.2, 1.8] -> rectangle [0.8, 1.2] x [0, 1.5] by hand:
    # optimal Cov(Z) = diag(0, 1.5^2 / 12): only the x std mismatch remains.
    assert b.gelbrich == pytest.approx(np.sqrt(0.75) - np.sqrt(0.4**2 / 12), abs=1e-4)
    assert any("unreachable" in n for n in quick_l2r.notes)


def test_covariance_check_flags_line_to_rectangle():
    with pytest.warns(ReachabilityWarning, match="unreachable"):
        chk = covariance_check(L2R, warn=True)
    assert not chk.reachable
    assert abs(chk.direction[0]) == pytest.approx(1.0, abs=1e-9)
    assert chk.initial_var == pytest.approx(3.0**2 / 12) and chk.target_var == pytest.approx(0.4**2 / 12)
    assert covariance_check(C2C).reachable


def test_bound_zero_for_translate():
    # Circle moved by (1, 0): nu = point mass at (1, 0) is in the relaxation, so the bound vanishes.
    b = reachability_bound(C2C, n_initial_atoms=64, n_target_atoms=64)
    assert b.lower == 0.0 and b.gelbrich == pytest.approx(0.0, abs=1e-3)
    # Matching quantizations are exact translates: the LP reaches (numerically) 0.
    assert b.lp_value < 1e-8
    assert b.upper < 0.3


def test_random_heading_fixes_the_mean():
    task = C2C.with_(swarm=Swarm(Circle((-1.0, 1.0), 1.0), heading=Uniform(-np.pi, np.pi)))
    chk = covariance_check(task)
    assert not chk.reachable and chk.mean_fixed and "centroid cannot move" in chk.message
    # Same covariance, mean stuck 1 away: the exact bound is the mean shift.
    assert gelbrich_bound(task) == pytest.approx(1.0, abs=1e-3)


def test_lp_bound_positive_and_below_a_feasible_law():
    # Disk -> ring: covariance allows it (Gelbrich 0), but a convolution of a disk is never thin.
    task = tasks.Task("disk-to-ring", Swarm(Disk((0.0, 0.0), 1.0)), Circle((1.0, 0.0), 2.0), order=4)
    b = reachability_bound(task, n_target_atoms=48, n_grid=24)
    assert b.gelbrich < 1e-3 and b.lp_lower > 0.1
    rng = np.random.default_rng(0)
    # A feasible nu (uniform on the target ring's shape) gives an achievable W2 above the bound.
    pts = task.swarm.initial.sample(2000, rng) + Circle((1.0, 0.0), 2.0).sample(2000, rng) - np.array([0.0, 0.0])
    assert wasserstein2(pts, task.target, rng, n=2000).value > b.lower


def test_monotone_coupling_not_applicable():
    task = C2C.with_(swarm=Swarm(Circle((-1.0, 1.0), 1.0), coupling="monotone"))
    with pytest.raises(BoundNotApplicableError, match="monotone"):
        reachability_bound(task)
    with pytest.raises(ValueError, match="independent"):
        covariance_check(task)
    with pytest.warns(UserWarning, match="no reachability bound"):
        res = compare(task, [ZeroController()], **{**QUICK, "seeds": (0,)})
    assert np.isnan(res.table["w2_bound"]).all() and res.bound is None
    assert any("monotone" in n for n in res.notes)


@pytest.mark.parametrize(
    "pattern",
    [
        Segment((-1.2, -1.0), (1.8, -1.0)),
        Circle((0.5, -1.0), 2.0),
        Disk((1.0, 1.0), 1.5),
        tasks.get("cluster-to-two-clusters").target,
        L2R.target,
    ],
)
def test_quantization_exact_mean_and_weights(pattern):
    q = quantize(pattern, 40)
    assert q.weights.sum() == pytest.approx(1.0) and np.all(q.weights > 0) and q.certified
    # Atoms are cell centroids with exact cell masses: the quantization keeps the mean exactly.
    np.testing.assert_allclose(q.weights @ q.atoms, pattern.mean(), atol=1e-12)
    lo, hi = pattern.bounds()
    assert np.all(q.atoms >= lo - 1e-12) and np.all(q.atoms <= hi + 1e-12)


def test_quantization_error_is_an_upper_bound_on_w2():
    import ot

    # Segment: W2 to equal pieces' midpoints is known exactly, L / (n sqrt 12).
    seg = Segment((0.0, 0.0), (3.0, 0.0))
    q = quantize(seg, 10)
    assert q.error == pytest.approx(3.0 / 10 / np.sqrt(12))
    fine = seg.curve((np.arange(5000) + 0.5) / 5000)
    w2 = np.sqrt(ot.emd2(np.full(5000, 1 / 5000), q.weights, ot.dist(fine, q.atoms)))
    assert w2 == pytest.approx(q.error, rel=1e-3)
    # Disk: exact W2 to a fine polar grid is below the stated error.
    disk = Disk((0.0, 0.0), 1.0)
    qd = quantize(disk, 30)
    r = np.sqrt((np.arange(60) + 0.5) / 60)
    phi = 2 * np.pi * (np.arange(120) + 0.5) / 120
    fine = np.stack(np.meshgrid(r, phi, indexing="ij"), -1).reshape(-1, 2)
    fine = np.column_stack([fine[:, 0] * np.cos(fine[:, 1]), fine[:, 0] * np.sin(fine[:, 1])])
    w2 = np.sqrt(ot.emd2(np.full(len(fine), 1 / len(fine)), qd.weights, ot.dist(fine, qd.atoms)))
    assert w2 <= qd.error + 0.01


# --------------------------------------------------------------------------- OCP / PPO wrappers
class _FakeSolution:
    def __init__(self, task, seed, ensemble, n_robots):
        self.controls = ControlSignal.constant(0.1 * (seed + 1), 0.5, task.T, task.tau)
        self.solve_time, self.build_time = 2.0, 0.5
        self.status, self.success = "Solve_Succeeded", True
        self.ensemble, self.n_robots, self.seed = ensemble, n_robots, seed


class _FakePolicy:
    """A Policy (reset/act) standing in for a trained PPOController."""

    def __init__(self, u=0.2, v=0.4, warm_start=None):
        self.u, self.v, self.warm_start, self.train_time = u, v, warm_start, 0.0

    def reset(self, task, rng):
        pass

    def act(self, step, t, tracked_positions):
        return self.u, self.v

    @classmethod
    def load(cls, path):
        return cls(0.3, 0.3)


@pytest.fixture
def fake_backends(monkeypatch):
    import sys
    import types

    calls = {"ocp": [], "ppo": []}
    ocp = types.ModuleType("momentctl.ocp")

    def solve_ocp(task, *, ensemble, n_robots, seed, **kw):
        calls["ocp"].append((ensemble, n_robots, seed))
        return _FakeSolution(task, seed, ensemble, n_robots)

    ocp.solve_ocp = solve_ocp
    rl = types.ModuleType("momentctl.rl")

    def train_ppo(task, total_timesteps, *, warm_start=None, seed=0, **kw):
        calls["ppo"].append((total_timesteps, warm_start, seed, kw))
        return _FakePolicy(warm_start=warm_start)

    rl.train_ppo, rl.PPOController = train_ppo, _FakePolicy
    monkeypatch.setitem(sys.modules, "momentctl.ocp", ocp)
    monkeypatch.setitem(sys.modules, "momentctl.rl", rl)
    return calls


def test_ocp_and_ppo_wrappers(fake_backends, tmp_path):
    from momentctl.compare import PPO, OCPController

    ocp = OCPController("quadrature")
    ctrls = [
        OCPController("samples", 30),
        ocp,
        PPO(1000, name="ppo-cold", progress_bar=False),
        PPO(1000, warm_start=ocp, name="ppo-warm"),
        PPO(pretrained=str(tmp_path / "p.zip"), name="ppo-file"),
        PPO(pretrained={0: _FakePolicy(), 1: _FakePolicy()}, name="ppo-obj"),
    ]
    res = compare(C2C, ctrls, bound=False, **QUICK)
    t = res.table.set_index(["controller", "seed"])
    assert [c[:3] for c in fake_backends["ocp"]] == [
        ("samples", 30, 0),
        ("quadrature", 30, 0),
        ("samples", 30, 1),
        ("quadrature", 30, 1),
    ]
    assert t.loc[("ocp-30", 0), "compute_time"] == 2.5 and t.loc[("ocp-inf", 1), "kind"] == "open-loop"
    # The OCP signal is what got evaluated (seed-dependent u in the fake).
    assert res.controls("ocp-inf", seed=1).u[0] == pytest.approx(0.2)
    # Warm start reuses the cached OCP solution of the same (task, seed) and passes it on.
    ppo_calls = fake_backends["ppo"]
    assert len(ppo_calls) == 4 and ppo_calls[0][1] is None and ppo_calls[0][3] == {"progress_bar": False}
    assert (
        isinstance(ppo_calls[1][1], _FakeSolution) and ppo_calls[1][1].ensemble == "quadrature" and ppo_calls[1][2] == 0
    )
    # Its cost includes the warm start's solve (2.5 s in the fake), solved once for both rows.
    assert res.rollouts[("ppo-warm", "nominal", 0)].info["warm_start_time"] == 2.5
    assert t.loc[("ppo-warm", 0), "compute_time"] >= 2.5
    assert t.loc[("ppo-warm", 0), "kind"] == "closed-loop"
    assert res.controls("ppo-file").u[0] == pytest.approx(0.3) and t.loc[("ppo-obj", 0), "compute_time"] == 0.0
    with pytest.raises(ValueError, match="no pre-trained policy for seed 5"):
        compare(C2C, [PPO(pretrained={0: _FakePolicy()})], bound=False, **{**QUICK, "seeds": (5,)})


def test_real_ocp_if_available():
    pytest.importorskip("casadi")
    try:
        import momentctl.ocp  # noqa: F401
    except ImportError:
        pytest.skip("momentctl.ocp not importable")
    from momentctl.compare import OCPController

    res = compare(C2C, [ZeroController(), OCPController("quadrature")], **{**QUICK, "seeds": (0,)})
    t = res.table.set_index("controller")
    # The infinite-swarm OCP forms the translated circle: far better than doing nothing.
    assert t.loc["ocp-inf", "rkhs_ratio"] < 0.05 and t.loc["ocp-inf", "w2"] < 0.5 * t.loc["zero", "w2"]
    assert t.loc["ocp-inf", "compute_time"] > 0


# --------------------------------------------------------------------------- figures
def test_figures(quick_l2r, tmp_path):
    from matplotlib.figure import Figure

    from momentctl.compare import figures

    paths = figures.save_all(quick_l2r, tmp_path / "figs")
    assert set(paths) == {
        "patterns",
        "paper",
        "rkhs_over_time",
        "w2_over_time",
        "controls",
        "summary_w2",
        "summary_rkhs_ratio",
    }
    for p in paths.values():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list((tmp_path / "figs").glob(".*tmp"))  # atomic writes leave no temporaries
    fig = figures.summary(quick_l2r, metric="collisions")
    assert isinstance(fig, Figure)
    # The bound is drawn on the W2 charts.
    ys = [ln.get_ydata()[0] for ln in figures.summary(quick_l2r).axes[0].lines]
    assert any(y == pytest.approx(quick_l2r.bound.lower) for y in ys)
    with pytest.raises(ValueError, match="scenario"):
        figures.patterns(quick_l2r, scenario="dropout")
    with pytest.raises(ValueError, match="metric"):
        figures.summary(quick_l2r, metric="nope")


def test_csv_roundtrip(quick_c2c, tmp_path):
    p = tmp_path / "r.csv"
    quick_c2c.to_csv(p)
    back = pd.read_csv(p, comment="#")
    assert list(back.columns) == list(COLUMNS)
    np.testing.assert_allclose(back["w2"], quick_c2c.table["w2"])


def test_failing_controller_raise_or_skip():
    class Fails(Controller):
        name = "fails"

        def prepare(self, task, seed):
            err = RuntimeError("IPOPT gave up")
            err.status = "Maximum_Iterations_Exceeded"
            raise err

    with pytest.raises(RuntimeError, match="IPOPT gave up"):
        compare(C2C, [ZeroController(), Fails()], bound=False, **QUICK)
    with pytest.warns(UserWarning, match="Maximum_Iterations_Exceeded"):
        res = compare(C2C, [ZeroController(), Fails()], bound=False, on_error="skip", **QUICK)
    assert set(res.table["controller"]) == {"zero"} and len(res.table) == 2
    assert sum("fails" in n for n in res.notes) == 2


@pytest.mark.slow
def test_real_ppo_if_available():
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("casadi")
    import torch

    torch.set_num_threads(1)
    from momentctl.compare import PPO, OCPController

    ocp = OCPController("quadrature")
    res = compare(
        C2C,
        [ZeroController(), ocp, PPO(3200, progress_bar=False), PPO(3200, warm_start=ocp, progress_bar=False)],
        scenarios=["nominal", "meas-noise"],
        **{**QUICK, "seeds": (0,)},
    )
    t = res.table.set_index(["controller", "scenario"])
    assert t.loc[("ppo-warm", "nominal"), "kind"] == "closed-loop"
    # Cloning the OCP gives (close to) its pattern; a 3200-step cold PPO does not.
    assert t.loc[("ppo-warm", "nominal"), "w2"] < 1.5 * t.loc[("ocp-inf", "nominal"), "w2"]
    assert t.loc[("ppo-warm", "nominal"), "compute_time"] > t.loc[("ocp-inf", "nominal"), "compute_time"]


def test_other_grid_bad_dropout_step_and_failing_controller_are_handled(tmp_path):
    import numpy as np
    import pytest

    from momentctl import tasks
    from momentctl.compare import ZeroController, compare
    from momentctl.controllers import run_closed_loop
    from momentctl.controls import ControlSignal
    from momentctl.workflows import write_comparison

    task = tasks.get("circle-to-circle")
    # A signal on another grid (same step count, other tau) is refused, not replayed at task.tau.
    other = ControlSignal.constant(1.0, 1.0, T=20.0, tau=0.1)
    with pytest.raises(ValueError, match="grid"):
        compare(task, {"other": other}, n_eval=50, seeds=(0,), w2_n=20, bound=False, progress=False)
    robots = task.swarm.sample(20, np.random.default_rng(0))
    with pytest.raises(ValueError, match="dropout_step"):
        run_closed_loop(
            task, robots, ControlSignal.zeros(), np.random.default_rng(0), dropout_fraction=0.2, dropout_step=250
        )

    # A controller that fails to prepare is skipped, and the report and figures still get written.
    def broken(task, seed):
        raise RuntimeError("no luck")

    with pytest.warns(UserWarning, match="no luck"):
        res = compare(
            task,
            {"zero": ZeroController(), "bad": broken},
            n_eval=60,
            seeds=(0,),
            w2_n=20,
            bound=False,
            progress=False,
            on_error="skip",
        )
    paths = write_comparison(res, tmp_path, title="t")
    assert paths["report"].exists() and "bad" not in set(res.table["controller"])
