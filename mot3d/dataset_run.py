"""The standard streaming pipeline on a KITTI-layout dataset (used by `mot3d run` and
`mot3d bench pipeline`): its launch configuration, and the collector that records on the hub
what the nodes publish and turns it into the run's output files."""

from __future__ import annotations

import json
import time
from collections import defaultdict
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from nodes.detector_replay.settings import DetectorReplayConfig
from nodes.ego_motion.settings import EgoMotionNodeConfig
from nodes.evaluator.settings import EvaluatorNodeConfig
from nodes.recorder.settings import RecorderConfig
from nodes.tracker.settings import TrackerNodeConfig
from pipeline import bus, codecs, guards
from pipeline import config as settings
from pipeline.formats import kitti
from pipeline.formats.dataset import parse_categories
from pipeline.launcher import LaunchConfig, Launcher, NodeSpec

REPLAY, TRACKER, EVALUATOR, RECORDER, EGO_MOTION = "detector_replay", "tracker", "evaluator", "recorder", "ego_motion"
LIDAR_EGO = "kiss-icp"  # the pose source the ego_motion node computes from DIR/velodyne/ in the run


@dataclass(frozen=True)
class RunOptions:
    """What `mot3d run` runs: detector_replay -> tracker -> evaluator on a KITTI-layout dataset
    (with `ego="kiss-icp"`, detector_replay -> ego_motion -> tracker; with a recorder config, a
    recorder). Composed of the nodes' own settings (their defaults live there, once);
    `launch_config` adds the wiring between them (who waits for whom, whose end of stream
    counts). Build it with `RunOptions.for_dataset`."""

    replay: DetectorReplayConfig
    tracker: TrackerNodeConfig
    evaluator: EvaluatorNodeConfig | None  # None: no evaluator (the benchmark times tracking alone)
    ego_motion: EgoMotionNodeConfig | None = None  # with ego "kiss-icp"
    recorder: RecorderConfig | None = None
    endpoint: str = "auto"
    max_restarts: int = 2  # per tracker / evaluator (the replay is never restarted: it would replay from the start)
    log_dir: str | None = None
    stall_timeout_s: float = 120.0  # the launcher stops everything when no node made progress for this long

    @classmethod
    def for_dataset(
        cls,
        data: str,
        seqs: list[str],
        *,
        ego: str = "none",
        evaluate: bool = True,
        record: str | None = None,
        categories: list[str] | None = None,
        detector: str | None = None,
        mode: str | None = None,
        eval_mode: str | None = None,
        iou: str | None = None,
        threshold: float | None = None,
        rate: float | None = None,
        metrics_period: float | None = None,
        **run,
    ) -> RunOptions:
        """The standard run of `seqs` of `data`; a setting left None keeps its node's default.
        `ego`: none, a data-set pose source (orbslam3, replayed) or kiss-icp (the ego_motion node)."""
        given = lambda **kw: {k: v for k, v in kw.items() if v is not None}  # noqa: E731
        cats = ",".join(categories) if categories is not None else None
        lidar = ego == LIDAR_EGO
        replay = DetectorReplayConfig(
            name=REPLAY,
            data=str(Path(data).resolve()),
            seqs=",".join(seqs),
            poses="none" if lidar else ego,
            **given(detector=detector, categories=cats, rate=rate),
        )
        tracker = TrackerNodeConfig(name=TRACKER, ego=ego, **given(detector=detector, categories=cats, mode=mode))
        evaluator = None
        if evaluate:
            evaluator = EvaluatorNodeConfig(
                name=EVALUATOR,
                **given(categories=cats, mode=eval_mode, iou=iou, threshold=threshold, period=metrics_period),
            )
        ego_motion = EgoMotionNodeConfig(name=EGO_MOTION, source=LIDAR_EGO) if lidar else None
        recorder = RecorderConfig(name=RECORDER, out=str(Path(record).resolve()), linger=0.3) if record else None
        return cls(replay, tracker, evaluator, ego_motion, recorder, **run)

    @property
    def seqs(self) -> list[str]:
        return self.replay.seqs.split(",")

    @property
    def categories(self) -> list[str]:
        return parse_categories(self.tracker.categories)


