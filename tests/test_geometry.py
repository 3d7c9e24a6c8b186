import numpy as np
import pytest
from shapely.geometry import Polygon

from pipeline import geometry as g


def random_boxes(rng, n, spread=3.0):
    b = np.empty((n, 7))
    b[:, :2] = rng.uniform(-spread, spread, (n, 2))
    b[:, 2] = rng.uniform(-1, 1, n)
    b[:, 3:6] = rng.uniform(0.3, 4.0, (n, 3))
    b[:, 6] = rng.uniform(-np.pi, np.pi, n)
    return b


def exact_overlaps(a, b):
    """Independent computation with shapely: 3D IoU and GIoU, BEV IoU and GIoU."""
    pa, pb = Polygon(g.box_corners_bev(a[None])[0]), Polygon(g.box_corners_bev(b[None])[0])
    inter = pa.intersection(pb).area
    hull = pa.union(pb).convex_hull.area
    union2 = pa.area + pb.area - inter
    lo, hi = max(a[2] - a[5] / 2, b[2] - b[5] / 2), min(a[2] + a[5] / 2, b[2] + b[5] / 2)
    span = max(a[2] + a[5] / 2, b[2] + b[5] / 2) - min(a[2] - a[5] / 2, b[2] - b[5] / 2)
    inter3 = inter * max(0.0, hi - lo)
    union3 = pa.area * a[5] + pb.area * b[5] - inter3
    return {
        "iou3d": inter3 / union3,
        "giou3d": inter3 / union3 - (hull * span - union3) / (hull * span),
        "iou_bev": inter / union2,
        "giou_bev": inter / union2 - (hull - union2) / hull,
    }


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_agrees_with_exact_polygon_computation(seed):
    rng = np.random.default_rng(seed)
    a, b = random_boxes(rng, 25), random_boxes(rng, 30)
    ours = {
        "iou3d": g.boxes_iou3d(a, b),
        "giou3d": g.boxes_giou3d(a, b),
        "iou_bev": g.boxes_iou_bev(a, b),
        "giou_bev": g.boxes_giou_bev(a, b),
    }
    overlapping = 0
    for i in range(len(a)):
        for j in range(len(b)):
            exact = exact_overlaps(a[i], b[j])
            for name, value in exact.items():
                assert ours[name][i, j] == pytest.approx(value, abs=1e-9), (name, i, j)
            overlapping += exact["iou_bev"] > 0
    assert overlapping > 50  # the test exercises real intersections, not only disjoint pairs


def test_symmetry_self_overlap_and_bounds():
    rng = np.random.default_rng(7)
    a = random_boxes(rng, 40, spread=2.0)
    for fn in (g.boxes_iou3d, g.boxes_giou3d, g.boxes_iou_bev, g.boxes_giou_bev):
        m = fn(a, a)
        np.testing.assert_allclose(m, m.T, atol=1e-12)
        np.testing.assert_allclose(np.diag(m), 1.0, atol=1e-9)
    iou, giou = g.boxes_iou3d(a, a), g.boxes_giou3d(a, a)
    assert iou.min() >= 0 and iou.max() <= 1 + 1e-12
    assert giou.min() >= -1 and giou.max() <= 1 + 1e-12
    assert np.all(giou <= iou + 1e-12)


def test_aligned_and_touching_boxes():
    unit = np.array([[0, 0, 0, 2, 2, 2, 0.0]])
    shifted = np.array([[1, 0, 0, 2, 2, 2, 0.0]])  # half overlap along x: edges collinear
    assert g.boxes_iou3d(unit, shifted)[0, 0] == pytest.approx(1 / 3)
    touching = np.array([[2, 0, 0, 2, 2, 2, 0.0]])
    assert g.boxes_iou3d(unit, touching)[0, 0] == pytest.approx(0.0, abs=1e-12)
    # hull of two touching cubes is 4 x 2, union is 8 m^3 of 16 m^3 hull volume
    assert g.boxes_giou3d(unit, touching)[0, 0] == pytest.approx(0.0 - (16 - 16) / 16, abs=1e-12)
    above = np.array([[0, 0, 1, 2, 2, 2, 0.0]])  # half overlap vertically
    assert g.boxes_iou3d(unit, above)[0, 0] == pytest.approx(4 / 12)
    rotated = np.array([[0, 0, 0, 2, 2, 2, np.pi / 2]])  # a square turned by 90 deg is itself
    assert g.boxes_iou3d(unit, rotated)[0, 0] == pytest.approx(1.0)


