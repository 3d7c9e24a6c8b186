"""The standard streaming pipeline on a KITTI-layout dataset (used by `mot3d run` and
`mot3d bench pipeline`): its launch configuration, and the collector that records on the hub
what the nodes publish and turns it into the run's output files."""

from __future__ import annotations

import json
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from pipeline import bus, codecs
from pipeline.formats import kitti
from pipeline.formats.dataset import CATEGORIES
from pipeline.launcher import LaunchConfig, Launcher, NodeSpec

REPLAY, TRACKER, EVALUATOR, RECORDER, EGO_MOTION = "detector_replay", "tracker", "evaluator", "recorder", "ego_motion"
LIDAR_EGO = "kiss-icp"  # the pose source the ego_motion node computes from DIR/velodyne/ in the run
LIDAR_END_TIMEOUT = (
    30.0  # s the evaluator waits for the tracker's end after the replay's: the tracker trails the odometry
)


@dataclass
class RunOptions:
    """What `mot3d run` runs: detector_replay -> tracker -> evaluator on a KITTI-layout dataset
    (with `ego="kiss-icp"`, detector_replay -> ego_motion -> tracker; with `record`, a recorder)."""

    data: str
    seqs: list[str]
    categories: list[str] = field(default_factory=lambda: list(CATEGORIES))
    detector: str = "pointrcnn"
    ego: str = "none"  # pose source for the tracker's ego-motion compensation: none, orbslam3 (replayed), kiss-icp (ego_motion node)
    mode: str = "default"  # tracker mode
    eval_mode: str = "default"
    iou: str = "3d"
    threshold: float | None = None  # evaluation IoU threshold; None = 0.25 in 3D, 0.5 in 2D
    rate: float = 0.0  # replay frames/s; 0 = as fast as the reliable subscribers allow
    metrics_period: float = 1.0  # seconds between running metrics messages
    endpoint: str = "auto"
    evaluate: bool = True  # run the evaluator node (the benchmark times tracking alone without it)
    max_restarts: int = 2  # per tracker / evaluator (the replay is never restarted: it would replay from the start)
    log_dir: str | None = None
    record: str | None = None  # MCAP file the recorder node writes every message to; None: no recorder


def launch_config(o: RunOptions) -> LaunchConfig:
    cats = ",".join(o.categories)
    evaluator = NodeSpec(
        EVALUATOR,
        "evaluator",
        {
            "categories": cats,
            "iou": o.iou,
            "threshold": o.threshold,
            "mode": o.eval_mode,
            "period": o.metrics_period,
            "tracks_from": TRACKER,
            "eos_from": REPLAY,
        },
        o.max_restarts,
    )
    lidar_ego = o.ego == LIDAR_EGO  # replay (points) -> ego_motion (poses, then the end of stream) -> tracker
    tracker = NodeSpec(
        TRACKER,
        "tracker",
        {
            "detector": o.detector,
            "categories": cats,
            "mode": o.mode,
            "ego": o.ego,
            "eos_from": EGO_MOTION if lidar_ego else REPLAY,
        },
        o.max_restarts,
    )
    replay = NodeSpec(
        REPLAY,
        "detector_replay",
        {
            "data": str(Path(o.data).resolve()),
            "detector": o.detector,
            "categories": cats,
            "seqs": ",".join(o.seqs),
            "poses": "none" if lidar_ego else o.ego,
            "rate": o.rate,
            "wait_for": f"{TRACKER},{EVALUATOR}" if o.evaluate else TRACKER,
        },
        0,
    )
    nodes = [evaluator, tracker, replay] if o.evaluate else [tracker, replay]
    if lidar_ego:  # restarted, it would start a new odometry mid-stream: a tracker would see the world jump
        nodes.insert(-1, NodeSpec(EGO_MOTION, "ego_motion", {"source": LIDAR_EGO, "eos_from": REPLAY}, 0))
        replay.args["wait_for"] += f",{EGO_MOTION}"
        evaluator.args["end_timeout"] = LIDAR_END_TIMEOUT
    if o.record:  # the replay waits for it (and lingers until it left); it stops once the replay's consumers have left
        consumers = ",".join(n.name for n in nodes if n is not replay)
        nodes.insert(
            0,
            NodeSpec(
                RECORDER, "recorder", {"out": str(Path(o.record).resolve()), "until_gone": consumers, "linger": 0.3}, 0
            ),
        )
        replay.args["wait_for"] += f",{RECORDER}"
    return LaunchConfig(nodes=nodes, endpoint=o.endpoint, log_dir=o.log_dir)


