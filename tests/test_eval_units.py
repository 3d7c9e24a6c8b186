"""Hand-made cases of a few frames, every expected number worked out by hand.

Boxes: ego boxes `x y z l w h yaw`; a result on the ground truth's box has IoU 1, one 1 m further
along x has 3D IoU 3/5 (overlap 3 of length 4) and one 20 m away IoU 0. 2D boxes are 100 px tall
unless a case needs otherwise."""

from __future__ import annotations

import numpy as np
import pytest

from nodes.evaluator.config import EvalConfig
from nodes.evaluator.engine import IncrementalEvaluator
from nodes.evaluator.objects import Objects
from pipeline.errors import InputError

DEFAULT = EvalConfig.for_iou("3d", 0.25)
REFERENCE = EvalConfig.reference("3d", 0.25)


def row(frame, track_id, obj_type="Car", x=10.0, bbox=(100.0, 100.0, 200.0, 200.0), score=1.0, truncated=0, occluded=0):
    return dict(
        frame=frame,
        track_id=track_id,
        obj_type=obj_type,
        box=[x, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0],
        bbox=bbox,
        score=score,
        truncated=truncated,
        occluded=occluded,
    )


def objects(rows) -> Objects:
    rows = sorted(rows, key=lambda r: r["frame"])
    return Objects(
        frame=np.array([r["frame"] for r in rows], dtype=np.int64),
        track_id=np.array([r["track_id"] for r in rows], dtype=np.int64),
        obj_type=np.array([r["obj_type"].lower() for r in rows], dtype=object),
        bbox2d=np.array([r["bbox"] for r in rows], dtype=float).reshape(-1, 4),
        boxes=np.array([r["box"] for r in rows], dtype=float).reshape(-1, 7),
        truncated=np.array([r["truncated"] for r in rows], dtype=np.int64),
        occluded=np.array([r["occluded"] for r in rows], dtype=np.int64),
        score=np.array([r["score"] for r in rows], dtype=float),
    )


def evaluate(sequences, config=DEFAULT, categories=("car",)):
    """sequences: {seq: (n_frames, gt rows, result rows)} -> Evaluation."""
    ev = IncrementalEvaluator(config, categories)
    for seq, (n_frames, gt, res) in sequences.items():
        ev.add_sequence(seq, n_frames, objects(gt), objects(res))
    return ev.metrics()


def test_id_switch():
    gt = [row(f, 1) for f in range(4)]
    res = [row(f, 10 if f < 2 else 11) for f in range(4)]
    m = evaluate({"0000": (4, gt, res)}).metrics["car"]
    # g = [10, 10, 11, 11]: at f=2 last_id 10 != 11 -> one switch; g[1] != g[2] with g[3] matched -> one fragmentation
    assert (m["TP"], m["FP"], m["FN"], m["IDS"], m["FRAG"]) == (4, 0, 0, 1, 1)
    assert m["MOTA"] == pytest.approx(1 - 1 / 4)
    assert m["MOTP"] == pytest.approx(1.0)
    assert (m["MT"], m["PT"], m["ML"]) == (1.0, 0.0, 0.0)
    # 4 TP scores of 1 over 4 ground truth: targets 0.025, 0.05, 0.075 are reached (recall 0.25, 0.5, 0.75)
    assert m["n_thresholds"] == 3
    assert m["sAMOTA"] == pytest.approx(3 / 40)  # sMOTA is clipped to 1 at each of them
    assert m["AMOTA"] == pytest.approx(3 * 0.75 / 40)