def launch_config(o: RunOptions) -> LaunchConfig:
    """The run's nodes with their wiring: the replay waits for every consumer (and the recorder)
    and lingers until they left; the tracker ends its streams after the replay's end (or the
    ego_motion node's, whose poses it waits for); the evaluator takes the tracker's tracks. A
    node's args are the settings that differ from its defaults plus the wiring, written out."""
    tracker = replace(o.tracker, eos_from=EGO_MOTION if o.ego_motion else REPLAY)
    consumers = [tracker] + [c for c in (o.evaluator, o.ego_motion) if c is not None]
    replay = replace(o.replay, wait_for=",".join(c.name for c in consumers + ([o.recorder] if o.recorder else [])))
    specs = []
    if o.recorder is not None:  # it stops once the replay's consumers have left
        recorder = replace(o.recorder, until_gone=",".join(c.name for c in consumers))
        specs.append(_spec(recorder, "recorder", 0, "until_gone"))
    if o.evaluator is not None:
        evaluator = replace(o.evaluator, tracks_from=tracker.name, eos_from=replay.name)
        specs.append(_spec(evaluator, "evaluator", o.max_restarts, "tracks_from", "eos_from"))
    specs.append(_spec(tracker, "tracker", o.max_restarts, "ego", "eos_from"))
    if (
        o.ego_motion is not None
    ):  # restarted, it would start a new odometry mid-stream: a tracker would see the world jump
        specs.append(_spec(replace(o.ego_motion, eos_from=replay.name), "ego_motion", 0, "source", "eos_from"))
    specs.append(_spec(replay, "detector_replay", 0, "poses", "wait_for"))
    return LaunchConfig(nodes=specs, endpoint=o.endpoint, log_dir=o.log_dir, stall_timeout_s=o.stall_timeout_s)


