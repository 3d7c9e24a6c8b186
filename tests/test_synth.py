"""`mot3d synth`: determinism, the KITTI layout, label/calib/pose consistency with the scene,
detector noise statistics, the class mix and the scene's own invariants."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from mot3d.cli import main
from nodes.detector_replay.synth.detector import CLASS_DEFAULTS, DetectorModelConfig
from nodes.detector_replay.synth.poses import PoseSensorConfig
from nodes.detector_replay.synth.writer import SynthConfig, synthesize, write_dataset
from pipeline.formats import kitti
from pipeline.formats.dataset import CATEGORIES, KittiLayout
from pipeline.geometry import box_corners, boxes_iou_bev


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """The default scenario (one sequence, seed 0), written to disk."""
    root = tmp_path_factory.mktemp("synth")
    summaries = write_dataset(root, SynthConfig(), seed=0)
    return root, summaries[0]


@pytest.fixture(scope="module")
def sequence():
    return synthesize(SynthConfig(), seed=0)


def _labels(root):
    return kitti.read_tracking_file(root / "label_02" / "0000.txt", results=False)


def test_same_seed_gives_byte_identical_files_and_another_seed_differs(tmp_path):
    config = SynthConfig(frames=60)
    write_dataset(tmp_path / "a", config, seed=7)
    write_dataset(tmp_path / "b", config, seed=7)
    write_dataset(tmp_path / "c", config, seed=8)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert len(files) == 7  # labels, calib, poses, 3 detection files, seqmap
    for rel in files:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    assert (tmp_path / "a" / "label_02/0000.txt").read_bytes() != (tmp_path / "c" / "label_02/0000.txt").read_bytes()


def test_layout_is_read_back_by_the_format_readers(written):
    root, summary = written
    layout = KittiLayout(root)
    assert layout.sequences() == ["0000"]
    assert layout.frame_counts() == {"0000": 400}
    labels = kitti.read_tracking_file(layout.label_path("0000"), results=False)
    assert labels.frame.min() == 0 and labels.frame.max() == 399
    assert Counter(labels.obj_type.tolist()) == summary.labels
    for category in CATEGORIES:
        dets = kitti.read_detections(layout.detection_path("pointrcnn", category, "0000"))
        assert len(dets) == summary.detections[category] > 0
        assert set(dets.type_id.tolist()) == {kitti.DETECTION_TYPE_IDS[category]}
        assert dets.frame.min() >= 0 and dets.frame.max() <= 399
    calib = kitti.read_calib(layout.calib_path("0000"))
    assert calib.P2[0, 0] == pytest.approx(721.5377) and calib.P2[0, 2] == pytest.approx(609.5593)
    np.testing.assert_allclose(calib.R0_rect, np.eye(4))
    # the camera sits 1.65 m above the ground, 0.27 m ahead of the LiDAR (1.73 m)
    np.testing.assert_allclose(calib.cam_from_velo[:3, 3], [0.0, -0.08, -0.27], atol=1e-12)
    poses = kitti.read_poses(layout.pose_path("orbslam3", "0000"))
    assert poses.shape == (400, 4, 4)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-9)
    rotations = poses[:, :3, :3]
    np.testing.assert_allclose(rotations @ rotations.transpose(0, 2, 1), np.tile(np.eye(3), (400, 1, 1)), atol=1e-8)


def test_label_boxes_taken_through_poses_and_calib_recover_the_scene_world_boxes(written, sequence):
    root, _ = written
    scene = sequence.scene
    labels = _labels(root)
    calib = kitti.read_calib(root / "calib" / "0000.txt")
    poses = kitti.read_poses(root / "poses_orbslam3" / "0000.txt")
    world_from_cam0 = scene.ego_pose(0.0) @ np.linalg.inv(calib.cam_from_velo)
    objects = np.flatnonzero(labels.obj_type != "DontCare")
    assert len(objects) > 1000
    index_of = {int(a): i for i, a in enumerate(scene.actor_ids)}
    worst_position = worst_yaw = 0.0
    for row in objects:
        frame = int(labels.frame[row])
        world_from_cam = world_from_cam0 @ poses[frame]
        bottom = world_from_cam @ np.append(labels.xyz[row], 1.0)
        ry = labels.ry[row]
        heading = world_from_cam[:3, :3] @ np.array([math.cos(ry), 0.0, -math.sin(ry)])
        truth = scene.actor_boxes(frame / 10.0)[index_of[int(labels.track_id[row])]]
        assert labels.obj_type[row] == scene.actor_types[index_of[int(labels.track_id[row])]]
        np.testing.assert_allclose(labels.hwl[row], truth[[5, 4, 3]], atol=1e-5)
        worst_position = max(worst_position, float(np.abs(bottom[:3] - (truth[:3] - [0, 0, truth[5] / 2])).max()))
        yaw_error = (math.atan2(heading[1], heading[0]) - truth[6] + math.pi) % (2 * math.pi) - math.pi
        worst_yaw = max(worst_yaw, abs(yaw_error))
    assert worst_position < 1e-4
    assert worst_yaw < 1e-5


def test_label_2d_boxes_are_the_projection_of_the_3d_boxes(written):
    root, _ = written
    labels = _labels(root)
    calib = kitti.read_calib(root / "calib" / "0000.txt")
    rows = np.flatnonzero((labels.obj_type != "DontCare") & (labels.truncated == 0))
    boxes = kitti.kitti_to_ego_boxes(labels.hwl[rows], labels.xyz[rows], labels.ry[rows])
    corners = box_corners(boxes) @ kitti.CAM_TO_EGO  # ego axes -> camera axes (CAM_TO_EGO is orthogonal)
    pix = corners @ calib.P2[:, :3].T + calib.P2[:, 3]
    pix = pix[..., :2] / pix[..., 2:3]
    projected = np.concatenate([pix.min(axis=1), pix.max(axis=1)], axis=1)
    inside = (projected[:, 0] >= 0) & (projected[:, 1] >= 0) & (projected[:, 2] <= 1241) & (projected[:, 3] <= 374)
    assert inside.mean() > 0.8
    np.testing.assert_allclose(labels.bbox2d[rows[inside]], projected[inside], atol=1e-3)
    # boxes reaching out of the image are clipped to it, and at most 10% of a level-0 box is outside
    outside = ~inside
    np.testing.assert_allclose(
        labels.bbox2d[rows[outside]], np.clip(projected[outside], 0, [1241, 374, 1241, 374]), atol=1e-3
    )
    area = (projected[:, 2] - projected[:, 0]) * (projected[:, 3] - projected[:, 1])
    kept = (labels.bbox2d[rows, 2] - labels.bbox2d[rows, 0]) * (labels.bbox2d[rows, 3] - labels.bbox2d[rows, 1])
    assert np.all(kept / area >= 0.9 - 1e-6)


def test_occlusion_truncation_and_dontcare_levels_are_plausible(written):
    labels = _labels(written[0])
    obj = labels.obj_type != "DontCare"
    occ = Counter(labels.occluded[obj].astype(int).tolist())
    trunc = Counter(labels.truncated[obj].astype(int).tolist())
    assert set(occ) == {0, 1, 2, 3} and set(trunc) == {0, 1, 2}
    assert 0.35 < occ[0] / obj.sum() < 0.9  # KITTI train: 48% unoccluded
    assert trunc[0] / obj.sum() > 0.75  # KITTI train: 89% untruncated
    height = labels.bbox2d[:, 3] - labels.bbox2d[:, 1]
    assert height[obj].min() >= 12.0
    assert 0.03 < np.mean(height[obj] < 25.0) < 0.3  # KITTI train: 16% of the labels
    care = ~obj
    assert care.sum() > 100
    # objects are annotated up to 70 / 40 / 40 m (LiDAR support), DontCare beyond
    distance = np.hypot(labels.xyz[:, 2] + 0.27, labels.xyz[:, 0])
    for obj_type, reach in (("Car", 70.0), ("Pedestrian", 40.0), ("Cyclist", 40.0)):
        rows = labels.obj_type == obj_type
        assert rows.sum() > 100 and distance[rows].max() <= reach + 1e-3, obj_type
    assert np.all(labels.track_id[care] == -1) and np.all(labels.track_id[obj] >= 0)


def test_class_mix_covers_every_evaluated_class_and_vans(written):
    root, summary = written
    for obj_type, least_tracks in (("Car", 15), ("Van", 3), ("Pedestrian", 8), ("Cyclist", 2)):
        assert summary.tracks[obj_type] >= least_tracks, obj_type
    labels = _labels(root)
    per_frame = Counter(labels.frame[labels.obj_type == "Car"].tolist())
    assert np.median([per_frame.get(f, 0) for f in range(400)]) >= 2


def _match(labels, dets, types):
    """Per detection: index of the nearest same-frame label row of `types` (ground distance < 1 m) or -1."""
    gt_boxes = kitti.kitti_to_ego_boxes(labels.hwl, labels.xyz, labels.ry)
    det_boxes = kitti.kitti_to_ego_boxes(dets.hwl, dets.xyz, dets.ry)
    match = np.full(len(dets), -1)
    usable = np.isin(labels.obj_type, types)
    for f in np.unique(dets.frame):
        d_idx = np.flatnonzero(dets.frame == f)
        g_idx = np.flatnonzero((labels.frame == f) & usable)
        if len(g_idx) == 0:
            continue
        dist = np.hypot(*(det_boxes[d_idx, None, :2] - gt_boxes[None, g_idx, :2]).transpose(2, 0, 1))
        best = dist.argmin(axis=1)
        close = dist[np.arange(len(d_idx)), best] < 1.0
        match[d_idx[close]] = g_idx[best[close]]
    return match, gt_boxes, det_boxes


def test_detections_scatter_around_the_ground_truth_with_the_configured_noise(written):
    root, _ = written
    labels = _labels(root)
    for category, types in (("Car", ("Car", "Van")), ("Pedestrian", ("Pedestrian",)), ("Cyclist", ("Cyclist",))):
        cls = CLASS_DEFAULTS[category]
        dets = kitti.read_detections(root / "detections" / f"pointrcnn_{category}" / "0000.txt")
        match, gt_boxes, det_boxes = _match(labels, dets, types)
        hit = match >= 0
        assert hit.sum() > 100, category
        error = det_boxes[hit] - gt_boxes[match[hit]]
        rng = np.hypot(gt_boxes[match[hit], 0], gt_boxes[match[hit], 1])
        expected = np.array(cls.position_std)[None, :] * (1.0 + rng[:, None] / DetectorModelConfig().range_noise_scale)
        normalised = error[:, :3] / expected
        # median |z| of a standard normal is 0.674, 0.70 with the 5% outliers at 3 sigma; pooled
        # over the three axes so that a class with a few hundred detections gives a stable figure
        median = np.median(np.abs(normalised))
        assert 0.6 < median < 0.82, (category, median)
        # no systematic offset (a frame off would be ~5 sigma); a few hundred samples with outliers
        assert np.abs(np.mean(normalised, axis=0)).max() < 0.5, category
        size_median = np.median(np.abs(error[:, 3:6]), axis=0) / np.array(cls.size_std)
        assert np.all((size_median > 0.5) & (size_median < 0.9)), (category, size_median)
        # true detections score high, clutter low (PointRCNN: Car TP median ~9, clutter ~0.8)
        tp, fp = np.median(dets.score[hit]), np.median(dets.score[~hit])
        assert tp > fp + 2.5, (category, tp, fp)
        assert (~hit).sum() > 50, category  # false positives exist
        assert dets.score.min() >= -1.0 and dets.score.max() <= cls.score_max


def test_recall_falls_with_distance_like_pointrcnn(written):
    root, _ = written
    labels = _labels(root)
    dets = kitti.read_detections(root / "detections" / "pointrcnn_Car" / "0000.txt")
    match, gt_boxes, _ = _match(labels, dets, ("Car",))
    found = np.zeros(len(labels), bool)
    found[match[match >= 0]] = True
    clear = (labels.obj_type == "Car") & (labels.occluded == 0) & (labels.truncated == 0)
    rng = np.hypot(gt_boxes[:, 0], gt_boxes[:, 1])
    near, far = clear & (rng < 30), clear & (rng > 55)
    assert near.sum() > 100 and far.sum() > 30
    assert found[near].mean() > 0.85
    assert found[far].mean() < found[near].mean() - 0.05


def test_scene_actors_never_overlap_each_other_or_the_ego(sequence):
    scene = sequence.scene
    for t in np.arange(0.0, 40.0, 0.5):
        boxes = scene.actor_boxes(t)
        overlap = boxes_iou_bev(boxes, boxes)
        np.fill_diagonal(overlap, 0.0)
        assert overlap.max() == 0.0, t
        assert boxes_iou_bev(scene.ego_box(t)[None], boxes).max() == 0.0, t


def test_ego_drives_within_its_comfort_limits(sequence):
    config = sequence.scene.config
    road, ego = sequence.scene.road, sequence.scene.ego
    times = np.arange(0.0, 40.0, 0.1)
    x, y, yaw = ego.state(times)
    speed = np.hypot(np.gradient(x, 0.1), np.gradient(y, 0.1))
    yaw_rate = np.gradient(np.unwrap(yaw), 0.1)
    # within 15%: finite differences, and the curvature steps where arcs meet straights
    assert np.abs(speed * yaw_rate).max() < config.ego_lateral_accel * 1.15
    assert np.gradient(speed, 0.1).max() < config.ego_accel * 1.15
    assert speed.max() <= config.ego_cruise_speed + 1e-6
    # the ego waits before the crosswalk while the two pedestrians cross in front of it
    waiting = speed < 0.01
    stop_xy = road.frenet_to_world(config.crosswalk_s - config.ego_stop_before_crosswalk, -1.5 * config.lane_width)
    assert np.hypot(x[waiting] - stop_xy[0], y[waiting] - stop_xy[1]).max() < 0.05


def test_static_geometry_stays_clear_of_every_road_user(sequence):
    scene = sequence.scene
    ground = np.isin(scene.static_kinds, ("building", "wall", "pole", "tree_trunk", "island"))
    static = scene.static_boxes[ground]
    assert len(static) > 50
    moving = np.array([not a.parked for a in scene.actors])
    for t in np.arange(0.0, 40.0, 0.5):
        boxes = np.concatenate([scene.actor_boxes(t)[moving], scene.ego_box(t)[None]])
        assert boxes_iou_bev(boxes, static).max() == 0.0, t


def test_corridor_scene_is_a_straight_road_beside_one_wall():
    from nodes.detector_replay.synth.scene import build_scene, corridor_config

    scene = build_scene(corridor_config(duration=20.0), seed=1)
    assert set(scene.static_kinds.tolist()) == {"wall"}
    walls = scene.static_boxes
    assert np.all(walls[:, 1] > 10.0)  # all on the left of the road (which runs along +x)
    assert all(a.role != "ambient" for a in scene.actors)
    poses = scene.ego_pose(np.arange(0.0, 20.0, 0.1))
    np.testing.assert_allclose(poses[:, 1, 3], -5.25)  # right lane, straight ahead
    np.testing.assert_allclose(poses[:, :3, :3], np.tile(np.eye(3), (200, 1, 1)), atol=1e-12)


def test_scene_exposes_ego_poses_static_geometry_and_scripted_situations(sequence):
    scene = sequence.scene
    times = np.arange(0.0, 40.0, 0.1)
    poses = scene.ego_pose(times)
    assert poses.shape == (400, 4, 4)
    np.testing.assert_allclose(poses[:, 2, 3], 1.73)
    yaw = np.unwrap(np.arctan2(poses[:, 1, 0], poses[:, 0, 0]))
    assert math.degrees(yaw.min()) < -85.0  # the right turn
    assert math.degrees(yaw.max() - yaw.min()) > 200.0  # and the roundabout-like bend
    speed = scene.ego.speed(times)
    assert speed.max() > 10.0 and (speed < 0.05).sum() >= 30  # cruising, and waiting at the crossing
    # the world already moves before the first frame (a LiDAR sweep around t = 0 needs it)
    np.testing.assert_allclose(scene.ego.speed(np.array([-0.05, 0.0])), 11.0)
    np.testing.assert_allclose(scene.ego_pose(-0.05)[:3, 3], scene.ego_pose(0.0)[:3, 3] - [0.55, 0.0, 0.0], atol=1e-9)
    kinds = Counter(scene.static_kinds.tolist())
    for kind in ("building", "pole", "tree_trunk", "tree_crown", "island", "parked_vehicle"):
        assert kinds[kind] > 0, kind
    parked = [p for p in scene.static if p.kind == "parked_vehicle"]
    index_of = {int(a): i for i, a in enumerate(scene.actor_ids)}
    for p in parked:
        np.testing.assert_allclose(scene.actor_boxes(12.3)[index_of[p.actor_id]], p.box, atol=1e-9)
    roles = Counter(a.role for a in scene.actors)
    for role in ("crossing", "overtaking", "overtaken", "cut_in", "lead", "pull_out"):
        assert roles[role] >= 1, role
    assert roles["crossing"] == 2
    crossing = [i for i, a in enumerate(scene.actors) if a.role == "crossing"]
    gaps = [np.hypot(*(scene.actor_boxes(t)[crossing[0], :2] - scene.actor_boxes(t)[crossing[1], :2])) for t in times]
    assert min(gaps) < 1.5  # the two pedestrians pass close to each other
    leaving = next(i for i, a in enumerate(scene.actors) if a.role == "pull_out")
    speed_out = scene.actors[leaving].trajectory.speed(times)
    assert speed_out[0] == 0.0 and speed_out.max() > 5.0  # stands parked, then drives off
    track = scene.actor_box_track(crossing[0], times)
    np.testing.assert_allclose(track[123], scene.actor_boxes(times[123])[crossing[0]])


def test_pose_drift_perturbs_the_poses_but_keeps_them_rigid(tmp_path):
    exact = synthesize(SynthConfig(frames=80), seed=3)
    drifting = synthesize(
        SynthConfig(frames=80, poses=PoseSensorConfig(translation_noise=0.01, yaw_noise_deg_per_m=0.02)), seed=3
    )
    key = "poses_orbslam3/0000.txt"
    assert exact.files["label_02/0000.txt"] == drifting.files["label_02/0000.txt"]
    (tmp_path / "exact.txt").write_text(exact.files[key])
    (tmp_path / "drift.txt").write_text(drifting.files[key])
    p_exact, p_drift = kitti.read_poses(tmp_path / "exact.txt"), kitti.read_poses(tmp_path / "drift.txt")
    error = np.linalg.norm(p_exact[:, :3, 3] - p_drift[:, :3, 3], axis=1)
    travelled = np.linalg.norm(np.diff(p_exact[:, :3, 3], axis=0), axis=1).sum()
    assert error[0] == 0.0 and 0.0 < error[-1] < 0.05 * travelled
    rot = p_drift[:, :3, :3]
    np.testing.assert_allclose(rot @ rot.transpose(0, 2, 1), np.tile(np.eye(3), (len(rot), 1, 1)), atol=1e-8)


def test_cli_writes_sequences_and_reports(tmp_path, capsys):
    assert main(["synth", "--out", str(tmp_path), "--frames", "30", "--sequences", "2", "--seed", "5"]) == 0
    out = capsys.readouterr().out
    assert "sequence 0000 (seed 5): 30 frames" in out and "sequence 0001 (seed 6): 30 frames" in out
    assert "detections: Car" in out
    assert kitti.read_seqmap(tmp_path / "seqmap.txt") == {"0000": 30, "0001": 30}
    assert (tmp_path / "label_02" / "0000.txt").read_text() != (tmp_path / "label_02" / "0001.txt").read_text()
    assert main(["synth", "--out", str(tmp_path), "--frames", "0"]) == 2
    assert main(["synth", "--out", str(tmp_path / "corridor"), "--frames", "20", "--scene", "corridor"]) == 0
    assert kitti.read_seqmap(tmp_path / "corridor" / "seqmap.txt") == {"0000": 20}
