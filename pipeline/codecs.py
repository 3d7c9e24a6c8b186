"""Encode and decode the mot3d bus messages (msgpack), as defined by the JSON Schemas in `schemas/`.

Every message is a msgpack map `{"header": {...}, <fields>}`. Numeric arrays are maps
`{"dtype": "float64", "shape": [N, 7], "data": <bin>}` holding raw little-endian bytes in C order.
`decode` checks a payload as strictly as the schema does (plus what a schema cannot say: byte
counts, row counts shared by the arrays of a message, finite floats) and raises `MessageError`
with a short reason a node counts in its health message. The schemas stay the reference: tests
validate every encoded message against them with `validate_against_schema`.

Decoding takes two paths that accept exactly the same payloads (tests/test_schemas.py compares
them over every golden payload changed in 128-584 ways). A well-formed payload is decoded by msgspec
into a typed structure generated from the fields' declarations (`_wire_decoder`): its keys, types
and header values are checked in C as it is read, its arrays are views of their bin's bytes,
and only what no type can say (byte and row counts, finite floats) is checked in Python. Anything
that path refuses goes through `from_obj`, the field-by-field checks, which name the fault.
"""

from __future__ import annotations

import base64
import json
import math
import struct
from dataclasses import dataclass, field, fields
from functools import cache
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, Union

import msgpack
import msgspec
import numpy as np

SCHEMA_DIR = Path(__file__).resolve().parents[1] / "schemas"
FRAME_IDS = ("ego", "camera", "world", "velodyne", "none")
DTYPES = {
    "float32": np.dtype("<f4"),
    "float64": np.dtype("<f8"),
    "int32": np.dtype("<i4"),
    "int64": np.dtype("<i8"),
    "uint8": np.dtype("u1"),
}

# reasons a payload is rejected (the keys of a health message's `rejected` counters): malformed
# (the codec's own checks) ...
REJECT_REASONS = (
    "not_msgpack",
    "wrong_schema",
    "schema_version",
    "missing_field",
    "unknown_field",
    "bad_type",
    "non_finite",
    "bad_shape",
    # ... or well-formed but wrong (pipeline/guards.py, the checks every node makes at its edge)
    "too_large",  # over the message type's MAX_BYTES, refused before unpacking
    "key_mismatch",  # header.stream or header.source disagree with the key
    "bad_size",  # a box size (l, w, h) not positive or absurd
    "unknown_class",  # a class that is not a KITTI object type
    "unknown_stream",  # a stream its producer did not announce
    "frame_out_of_range",  # beyond the announced frames of the stream, or far beyond those seen
    "duplicate",  # a (stream, frame) its publisher already sent
    "end_mismatch",  # an end (or start) of stream that disagrees with the announcement or what was received
    "unknown_source",  # a control request for a detection source that published nothing
)


class MessageError(ValueError):
    """A payload that is not a valid message. `reason` is one of REJECT_REASONS."""

    def __init__(self, reason: str, detail: str):
        assert reason in REJECT_REASONS
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


@dataclass
class Header:
    schema: str
    version: int
    stream: str
    frame: int
    stamp_ns: int
    seq: int
    source: str
    frame_id: str

    def to_obj(self) -> dict:
        return {
            "schema": self.schema,
            "version": self.version,
            "stream": self.stream,
            "frame": self.frame,
            "stamp_ns": self.stamp_ns,
            "seq": self.seq,
            "source": self.source,
            "frame_id": self.frame_id,
        }

    def with_seq(self, seq: int) -> Header:
        """A copy with sequence number `seq` (what a publisher stamps)."""
        return Header(
            self.schema, self.version, self.stream, self.frame, self.stamp_ns, seq, self.source, self.frame_id
        )


_HEADER_TYPES = {
    "schema": str,
    "version": int,
    "stream": str,
    "frame": int,
    "stamp_ns": int,
    "seq": int,
    "source": str,
    "frame_id": str,
}
_HEADER_FIELDS = tuple(_HEADER_TYPES.items())
_HEADER_KEYS = frozenset(_HEADER_TYPES)


# ----------------------------------------------------------------------------------------------
# field kinds


