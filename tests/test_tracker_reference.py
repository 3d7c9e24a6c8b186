"""Reference mode reproduces the original AB3DMOT outputs in ../shared/kitti/reference exactly: the same
rows, text field by field (ids up to renumbering), including the rows where the original writes a
new track's ry outside [-pi, pi] (0000 frame 101: -3.307500)."""

import pytest
from reference_compare import compare_results

from nodes.tracker.offline import load_sequence, results_text, track_sequence
from pipeline.formats import kitti
from pipeline.formats.dataset import CATEGORIES, KittiLayout

FAST_SEQS = ("0000", "0017")
ALL_SEQS = ("0000", "0002", "0003", "0004", "0005", "0007", "0009", "0011", "0017", "0020")
REFERENCES = {"none": "ab3dmot_ego_off", "orbslam3": "ab3dmot_ego_orbslam3"}


def run_and_compare(kitti_root, tmp_path, ego, seqs):
    layout = KittiLayout(kitti_root)
    counts = layout.frame_counts()
    for seq in seqs:
        inp = load_sequence(layout, seq, "pointrcnn", list(CATEGORIES), ego, counts[seq])
        outputs, _ = track_sequence(inp, list(CATEGORIES), "reference")
        text = results_text(outputs)
        ours = tmp_path / f"{seq}.txt"
        kitti.write_text_atomic(ours, text)
        ref = kitti_root / "reference" / REFERENCES[ego] / "data_0" / f"{seq}.txt"
        result = compare_results(ours, ref)
        assert result["ours"] == result["reference"] > 0, (seq, result)
        assert result["matched"] == result["reference"], (seq, result)
        assert result["id_conflicts"] == 0, (seq, result)
        types = set(kitti.read_tracking_file(ours, results=True).obj_type)
        assert types == set(CATEGORIES), (seq, types)


@pytest.mark.parametrize("ego", ["none", "orbslam3"])
def test_reference_mode_matches_ab3dmot(kitti_root, tmp_path, ego):
    run_and_compare(kitti_root, tmp_path, ego, FAST_SEQS)


@pytest.mark.full
@pytest.mark.parametrize("ego", ["none", "orbslam3"])
def test_reference_mode_matches_ab3dmot_full_split(kitti_root, tmp_path, ego):
    run_and_compare(kitti_root, tmp_path, ego, ALL_SEQS)