def test_fragmentation_without_switch():
    gt = [row(f, 1) for f in range(5)]
    res = [row(f, 10) for f in (0, 1, 3, 4)]
    m = evaluate({"0000": (5, gt, res)}).metrics["car"]
    # g = [10, 10, -1, 10, 10]: same id after the gap -> no switch, one fragmentation at f=3
    assert (m["TP"], m["FP"], m["FN"], m["IDS"], m["FRAG"]) == (4, 0, 1, 0, 1)
    assert m["MOTA"] == pytest.approx(1 - 1 / 5)
    assert m["recall"] == pytest.approx(4 / 5)
    # tracked 4 of 5 frames: a ratio of 0.8 is not "> 0.8", so partly tracked
    assert (m["MT"], m["PT"], m["ML"]) == (0.0, 1.0, 0.0)


def test_dontcare_region_ignores_false_positive():
    gt = [row(0, 1)]
    stray = row(0, 11, x=30.0, bbox=(500.0, 100.0, 560.0, 200.0))
    dontcare = row(0, -1, "DontCare", bbox=(490.0, 90.0, 600.0, 210.0))
    with_region = evaluate({"0000": (1, gt + [dontcare], [row(0, 10), stray])}).metrics["car"]
    without = evaluate({"0000": (1, gt, [row(0, 10), stray])}).metrics["car"]
    assert (with_region["FP"], with_region["TR_ignored"], with_region["TR_total"]) == (0, 1, 2)
    assert (without["FP"], without["TR_ignored"]) == (1, 0)
    assert with_region["GT_total"] == 1  # DontCare rows are regions, not ground truth
    assert with_region["precision"] == 1.0 and without["precision"] == pytest.approx(0.5)


def test_truncated_ground_truth_is_ignored():
    gt = [row(0, 1), row(0, 2, x=30.0, truncated=1)]
    missed = evaluate({"0000": (1, gt, [row(0, 10)])}).metrics["car"]
    assert (missed["TP"], missed["FN"], missed["FP"], missed["GT_total"], missed["GT_ignored"]) == (1, 0, 0, 2, 1)
    assert missed["MOTA"] == 1.0
    both = [row(0, 10), row(0, 12, x=30.0)]
    default = evaluate({"0000": (1, gt, both)}).metrics["car"]
    reference = evaluate({"0000": (1, gt, both)}, REFERENCE).metrics["car"]
    # the matched truncated object is an ignored TP: not a false positive in either mode, but the
    # reference still counts it in TP (precision / recall), the default mode does not
    assert (default["TP"], default["FP"], default["recall"]) == (1, 0, 1.0)
    assert (reference["TP"], reference["FP"], reference["recall"]) == (2, 0, 1.0)


def test_neighbouring_classes_are_neither_missed_nor_false():
    gt = [row(0, 1), row(0, 3, "Van", x=30.0)]
    res = [row(0, 10), row(0, 13, "Van", x=50.0, bbox=(700.0, 100.0, 800.0, 200.0))]
    m = evaluate({"0000": (1, gt, res)}).metrics["car"]
    # the van ground truth is ignored (unmatched, not FN); the unmatched van result is ignored (not FP)
    assert (m["TP"], m["FP"], m["FN"], m["GT_ignored"], m["TR_ignored"]) == (1, 0, 0, 1, 1)
    ped = evaluate(
        {"0000": (1, [row(0, 5, "Pedestrian"), row(0, 6, "Person_sitting", x=30.0)], [row(0, 15, "Person_sitting")])},
        categories=("pedestrian",),
    ).metrics["pedestrian"]
    # a person_sitting result on a pedestrian is a true positive; the sitting ground truth is ignored
    assert (ped["TP"], ped["FP"], ped["FN"], ped["GT_ignored"]) == (1, 0, 0, 1)


def test_low_score_track_removed_by_best_threshold():
    gt = [row(f, 1) for f in range(4)]
    res = [row(f, 10, score=5.0) for f in range(4)] + [row(f, 11, x=40.0, score=1.0) for f in range(4)]
    m = evaluate({"0000": (4, gt, res)}).metrics["car"]
    # without a threshold: 4 TP, 4 FP, MOTA 0; every threshold is 5.0 (the TP scores), which removes
    # track 11: MOTA 1 > 0, so the reported numbers are those of threshold 5
    assert m["best_thr"] == 5.0
    assert (m["TP"], m["FP"], m["FN"], m["TR_total"], m["TR_traj"]) == (4, 0, 0, 4, 2)
    assert m["MOTA"] == 1.0
    assert m["best_sMOTA"] == 1.0