@dataclass(frozen=True)
class Array:
    """A numeric array field. In `shape`, "N" is the row count shared by the message's "N" fields."""

    dtype: str
    shape: tuple
    optional: bool = False

    def encode(self, value, view: bool = False) -> dict:
        """The array map; `view`: its data a memoryview of the array's bytes, no copy (for
        packing right away: msgpack packs it as the same bin, several times faster for a scan)."""
        arr = np.ascontiguousarray(value, dtype=DTYPES[self.dtype])
        return {
            "dtype": self.dtype,
            "shape": list(arr.shape),
            "data": memoryview(arr).cast("B") if view and arr.size else arr.tobytes(),
        }

    def __post_init__(self):
        # what the well-formed case's checks compare with (decode), computed once per field
        if len(self.shape) not in (1, 2) or not all(type(d) is int for d in self.shape[1:]):
            raise ValueError(
                f"Array shape {self.shape}: a symbolic or fixed first dimension and at most one fixed more"
            )
        np_dtype = DTYPES[self.dtype]
        first = self.shape[0]
        object.__setattr__(self, "_ndim", len(self.shape))
        object.__setattr__(self, "_width", self.shape[1] if len(self.shape) == 2 else None)
        object.__setattr__(self, "_row_bytes", np_dtype.itemsize * math.prod(self.shape[1:]))
        object.__setattr__(self, "_shared_rows", first == "N")  # the message's shared row count
        object.__setattr__(self, "_fixed_rows", first if type(first) is int else None)
        object.__setattr__(self, "_np_dtype", np_dtype)
        object.__setattr__(self, "_floating", np_dtype.kind == "f")

    def decode(self, name: str, obj, rows: dict, unchecked: list | None = None) -> np.ndarray:
        """The field's array, a view of the payload's bytes. The well-formed case takes a few
        operations (every message of every node comes this way); anything else goes through
        `_checked`, which accepts exactly the same and names what is wrong. With `unchecked`, a
        list, a float array's (name, array) is appended to it instead of being checked for
        finite values here: `from_obj` checks a message's float arrays together
        (`_refuse_non_finite`), in one reduction instead of one per field."""
        if type(obj) is dict and len(obj) == 3:
            shape, data = obj.get("shape"), obj.get("data")
            if obj.get("dtype") == self.dtype and type(shape) is list and type(data) is bytes:
                arr = self._view(name, shape, data, rows, unchecked)
                if arr is not None:
                    return arr
        return self._checked(name, obj, rows)

    def _view(self, name: str, shape: list, data, rows: dict, unchecked: list | None) -> np.ndarray | None:
        """The array of a well-formed field's shape and data (its bin's bytes), a view of those
        bytes; None if anything is not as `decode` accepts it."""
        if (
            len(shape) == self._ndim
            and type(n := shape[0]) is int
            and n >= 0
            and (self._width is None or (type(width := shape[1]) is int and width == self._width))
            and len(data) == n * self._row_bytes
            and self._rows_agree(name, n, rows)
        ):
            arr = np.ndarray(shape, self._np_dtype, data)  # a view of the payload's bytes: no copy
            if not self._floating or not n:
                return arr
            if unchecked is not None:
                unchecked.append((name, arr))
                return arr
            if _all_finite(arr):
                return arr
        return None

    def wire_type(self) -> type:
        return _array_wire(self.dtype)

    def from_wire(self, name: str, wire, rows: dict, unchecked: list):
        arr = self._view(name, wire.shape, wire.data, rows, unchecked)
        return _REFUSED if arr is None else arr

    def _rows_agree(self, name: str, n: int, rows: dict) -> bool:
        """Whether `n` rows are the field's (its fixed count, or the message's shared one, which
        the first such field sets)."""
        if self._shared_rows:
            known = rows.get("N")
            if known is None:
                rows["N"] = (n, name)
                return True
            return known[0] == n
        return self._fixed_rows is None or self._fixed_rows == n

    def _checked(self, name: str, obj, rows: dict) -> np.ndarray:
        """`decode`, one check after the other: the error of a malformed field."""
        if not isinstance(obj, dict) or obj.keys() != _ARRAY_KEYS:
            raise MessageError("bad_type", f"field '{name}' must be an array map with dtype, shape and data")
        dtype, shape, data = obj["dtype"], obj["shape"], obj["data"]
        if dtype != self.dtype:
            raise MessageError("bad_type", f"field '{name}' must have dtype {self.dtype}, found {dtype!r}")
        if not isinstance(shape, list) or not all(type(s) is int and s >= 0 for s in shape):
            raise MessageError("bad_type", f"field '{name}' shape must be a list of non-negative integers")
        if not isinstance(data, bytes):
            raise MessageError("bad_type", f"field '{name}' data must be msgpack bin")
        if len(shape) != len(self.shape):
            raise MessageError(
                "bad_shape", f"field '{name}' must have {len(self.shape)} dimensions, found shape {shape}"
            )
        for got, want in zip(shape, self.shape):
            if want == "N":
                if rows.setdefault("N", (got, name))[0] != got:
                    raise MessageError(
                        "bad_shape", f"field '{name}' has {got} rows but '{rows['N'][1]}' has {rows['N'][0]}"
                    )
            elif type(want) is int and got != want:
                raise MessageError(
                    "bad_shape", f"field '{name}' must have shape {_shape_text(self.shape)}, found {shape}"
                )
        np_dtype = DTYPES[dtype]
        count = math.prod(shape)
        if len(data) != count * np_dtype.itemsize:
            raise MessageError(
                "bad_shape",
                f"field '{name}' holds {len(data)} bytes, shape {shape} needs {count * np_dtype.itemsize}",
            )
        arr = np.ndarray(shape, np_dtype, data)  # a view of the payload's bytes: no copy
        if np_dtype.kind == "f" and count and not _all_finite(arr):
            raise _non_finite(name)
        return arr


