"""The tracking core on small hand-made scenes (ego frame: x forward, y left, z up)."""

from dataclasses import replace

import numpy as np
import pytest

from nodes.tracker.core import POINTRCNN_SETTINGS, FrameDetections, StreamTracker, Tracker, TrackerConfig


def box(x, y, yaw=0.0, z=0.8, l=4.0, w=1.8, h=1.6):
    return [x, y, z, l, w, h, yaw]


def dets(*boxes, scores=None):
    b = np.array(boxes, float).reshape(-1, 7)
    return FrameDetections(b, np.ones(len(b)) if scores is None else np.asarray(scores, float))


def ab3dmot(category, **overrides):
    """AB3DMOT's settings of a class (default mode unless `mode` is given), not the shipped defaults."""
    return replace(POINTRCNN_SETTINGS[category], **overrides)


def point_config(algorithm, mode):
    """Distance affinity (gate 2 m) so that the association cases are easy to construct."""
    return TrackerConfig("Cyclist", "dist_3d", algorithm, -2.0, min_hits=1, max_age=3, mode=mode)


def test_constant_velocity_object_keeps_its_id_and_velocity_converges():
    tracker = Tracker(ab3dmot("Car"))
    ids = set()
    for k in range(30):
        out = tracker.update(dets(box(5.0 + 0.5 * k, 2.0, yaw=0.0)))
        assert len(out) == 1
        ids.add(int(out.ids[0]))
    assert ids == {1}
    np.testing.assert_allclose(out.velocities[0], [0.5, 0.0, 0.0], atol=0.02)
    np.testing.assert_allclose(out.boxes[0], box(5.0 + 0.5 * 29, 2.0), atol=0.02)


def test_min_hits_and_max_age_life_cycle():
    tracker = Tracker(ab3dmot("Car"))  # min_hits 3, max_age 2
    a, b = box(10, 0), box(10, 8)
    shown = []
    for k in range(8):
        boxes = [a] + ([b] if k >= 4 else [])
        shown.append(sorted(tracker.update(dets(*boxes)).ids.tolist()))
    # the first min_hits frames show every track at once; a later track needs 3 hits (frames 4, 5, 6)
    assert shown == [[1], [1], [1], [1], [1], [1], [1, 2], [1, 2]]
    out = tracker.update(dets(b))  # a missed once: output once more, as its prediction
    assert sorted(out.ids.tolist()) == [1, 2] and out.time_since_update[out.ids == 1][0] == 1
    out = tracker.update(dets(b))  # missed twice: deleted (time_since_update reaches max_age)
    assert out.ids.tolist() == [2]
    out = tracker.update(dets(a, b))  # comes back: a new track, not yet confirmed
    assert out.ids.tolist() == [2] and len(tracker.tracks) == 2 and tracker.tracks["id"].tolist() == [2, 3]


def test_orientation_correction_ignores_flipped_detections():
    tracker = Tracker(ab3dmot("Car"))
    for k in range(5):
        tracker.update(dets(box(10 + k, 0, yaw=0.3)))
    out = tracker.update(dets(box(15, 0, yaw=0.3 + np.pi - 0.02)))  # detector flipped the heading
    assert len(out) == 1 and out.ids[0] == 1
    # the track's yaw is turned by pi to meet the detection (a box is symmetric under a half
    # turn) instead of being averaged half-way round to 0.3 + pi/2
    off_axis = (out.boxes[0, 6] - 0.3) % np.pi
    assert min(off_axis, np.pi - off_axis) < 0.03


