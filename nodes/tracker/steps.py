"""Compiled per-frame bookkeeping of the tracker core (nodes/tracker/core.py).

Why: a frame of one category is a few dozen small array operations (split the assignment into
pairs and leftovers, update the matched filters and their counters, choose what to output,
forget the dead). As numpy calls each costs a microsecond or more of Python overhead, which at a
few boxes per frame is most of the tracker's time; here each step is one compiled call over the
track table's columns (views of its record array), and `frame` chains them: a category's whole
frame after the core's checks (predict, measure, the overlap or centre-distance affinity,
associate, advance) is one compiled call, and `stream_frame` runs every category's frame of a
stream in one call (the rows grouped by category, the outputs joined): the node's and `mot3d
track`'s path, since a category's Python around its call cost about as much as the call. The
arithmetic is the one the core had in numpy, operation for operation, but for the Kalman update's
sums (nodes/tracker/kalman.py): the result files are the same, byte for byte (the centre distances
sum their squares in the order numpy's einsum did: `geometry.centre_distance_matrix`). Only the
Mahalanobis affinity stays in numpy (the core's `affinity`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from nodes.tracker import kalman
from nodes.tracker.assignment import min_cost_assignment
from pipeline import geometry
from pipeline.formats import kitti

FORBIDDEN = 1e6  # cost of a gated pair in the default mode's assignment


@njit(cache=True)
def predict(x, P, Q, time_since_update, age):
    """Every track one frame ahead (`kalman.predict`), one more frame since its update, one older."""
    kalman.predict(x, P, Q)
    for t in range(x.shape[0]):
        time_since_update[t] += 1
        age[t] += 1


@njit(cache=True)
def split_assignment(aff, rows, cols, threshold):
    """An assignment's pairs (detection, track) whose affinity reaches `threshold` (same dtype as
    `aff`, so the comparison is the one numpy makes), and the detections left over: first those
    not assigned (ascending), then those whose pair fell below the threshold (in pair order)."""
    n = aff.shape[0]
    assigned = np.zeros(n, np.bool_)
    keep = np.zeros(rows.shape[0], np.bool_)
    n_keep = 0
    for k in range(rows.shape[0]):
        assigned[rows[k]] = True
        if aff[rows[k], cols[k]] >= threshold:
            keep[k] = True
            n_keep += 1
    pairs = np.empty((n_keep, 2), np.int64)
    unmatched = np.empty(n - n_keep, np.int64)
    m = u = 0
    for i in range(n):
        if not assigned[i]:
            unmatched[u] = i
            u += 1
    for k in range(rows.shape[0]):
        if keep[k]:
            pairs[m, 0], pairs[m, 1] = rows[k], cols[k]
            m += 1
        else:
            unmatched[u] = rows[k]
            u += 1
    return pairs, unmatched


@njit(cache=True)
def greedy_pairs(aff, threshold, gated):
    """AB3DMOT's greedy matching: pairs in order of decreasing affinity (equal affinities in row
    order), each detection and track used once; with `gated`, never a pair below `threshold`."""
    n, t = aff.shape
    flat = aff.ravel()
    keys = np.empty(n * t)
    for k in range(n * t):
        keys[k] = -flat[k] if not gated or flat[k] >= threshold else np.inf
    det_used = np.zeros(n, np.bool_)
    trk_used = np.zeros(t, np.bool_)
    rows = np.empty(min(n, t), np.int64)
    cols = np.empty(min(n, t), np.int64)
    m = 0
    for k in np.argsort(keys, kind="mergesort"):
        if m == min(n, t) or keys[k] == np.inf:
            break
        d, j = k // t, k % t
        if not det_used[d] and not trk_used[j]:
            det_used[d] = trk_used[j] = True
            rows[m], cols[m] = d, j
            m += 1
    return rows[:m], cols[:m]


@njit(cache=True)
def associate(aff, threshold, greedy, gated):
    """Match the detections (rows) of an affinity matrix to the tracks (columns): greedily or by a
    minimum-cost assignment of the negated affinities; with `gated` (the default mode) pairs below
    `threshold` are forbidden before matching, else (AB3DMOT) dropped after it. Returns the pairs
    that reach `threshold` and the detections left over (`split_assignment`)."""
    if greedy:
        rows, cols = greedy_pairs(aff, threshold, gated)
    else:
        n, t = aff.shape
        cost = np.empty((n, t))
        for i in range(n):
            for j in range(t):
                cost[i, j] = -aff[i, j] if not gated or aff[i, j] >= threshold else FORBIDDEN
        rows, cols = min_cost_assignment(cost)
    return split_assignment(aff, rows, cols, threshold)


@njit(cache=True)
def _softplus(v):
    return np.logaddexp(0.0, v)


@njit(cache=True)
def correct(
    x, P, time_since_update, hits, confirmed, score, confidence, extras,
    pairs, det_meas, det_scores, det_extras, R, turn_detection, min_hits, fuse_confidence,
):  # fmt: skip
    """The matched tracks' filters updated with their detections (`kalman.update`), and their
    counters, last score, confidence (log-odds, fused with the detection's score as independent
    evidence when `fuse_confidence`) and extras taken from the detection."""
    rows = np.ascontiguousarray(pairs[:, 1])
    meas = np.empty((pairs.shape[0], det_meas.shape[1]))
    for m in range(pairs.shape[0]):
        meas[m] = det_meas[pairs[m, 0]]
    kalman.update(x, P, rows, meas, R, turn_detection)
    for m in range(pairs.shape[0]):
        d, t = pairs[m, 0], pairs[m, 1]
        time_since_update[t] = 0
        hits[t] += 1
        confirmed[t] |= hits[t] >= min_hits
        score[t] = det_scores[d]
        if fuse_confidence:
            evidence = _softplus(confidence[t]) + _softplus(det_scores[d])
            confidence[t] = evidence + math.log(-math.expm1(-evidence))
        extras[t] = det_extras[d]


@njit(cache=True)
def append_births(
    tracks, P, extras, births, det_meas, det_scores, det_extras, first_id, confirm_at_birth, birth_score, P0
):
    """The track table, covariances and extras with a new track appended for each detection row of
    `births`: state its measurement (velocity 0), one hit, ids from `first_id` on, score and
    confidence the detection's score, its extras; confirmed when `confirm_at_birth` or its score
    reaches `birth_score` (NaN: never)."""
    n, k = tracks.shape[0], births.shape[0]
    out = np.empty(n + k, tracks.dtype)
    out_P = np.empty((n + k, P.shape[1], P.shape[2]))
    out_extras = np.empty((n + k, extras.shape[1]))
    out[:n] = tracks
    out_P[:n] = P
    out_extras[:n] = extras
    for i in range(k):
        d = births[i]
        r = out[n + i]
        r["x"][:] = 0.0
        r["x"][: det_meas.shape[1]] = det_meas[d]
        r["id"] = first_id + i
        r["hits"] = 1
        r["time_since_update"] = 0
        r["age"] = 0
        r["confirmed"] = confirm_at_birth or det_scores[d] >= birth_score
        r["score"] = det_scores[d]
        r["confidence"] = det_scores[d]
        out_extras[n + i] = det_extras[d]
        out_P[n + i] = P0
    return out, out_P, out_extras


@njit(cache=True)
def output_and_prune(tracks, P, extras, decay, early, max_age, coasted):
    """Lower the confidence of the tracks not updated this frame by `decay`; return the tracks to
    output and their extras, newest first (alive, confirmed or `early` (the first frames), updated
    this frame unless `coasted`), and the table, covariances and extras of those alive (younger
    than `max_age` frames since their update)."""
    n = tracks.shape[0]
    shown = np.empty(n, np.int64)
    alive = np.empty(n, np.int64)
    k = a = 0
    for t in range(n):
        since = tracks[t]["time_since_update"]
        if since > 0:
            tracks[t]["confidence"] -= decay
        if since < max_age:
            alive[a] = t
            a += 1
    for t in range(n - 1, -1, -1):
        since = tracks[t]["time_since_update"]
        if since < max_age and (tracks[t]["confirmed"] or early) and (coasted or since == 0):
            shown[k] = t
            k += 1
    out = np.empty(k, tracks.dtype)
    out_extras = np.empty((k, extras.shape[1]))
    for i in range(k):
        out[i] = tracks[shown[i]]
        out_extras[i] = extras[shown[i]]
    if a == n:
        return out, out_extras, tracks, P, extras
    kept = np.empty(a, tracks.dtype)
    kept_P = np.empty((a, P.shape[1], P.shape[2]))
    kept_extras = np.empty((a, extras.shape[1]))
    for i in range(a):
        kept[i] = tracks[alive[i]]
        kept_P[i] = P[alive[i]]
        kept_extras[i] = extras[alive[i]]
    return out, out_extras, kept, kept_P, kept_extras


@njit(cache=True)
def advance(tracks, P, extras, pairs, births, det_meas, det_scores, det_extras, R, P0, first_id, early, rules):
    """The rest of a frame after the association, in AB3DMOT's order: the matched tracks corrected
    (`correct`), a track born for each of `births` (detection rows; ids from `first_id`), the
    confidence decayed, the output chosen (`early`: the first frames, shown unconfirmed) and the
    dead forgotten (`output_and_prune`). `rules`, the tracker's constants: (turn_detection,
    min_hits, fuse_confidence, confirm_at_birth, birth_score, decay, max_age, output_coasted).
    Returns (output tracks newest first, their extras, table, covariances, extras)."""
    turn_detection, min_hits, fuse_confidence, confirm_at_birth, birth_score, decay, max_age, coasted = rules
    if pairs.shape[0]:
        correct(
            tracks["x"], P, tracks["time_since_update"], tracks["hits"], tracks["confirmed"], tracks["score"],
            tracks["confidence"], extras, pairs, det_meas, det_scores, det_extras, R, turn_detection,
            min_hits, fuse_confidence,
        )  # fmt: skip
    if births.shape[0]:
        tracks, P, extras = append_births(
            tracks, P, extras, births, det_meas, det_scores, det_extras, first_id, confirm_at_birth, birth_score, P0
        )
    return output_and_prune(tracks, P, extras, decay, early, max_age, coasted)


# `frame`'s metrics, by their index: the geometry overlaps, then the centre distances (the affinity
# is the negated distance); GIVEN_AFFINITY when the caller computed the affinity (m_dis)
METRICS = geometry.BOX_OVERLAP_KINDS + ("dist_3d", "dist_2d")
_DIST_3D = METRICS.index("dist_3d")
GIVEN_AFFINITY = -1


kitti_heading = njit(cache=True)(kitti.kitti_heading)  # the reference mode's heading of an ego yaw


@njit(cache=True)
def state_boxes(x, kitti):
    """Box rows of state rows (`kalman.boxes_from_states`), the heading as KITTI's ry with `kitti`."""
    boxes = kalman.boxes_from_states(x)
    if kitti:
        for i in range(boxes.shape[0]):
            boxes[i, 6] = kitti_heading(boxes[i, 6])
    return boxes


