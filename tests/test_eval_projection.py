"""Tracks without 2D boxes (a LiDAR-only tracker) get the image box of their 3D box, projected with
the sequence's calibration, offline (`mot3d eval`, result rows of -1 or 0) and online (the
evaluator node, with the projection the replay sends with the ground truth)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from nodes.evaluator.config import EvalConfig
from nodes.evaluator.node import EvaluatorNode, result_objects
from nodes.evaluator.offline import evaluate_kitti
from nodes.evaluator.settings import EvaluatorNodeConfig
from pipeline import bus, codecs
from pipeline.formats import kitti
from pipeline.geometry import NEAR_DEPTH, project_boxes_to_image

# a pinhole camera looking along ego x: f = 100 px, principal point (50, 40), image 101 x 81
PINHOLE = np.array([[50.0, -100.0, 0.0, 0.0], [40.0, 0.0, -100.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
IMAGE = (101, 81)
CUBE = [10.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]  # 2 m cube 10 m ahead: its near face is at depth 9
CAMERA, CAMERA_IMAGE = PINHOLE * [[8], [8], [1]], (800, 600)  # f = 800 px, principal point (400, 320)


def test_projection_of_a_cube_by_hand():
    (box,) = project_boxes_to_image([CUBE], PINHOLE)
    np.testing.assert_allclose(box, [50 - 100 / 9, 40 - 100 / 9, 50 + 100 / 9, 40 + 100 / 9])
    (clipped,) = project_boxes_to_image([[10.0, -4.0, 0.0, 2.0, 2.0, 2.0, 0.0]], PINHOLE, IMAGE)  # 4 m to the right
    np.testing.assert_allclose(clipped, [50 + 300 / 11, 40 - 100 / 9, 100, 40 + 100 / 9])


def test_a_box_through_the_camera_plane_is_cut_and_one_out_of_view_is_empty():
    (through,) = project_boxes_to_image([[0.5, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0]], PINHOLE)  # from 0.5 m behind to 1.5 m
    reach = 100 * 1.0 / NEAR_DEPTH  # its 1 m half-width seen at the cut, depth NEAR_DEPTH
    np.testing.assert_allclose(through, [50 - reach, 40 - reach, 50 + reach, 40 + reach])
    hidden = project_boxes_to_image(
        [[-10.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0], [10.0, 30.0, 0.0, 2.0, 2.0, 2.0, 0.0]], PINHOLE, IMAGE
    )  # behind the camera; far to the left, outside the image
    assert hidden.tolist() == [[0.0] * 4, [0.0] * 4]
    assert project_boxes_to_image(np.zeros((0, 7)), PINHOLE).shape == (0, 4)


def test_projection_reproduces_the_detectors_2d_boxes(kitti_root):
    """PointRCNN's 2D boxes are its 3D boxes projected and clipped to the image: the projection with
    the calibration gives them back (sequences whose images are 1242 x 375)."""
    for seq in ("0000", "0005", "0011"):
        image_from_ego = kitti.image_from_ego(kitti.read_calib(kitti_root / "calib" / f"{seq}.txt"))
        for category in ("Car", "Pedestrian", "Cyclist"):
            det = kitti.read_detections(kitti_root / "detections" / f"pointrcnn_{category}" / f"{seq}.txt")
            boxes = kitti.kitti_to_ego_boxes(det.hwl, det.xyz, det.ry)
            projected = project_boxes_to_image(boxes, image_from_ego, kitti.KITTI_IMAGE_SIZE)
            error = np.abs(projected - det.bbox2d).max(axis=1)
            degenerate = det.bbox2d[:, 0] == det.bbox2d[:, 2]  # wholly right of the image: 0 0 0 0 here
            assert len(det) > 20 and error[~degenerate].max() < 0.05 and degenerate.sum() <= 1


def _rewrite_results(src, dst, bbox2d_of) -> None:
    """Copies of result files with columns 7-10 (x1 y1 x2 y2) replaced by bbox2d_of(seq, table)."""
    dst.mkdir()
    for path in sorted(src.glob("*.txt")):
        table = kitti.read_tracking_file(path, results=True)
        bbox2d = bbox2d_of(path.stem, table)
        lines = []
        for fields, box in zip((line.split() for line in path.read_text().splitlines() if line.strip()), bbox2d):
            fields[6:10] = ["%f" % v for v in box]
            lines.append(" ".join(fields) + "\n")
        (dst / path.name).write_text("".join(lines))


def _projected(kitti_root):
    def bbox2d_of(seq, table):
        image_from_ego = kitti.image_from_ego(kitti.read_calib(kitti_root / "calib" / f"{seq}.txt"))
        boxes = kitti.kitti_to_ego_boxes(table.hwl, table.xyz, table.ry)
        return project_boxes_to_image(boxes, image_from_ego, kitti.KITTI_IMAGE_SIZE)

    return bbox2d_of


@pytest.fixture(scope="module")
def train_split_results(kitti_root, tmp_path_factory):
    """AB3DMOT's own results on the train split: as written, with their 2D boxes replaced by the
    projection of their 3D boxes, and without 2D boxes (-1, as mot3d writes them; 0 as zeros)."""
    root = tmp_path_factory.mktemp("results")
    src = kitti_root / "reference" / "ab3dmot_ego_off" / "data_0"
    _rewrite_results(src, root / "projected", _projected(kitti_root))
    _rewrite_results(src, root / "minus_one", lambda seq, table: np.full((len(table), 4), -1.0))
    _rewrite_results(src, root / "zeros", lambda seq, table: np.zeros((len(table), 4)))
    return {"original": src, **{name: root / name for name in ("projected", "minus_one", "zeros")}}


@pytest.mark.parametrize("mode", ["default", "reference"])
def test_results_without_2d_boxes_evaluate_as_with_their_projections(kitti_root, train_split_results, mode):
    config = EvalConfig.from_mode(mode, "3d", 0.25)
    projected = evaluate_kitti(kitti_root, train_split_results["projected"], config=config).metrics
    for missing in ("minus_one", "zeros"):
        assert evaluate_kitti(kitti_root, train_split_results[missing], config=config).metrics == projected


def test_results_without_2d_boxes_score_close_to_the_trackers_own(kitti_root, train_split_results):
    """Against AB3DMOT's own 2D boxes (each the last detection's: stale when a track coasts), the
    projected ones change only which unmatched boxes are ignored (out of the image, under 25 px,
    in a DontCare region). Measured on the train split (default mode, 3D IoU 0.25): sAMOTA Car
    84.60 -> 85.00, Pedestrian 67.54 -> 67.75, Cyclist 52.26 -> 54.05; Car FP 1033 -> 927.
    Without the projection every unmatched box without a 2D box is ignored (FP 0)."""
    config = EvalConfig.from_mode("default", "3d", 0.25)
    own = evaluate_kitti(kitti_root, train_split_results["original"], config=config).metrics
    without = evaluate_kitti(kitti_root, train_split_results["minus_one"], config=config).metrics
    for cls in ("car", "pedestrian", "cyclist"):
        assert abs(without[cls]["sAMOTA"] - own[cls]["sAMOTA"]) < 0.02
        assert abs(without[cls]["AMOTP"] - own[cls]["AMOTP"]) < 0.001
    for key in ("TP", "FN", "IDS", "FRAG", "TR_total", "GT_total"):
        assert without["car"][key] == own["car"][key]
    assert 0.85 * own["car"]["FP"] <= without["car"]["FP"] <= own["car"]["FP"]
    assert without["pedestrian"]["FP"] >= own["pedestrian"]["FP"] - 5 > 0


def test_result_rows_without_2d_boxes_need_the_calibration(tmp_path, capsys, kitti_root, train_split_results):
    from mot3d.cli import main

    data, results = tmp_path / "data", train_split_results["minus_one"]
    (data / "label_02").mkdir(parents=True)
    (data / "label_02" / "0000.txt").write_text((kitti_root / "label_02" / "0000.txt").read_text())
    code = main(["eval", "--data", str(data), "--results", str(results), "--seqs", "0000"])
    err = capsys.readouterr().err
    assert code == 2 and f"{results / '0000.txt'}:1: " in err
    assert f"projecting their 3D boxes needs the sequence's calibration {data / 'calib' / '0000.txt'}" in err


# -- online ------------------------------------------------------------------------------------

CAR = np.array([[10.0, 2.0, 0.8, 4.0, 1.8, 1.6, 0.1]])
FAR_CAR = np.array([[40.0, -3.0, 0.8, 4.0, 1.8, 1.6, 0.1]])  # unmatched, 23 m from the ground truth


def _header(cls, frame: int, source: str, version: int | None = None) -> codecs.Header:
    return codecs.Header(cls.SCHEMA, version or cls.VERSION, "0000", frame, time.time_ns(), frame, source, "ego")


def _groundtruth(frame: int, camera: bool) -> codecs.GroundTruth:
    extra = dict(image_from_ego=CAMERA, image_size=np.array(CAMERA_IMAGE, dtype=float)) if camera else {}
    return codecs.GroundTruth(
        _header(codecs.GroundTruth, frame, "detector_replay", None if camera else 1),
        ids=np.array([1]),
        boxes=CAR,
        classes=["Car"],
        truncation=np.zeros(1),
        occlusion=np.zeros(1),
        alpha=np.zeros(1),
        bbox2d=project_boxes_to_image(CAR, CAMERA, CAMERA_IMAGE),
        dontcare_bbox2d=np.zeros((0, 4)),
        **extra,
    )


def _tracks(frame: int, bbox2d: np.ndarray | None) -> codecs.Tracks:
    boxes = np.concatenate([CAR, FAR_CAR])
    return codecs.Tracks(
        _header(codecs.Tracks, frame, "tracker"),
        ids=np.array([4, 5]),
        boxes=boxes,
        velocities=np.zeros((2, 3)),
        scores=np.ones(2),
        classes=["Car", "Car"],
        hits=np.array([frame + 1] * 2),
        time_since_update=np.zeros(2, dtype=np.int64),
        bbox2d=bbox2d,
        alpha=None if bbox2d is None else np.zeros(2),
    )


def test_result_objects_project_missing_2d_boxes_with_the_ground_truths_camera():
    gt = _groundtruth(0, camera=True)
    expected = project_boxes_to_image(np.concatenate([CAR, FAR_CAR]), gt.image_from_ego, gt.image_size)
    assert expected[1, 3] - expected[1, 1] > 25  # tall enough to count as a false positive
    for bbox2d in (None, np.zeros((2, 4)), np.full((2, 4), -1.0)):
        objects = result_objects([(0, gt, _tracks(0, bbox2d))])
        np.testing.assert_allclose(objects.bbox2d, expected, atol=1e-3)  # boxes at result-file precision
    kept = result_objects([(0, gt, _tracks(0, np.array([[1.0, 2.0, 3.0, 4.0], [0.0, 0.0, 0.0, 0.0]])))])
    assert kept.bbox2d[0].tolist() == [1.0, 2.0, 3.0, 4.0]  # only the missing ones are projected
    without_camera = result_objects([(0, _groundtruth(0, camera=False), _tracks(0, None))])
    assert without_camera.bbox2d.tolist() == [[-1.0] * 4] * 2


def test_tracks_without_2d_boxes_written_as_result_rows():
    text = kitti.format_tracks_text([(3, _tracks(3, None))])
    rows = [line.split() for line in text.splitlines()]
    assert len(rows) == 2 and all(r[5:10] == ["-10.000000"] + ["-1.000000"] * 4 for r in rows)


def test_groundtruth_version_1_without_the_camera_still_decodes():
    v1 = _groundtruth(0, camera=False)
    decoded = codecs.decode(codecs.GroundTruth, codecs.encode(v1))
    assert decoded.header.version == 1 and decoded.image_from_ego is None and decoded.image_size is None
    codecs.validate_against_schema(codecs.unpack(codecs.encode(v1)))
    v2 = codecs.decode(codecs.GroundTruth, codecs.encode(_groundtruth(0, camera=True)))
    assert v2.header.version == 2 and v2.image_from_ego.shape == (3, 4) and v2.image_size.tolist() == [800, 600]


@pytest.fixture
def evaluator_on_a_hub():
    endpoint = bus.free_endpoint()
    hub = bus.open_hub(endpoint)
    nodes = []

    def make() -> EvaluatorNode:
        node = bus.BusNode(f"evaluator{len(nodes)}", endpoint, announce=False)
        nodes.append(node)
        return EvaluatorNode(EvaluatorNodeConfig(categories="Car", endpoint=endpoint), node)

    yield make
    for node in nodes:
        node.close()
    hub.close()


@pytest.mark.pipeline
def test_the_evaluator_node_scores_tracks_without_2d_boxes_like_tracks_with_them(evaluator_on_a_hub):
    """Issue 15 row 2: tracks without bbox2d / alpha crashed the evaluator. Now they are scored as
    tracks whose 2D boxes are the projections: the far car is a false positive, not ignored."""
    gt = _groundtruth(0, camera=True)
    projected = project_boxes_to_image(np.concatenate([CAR, FAR_CAR]), gt.image_from_ego, gt.image_size)
    metrics = []
    for bbox2d in (None, projected):
        evaluator = evaluator_on_a_hub()
        for frame in range(3):
            evaluator.handle(bus.Received("", _groundtruth(frame, camera=True)))
            evaluator.handle(bus.Received("", _tracks(frame, bbox2d)))
        evaluator.handle(
            bus.Received("", codecs.EndOfStream(_header(codecs.EndOfStream, -1, "tracker"), frames=3, streams=["0000"]))
        )
        assert evaluator.done()
        metrics.append(evaluator.engine.metrics().metrics["car"])
    assert metrics[0] == metrics[1]
    assert (metrics[0]["TP"], metrics[0]["FP"], metrics[0]["FN"], metrics[0]["TR_ignored"]) == (3, 3, 0, 0)
