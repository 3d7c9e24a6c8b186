"""Encode and decode the mot3d bus messages (msgpack), as defined by the JSON Schemas in `schemas/`.

Every message is a msgpack map `{"header": {...}, <fields>}`. Numeric arrays are maps
`{"dtype": "float64", "shape": [N, 7], "data": <bin>}` holding raw little-endian bytes in C order.
`decode` checks a payload as strictly as the schema does (plus what a schema cannot say: byte
counts, row counts shared by the arrays of a message, finite floats) and raises `MessageError`
with a short reason a node counts in its health message. The schemas stay the reference: tests
validate every encoded message against them with `validate_against_schema`.
"""

from __future__ import annotations

import base64
import json
import math
from dataclasses import dataclass, field, fields
from functools import cache
from pathlib import Path
from typing import Any, ClassVar

import msgpack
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

# reasons a payload is rejected (the keys of a health message's `rejected` counters)
REJECT_REASONS = (
    "not_msgpack",
    "wrong_schema",
    "schema_version",
    "missing_field",
    "unknown_field",
    "bad_type",
    "non_finite",
    "bad_shape",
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
        return {f.name: getattr(self, f.name) for f in fields(self)}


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


# ----------------------------------------------------------------------------------------------
# field kinds


@dataclass(frozen=True)
class Array:
    """A numeric array field. In `shape`, "N" is the row count shared by the message's "N" fields."""

    dtype: str
    shape: tuple
    optional: bool = False

    def encode(self, value) -> dict:
        arr = np.ascontiguousarray(value, dtype=DTYPES[self.dtype])
        return {"dtype": self.dtype, "shape": list(arr.shape), "data": arr.tobytes()}

    def decode(self, name: str, obj, rows: dict) -> np.ndarray:
        if not isinstance(obj, dict) or set(obj) != {"dtype", "shape", "data"}:
            raise MessageError("bad_type", f"field '{name}' must be an array map with dtype, shape and data")
        dtype, shape, data = obj["dtype"], obj["shape"], obj["data"]
        if dtype != self.dtype:
            raise MessageError("bad_type", f"field '{name}' must have dtype {self.dtype}, found {dtype!r}")
        if not isinstance(shape, list) or not all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape
        ):
            raise MessageError("bad_type", f"field '{name}' shape must be a list of non-negative integers")
        if not isinstance(data, bytes):
            raise MessageError("bad_type", f"field '{name}' data must be msgpack bin")
        if len(shape) != len(self.shape):
            raise MessageError(
                "bad_shape", f"field '{name}' must have {len(self.shape)} dimensions, found shape {shape}"
            )
        for got, want in zip(shape, self.shape):
            if isinstance(want, int) and got != want:
                raise MessageError(
                    "bad_shape", f"field '{name}' must have shape {_shape_text(self.shape)}, found {shape}"
                )
            if want == "N":
                if rows.setdefault("N", (got, name))[0] != got:
                    raise MessageError(
                        "bad_shape", f"field '{name}' has {got} rows but '{rows['N'][1]}' has {rows['N'][0]}"
                    )
        itemsize = DTYPES[dtype].itemsize
        if len(data) != math.prod(shape) * itemsize:
            raise MessageError(
                "bad_shape",
                f"field '{name}' holds {len(data)} bytes, shape {shape} needs {math.prod(shape) * itemsize}",
            )
        arr = np.frombuffer(data, dtype=DTYPES[dtype]).reshape(shape)
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            raise MessageError("non_finite", f"field '{name}' contains NaN or infinite values")
        return arr


def _shape_text(shape) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ")"


@dataclass(frozen=True)
class Names:
    """A list of strings with one entry per row ("N")."""

    optional: bool = False

    def encode(self, value) -> list:
        return [str(v) for v in value]

    def decode(self, name: str, obj, rows: dict) -> list:
        if not isinstance(obj, list) or not all(isinstance(v, str) and v for v in obj):
            raise MessageError("bad_type", f"field '{name}' must be a list of non-empty strings")
        if rows.setdefault("N", (len(obj), name))[0] != len(obj):
            raise MessageError(
                "bad_shape", f"field '{name}' has {len(obj)} entries but '{rows['N'][1]}' has {rows['N'][0]} rows"
            )
        return obj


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


# ----------------------------------------------------------------------------------------------
# messages


