"""Task files: exact round trip for every shape and law, every validation path, the malformed set through the CLI."""

import glob
import os
from pathlib import Path

import numpy as np
import pytest
import tomllib

from momentctl import taskfile, tasks
from momentctl.cli import main
from momentctl.controls import ControlSignal, check_grid
from momentctl.distributions import Discrete, Fixed, ScaledBeta, TruncatedNormal, Uniform
from momentctl.patterns import Circle, Disk, Empirical, Image, Mixture, Polygon, Rectangle, Segment, Text, Union
from momentctl.swarm import Swarm
from momentctl.tasks import Task, TaskFileError

HERE = Path(__file__).resolve().parent
BAD = sorted(glob.glob(str(HERE / "data" / "bad_tasks" / "*.toml")))
EXAMPLES = sorted(glob.glob(str(HERE.parent / "examples" / "*.toml")))


def _task(target, initial=None, **kw) -> Task:
    swarm = Swarm(
        initial or Segment((-1.0, -1.0), (1.0, -1.0)),
        beta=kw.pop("beta", Uniform(0.9, 1.1)),
        heading=kw.pop("heading", 0.0),
    )
    return Task("custom", swarm, target, order=kw.pop("order", 3), T=2.0, tau=0.1, **kw)


def _targets(folder: Path) -> dict:
    """One target per shape (files written into ``folder``)."""
    from PIL import Image as PILImage

    dark = np.zeros((6, 9), dtype=np.uint8) + 255
    dark[1:5, 2:7] = 0
    PILImage.fromarray(dark).save(folder / "pic.png")
    pts = np.random.default_rng(0).normal(size=(50, 2)) * 0.1 + [0.3, 1.1]  # full-precision floats
    np.savetxt(folder / "cloud.csv", pts, delimiter=",", header="x,y", comments="", fmt="%.17g")
    np.save(folder / "cloud.npy", pts)
    return {
        "circle": Circle((0.1, 1.0), 0.7),
        "disk": Disk((0.0, 1.0), 1.0 / 3.0),
        "segment": Segment((0.0, 0.5), (0.3, 1.7)),
        "rectangle": Rectangle((0.8, 0.0), (1.2, 1.5)),
        "polygon": Polygon([[0.0, 0.0], [0.0, 2.0], [1.0, 0.6], [2.0, 2.0], [2.0, 0.0]]),
        "text": Text("Hi", center=(0.0, 1.0), height=0.8),
        "image-file": Image(folder / "pic.png", extent=(-1.0, 1.0, 0.0, 1.5), threshold=0.4),
        "image-inline": Image(
            np.array([[0.0, 0.25], [0.75, 1.0]]), extent=(0.0, 1.0, 0.0, 1.0), density="gray", threshold=0.1
        ),
        "points-csv": Empirical.from_file(folder / "cloud.csv"),
        "points-npy": Empirical.from_file(folder / "cloud.npy"),
        "points-inline": Empirical(pts[:5]),
        "mixture": Mixture((Disk((-0.5, 0.5), 1.0), Disk((0.5, 1.5), 1.0)), (0.3, 0.7)),
        "union": Union([Rectangle((-1.0, 1.8), (1.0, 2.2)), Rectangle((-0.2, 0.0), (0.2, 1.8)), Disk((3.0, 0.0), 0.5)]),
    }


@pytest.fixture(scope="module")
def targets(tmp_path_factory):
    return _targets(tmp_path_factory.mktemp("assets"))


@pytest.mark.parametrize(
    "shape",
    [
        "circle",
        "disk",
        "segment",
        "rectangle",
        "polygon",
        "text",
        "image-file",
        "image-inline",
        "points-csv",
        "points-npy",
        "points-inline",
        "mixture",
        "union",
    ],
)
def test_round_trip_every_shape(shape, targets, tmp_path):
    t = _task(targets[shape], scenarios=({"name": "wide", "beta": Uniform(0.7, 1.3), "measurement_noise": 0.05},))
    back = tasks.load(t.save(tmp_path / "sub" / "t.toml"))
    assert back == t and back.digest == t.digest
    np.testing.assert_array_equal(back.target_moments(4), t.target_moments(4))
    # A second trip from the copy writes the very same text.
    assert back.save(tmp_path / "sub" / "t2.toml").read_text() == (tmp_path / "sub" / "t.toml").read_text()


def test_file_references_are_relative_to_the_task_file(targets, tmp_path):
    t = _task(targets["image-file"])
    path = t.save(tmp_path / "deep" / "er" / "t.toml")
    doc = tomllib.loads(path.read_text())
    assert not os.path.isabs(doc["target"]["file"]) and doc["target"]["file"].startswith("../")
    assert tasks.load(path) == t


