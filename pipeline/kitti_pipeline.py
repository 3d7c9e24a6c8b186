"""The standard streaming pipeline on a KITTI-layout dataset (used by `mot3d run` and
`mot3d bench pipeline`): its launch configuration, and the collector that records on the hub
what the nodes publish and turns it into the run's output files."""
from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from pipeline import bus, codecs
from pipeline.formats import kitti
from pipeline.launcher import LaunchConfig, NodeSpec

REPLAY, TRACKER, EVALUATOR = "detector_replay", "tracker", "evaluator"


def pipeline_config(args, seqs: list[str], categories: list[str], log_dir: str | None = None, max_restarts: int = 2) -> LaunchConfig:
    """detector_replay -> tracker -> evaluator for `args` (the options of `mot3d run`)."""
    cats = ",".join(categories)
    evaluator = NodeSpec(EVALUATOR, "evaluator", {"categories": cats, "iou": args.iou, "threshold": args.threshold, "mode": args.eval_mode,
                                                  "tracks_from": TRACKER, "eos_from": REPLAY}, max_restarts)
    tracker = NodeSpec(TRACKER, "tracker", {"detector": args.detector, "categories": cats, "mode": args.mode, "ego": args.ego,
                                            "eos_from": REPLAY}, max_restarts)
    replay = NodeSpec(REPLAY, "detector_replay", {"data": str(Path(args.data).resolve()), "detector": args.detector, "categories": cats,
                                                  "seqs": ",".join(seqs), "poses": args.ego, "rate": args.rate,
                                                  "wait_for": f"{TRACKER},{EVALUATOR}"}, 0)
    return LaunchConfig(nodes=[evaluator, tracker, replay], endpoint=args.endpoint, log_dir=log_dir)


class Collector:
    """Subscribes on the hub session to tracks, metrics and health and keeps the raw payloads
    (decoded afterwards, so the callbacks cost next to nothing)."""

    KEYS = {"tracks": "mot/*/tracks", "metrics": f"{bus.METRICS_PREFIX}/*", "health": f"{bus.HEALTH_PREFIX}/*"}

    def __init__(self, session):
        import zenoh

        self.payloads: dict[str, list[bytes]] = {kind: [] for kind in self.KEYS}
        self._subscribers = [
            session.declare_subscriber(key, zenoh.handlers.Callback(self._append(kind), indirect=False)) for kind, key in self.KEYS.items()
        ]

    def _append(self, kind: str):
        target = self.payloads[kind]

        def on_sample(sample) -> None:
            target.append(sample.payload.to_bytes())

        return on_sample

    def stop(self) -> None:
        for sub in self._subscribers:
            sub.undeclare()

    def tracks(self) -> list[codecs.Tracks]:
        return [codecs.decode(codecs.Tracks, p) for p in self.payloads["tracks"]]

    def metrics(self) -> list[codecs.Metrics]:
        return [codecs.decode(codecs.Metrics, p) for p in self.payloads["metrics"]]

    def health(self) -> list[codecs.Health]:
        return [codecs.decode(codecs.Health, p) for p in self.payloads["health"]]

    def write(self, out: Path, seqs: list[str], categories: list[str]) -> dict:
        """OUT/data_0/SSSS.txt, OUT/metrics.json, OUT/health.json; returns a summary."""
        tracks = self.tracks()
        by_stream: dict[str, dict[int, codecs.Tracks]] = defaultdict(dict)
        for t in tracks:
            by_stream[t.header.stream][t.header.frame] = t
        for seq in seqs:
            kitti.write_text_atomic(out / "data_0" / f"{seq}.txt", tracks_text(by_stream.get(seq, {})))
        metrics = self.metrics()
        final = next((m for m in reversed(metrics) if m.final), None)
        if final is not None:
            (out / "metrics.json").write_text(json.dumps(final.classes, indent=2) + "\n")
        health = [h for h in self.health() if h.state == "stopping"]
        (out / "health.json").write_text(json.dumps([codecs.to_jsonable(codecs.to_obj(h)) for h in health], indent=2) + "\n")
        return {
            "tracks_messages": len(tracks),
            "metrics_messages": len(metrics),
            "final_metrics": final is not None,
            "frames_evaluated": final.frames_evaluated if final else None,
            "frames_without_tracks": final.frames_without_tracks if final else None,
            "gaps": {h.node: h.gaps for h in health if h.gaps},
            "rejected": {h.node: h.rejected for h in health if h.rejected},
        }


def tracks_text(frames: dict[int, codecs.Tracks]) -> str:
    """KITTI tracking result rows of one stream's tracks messages, by frame."""
    chunks = []
    for frame in sorted(frames):
        t = frames[frame]
        if not len(t.ids):
            continue
        hwl, xyz, ry = kitti.ego_to_kitti_boxes(t.boxes)
        chunks.append(kitti.format_tracking_rows(np.full(len(t.ids), frame), t.ids, t.classes, t.alpha, t.bbox2d, hwl, xyz, ry, t.scores))
    return "".join(chunks)
