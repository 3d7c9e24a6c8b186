"""Oriented 3D boxes and their pairwise overlaps.

A box is a row `x y z l w h yaw` in a z-up frame: (x, y, z) the geometric centre, l along the
heading, w across it, h vertical, yaw the heading about z (0 = along x). Boxes are upright
(no roll/pitch), which is what LiDAR detectors and AB3DMOT assume.

Every pairwise function takes boxes (N, 7) and (M, 7) and returns an (N, M) float64 matrix in
one call. The kernels are compiled with numba (cached on disk after the first use): the
footprint intersection is an exact convex polygon clip (Sutherland-Hodgman) and the GIoU hull
an exact convex hull (monotone chain), so results agree with a general polygon library to
rounding error.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

BOX_COLUMNS = ("x", "y", "z", "l", "w", "h", "yaw")


def as_boxes(boxes) -> np.ndarray:
    arr = np.ascontiguousarray(boxes, dtype=np.float64)
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, 7)
    if arr.ndim != 2 or arr.shape[1] != 7:
        raise ValueError(f"boxes must have shape (N, 7) [{' '.join(BOX_COLUMNS)}], got {arr.shape}")
    return arr


def box_corners_bev(boxes) -> np.ndarray:
    """Footprint corners (N, 4, 2), counter-clockwise seen from above."""
    b = as_boxes(boxes)
    c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
    dx = np.array([0.5, -0.5, -0.5, 0.5])[None, :] * b[:, 3:4]
    dy = np.array([0.5, 0.5, -0.5, -0.5])[None, :] * b[:, 4:5]
    x = b[:, 0:1] + c[:, None] * dx - s[:, None] * dy
    y = b[:, 1:2] + s[:, None] * dx + c[:, None] * dy
    return np.stack([x, y], axis=-1)


def box_corners(boxes) -> np.ndarray:
    """All 8 corners (N, 8, 3): the footprint at the bottom (0-3), then at the top (4-7)."""
    b = as_boxes(boxes)
    bev = box_corners_bev(b)
    bottom = (b[:, 2] - b[:, 5] / 2.0)[:, None, None]
    top = (b[:, 2] + b[:, 5] / 2.0)[:, None, None]
    lower = np.concatenate([bev, np.broadcast_to(bottom, (len(b), 4, 1))], axis=2)
    upper = np.concatenate([bev, np.broadcast_to(top, (len(b), 4, 1))], axis=2)
    return np.concatenate([lower, upper], axis=1)


# ---------------------------------------------------------------------------------------------
# compiled kernels


@njit(cache=True, inline="always")
def _corners(box, out):
    c = math.cos(box[6])
    s = math.sin(box[6])
    hl = box[3] * 0.5
    hw = box[4] * 0.5
    dxs = (hl, -hl, -hl, hl)
    dys = (hw, hw, -hw, -hw)
    for k in range(4):
        out[k, 0] = box[0] + c * dxs[k] - s * dys[k]
        out[k, 1] = box[1] + s * dxs[k] + c * dys[k]


@njit(cache=True)
def _polygon_area(poly, n):
    area = 0.0
    for i in range(n):
        j = (i + 1) % n
        area += poly[i, 0] * poly[j, 1] - poly[j, 0] * poly[i, 1]
    return 0.5 * abs(area)


@njit(cache=True)
def _intersection_area(pa, pb, buf_in, buf_out):
    """Area of the intersection of two convex CCW quadrilaterals (Sutherland-Hodgman)."""
    n = 4
    for k in range(4):
        buf_in[k, 0] = pa[k, 0]
        buf_in[k, 1] = pa[k, 1]
    for e in range(4):
        ax, ay = pb[e, 0], pb[e, 1]
        bx, by = pb[(e + 1) % 4, 0], pb[(e + 1) % 4, 1]
        ex, ey = bx - ax, by - ay
        m = 0
        for i in range(n):
            px, py = buf_in[i, 0], buf_in[i, 1]
            qx, qy = buf_in[(i + 1) % n, 0], buf_in[(i + 1) % n, 1]
            sp = ex * (py - ay) - ey * (px - ax)
            sq = ex * (qy - ay) - ey * (qx - ax)
            if sp >= 0.0:
                buf_out[m, 0] = px
                buf_out[m, 1] = py
                m += 1
                if sq < 0.0:
                    t = sp / (sp - sq)
                    buf_out[m, 0] = px + t * (qx - px)
                    buf_out[m, 1] = py + t * (qy - py)
                    m += 1
            elif sq >= 0.0:
                t = sp / (sp - sq)
                buf_out[m, 0] = px + t * (qx - px)
                buf_out[m, 1] = py + t * (qy - py)
                m += 1
        n = m
        if n < 3:
            return 0.0
        for i in range(n):
            buf_in[i, 0] = buf_out[i, 0]
            buf_in[i, 1] = buf_out[i, 1]
    return _polygon_area(buf_in, n)


@njit(cache=True)
def _cross(o, a, b):
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


@njit(cache=True)
def _hull_area(pa, pb, pts, hull):
    """Area of the convex hull of the 8 corners of two footprints (Andrew's monotone chain)."""
    for k in range(4):
        pts[k, 0], pts[k, 1] = pa[k, 0], pa[k, 1]
        pts[k + 4, 0], pts[k + 4, 1] = pb[k, 0], pb[k, 1]
    # insertion sort by (x, y): 8 points
    for i in range(1, 8):
        x, y = pts[i, 0], pts[i, 1]
        j = i - 1
        while j >= 0 and (pts[j, 0] > x or (pts[j, 0] == x and pts[j, 1] > y)):
            pts[j + 1, 0], pts[j + 1, 1] = pts[j, 0], pts[j, 1]
            j -= 1
        pts[j + 1, 0], pts[j + 1, 1] = x, y
    k = 0
    for i in range(8):
        while k >= 2 and _cross(hull[k - 2], hull[k - 1], pts[i]) <= 0.0:
            k -= 1
        hull[k, 0], hull[k, 1] = pts[i, 0], pts[i, 1]
        k += 1
    lower = k + 1
    for i in range(6, -1, -1):
        while k >= lower and _cross(hull[k - 2], hull[k - 1], pts[i]) <= 0.0:
            k -= 1
        hull[k, 0], hull[k, 1] = pts[i, 0], pts[i, 1]
        k += 1
    return _polygon_area(hull, k - 1)


# the kinds of `blockwise_overlaps`: the box kinds of `overlap_matrix`, then those of image boxes
OVERLAP_KINDS = ("iou_bev", "giou_bev", "iou_3d", "giou_3d", "image_iou", "image_overlap_of_first")
BOX_OVERLAP_KINDS = OVERLAP_KINDS[:4]


# how far below the floor a pair's bound must be for overlap_matrix to skip the pair: far beyond
# the rounding of the exact value (~1e-15), which must be below the floor too
SKIP_MARGIN = 1e-6


@njit(cache=True)
def apart_bound(a, b, kind):
    """An upper bound of the `kind` overlap of boxes a and b when their footprints are apart (their
    circumscribed circles, radii R_a and R_b, do not meet), else +inf (none). Apart, the
    intersection is empty: the IoUs are 0 and a GIoU is U / C - 1, with U the boxes' area (volume)
    and C their convex hull's area (times the union's height). The hull holds the hull of the
    footprints' inscribed circles of the smaller radius r, a stadium of area pi r^2 + 2 r d (d the
    centres' distance), and so also both footprints and the stadium's strip between the
    circumscribed circles, which meets neither: C >= max(stadium, U_bev + 2 r (d - R_a - R_b))."""
    if not min(a[3], a[4], a[5], b[3], b[4], b[5]) > 0.0:  # also NaN: no bound
        return math.inf
    dx, dy = a[0] - b[0], a[1] - b[1]
    d = math.sqrt(dx * dx + dy * dy)  # not math.hypot: a libm call, 20 ns against 3
    gap = d - 0.5 * (math.sqrt(a[3] * a[3] + a[4] * a[4]) + math.sqrt(b[3] * b[3] + b[4] * b[4]))
    if not gap > 0.0:
        return math.inf
    if kind == 0 or kind == 2:
        return 0.0
    r = 0.5 * min(a[3], a[4], b[3], b[4])
    area = a[3] * a[4] + b[3] * b[4]
    hull = max(math.pi * r * r + 2.0 * r * d, area + 2.0 * r * gap)
    if kind == 1:
        return area / hull - 1.0
    height = max(a[2] + 0.5 * a[5], b[2] + 0.5 * b[5]) - min(a[2] - 0.5 * a[5], b[2] - 0.5 * b[5])
    return (a[3] * a[4] * a[5] + b[3] * b[4] * b[5]) / (hull * height) - 1.0


@njit(cache=True)
def overlap_matrix(a, b, kind, floor=-math.inf):
    """The compiled pairwise overlaps (N, M) of boxes a and b; `kind` the index of iou_bev, giou_bev,
    iou_3d or giou_3d in BOX_OVERLAP_KINDS (callable from other compiled code: the tracker's frame).
    With a `floor`, a pair whose overlap is provably below it (`apart_bound` at least SKIP_MARGIN
    below it) is not computed: it holds that bound instead, for a caller to whom every value below
    the floor is the same (the default mode's gated association: a pair below its threshold is
    forbidden, whatever its value). Most pairs of a frame are far apart, and a GIoU's hull is the
    costliest part of it."""
    n, m = a.shape[0], b.shape[0]
    skip_below = floor - SKIP_MARGIN
    out = np.empty((n, m))
    ca = np.empty((n, 4, 2))
    cb = np.empty((m, 4, 2))
    for i in range(n):
        _corners(a[i], ca[i])
    for j in range(m):
        _corners(b[j], cb[j])
    buf_in = np.empty((16, 2))
    buf_out = np.empty((16, 2))
    pts = np.empty((8, 2))
    hull = np.empty((17, 2))
    for i in range(n):
        area_a = a[i, 3] * a[i, 4]
        za0, za1 = a[i, 2] - a[i, 5] * 0.5, a[i, 2] + a[i, 5] * 0.5
        for j in range(m):
            if skip_below > -math.inf:
                bound = apart_bound(a[i], b[j], kind)
                if bound < skip_below:
                    out[i, j] = bound
                    continue
            area_b = b[j, 3] * b[j, 4]
            inter = _intersection_area(ca[i], cb[j], buf_in, buf_out)
            if kind <= 1:
                union = area_a + area_b - inter
                iou = inter / union
                if kind == 0:
                    out[i, j] = iou
                else:
                    hull_area = _hull_area(ca[i], cb[j], pts, hull)
                    out[i, j] = iou - (hull_area - union) / hull_area
            else:
                zb0, zb1 = b[j, 2] - b[j, 5] * 0.5, b[j, 2] + b[j, 5] * 0.5
                overlap_h = max(0.0, min(za1, zb1) - max(za0, zb0))
                inter3 = inter * overlap_h
                union3 = area_a * a[i, 5] + area_b * b[j, 5] - inter3
                iou = inter3 / union3
                if kind == 2:
                    out[i, j] = iou
                else:
                    union_h = max(za1, zb1) - min(za0, zb0)
                    hull3 = _hull_area(ca[i], cb[j], pts, hull) * union_h
                    out[i, j] = iou - (hull3 - union3) / hull3
    return out


def _pairwise(a, b, kind: int) -> np.ndarray:
    a, b = as_boxes(a), as_boxes(b)
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    return overlap_matrix(a, b, kind)


def boxes_iou_bev(a, b) -> np.ndarray:
    """Bird's-eye-view IoU of the footprints (N, M)."""
    return _pairwise(a, b, 0)


def boxes_giou_bev(a, b) -> np.ndarray:
    """Bird's-eye-view GIoU: IoU - (hull - union) / hull of the footprints."""
    return _pairwise(a, b, 1)


def boxes_iou3d(a, b) -> np.ndarray:
    """3D IoU of upright boxes: footprint intersection x vertical overlap over the volume union."""
    return _pairwise(a, b, 2)


def boxes_giou3d(a, b) -> np.ndarray:
    """3D GIoU: IoU - (C - U) / C with C = footprint hull area x union of the height ranges."""
    return _pairwise(a, b, 3)


def boxes_center_distance(a, b) -> np.ndarray:
    """Euclidean distance between box centres (N, M)."""
    return centre_distance_matrix(as_boxes(a), as_boxes(b), False)


def boxes_ground_distance(a, b) -> np.ndarray:
    """Distance between box centres on the ground plane (x, y) (N, M)."""
    return centre_distance_matrix(as_boxes(a), as_boxes(b), True)


@njit(cache=True)
def centre_distance_matrix(a, b, ground):
    """The compiled distances (N, M) between the centres of boxes a and b, on the ground plane
    (x, y) with `ground`, else in 3D (callable from other compiled code: the tracker's frame).
    The squares are summed as numpy's einsum sums them here, x^2 + z^2, then + y^2 (the last bit
    of a distance can decide a tie of the reference mode's association; tests/test_geometry.py
    compares the two)."""
    n, m = a.shape[0], b.shape[0]
    out = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            dx, dy = a[i, 0] - b[j, 0], a[i, 1] - b[j, 1]
            if ground:
                out[i, j] = math.sqrt(dx * dx + dy * dy)
            else:
                dz = a[i, 2] - b[j, 2]
                out[i, j] = math.sqrt((dx * dx + dz * dz) + dy * dy)
    return out


def image_boxes_iou(a, b) -> np.ndarray:
    """IoU of axis-aligned image boxes `x1 y1 x2 y2` (N, M), as the KITTI devkit computes it."""
    return _image_overlaps(a, b, "image_iou")


def image_boxes_overlap_of_first(a, b) -> np.ndarray:
    """Intersection area over the area of the first box (N, M) — KITTI's DontCare test."""
    return _image_overlaps(a, b, "image_overlap_of_first")


def _image_overlaps(a, b, kind: str) -> np.ndarray:
    """One block of `blockwise_overlaps`: every box of a against every box of b."""
    a = np.ascontiguousarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.ascontiguousarray(b, dtype=np.float64).reshape(-1, 4)
    n, m = len(a), len(b)
    return blockwise_overlaps(a, b, [0], [n], [0], [m], kind).reshape(n, m)


def blockwise_overlaps(a, b, a0, a1, b0, b1, kind: str) -> np.ndarray:
    """For each k, the pairwise `kind` matrix of rows a[a0[k]:a1[k]] and b[b0[k]:b1[k]] (boxes
    (N, 7) for the box kinds: overlap_matrix's values; image boxes (N, 4) for the image kinds: the
    KITTI devkit's arithmetic, x / 0 as numpy divides), raveled row-major and concatenated in k
    order. One compiled call for the blocks of many frames (an evaluation batch)."""
    code = OVERLAP_KINDS.index(kind)
    a = as_boxes(a) if code < 4 else np.ascontiguousarray(a, dtype=np.float64).reshape(-1, 4)
    b = as_boxes(b) if code < 4 else np.ascontiguousarray(b, dtype=np.float64).reshape(-1, 4)
    bounds = [np.ascontiguousarray(x, dtype=np.int64) for x in (a0, a1, b0, b1)]
    return _blockwise_overlaps(a, b, *bounds, code)


@njit(cache=True, error_model="numpy")  # numpy's division: x / 0 is inf or nan, as np.divide gives
def _blockwise_overlaps(a, b, a0, a1, b0, b1, code):
    total = 0
    for k in range(a0.shape[0]):
        total += (a1[k] - a0[k]) * (b1[k] - b0[k])
    out = np.empty(total)
    at = 0
    for k in range(a0.shape[0]):
        if code < 4:
            block = overlap_matrix(a[a0[k] : a1[k]], b[b0[k] : b1[k]], code)
            for v in block.ravel():
                out[at] = v
                at += 1
            continue
        for i in range(a0[k], a1[k]):
            area_a = (a[i, 2] - a[i, 0]) * (a[i, 3] - a[i, 1])
            for j in range(b0[k], b1[k]):
                w = np.minimum(a[i, 2], b[j, 2]) - np.maximum(a[i, 0], b[j, 0])
                h = np.minimum(a[i, 3], b[j, 3]) - np.maximum(a[i, 1], b[j, 1])
                inter = w * h if w > 0 and h > 0 else 0.0
                if inter > 0 and code == 4:
                    out[at] = inter / (area_a + (b[j, 2] - b[j, 0]) * (b[j, 3] - b[j, 1]) - inter)
                elif inter > 0:
                    out[at] = inter / area_a
                else:
                    out[at] = 0.0
                at += 1
    return out


# ---------------------------------------------------------------------------------------------
# boxes in the image

BOX_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]])
NEAR_DEPTH = 0.1  # m: the part of a box nearer to the camera plane than this is cut off before projecting


