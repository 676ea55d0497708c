"""Polygon, Text, Image and Union: exact moments against 10^6-point Monte Carlo and closed forms; refusals."""

import numpy as np
import pytest

from momentctl.moments import moment_matrix, multi_indices
from momentctl.patterns import Disk, Image, Mixture, Polygon, Rectangle, Text, Union

ORDER = 4
N_MC = 1_000_000

#: A non-convex (arrow-head) polygon, clockwise on purpose: orientation must not matter.
ARROW = [[0.0, 0.0], [0.0, 2.0], [1.0, 0.6], [2.0, 2.0], [2.0, 0.0]]


def _z_scores(exact: np.ndarray, points: np.ndarray, order: int = ORDER) -> np.ndarray:
    """(sample mean - exact) / standard error, per monomial x^a y^b of degree 1..order."""
    k = multi_indices(order)
    P = moment_matrix(points, 2 * order)  # sample E[x^a y^b] for a, b <= 2 order: means and second moments
    mean, second = P[k[:, 0], k[:, 1]], P[2 * k[:, 0], 2 * k[:, 1]]
    return (mean - exact) / np.sqrt((second - mean**2) / points.shape[0])


def _gray_picture() -> np.ndarray:
    """A 5 x 7 picture of darkness values with white holes (rows from the top)."""
    return np.random.default_rng(3).random((5, 7)) * (np.arange(35).reshape(5, 7) % 4 != 0)


SHAPES = {
    "polygon": lambda: Polygon(ARROW),
    "text": lambda: Text("A", center=(0.5, 1.0), height=1.0),  # a glyph with a hole
    "image-gray": lambda: Image(_gray_picture(), extent=(-1.0, 1.0, 0.5, 2.0), threshold=0.2, density="gray"),
    "image-binary": lambda: Image(_gray_picture(), extent=(-1.0, 1.0, 0.5, 2.0), threshold=0.5),
    "union": lambda: Union(
        [
            Rectangle((-1.0, 1.8), (1.0, 2.2)),
            Polygon([[-0.2, 0.0], [0.2, 0.0], [0.2, 1.8], [-0.2, 1.8]]),
            Disk((2.0, 0.0), 0.5),
        ]
    ),
}


@pytest.mark.parametrize("name", list(SHAPES))
def test_exact_moments_match_monte_carlo(name):
    shape = SHAPES[name]()
    pts = shape.sample(N_MC, np.random.default_rng(11))
    z = _z_scores(shape.moments(ORDER), pts)
    assert np.max(np.abs(z)) < 5.0, z


@pytest.mark.parametrize("name", ["polygon", "text", "image-binary", "union"])
def test_samples_lie_on_the_support(name):
    shape = SHAPES[name]()
    pts = shape.sample(20_000, np.random.default_rng(0))
    assert shape.contains(pts).mean() > 0.999  # boundary points may fall either way
    lo, hi = shape.bounds()
    assert np.all(pts >= lo - 1e-12) and np.all(pts <= hi + 1e-12)


def test_a_perturbed_vertex_is_detected():
    """The Monte Carlo check can fail: moments of a polygon with one vertex moved by 0.05 are refused."""
    pts = Polygon(ARROW).sample(N_MC, np.random.default_rng(11))
    moved = [list(v) for v in ARROW]
    moved[2][1] += 0.05
    assert np.max(np.abs(_z_scores(Polygon(moved).moments(ORDER), pts))) > 5.0


def test_polygon_moments_equal_closed_forms():
    # A rectangle as a polygon, and an L (union of two rectangles) as one non-convex polygon.
    sq = Polygon([[0.8, 0.0], [1.2, 0.0], [1.2, 1.5], [0.8, 1.5]])
    np.testing.assert_allclose(sq.moments(8), Rectangle((0.8, 0.0), (1.2, 1.5)).moments(8), rtol=1e-12, atol=1e-13)
    ell = Polygon([[0, 0], [2, 0], [2, 1], [1, 1], [1, 3], [0, 3]])
    ref = Mixture((Rectangle((0, 0), (2, 1)), Rectangle((0, 1), (1, 3))), (0.5, 0.5))
    np.testing.assert_allclose(ell.moments(7), ref.moments(7), rtol=1e-12, atol=1e-12)
    assert ell.area == pytest.approx(4.0, rel=1e-14)


