"""The standard streaming pipeline on a KITTI-layout dataset (used by `mot3d run` and
`mot3d bench pipeline`): its launch configuration, and the collector that records on the hub
what the nodes publish and turns it into the run's output files."""

from __future__ import annotations

import json
import time
from collections import defaultdict
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from nodes.detector_replay.settings import NO_DETECTOR, DetectorReplayConfig
from nodes.ego_motion.settings import EgoMotionNodeConfig
from nodes.evaluator.settings import EvaluatorNodeConfig
from nodes.recorder.settings import RecorderConfig
from nodes.tracker.settings import TrackerNodeConfig
from nodes.viewer.settings import ViewerConfig
from pipeline import bus, codecs, guards
from pipeline import config as settings
from pipeline.formats import kitti
from pipeline.formats.dataset import parse_categories
from pipeline.launcher import LaunchConfig, Launcher, NodeSpec, replicate

REPLAY, TRACKER, EVALUATOR, RECORDER, EGO_MOTION, VIEWER = (
    "detector_replay",
    "tracker",
    "evaluator",
    "recorder",
    "ego_motion",
    "viewer",
)
LIDAR_EGO = "kiss-icp"  # the pose source the ego_motion node computes from DIR/velodyne/ in the run


@dataclass(frozen=True)
class RunOptions:
    """What `mot3d run` runs: detector_replay -> tracker -> evaluator on a KITTI-layout dataset
    (with `ego="kiss-icp"`, detector_replay -> ego_motion -> tracker; with a recorder config, a
    recorder). Composed of the nodes' own settings (their defaults live there, once);
    `launch_config` adds the wiring between them (who waits for whom, whose end of stream
    counts). Build it with `RunOptions.for_dataset`.

    With `external_detector=S` a detector outside the launch publishes the detections
    (schemas/README.md section 9): the replay publishes the ground truth (and poses) but no
    detections and also waits for S's liveliness token, the tracker tracks S and ends its streams
    on S's ends of stream (the evaluator waits for the tracker while it is on the bus)."""

    replay: DetectorReplayConfig
    tracker: TrackerNodeConfig
    evaluator: EvaluatorNodeConfig | None  # None: no evaluator (the benchmark times tracking alone)
    ego_motion: EgoMotionNodeConfig | None = None  # with ego "kiss-icp"
    recorder: RecorderConfig | None = None
    viewer: ViewerConfig | None = None  # the live Foxglove view
    endpoint: str = "auto"
    max_restarts: int = 2  # per tracker / evaluator (the replay is never restarted: it would replay from the start)
    log_dir: str | None = None
    tracker_shards: tuple[str, ...] = ()  # several trackers, replica i tracking the streams tracker_shards[i] selects
    external_detector: str | None = None  # name S of a detector publishing mot/<s>/detections/S itself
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
        foxglove: str | None = None,
        viewer: int | None = None,
        categories: list[str] | None = None,
        detector: str | None = None,
        mode: str | None = None,
        eval_mode: str | None = None,
        iou: str | None = None,
        threshold: float | None = None,
        rate: float | None = None,
        metrics_period: float | None = None,
        wait_timeout: float | None = None,
        keep_warm_ms: float | None = None,
        trace: bool = False,
        **run,
    ) -> RunOptions:
        """The standard run of `seqs` of `data`; a setting left None keeps its node's default.
        `ego`: none, a data-set pose source (orbslam3, replayed) or kiss-icp (the ego_motion node).
        `record`: the recorder's MCAP file (`foxglove`: its Foxglove-native copy); `viewer`: the
        port of the viewer node's Foxglove WebSocket; `trace`: every node times the hops of its
        messages (pipeline.bus.HopTrace; final health)."""
        given = lambda **kw: {k: v for k, v in kw.items() if v is not None}  # noqa: E731
        cats = ",".join(categories) if categories is not None else None
        lidar = ego == LIDAR_EGO
        replay = DetectorReplayConfig(
            name=REPLAY,
            data=str(Path(data).resolve()),
            seqs=",".join(seqs),
            poses="none" if lidar else ego,
            **given(detector=detector, categories=cats, rate=rate, wait_timeout=wait_timeout),
            trace=trace,
        )
        tracker = TrackerNodeConfig(
            name=TRACKER,
            ego=ego,
            **given(detector=detector, categories=cats, mode=mode, keep_warm_ms=keep_warm_ms),
            trace=trace,
        )
        evaluator = None
        if evaluate:
            evaluator = EvaluatorNodeConfig(
                name=EVALUATOR,
                **given(categories=cats, mode=eval_mode, iou=iou, threshold=threshold, period=metrics_period),
                trace=trace,
            )
        ego_motion = EgoMotionNodeConfig(name=EGO_MOTION, source=LIDAR_EGO, trace=trace) if lidar else None
        recorder = None
        if record:
            copy = str(Path(foxglove).resolve()) if foxglove else ""
            recorder = RecorderConfig(name=RECORDER, out=str(Path(record).resolve()), linger=0.3, foxglove=copy)
        viewer_config = ViewerConfig(name=VIEWER, port=viewer, linger=0.5) if viewer is not None else None
        return cls(replay, tracker, evaluator, ego_motion, recorder, viewer_config, **run)

    @property
    def seqs(self) -> list[str]:
        return self.replay.seqs.split(",")

    @property
    def categories(self) -> list[str]:
        return parse_categories(self.tracker.categories)


