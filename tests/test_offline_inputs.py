"""Bad offline input stops a command before any work: exit code 2, a message naming the file and
line (or the path and option), and no output at all — one test per case of issue 15's list."""

from __future__ import annotations

import os
import socket
import stat
import time

import numpy as np
import pytest

from mot3d.cli import main
from pipeline import bus
from pipeline.errors import InputError
from pipeline.formats import kitti
from pipeline.formats.text import read_text

LABEL = "{f} 1 Car 0 0 -1.5 100 100 200 200 1.5 1.8 4.0 0.0 1.6 10.0 0.0"
RESULT = "{f} 7 Car 0 0 -1.5 100 100 200 200 1.5 1.8 4.0 0.0 1.6 10.0 0.0 3.5"
DETECTION = "{f},2,100,100,200,200,3.5,1.5,1.8,4.0,0.0,1.6,10.0,0.0,-1.5"
IDENTITY_POSE = "1 0 0 0 0 1 0 0 0 0 1 0"
FRAMES = 4


def _dataset(tmp_path, seqs=("0000", "0001"), seqmap=True):
    """A tiny KITTI-layout data set (one car per frame), its detections, poses, calibration and
    results of a perfect tracker."""
    data, results = tmp_path / "data", tmp_path / "results"
    for folder in ("label_02", "detections/pointrcnn_Car", "poses_orbslam3", "calib"):
        (data / folder).mkdir(parents=True)
    results.mkdir()
    p2 = np.array([[700.0, 0, 600, 0], [0, 700, 180, 0], [0, 0, 1, 0]])
    for seq in seqs:
        (data / "label_02" / f"{seq}.txt").write_text("".join(LABEL.format(f=f) + "\n" for f in range(FRAMES)))
        (data / "detections/pointrcnn_Car" / f"{seq}.txt").write_text(
            "".join(DETECTION.format(f=f) + "\n" for f in range(FRAMES))
        )
        (data / "poses_orbslam3" / f"{seq}.txt").write_text((IDENTITY_POSE + "\n") * FRAMES)
        (data / "calib" / f"{seq}.txt").write_text(kitti.format_calib(p2, np.eye(3), np.eye(4), np.eye(4)))
        (results / f"{seq}.txt").write_text("".join(RESULT.format(f=f) + "\n" for f in range(FRAMES)))
    if seqmap:
        (data / "seqmap.txt").write_text("".join(f"{s} empty 000000 {FRAMES:06d}\n" for s in seqs))
    return data, results


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.err


def _track(capsys, data, out, *extra):
    return _run(capsys, "track", "--data", data, "--categories", "Car", "--jobs", 1, "--out", out, *extra)


def _eval(capsys, data, results, *extra):
    return _run(capsys, "eval", "--data", data, "--results", results, "--categories", "Car", *extra)


def _replace_line(path, number: int, text: str | bytes) -> None:
    lines = path.read_bytes().splitlines()
    lines[number - 1] = text if isinstance(text, bytes) else text.encode()
    path.write_bytes(b"\n".join(lines) + b"\n")


def test_the_tiny_dataset_tracks_and_evaluates(tmp_path, capsys):
    """The baseline of the cases below: the same inputs, unbroken, work."""
    data, results = _dataset(tmp_path)
    code, err = _track(capsys, data, tmp_path / "out", "--ego", "orbslam3")
    assert code == 0 and "error" not in err
    assert len((tmp_path / "out" / "data_0" / "0001.txt").read_text().splitlines()) == FRAMES
    code, err = _eval(capsys, data, results, "--json", tmp_path / "m.json", "--plots", tmp_path / "plots")
    assert code == 0 and "error" not in err
    assert (tmp_path / "m.json").is_file() and len(list((tmp_path / "plots").glob("*_recall_curve_*.png"))) == 6
    assert (tmp_path / "plots" / "summary_car_3d_0.25.png").is_file()


# -- non-UTF-8 bytes ---------------------------------------------------------------------------