class Message:
    """Base of the message dataclasses: SCHEMA name, VERSION, FRAME_ID and FIELDS (name -> kind)."""

    SCHEMA: ClassVar[str]
    VERSION: ClassVar[int] = 1  # written by this codec
    READS_VERSIONS: ClassVar[tuple] = ()  # older versions still decoded (each only lacks optional fields of VERSION)
    FRAME_ID: ClassVar[str | None] = None  # fixed coordinate frame, if the schema fixes one
    FIELDS: ClassVar[dict]
    header: Header


@dataclass
class Detections(Message):
    SCHEMA: ClassVar[str] = "mot3d.detections"
    FRAME_ID: ClassVar[str] = "ego"
    FIELDS: ClassVar[dict] = {
        "boxes": Array("float64", ("N", 7)),
        "scores": Array("float64", ("N",)),
        "classes": Names(),
        "bbox2d": Array("float64", ("N", 4), optional=True),
        "alpha": Array("float64", ("N",), optional=True),
        "kitti_ry": Array("float64", ("N",), optional=True),
    }
    header: Header
    boxes: np.ndarray
    scores: np.ndarray
    classes: list
    bbox2d: np.ndarray | None = None
    alpha: np.ndarray | None = None
    kitti_ry: np.ndarray | None = None


@dataclass
class Tracks(Message):
    SCHEMA: ClassVar[str] = "mot3d.tracks"
    FRAME_ID: ClassVar[str] = "ego"
    FIELDS: ClassVar[dict] = {
        "ids": Array("int64", ("N",)),
        "boxes": Array("float64", ("N", 7)),
        "velocities": Array("float64", ("N", 3)),
        "scores": Array("float64", ("N",)),
        "classes": Names(),
        "hits": Array("int64", ("N",)),
        "time_since_update": Array("int64", ("N",)),
        "bbox2d": Array("float64", ("N", 4), optional=True),
        "alpha": Array("float64", ("N",), optional=True),
        "kitti_ry": Array("float64", ("N",), optional=True),
    }
    header: Header
    ids: np.ndarray
    boxes: np.ndarray
    velocities: np.ndarray
    scores: np.ndarray
    classes: list
    hits: np.ndarray
    time_since_update: np.ndarray
    bbox2d: np.ndarray | None = None
    alpha: np.ndarray | None = None
    kitti_ry: np.ndarray | None = None


@dataclass
class GroundTruth(Message):
    SCHEMA: ClassVar[str] = "mot3d.groundtruth"
    FRAME_ID: ClassVar[str] = "ego"
    FIELDS: ClassVar[dict] = {
        "ids": Array("int64", ("N",)),
        "boxes": Array("float64", ("N", 7)),
        "classes": Names(),
        "truncation": Array("float64", ("N",)),
        "occlusion": Array("float64", ("N",)),
        "alpha": Array("float64", ("N",)),
        "bbox2d": Array("float64", ("N", 4)),
        "dontcare_bbox2d": Array("float64", ("M", 4)),
    }
    header: Header
    ids: np.ndarray
    boxes: np.ndarray
    classes: list
    truncation: np.ndarray
    occlusion: np.ndarray
    alpha: np.ndarray
    bbox2d: np.ndarray
    dontcare_bbox2d: np.ndarray


@dataclass
class EgoPose(Message):
    SCHEMA: ClassVar[str] = "mot3d.ego_pose"
    FRAME_ID: ClassVar[str] = "world"
    FIELDS: ClassVar[dict] = {
        "matrix": Array("float64", (4, 4)),
        "valid": Value((bool,)),
        "quality": Value((int, float)),
        "body_from_ego": Array("float64", (4, 4), optional=True),
        "ego_from_body": Array("float64", (4, 4), optional=True),
    }
    header: Header
    matrix: np.ndarray
    valid: bool = True
    quality: float = 1.0
    body_from_ego: np.ndarray | None = None
    ego_from_body: np.ndarray | None = None


@dataclass
class PointCloud(Message):
    SCHEMA: ClassVar[str] = "mot3d.point_cloud"
    VERSION: ClassVar[int] = 2  # v2 added `ego_from_sensor`
    READS_VERSIONS: ClassVar[tuple] = (1,)
    FIELDS: ClassVar[dict] = {
        "points": Array("float32", ("N", 4)),
        "time": Array("float32", ("N",), optional=True),
        "ego_from_sensor": Array("float64", (4, 4), optional=True),
    }
    header: Header
    points: np.ndarray
    time: np.ndarray | None = None
    ego_from_sensor: np.ndarray | None = None  # ego (box) frame <- sensor frame; None = the same frame


