"""The rules of the detector contract (schemas/README.md, sections 4-8 and 13), checked on what
the hub saw of a detector S: every message on mot/<stream>/detections/S and mot/<stream>/eos/S,
in arrival order, plus the tracker's last health message and the ground truth's frame counts.

Pure: no zenoh here. `mot3d conformance` (mot3d/commands/conformance.py) runs the pipeline
against the detector and collects what this module checks; the tests feed it deliberately broken
message sequences. Each rule gives PASS, FAIL (with the first offending key and frame) or SKIP
(not applicable: e.g. `bbox2d` without an evaluation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import jsonschema

from pipeline import codecs

RULES = (
    "alive",
    "schema",
    "stream",
    "source",
    "seq",
    "frames",
    "eos",
    "yaw",
    "boxes",
    "classes",
    "bbox2d",
    "tracker",
    "tracks",
)
COUNTED_BY_THE_TRACKER = ("ignored_detections", "late_detections", "frames_missed")  # health extra
KNOWN_EOS_PRODUCERS = ("detector_replay", "tracker", "ego_motion")  # ends of stream that are not the detector's


@dataclass(frozen=True)
class RuleResult:
    rule: str
    passed: bool | None  # None: skipped
    detail: str

    def line(self) -> str:
        verdict = "SKIP" if self.passed is None else "PASS" if self.passed else "FAIL"
        return f"{verdict}  {self.rule:<8} {self.detail}"


@dataclass
class Observed:
    """What a conformance run saw. `messages`: (key, payload) of every message on mot/**, in the
    order the hub received them."""

    detector: str
    messages: list[tuple[str, bytes]]
    categories: list[str]
    alive: bool = True
    evaluated: bool = False  # a KITTI evaluation ran on the tracks (it needs bbox2d)
    groundtruth_frames: dict[str, int] | None = None  # stream -> frames, from the ground truth's end of stream
    tracker_finished: bool | None = None  # None: no tracker ran
    tracker_health: codecs.Health | None = None
    tracks: RuleResult | None = None  # the comparison with offline tracking, made by the caller


@dataclass
class _Message:
    index: int  # arrival order
    key: str
    stream: str  # the key's stream chunk
    message: codecs.Message


@dataclass
class _Seen:
    detections: dict[str, list[_Message]] = field(default_factory=dict)  # stream -> in arrival order
    ends: dict[str, list[_Message]] = field(default_factory=dict)
    by_key: dict[str, list[_Message]] = field(default_factory=dict)
    invalid: list[str] = field(default_factory=list)  # "key: reason" of what did not decode or validate
    elsewhere: list[str] = field(default_factory=list)  # ends of stream on other keys, maybe the detector's

    def all(self) -> list[_Message]:
        return sorted((m for ms in self.by_key.values() for m in ms), key=lambda m: m.index)


def _collect(observed: Observed) -> _Seen:
    seen = _Seen()
    name = observed.detector
    for index, (key, payload) in enumerate(observed.messages):
        parts = key.split("/")
        if len(parts) != 4 or parts[0] != "mot" or parts[2] not in ("detections", "eos"):
            continue
        if parts[3] != name:
            if parts[2] == "eos" and parts[3] not in KNOWN_EOS_PRODUCERS:
                seen.elsewhere.append(key)
            continue
        cls = codecs.Detections if parts[2] == "detections" else codecs.EndOfStream
        try:
            obj = codecs.unpack(payload)
            message = codecs.from_obj(cls, obj)
            codecs.validate_against_schema(obj)
        except codecs.MessageError as exc:
            seen.invalid.append(f"{key}: {exc}")
            continue
        except jsonschema.ValidationError as exc:
            seen.invalid.append(f"{key}: schema: {exc.message}")
            continue
        item = _Message(index, key, parts[1], message)
        (seen.detections if cls is codecs.Detections else seen.ends).setdefault(parts[1], []).append(item)
        seen.by_key.setdefault(key, []).append(item)
    return seen


def check(observed: Observed) -> list[RuleResult]:
    """Every rule of RULES, in that order."""
    seen = _collect(observed)
    results = [
        _alive(observed),
        _schema(seen),
        _stream(seen),
        _source(seen, observed.detector),
        _seq(seen),
        _frames(seen, observed),
        _eos(seen, observed),
        _yaw(seen),
        _boxes(seen),
        _classes(seen, observed.categories),
        _bbox2d(seen, observed.evaluated),
        _tracker(observed),
        observed.tracks or RuleResult("tracks", None, "no offline detections of this source to compare with"),
    ]
    assert tuple(r.rule for r in results) == RULES
    return results


def _where(m: _Message) -> str:
    return f"{m.key} frame {m.message.header.frame} (seq {m.message.header.seq})"


def _alive(observed: Observed) -> RuleResult:
    token = f"mot/@alive/{observed.detector}"
    if observed.alive:
        return RuleResult("alive", True, f"{token} was declared")
    return RuleResult("alive", False, f"{token} never appeared: declare it before waiting for the tracker (section 9)")


def _schema(seen: _Seen) -> RuleResult:
    n_det, n_eos = sum(map(len, seen.detections.values())), sum(map(len, seen.ends.values()))
    if seen.invalid:
        more = f" (and {len(seen.invalid) - 1} more)" if len(seen.invalid) > 1 else ""
        return RuleResult("schema", False, f"{seen.invalid[0]}{more}")
    if not n_det:
        return RuleResult("schema", False, "no detections message arrived")
    return RuleResult("schema", True, f"{n_det} detections and {n_eos} end(s) of stream decode and validate")


def _stream(seen: _Seen) -> RuleResult:
    for m in seen.all():
        if m.message.header.stream != m.stream:
            return RuleResult(
                "stream", False, f"{_where(m)}: header.stream {m.message.header.stream!r} is not the key's {m.stream!r}"
            )
    return RuleResult("stream", True, "header.stream is the key's stream chunk")


def _source(seen: _Seen, name: str) -> RuleResult:
    for m in seen.all():
        if m.message.header.source != name:
            return RuleResult(
                "source", False, f"{_where(m)}: header.source {m.message.header.source!r} is not {name!r}"
            )
    return RuleResult("source", True, f"header.source is {name!r}")


def _seq(seen: _Seen) -> RuleResult:
    for key, messages in seen.by_key.items():
        for expected, m in enumerate(messages):
            if m.message.header.seq != expected:
                return RuleResult(
                    "seq",
                    False,
                    f"{key}: message {expected} has seq {m.message.header.seq} (seq counts 0, 1, 2, ... per key)",
                )
    return RuleResult("seq", True, f"0, 1, 2, ... on each of {len(seen.by_key)} key(s)")


def _expected_frames(stream: str, seen: _Seen, observed: Observed) -> int | None:
    if observed.groundtruth_frames and stream in observed.groundtruth_frames:
        return observed.groundtruth_frames[stream]
    ends = seen.ends.get(stream)
    return ends[0].message.frames if ends else None


def _frames(seen: _Seen, observed: Observed) -> RuleResult:
    streams = sorted(set(seen.detections) | set(observed.groundtruth_frames or {}))
    for stream in streams:
        frames = [m.message.header.frame for m in seen.detections.get(stream, [])]
        n = _expected_frames(stream, seen, observed)
        n = len(frames) if n is None else n
        if frames == list(range(n)):
            continue
        missing = sorted(set(range(n)) - set(frames))
        if missing:
            return RuleResult(
                "frames",
                False,
                f"stream {stream}: {len(missing)} of {n} frames never published, first {missing[0]}"
                " (publish every frame, an empty one with 0 rows)",
            )
        extra = sorted({f for f in frames if f >= n or f < 0 or frames.count(f) > 1})
        if extra:
            return RuleResult("frames", False, f"stream {stream}: frame {extra[0]} is outside 0..{n - 1} or repeated")
        first = next(i for i, f in enumerate(frames) if f != i)
        return RuleResult("frames", False, f"stream {stream}: frame {frames[first]} arrived in place of frame {first}")
    total = sum(len(v) for v in seen.detections.values())
    return RuleResult("frames", True, f"every frame once, in order: {total} frames over {len(streams)} stream(s)")


def _eos(seen: _Seen, observed: Observed) -> RuleResult:
    name = observed.detector
    streams = sorted(set(seen.detections) | set(observed.groundtruth_frames or {}))
    lists = []
    for stream in streams:
        key = f"mot/{stream}/eos/{name}"
        ends = seen.ends.get(stream, [])
        if not ends:
            hint = (
                f"; ends of stream seen elsewhere: {', '.join(sorted(set(seen.elsewhere)))}" if seen.elsewhere else ""
            )
            return RuleResult("eos", False, f"stream {stream}: no end of stream on {key}{hint}")
        if len(ends) > 1:
            return RuleResult("eos", False, f"stream {stream}: {len(ends)} ends of stream on {key}")
        end, detections = ends[0], seen.detections.get(stream, [])
        if detections and end.index < detections[-1].index:
            return RuleResult("eos", False, f"{key} arrived before the stream's last detections message")
        n = _expected_frames(stream, seen, observed)
        if end.message.frames != len(detections) or (n is not None and end.message.frames != n):
            return RuleResult(
                "eos",
                False,
                f"{key}: frames = {end.message.frames}, but {len(detections)} frames were published"
                + (f" and the stream has {n}" if n is not None else ""),
            )
        if end.message.header.frame != -1:
            return RuleResult("eos", False, f"{key}: header.frame is {end.message.header.frame}, not -1")
        lists.append(end.message.streams)
    if any(s != lists[0] for s in lists) or (lists and sorted(lists[0]) != streams):
        return RuleResult(
            "eos",
            False,
            f"the ends' streams lists {lists} must all be the run's streams {streams}, in publishing order",
        )
    return RuleResult("eos", True, f"one end of stream per stream on mot/<stream>/eos/{name}, after its last frame")


def _yaw(seen: _Seen) -> RuleResult:
    for m in seen.all():
        if isinstance(m.message, codecs.Detections) and len(m.message.boxes):
            yaw = m.message.boxes[:, 6]
            bad = (yaw < -math.pi) | (yaw >= math.pi)
            if bad.any():
                return RuleResult("yaw", False, f"{_where(m)}: yaw {float(yaw[bad][0])!r} is outside [-pi, pi)")
    return RuleResult("yaw", True, "every yaw is in [-pi, pi)")


def _boxes(seen: _Seen) -> RuleResult:
    for m in seen.all():
        if isinstance(m.message, codecs.Detections) and len(m.message.boxes):
            sizes = m.message.boxes[:, 3:6]
            if (sizes <= 0).any():
                return RuleResult("boxes", False, f"{_where(m)}: a box size l, w or h is not positive")
    return RuleResult("boxes", True, "every box has positive l, w, h")


def _classes(seen: _Seen, categories: list[str]) -> RuleResult:
    unknown: dict[str, int] = {}
    for m in seen.all():
        if isinstance(m.message, codecs.Detections):
            for c in m.message.classes:
                if c not in categories:
                    unknown[c] = unknown.get(c, 0) + 1
    if unknown:
        listed = ", ".join(f"{c} ({n})" for c, n in sorted(unknown.items()))
        return RuleResult(
            "classes", False, f"classes the tracker ignores: {listed} (it tracks {', '.join(categories)})"
        )
    return RuleResult("classes", True, f"every class is one of {', '.join(categories)}")


def _bbox2d(seen: _Seen, evaluated: bool) -> RuleResult:
    if not evaluated:
        return RuleResult("bbox2d", None, "no KITTI evaluation in this run")
    for m in seen.all():
        if isinstance(m.message, codecs.Detections) and len(m.message.boxes) and m.message.bbox2d is None:
            return RuleResult(
                "bbox2d",
                False,
                f"{_where(m)}: no bbox2d; the evaluation then ignores every false positive (section 8)",
            )
    return RuleResult("bbox2d", True, "every non-empty detections message has bbox2d")


def _tracker(observed: Observed) -> RuleResult:
    if observed.tracker_finished is None:
        return RuleResult("tracker", None, "no tracker ran")
    if not observed.tracker_finished:
        return RuleResult("tracker", False, "the tracker did not end every stream (did every end of stream arrive?)")
    health = observed.tracker_health
    if health is None:
        return RuleResult("tracker", False, "no final health message of the tracker")
    mine = f"/{observed.detector}"
    counted = {f"rejected {r}": n for r, n in health.rejected.items()}
    counted.update({f"gaps on {k}": n for k, n in health.gaps.items() if k.endswith(mine)})
    counted.update({f"publisher resets on {k}": n for k, n in health.publisher_resets.items() if k.endswith(mine)})
    counted.update({name: int(health.extra.get(name, 0)) for name in COUNTED_BY_THE_TRACKER})
    counted = {k: n for k, n in counted.items() if n}
    if counted:
        return RuleResult("tracker", False, "the tracker counted " + ", ".join(f"{k}: {n}" for k, n in counted.items()))
    return RuleResult("tracker", True, "the tracker ended every stream and counted nothing")