@pytest.mark.parametrize(
    "law",
    [
        Uniform(0.9, 1.1),
        TruncatedNormal(1.05, 0.04, 0.9, 1.15),
        ScaledBeta(0.5, 2.0, 0.8, 1.2),
        Fixed(1.0),
        Discrete((0.9, 1.1), (0.25, 0.75)),
    ],
)
def test_round_trip_every_law(law, tmp_path):
    t = _task(Disk((0, 1), 0.5), beta=law, heading=Uniform(-np.pi, np.pi))
    assert tasks.load(t.save(tmp_path / "t.toml")) == t


@pytest.mark.parametrize("name", tasks.names())
@pytest.mark.parametrize("reading", tasks.READINGS)
def test_round_trip_registered_tasks(name, reading, tmp_path):
    t = tasks.get(name, reading=reading)
    back = tasks.load(t.save(tmp_path / "t.toml"))
    assert back == t and back.reading == reading


def test_floats_survive_exactly(tmp_path):
    t = _task(Rectangle((0.1 + 0.2, 1e-17), (np.nextafter(1.0, 2.0), 1.5e300)))
    assert tasks.load(t.save(tmp_path / "t.toml")).target == t.target


def test_save_refuses_what_a_file_cannot_express(tmp_path):
    from momentctl.patterns import Pattern

    class Blob(Pattern):
        def _sample(self, n, rng):
            return rng.normal(size=(n, 2))

        def _moments(self, order):
            return Disk().moments(order)

    class MyDisk(Disk):  # written as a disk, read back as a Disk: not the same task
        pass

    with pytest.raises(TaskFileError, match="target: a Blob pattern has no task-file form"):
        _task(Blob()).save(tmp_path / "t.toml")
    with pytest.raises(TaskFileError, match="cannot be written exactly"):
        _task(MyDisk((0, 0), 1.0)).save(tmp_path / "t.toml")
    assert not (tmp_path / "t.toml").exists()


def test_resolve_names_files_and_readings(tmp_path):
    assert tasks.resolve("line-to-cluster") is tasks.get("line-to-cluster")
    assert tasks.resolve("line-to-cluster", reading="functional").reading == "functional"
    p = tasks.get("line-to-rectangle").save(tmp_path / "r.toml")
    assert tasks.resolve(str(p)) == tasks.get("line-to-rectangle")
    assert tasks.resolve(p, reading="functional") == tasks.get("line-to-rectangle", reading="functional")
    with pytest.raises(ValueError, match="unknown task 'line-to-T'.*registered name"):
        tasks.resolve("line-to-T")
    with pytest.raises(TaskFileError, match="no such task file"):
        tasks.resolve(str(tmp_path / "missing.toml"))


def test_template_loads_and_is_the_issue_schema():
    fields = taskfile.parse(taskfile.template("line-to-T"))
    assert fields["name"] == "line-to-T" and isinstance(fields["target"], Union)
    assert fields["beta"] == Uniform(0.9, 1.1) and isinstance(fields["initial"], Segment)


@pytest.mark.parametrize("path", EXAMPLES, ids=[Path(p).stem for p in EXAMPLES])
def test_examples_load(path):
    import pickle

    t = tasks.load(path)
    assert np.all(np.isfinite(t.target_moments(6)))
    assert pickle.loads(pickle.dumps(t)) == t  # what the worker processes of compare receive


def test_parse_law_words():
    assert taskfile.parse_law("uniform:0.7:1.3") == Uniform(0.7, 1.3)
    assert taskfile.parse_law("beta:2:5:0.8:1.2") == ScaledBeta(2, 5, 0.8, 1.2)
    assert taskfile.parse_law("1.1") == Fixed(1.1)
    for bad, match in [
        ("gamma:1:2", "law must be one of"),
        ("uniform:1", "takes 2 numbers"),
        ("uniform:a:b", "KIND:NUMBER"),
        ("uniform:1.3:0.7", "high: must be >= low"),
    ]:
        with pytest.raises(TaskFileError, match=match):
            taskfile.parse_law(bad, "--beta")


@pytest.mark.parametrize("path", BAD, ids=[Path(p).stem for p in BAD])
def test_malformed_file_is_one_line_naming_the_key(path):
    expect = Path(path).read_text().splitlines()[0].split("expect: ", 1)[1]
    with pytest.raises(TaskFileError) as info:
        tasks.load(path)
    msg = str(info.value)
    assert expect in msg and "\n" not in msg and msg.startswith(str(path))


@pytest.mark.parametrize("path", BAD[::3], ids=[Path(p).stem for p in BAD[::3]])
@pytest.mark.parametrize(
    "command",
    [["solve", "--quick"], ["tasks", "show"], ["compare", "--quick"], ["reproduce", "--quick"], ["train", "--quick"]],
)
def test_malformed_file_through_the_cli(path, command, tmp_path, capsys):
    out = tmp_path / "out"
    argv = (
        [command[0], *command[1:2], path, "--out", str(out)]
        if command[0] == "tasks"
        else [command[0], path, *command[1:], "--out", str(out)]
    )
    assert main(argv) == 2
    err = capsys.readouterr().err
    expect = Path(path).read_text().splitlines()[0].split("expect: ", 1)[1]
    assert err.count("\n") == 1 and expect in err and "Traceback" not in err
    assert not out.exists()


