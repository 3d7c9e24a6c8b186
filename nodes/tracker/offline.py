"""Offline tracking of KITTI-layout sequences, the tracker's offline glue: load a sequence's
detections (and ego poses), run the core frame by frame through the same per-frame conversion as
the node (`nodes/tracker/frames.py`), and write the KITTI tracking result rows. Used by
`mot3d track`, `mot3d tune` and `mot3d bench track`."""

from __future__ import annotations

import time
from dataclasses import dataclass

from nodes.tracker.core import StreamTracker, TrackerConfig
from nodes.tracker.frames import EXTRA_DIM, track_frame
from pipeline import codecs
from pipeline.formats import kitti
from pipeline.formats.dataset import DetectionFrame, EgoPoses, KittiLayout, read_detection_frames, read_ego_poses


@dataclass
class SequenceInput:
    seq: str
    n_frames: int
    frames: list[DetectionFrame]
    ego: EgoPoses | None


def load_sequence(
    layout: KittiLayout, seq: str, detector: str, categories: list[str], ego: str, n_frames: int
) -> SequenceInput:
    frames = read_detection_frames(layout, seq, detector, categories, n_frames)
    return SequenceInput(seq, n_frames, frames, read_ego_poses(layout, seq, ego, n_frames))


def sequence_configs(
    categories: list[str], mode: str, compensated: bool, configs: dict | None = None
) -> list[TrackerConfig]:
    """Each category's config: from `configs` (category -> TrackerConfig) or the shipped one
    (`compensated`: the tracker gets ego poses)."""
    configs = configs or {}
    return [configs.get(c) or TrackerConfig.for_category(c, mode=mode, compensated=compensated) for c in categories]


def track_sequence(
    inp: SequenceInput, categories: list[str], mode: str, first_id: int = 1, configs: dict | None = None
) -> tuple[list[codecs.Tracks], float]:
    """Run the tracker on every frame; return each frame's tracks message and the loop's seconds.
    `configs` (category -> TrackerConfig) overrides the shipped settings of `mode`."""
    body, back = (inp.ego.body_from_ego, inp.ego.ego_from_body) if inp.ego is not None else (None, None)
    tracker = StreamTracker(
        sequence_configs(categories, mode, inp.ego is not None, configs),
        extra_dim=EXTRA_DIM,
        reference_body_from_ego=body,
        first_id=first_id,
        reference_ego_from_body=back,
    )
    outputs = []
    start = time.perf_counter()
    for f in range(inp.n_frames):
        pose = None if inp.ego is None else inp.ego.matrices[f]
        header = codecs.Header(codecs.Tracks.SCHEMA, codecs.Tracks.VERSION, inp.seq, f, 0, f, "offline", "ego")
        outputs.append(track_frame(tracker, inp.frames[f], header, pose)[0])
    return outputs, time.perf_counter() - start


def results_text(outputs: list[codecs.Tracks]) -> str:
    """KITTI result text of a sequence (per frame, categories in the tracker's order)."""
    return kitti.format_tracks_text((t.header.frame, t) for t in outputs)
