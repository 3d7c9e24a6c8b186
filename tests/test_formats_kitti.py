import subprocess
import sys

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.formats import kitti
from pipeline.formats.dataset import KittiLayout, read_detection_frames

GOOD_ROW = "0,2,298.3125,165.1800,458.2292,293.4391,8.2981,1.9605,1.8137,4.7549,-4.5720,1.8435,13.5308,-2.1125,-1.7867"


def test_camera_ego_box_round_trip():
    rng = np.random.default_rng(0)
    hwl = rng.uniform(0.5, 4, (20, 3))
    xyz = rng.uniform(-20, 20, (20, 3))
    ry = rng.uniform(-np.pi, np.pi, 20)
    boxes = kitti.kitti_to_ego_boxes(hwl, xyz, ry)
    # geometric centre is h/2 above the bottom face: camera y points down, ego z up
    np.testing.assert_allclose(boxes[:, 2], -xyz[:, 1] + hwl[:, 0] / 2)
    np.testing.assert_allclose(boxes[:, 0], xyz[:, 2])
    # ry = 0 faces camera x (right), which is ego -y: yaw -pi/2
    assert kitti.kitti_to_ego_boxes([[1, 1, 1]], [[0, 0, 0]], [0.0])[0, 6] == pytest.approx(-np.pi / 2)
    hwl2, xyz2, ry2 = kitti.ego_to_kitti_boxes(boxes)
    np.testing.assert_allclose(hwl2, hwl)
    np.testing.assert_allclose(xyz2, xyz, atol=1e-12)
    np.testing.assert_allclose(np.cos(ry2 - ry), 1.0)


def test_read_detections(tmp_path):
    path = tmp_path / "0000.txt"
    path.write_text(GOOD_ROW + "\n" + GOOD_ROW.replace("0,2,", "3,1,", 1) + "\n")
    dets = kitti.read_detections(path)
    assert len(dets) == 2 and list(dets.frame) == [0, 3] and list(dets.type_id) == [2, 1]
    assert dets.hwl[0].tolist() == [1.9605, 1.8137, 4.7549]
    rows = kitti.frame_rows(dets.frame, 5)
    assert [list(r) for r in rows] == [[0], [], [], [1], []]
    np.testing.assert_allclose(dets.bbox2d[0], [298.3125, 165.18, 458.2292, 293.4391])
    assert dets.alpha[0] == -1.7867


def test_detection_frames_merge_categories_in_order(tmp_path):
    (tmp_path / "label_02").mkdir()
    (tmp_path / "label_02" / "0000.txt").write_text("")
    for category, type_id in (("Car", 2), ("Pedestrian", 1)):
        folder = tmp_path / "detections" / f"pointrcnn_{category}"
        folder.mkdir(parents=True)
        (folder / "0000.txt").write_text(GOOD_ROW.replace("0,2,", f"1,{type_id},", 1) + "\n")
    frames = read_detection_frames(KittiLayout(tmp_path), "0000", "pointrcnn", ["Pedestrian", "Car"], 3)
    assert [f.classes for f in frames] == [[], ["Pedestrian", "Car"], []]
    assert (
        frames[1].boxes.shape == (2, 7)
        and frames[1].bbox2d.shape == (2, 4)
        and frames[1].alpha.tolist() == [-1.7867] * 2
    )
    with pytest.raises(InputError, match="beyond the sequence's 1 frames"):
        read_detection_frames(KittiLayout(tmp_path), "0000", "pointrcnn", ["Car"], 1)


@pytest.mark.parametrize(
    "bad_row, message",
    [
        (GOOD_ROW.rsplit(",", 1)[0], "expected 15 comma-separated columns"),
        (GOOD_ROW.replace("1.8137", "nan"), "column 'w' is nan"),
        (GOOD_ROW.replace("4.7549", "-4.7549"), "column 'l' (box size) must be positive"),
        (GOOD_ROW.replace("0,2,", "0,7,", 1), "column 'type' must be one of"),
    ],
)
def test_malformed_detection_rows_name_file_and_line(tmp_path, bad_row, message):
    path = tmp_path / "0000.txt"
    path.write_text(GOOD_ROW + "\n" + bad_row + "\n")
    with pytest.raises(InputError) as info:
        kitti.read_detections(path)
    assert str(info.value).startswith(f"{path}:2: ")
    assert message in str(info.value)


def test_tracking_file_column_count(tmp_path):
    path = tmp_path / "0000.txt"
    path.write_text(
        "0 1 Car 0 0 -1 1 2 3 4 1.5 1.6 3.9 1 2 10 0.1 0.5\n0 2 Car 0 0 -1 1 2 3 4 1.5 1.6 3.9 1 2 10 0.1\n"
    )
    with pytest.raises(InputError, match=r"0000.txt:2: expected 18 fields"):
        kitti.read_tracking_file(path, results=True)
    table = kitti.read_tracking_file(path, results=False)
    assert len(table) == 2 and np.isnan(table.score[1]) and table.score[0] == 0.5


def test_poses_and_calib(kitti_root):
    poses = kitti.read_poses(kitti_root / "poses_orbslam3" / "0000.txt")
    assert poses.shape == (154, 4, 4)
    np.testing.assert_allclose(poses[0], np.eye(4))
    R = poses[10, :3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
    calib = kitti.read_calib(kitti_root / "calib" / "0000.txt")
    C = calib.cam_from_imu
    assert C.shape == (4, 4) and abs(np.linalg.det(C[:3, :3]) - 1) < 1e-3
    # ego axes: the camera's forward z is ego x, so camera poses driving forward move along ego x
    ego = kitti.camera_poses_to_ego(poses)
    assert ego[-1, 0, 3] > 10 and abs(ego[-1, 2, 3]) < 5


def test_malformed_pose_row(tmp_path):
    path = tmp_path / "p.txt"
    path.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(InputError, match=r"p.txt:2: a pose row needs 12 numbers"):
        kitti.read_poses(path)


def test_track_cli_rejects_bad_detections_and_writes_nothing(tmp_path, kitti_root):
    """A bad row in the second sequence: exit 2, file:line named, and no output at all."""
    data = tmp_path / "data"
    det_dir = data / "detections" / "pointrcnn_Car"
    for d in (data / "label_02", det_dir):
        d.mkdir(parents=True)
    for seq in ("0000", "0002"):
        (data / "label_02" / f"{seq}.txt").write_text((kitti_root / "label_02" / f"{seq}.txt").read_text())
        (det_dir / f"{seq}.txt").write_text((kitti_root / "detections" / "pointrcnn_Car" / f"{seq}.txt").read_text())
    lines = (det_dir / "0002.txt").read_text().splitlines()
    fields = lines[40].split(",")
    fields[9] = "-1.5"  # l
    lines[40] = ",".join(fields)
    (det_dir / "0002.txt").write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "mot3d.cli", "track", "--data", str(data), "--categories", "Car", "--out", str(out)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert f"{det_dir / '0002.txt'}:41: column 'l' (box size) must be positive, found -1.5" in proc.stderr
    assert not out.exists()