def test_short_box_is_ignored_unless_matched():
    gt = [row(0, 1)]
    res = [row(0, 10), row(0, 11, x=40.0, bbox=(300.0, 100.0, 340.0, 125.0))]  # 25 px tall
    m = evaluate({"0000": (1, gt, res)}).metrics["car"]
    assert (m["FP"], m["TR_ignored"]) == (0, 1)


def test_empty_sequence_only_adds_frames():
    gt = [row(f, 1) for f in range(4)]
    res = [row(f, 10) for f in range(4)] + [row(0, 11, x=40.0)]
    alone = evaluate({"0000": (4, gt, res)}).metrics["car"]
    with_empty = evaluate({"0000": (4, gt, res), "0001": (6, [], [])}).metrics["car"]
    for key in ("TP", "FP", "FN", "IDS", "FRAG", "MOTA", "MOTP", "sAMOTA", "AMOTA", "GT_traj", "TR_traj"):
        assert with_empty[key] == alone[key], key
    assert (alone["FP"], alone["MOTA"]) == (1, pytest.approx(0.75))


def test_class_without_ground_truth():
    res = [row(f, 20, "Cyclist") for f in range(3)]
    default = evaluate({"0000": (3, [], res)}, categories=("cyclist",)).metrics["cyclist"]
    assert (default["FP"], default["TP"], default["FN"], default["GT_total"], default["n_thresholds"]) == (
        3,
        0,
        0,
        0,
        0,
    )
    assert default["MOTA"] is None and default["recall"] is None and default["sAMOTA"] is None
    assert default["precision"] == 0.0
    reference = evaluate({"0000": (3, [], res)}, REFERENCE, categories=("cyclist",)).metrics["cyclist"]
    assert reference["MOTA"] == -float("inf") and reference["sAMOTA"] == 0.0 and reference["recall"] == 0.0


def test_class_without_results_is_skipped_only_in_reference_mode():
    gt = [row(0, 1, "Cyclist")]
    assert "cyclist" not in evaluate({"0000": (1, gt, [])}, REFERENCE, categories=("cyclist",)).metrics
    m = evaluate({"0000": (1, gt, [])}, categories=("cyclist",)).metrics["cyclist"]
    assert (m["FN"], m["MOTA"], m["ML"]) == (1, 0.0, 1.0)


def test_box_matched_in_an_earlier_pass_is_never_ignored_again_in_reference_mode():
    # frame 0: gt 1 at x=0, gt 2 at x=3; result A (score 3) at x=1 overlaps both (IoU 0.6 / 1/3),
    # B (score 2) at x=-2 only gt 1 (IoU 1/3), C (score 1) at x=3 only gt 2 (IoU 1); B's 2D box lies
    # in a DontCare region. All kept: 1-A + 2-C (cost 0.4) beats 1-B + 2-A (1.33), B unmatched.
    # Without C: 1-B + 2-A (two pairs beat one). Frame 1: gt 3 matched by B, so the TP scores are
    # [3, 2, 1] and the passes run at thresholds 2 (C removed: B matched) then 1 (all kept again).
    region = row(0, -1, "DontCare", bbox=(600.0, 90.0, 720.0, 210.0))
    gt = [row(0, 1, x=0.0), row(0, 2, x=3.0), region, row(1, 3, x=0.0)]
    b_box = (610.0, 100.0, 700.0, 200.0)
    res = [
        row(0, 10, x=1.0, score=3.0),
        row(0, 11, x=-2.0, score=2.0, bbox=b_box),
        row(0, 12, x=3.0, score=1.0),
        row(1, 11, x=0.0, score=2.0),
    ]
    default = evaluate({"0000": (2, gt, res)})
    reference = evaluate({"0000": (2, gt, res)}, REFERENCE)
    for ev in (default, reference):
        assert [(r["threshold"], r["TP"], r["FP"]) for r in ev.curves["car"]][0] == (2.0, 3, 0)
        assert ev.metrics["car"]["best_thr"] == 2.0
    # at threshold 1 box B is unmatched and in the region: ignored, unless (reference) it was
    # matched in the pass before
    assert [(r["TP"], r["FP"]) for r in default.curves["car"]][1] == (3, 0)
    assert [(r["TP"], r["FP"]) for r in reference.curves["car"]][1] == (3, 1)
    assert reference.curves["car"][1]["MOTA"] == pytest.approx(1 - 1 / 3)