def _spec(config, node_type: str, max_restarts: int, *wiring: str) -> NodeSpec:
    args = settings.changed(config)
    args.update({key: getattr(config, key) for key in wiring})
    return NodeSpec(config.name, node_type, args, max_restarts)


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
        "starts": "mot/*/start/*",
        "tracks": "mot/*/tracks",
        "metrics": f"{bus.METRICS_PREFIX}/*",
        "health": f"{bus.HEALTH_PREFIX}/*",
        "poses": "mot/*/pose/*",
    }

    def __init__(self, session, record_all: bool = False):
        import zenoh

        keys = dict(self.KEYS, all="mot/**") if record_all else self.KEYS
        self.received: dict[str, list[tuple[int, str, bytes]]] = {kind: [] for kind in keys}
        self._rejected: dict[str, dict[str, int]] = {}  # kind -> reason -> payloads the collector could not use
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

    def _decoded(self, kind: str, cls: type) -> list:
        """The messages of one kind that decode and whose content passes the edge checks
        (pipeline/guards.py; frames a restarted tracker sent again are kept: the verdict compares
        them); anything else that arrived on the hub (an intruder's payload) is counted in
        `rejected`."""
        out = []
        guard = guards.EdgeGuard()
        rejected = self._rejected[kind] = {}
        for _, key, payload in list(self.received[kind]):
            try:
                message = codecs.decode(cls, payload)
                if isinstance(message, codecs.StreamStart):
                    guard.check(key, message)
                else:
                    guard.check_content(key, message)
            except codecs.MessageError as exc:
                rejected[exc.reason] = rejected.get(exc.reason, 0) + 1
                continue
            out.append(message)
        return out

    @property
    def rejected(self) -> dict[str, int]:
        """reason -> payloads on the collector's keys it could not use (as of the last decoding)."""
        out: dict[str, int] = {}
        for counts in self._rejected.values():
            for reason, n in counts.items():
                out[reason] = out.get(reason, 0) + n
        return out

    def tracks(self) -> list[codecs.Tracks]:
        return self._decoded("tracks", codecs.Tracks)

    def metrics(self) -> list[codecs.Metrics]:
        return self._decoded("metrics", codecs.Metrics)

    def poses(self) -> list[codecs.EgoPose]:
        return self._decoded("poses", codecs.EgoPose)

    def health(self) -> list[codecs.Health]:
        return self._decoded("health", codecs.Health)

    def announced(self) -> dict[str, int]:
        """stream -> frame count, from the streams' announcements (mot3d.stream_start)."""
        return {s.header.stream: s.frames for s in self._decoded("starts", codecs.StreamStart)}

    def final_health(self) -> dict[str, list[codecs.Health]]:
        """Per node, the last health message of each of its processes (in order)."""
        out: dict[str, list[codecs.Health]] = defaultdict(list)
        for h in self.health():
            if h.state == "stopping":
                out[h.node].append(h)
        return dict(out)

    def final_metrics(self) -> codecs.Metrics | None:
        return next((m for m in reversed(self.metrics()) if m.final), None)

    def write(self, out: Path, seqs: list[str], verdict: dict | None = None) -> RunSummary:
        """OUT/data_0/SSSS.txt, OUT/metrics.json (with `verdict`, when given, under the key
        "verdict"), OUT/health.json, each written whole or not at all; returns the run's summary.
        A frame tracked twice is written as first received (the verdict says if they differ)."""
        tracks = self.tracks()
        by_stream: dict[str, dict[int, codecs.Tracks]] = defaultdict(dict)
        for t in tracks:
            by_stream[t.header.stream].setdefault(t.header.frame, t)
        for seq in seqs:
            kitti.write_text_atomic(out / "data_0" / f"{seq}.txt", tracks_text(by_stream.get(seq, {})))
        metrics = self.metrics()
        final = next((m for m in reversed(metrics) if m.final), None)
        if final is not None:
            document = final.classes if verdict is None else {"verdict": verdict, **final.classes}
            kitti.write_text_atomic(out / "metrics.json", json.dumps(document, indent=2) + "\n")
        health = [h for processes in self.final_health().values() for h in processes]
        kitti.write_text_atomic(
            out / "health.json", json.dumps([codecs.to_jsonable(codecs.to_obj(h)) for h in health], indent=2) + "\n"
        )
        return self.summary()

    def summary(self) -> RunSummary:
        tracks, metrics = self.tracks(), self.metrics()
        final = next((m for m in reversed(metrics) if m.final), None)
        health = [h for processes in self.final_health().values() for h in processes]
        return RunSummary(
            tracks_messages=len(tracks),
            metrics_messages=len(metrics),
            final_metrics=final is not None,
            frames_evaluated=final.frames_evaluated if final else None,
            frames_without_tracks=final.frames_without_tracks if final else None,
            gaps={h.node: h.gaps for h in health if h.gaps},
            rejected={h.node: h.rejected for h in health if h.rejected},
            collector_rejected=dict(self.rejected),
        )


@dataclass
class LauncherSummary:
    exit_code: int
    events: list[str]  # what the launcher did, in order
    restarts: dict[str, int]  # per node


@dataclass
class RunSummary:
    """What OUT/run.json holds: counts of what arrived, and the launcher's account."""

    tracks_messages: int
    metrics_messages: int
    final_metrics: bool
    frames_evaluated: dict[str, int] | None  # per stream, from the final metrics
    frames_without_tracks: dict[str, int] | None
    gaps: dict[str, dict[str, int]]  # node -> key -> messages missing
    rejected: dict[str, dict[str, int]]  # node -> reason -> payloads rejected
    collector_rejected: dict[str, int] = field(default_factory=dict)  # what `mot3d run` itself could not use
    launcher: LauncherSummary | None = None
    verdict: dict | None = None  # mot3d.verdict.Verdict: complete, problems, notes

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2) + "\n"


def tracks_text(frames: dict[int, codecs.Tracks]) -> str:
    """KITTI tracking result rows of one stream's tracks messages, by frame."""
    return kitti.format_tracks_text((frame, frames[frame]) for frame in sorted(frames))