_ARRAY_KEYS = frozenset(("dtype", "shape", "data"))
_SUM = np.add.reduce  # arr.sum() without its Python-level wrapper


def _all_finite(arr: np.ndarray) -> bool:
    """A finite sum means every value is finite (NaN and infinities propagate); only a sum that
    overflowed needs the element-wise check."""
    return math.isfinite(_SUM(arr, None)) or bool(np.isfinite(arr).all())


def _refuse_non_finite(arrays: list[tuple[str, np.ndarray]], joined: np.dtype | None = None) -> None:
    """Raise the error of the first of these (name, float array) that holds a NaN or an infinity."""
    name = _first_non_finite(arrays, joined)
    if name is not None:
        raise _non_finite(name)


def _first_non_finite(arrays: list[tuple[str, np.ndarray]], joined: np.dtype | None) -> str | None:
    """The name of the first of these (name, float array) that holds a NaN or an infinity, if any.
    With `joined`, their one dtype, the common case is one reduction over their bytes joined
    (a copy of a few kB; the reduction's fixed cost is most of a small field's decoding)."""
    if joined is not None and len(arrays) > 1:
        if _all_finite(np.frombuffer(b"".join([arr for _, arr in arrays]), joined)):
            return None
    for name, arr in arrays:
        if not _all_finite(arr):
            return name
    return None


def _non_finite(name: str) -> MessageError:
    return MessageError("non_finite", f"field '{name}' contains NaN or infinite values")


_STR_TYPE = frozenset((str,))

# the well-formed payload's types, checked by msgspec as it decodes (`decode`, `_wire_decoder`)
_NON_NEGATIVE = Annotated[int, msgspec.Meta(ge=0)]
_NON_EMPTY_STR = Annotated[str, msgspec.Meta(min_length=1)]
_REFUSED = object()  # a field kind's from_wire: not as `from_obj` accepts it (from_obj then names the fault)


@cache
def _array_wire(dtype: str) -> type:
    """An array map of `dtype`: exactly its three keys. Its data is a bytes object of its own, as
    msgpack gives it, not a memoryview of the payload: a view would be at the bin's offset in the
    payload, and a float64 array there is mostly unaligned (slower numpy loops, and another type
    for numba)."""
    return msgspec.defstruct(
        f"ArrayWire_{dtype}",
        [("dtype", Literal[dtype]), ("shape", list[_NON_NEGATIVE]), ("data", bytes)],
        forbid_unknown_fields=True,
    )


def _shape_text(shape) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ")"


@dataclass(frozen=True)
class Names:
    """A list of strings with one entry per row ("N")."""

    optional: bool = False

    def encode(self, value) -> list:
        return [str(v) for v in value]

    def decode(self, name: str, obj, rows: dict) -> list:
        strings = isinstance(obj, list) and (
            _STR_TYPE.issuperset(map(type, obj)) or all(isinstance(v, str) for v in obj)
        )
        if not strings or "" in obj:
            raise MessageError("bad_type", f"field '{name}' must be a list of non-empty strings")
        if rows.setdefault("N", (len(obj), name))[0] != len(obj):
            raise MessageError(
                "bad_shape", f"field '{name}' has {len(obj)} entries but '{rows['N'][1]}' has {rows['N'][0]} rows"
            )
        return obj

    def wire_type(self) -> type:
        return list[_NON_EMPTY_STR]

    def from_wire(self, name: str, wire: list, rows: dict, unchecked: list):
        return wire if rows.setdefault("N", (len(wire), name))[0] == len(wire) else _REFUSED


