"""The ego_motion core: KISS-ICP odometry on simulated scans, deskewing, the reliability checks."""

from __future__ import annotations

import numpy as np
import pytest

from nodes.detector_replay.synth.lidar import LidarSimulator
from nodes.detector_replay.synth.scene import SCENES, build_scene
from nodes.ego_motion.core import EgoMotionEstimator
from nodes.ego_motion.lie import apply_twist_fractions, orthonormalize, rotation_angle, se3_exp, se3_log
from nodes.ego_motion.odometry_metrics import rigid_alignment, trajectory_metrics
from nodes.ego_motion.settings import EgoMotionConfig


def drive(scene_name: str, frames: int, start: float = 0.0):
    scene = build_scene(SCENES[scene_name](duration=start + frames / 10.0 + 0.5), seed=0)
    simulator = LidarSimulator(scene)
    estimator = EgoMotionEstimator()
    first = np.linalg.inv(scene.ego_pose(start))
    estimates, truth = [], []
    for frame in range(frames):
        t = start + frame / 10.0
        scan = simulator.scan(t)
        estimates.append(estimator.update(scan.points, scan.times))
        truth.append(first @ scene.ego_pose(t))
    return estimates, truth


def test_se3_exp_log_and_twist_fractions_agree():
    twist = np.array([0.02, -0.03, 0.2, 1.1, 0.1, -0.05])
    pose = se3_exp(twist)
    assert np.allclose(se3_log(pose), twist, atol=1e-12)
    assert np.allclose(se3_exp(0.5 * twist) @ se3_exp(0.5 * twist), pose, atol=1e-12)
    rng = np.random.default_rng(0)
    points, fractions = rng.normal(size=(50, 3)) * 20.0, rng.uniform(-0.5, 0.5, 50)
    expected = np.array([(se3_exp(s * twist) @ np.append(p, 1.0))[:3] for p, s in zip(points, fractions)])
    assert np.allclose(apply_twist_fractions(points, fractions, twist), expected, atol=1e-9)
    assert np.allclose(apply_twist_fractions(points, fractions, np.zeros(6)), points)


def test_orthonormalize_repairs_a_drifted_rotation():
    pose = se3_exp(np.array([0.1, 0.2, -0.3, 1.0, 2.0, 3.0]))
    noisy = pose.copy()
    noisy[:3, :3] += 1e-3 * np.arange(9).reshape(3, 3)
    fixed = orthonormalize(noisy)
    assert np.allclose(fixed[:3, :3] @ fixed[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.linalg.det(fixed[:3, :3]) == pytest.approx(1.0)
    assert rotation_angle(np.linalg.inv(pose) @ fixed) < 5e-3


def test_town_drive_is_tracked_and_reliable():
    # 3 s of the town drive once the ego is under way (the map has settled; see mot3d bench ego)
    estimates, truth = drive("default", 30, start=1.0)
    assert np.array_equal(estimates[0].pose, np.eye(4))
    assert all(e.reliable for e in estimates), [e.reason for e in estimates if not e.reliable]
    assert min(e.observability for e in estimates) > 0.1
    travelled = np.linalg.norm(truth[-1][:3, 3])
    assert travelled > 25.0
    # frame-to-frame motion after the first second matches the truth to a few centimetres (6.4 cm at
    # most with max_points_per_voxel 10, while the whole-run drift improves: see mot3d bench ego)
    steps = [
        np.linalg.inv(np.linalg.inv(truth[k - 1]) @ truth[k])
        @ (np.linalg.inv(estimates[k - 1].pose) @ estimates[k].pose)
        for k in range(10, len(truth))
    ]
    assert max(np.linalg.norm(s[:3, 3]) for s in steps) < 0.07
    assert max(np.degrees(rotation_angle(s)) for s in steps) < 0.3
    end_error = np.linalg.norm(estimates[-1].pose[:3, 3] - truth[-1][:3, 3])
    assert end_error < 0.03 * travelled


def test_corridor_poses_are_flagged_unreliable_within_a_few_frames():
    estimates, truth = drive("corridor", 8, start=1.0)
    flagged = [not e.reliable for e in estimates]
    assert all(flagged[3:]), [(e.observability, e.reason) for e in estimates]
    assert all("degenerate" in e.reason for e in estimates[3:])
    assert max(e.observability for e in estimates) < EgoMotionConfig().min_observability
    # the along-road translation is what goes unobserved
    assert np.linalg.norm(estimates[-1].pose[:3, 3] - truth[-1][:3, 3]) > 0.5


def test_too_few_or_invalid_points_predict_the_pose_and_flag_it():
    estimator = EgoMotionEstimator(EgoMotionConfig(min_points=100))
    rng = np.random.default_rng(1)
    points = rng.uniform(-30.0, 30.0, size=(50, 4)).astype(np.float32)
    points[:10, 0] = np.nan
    estimate = estimator.update(points, np.zeros(50, dtype=np.float32))
    assert not estimate.reliable and "40 valid points" in estimate.reason
    assert np.array_equal(estimate.pose, np.eye(4))
    # the odometry keeps its state valid: a rigid (orthonormal) pose
    rotation = estimator.odometry.last_pose[:3, :3]
    assert np.allclose(rotation @ rotation.T, np.eye(3))


def test_trajectory_metrics_on_a_known_error():
    # a straight 200 m drive, estimated 1 % short
    truth = [se3_exp(np.array([0, 0, 0, 2.0 * k, 0, 0])) for k in range(101)]
    estimated = [se3_exp(np.array([0, 0, 0, 1.98 * k, 0, 0])) for k in range(101)]
    metrics = trajectory_metrics(estimated, truth)
    assert metrics.path_length == pytest.approx(200.0)
    assert metrics.translation_percent == pytest.approx(1.0, rel=1e-6)
    assert metrics.rotation_deg_per_100m == pytest.approx(0.0, abs=1e-6)
    assert metrics.end_error == pytest.approx(2.0)
    # a rigidly moved copy of a trajectory aligns back exactly
    points = np.random.default_rng(2).normal(size=(20, 3))
    moved = points @ se3_exp(np.array([0.1, -0.2, 0.3, 0, 0, 0]))[:3, :3].T + np.array([5.0, -1.0, 2.0])
    assert np.allclose(rigid_alignment(moved, points), points)