def test_non_utf8_detections(tmp_path, capsys):
    data, _ = _dataset(tmp_path)
    path = data / "detections/pointrcnn_Car/0001.txt"
    _replace_line(path, 3, DETECTION.format(f=2).encode() + b"\xff")
    code, err = _track(capsys, data, tmp_path / "out")
    assert code == 2 and f"{path}:3: not UTF-8 text: byte 0xff" in err
    assert not (tmp_path / "out").exists()


def test_non_utf8_results(tmp_path, capsys):
    data, results = _dataset(tmp_path)
    _replace_line(results / "0001.txt", 2, b"1 7 Car\xe9 0 0")
    code, err = _eval(capsys, data, results, "--json", tmp_path / "m.json")
    assert code == 2 and f"{results / '0001.txt'}:2: not UTF-8 text: byte 0xe9" in err
    assert not (tmp_path / "m.json").exists()


def test_non_utf8_launch_file(tmp_path, capsys):
    path = tmp_path / "launch.yaml"
    path.write_bytes(b"endpoint: auto\nnodes:\n  - name: caf\xe9\n    node: evaluator\n")
    code, err = _run(capsys, "launch", path)
    assert code == 2 and f"{path}:3: not UTF-8 text: byte 0xe9" in err


def test_non_utf8_seqmap_names_line_and_column(tmp_path):
    path = tmp_path / "seqmap.txt"
    path.write_bytes(b"0000 empty 000000 000004\n\x80\n")
    with pytest.raises(InputError, match=r"seqmap.txt:2: not UTF-8 text: byte 0x80 at column 1"):
        read_text(path)


# -- sizes that would cost all the memory ------------------------------------------------------


def test_label_frame_of_9e9_without_a_seqmap(tmp_path, capsys):
    data, results = _dataset(tmp_path, seqmap=False)
    label = data / "label_02" / "0000.txt"
    _replace_line(label, 2, LABEL.format(f=9000000000))
    start = time.monotonic()
    code, err = _eval(capsys, data, results, "--json", tmp_path / "m.json")
    assert code == 2 and f"{label}:2: frame 9000000000 is out of range (must be at least 0 and below 1,000,000)" in err
    code, err = _track(capsys, data, tmp_path / "out")
    assert code == 2 and f"{label}:2: frame 9000000000 is out of range" in err
    assert time.monotonic() - start < 30  # no attempt at allocating a 9e9-frame sequence
    assert not (tmp_path / "m.json").exists() and not (tmp_path / "out").exists()


def test_seqmap_with_an_absurd_frame_count(tmp_path, capsys):
    data, results = _dataset(tmp_path)
    (data / "seqmap.txt").write_text("0000 empty 000000 000004\n0001 empty 000000 9000000000\n")
    code, err = _eval(capsys, data, results)
    assert code == 2 and f"{data / 'seqmap.txt'}:2: 9000000000 frames: a sequence must have fewer than 1,000,000" in err


# -- poses -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "row, problem",
    [
        ("0 0 0 0 0 0 0 0 0 0 0 0", "is not orthonormal"),
        ("2 0 0 0 0 2 0 0 0 0 2 0", "is not orthonormal"),
        ("-1 0 0 0 0 1 0 0 0 0 1 0", "is not a rotation (determinant -1"),
    ],
)
def test_pose_row_that_is_not_a_rotation(tmp_path, capsys, row, problem):
    data, _ = _dataset(tmp_path)
    path = data / "poses_orbslam3" / "0001.txt"
    _replace_line(path, 3, row)
    code, err = _track(capsys, data, tmp_path / "out", "--ego", "orbslam3")
    assert code == 2 and f"{path}:3: the pose's rotation (columns 1-3, 5-7, 9-11) {problem}" in err
    assert not (tmp_path / "out").exists()


def test_poses_within_the_rotation_tolerance_are_read(tmp_path, kitti_root):
    c, s = np.cos(0.3), np.sin(0.3)
    path = tmp_path / "poses.txt"
    path.write_text(f"{IDENTITY_POSE}\n{c:.4f} 0 {s:.4f} 1.5 0 1 0 0.2 {-s:.4f} 0 {c:.4f} 7.25\n")  # 4 digits
    np.testing.assert_allclose(kitti.read_poses(path)[1, :3, 3], [1.5, 0.2, 7.25])
    for seq in ("0000", "0020"):  # ORB-SLAM3's poses of the train split
        assert len(kitti.read_poses(kitti_root / "poses_orbslam3" / f"{seq}.txt")) > 100