@dataclass(frozen=True)
class Value:
    """A plain msgpack value of one of `types` (bool is never accepted as a number)."""

    types: tuple
    optional: bool = False
    finite: bool = True

    def encode(self, value):
        return value

    def decode(self, name: str, obj, rows: dict):
        if isinstance(obj, bool) and bool not in self.types:
            raise MessageError(
                "bad_type", f"field '{name}' must be {'/'.join(t.__name__ for t in self.types)}, found a boolean"
            )
        if not isinstance(obj, self.types):
            raise MessageError(
                "bad_type",
                f"field '{name}' must be {'/'.join(t.__name__ for t in self.types)}, found {type(obj).__name__}",
            )
        if self.finite and isinstance(obj, float) and not math.isfinite(obj):
            raise MessageError("non_finite", f"field '{name}' is {obj}")
        return obj

    def wire_type(self) -> type | None:
        """None for a map or a list: msgspec's `dict` and `list` take map keys (integers, nested)
        that msgpack's strict map keys refuse, so those fields have no exact wire type."""
        return None if {dict, list} & set(self.types) else Union[self.types]  # noqa: UP007 (a runtime tuple)

    def from_wire(self, name: str, wire, rows: dict, unchecked: list):
        return _REFUSED if self.finite and type(wire) is float and not math.isfinite(wire) else wire


@dataclass(frozen=True)
class Counters:
    """A map of name -> non-negative integer."""

    optional: bool = False

    def encode(self, value) -> dict:
        return {str(k): int(v) for k, v in value.items()}

    def decode(self, name: str, obj, rows: dict) -> dict:
        if not isinstance(obj, dict) or not all(
            isinstance(k, str) and isinstance(v, int) and not isinstance(v, bool) and v >= 0 for k, v in obj.items()
        ):
            raise MessageError("bad_type", f"field '{name}' must map names to non-negative integers")
        return obj

    def wire_type(self) -> type:
        return dict[str, _NON_NEGATIVE]

    def from_wire(self, name: str, wire: dict, rows: dict, unchecked: list):
        return wire


# ----------------------------------------------------------------------------------------------
# messages


def wire(kind, **default):
    """A message field, declared once with how it is encoded (its kind); optional ones default to None."""
    if kind.optional and not default:
        default = {"default": None}
    return field(metadata={"wire": kind}, **default)


def message(cls: type) -> type:
    """A message dataclass; its FIELDS (name -> kind, in order) come from its `wire` fields."""
    cls = dataclass(cls)
    cls.FIELDS = {f.name: f.metadata["wire"] for f in fields(cls) if "wire" in f.metadata}
    cls.KEYS = frozenset(cls.FIELDS) | {"header"}
    floats = {k._np_dtype for k in cls.FIELDS.values() if isinstance(k, Array) and k._floating}
    cls.FLOATS_JOINED = floats.pop() if len(floats) == 1 else None  # from_obj's finiteness check
    cls.WIRE_DECODER = _wire_decoder(cls)
    return cls


def _wire_decoder(cls: type) -> msgspec.msgpack.Decoder | None:
    """msgspec's decoder of `cls`'s payloads, which checks in C what `from_obj` checks of the
    map's structure and values (its keys, their types, the header's literals and non-negative
    counts), generated from the header's and the fields' declarations. None if a field has no
    exact wire type (`Value.wire_type`)."""
    literal = {
        "schema": Literal[cls.SCHEMA],
        "version": Literal[(cls.VERSION, *cls.READS_VERSIONS)],
        "stamp_ns": _NON_NEGATIVE,
        "seq": _NON_NEGATIVE,
        "frame_id": Literal[FRAME_IDS if cls.FRAME_ID is None else cls.FRAME_ID],
    }
    header = [(name, literal.get(name, typ)) for name, typ in _HEADER_FIELDS]
    wire_fields = [("header", msgspec.defstruct(f"{cls.__name__}HeaderWire", header, forbid_unknown_fields=True))]
    for name, kind in cls.FIELDS.items():
        typ = kind.wire_type()
        if typ is None:
            return None
        wire_fields.append((name, typ | msgspec.UnsetType, msgspec.UNSET) if kind.optional else (name, typ))
    wire = msgspec.defstruct(f"{cls.__name__}Wire", wire_fields, kw_only=True, forbid_unknown_fields=True)
    return msgspec.msgpack.Decoder(wire)