@dataclass
class DatasetRun:
    exit_code: int
    launcher: Launcher
    collector: Collector


def run_dataset(options: RunOptions, echo: bool = True, on_start=None, record_all: bool = False) -> DatasetRun:
    """Launch the pipeline with the hub in this process and a Collector on it; returns when it
    ended. `on_start(launcher, collector)` runs in a thread once the children are started (tests
    use it to kill or disturb nodes)."""
    launcher = Launcher(launch_config(options), echo=echo)
    hub = bus.open_hub(launcher.endpoint)
    launcher.hub = hub
    collector = Collector(hub, record_all)
    if on_start is not None:
        launcher.on_start = lambda: on_start(launcher, collector)
    try:
        code = launcher.run()
    finally:
        collector.stop()
        hub.close()
    return DatasetRun(code, launcher, collector)


class Collector:
    """Subscribes on the hub session to tracks, metrics and health (with `record_all`, to every
    mot/ key) and keeps (receive time ns, key, payload); decoding happens afterwards, so the
    callbacks cost next to nothing."""

    KEYS = {
        "tracks": "mot/*/tracks",
        "metrics": f"{bus.METRICS_PREFIX}/*",
        "health": f"{bus.HEALTH_PREFIX}/*",
        "poses": "mot/*/pose/*",
    }

    def __init__(self, session, record_all: bool = False):
        import zenoh

        keys = dict(self.KEYS, all="mot/**") if record_all else self.KEYS
        self.received: dict[str, list[tuple[int, str, bytes]]] = {kind: [] for kind in keys}
        self._subscribers = [
            session.declare_subscriber(key, zenoh.handlers.Callback(self._append(kind), indirect=False))
            for kind, key in keys.items()
        ]

    def _append(self, kind: str):
        target = self.received[kind]

        def on_sample(sample) -> None:
            target.append((time.time_ns(), str(sample.key_expr), sample.payload.to_bytes()))

        return on_sample

    def stop(self) -> None:
        for sub in self._subscribers:
            sub.undeclare()

    def tracks(self) -> list[codecs.Tracks]:
        return [codecs.decode(codecs.Tracks, p) for _, _, p in self.received["tracks"]]

    def metrics(self) -> list[codecs.Metrics]:
        return [codecs.decode(codecs.Metrics, p) for _, _, p in self.received["metrics"]]

    def poses(self) -> list[codecs.EgoPose]:
        return [codecs.decode(codecs.EgoPose, p) for _, _, p in self.received["poses"]]

    def health(self) -> list[codecs.Health]:
        return [codecs.decode(codecs.Health, p) for _, _, p in self.received["health"]]

    def final_health(self) -> dict[str, list[codecs.Health]]:
        """Per node, the last health message of each of its processes (in order)."""
        out: dict[str, list[codecs.Health]] = defaultdict(list)
        for h in self.health():
            if h.state == "stopping":
                out[h.node].append(h)
        return dict(out)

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
        health = [h for processes in self.final_health().values() for h in processes]
        (out / "health.json").write_text(
            json.dumps([codecs.to_jsonable(codecs.to_obj(h)) for h in health], indent=2) + "\n"
        )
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
    return kitti.format_tracks_text((frame, frames[frame]) for frame in sorted(frames))