def test_gating_before_assignment_differs_from_reference():
    """Tracks A=(0,0), B=(2,0). Detection d1 is 0.1 m from A and 1.9 m from B; d2 is 1.9 m
    from A and 2.5 m from B (beyond the 2 m gate). Solving first picks {d1-A, d2-B} (2.6 m in total against
    3.8 m) and then drops d2-B; gating first keeps both pairs."""
    d2 = (0.34, np.sqrt(3.61 - 0.34**2))
    results = {}
    for mode in ("reference", "default"):
        tracker = Tracker(point_config("hungar", mode))
        tracker.update(dets(box(0, 0), box(2, 0)))
        out = tracker.update(dets(box(0.1, 0), box(*d2)))
        results[mode] = {int(i): tuple(np.round(b[:2], 2)) for i, b in zip(out.ids, out.boxes)}
    # reference: A follows d1, B coasts, d2 starts track 3
    assert set(results["reference"]) == {1, 2, 3}
    assert results["reference"][2] == (2.0, 0.0)
    # default: both detections are associated, no new track
    assert set(results["default"]) == {1, 2}


@pytest.mark.parametrize("algorithm, expected", [("greedy", {1: 0.1, 2: -0.36}), ("hungar", {1: -0.36, 2: 0.1})])
def test_greedy_and_hungarian_association(algorithm, expected):
    """A=(0,0), B=(1.1,0); d1 0.1 m from A, 1.0 m from B; d2 0.5 m from A, 1.5 m from B.
    Greedy takes d1-A (closest pair) first, leaving d2-B; Hungarian minimises the total
    (d1-B + d2-A = 1.5 m < 1.6 m)."""
    tracker = Tracker(point_config(algorithm, "reference"))
    tracker.update(dets(box(0, 0), box(1.1, 0)))
    d2 = (-0.359, np.sqrt(0.25 - 0.359**2))
    out = tracker.update(dets(box(0.1, 0), box(*d2)))
    # a second observation of a new track has a gain of ~1 (predicted variance 10 011 vs R = 1)
    got = {int(i): float(b[0]) for i, b in zip(out.ids, out.boxes)}
    assert got == pytest.approx(expected, abs=0.01)


def yaw_pose(x, y, yaw):
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = [x, y]
    return T


def test_default_mode_ego_compensation_keeps_static_objects_static():
    """The ego drives a left curve past a parked car; in the ego frame the car sweeps round.
    With the poses, the filter sees a static object (velocity ~ 0, one id)."""
    world_car = np.array([30.0, 10.0, 0.8])
    results = {}
    for use_poses in (True, False):
        tracker = Tracker(ab3dmot("Car"))
        ids = set()
        for k in range(25):
            pose = yaw_pose(1.2 * k, 0.02 * k * k, 0.04 * k)
            local = np.linalg.solve(pose, np.append(world_car, 1.0))[:3]
            out = tracker.update(dets(box(local[0], local[1], yaw=0.5 - 0.04 * k)), pose if use_poses else None)
            ids.update(out.ids.tolist())
        results[use_poses] = (ids, np.linalg.norm(out.velocities[0]), out.boxes[0])
    ids, speed, final_box = results[True]
    assert ids == {1}
    assert speed < 0.02
    assert final_box[6] == pytest.approx(0.5 - 0.04 * 24, abs=0.01)
    assert results[False][1] > 0.5  # without compensation the parked car appears to move


def test_reference_centre_only_compensation_equals_exact_for_planar_yaw():
    """For poses that only rotate about the vertical axis, R_{k-1} R_k^T = R_k^T R_{k-1}, so the
    reference's centre transform equals the exact one."""
    outs = {}
    for mode in ("reference", "default"):
        tracker = Tracker(ab3dmot("Car", mode=mode))
        tracker.update(dets(box(20, 3)), yaw_pose(0, 0, 0))
        tracker.update(FrameDetections.empty(), yaw_pose(1.0, 0.2, 0.1))
        outs[mode] = tracker.tracks["x"][0, :3].copy()
    np.testing.assert_allclose(outs["reference"], outs["default"], atol=1e-12)


def test_default_mode_rotates_the_covariance():
    tracker = Tracker(ab3dmot("Car"))
    tracker.update(dets(box(20, 3)), np.eye(4))
    tracker.P[0, 0, 0], tracker.P[0, 1, 1] = 9.0, 1.0  # anisotropic position uncertainty
    tracker.update(FrameDetections.empty(), yaw_pose(0, 0, np.pi / 2))
    P = tracker.P[0]
    # prediction adds Q (+1) and the velocity block (10 000 + 0.01) to the position variances, then
    # the 90 deg turn swaps x and y
    assert P[0, 0] == pytest.approx(1.0 + 10000.01 + 1.0) and P[1, 1] == pytest.approx(9.0 + 10000.01 + 1.0)
    np.testing.assert_allclose(P, P.T, atol=1e-9)