class Message:
    """Base of the message dataclasses: SCHEMA name, VERSION, FRAME_ID and FIELDS (name -> kind)."""

    SCHEMA: ClassVar[str]
    VERSION: ClassVar[int] = 1  # written by this codec
    READS_VERSIONS: ClassVar[tuple] = ()  # older versions still decoded (each only lacks optional fields of VERSION)
    FRAME_ID: ClassVar[str | None] = None  # fixed coordinate frame, if the schema fixes one
    MAX_BYTES: ClassVar[int] = 1 << 20  # larger payloads are refused before unpacking ("too_large")
    PER_FRAME: ClassVar[bool] = False  # about one frame of a stream (header.frame >= 0)
    FIELDS: ClassVar[dict]
    KEYS: ClassVar[frozenset]  # the keys a payload's map may have
    FLOATS_JOINED: ClassVar[np.dtype | None]  # the one dtype of its float arrays (None: several)
    WIRE_DECODER: ClassVar[msgspec.msgpack.Decoder | None]  # `decode`'s well-formed case
    header: Header


@message
class Detections(Message):
    SCHEMA: ClassVar[str] = "mot3d.detections"
    FRAME_ID: ClassVar[str] = "ego"
    MAX_BYTES: ClassVar[int] = 8 << 20  # ~80,000 boxes
    PER_FRAME: ClassVar[bool] = True
    header: Header
    boxes: np.ndarray = wire(Array("float64", ("N", 7)))
    scores: np.ndarray = wire(Array("float64", ("N",)))
    classes: list = wire(Names())
    bbox2d: np.ndarray | None = wire(Array("float64", ("N", 4), optional=True))
    alpha: np.ndarray | None = wire(Array("float64", ("N",), optional=True))
    kitti_ry: np.ndarray | None = wire(Array("float64", ("N",), optional=True))


@message
class Tracks(Message):
    SCHEMA: ClassVar[str] = "mot3d.tracks"
    FRAME_ID: ClassVar[str] = "ego"
    MAX_BYTES: ClassVar[int] = 8 << 20
    PER_FRAME: ClassVar[bool] = True
    header: Header
    ids: np.ndarray = wire(Array("int64", ("N",)))
    boxes: np.ndarray = wire(Array("float64", ("N", 7)))
    velocities: np.ndarray = wire(Array("float64", ("N", 3)))
    scores: np.ndarray = wire(Array("float64", ("N",)))
    classes: list = wire(Names())
    hits: np.ndarray = wire(Array("int64", ("N",)))
    time_since_update: np.ndarray = wire(Array("int64", ("N",)))
    bbox2d: np.ndarray | None = wire(Array("float64", ("N", 4), optional=True))
    alpha: np.ndarray | None = wire(Array("float64", ("N",), optional=True))
    kitti_ry: np.ndarray | None = wire(Array("float64", ("N",), optional=True))


@message
class GroundTruth(Message):
    SCHEMA: ClassVar[str] = "mot3d.groundtruth"
    VERSION: ClassVar[int] = 2  # v2 added `image_from_ego` and `image_size`
    READS_VERSIONS: ClassVar[tuple] = (1,)
    FRAME_ID: ClassVar[str] = "ego"
    MAX_BYTES: ClassVar[int] = 8 << 20
    PER_FRAME: ClassVar[bool] = True
    header: Header
    ids: np.ndarray = wire(Array("int64", ("N",)))
    boxes: np.ndarray = wire(Array("float64", ("N", 7)))
    classes: list = wire(Names())
    truncation: np.ndarray = wire(Array("float64", ("N",)))
    occlusion: np.ndarray = wire(Array("float64", ("N",)))
    alpha: np.ndarray = wire(Array("float64", ("N",)))
    bbox2d: np.ndarray = wire(Array("float64", ("N", 4)))
    dontcare_bbox2d: np.ndarray = wire(Array("float64", ("M", 4)))
    # ego-frame points -> homogeneous pixels of the image the 2D boxes are in (KITTI: P2 @ ego_to_camera),
    # and that image's width and height: the evaluator projects tracks without 2D boxes with them
    image_from_ego: np.ndarray | None = wire(Array("float64", (3, 4), optional=True))
    image_size: np.ndarray | None = wire(Array("float64", (2,), optional=True))


@message
class EgoPose(Message):
    SCHEMA: ClassVar[str] = "mot3d.ego_pose"
    FRAME_ID: ClassVar[str] = "world"
    MAX_BYTES: ClassVar[int] = 64 << 10
    PER_FRAME: ClassVar[bool] = True
    header: Header
    matrix: np.ndarray = wire(Array("float64", (4, 4)))
    valid: bool = wire(Value((bool,)), default=True)
    quality: float = wire(Value((int, float)), default=1.0)
    body_from_ego: np.ndarray | None = wire(Array("float64", (4, 4), optional=True))
    ego_from_body: np.ndarray | None = wire(Array("float64", (4, 4), optional=True))