# -- output paths, checked before the work -----------------------------------------------------


def test_track_out_is_a_file(tmp_path, capsys):
    data, _ = _dataset(tmp_path)
    out = tmp_path / "out"
    out.write_text("keep me\n")
    code, err = _track(capsys, data, out)
    assert code == 2 and f"{out}: --out must be a folder, but this is a file" in err
    assert out.read_text() == "keep me\n"


def test_track_result_file_that_is_a_folder(tmp_path, capsys):
    data, _ = _dataset(tmp_path)
    (tmp_path / "out" / "data_0" / "0001.txt").mkdir(parents=True)
    code, err = _track(capsys, data, tmp_path / "out")
    assert (
        code == 2 and f"{tmp_path / 'out' / 'data_0' / '0001.txt'}: --out must be a file, but this is a folder" in err
    )
    assert not (tmp_path / "out" / "data_0" / "0000.txt").exists()  # nothing written, not even the good sequence


def test_track_out_under_a_file(tmp_path, capsys):
    data, _ = _dataset(tmp_path)
    (tmp_path / "file").write_text("")
    code, err = _track(capsys, data, tmp_path / "file" / "out")
    assert code == 2 and f"--out: cannot create a folder under {tmp_path / 'file'}, which is a file" in err


def test_eval_json_is_a_folder(tmp_path, capsys):
    data, results = _dataset(tmp_path)
    (tmp_path / "m.json").mkdir()
    code, err = _eval(capsys, data, results, "--json", tmp_path / "m.json", "--plots", tmp_path / "plots")
    assert code == 2 and f"{tmp_path / 'm.json'}: --json must be a file, but this is a folder" in err
    assert not (tmp_path / "plots").exists()


def test_eval_plots_is_a_file(tmp_path, capsys):
    data, results = _dataset(tmp_path)
    (tmp_path / "plots").write_text("")
    code, err = _eval(capsys, data, results, "--json", tmp_path / "m.json", "--plots", tmp_path / "plots")
    assert code == 2 and f"{tmp_path / 'plots'}: --plots must be a folder, but this is a file" in err
    assert not (tmp_path / "m.json").exists()


def test_eval_results_file_that_is_a_folder(tmp_path, capsys):
    data, results = _dataset(tmp_path)
    (results / "0001.txt").unlink()
    (results / "0001.txt").mkdir()
    code, err = _eval(capsys, data, results, "--json", tmp_path / "m.json")
    assert code == 2 and f"{results / '0001.txt'}: results file for this sequence is a folder, not a file" in err
    assert not (tmp_path / "m.json").exists()


def test_eval_results_folder_that_is_a_file(tmp_path, capsys):
    data, results = _dataset(tmp_path)
    code, err = _eval(capsys, data, results / "0000.txt", "--json", tmp_path / "m.json")
    assert code == 2 and f"{results / '0000.txt'}: the results folder does not exist or is not a folder" in err
    assert not (tmp_path / "m.json").exists()


# -- values mot3d eval accepted silently -------------------------------------------------------


@pytest.mark.parametrize(
    "row, message",
    [
        (
            "2 7 Car 0 0 -1.5 100 100 200 200 -1.5 1.8 4.0 0.0 1.6 10.0 0.0 3.5",
            "box size (h w l) must be positive, found -1.5 1.8 4",
        ),
        (
            "2 7 Car 0 0 -1.5 100 100 200 200 1.5 1.8 0 0.0 1.6 10.0 0.0 3.5",
            "box size (h w l) must be positive, found 1.5 1.8 0",
        ),
        (
            "2 2.5 Car 0 0 -1.5 100 100 200 200 1.5 1.8 4.0 0.0 1.6 10.0 0.0 3.5",
            "track id must be an integer, found 2.5",
        ),
        (
            "2 1e19 Car 0 0 -1.5 100 100 200 200 1.5 1.8 4.0 0.0 1.6 10.0 0.0 3.5",
            "track id 1e+19 is out of range (must be at least -9,007,199,254,740,992",
        ),
        (
            "2 9007199254740993 Car 0 0 -1.5 100 100 200 200 1.5 1.8 4.0 0 1.6 10 0 3.5",
            "track id 9007199254740992 is out of range",
        ),
        ("2.5 7 Car 0 0 -1.5 100 100 200 200 1.5 1.8 4.0 0.0 1.6 10.0 0.0 3.5", "frame must be an integer, found 2.5"),
    ],
)
def test_bad_result_values_are_rejected(tmp_path, capsys, row, message):
    data, results = _dataset(tmp_path)
    _replace_line(results / "0001.txt", 3, row)
    code, err = _eval(capsys, data, results, "--json", tmp_path / "m.json")
    assert code == 2 and f"{results / '0001.txt'}:3: {message}" in err
    assert not (tmp_path / "m.json").exists()