@njit(cache=True)
def match(aff, threshold, greedy, gated):
    """`associate`, also for an affinity without rows or columns (then every row is left over)."""
    if aff.shape[0] == 0 or aff.shape[1] == 0:
        return np.zeros((0, 2), np.int64), np.arange(aff.shape[0])
    return associate(aff, threshold, greedy, gated)


@njit(cache=True)
def two_stage(aff, threshold, greedy, gated, scores, low):
    """The association of an affinity matrix: pairs (detection, track) and the detections that
    start tracks. With `low` (NaN: one stage, every detection) the detections scoring below it
    are matched after the others, only to the tracks those left free, and never start a track."""
    if np.isnan(low):
        return match(aff, threshold, greedy, gated)
    confident = np.flatnonzero(scores >= low)
    weak = np.flatnonzero(scores < low)
    pairs, unmatched = match(aff[confident], threshold, greedy, gated)
    used = np.zeros(aff.shape[1], np.bool_)
    for m in range(pairs.shape[0]):
        pairs[m, 0] = confident[pairs[m, 0]]
        used[pairs[m, 1]] = True
    free = np.flatnonzero(~used)
    if weak.shape[0] and free.shape[0]:
        sub = np.empty((weak.shape[0], free.shape[0]), aff.dtype)
        for i in range(weak.shape[0]):
            for j in range(free.shape[0]):
                sub[i, j] = aff[weak[i], free[j]]
        second, _ = match(sub, threshold, greedy, gated)
        both = np.empty((pairs.shape[0] + second.shape[0], 2), np.int64)
        both[: pairs.shape[0]] = pairs
        for m in range(second.shape[0]):
            both[pairs.shape[0] + m, 0] = weak[second[m, 0]]
            both[pairs.shape[0] + m, 1] = free[second[m, 1]]
        pairs = both
    return pairs, confident[unmatched]