@message
class PointCloud(Message):
    SCHEMA: ClassVar[str] = "mot3d.point_cloud"
    VERSION: ClassVar[int] = 2  # v2 added `ego_from_sensor`
    READS_VERSIONS: ClassVar[tuple] = (1,)
    MAX_BYTES: ClassVar[int] = 64 << 20  # a 128-beam scan is ~5 MB
    PER_FRAME: ClassVar[bool] = True
    header: Header
    points: np.ndarray = wire(Array("float32", ("N", 4)))
    time: np.ndarray | None = wire(Array("float32", ("N",), optional=True))
    ego_from_sensor: np.ndarray | None = wire(
        Array("float64", (4, 4), optional=True)
    )  # ego (box) frame <- sensor frame; None = the same frame


@message
class Metrics(Message):
    SCHEMA: ClassVar[str] = "mot3d.metrics"
    FRAME_ID: ClassVar[str] = "none"
    MAX_BYTES: ClassVar[int] = 4 << 20
    header: Header
    final: bool = wire(Value((bool,)))
    iou: str = wire(Value((str,)))
    threshold: float = wire(Value((int, float)))
    frames_evaluated: dict = wire(Counters())
    frames_without_tracks: dict = wire(Counters())
    classes: dict = wire(Value((dict,)))


@message
class Health(Message):
    SCHEMA: ClassVar[str] = "mot3d.health"
    FRAME_ID: ClassVar[str] = "none"
    header: Header
    node: str = wire(Value((str,)))
    pid: int = wire(Value((int,)))
    restarts: int = wire(Value((int,)))
    uptime_s: float = wire(Value((int, float)))
    state: str = wire(Value((str,)))
    received: dict = wire(Counters())
    published: dict = wire(Counters())
    rejected: dict = wire(Counters())
    gaps: dict = wire(Counters())
    publisher_resets: dict = wire(Counters())
    extra: dict = wire(Value((dict,), optional=True), default_factory=dict)


@message
class EndOfStream(Message):
    SCHEMA: ClassVar[str] = "mot3d.end_of_stream"
    FRAME_ID: ClassVar[str] = "none"
    header: Header
    frames: int = wire(Value((int,)))
    streams: list = wire(Value((list,)))


@message
class StreamStart(Message):
    """Announces a stream before its first frame: how many frames it will have and every stream
    of the producer's run (the same list its ends of stream will carry)."""

    SCHEMA: ClassVar[str] = "mot3d.stream_start"
    FRAME_ID: ClassVar[str] = "none"
    header: Header
    frames: int = wire(Value((int,)))
    streams: list = wire(Value((list,)))


@message
class SourceSwitch(Message):
    """From header.frame on, header.stream is tracked with `detector` (before: `previous`)."""

    SCHEMA: ClassVar[str] = "mot3d.source_switch"
    FRAME_ID: ClassVar[str] = "none"
    header: Header
    detector: str = wire(Value((str,)))
    previous: str = wire(Value((str,)))


MESSAGE_TYPES: dict[str, type] = {
    cls.SCHEMA: cls
    for cls in (
        Detections,
        Tracks,
        GroundTruth,
        EgoPose,
        PointCloud,
        Metrics,
        Health,
        EndOfStream,
        StreamStart,
        SourceSwitch,
    )
}


def schema_file(cls_or_name) -> Path:
    name = cls_or_name if isinstance(cls_or_name, str) else cls_or_name.SCHEMA
    return SCHEMA_DIR / f"{name.split('.', 1)[1]}.schema.json"


# ----------------------------------------------------------------------------------------------
# encode / decode


def to_obj(message: Message, views: bool = False) -> dict:
    """The msgpack-ready map of a message (arrays as dtype/shape/bin maps; with `views`, their
    data memoryviews of the message's arrays instead of copies)."""
    obj = {"header": message.header.to_obj()}
    for name, kind in message.FIELDS.items():
        value = getattr(message, name)
        if value is None:
            if not kind.optional:
                raise ValueError(f"{message.SCHEMA}: field '{name}' is required")
            continue
        obj[name] = kind.encode(value, view=True) if views and isinstance(kind, Array) else kind.encode(value)
    return obj


def encode(message: Message) -> bytes:
    return _pack(to_obj(message, views=True))


def _pack(obj: dict) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


# What `prepare` packs in place of header.stamp_ns and header.seq: never a value a header holds, and
# as uint64 (0xcf, then 0xff bytes) a pattern no UTF-8 string of the header can contain.
_STAMP_PLACEHOLDER = (1 << 64) - 2
_SEQ_PLACEHOLDER = (1 << 64) - 3