def project_boxes_to_image(boxes, image_from_ego, image_size=None, near: float = NEAR_DEPTH) -> np.ndarray:
    """2D image boxes `x1 y1 x2 y2` (N, 4) of 3D boxes (N, 7): the bounds of the projected part of
    each box at depth >= `near` (the box is cut at that plane, so a box reaching behind the camera
    still gets the image extent of its visible part), clipped to the pixel centres of an image of
    `image_size` (width, height) — 0..width-1, 0..height-1, as KITTI's boxes are — when given.
    `image_from_ego` is the 3x4 projection of ego-frame points to homogeneous pixels (its third
    row gives the depth). A box with no part in front of the plane or in the image gets 0 0 0 0."""
    b = as_boxes(boxes)
    if len(b) == 0:
        return np.zeros((0, 4))
    p = np.asarray(image_from_ego, dtype=float).reshape(3, 4)
    corners = box_corners(b)
    projected = corners @ p[:, :3].T + p[:, 3]  # (N, 8, 3): u*d, v*d, d (affine in the corner)
    depth = projected[..., 2] - near
    start, end = projected[:, BOX_EDGES[:, 0]], projected[:, BOX_EDGES[:, 1]]
    d0, d1 = depth[:, BOX_EDGES[:, 0]], depth[:, BOX_EDGES[:, 1]]
    crosses = d0 * d1 < 0
    t = np.where(crosses, d0 / np.where(crosses, d0 - d1, 1.0), 0.0)
    cut = start + t[..., None] * (end - start)  # where an edge crosses the plane
    points = np.concatenate([projected, cut], axis=1)
    valid = np.concatenate([depth >= 0, crosses], axis=1)
    d = np.where(valid, points[..., 2], 1.0)
    u, v = points[..., 0] / d, points[..., 1] / d
    out = np.stack(
        [
            np.where(valid, u, np.inf).min(axis=1),
            np.where(valid, v, np.inf).min(axis=1),
            np.where(valid, u, -np.inf).max(axis=1),
            np.where(valid, v, -np.inf).max(axis=1),
        ],
        axis=1,
    )
    visible = valid.any(axis=1)
    if image_size is not None:
        width, height = (float(s) for s in np.asarray(image_size).reshape(2))
        visible &= (out[:, 2] >= 0) & (out[:, 0] <= width - 1) & (out[:, 3] >= 0) & (out[:, 1] <= height - 1)
        out = np.clip(out, 0.0, [width - 1, height - 1, width - 1, height - 1])
    out[~visible] = 0.0
    return out