@dataclass
class Metrics(Message):
    SCHEMA: ClassVar[str] = "mot3d.metrics"
    FRAME_ID: ClassVar[str] = "none"
    FIELDS: ClassVar[dict] = {
        "final": Value((bool,)),
        "iou": Value((str,)),
        "threshold": Value((int, float)),
        "frames_evaluated": Counters(),
        "frames_without_tracks": Counters(),
        "classes": Value((dict,)),
    }
    header: Header
    final: bool
    iou: str
    threshold: float
    frames_evaluated: dict
    frames_without_tracks: dict
    classes: dict


@dataclass
class Health(Message):
    SCHEMA: ClassVar[str] = "mot3d.health"
    FRAME_ID: ClassVar[str] = "none"
    FIELDS: ClassVar[dict] = {
        "node": Value((str,)),
        "pid": Value((int,)),
        "restarts": Value((int,)),
        "uptime_s": Value((int, float)),
        "state": Value((str,)),
        "received": Counters(),
        "published": Counters(),
        "rejected": Counters(),
        "gaps": Counters(),
        "publisher_resets": Counters(),
        "extra": Value((dict,), optional=True),
    }
    header: Header
    node: str
    pid: int
    restarts: int
    uptime_s: float
    state: str
    received: dict
    published: dict
    rejected: dict
    gaps: dict
    publisher_resets: dict
    extra: dict = field(default_factory=dict)


@dataclass
class EndOfStream(Message):
    SCHEMA: ClassVar[str] = "mot3d.end_of_stream"
    FRAME_ID: ClassVar[str] = "none"
    FIELDS: ClassVar[dict] = {
        "frames": Value((int,)),
        "streams": Value((list,)),
    }
    header: Header
    frames: int
    streams: list


@dataclass
class SourceSwitch(Message):
    """From header.frame on, header.stream is tracked with `detector` (before: `previous`)."""

    SCHEMA: ClassVar[str] = "mot3d.source_switch"
    FRAME_ID: ClassVar[str] = "none"
    FIELDS: ClassVar[dict] = {"detector": Value((str,)), "previous": Value((str,))}
    header: Header
    detector: str
    previous: str


MESSAGE_TYPES: dict[str, type] = {
    cls.SCHEMA: cls
    for cls in (Detections, Tracks, GroundTruth, EgoPose, PointCloud, Metrics, Health, EndOfStream, SourceSwitch)
}


def schema_file(cls_or_name) -> Path:
    name = cls_or_name if isinstance(cls_or_name, str) else cls_or_name.SCHEMA
    return SCHEMA_DIR / f"{name.split('.', 1)[1]}.schema.json"


# ----------------------------------------------------------------------------------------------
# encode / decode


def to_obj(message: Message) -> dict:
    """The msgpack-ready map of a message (arrays as dtype/shape/bin maps)."""
    obj = {"header": message.header.to_obj()}
    for name, kind in message.FIELDS.items():
        value = getattr(message, name)
        if value is None:
            if not kind.optional:
                raise ValueError(f"{message.SCHEMA}: field '{name}' is required")
            continue
        obj[name] = kind.encode(value)
    return obj


def encode(message: Message) -> bytes:
    return msgpack.packb(to_obj(message), use_bin_type=True)


def _decode_header(obj) -> Header:
    header = obj.get("header")
    if not isinstance(header, dict):
        raise MessageError(
            "missing_field", "field 'header' is missing" if header is None else "field 'header' must be a map"
        )
    for name, typ in _HEADER_TYPES.items():
        if name not in header:
            raise MessageError("missing_field", f"header field '{name}' is missing")
        value = header[name]
        if not isinstance(value, typ) or isinstance(value, bool):
            raise MessageError("bad_type", f"header field '{name}' must be {typ.__name__}")
    unknown = set(header) - set(_HEADER_TYPES)
    if unknown:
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
    unknown = set(obj) - set(cls.FIELDS) - {"header"}
    if unknown:
        raise MessageError("unknown_field", f"unknown field(s) {', '.join(sorted(map(str, unknown)))} in {cls.SCHEMA}")
    values, rows = {}, {}
    for name, kind in cls.FIELDS.items():
        if name not in obj:
            if kind.optional:
                continue
            raise MessageError("missing_field", f"field '{name}' is missing from {cls.SCHEMA}")
        values[name] = kind.decode(name, obj[name], rows)
    return cls(header=header, **values)


def decode(cls: type, payload: bytes) -> Message:
    """Decode and check a payload that must be a `cls` message; raises MessageError."""
    return from_obj(cls, unpack(payload))


def decode_any(payload: bytes) -> Message:
    """Decode a payload of any known message type (by its header's schema name)."""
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
