"""KISS-ICP ego poses on data in the KITTI velodyne layout: the frame conversion LiDAR -> boxes'
frame (replay publishes the extrinsic, the ego_motion node conjugates), checked against the
synthetic ground-truth poses."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from test_ego_motion_node import RecordingBus

from nodes.detector_replay.node import Replay, load_frames
from nodes.detector_replay.settings import DetectorReplayConfig
from nodes.ego_motion.node import EgoMotionNode, in_ego_frame
from nodes.ego_motion.settings import EgoMotionNodeConfig
from pipeline import bus, codecs
from pipeline.formats import kitti
from pipeline.formats.dataset import KittiLayout

TURN_FRAMES = 80  # the default scene's first 90-degree turn ends at about frame 80
TURN_START = 35


class ReplayBus(RecordingBus):
    name = "detector_replay"

    def maybe_publish_health(self) -> None:
        pass


@pytest.fixture(scope="module")
def lidar_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("lidar") / "data"
    done = subprocess.run(
        [sys.executable, "-m", "mot3d.cli", "synth", "--out", str(root), "--frames", str(TURN_FRAMES), "--lidar"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    return root


def kiss_icp_poses(root) -> list[codecs.EgoPose]:
    """What the replay publishes for sequence 0000, through the ego_motion node."""
    layout = KittiLayout(root)
    config = DetectorReplayConfig(data=str(root))
    replay_bus, ego_bus = ReplayBus(), RecordingBus()
    Replay(config, replay_bus, []).publish_sequence(load_frames(layout, "0000", config, TURN_FRAMES), ["0000"])
    ego = EgoMotionNode(EgoMotionNodeConfig(), ego_bus)
    for key, message in replay_bus.messages:
        if key == "mot/0000/points":
            ego.handle(bus.Received(key, message))
    return [m for key, m in ego_bus.messages if key == "mot/0000/pose/kiss-icp"]


def test_conjugation_moves_the_pose_to_the_mounted_frame():
    yaw = np.radians(90.0)
    sensor_motion = np.eye(4)
    sensor_motion[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    ego_from_sensor = np.eye(4)
    ego_from_sensor[:3, 3] = [-1.0, 0.0, 0.0]  # the ego origin 1 m ahead of the sensor
    ego_motion = in_ego_frame(sensor_motion, ego_from_sensor)
    # turning left on the spot about the sensor swings the ego origin (1 m ahead) to 1 m left of
    # the sensor: 1 m back and 1 m left of where the ego origin was
    np.testing.assert_allclose(ego_motion[:3, 3], [-1.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(ego_motion[:3, :3], sensor_motion[:3, :3])
    assert in_ego_frame(sensor_motion, None) is sensor_motion


def test_kiss_icp_poses_in_the_box_frame_agree_with_the_ground_truth(lidar_data):
    poses = kiss_icp_poses(lidar_data)
    assert [p.header.frame for p in poses] == list(range(TURN_FRAMES)) and all(p.valid for p in poses)
    truth = kitti.camera_poses_to_ego(kitti.read_poses(lidar_data / "poses_orbslam3" / "0000.txt"))
    estimated = np.array([p.matrix for p in poses])
    heading = np.degrees(np.arctan2(truth[-1][1, 0], truth[-1][0, 0]))
    assert heading < -80.0  # the run goes through the turn, where the frame matters
    ego_from_velo = kitti.ego_from_velo(kitti.read_calib(lidar_data / "calib" / "0000.txt"))
    lidar_poses = np.array([np.linalg.inv(ego_from_velo) @ p @ ego_from_velo for p in estimated])

    def turn_error(poses):
        """Translation error (m) of the motion through the turn, frame TURN_START -> last."""
        motion = np.linalg.inv(poses[TURN_START]) @ poses[-1]
        return float(np.linalg.norm((np.linalg.inv(np.linalg.inv(truth[TURN_START]) @ truth[-1]) @ motion)[:3, 3]))

    assert turn_error(estimated) < 0.25  # measured: 0.16 m
    assert turn_error(lidar_poses) > 0.4  # the LiDAR's own poses are off by the mount's lever arm (measured: 0.52 m)
    path = np.sum(np.linalg.norm(np.diff(truth[:, :3, 3], axis=0), axis=1))
    end_error = np.linalg.norm(estimated[-1, :3, 3] - truth[-1, :3, 3])
    assert end_error < 0.015 * path  # KISS-ICP's drift (measured: 0.69 m of 66 m, most of it in the first frames)
    rotation_error = [
        np.degrees(np.arccos(np.clip((np.trace(e.T @ t) - 1.0) / 2.0, -1, 1)))
        for e, t in zip(estimated[:, :3, :3], truth[:, :3, :3])
    ]
    assert max(rotation_error) < 0.5


def test_replay_publishes_times_and_the_calibration_extrinsic(lidar_data):
    layout = KittiLayout(lidar_data)
    config = DetectorReplayConfig(data=str(lidar_data))
    bus = ReplayBus()
    Replay(config, bus, []).publish_sequence(load_frames(layout, "0000", config, TURN_FRAMES), ["0000"])
    clouds = [m for key, m in bus.messages if key == "mot/0000/points"]
    assert len(clouds) == TURN_FRAMES and clouds[0].header.version == 2
    assert clouds[0].time is not None and clouds[0].time.shape == (len(clouds[0].points),)
    calib = kitti.read_calib(lidar_data / "calib" / "0000.txt")
    np.testing.assert_allclose(clouds[0].ego_from_sensor, kitti.ego_from_velo(calib))
    # the synthetic camera sits 0.27 m ahead of and 0.08 m below the LiDAR, axes aligned in the ego frame
    np.testing.assert_allclose(clouds[0].ego_from_sensor[:3, 3], [-0.27, 0.0, 0.08], atol=1e-9)


def test_a_version_1_point_cloud_still_decodes():
    obj = codecs.unpack((codecs.SCHEMA_DIR / "examples" / "point_cloud.msgpack").read_bytes())
    obj["header"]["version"] = 1
    del obj["ego_from_sensor"]
    message = codecs.from_obj(codecs.PointCloud, obj)
    assert message.ego_from_sensor is None and message.points.shape == (3, 4)
    obj["header"]["version"] = 3
    with pytest.raises(codecs.MessageError) as err:
        codecs.from_obj(codecs.PointCloud, obj)
    assert err.value.reason == "schema_version"


def run_cli(*argv, timeout=180):
    return subprocess.run([sys.executable, "-m", "mot3d.cli", *argv], capture_output=True, text=True, timeout=timeout)


@pytest.mark.pipeline
def test_mot3d_run_with_kiss_icp_poses_tracks_as_well_as_with_the_true_poses(lidar_data, tmp_path):
    import yaml

    out = {ego: tmp_path / ego for ego in ("kiss-icp", "orbslam3")}
    for ego, folder in out.items():
        # flat out: the replay goes at the pace of the ego_motion node (back-pressure on the point clouds)
        done = run_cli("run", "--data", str(lidar_data), "--ego", ego, "--out", str(folder), "--quiet", "--no-record")
        assert done.returncode == 0, done.stdout + done.stderr
    launch = yaml.safe_load((out["kiss-icp"] / "launch.yaml").read_text())
    nodes = {n["name"]: n for n in launch["nodes"]}
    assert nodes["ego_motion"]["args"]["eos_from"] == "detector_replay"
    assert nodes["tracker"]["args"] == {**nodes["tracker"]["args"], "ego": "kiss-icp", "eos_from": "ego_motion"}
    assert nodes["detector_replay"]["args"]["poses"] == "none"
    run = json.loads((out["kiss-icp"] / "run.json").read_text())
    assert run["frames_evaluated"] == {"0000": TURN_FRAMES} and run["frames_without_tracks"] == {"0000": 0}
    health = {h["node"]: h for h in json.loads((out["kiss-icp"] / "health.json").read_text())}
    assert health["ego_motion"]["published"]["mot3d.ego_pose"] == TURN_FRAMES
    assert health["tracker"]["received"]["mot3d.ego_pose"] == TURN_FRAMES
    assert health["tracker"]["extra"].get("unreliable_poses", 0) == 0
    assert health["ego_motion"]["gaps"] == {} and health["tracker"]["gaps"] == {}
    kiss, truth = (json.loads((folder / "metrics.json").read_text()) for folder in out.values())
    for cls in ("car", "pedestrian", "cyclist"):
        assert abs(kiss[cls]["sAMOTA"] - truth[cls]["sAMOTA"]) < 0.01, (cls, kiss[cls]["sAMOTA"], truth[cls]["sAMOTA"])
    assert kiss["car"]["sAMOTA"] > 0.7


def test_mot3d_run_with_kiss_icp_needs_the_velodyne_folder(tmp_path):
    data = tmp_path / "data"
    assert run_cli("synth", "--out", str(data), "--frames", "5").returncode == 0
    done = run_cli("run", "--data", str(data), "--ego", "kiss-icp", "--out", str(tmp_path / "out"))
    assert done.returncode == 2
    assert f"--ego kiss-icp needs LiDAR scans: no {data / 'velodyne' / '0000'}/" in done.stderr


@pytest.mark.pipeline
def test_bench_ego_tracking_reports_the_three_pose_sources_per_class(tmp_path):
    done = run_cli("bench", "ego", "--tracking", "--frames", "30", "--out", str(tmp_path), timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    rows = {
        line.split()[0]: line.split()
        for line in done.stdout.splitlines()
        if line.split()[:1] in (["car"], ["pedestrian"], ["cyclist"])
    }
    assert set(rows) == {"car", "pedestrian", "cyclist"}
    for cls, row in rows.items():
        kiss, truth, none = (float(v) for v in row[1:4])
        metrics = {
            ego: json.loads((tmp_path / ego / "metrics.json").read_text())[cls]["sAMOTA"]
            for ego in ("kiss-icp", "orbslam3", "none")
        }
        assert (kiss, truth, none) == tuple(round(100 * metrics[e], 2) for e in ("kiss-icp", "orbslam3", "none"))
        assert float(row[4]) == pytest.approx(kiss - truth, abs=0.011)
    assert "targets:" in done.stdout