@njit(cache=True)
def frame(
    tracks, P, extras, predict_first, det_boxes, det_scores, det_extras, det_kitti_ry, kitti_ry_given,
    given_affinity, first_id, early, constants,
):  # fmt: skip
    """One frame of one category in one compiled call (the core's `Tracker.update` after its
    checks, ego compensation and, for m_dis, affinity): predict (`predict_first`),
    measure the detections (KITTI headings with `kitti`: `det_kitti_ry` as given, else derived),
    associate (`metric` the index in METRICS of an overlap or a distance of the detections' and the
    tracks' boxes, or GIVEN_AFFINITY; in float32 with `float32_affinity`, as AB3DMOT; `two_stage` with `low`), then
    `advance`. `constants`, the tracker's (one tuple, built once: `Tracker.__init__`): (Q, metric,
    threshold, greedy, gated, float32_affinity, kitti, low, R, P0, rules, coast_penalty, scored:
    the confidence as the score). Returns (the output tracks' columns: ids, velocities, hits, time since
    update, age, heading (the state's, KITTI's ry with `kitti`), boxes, scores, extras; then the
    table, covariances and extras kept, and the number of tracks born)."""
    Q, metric, threshold, greedy, gated, float32_affinity, kitti, low, R, P0, rules, coast_penalty, scored = constants
    if predict_first and tracks.shape[0]:
        predict(tracks["x"], P, Q, tracks["time_since_update"], tracks["age"])
    n = det_boxes.shape[0]
    meas = kalman.measurements_from_boxes(det_boxes)
    if kitti:
        for i in range(n):
            meas[i, 3] = det_kitti_ry[i] if kitti_ry_given else kitti_heading(meas[i, 3])
    if n == 0:
        pairs, births = np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    elif tracks.shape[0] == 0:
        pairs = np.zeros((0, 2), np.int64)
        births = np.arange(n) if np.isnan(low) else np.flatnonzero(det_scores >= low)
    else:
        if metric == GIVEN_AFFINITY:
            aff = given_affinity
        elif metric >= _DIST_3D:
            aff = -geometry.centre_distance_matrix(det_boxes, state_boxes(tracks["x"], kitti), metric > _DIST_3D)
        else:
            floor = threshold if gated else -math.inf  # gated, every pair below the threshold is forbidden alike
            aff = geometry.overlap_matrix(det_boxes, state_boxes(tracks["x"], kitti), metric, floor)
        if float32_affinity:
            pairs, births = two_stage(aff.astype(np.float32), np.float32(threshold), greedy, gated, det_scores, low)
        else:
            pairs, births = two_stage(aff, threshold, greedy, gated, det_scores, low)
    out, out_extras, kept, kept_P, kept_extras = advance(
        tracks, P, extras, pairs, births, meas, det_scores, det_extras, R, P0, first_id, early, rules
    )
    k = out.shape[0]
    ids, hits, since, age = np.empty(k, np.int64), np.empty(k, np.int64), np.empty(k, np.int64), np.empty(k, np.int64)
    velocities, heading, scores = np.empty((k, 3)), np.empty(k), np.empty(k)
    for t in range(k):
        row = out[t]
        ids[t], hits[t], since[t], age[t] = row["id"], row["hits"], row["time_since_update"], row["age"]
        velocities[t] = row["x"][7:]
        heading[t] = row["x"][3]
        if scored:
            scores[t] = row["confidence"]
        else:
            scores[t] = row["score"] - coast_penalty * row["time_since_update"]
    columns = (ids, velocities, hits, since, age, heading, state_boxes(out["x"], kitti), scores, out_extras)
    return columns, kept, kept_P, kept_extras, births.shape[0]