def test_sizes_of_2d_evaluated_rows_with_2d_boxes_are_not_needed(tmp_path, capsys):
    """KITTI's 2D tracking results write -1 for the 3D values: --iou 2d does not use them."""
    data, results = _dataset(tmp_path)
    _replace_line(results / "0001.txt", 3, "2 7 Car 0 0 -10 100 100 200 200 -1 -1 -1 -1000 -1000 -1000 -10 3.5")
    code, err = _eval(capsys, data, results, "--iou", "2d")
    assert code == 0 and "error" not in err


def test_fractional_label_id(tmp_path, capsys):
    data, results = _dataset(tmp_path)
    label = data / "label_02" / "0000.txt"
    _replace_line(label, 4, LABEL.format(f=3).replace(" 1 Car", " 1.5 Car"))
    code, err = _eval(capsys, data, results)
    assert code == 2 and f"{label}:4: track id must be an integer, found 1.5" in err


# -- minor ones --------------------------------------------------------------------------------


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_outputs_honour_the_umask(tmp_path, capsys, umask, mode):
    data, _ = _dataset(tmp_path)
    old = os.umask(umask)
    try:
        kitti.write_text_atomic(tmp_path / "a" / "x.txt", "x\n")
        code, _ = _track(capsys, data, tmp_path / "out")
    finally:
        os.umask(old)
    assert code == 0
    assert stat.S_IMODE((tmp_path / "a" / "x.txt").stat().st_mode) == mode
    assert stat.S_IMODE((tmp_path / "out" / "data_0" / "0000.txt").stat().st_mode) == mode


def test_detection_beyond_the_sequence_names_its_line(tmp_path, capsys):
    data, _ = _dataset(tmp_path)
    path = data / "detections/pointrcnn_Car/0001.txt"
    _replace_line(path, 2, DETECTION.format(f=FRAMES + 5))
    code, err = _track(capsys, data, tmp_path / "out")
    assert code == 2 and f"{path}:2: detection frame 9 is beyond the sequence's 4 frames" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", ["eval", "track"])
def test_seqs_naming_no_sequence(tmp_path, capsys, command):
    data, results = _dataset(tmp_path)
    if command == "eval":
        code, err = _eval(capsys, data, results, "--seqs", ",", "--json", tmp_path / "m.json")
    else:
        code, err = _track(capsys, data, tmp_path / "out", "--seqs", " , ")
    assert code == 2 and "names no sequence" in err
    assert not (tmp_path / "m.json").exists() and not (tmp_path / "out").exists()


def test_record_info_of_an_empty_file(tmp_path, capsys):
    path = tmp_path / "recording.mcap"
    path.write_bytes(b"")
    code, err = _run(capsys, "record", "--info", path)
    assert code == 2 and f"{path}: not an MCAP recording: it ends before its first record (0 bytes)" in err


@pytest.mark.pipeline
def test_a_taken_port_names_the_endpoint(tmp_path, capsys):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        endpoint = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        with pytest.raises(InputError, match=f"the hub cannot listen on {endpoint}: .*Address already in use"):
            bus.open_hub(endpoint)
        path = tmp_path / "launch.yaml"
        path.write_text("nodes:\n  - node: evaluator\n")
        code, err = _run(capsys, "launch", path, "--endpoint", endpoint)
    assert code == 2 and f"the hub cannot listen on {endpoint}" in err and "Traceback" not in err