def test_triangle_moment_closed_form():
    # Uniform triangle: E[x] = mean of the vertices; E[x^2] = (sum x_i^2 + sum_{i<j} x_i x_j) / 6.
    v = np.array([[0.3, -0.2], [2.0, 0.4], [0.7, 1.9]])
    m = Polygon(v).moments(2)
    x, y = v[:, 0], v[:, 1]
    np.testing.assert_allclose(m[:2], v.mean(axis=0), rtol=1e-13)
    exx = (np.sum(x**2) + x[0] * x[1] + x[0] * x[2] + x[1] * x[2]) / 6
    eyy = (np.sum(y**2) + y[0] * y[1] + y[0] * y[2] + y[1] * y[2]) / 6
    np.testing.assert_allclose([m[2], m[4]], [exx, eyy], rtol=1e-13)


def test_image_of_a_block_is_a_rectangle():
    dark = np.zeros((4, 6))
    dark[1:3, 2:5] = 1.0  # rows 1-2 from the top, columns 2-4
    im = Image(dark, extent=(0.0, 6.0, 0.0, 4.0))
    np.testing.assert_allclose(im.moments(8), Rectangle((2.0, 1.0), (5.0, 3.0)).moments(8), rtol=1e-12)
    assert im.area == pytest.approx(6.0)


def test_image_file_reads_dark_pixels(tmp_path):
    from PIL import Image as PILImage

    arr = np.full((8, 8), 255, dtype=np.uint8)
    arr[0:4, 4:8] = 0  # top-right quarter black
    PILImage.fromarray(arr).save(tmp_path / "q.png")
    im = Image(tmp_path / "q.png", extent=(0.0, 2.0, 0.0, 2.0))
    np.testing.assert_allclose(im.moments(4), Rectangle((1.0, 1.0), (2.0, 2.0)).moments(4), rtol=1e-12)
    (tmp_path / "bad.png").write_text("not a picture")
    with pytest.raises(ValueError, match="not an image"):
        Image(tmp_path / "bad.png", extent=(0.0, 2.0, 0.0, 2.0))


def test_text_area_subtracts_holes():
    # "O" has a hole: its area is well below its outer contour's, and sampling respects the hole.
    o = Text("O", height=1.0)
    outer = max(o._rings, key=lambda r: abs(Polygon(r).area))
    assert o.area < 0.7 * Polygon(outer).area
    assert not o.contains(np.array([list(o.center)]))[0]  # the centre of an O is empty
    lo, hi = o.bounds()
    assert hi[1] - lo[1] == pytest.approx(1.0) and np.allclose((lo + hi) / 2, o.center)


def test_union_weights_by_area_and_keeps_the_mixture_layout():
    u = Union([Rectangle((0, 0), (1, 1)), Rectangle((1, 0), (4, 1))])  # touching edges are allowed
    assert u.weights == pytest.approx((0.25, 0.75))
    np.testing.assert_allclose(u.moments(6), Rectangle((0, 0), (4, 1)).moments(6), rtol=1e-12)
    s, w = np.meshgrid((np.arange(64) + 0.5) / 64, (np.arange(64) + 0.5) / 64)
    pts = u.layout(s.ravel(), w.ravel())
    assert np.all(u.contains(pts + 1e-9) | u.contains(pts - 1e-9))