def test_stream_tracker_ids_are_unique_across_categories():
    tracker = StreamTracker([ab3dmot(c) for c in ("Car", "Pedestrian")])
    out = tracker.update(
        {"Car": dets(box(10, 0)), "Pedestrian": dets(box(5, 2, l=0.8, w=0.6, h=1.7), box(6, -2, l=0.8, w=0.6, h=1.7))}
    )
    assert out["Car"].ids.tolist() == [1] and sorted(out["Pedestrian"].ids.tolist()) == [2, 3]
    out = tracker.update({"Car": dets(box(10.5, 0))})
    assert out["Car"].ids.tolist() == [1] and len(out["Pedestrian"]) == 2  # pedestrians coast (max_age 4)


def same_tracks(a, b) -> bool:
    """Two TrackSets equal column by column, dtypes too."""
    names = ("ids", "boxes", "velocities", "scores", "extras", "hits", "time_since_update", "age", "kitti_ry")
    pairs = [(getattr(a, n), getattr(b, n)) for n in names]
    return all((x is None and y is None) or (x.dtype == y.dtype and np.array_equal(x, y)) for x, y in pairs)


@pytest.mark.parametrize("cyclist_metric", ["dist_3d", "m_dis"])  # m_dis: each category its own call
def test_a_frame_as_one_table_is_every_categorys_frame_joined(cyclist_metric):
    """update_rows (the node's path: one compiled call for the whole frame, rows in any class order,
    some of no tracked class) gives what update gives per category, joined in category order, with
    each track's category; and the ids are shared across the categories in that order."""
    configs = [
        ab3dmot("Car"),
        ab3dmot("Pedestrian"),
        replace(ab3dmot("Cyclist"), metric=cyclist_metric, threshold=-2.0),
    ]
    per_category = StreamTracker(configs, extra_dim=2)
    one_table = StreamTracker(configs, extra_dim=2)
    rng = np.random.default_rng(3)
    for k in range(8):
        rows = [  # (category index, box); 3: a class nobody tracks
            (1, box(5 + 0.2 * k, 2, l=0.8, w=0.6, h=1.7)),
            (0, box(10 + 0.5 * k, 0)),
            (3, box(20, 4)),
            (2, box(15 - 0.3 * k, -3, l=1.8, w=0.6, h=1.7)),
            (0, box(30 + 0.5 * k, 3)),
        ][: 5 - k % 3]
        category = np.array([c for c, _ in rows])
        table = FrameDetections(
            np.array([b for _, b in rows]), rng.uniform(1, 5, len(rows)), rng.normal(size=(len(rows), 2))
        )
        tracks, track_category = one_table.update_rows(table, category)
        columns = (table.boxes, table.scores, table.extras)
        expected = per_category.update(
            {c.category: FrameDetections(*(column[category == i] for column in columns)) for i, c in enumerate(configs)}
        )
        sets = [expected[c.category] for c in configs]
        assert track_category.tolist() == [i for i, s in enumerate(sets) for _ in range(len(s))]
        joined = {
            n: np.concatenate([getattr(s, n) for s in sets])
            for n in ("ids", "boxes", "scores", "extras", "hits", "age")
        }
        assert all(np.array_equal(getattr(tracks, n), v) for n, v in joined.items()), k
        assert tracks.kitti_ry is None and len(set(tracks.ids.tolist())) == len(tracks) > 0
    assert one_table.ids.next_id == per_category.ids.next_id > 5
    frames = one_table.trackers["Car"].frame_count
    with pytest.raises(ValueError, match="out of range"):
        one_table.update_rows(dets(box(1, 1)), np.array([4]))
    assert one_table.trackers["Car"].frame_count == frames  # a refused frame changes nothing
    with pytest.raises(ValueError, match="category index"):
        one_table.update_rows(dets(box(1, 1)), np.array([0, 1]))


