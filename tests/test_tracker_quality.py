"""The default mode tracks at least as well as the reference on the shared KITTI train split, and
ego-motion compensation with the ORB-SLAM3 poses helps pedestrians and cyclists (sAMOTA, 3D IoU
0.25, the reference evaluation)."""

import pytest

from nodes.evaluator.config import EvalConfig
from nodes.evaluator.offline import evaluate_kitti
from nodes.tracker.offline import load_sequence, results_text, track_sequence
from pipeline.formats import kitti
from pipeline.formats.dataset import CATEGORIES, KittiLayout


def samota(kitti_root, out_dir, mode, ego):
    layout = KittiLayout(kitti_root)
    for seq, n_frames in layout.frame_counts().items():
        inp = load_sequence(layout, seq, "pointrcnn", list(CATEGORIES), ego, n_frames)
        outputs, _ = track_sequence(inp, list(CATEGORIES), mode)
        kitti.write_text_atomic(out_dir / f"{seq}.txt", results_text(outputs))
    metrics = evaluate_kitti(kitti_root, out_dir, config=EvalConfig.reference("3d", 0.25)).metrics
    return {c: metrics[c]["sAMOTA"] for c in metrics}


@pytest.mark.full
def test_default_mode_beats_reference_and_ego_compensation_helps(kitti_root, tmp_path):
    runs = {}
    for mode, ego in [("reference", "none"), ("default", "none"), ("default", "orbslam3")]:
        out = tmp_path / f"{mode}_{ego}"
        runs[mode, ego] = samota(kitti_root, out, mode, ego)
    reference, default, compensated = runs["reference", "none"], runs["default", "none"], runs["default", "orbslam3"]
    assert reference["cyclist"] == pytest.approx(0.531, abs=5e-5)  # the original's published number here
    for category in ("car", "pedestrian", "cyclist"):
        assert default[category] >= reference[category], (category, default, reference)
    for category in ("pedestrian", "cyclist"):
        assert compensated[category] > default[category], (category, compensated, default)