@pytest.mark.parametrize(
    "parts",
    [
        [Rectangle((0, 0), (1, 1)), Rectangle((0.5, 0.5), (2, 2))],
        [Disk((0, 0), 1.0), Disk((1.5, 0), 1.0)],
        [Disk((0, 0), 1.0), Rectangle((0.9, -0.1), (2, 0.1))],
        [Polygon(ARROW), Disk((1.0, 0.5), 0.2)],
    ],
)
def test_union_refuses_overlapping_parts(parts):
    with pytest.raises(ValueError, match=r"parts\[0\] and parts\[1\] overlap"):
        Union(parts)


def test_union_refuses_non_uniform_parts():
    with pytest.raises(ValueError, match="uniform area patterns"):
        Union([Mixture((Disk((0, 0), 1.0),)), Disk((5, 0), 1.0)])
    with pytest.raises(ValueError, match="density='binary'"):
        Union([Image(_gray_picture(), (0, 1, 0, 1), density="gray")])


@pytest.mark.parametrize(
    "vertices, match",
    [
        ([[0, 0], [1, 1]], "at least 3"),
        ([[0, 0], [1, 1], [2, 2]], "no area"),
        ([[0, 0], [2, 2], [2, 0], [0, 1]], "simple polygon"),
        ([[0, 0], [0, 0], [1, 0], [0, 1]], "repeat a vertex"),
        ([[0, 0], [np.nan, 0], [0, 1]], "finite"),
    ],
)
def test_polygon_refuses_bad_vertices(vertices, match):
    with pytest.raises(ValueError, match=match):
        Polygon(vertices)


def test_image_refuses_bad_arguments():
    with pytest.raises(ValueError, match="extent"):
        Image(np.ones((2, 2)), extent=(1, 0, 0, 1))
    with pytest.raises(ValueError, match="threshold"):
        Image(np.ones((2, 2)), extent=(0, 1, 0, 1), threshold=1.5)
    with pytest.raises(ValueError, match="density"):
        Image(np.ones((2, 2)), extent=(0, 1, 0, 1), density="colour")
    with pytest.raises(ValueError, match="no pixel"):
        Image(np.zeros((2, 2)), extent=(0, 1, 0, 1))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        Image(np.full((2, 2), 2.0), extent=(0, 1, 0, 1))


def test_same_seed_same_samples():
    t = SHAPES["text"]()
    np.testing.assert_array_equal(t.sample(500, np.random.default_rng(4)), t.sample(500, np.random.default_rng(4)))


@pytest.mark.parametrize("extent", [(-1.0, 1.0, 0.5, 2.0), (0.0, 1.0, 0.0, 3.0)])  # laid out along x, then along y
def test_image_layout_is_measure_preserving_and_ordered(extent):
    im = Image(_gray_picture(), extent=extent, threshold=0.2, density="gray")
    rng = np.random.default_rng(5)
    s, w = rng.random(N_MC), rng.random(N_MC)
    assert np.max(np.abs(_z_scores(im.moments(ORDER), im.layout(s, w)))) < 5.0
    grid = np.linspace(0.0, 1.0, 257)
    along = im.layout(grid, np.full(grid.size, 0.3))[:, 0 if extent[1] - extent[0] >= extent[3] - extent[2] else 1]
    assert np.all(np.diff(along) >= 0)  # beta (through s) orders the robots along the longer side


def test_image_layout_rule_is_exact_on_one_run_columns():
    from momentctl.moments import weighted_moments
    from momentctl.swarm import Swarm

    dark = np.zeros((5, 7))
    dark[1:4, 1:6] = 1.0
    dark[0, 3] = dark[4, 2] = dark[4, 3] = 1.0  # every column a single run of dark pixels
    im = Image(dark, extent=(0.0, 2.0, 0.0, 1.0))
    s, w, q = im.layout_rule(16, 4)
    np.testing.assert_allclose(weighted_moments(im.layout(s, w), q, 7), im.moments(7), rtol=1e-12, atol=1e-13)
    assert Swarm(im, coupling="functional").quadrature(16).n_nodes == s.size
