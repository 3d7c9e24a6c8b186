"""The live monitor's state and its rich rendering (the bus side is mot3d/commands/monitor.py).

MonitorState is fed decoded metrics and health messages, liveliness changes and the headers of
tracks messages (with their receive times), and answers what the view shows: per evaluator and
class the running metrics (and per detection source, once a tracker switched source), per stream frames evaluated / frames per second / end-to-end latency
(tracks receive time minus the header stamp, which the tracker copies from the detections), and
per node liveness (from its liveliness token) with its health counters.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import asdict, dataclass, field

from pipeline import codecs

METRIC_FRACTIONS = ("MOTA", "MOTP", "sAMOTA", "AMOTA", "AMOTP")
METRIC_COUNTS = ("IDS", "FRAG", "FP", "FN")
RATE_WINDOW_S = 2.0  # frames/s and latency are over the tracks of the last RATE_WINDOW_S seconds


@dataclass
class MetricsView:
    final: bool
    iou: str
    threshold: float
    age_s: float  # since the message arrived
    classes: dict[str, dict[str, float | int | None]]  # class -> METRIC_FRACTIONS + METRIC_COUNTS


@dataclass
class StreamView:
    frames_evaluated: int | None
    frames_without_tracks: int | None
    tracks_seen: int
    fps: float
    latency_p50_ms: float | None
    latency_max_ms: float | None


@dataclass
class NodeView:
    alive: bool
    state: str | None
    pid: int | None
    restarts: int | None
    uptime_s: float | None
    received: int
    published: int
    dropped: int
    rejected: int
    gaps: int
    health_age_s: float | None
    input_missing_s: float | None = None  # its upstream published input that never arrived (pipeline/watch.py)


@dataclass
class MonitorSnapshot:
    """What the monitor shows at one moment, by evaluator (metrics), stream and node."""

    metrics: dict[str, MetricsView] = field(default_factory=dict)
    streams: dict[str, StreamView] = field(default_factory=dict)
    nodes: dict[str, NodeView] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class StreamStats:
    tracks: deque = field(default_factory=deque)  # (receive time s, latency ms) of recent tracks messages
    frames_seen: int = 0
    last_frame: int = -1

    def add(self, now: float, latency_ms: float, frame: int) -> None:
        self.tracks.append((now, latency_ms))
        self.frames_seen += 1
        self.last_frame = max(self.last_frame, frame)
        self.trim(now)

    def trim(self, now: float) -> None:
        while self.tracks and self.tracks[0][0] < now - RATE_WINDOW_S:
            self.tracks.popleft()

    def fps(self, now: float) -> float:
        self.trim(now)
        if len(self.tracks) < 2:
            return 0.0
        span = max(now - self.tracks[0][0], 1e-3)
        return len(self.tracks) / min(span, RATE_WINDOW_S)

    def latency(self) -> tuple[float, float] | None:
        """(p50, max) in ms over the window."""
        if not self.tracks:
            return None
        values = sorted(lat for _, lat in self.tracks)
        return values[len(values) // 2], values[-1]


@dataclass
class NodeStatus:
    alive: bool = False
    health: codecs.Health | None = None
    health_at: float | None = None


class MonitorState:
    def __init__(self, stream: str | None = None):
        self.stream = stream  # show only this stream (None: all)
        self.metrics: dict[str, codecs.Metrics] = {}  # "<evaluator>" or "<evaluator>/<source>" -> latest metrics
        self.metrics_at: dict[str, float] = {}
        self.nodes: dict[str, NodeStatus] = {}
        self.streams: dict[str, StreamStats] = {}

    def on_metrics(self, message: codecs.Metrics, label: str | None = None, now: float | None = None) -> None:
        """`label`: the metrics key after mot/@metrics/ (default: the evaluator's name)."""
        label = label or message.header.source
        held = self.metrics.get(label)
        if held is not None and held.header.stamp_ns > message.header.stamp_ns:
            return  # a cached value answering our history query after a newer message
        self.metrics[label] = message
        self.metrics_at[label] = time.monotonic() if now is None else now

    def on_health(self, message: codecs.Health, now: float | None = None) -> None:
        status = self.nodes.setdefault(message.node, NodeStatus())
        if status.health is not None and status.health.header.stamp_ns > message.header.stamp_ns:
            return  # an older cached value
        status.health = message
        status.health_at = time.monotonic() if now is None else now

    def on_alive(self, node: str, alive: bool) -> None:
        self.nodes.setdefault(node, NodeStatus()).alive = alive

    def on_tracks(self, header: dict, receive_ns: int, now: float | None = None) -> None:
        stream = header.get("stream")
        if not isinstance(stream, str) or (self.stream is not None and stream != self.stream):
            return
        latency_ms = (receive_ns - header.get("stamp_ns", receive_ns)) / 1e6
        self.streams.setdefault(stream, StreamStats()).add(
            time.monotonic() if now is None else now, latency_ms, header.get("frame", -1)
        )

    def has_snapshot(self) -> bool:
        """Metrics of at least one evaluated frame arrived, and every live node has reported its health."""
        evaluated = any(sum(m.frames_evaluated.values()) > 0 for label, m in self.metrics.items() if "/" not in label)
        return evaluated and all(s.health is not None for s in self.nodes.values() if s.alive)

    def snapshot(self, now: float | None = None) -> MonitorSnapshot:
        """Everything the view shows (`--once --json` prints it as JSON)."""
        now = time.monotonic() if now is None else now
        out = MonitorSnapshot()
        for source, m in sorted(self.metrics.items()):
            out.metrics[source] = MetricsView(
                final=m.final,
                iou=m.iou,
                threshold=m.threshold,
                age_s=now - self.metrics_at[source],
                classes={c: {k: v.get(k) for k in METRIC_FRACTIONS + METRIC_COUNTS} for c, v in m.classes.items()},
            )
        for name in self.stream_names():
            stats = self.streams.get(name, StreamStats())
            latency = stats.latency()
            out.streams[name] = StreamView(
                frames_evaluated=self._per_stream("frames_evaluated", name),
                frames_without_tracks=self._per_stream("frames_without_tracks", name),
                tracks_seen=stats.frames_seen,
                fps=stats.fps(now),
                latency_p50_ms=latency[0] if latency else None,
                latency_max_ms=latency[1] if latency else None,
            )
        for name, status in sorted(self.nodes.items()):
            h = status.health
            out.nodes[name] = NodeView(
                alive=status.alive,
                state=h.state if h else None,
                pid=h.pid if h else None,
                restarts=h.restarts if h else None,
                uptime_s=h.uptime_s if h else None,
                received=sum(h.received.values()) if h else 0,
                published=sum(h.published.values()) if h else 0,
                dropped=int(h.extra.get("dropped", 0)) if h else 0,
                rejected=sum(h.rejected.values()) if h else 0,
                gaps=sum(h.gaps.values()) if h else 0,
                health_age_s=now - status.health_at if h else None,
                input_missing_s=h.extra.get("input_missing_s") if h else None,
            )
        return out

    def stream_names(self) -> list[str]:
        names = set(self.streams)
        for m in self.metrics.values():
            names |= set(m.frames_evaluated)
        if self.stream is not None:
            names &= {self.stream}
        return sorted(names)

    def _per_stream(self, field_name: str, stream: str) -> int | None:
        """Over the evaluators' overall metrics (per-source metrics hold a part of the frames)."""
        values = [getattr(m, field_name).get(stream) for label, m in self.metrics.items() if "/" not in label]
        values = [v for v in values if v is not None]
        return max(values) if values else None


def render(snapshot: MonitorSnapshot):
    """rich renderables of a snapshot: metrics per evaluator and class, streams, nodes."""
    from rich.console import Group
    from rich.table import Table

    metrics = Table(
        "evaluator", "class", *METRIC_FRACTIONS, *METRIC_COUNTS, title="running metrics (%)", title_justify="left"
    )
    for source, m in snapshot.metrics.items():
        label = f"{source} ({'final' if m.final else 'running'}, {m.iou} IoU {m.threshold:.2f})"
        for cls, values in m.classes.items():
            metrics.add_row(
                label,
                cls,
                *[_fraction(values.get(k)) for k in METRIC_FRACTIONS],
                *[_count(values.get(k)) for k in METRIC_COUNTS],
            )
            label = ""
    streams = Table(
        "stream",
        "frames evaluated",
        "without tracks",
        "tracks seen",
        "frames/s",
        "latency p50 ms",
        "latency max ms",
        title="streams",
        title_justify="left",
    )
    for name, s in snapshot.streams.items():
        streams.add_row(
            name,
            _count(s.frames_evaluated),
            _count(s.frames_without_tracks),
            str(s.tracks_seen),
            f"{s.fps:.1f}",
            _ms(s.latency_p50_ms),
            _ms(s.latency_max_ms),
        )
    nodes = Table(
        "node",
        "alive",
        "state",
        "pid",
        "restarts",
        "uptime s",
        "received",
        "published",
        "dropped",
        "rejected",
        "gaps",
        title="nodes",
        title_justify="left",
    )
    for name, n in snapshot.nodes.items():
        alive = "[green]alive[/green]" if n.alive else "[bold red]DEAD[/bold red]"
        bad = n.dropped or n.rejected or n.gaps or n.input_missing_s
        state = n.state or "-"
        if n.input_missing_s:
            state = f"[bold red]NO INPUT {n.input_missing_s:.0f} s[/bold red]"
        nodes.add_row(
            name,
            alive,
            state,
            str(n.pid or "-"),
            _count(n.restarts),
            "-" if n.uptime_s is None else f"{n.uptime_s:.1f}",
            str(n.received),
            str(n.published),
            str(n.dropped),
            str(n.rejected),
            str(n.gaps),
            style="red" if not n.alive or bad else None,
        )
    return Group(metrics, streams, nodes)


def _fraction(value) -> str:
    return "-" if not isinstance(value, (int, float)) or not math.isfinite(value) else f"{100.0 * value:.2f}"


def _count(value) -> str:
    return "-" if value is None else str(value)


def _ms(value) -> str:
    return "-" if value is None else f"{value:.2f}"