def launch_config(o: RunOptions) -> LaunchConfig:
    """The run's nodes with their wiring: the replay waits for every consumer (and the recorder
    and the viewer) and lingers until they left; the tracker ends its streams after the replay's
    end (or the ego_motion node's, whose poses it waits for); the evaluator takes the tracker's
    tracks. A node's args are the settings that differ from its defaults plus the wiring, written out."""
    tracker = replace(o.tracker, eos_from=EGO_MOTION if o.ego_motion else REPLAY)
    consumers = [tracker] + [c for c in (o.evaluator, o.ego_motion) if c is not None]
    servers = [c for c in (o.recorder, o.viewer) if c is not None]  # they serve the run: the replay waits for them
    external = ("detector", "eos_from") if o.external_detector else ()
    if o.external_detector:  # it need not outlast the detector, which may keep running
        tracker = replace(tracker, detector=o.external_detector, eos_from=o.external_detector)
    trackers = [_spec(tracker, "tracker", o.max_restarts, "ego", "eos_from", *external)]
    if o.tracker_shards:  # replicas tracker_0, tracker_1, ... splitting the streams
        trackers = replicate(trackers[0], len(o.tracker_shards), list(o.tracker_shards), "tracker")
    names = [t.name for t in trackers] + [c.name for c in consumers[1:]]  # the consumers' node names
    replay = replace(o.replay, wait_for=",".join(names + [c.name for c in servers]))
    if o.external_detector:
        wait_for = f"{replay.wait_for},{o.external_detector}"
        replay = replace(replay, detector=NO_DETECTOR, linger_for=replay.wait_for, wait_for=wait_for)
    specs = []
    if o.viewer is not None:  # it joins once the recorder listens, so its messages are recorded from the first
        wait_for = o.recorder.name if o.recorder is not None else ""
        viewer = replace(o.viewer, until_gone=",".join(names), wait_for=wait_for)
        specs.append(_spec(viewer, "viewer", 0, "until_gone"))
    if o.recorder is not None:  # it stops once the replay's consumers have left
        recorder = replace(o.recorder, until_gone=",".join(names))
        specs.append(_spec(recorder, "recorder", 0, "until_gone"))
    if o.evaluator is not None:
        evaluator = replace(o.evaluator, tracks_from=",".join(t.name for t in trackers), eos_from=replay.name)
        specs.append(_spec(evaluator, "evaluator", o.max_restarts, "tracks_from", "eos_from"))
    specs += trackers
    if (
        o.ego_motion is not None
    ):  # restarted, it would start a new odometry mid-stream: a tracker would see the world jump
        specs.append(_spec(replace(o.ego_motion, eos_from=replay.name), "ego_motion", 0, "source", "eos_from"))
    specs.append(
        _spec(replay, "detector_replay", 0, "poses", "wait_for", *(("detector", "linger_for") if external else ()))
    )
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
    return run_launch(launch_config(options), echo, on_start, record_all)


def run_launch(
    config: LaunchConfig, echo: bool = True, on_start=None, record_all: bool = False, host: str | None = None
) -> DatasetRun:
    """Any launch configuration, run as `run_dataset` runs the standard one (`mot3d launch`);
    `host`: with the file's `hosts`, that host's router and nodes (what the collector sees is what
    reaches that host)."""
    launcher = Launcher(config, echo=echo, host=host)
    hub = launcher.open_hub()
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


