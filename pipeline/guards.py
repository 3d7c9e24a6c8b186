"""The checks every node makes at its edge, between decoding a message and handling it.

A message can decode (it is well-formed: the codec's checks, the schema) and still be wrong: a
box of length 0 that would divide by zero in the tracker, a frame 100,000 of a stream of 154, a
second end of stream that says the stream had 10 frames, a stream id in the header that is not the
one in the key. `EdgeGuard.check` rejects those with a reason of `codecs.REJECT_REASONS`, so the
node counts it in its health message (`rejected`) and goes on, as it does for malformed payloads:

- key_mismatch: `header.stream` is the key's stream chunk (`mot/<stream>/...`; `@all` on the
  run-wide keys `mot/@health/<node>` and `mot/@metrics/<node>[/<source>]`), and on keys that name
  their producer (`detections/<source>`, `eos/<node>`, `start/<node>`, `source/<tracker>`,
  `@health/<node>`, `@metrics/<node>`) `header.source` is that name (schemas/README.md section 5).
- bad_size: a box whose l, w or h is not in (0, MAX_BOX_SIZE_M].
- unknown_class: a class that is not a KITTI object type (KNOWN_CLASSES).
- unknown_stream: a frame of a stream that no announcement (mot3d.stream_start) lists, once one
  was received.
- frame_out_of_range: a per-frame message with a frame below 0, at or beyond the stream's
  announced frame count, or (not announced) more than MAX_FRAME_JUMP beyond the newest frame seen.
- duplicate: a frame (or an end or start of stream) its publisher session already sent on that key.
- end_mismatch: an end of stream whose frame count or stream list disagrees with the stream's
  announcement, or says fewer frames than were received; a second, different announcement.

A publisher session is the zenoh source of the sample when the publisher gives one (the bus's
cached publishers do: `sample.source_info`), else the key. The checks are a few comparisons and
reductions over arrays the codec already decoded: no schema validation on the receive path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline import codecs

KNOWN_CLASSES = frozenset(("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc"))
MAX_BOX_SIZE_M = 50.0  # a KITTI tram is ~30 m long
_MIN, _MAX = np.minimum.reduce, np.maximum.reduce  # without the methods' Python-level wrappers
MAX_FRAME_JUMP = 1000  # frames beyond the newest frame seen of a stream nobody announced
RUN_STREAM = "@all"
_NAMED_AFTER_PRODUCER = ("detections", "eos", "start", "source")  # mot/<stream>/<kind>/<producer>
_BOXED = (codecs.Detections, codecs.Tracks, codecs.GroundTruth)


@dataclass(frozen=True)
class Announcement:
    frames: int
    streams: tuple[str, ...]


class EdgeGuard:
    """What one node has accepted so far (announcements, frames per publisher session), and the
    checks of a message against it. `check` raises codecs.MessageError or records the message."""

    def __init__(self) -> None:
        self.announced: dict[str, Announcement] = {}  # stream -> its announcement
        self.run_streams: set[str] | None = None  # every announced stream (None: no announcement yet)
        self.newest: dict[str, int] = {}  # stream -> newest frame accepted
        self._frames: dict[tuple[str, object], set[int]] = {}  # (key, session) -> frames accepted
        self._once: set[tuple[str, object]] = set()  # (key, session) of the ends of stream accepted

    def check(self, key: str, message: codecs.Message, session=None) -> None:
        header = message.header
        self.check_content(key, message)
        if isinstance(message, codecs.StreamStart):
            self._announce(header.stream, message)
        elif isinstance(message, codecs.EndOfStream):
            self._check_end(key, header.stream, message, session)
        elif message.PER_FRAME:
            self._check_frame(key, header.stream, header.frame, session)

    def check_content(self, key: str, message: codecs.Message) -> None:
        """The checks of one message on its own: key agreement, box sizes, classes."""
        self._check_key(key, message)
        if isinstance(message, _BOXED):
            _check_boxes(message)

    # -- the checks ------------------------------------------------------------------------
    def _check_key(self, key: str, message: codecs.Message) -> None:
        problem = key_disagreement(key, message.header.stream, message.header.source)
        if problem:
            raise codecs.MessageError("key_mismatch", problem)

    def _announce(self, stream: str, message: codecs.StreamStart) -> None:
        announcement = Announcement(message.frames, tuple(message.streams))
        known = self.announced.get(stream)
        if known is not None and known != announcement:
            raise codecs.MessageError(
                "end_mismatch",
                f"stream {stream} announced again with {message.frames} frames of {list(message.streams)} "
                f"(first: {known.frames} frames of {list(known.streams)})",
            )
        if stream not in message.streams:
            raise codecs.MessageError("end_mismatch", f"stream {stream} announced without itself in {message.streams}")
        self.announced[stream] = announcement
        self.run_streams = (self.run_streams or set()) | set(message.streams)

    def _check_stream(self, stream: str) -> None:
        if self.run_streams is not None and stream not in self.run_streams:
            raise codecs.MessageError("unknown_stream", f"stream {stream!r} was not announced")

    def _check_frame(self, key: str, stream: str, frame: int, session) -> None:
        self._check_stream(stream)
        announced = self.announced.get(stream)
        if frame < 0 or (announced is not None and frame >= announced.frames):
            limit = f"its {announced.frames} announced frames" if announced is not None else "0"
            raise codecs.MessageError("frame_out_of_range", f"frame {frame} of stream {stream} is outside {limit}")
        newest = self.newest.get(stream)
        if announced is None and newest is not None and frame > newest + MAX_FRAME_JUMP:
            raise codecs.MessageError(
                "frame_out_of_range",
                f"frame {frame} of stream {stream} is more than {MAX_FRAME_JUMP} beyond the newest ({newest})",
            )
        frames = self._frames.setdefault((key, session), set())
        if frame in frames:
            raise codecs.MessageError("duplicate", f"frame {frame} of stream {stream} was already sent on {key}")
        frames.add(frame)
        if newest is None or frame > newest:
            self.newest[stream] = frame

    def _check_end(self, key: str, stream: str, eos: codecs.EndOfStream, session) -> None:
        self._check_stream(stream)
        announced = self.announced.get(stream)
        if announced is not None and (eos.frames != announced.frames or tuple(eos.streams) != announced.streams):
            raise codecs.MessageError(
                "end_mismatch",
                f"end of stream {stream} says {eos.frames} frames of {eos.streams}; "
                f"announced: {announced.frames} frames of {list(announced.streams)}",
            )
        newest = self.newest.get(stream, -1)
        if eos.frames <= newest:
            raise codecs.MessageError(
                "end_mismatch", f"end of stream {stream} says {eos.frames} frames; frame {newest} was received"
            )
        if stream not in eos.streams:
            raise codecs.MessageError("end_mismatch", f"end of stream {stream} does not list it in {eos.streams}")
        if (key, session) in self._once:
            raise codecs.MessageError("duplicate", f"a second end of stream {stream} on {key}")
        self._once.add((key, session))


def key_disagreement(key: str, stream, source) -> str | None:
    """What in a header (its stream and source) disagrees with the key it came on, or None."""
    chunks = key.split("/")
    if len(chunks) < 3 or chunks[0] != "mot":
        return None  # not a mot3d key (a test's private key): nothing to compare
    if chunks[1].startswith("@"):
        expected, producer = RUN_STREAM, chunks[2]
    else:
        expected, producer = chunks[1], chunks[3] if len(chunks) > 3 and chunks[2] in _NAMED_AFTER_PRODUCER else None
    if stream != expected:
        return f"header.stream is {stream!r} on a key of stream {expected!r}"
    if producer is not None and source != producer:
        return f"header.source is {source!r} on a key of producer {producer!r}"
    return None


def _check_boxes(message) -> None:
    classes = message.classes
    if not KNOWN_CLASSES.issuperset(classes):
        unknown = sorted(set(classes) - KNOWN_CLASSES)
        raise codecs.MessageError("unknown_class", f"unknown class(es) {', '.join(map(repr, unknown))}")
    if len(message.boxes):
        sizes = message.boxes[:, 3:6]
        if not (_MIN(sizes, None) > 0 and _MAX(sizes, None) <= MAX_BOX_SIZE_M):  # NaN propagates: refused
            bad = sizes[~((sizes > 0) & (sizes <= MAX_BOX_SIZE_M)).all(axis=1)][0]
            raise codecs.MessageError(
                "bad_size", f"box size l w h {' '.join(f'{v:g}' for v in bad)} outside (0, {MAX_BOX_SIZE_M:g}] m"
            )


def sample_session(sample):
    """The publisher session of a zenoh sample: its source id (zid/eid) when the publisher gave one."""
    info = sample.source_info
    source = info.source_id if info is not None else None
    return None if source is None else f"{source.zid}/{source.eid}"
