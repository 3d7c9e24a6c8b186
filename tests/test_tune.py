"""mot3d tune (cross-validation by sequence) on a small fold set: the report's shape, and that every
out-of-fold sequence was tracked with settings selected without it; the search's parts."""

import json

import numpy as np
import pytest

from mot3d import tuning
from mot3d.cli import main as mot3d
from nodes.tracker.core import TrackerConfig
from nodes.tracker.frames import split_by_class
from nodes.tracker.offline import results_text, track_sequence
from pipeline.formats.dataset import KittiLayout

SEQS = ("0000", "0003", "0017")  # the three shortest train sequences


def test_folds_are_whole_sequences_balanced_by_frames():
    folds = tuning.make_folds({"a": 10, "b": 8, "c": 6, "d": 4, "e": 2}, 2)
    # dealt by decreasing length 0, 1 | 1, 0 | 0: fold 0 = a, d, e (16 frames), fold 1 = b, c (14)
    assert [f.test for f in folds] == [("a", "d", "e"), ("b", "c")]
    assert [f.train for f in folds] == [("b", "c"), ("a", "d", "e")]
    with pytest.raises(ValueError, match="folds"):
        tuning.make_folds({"a": 1, "b": 1}, 3)


def test_noise_estimate_is_the_second_moments():
    samples = tuning.NoiseSamples(
        accelerations=np.array([[1.0, 0.2, 0.0], [-1.0, -0.2, 0.0]]),
        velocities=np.array([[3.0, 0.0, 0.0], [1.0, 0.0, 0.0]]),
        shape_changes=np.zeros((2, 4)),
        residuals=np.array([[0.3, 0.1, 0.1, 0.2, 0.4, 0.1, 0.1], [-0.1, 0.1, 0.1, 0.0, 0.0, 0.1, 0.1]]),
    )
    noise = tuning.estimate_noise([samples])
    floor = tuning.VARIANCE_FLOOR
    assert noise["process_noise_diag"] == (1.0, 0.04, floor, floor, floor, floor, floor, 1.0, 0.04, floor)
    assert noise["measurement_noise_diag"] == (0.05, 0.01, 0.01, 0.02, 0.08, 0.01, 0.01)
    assert noise["initial_covariance_diag"] == (0.05, 0.01, 0.01, 0.02, 0.08, 0.01, 0.01, 5.0, floor, floor)


def test_the_searchs_inner_loop_tracks_as_mot3d_track(kitti_root):
    layout = KittiLayout(kitti_root)
    data = tuning.load_split(layout, ["0017"], ["orbslam3"])
    config = tuning.ab3dmot_default(
        "Pedestrian", low_score_threshold=0.0, score_mode="confidence", confidence_decay=2.0, birth_score=3.0
    )
    outputs, _ = track_sequence(
        data.sequence_input("0017", "orbslam3"), ["Pedestrian"], "default", configs={"Pedestrian": config}
    )
    frames = [split_by_class(f, ["Pedestrian"])["Pedestrian"] for f in data.detections["0017"]]
    fast = tuning.track_class(frames, config, data.poses["orbslam3"]["0017"])
    offline = tuning.tracks_objects(outputs)
    assert len(fast) == len(offline) > 100
    for name in ("frame", "track_id", "obj_type", "bbox2d", "boxes", "score"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(offline, name))


def test_mot3d_tune_selects_without_the_left_out_sequence(kitti_root, tmp_path, capsys):
    out = tmp_path / "tune"
    argv = ["tune", "--data", str(kitti_root), "--seqs", ",".join(SEQS), "--folds", "3", "--grid", "tiny"]
    assert mot3d(argv + ["--ego", "none", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "default, cross-validated" in printed and "  without two-stage association" in printed
    report = json.loads((out / "tune.json").read_text())

    folds = report["folds"]
    assert sorted(s for f in folds for s in f["test"]) == list(SEQS)
    for f in folds:
        assert sorted(f["train"]) == sorted(set(SEQS) - set(f["test"]))

    ego = report["ego"]["none"]
    expected_rows = ["reference", "default_ab3dmot_settings", "default_cv"]
    expected_rows += ["without_" + n.replace(" ", "_").replace("-", "_") for n, _ in tuning.IMPROVEMENTS]
    assert list(ego["rows"]) == expected_rows
    for row in ego["rows"].values():
        for mode in ("default", "reference"):
            for c in ("car", "pedestrian", "cyclist"):
                m = row["metrics"][mode][c]
                assert 0.0 <= m["sAMOTA"] <= 1.0 and m["AMOTA"] <= 1.0 and m["MOTA"] <= 1.0
                assert isinstance(m["IDS"], int)

    # every sequence's cross-validated tracks: made by the settings its fold selected on the other
    # sequences only (the JSON says which), and reproduced by those settings
    layout = KittiLayout(kitti_root)
    data = tuning.load_split(layout, list(SEQS), ["none"])
    assert sorted(ego["out_of_fold"]) == list(SEQS)
    for seq, where in ego["out_of_fold"].items():
        fold = folds[where["fold"]]
        assert seq in fold["test"]
        configs = {}
        for c in tuning.CLASSES:
            selection = ego["selections"][c][where["fold"]]
            assert seq not in selection["selection_sequences"] and seq not in selection["noise_sequences"]
            assert selection["selection_sequences"] == where["selection_sequences"][c] == fold["train"]
            fields = {k: tuple(v) if isinstance(v, list) else v for k, v in selection["config"].items()}
            configs[c] = TrackerConfig(**fields)
        outputs, _ = track_sequence(data.sequence_input(seq, "none"), list(tuning.CLASSES), "default", configs=configs)
        written = (out / "none" / "default_cv" / "data_0" / f"{seq}.txt").read_text()
        assert written == results_text(outputs) and written
    for c in tuning.CLASSES:
        assert ego["whole_split_selection"][c]["selection_sequences"] == list(SEQS)


def _die(_: int) -> None:
    import os

    os._exit(1)  # as a worker killed by the OOM killer: the pool replaces it and the job never completes


def test_a_worker_that_died_ends_the_wait_with_an_error(monkeypatch):
    import io
    import time

    from rich.console import Console

    from mot3d.commands import tune

    monkeypatch.setattr(tune, "STALL_TIMEOUT_S", 1.0)
    start = time.monotonic()
    with pytest.raises(RuntimeError, match=r"reported nothing for 1 s with 1 of 1 jobs left"):
        with tune._Workers(None, 2) as workers, tune._progress(Console(file=io.StringIO())) as progress:
            task = progress.add_task("jobs", total=1, candidates=0)
            workers.wait([workers.submit(_die, 0)], progress, task)
    assert time.monotonic() - start < 10  # the pool was terminated, not joined