@dataclass
class Prepared:
    """A message encoded before it is published: a producer that has a frame's data before the
    frame's time (a replay, a driver assembling a scan) encodes it then, and at the frame's time
    only its header's stamp_ns and seq are written into the payload, in place, as msgpack uint64
    (0xcf: any decoder reads an integer of any width). Published once (`pipeline.bus.Publisher`)."""

    schema: str
    payload: bytearray
    stamp_at: int  # offsets of the two 8-byte big-endian values in `payload`
    seq_at: int

    def stamped(self, stamp_ns: int, seq: int) -> bytearray:
        struct.pack_into(">Q", self.payload, self.stamp_at, stamp_ns)
        struct.pack_into(">Q", self.payload, self.seq_at, seq)
        return self.payload


def prepare(message: Message) -> Prepared:
    """`message` encoded as `encode` does, its header's stamp_ns and seq left to `Prepared.stamped`."""
    obj = to_obj(message, views=True)
    obj["header"].update(stamp_ns=_STAMP_PLACEHOLDER, seq=_SEQ_PLACEHOLDER)
    payload = bytearray(_pack(obj))
    return Prepared(
        message.SCHEMA, payload, _value_at(payload, _STAMP_PLACEHOLDER), _value_at(payload, _SEQ_PLACEHOLDER)
    )


def _value_at(payload: bytearray, placeholder: int) -> int:
    """Where the placeholder's value is: its first occurrence, in the header, which is packed first
    (before it only map and string prefixes, UTF-8 strings, which never hold 0xff, and the header's
    other integers, far below the 2^64 - 256 that 0xcf and seven 0xff bytes would take)."""
    return payload.index(b"\xcf" + placeholder.to_bytes(8, "big")) + 1


def _decode_header(obj) -> Header:
    header = obj.get("header")
    if not isinstance(header, dict):
        raise MessageError(
            "missing_field", "field 'header' is missing" if header is None else "field 'header' must be a map"
        )
    for name, typ in _HEADER_FIELDS:
        if name not in header:
            raise MessageError("missing_field", f"header field '{name}' is missing")
        value = header[name]
        if type(value) is not typ and (not isinstance(value, typ) or isinstance(value, bool)):
            raise MessageError("bad_type", f"header field '{name}' must be {typ.__name__}")
    if len(header) != len(_HEADER_FIELDS):
        unknown = set(header) - _HEADER_KEYS
        raise MessageError("unknown_field", f"unknown header field(s) {', '.join(sorted(map(str, unknown)))}")
    if header["frame_id"] not in FRAME_IDS:
        raise MessageError(
            "bad_type", f"header frame_id must be one of {', '.join(FRAME_IDS)}, found {header['frame_id']!r}"
        )
    for name in ("stamp_ns", "seq"):
        if header[name] < 0:
            raise MessageError("bad_type", f"header field '{name}' must be non-negative")
    return Header(**header)


def unpack(payload: bytes) -> dict:
    try:
        obj = msgpack.unpackb(payload, raw=False)
    except Exception as exc:  # msgpack raises several unrelated exception types
        raise MessageError(
            "not_msgpack", f"payload of {len(payload)} bytes is not msgpack ({type(exc).__name__})"
        ) from None
    if not isinstance(obj, dict):
        raise MessageError("not_msgpack", f"payload is msgpack {type(obj).__name__}, not a map")
    return obj


def from_obj(cls: type, obj: dict) -> Message:
    header = _decode_header(obj)
    if header.schema != cls.SCHEMA:
        raise MessageError("wrong_schema", f"expected a {cls.SCHEMA} message, found {header.schema}")
    if header.version != cls.VERSION and header.version not in cls.READS_VERSIONS:
        raise MessageError(
            "schema_version",
            f"{cls.SCHEMA} version {header.version} is not supported (this node reads version {cls.VERSION})",
        )
    if cls.FRAME_ID is not None and header.frame_id != cls.FRAME_ID:
        raise MessageError("bad_type", f"{cls.SCHEMA} must be in frame '{cls.FRAME_ID}', found '{header.frame_id}'")
    if not obj.keys() <= cls.KEYS:
        unknown = set(obj) - cls.KEYS
        raise MessageError("unknown_field", f"unknown field(s) {', '.join(sorted(map(str, unknown)))} in {cls.SCHEMA}")
    values, rows, unchecked = {}, {}, []  # unchecked: the float arrays, checked for finite values together
    try:
        for name, kind in cls.FIELDS.items():
            if name not in obj:
                if kind.optional:
                    continue
                raise MessageError("missing_field", f"field '{name}' is missing from {cls.SCHEMA}")
            if type(kind) is Array:
                values[name] = kind.decode(name, obj[name], rows, unchecked)
            else:
                values[name] = kind.decode(name, obj[name], rows)
    except MessageError:
        _refuse_non_finite(unchecked)  # a non-finite field before the faulty one is the fault, field by field
        raise
    if unchecked:
        _refuse_non_finite(unchecked, cls.FLOATS_JOINED)
    return cls(header=header, **values)