def write_outputs(
    result: DatasetRun, out: Path, seqs: list[str] | None = None, write_errors: list | None = None
) -> RunSummary:
    """OUT/data_0/SSSS.txt, metrics.json, health.json and run.json (the summary, returned) of a
    finished run, with its verdict (mot3d/verdict.py); `seqs` None: every stream announced or with
    tracks. Each file is written whole or not at all. An output that cannot be written (a full
    disk) is a problem of the verdict, which then also goes into the returned summary; when
    run.json itself does not fit, the result files are removed (nothing stands without its
    verdict), then an incomplete recording, until it does. `write_errors`: (path, OSError) of the
    outputs that could not be written before (they are added to)."""
    collector, launcher = result.collector, result.launcher
    if seqs is None:
        seqs = sorted(set(collector.announced()) | {t.header.stream for t in collector.tracks()})
    errors = write_errors if write_errors is not None else []
    evaluated = any(n.node == EVALUATOR for n in launcher.config.nodes)
    observers = tuple(n.name for n in launcher.config.nodes if n.node == VIEWER)  # best-effort subscribers

    def verdict():
        from mot3d.verdict import judge

        final = collector.final_health()
        pipeline_health = {node: processes for node, processes in final.items() if node not in observers}
        return judge(
            seqs,
            collector.announced(),
            collector.tracks(),
            collector.final_metrics(),
            pipeline_health,
            launcher,
            evaluated=evaluated,
            write_errors=errors,
        )

    judged = verdict()
    try:
        summary = collector.write(
            out, seqs, observers, {"complete": judged.complete, "problems": list(map(str, judged.problems))}
        )
    except OSError as exc:
        errors.append((exc.filename or str(out), exc))
        _remove(out, ("data_0", "metrics.json", "health.json"))
        judged, summary = verdict(), collector.summary(observers)
    summary.launcher = LauncherSummary(
        exit_code=result.exit_code,
        events=launcher.events,
        restarts={name: c.restarts for name, c in launcher.children.items()},
        hosts_lost=list(launcher.host_watch.lost) if launcher.host_watch is not None else [],
    )
    summary.tracks_latency_ms = collector.tracks_latency_ms()
    summary.tracks_latency_ms_by_stream = {
        stream: latency_stats(values) for stream, values in collector.tracks_latencies().items()
    }
    summary.verdict = judged.to_dict()
    for room in ((), ("data_0", "metrics.json", "health.json"), ("recording.mcap",)):
        _remove(out, room)
        try:
            kitti.write_text_atomic(out / "run.json", summary.to_json())
            break
        except OSError as exc:
            errors.append((str(out / "run.json"), exc))
            summary.verdict = verdict().to_dict()
    return summary


def _remove(folder: Path, names) -> None:
    import shutil

    for name in names:
        path = folder / name
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        elif path.exists():
            path.unlink()