def test_rigid_motion_invariance():
    rng = np.random.default_rng(3)
    a, b = random_boxes(rng, 10), random_boxes(rng, 12)
    theta, shift = 0.7, np.array([5.0, -3.0, 0.5])
    c, s = np.cos(theta), np.sin(theta)

    def move(boxes):
        out = boxes.copy()
        out[:, 0] = c * boxes[:, 0] - s * boxes[:, 1] + shift[0]
        out[:, 1] = s * boxes[:, 0] + c * boxes[:, 1] + shift[1]
        out[:, 2] += shift[2]
        out[:, 6] += theta
        return out

    np.testing.assert_allclose(g.boxes_giou3d(move(a), move(b)), g.boxes_giou3d(a, b), atol=1e-9)
    np.testing.assert_allclose(g.boxes_center_distance(move(a), move(b)), g.boxes_center_distance(a, b), atol=1e-9)


def test_distances_and_empty_inputs():
    a = np.array([[0, 0, 0, 1, 1, 1, 0.0]])
    b = np.array([[3, 4, 12, 1, 1, 1, 0.0], [0, 0, 1, 1, 1, 1, 0.0]])
    np.testing.assert_allclose(g.boxes_center_distance(a, b), [[13.0, 1.0]])
    np.testing.assert_allclose(g.boxes_ground_distance(a, b), [[5.0, 0.0]])
    assert g.boxes_iou3d(np.zeros((0, 7)), b).shape == (0, 2)
    assert g.boxes_giou3d(a, np.zeros((0, 7))).shape == (1, 0)
    with pytest.raises(ValueError, match=r"\(N, 7\)"):
        g.boxes_iou3d(np.zeros((2, 6)), b)


def test_centre_distances_sum_their_squares_as_numpy_einsum_does():
    """The compiled distances are numpy's einsum formula's bit for bit (the reference mode's
    association was reproduced with it: the last bit of a distance can decide a tie); a plain
    x^2 + y^2 + z^2 differs in about a quarter of the pairs."""
    rng = np.random.default_rng(7)
    plain_differs = 0
    for n, m in [(1, 1), (1, 9), (7, 1), (13, 17), (40, 33)]:
        a = rng.normal(size=(n, 7)) * rng.uniform(0.1, 80.0)
        b = rng.normal(size=(m, 7)) * 30.0
        for dims, compiled in ((3, g.boxes_center_distance(a, b)), (2, g.boxes_ground_distance(a, b))):
            d = a[:, None, :dims] - b[None, :, :dims]
            np.testing.assert_array_equal(compiled, np.sqrt(np.einsum("nmk,nmk->nm", d, d)))
            if dims == 3:
                plain_differs += int(np.sum(np.sqrt((d[..., 0] ** 2 + d[..., 1] ** 2) + d[..., 2] ** 2) != compiled))
    assert plain_differs > 0  # the order matters: the comparison above can fail


def test_image_box_overlaps():
    a = np.array([[0, 0, 10, 10]])
    b = np.array([[5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 5, 5]])
    np.testing.assert_allclose(g.image_boxes_iou(a, b), [[50 / 150, 0.0, 25 / 100]])
    np.testing.assert_allclose(g.image_boxes_overlap_of_first(a, b), [[0.5, 0.0, 0.25]])


PAIRWISE = {
    "iou_bev": g.boxes_iou_bev,
    "giou_bev": g.boxes_giou_bev,
    "iou_3d": g.boxes_iou3d,
    "giou_3d": g.boxes_giou3d,
    "image_iou": g.image_boxes_iou,
    "image_overlap_of_first": g.image_boxes_overlap_of_first,
}


