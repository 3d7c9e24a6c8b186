"""On the shared KITTI train split (sAMOTA, 3D IoU 0.25): the shipped default mode tracks at least as
well as the reference per class, with and without ego poses, in both evaluation modes; and with
AB3DMOT's settings, ego-motion compensation with the ORB-SLAM3 poses helps pedestrians and cyclists.

In-sample: the shipped defaults were selected on this split (`mot3d tune`). The figures that count,
out-of-fold, are `mot3d tune`'s (README, the tracker section); tests/test_tune.py checks the command."""

import pytest

from mot3d.tuning import ab3dmot_default
from nodes.evaluator.config import EvalConfig
from nodes.evaluator.offline import evaluate_kitti
from nodes.tracker.offline import load_sequence, results_text, track_sequence
from pipeline.formats import kitti
from pipeline.formats.dataset import CATEGORIES, KittiLayout


def samota(kitti_root, out_dir, mode, ego, configs=None):
    layout = KittiLayout(kitti_root)
    for seq, n_frames in layout.frame_counts().items():
        inp = load_sequence(layout, seq, "pointrcnn", list(CATEGORIES), ego, n_frames)
        outputs, _ = track_sequence(inp, list(CATEGORIES), mode, configs=configs)
        kitti.write_text_atomic(out_dir / f"{seq}.txt", results_text(outputs))
    out = {}
    for evaluation in ("reference", "default"):
        metrics = evaluate_kitti(kitti_root, out_dir, config=EvalConfig.from_mode(evaluation)).metrics
        out[evaluation] = {c: metrics[c]["sAMOTA"] for c in metrics}
    return out


@pytest.mark.full
def test_default_mode_beats_reference_and_ego_compensation_helps(kitti_root, tmp_path):
    ab3dmot_settings = {c: ab3dmot_default(c) for c in CATEGORIES}
    runs = {}
    for name, mode, ego, configs in [
        ("reference", "reference", "none", None),
        ("reference_poses", "reference", "orbslam3", None),
        ("default", "default", "none", None),
        ("default_poses", "default", "orbslam3", None),
        ("ab3dmot_settings", "default", "none", ab3dmot_settings),
        ("ab3dmot_settings_poses", "default", "orbslam3", ab3dmot_settings),
    ]:
        out = tmp_path / name
        runs[name] = samota(kitti_root, out, mode, ego, configs)
    assert runs["reference"]["reference"]["cyclist"] == pytest.approx(0.531, abs=5e-5)  # the original's number
    for default, reference in (("default", "reference"), ("default_poses", "reference_poses")):
        for evaluation in ("reference", "default"):
            for c in ("car", "pedestrian", "cyclist"):
                got, base = runs[default][evaluation][c], runs[reference][evaluation][c]
                assert got >= base, (default, evaluation, c, got, base)
    for c in ("pedestrian", "cyclist"):
        with_poses, without = runs["ab3dmot_settings_poses"]["default"][c], runs["ab3dmot_settings"]["default"][c]
        assert with_poses > without, (c, with_poses, without)