def test_bad_detection_arrays_are_rejected():
    tracker = Tracker(ab3dmot("Car"))
    with pytest.raises(ValueError, match=r"boxes \(N, 7\)"):
        tracker.update(FrameDetections(np.zeros((2, 6)), np.zeros(2)))


def test_coasted_tracks_score_lower_in_default_mode_only():
    scores = {}
    for mode in ("reference", "default"):
        penalty = 2.0 if mode == "default" else 0.0
        tracker = Tracker(ab3dmot("Pedestrian", mode=mode, coast_score_penalty=penalty))  # max_age 4
        tracker.update(dets(box(5, 2, l=0.8, w=0.6, h=1.7), scores=[3.0]))
        scores[mode] = [float(tracker.update(FrameDetections.empty()).scores[0]) for _ in range(3)]
    assert scores["reference"] == [3.0, 3.0, 3.0]  # AB3DMOT repeats the last detection's score
    assert scores["default"] == [1.0, -1.0, -3.0]


def test_two_stage_association_low_scores_only_continue_tracks():
    """Track 1 at (10, 0). Next frame: a low-score detection beside it and another far away.
    Two-stage: the first continues track 1, the second is dropped; one stage: it starts track 2."""
    counts = {}
    for low in (None, 0.0):
        tracker = Tracker(ab3dmot("Car", low_score_threshold=low, min_hits=1))
        tracker.update(dets(box(10, 0), scores=[5.0]))
        out = tracker.update(dets(box(10.2, 0), box(30, 10), scores=[-0.5, -0.5]))
        counts[low] = (len(tracker.tracks), out.time_since_update[out.ids == 1].tolist())
    assert counts[0.0] == (1, [0]) and counts[None] == (2, [0])


def test_two_stage_confident_detection_is_matched_first():
    """Two detections on one track: the confident one updates it (stage 1) even though the weak one
    overlaps more; the weak one is left over and dropped."""
    tracker = Tracker(ab3dmot("Car", low_score_threshold=0.0, min_hits=1))
    tracker.update(dets(box(10, 0), scores=[5.0]))
    out = tracker.update(dets(box(10.0, 0), box(10.6, 0), scores=[-0.5, 4.0]))
    assert len(tracker.tracks) == 1 and out.scores[0] == 4.0


def test_confidence_rises_with_hits_and_decays_with_misses():
    cfg = ab3dmot("Pedestrian", score_mode="confidence", confidence_decay=1.0)
    tracker = Tracker(cfg)
    ped = box(5, 2, l=0.8, w=0.6, h=1.7)
    assert tracker.update(dets(ped, scores=[2.0])).scores.tolist() == [2.0]
    # softplus(c) = softplus(2) + softplus(3) = 2.126928 + 3.048587 = 5.175515 -> c = 5.169846
    hit = float(tracker.update(dets(ped, scores=[3.0])).scores[0])
    assert hit == pytest.approx(5.169846, abs=1e-6)
    assert float(tracker.update(FrameDetections.empty()).scores[0]) == pytest.approx(hit - 1.0)
    # a weak detection still adds evidence: softplus(-1) = 0.313262
    expected = np.log(np.expm1(np.logaddexp(0, hit - 1.0) + np.logaddexp(0, -1.0)))
    assert float(tracker.update(dets(ped, scores=[-1.0])).scores[0]) == pytest.approx(expected)


def test_high_score_birth_is_confirmed_at_once():
    tracker = Tracker(ab3dmot("Car", birth_score=4.0))  # min_hits 3
    for k in range(4):  # past the first min_hits frames
        tracker.update(dets(box(10 + k, 0), scores=[5.0]))
    out = tracker.update(dets(box(14, 0), box(20, 8), box(20, -8), scores=[5.0, 4.5, 3.5]))
    # the 4.5 track is shown in its first frame; the 3.5 one waits for its hits
    assert sorted(out.ids.tolist()) == [1, 2]