@njit(cache=True)
def group_rows(category, n_categories):
    """The rows of a frame in category order, each category's in their own order (a stable
    counting sort; `category` the rows' indices, `n_categories` for a row tracked by none), and
    where each category's rows start (n_categories + 2 offsets)."""
    starts = np.zeros(n_categories + 2, np.int64)
    for i in range(category.shape[0]):
        if not 0 <= category[i] <= n_categories:
            raise ValueError("a detection's category index is out of range")
        starts[category[i] + 1] += 1
    for k in range(n_categories + 1):
        starts[k + 1] += starts[k]
    order = np.empty(category.shape[0], np.int64)
    fill = starts[:-1].copy()
    for i in range(category.shape[0]):
        order[fill[category[i]]] = i
        fill[category[i]] += 1
    return order, starts


@njit(cache=True)
def _rows(values, order, start, end):
    out = np.empty((end - start,) + values.shape[1:], values.dtype)
    for j in range(end - start):
        out[j] = values[order[start + j]]
    return out


@njit(cache=True)
def stream_frame(
    tracks, P, extras, predict_first, det_boxes, det_scores, det_extras, det_category, det_kitti_ry,
    kitti_ry_given, first_id, early, constants,
):  # fmt: skip
    """One frame of every category of a stream in one compiled call (`StreamTracker.update_rows`):
    the frame's rows grouped by category (`det_category`, `group_rows`), each category's `frame`
    in turn (its ids after the previous category's births), and their outputs joined in category
    order. `tracks`, `P`, `extras`, `predict_first`, `early` and `constants` are tuples of the
    categories' own (`frame`'s arguments). Returns (the output columns as `frame`'s, all
    categories', and each output row's category; the tables, covariances and extras kept, all
    categories' in turn, and how many rows of them each category has; the tracks born)."""
    n_cat = len(tracks)
    order, starts = group_rows(det_category, n_cat)
    results = []
    no_affinity = np.zeros((0, 0))  # every metric here is frame's own (not m_dis)
    next_id = first_id
    n_out = n_kept = 0
    for k in range(n_cat):
        a, b = starts[k], starts[k + 1]
        ry = _rows(det_kitti_ry, order, a, b) if kitti_ry_given else det_kitti_ry
        result = frame(
            tracks[k], P[k], extras[k], predict_first[k], _rows(det_boxes, order, a, b), _rows(det_scores, order, a, b),
            _rows(det_extras, order, a, b), ry, kitti_ry_given, no_affinity, next_id, early[k], constants[k],
        )  # fmt: skip
        results.append(result)
        next_id += result[4]
        n_out += result[0][0].shape[0]
        n_kept += result[1].shape[0]
    n_extra = det_extras.shape[1]
    ids, hits = np.empty(n_out, np.int64), np.empty(n_out, np.int64)
    since, age = np.empty(n_out, np.int64), np.empty(n_out, np.int64)
    velocities, heading, boxes, scores = np.empty((n_out, 3)), np.empty(n_out), np.empty((n_out, 7)), np.empty(n_out)
    out_extras, out_category = np.empty((n_out, n_extra)), np.empty(n_out, np.int64)
    kept = np.empty(n_kept, tracks[0].dtype)
    kept_P = np.empty((n_kept, P[0].shape[1], P[0].shape[2]))
    kept_extras = np.empty((n_kept, n_extra))
    kept_counts = np.empty(n_cat, np.int64)
    o = q = 0
    for k in range(n_cat):
        columns, table, table_P, table_extras, _ = results[k]
        c_ids, c_velocities, c_hits, c_since, c_age, c_heading, c_boxes, c_scores, c_extras = columns
        for t in range(c_ids.shape[0]):
            ids[o], hits[o], since[o], age[o] = c_ids[t], c_hits[t], c_since[t], c_age[t]
            velocities[o], heading[o], boxes[o], scores[o] = c_velocities[t], c_heading[t], c_boxes[t], c_scores[t]
            out_extras[o], out_category[o] = c_extras[t], k
            o += 1
        for t in range(table.shape[0]):
            kept[q], kept_P[q], kept_extras[q] = table[t], table_P[t], table_extras[t]
            q += 1
        kept_counts[k] = table.shape[0]
    columns = (ids, velocities, hits, since, age, heading, boxes, scores, out_extras)
    return columns, out_category, kept, kept_P, kept_extras, kept_counts, next_id - first_id
