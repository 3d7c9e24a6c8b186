"""Who publishes and reads which keys: the one table the generated access control is made from.

Each node type's role is a function of its settings (the node's config dataclass, or anything
with the same attributes) giving its `Access`: the keys it publishes, subscribes to, answers
queries on (queryables) and queries, built with the key helpers of `pipeline/bus.py` that the
nodes themselves publish and subscribe with. `schemas/README.md`'s table of keys says the same
in prose. Every node also has the `common` part: its liveliness token `mot/@alive/<name>`, its
health `mot/@health/<name>` (a latest-value key, see below), the liveliness of the others
(`mot/@alive/*`, to wait for them), its flush query (`mot/@flush/<name>`), and recovery
(pipeline/recovery.py): answering queries on its cache `mot/@cache/<name>/**` and querying the
others' caches when it is restarted.

`latest` keys are published with a cache of the last message (`bus.Publisher(latest=True)`:
zenoh.ext's AdvancedPublisher), so a subscriber that joins later gets the current value at once
(the monitor); the cache answers queries and announces itself on `<key>/@adv/**`, which the access
control must allow too (`**` never matches a chunk starting with `@`).

A node given as a program (`node: examples/noisy_detector.py`) has no entry here: under a
launch file's `security`, its entry must say its keys (`access: {publishes: [...], ...}`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields

from pipeline import bus
from pipeline.recovery import CACHE_PREFIX
from pipeline.state_store import STATE_PREFIX

MONITOR = "monitor"  # the client name (certificate) of `mot3d monitor`: reads, never publishes


@dataclass(frozen=True)
class Access:
    publishes: tuple[str, ...] = ()
    subscribes: tuple[str, ...] = ()
    queryables: tuple[str, ...] = ()  # it answers queries on these
    queries: tuple[str, ...] = ()  # it sends queries on these
    latest: tuple[str, ...] = ()  # published with a cache for late joiners (also in publishes)
    reads_latest: tuple[str, ...] = ()  # subscribed with history (also in subscribes)
    liveliness: tuple[str, ...] = ()  # its own liveliness tokens
    watches: tuple[str, ...] = ()  # liveliness it subscribes to / queries

    def __or__(self, other: Access) -> Access:
        return Access(**{f.name: _union(getattr(self, f.name), getattr(other, f.name)) for f in fields(self)})

    @classmethod
    def from_mapping(cls, mapping: dict, where: str) -> Access:
        """An `access:` entry of a launch file (lists of key expressions); ValueError naming `where`."""
        allowed = {f.name for f in fields(cls)}
        unknown = sorted(set(mapping) - allowed)
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {', '.join(unknown)} (allowed: {', '.join(sorted(allowed))})")
        out = {}
        for key, value in mapping.items():
            if isinstance(value, str):
                value = [value]
            if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
                raise ValueError(f"{where}.{key}: must be a list of key expressions")
            out[key] = tuple(value)
        return cls(**out)


def _union(a: tuple, b: tuple) -> tuple:
    return a + tuple(x for x in b if x not in a)


def names(value: str) -> list[str]:
    """A comma-separated setting (node names, stream selectors) as a list."""
    return [v.strip() for v in str(value).split(",") if v.strip()]


def selects(selectors: str, stream: str) -> bool:
    """Whether the comma-separated key-expression chunks `selectors` select the stream `stream`."""
    key_expr = bus._zenoh().KeyExpr
    return any(key_expr(f"mot/{s}").includes(key_expr(f"mot/{stream}")) for s in names(selectors))


def common(name: str) -> Access:
    health = f"{bus.HEALTH_PREFIX}/{name}"
    return Access(
        publishes=(health,),
        latest=(health,),
        queryables=(f"{CACHE_PREFIX}/{name}/**",),
        queries=(f"{bus.FLUSH_PREFIX}/{name}", f"{CACHE_PREFIX}/**"),
        liveliness=(f"{bus.ALIVE_PREFIX}/{name}",),
        watches=(f"{bus.ALIVE_PREFIX}/*",),
    )


def detector_replay(s) -> Access:
    publishes = [bus.groundtruth_key("*"), bus.detections_key("*", s.detector), bus.points_key("*")]
    publishes += [bus.eos_key("*", s.name), bus.start_key("*", s.name)]
    if s.poses != "none":
        publishes.append(bus.pose_key("*", s.poses))
    return Access(publishes=tuple(publishes))


def tracker(s) -> Access:
    from pipeline.control import control_key, source_key

    subscribes, publishes = [], []
    for streams in names(s.streams):
        subscribes += [bus.start_key(streams, "*"), bus.detections_key(streams, "*"), bus.eos_key(streams, s.eos_from)]
        if s.ego != "none":
            subscribes.append(bus.pose_key(streams, s.ego))
        publishes += [bus.tracks_key(streams), source_key(streams, s.name), bus.eos_key(streams, s.name)]
    subscribes.append(f"{bus.HEALTH_PREFIX}/{s.eos_from}")  # pipeline/watch.py: what it published
    snapshots = f"{STATE_PREFIX}/{s.name}/*"  # nodes/tracker/snapshot.py, kept by the launcher's store
    publishes.append(snapshots)
    return Access(
        publishes=tuple(publishes),
        subscribes=tuple(subscribes),
        queryables=(control_key(s.name),),
        queries=(snapshots,),
    )


def evaluator(s) -> Access:
    from pipeline.control import source_key

    subscribes = [bus.start_key("*", "*"), bus.groundtruth_key("*"), bus.tracks_key("*"), bus.eos_key("*", s.eos_from)]
    for tracker_name in names(s.tracks_from):
        subscribes += [bus.eos_key("*", tracker_name), source_key("*", tracker_name)]
        subscribes.append(f"{bus.HEALTH_PREFIX}/{tracker_name}")  # pipeline/watch.py
    metrics = (f"{bus.METRICS_PREFIX}/{s.name}", f"{bus.METRICS_PREFIX}/{s.name}/*")
    return Access(publishes=metrics, latest=metrics, subscribes=tuple(subscribes))


def ego_motion(s) -> Access:
    return Access(
        publishes=(bus.pose_key("*", s.source), bus.eos_key("*", s.name)),
        subscribes=(bus.points_key("*"), bus.eos_key("*", s.eos_from)),
    )


def recorder(s) -> Access:
    return Access(subscribes=tuple(names(s.keys)))


# what late joiners (the monitor) ask the latest-value caches for: a cache is sent these queries
LATEST_FAMILIES = (f"{bus.METRICS_PREFIX}/**", f"{bus.HEALTH_PREFIX}/*")


def viewer(s) -> Access:
    """The live Foxglove view (nodes/viewer): everything it draws, best effort."""
    return Access(
        subscribes=(
            bus.points_key("*"),
            bus.detections_key("*", "*"),
            bus.groundtruth_key("*"),
            bus.tracks_key("*"),
            bus.pose_key("*", "*"),
            f"{bus.METRICS_PREFIX}/**",
            f"{bus.HEALTH_PREFIX}/*",
        )
    )


def monitor() -> Access:
    """`mot3d monitor`: metrics, health and tracks, with the latest values; liveliness."""
    return Access(
        subscribes=(*LATEST_FAMILIES, bus.tracks_key("*")),
        reads_latest=LATEST_FAMILIES,
        watches=(f"{bus.ALIVE_PREFIX}/*",),
    )


ROLES: dict[str, Callable[[object], Access]] = {
    "detector_replay": detector_replay,
    "tracker": tracker,
    "evaluator": evaluator,
    "ego_motion": ego_motion,
    "recorder": recorder,
    "viewer": viewer,
}


def access_of(node_type: str, settings) -> Access | None:
    """The node's keys (its role plus the common part); None for a type without a role here."""
    role = ROLES.get(node_type)
    if role is None:
        return None
    return role(settings) | common(settings.name)