def random_image_boxes(rng, n):
    x1, y1 = rng.uniform(0, 1000, n), rng.uniform(0, 300, n)
    out = np.round(np.column_stack([x1, y1, x1 + rng.uniform(0, 200, n), y1 + rng.uniform(0, 100, n)]))
    out[: n // 4, 2] = out[: n // 4, 0]  # no width: no area, and edges that touch
    return out


@pytest.mark.parametrize("kind", g.OVERLAP_KINDS)
def test_blockwise_overlaps_are_the_pairwise_functions_of_each_block_bit_for_bit(kind):
    """The evaluator computes a batch's same-frame overlaps in one compiled call: per block, the
    same values as the pairwise function of that block (identical boxes, touching and empty image
    boxes included), in block order, row-major."""
    rng = np.random.default_rng(7)
    for _ in range(100):
        na = rng.integers(1, 6, rng.integers(1, 6))
        nb = rng.integers(1, 6, len(na))
        a1, b1 = np.cumsum(na), np.cumsum(nb)
        a0, b0 = a1 - na, b1 - nb
        make = random_image_boxes if kind.startswith("image") else random_boxes
        a, b = make(rng, a1[-1]), make(rng, b1[-1])
        b[0] = a[0] if a.shape[1] == 7 else b[0]  # a pair of identical boxes
        with np.errstate(invalid="ignore", divide="ignore"):
            want = np.concatenate([PAIRWISE[kind](a[s:e], b[u:w]).ravel() for s, e, u, w in zip(a0, a1, b0, b1)])
        got = g.blockwise_overlaps(a, b, a0, a1, b0, b1, kind)
        assert got.view(np.int64).tolist() == want.view(np.int64).tolist()


def test_apart_bound_by_hand():
    """Two unit cubes 3 m apart along x: apart (their circumscribed circles, radius 0.71 m, do not
    meet), so both IoUs are 0 and the GIoUs U / C - 1 = 2 / 4 - 1 = -0.5 (the hull is 4 x 1 m,
    1 m high); the bound takes the larger of the stadium of the inscribed circles, pi / 4 + 3 m^2,
    and the footprints with the strip between the circles, 2 + (3 - 2 * 0.71) m^2."""
    a = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0])
    b = np.array([3.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0])
    bound = 2 / max(np.pi / 4 + 3, 2 + 3 - np.sqrt(2)) - 1  # -0.4716 (the stadium)
    assert [g.apart_bound(a, b, kind) for kind in range(4)] == pytest.approx([0.0, bound, 0.0, bound], abs=1e-15)
    assert g.boxes_giou_bev(a[None], b[None])[0, 0] == pytest.approx(-0.5)
    assert g.boxes_giou3d(a[None], b[None])[0, 0] == pytest.approx(-0.5)
    long_a, long_b = a * [1, 1, 1, 4, 1, 1, 1], b * [2, 1, 1, 4, 1, 1, 1]  # 4 x 1 m, 6 m apart, end to end
    strip = 8 / (8 + (6 - np.sqrt(17))) - 1  # -0.19 (the stadium's, pi / 4 + 6 m^2, would give +0.18)
    assert g.apart_bound(long_a, long_b, 1) == pytest.approx(strip, abs=1e-15)
    assert g.boxes_giou_bev(long_a[None], long_b[None])[0, 0] == pytest.approx(8 / 10 - 1)
    b[0] = 1.4  # the circles meet: no bound
    assert all(g.apart_bound(a, b, kind) == np.inf for kind in range(4))
    b[0], b[5] = 3.0, 0.0  # a flat box: no bound either
    assert g.apart_bound(a, b, 3) == np.inf


@pytest.mark.parametrize("kind", range(4))
def test_a_floor_changes_only_pairs_below_it_into_their_bound(kind):
    """overlap_matrix with a floor (the tracker's gated association) skips only pairs whose bound
    proves them below it: every such pair is below the floor either way, the bound is at least
    the exact value, every other pair is exact bit for bit, and most far pairs are skipped."""
    rng = np.random.default_rng(kind)
    a, b = random_boxes(rng, 60, spread=25.0), random_boxes(rng, 50, spread=25.0)
    exact = g.overlap_matrix(a, b, kind)
    for floor in (-0.8, -0.6, -0.2, 0.01, 0.3):
        floored = g.overlap_matrix(a, b, kind, floor)
        bounds = np.array([[g.apart_bound(x, y, kind) for y in b] for x in a])
        skipped = bounds < floor - g.SKIP_MARGIN
        assert np.array_equal(floored[~skipped], exact[~skipped])
        assert np.array_equal(floored[skipped], bounds[skipped])
        assert (exact[skipped] < floor).all() and (bounds[skipped] >= exact[skipped]).all()
        assert (exact[np.isfinite(bounds)] <= bounds[np.isfinite(bounds)] + 1e-12).all()
        if floor > -0.6 and (kind in (1, 3) or floor > 0):
            assert skipped.mean() > 0.5, floor  # boxes 25 m around: most pairs are far apart