def test_coasted_tracks_can_be_hidden_but_live_on():
    tracker = Tracker(ab3dmot("Pedestrian", output_coasted=False))  # max_age 4
    ped = box(5, 2, l=0.8, w=0.6, h=1.7)
    tracker.update(dets(ped))
    assert len(tracker.update(FrameDetections.empty())) == 0  # missed: not shown ...
    assert tracker.update(dets(ped)).ids.tolist() == [1]  # ... but kept, and continued


def test_turn_detection_keeps_the_track_heading():
    tracker = Tracker(ab3dmot("Car", orientation="turn_detection"))
    for k in range(5):
        tracker.update(dets(box(10 + k, 0, yaw=0.3)))
    out = tracker.update(dets(box(15, 0, yaw=0.3 + np.pi - 0.02)))  # detector flipped the heading
    assert out.ids.tolist() == [1] and out.boxes[0, 6] == pytest.approx(0.3 - 0.02 * 10 / 11, abs=0.01)


def test_noise_diagonals_set_the_filter():
    """Measurement variance 1e6 on position: a second detection 1 m away moves the track by the gain
    P/(P + R) = 10 011/(10 011 + 10^6) of it (P: 10 + 10 000 velocity + 1 process after one predict)."""
    cfg = ab3dmot(
        "Car",
        min_hits=1,
        measurement_noise_diag=(1e6, 1e6, 1e6, 1, 1, 1, 1),
        process_noise_diag=(1.0,) * 7 + (0.01,) * 3,
    )
    tracker = Tracker(cfg)
    tracker.update(dets(box(10, 0)))
    out = tracker.update(dets(box(11, 0)))
    assert out.boxes[0, 0] == pytest.approx(10 + 10011.01 / (10011.01 + 1e6), abs=1e-6)
    assert np.diag(tracker._R)[0] == 1e6


def test_reference_mode_rejects_default_mode_settings():
    with pytest.raises(ValueError, match="low_score_threshold"):
        TrackerConfig.for_category("Car", mode="reference", low_score_threshold=0.0)


def test_kitti_heading_keeps_a_new_tracks_ry_as_written():
    """AB3DMOT filters KITTI's ry: a track born from a detection with ry = -3.3075 shows it in its
    first frame as written, and wrapped to [-pi, pi) once predicted."""
    tracker = Tracker(TrackerConfig.for_category("Pedestrian", mode="reference"))
    ry = -3.3075
    ped = box(5, 2, yaw=-ry - np.pi / 2, l=0.8, w=0.6, h=1.7)
    first = tracker.update(FrameDetections(np.array([ped]), np.ones(1), kitti_ry=np.array([ry])))
    assert first.kitti_ry.tolist() == [ry]
    second = tracker.update(FrameDetections.empty())
    assert second.kitti_ry[0] == pytest.approx(ry + 2 * np.pi)
    assert second.boxes[0, 6] == pytest.approx(first.boxes[0, 6]) == -ry - np.pi / 2  # the ego yaw: wrapped


def test_the_compiled_kitti_heading_is_the_formats_one_bit_for_bit():
    """The tracker's steps compile pipeline.formats.kitti's heading map: the same values as numpy
    gives on arrays (the box conversions), at the range's edges too, and the map is its own inverse."""
    from nodes.tracker import steps
    from pipeline.formats import kitti

    edges = np.array([0.0, -0.0, np.pi, -np.pi, np.pi / 2, -np.pi / 2, 3 * np.pi / 2, -3 * np.pi / 2, 2 * np.pi])
    yaw = np.concatenate([edges, np.nextafter(edges, np.inf), np.random.default_rng(0).uniform(-7, 7, 10_000)])
    compiled = np.array([steps.kitti_heading(float(y)) for y in yaw])
    assert np.array_equal(compiled, kitti.kitti_heading(yaw))
    assert (compiled >= -np.pi).all() and (compiled < np.pi).all()
    inner = yaw[np.abs(yaw) < np.pi - 1e-9]
    assert np.allclose(kitti.kitti_heading(kitti.kitti_heading(inner)), kitti.wrap_angle(inner), atol=1e-12)
