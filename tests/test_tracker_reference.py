"""Reference mode reproduces the original AB3DMOT outputs in ../shared/kitti/reference exactly: the same
rows, text field by field (ids up to renumbering), including the rows where the original writes a
new track's ry outside [-pi, pi] (0000 frame 101: -3.307500)."""

import pytest
from reference_compare import compare_results
from test_tracker_core import same_tracks

from nodes.tracker.core import StreamTracker, join_track_sets
from nodes.tracker.frames import EXTRA_DIM, detection_rows, split_by_class
from nodes.tracker.offline import load_sequence, results_text, sequence_configs, track_sequence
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


@pytest.mark.parametrize("mode", ["default", "reference"])
@pytest.mark.parametrize("ego", ["none", "orbslam3"])
def test_one_compiled_call_per_frame_is_the_per_category_frames_bit_for_bit(kitti_root, mode, ego):
    """The node's and `mot3d track`'s path (StreamTracker.update_rows: the frame's every category in
    one compiled call) against each category's own frame (update) joined, on a real sequence with
    its three classes: the same tracks, bit for bit, frame by frame."""
    layout = KittiLayout(kitti_root)
    inp = load_sequence(layout, "0017", "pointrcnn", list(CATEGORIES), ego, layout.frame_counts()["0017"])
    body, back = (inp.ego.body_from_ego, inp.ego.ego_from_body) if inp.ego is not None else (None, None)
    configs = sequence_configs(list(CATEGORIES), mode, inp.ego is not None)
    one_call, per_category = (StreamTracker(configs, EXTRA_DIM, body, 1, back) for _ in range(2))
    shown = 0
    for f, frame in enumerate(inp.frames):
        pose = None if inp.ego is None else inp.ego.matrices[f]
        tracks, category = one_call.update_rows(*detection_rows(frame, list(CATEGORIES))[:2], pose)
        sets = per_category.update(split_by_class(frame, list(CATEGORIES)), pose)
        expected, expected_category = join_track_sets([sets[c] for c in CATEGORIES])
        assert same_tracks(tracks, expected) and category.tolist() == expected_category.tolist(), f
        shown += len(tracks)
    assert shown > 500
