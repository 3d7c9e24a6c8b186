"""Offline evaluation of a folder of KITTI tracking results: what `mot3d eval` and the benchmarks call."""

from __future__ import annotations

from pathlib import Path

from nodes.evaluator.config import EvalConfig
from nodes.evaluator.engine import Evaluation, IncrementalEvaluator
from nodes.evaluator.loading import load_ground_truth, load_results
from pipeline.errors import InputError
from pipeline.formats.dataset import KittiLayout


def evaluation_sequences(layout: KittiLayout, seqs: str | list[str] | None) -> dict[str, int]:
    """{sequence: frames}: the requested sequences, or those of the seqmap (else all with labels)."""
    counts = layout.frame_counts()
    if seqs is None:
        return counts
    names = layout.resolve_sequences(seqs if isinstance(seqs, str) else ",".join(seqs))
    return {s: counts.get(s) or layout.count_frames(s) for s in names}


def load_sequence(layout: KittiLayout, results_dir: Path, seq: str, n_frames: int, config: EvalConfig):
    """(ground truth, results) of one sequence, read as the evaluation reads them (result rows
    without a 2D box get the projection of their 3D box with DATA_DIR/calib/SSSS.txt)."""
    gt = load_ground_truth(layout.label_path(seq), n_frames)
    results = load_results(Path(results_dir) / f"{seq}.txt", n_frames, config.iou, layout.calib_path(seq))
    return gt, results


def evaluate_kitti(
    data_dir,
    results_dir,
    seqs=None,
    categories=("car", "pedestrian", "cyclist"),
    config: EvalConfig | None = None,
    progress=None,
) -> Evaluation:
    """Evaluate RESULTS_DIR/SSSS.txt against DATA_DIR/label_02/SSSS.txt (result rows without a 2D box
    get the projection of their 3D box with DATA_DIR/calib/SSSS.txt, `loading.load_results`).

    `progress(seq, done, total)` is called after each sequence. Returns an Evaluation whose
    `.metrics` is the dict `mot3d eval --json` writes (which writes a non-finite number, the
    reference mode's -inf MOTA of a class without ground truth, as null)."""
    layout = KittiLayout(data_dir)
    results_dir = Path(results_dir)
    if not results_dir.is_dir():
        raise InputError("the results folder does not exist or is not a folder", str(results_dir))
    frames = evaluation_sequences(layout, seqs)
    config = config or EvalConfig()
    evaluator = IncrementalEvaluator(config, categories)
    for done, (seq, n_frames) in enumerate(frames.items(), start=1):
        evaluator.add_sequence(seq, n_frames, *load_sequence(layout, results_dir, seq, n_frames, config))
        if progress is not None:
            progress(seq, done, len(frames))
    return evaluator.metrics()