def test_a_control_file_is_refused_for_another_task():
    a, b = tasks.get("line-to-rectangle"), tasks.get("line-to-cluster")
    sig = ControlSignal.zeros(a.T, a.tau)
    rec = ControlSignal(sig.times, sig.u, sig.v, {"task": {"name": a.name, "digest": a.digest}})
    assert check_grid(rec, a) is rec and check_grid(rec, tasks.get(a.name, reading="functional")) is rec
    with pytest.raises(ValueError, match="made for task 'line-to-rectangle'.*not for task 'line-to-cluster'"):
        check_grid(rec, b)
    check_grid(sig, b)  # a signal without a record: the grid check only
    assert a.digest != a.with_(v_max=1.0).digest and a.digest == a.with_(order=4).digest


# ------------------------------------------------------------------------------ the commands on a task file
SMALL = """format = "momentctl.Task"
format_version = 1
name = "small-T"
T = 2.0
tau = 0.1
order = 2
[swarm]
beta = { law = "uniform", low = 0.9, high = 1.1 }
[initial]
shape = "disk"
center = [0.0, -0.5]
radius = 0.2
[target]
shape = "union"
parts = [ { shape = "rectangle", lower = [-0.5, 0.9], upper = [0.5, 1.1] },
          { shape = "rectangle", lower = [-0.1, 0.3], upper = [0.1, 0.9] } ]
[[scenarios]]
name = "batch-B"
beta = { law = "uniform", low = 1.0, high = 1.2 }
"""


@pytest.fixture
def small(tmp_path):
    p = tmp_path / "small.toml"
    p.write_text(SMALL)
    return p


def test_cli_solve_a_task_file_records_the_task(small, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["solve", str(small), "--quick", "--order", "3", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "small-T" in text and "verdict" in text
    sig = ControlSignal.load(out / "controls.json")
    task = tasks.load(small).with_(order=3)
    assert sig.metadata["task"]["digest"] == task.digest and sig.metadata["task"]["order"] == 3
    assert tasks.load(out / "task.toml") == task  # the run folder carries its task
    # The same controls are refused for another task, in one line, and nothing is written.
    other = tmp_path / "cmp"
    assert (
        main(
            ["compare", "line-to-cluster", "--controllers", str(out / "controls.json"), "--quick", "--out", str(other)]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "made for task 'small-T'" in err and not other.exists()


def test_cli_compare_quick_on_a_task_file_adds_its_scenarios(small, tmp_path, capsys):
    import pandas as pd

    out = tmp_path / "cmp"
    assert (
        main(
            [
                "compare",
                str(small),
                "--quick",
                "--controllers",
                "zero",
                "centroid",
                "--n-eval",
                "300",
                "--executor",
                "serial",
                "--beta",
                "uniform:0.7:1.3",
                "--meas-noise",
                "0.05",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    table = pd.read_csv(out / "results.csv")
    assert set(table["scenario"]) == {"nominal", "batch-B", "custom"}
    assert (out / "report.md").read_text().count("small-T") >= 1


def test_cli_tasks_show_and_new(tmp_path, capsys):
    new = tmp_path / "mine.toml"
    assert main(["tasks", "new", "line-to-T", "--out", str(new)]) == 0
    assert tasks.load(new).name == "line-to-T"
    assert main(["tasks", "new", "again", "--out", str(new)]) == 2  # no silent overwrite
    assert "--force" in capsys.readouterr().err
    assert main(["tasks", "show", str(new), "--out", str(tmp_path / "figs")]) == 0
    text = capsys.readouterr().out
    assert "line-to-T" in text and "unreachable" in text  # the segment is wider than the T (independent reading)
    png = tmp_path / "figs" / "line-to-T.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["tasks", "show", "line-to-cluster", "--out", str(tmp_path / "figs")]) == 0
    assert (tmp_path / "figs" / "line-to-cluster.png").exists()


@pytest.mark.parametrize("a, b", [(2.0, 5.0), (0.5, 0.5), (0.7, 3.0)])  # (0.5, 0.5): a density singular at both ends
def test_scaled_beta_quadrature_is_exact_against_scipy(a, b):
    from scipy import stats

    law = ScaledBeta(a, b, 0.8, 1.2)
    x, w = law.quadrature(6)
    ref = stats.beta(a, b, loc=0.8, scale=0.4)
    np.testing.assert_allclose(
        [np.dot(w, x**k) for k in range(1, 12)], [ref.moment(k) for k in range(1, 12)], rtol=1e-9
    )
    draws = law.sample(200_000, np.random.default_rng(0))
    assert abs(draws.mean() - ref.mean()) < 5 * ref.std() / np.sqrt(draws.size)
    np.testing.assert_allclose(law.cdf(law.ppf(np.array([0.1, 0.5, 0.9]))), [0.1, 0.5, 0.9], rtol=1e-10)