def decode(cls: type, payload: bytes) -> Message:
    """Decode and check a payload that must be a `cls` message; raises MessageError. A
    well-formed payload takes `_decode_well_formed`; anything it refuses goes through `from_obj`,
    which accepts exactly the same and names the fault."""
    if cls.WIRE_DECODER is not None:
        message = _decode_well_formed(cls, payload)
        if message is not None:
            return message
    return from_obj(cls, unpack(payload))


# a payload's header.schema, the rest of the map skipped unread (decode_any)
_SCHEMA_PEEK = msgspec.msgpack.Decoder(
    msgspec.defstruct("SchemaPeek", [("header", msgspec.defstruct("HeaderSchemaPeek", [("schema", str)]))])
)


def _decode_well_formed(cls: type, payload: bytes) -> Message | None:
    """The message of a well-formed payload, its arrays views of their bins' bytes; None if anything is
    not as `from_obj` accepts it. msgspec checks the map's structure and types as it decodes;
    what no type can say (byte and row counts, finite floats) is each kind's `from_wire`."""
    try:
        wire = cls.WIRE_DECODER.decode(payload)
    except msgspec.DecodeError:  # its ValidationError too
        return None
    values, rows, unchecked = {}, {}, []
    for name, kind in cls.FIELDS.items():
        value = getattr(wire, name)
        if value is not msgspec.UNSET:
            value = kind.from_wire(name, value, rows, unchecked)
            if value is _REFUSED:
                return None
            values[name] = value
    if unchecked and _first_non_finite(unchecked, cls.FLOATS_JOINED) is not None:
        return None
    h = wire.header
    header = Header(h.schema, h.version, h.stream, h.frame, h.stamp_ns, h.seq, h.source, h.frame_id)
    return cls(header=header, **values)


def decode_any(payload: bytes) -> Message:
    """Decode a payload of any known message type (by its header's schema name). A payload whose
    header names a known schema is that type's `decode` (msgspec's typed decoding); any
    other goes through `_decode_any_checked`, which names the fault."""
    try:
        cls = MESSAGE_TYPES.get(_SCHEMA_PEEK.decode(payload).header.schema)
    except msgspec.DecodeError:
        cls = None
    return decode(cls, payload) if cls is not None else _decode_any_checked(payload)


def _decode_any_checked(payload: bytes) -> Message:
    """decode_any, one check after the other: the error of a payload that names no known schema."""
    obj = unpack(payload)
    header = obj.get("header")
    name = header.get("schema") if isinstance(header, dict) else None
    if name not in MESSAGE_TYPES:
        raise MessageError("wrong_schema", f"unknown message schema {name!r}")
    return from_obj(MESSAGE_TYPES[name], obj)


# ----------------------------------------------------------------------------------------------
# the JSON rendering, and validation against the JSON Schemas


def to_jsonable(obj: Any) -> Any:
    """msgpack data model -> JSON data model: bin fields become base64 strings."""
    if isinstance(obj, bytes):
        return base64.b64encode(obj).decode("ascii")
    if isinstance(obj, dict):
        return {k: to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    return obj


@cache
def _validator(schema_name: str):
    import jsonschema
    from referencing import Registry, Resource

    resources = []
    for path in sorted(SCHEMA_DIR.glob("*.schema.json")):
        contents = json.loads(path.read_text())
        resources.append((contents["$id"], Resource.from_contents(contents)))
    registry = Registry().with_resources(resources)
    schema = json.loads(schema_file(schema_name).read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema, registry=registry)


def validate_against_schema(obj: dict) -> None:
    """Validate a decoded payload (msgpack data model) against the JSON Schema its header names.
    Raises jsonschema.ValidationError."""
    name = obj.get("header", {}).get("schema")
    if not isinstance(name, str) or "." not in name or not schema_file(name).is_file():
        raise MessageError("wrong_schema", f"no schema file for message schema {name!r}")
    _validator(name).validate(to_jsonable(obj))