def test_duplicate_track_id_in_a_frame_is_rejected():
    ev = IncrementalEvaluator(DEFAULT, ("car",))
    with pytest.raises(InputError, match="track id 10 occurs twice in frame 0"):
        ev.add_sequence("0000", 1, objects([row(0, 1)]), objects([row(0, 10), row(0, 10, x=30.0)]))


def test_frame_by_frame_with_objects_of_frame():
    ev = IncrementalEvaluator(DEFAULT, ("car",))
    box = [10.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0]
    for f in range(2):
        gt = Objects.of_frame(f, [1], ["Car"], [[0, 0, 100, 100]], [box], truncated=[0], occluded=[0])
        shifted = [box[0] + 1.0] + box[1:]  # 1 m along the 4 m length: IoU 3/5
        res = Objects.of_frame(f, [7], ["car"], [[0, 0, 100, 100]], [shifted], score=[2.0])
        ev.add_frame("0005", f, gt, res)
    m = ev.metrics().metrics["car"]
    assert (m["TP"], m["FP"], m["FN"], m["MOTA"]) == (2, 0, 0, 1.0)
    assert m["MOTP"] == pytest.approx(0.6)
    assert ev.n_frames == 2


def test_verdicts_say_row_by_row_what_the_counts_count():
    # a car tracked by 10, then 11 (an ID switch and a fragmentation at frame 2), missed at frame 4;
    # a false positive 20 m away at frame 1; a van (neighbouring class) nobody tracks: ignored
    gt = [row(f, 1) for f in range(5)] + [row(0, 2, "Van", x=40.0)]
    res = [row(f, 10 if f < 2 else 11) for f in range(4)] + [row(1, 12, x=30.0)]
    ev = IncrementalEvaluator(DEFAULT, ("car",))
    ev.add_sequence("0000", 5, objects(gt), objects(res))
    m, v = ev.metrics().metrics["car"], ev.verdicts("car")
    assert (
        v.counts()
        == {"FP": m["FP"], "FN": m["FN"], "IDS": m["IDS"], "FRAG": m["FRAG"]}
        == dict.fromkeys(("FP", "FN", "IDS", "FRAG"), 1)
    )
    car = v.gt_id == 1
    assert v.gt_frame[car].tolist() == [0, 1, 2, 3, 4] and v.gt_track[car].tolist() == [10, 10, 11, 11, -1]
    assert v.missed[car].tolist() == [False] * 4 + [True]
    assert v.id_switch[car].tolist() == v.fragmentation[car].tolist() == [False, False, True, False, False]
    van = v.gt_id == 2
    assert v.gt_ignored[van].tolist() == [True] and not v.missed[van].any()
    assert [(int(f), int(t)) for f, t in zip(v.res_frame[v.false_positive], v.res_id[v.false_positive])] == [(1, 12)]
    assert set(v.gt_seq) == set(v.res_seq) == {"0000"} and v.res_kept.all() and not v.res_ignored.any()
    with pytest.raises(InputError, match="not evaluated"):
        ev.verdicts("cyclist")
