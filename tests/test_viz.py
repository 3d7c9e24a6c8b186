"""`mot3d viz` draws the evaluator's own verdicts: on a shared train sequence, the false positives,
misses, ID switches and fragmentations it draws are `mot3d eval`'s counts for that sequence and
class (at the best threshold)."""

from __future__ import annotations

import json
import shutil

import pytest
from PIL import Image

from mot3d.cli import main as mot3d

SEQ, FRAMES = "0017", 145


@pytest.fixture(scope="module")
def tracked(kitti_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("viz")
    # the reference tracker: its 0017 pedestrians have an id switch to draw (the default tracker has none)
    assert mot3d(["track", "--data", str(kitti_root), "--seqs", SEQ, "--mode", "reference", "--out", str(out)]) == 0
    return out / "data_0"


def test_viz_draws_the_verdicts_mot3d_eval_counts(kitti_root, tracked, tmp_path, capsys):
    metrics = tmp_path / "m.json"
    args = ["--data", str(kitti_root), "--results", str(tracked)]
    assert mot3d(["eval", *args, "--seqs", SEQ, "--categories", "Pedestrian", "--json", str(metrics)]) == 0
    evaluated = json.loads(metrics.read_text())["pedestrian"]
    drawn = tmp_path / "drawn.json"
    gif = tmp_path / "0017.gif"
    assert mot3d(["viz", *args, "--seq", SEQ, "--class", "pedestrian", "--out", str(gif), "--json", str(drawn)]) == 0
    record = json.loads(drawn.read_text())
    counts = record["drawn"]
    assert counts == {
        "false_positives": evaluated["FP"],
        "missed": evaluated["FN"],
        "id_switches": evaluated["IDS"],
        "fragmentations": evaluated["FRAG"],
    }
    assert counts["false_positives"] and counts["missed"] and counts["id_switches"]  # measured: 22, 58, 1 (FRAG 9)
    assert record["threshold"] == evaluated["best_thr"] and len(record["frames"]) == FRAMES
    assert f"false positives {evaluated['FP']}" in capsys.readouterr().out
    with Image.open(gif) as image:
        assert image.n_frames == FRAMES and image.size[0] > 300


def test_viz_refuses_what_it_cannot_write(kitti_root, tracked, tmp_path, capsys):
    args = ["viz", "--data", str(kitti_root), "--results", str(tracked), "--seq", SEQ]
    assert mot3d([*args, "--frames", "140:150", "--out", str(tmp_path / "x.gif")]) == 2
    assert "frames 0..144" in capsys.readouterr().err
    assert mot3d([*args, "--frames", "3:5", "--out", str(tmp_path / "x.png")]) == 2
    assert "one frame" in capsys.readouterr().err
    if shutil.which("ffmpeg") is None:
        assert mot3d([*args, "--frames", "3:5", "--out", str(tmp_path / "x.mp4")]) == 2
        assert "needs ffmpeg" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing written