def summary_line(command: str, summary: RunSummary, streams: int, out: Path) -> str:
    from mot3d.verdict import Verdict

    verdict = Verdict.from_dict(summary.verdict) if summary.verdict else None
    return (
        f"{command}: {summary.tracks_messages} tracks messages over {streams} sequence(s) -> {out / 'data_0'}; "
        f"final metrics: {'yes' if summary.final_metrics else 'NO'} -> {out / 'metrics.json'}; "
        f"launcher exit code {summary.launcher.exit_code}"
        + (f"; hosts lost: {', '.join(summary.launcher.hosts_lost)}" if summary.launcher.hosts_lost else "")
        + (f"\n{command}: the run is {verdict.summary()}" if verdict else "")
    )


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

    def tracks_latency_ms(self) -> dict[str, float]:
        """p50 / p99 / max of tracks receive time (here) minus their stamp (the detections' publish time)."""
        return latency_stats([v for values in self.tracks_latencies().values() for v in values])

    def tracks_latencies(self) -> dict[str, list[float]]:
        """Per stream, each tracks message's receive time minus its stamp, in ms."""
        from pipeline.mcap_io import peek_header

        out: dict[str, list[float]] = defaultdict(list)
        for t, _, payload in self.received["tracks"]:
            header = peek_header(payload)
            if header is None or not isinstance(header.get("stamp_ns"), int):
                continue  # not a tracks message (the collector counts it when decoding)
            out[str(header.get("stream"))].append((t - header["stamp_ns"]) / 1e6)
        return dict(out)

    def streams(self) -> list[str]:
        """The streams of the run: those the final metrics evaluated, and those with tracks."""
        final = next((m for m in reversed(self.metrics()) if m.final), None)
        names = set(final.frames_evaluated) if final else set()
        return sorted(names | {t.header.stream for t in self.tracks()})

    def final_metrics(self) -> codecs.Metrics | None:
        return next((m for m in reversed(self.metrics()) if m.final), None)

    def final_metrics_received_ns(self) -> int | None:
        """When (time.time_ns) the last final metrics message arrived here, or None."""
        for t, _, payload in reversed(self.received["metrics"]):
            try:
                if codecs.decode(codecs.Metrics, payload).final:
                    return t
            except codecs.MessageError:
                continue
        return None

    def write(
        self, out: Path, seqs: list[str], observers: tuple[str, ...] = (), verdict: dict | None = None
    ) -> RunSummary:
        """OUT/data_0/SSSS.txt, OUT/metrics.json (with `verdict`, when given, under the key
        "verdict"), OUT/health.json, each written whole or not at all; returns the run's summary.
        `observers`: nodes with best-effort subscriptions (the viewer), whose missed messages
        (dropped when behind, or published before they joined) are not gaps of the pipeline. A
        frame tracked twice is written as first received (the verdict says if they differ)."""
        by_stream: dict[str, dict[int, codecs.Tracks]] = defaultdict(dict)
        for t in self.tracks():
            by_stream[t.header.stream].setdefault(t.header.frame, t)
        for seq in seqs:
            kitti.write_text_atomic(out / "data_0" / f"{seq}.txt", tracks_text(by_stream.get(seq, {})))
        final = self.final_metrics()
        if final is not None:
            document = final.classes if verdict is None else {"verdict": verdict, **final.classes}
            kitti.write_text_atomic(out / "metrics.json", json.dumps(document, indent=2) + "\n")
        health = [h for processes in self.final_health().values() for h in processes]
        kitti.write_text_atomic(
            out / "health.json", json.dumps([codecs.to_jsonable(codecs.to_obj(h)) for h in health], indent=2) + "\n"
        )
        return self.summary(observers)

    def summary(self, observers: tuple[str, ...] = ()) -> RunSummary:
        tracks, metrics = self.tracks(), self.metrics()
        final = next((m for m in reversed(metrics) if m.final), None)
        health = [h for processes in self.final_health().values() for h in processes]
        return RunSummary(
            tracks_messages=len(tracks),
            metrics_messages=len(metrics),
            final_metrics=final is not None,
            frames_evaluated=final.frames_evaluated if final else None,
            frames_without_tracks=final.frames_without_tracks if final else None,
            gaps={h.node: h.gaps for h in health if h.gaps and h.node not in observers},
            observer_gaps={h.node: h.gaps for h in health if h.gaps and h.node in observers},
            rejected={h.node: h.rejected for h in health if h.rejected},
            collector_rejected=dict(self.rejected),
        )


@dataclass
class LauncherSummary:
    exit_code: int
    events: list[str]  # what the launcher did, in order
    restarts: dict[str, int]  # per node
    hosts_lost: list[str] = field(default_factory=list)  # with hosts: those lost during the run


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
    observer_gaps: dict[str, dict[str, int]] = field(default_factory=dict)  # the same, of best-effort observers
    launcher: LauncherSummary | None = None
    tracks_latency_ms: dict[str, float] = field(default_factory=dict)  # p50 / p99 / max, tracks received - stamp
    tracks_latency_ms_by_stream: dict[str, dict[str, float]] = field(default_factory=dict)
    collector_rejected: dict[str, int] = field(default_factory=dict)  # what `mot3d run` itself could not use
    verdict: dict | None = None  # mot3d.verdict.Verdict: complete, problems, notes

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2) + "\n"


def latency_stats(values: list[float]) -> dict[str, float]:
    """p50 / p99 / max of latencies (empty without any)."""
    import numpy as np

    if not values:
        return {}
    return {"p50": float(np.median(values)), "p99": float(np.percentile(values, 99)), "max": float(max(values))}


def tracks_text(frames: dict[int, codecs.Tracks]) -> str:
    """KITTI tracking result rows of one stream's tracks messages, by frame."""
    return kitti.format_tracks_text((frame, frames[frame]) for frame in sorted(frames))
