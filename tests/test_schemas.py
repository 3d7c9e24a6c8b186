"""The message schemas, their golden examples, and the codecs checked against both."""

from __future__ import annotations

import json

import jsonschema
import msgpack
import msgspec
import numpy as np
import pytest

from pipeline import codecs

EXAMPLES = codecs.SCHEMA_DIR / "examples"
NAMES = sorted(cls.SCHEMA.split(".", 1)[1] for cls in codecs.MESSAGE_TYPES.values())


def test_every_message_type_has_a_valid_schema_and_a_golden_example():
    assert NAMES == [
        "detections",
        "ego_pose",
        "end_of_stream",
        "groundtruth",
        "health",
        "metrics",
        "point_cloud",
        "source_switch",
        "stream_start",
        "tracks",
    ]
    for path in codecs.SCHEMA_DIR.glob("*.schema.json"):
        jsonschema.Draft202012Validator.check_schema(json.loads(path.read_text()))
    for name in NAMES:
        assert (EXAMPLES / f"{name}.msgpack").is_file() and (EXAMPLES / f"{name}.json").is_file()


GOLDEN = sorted(path.stem for path in EXAMPLES.glob("*.msgpack"))  # <type>.msgpack, and e.g. detections_empty


@pytest.mark.parametrize("name", GOLDEN)
def test_golden_payload_decodes_to_its_json_rendering_and_validates(name):
    payload = (EXAMPLES / f"{name}.msgpack").read_bytes()
    message = codecs.decode_any(payload)
    assert name == message.SCHEMA.split(".")[1] or name.startswith(message.SCHEMA.split(".")[1] + "_")
    assert f"`{name}`" in (codecs.SCHEMA_DIR / "README.md").read_text()  # listed in section 15
    assert codecs.to_jsonable(codecs.to_obj(message)) == json.loads((EXAMPLES / f"{name}.json").read_text())
    assert codecs.encode(message) == payload  # the codec writes exactly the golden bytes back
    codecs.validate_against_schema(codecs.unpack(payload))


def test_golden_detections_hold_the_documented_values():
    """The worked example of schemas/README.md section 7: the KITTI row, its box as the document
    gives it, and the document's formulas (plain float64 arithmetic, in its order) give those bits."""
    message = codecs.decode(codecs.Detections, (EXAMPLES / "detections.msgpack").read_bytes())
    h = message.header
    assert (h.stream, h.frame, h.seq, h.source, h.frame_id) == ("0003", 87, 87, "pointrcnn", "ego")
    assert (
        message.classes == ["Car", "Car"] and message.boxes.shape == (2, 7) and message.boxes.dtype == np.dtype("<f8")
    )
    np.testing.assert_array_equal(message.scores, [11.6206, 0.2579])
    np.testing.assert_array_equal(message.bbox2d[0], [560.5619, 174.0994, 622.5722, 233.1814])
    np.testing.assert_array_equal(message.alpha, [-1.5797, 1.8945])
    documented = [22.5251, 0.6483, -0.8700000000000001, 4.4097, 1.7463, 1.6538, 0.037703673205103705]
    assert message.boxes[0].tolist() == documented and message.boxes[1, 6] == -3.1055963267948963
    assert message.boxes.tobytes()[:8].hex(" ") == "2d 21 1f f4 6c 86 36 40"
    row = "87,2,560.5619,174.0994,622.5722,233.1814,11.6206,1.6538,1.7463,4.4097,-0.6483,1.6969,22.5251,-1.6085,-1.5797"
    _, _, _, _, _, _, _, hh, w, length, xc, yc, zc, ry, _ = (float(v) for v in row.split(","))
    pi = 3.141592653589793
    yaw = ((-ry - pi / 2 + pi) % (2 * pi)) - pi
    assert [zc, -xc, -yc + hh / 2, length, w, hh, yaw] == documented


def test_golden_empty_frame_has_zero_rows_and_empty_bytes():
    message = codecs.decode(codecs.Detections, (EXAMPLES / "detections_empty.msgpack").read_bytes())
    assert (message.header.stream, message.header.frame) == ("0007", 256) and message.classes == []
    raw = msgpack.unpackb((EXAMPLES / "detections_empty.msgpack").read_bytes())
    assert raw["boxes"] == {"dtype": "float64", "shape": [0, 7], "data": b""} and raw["classes"] == []
    assert raw["bbox2d"]["shape"] == [0, 4] and raw["scores"]["shape"] == [0]


def test_point_cloud_is_float32_bytes():
    message = codecs.decode(codecs.PointCloud, (EXAMPLES / "point_cloud.msgpack").read_bytes())
    raw = msgpack.unpackb((EXAMPLES / "point_cloud.msgpack").read_bytes())
    assert raw["points"]["data"] == np.asarray(message.points, "<f4").tobytes()
    assert message.points.shape == (3, 4) and message.time.dtype == np.dtype("<f4")


def golden_obj(name: str) -> dict:
    return codecs.unpack((EXAMPLES / f"{name}.msgpack").read_bytes())


def array(values, dtype="float64") -> dict:
    values = np.asarray(values, dtype=codecs.DTYPES[dtype])
    return {"dtype": dtype, "shape": list(values.shape), "data": values.tobytes()}


# (reason the codec gives, change to a valid detections map, does the JSON Schema also reject it?)
# The schema cannot see byte counts, row counts shared by arrays, or NaN inside bin data.
BAD_DETECTIONS = {
    "schema_version": (lambda o: o["header"].update(version=2), True),
    "wrong_schema": (lambda o: o["header"].update(schema="mot3d.tracks"), True),
    "missing_field": (lambda o: o.pop("scores"), True),
    "missing header field": (lambda o: o["header"].pop("seq"), True),
    "unknown_field": (lambda o: o.update(colour="red"), True),
    "bad_type": (lambda o: o.update(boxes=array(np.zeros((2, 7)), "float32")), True),
    "bad_type frame_id": (lambda o: o["header"].update(frame_id="camera"), True),
    "bad_shape width": (lambda o: o.update(boxes=array(np.zeros((2, 6)))), True),
    "bad_shape rows": (lambda o: o.update(scores=array(np.zeros(3))), False),
    "bad_shape bytes": (lambda o: o["boxes"].update(data=o["boxes"]["data"][:-8]), False),
    "bad_shape classes": (lambda o: o.update(classes=["Car"]), False),
    "non_finite": (lambda o: o.update(boxes=array(np.full((2, 7), np.nan))), False),
}


@pytest.mark.parametrize("case", sorted(BAD_DETECTIONS))
def test_codec_rejects_what_the_schema_rejects(case):
    change, schema_rejects = BAD_DETECTIONS[case]
    obj = golden_obj("detections")
    change(obj)
    with pytest.raises(codecs.MessageError) as err:
        codecs.from_obj(codecs.Detections, obj)
    reason = case.split()[0] if case.split()[0] in codecs.REJECT_REASONS else "missing_field"
    assert err.value.reason == reason
    if schema_rejects:
        with pytest.raises(jsonschema.ValidationError):
            codecs.validate_against_schema(obj)
    else:
        codecs.validate_against_schema(obj)  # documented: only the codec catches these


@pytest.mark.parametrize("payload", [b"", b"\xc1", b"\x93\x01\x02\x03", b"not msgpack at all \xff"])
def test_not_msgpack_or_not_a_map(payload):
    with pytest.raises(codecs.MessageError) as err:
        codecs.decode(codecs.Detections, payload)
    assert err.value.reason == "not_msgpack"


def test_round_trip_of_every_golden_message_through_the_codec():
    for name in NAMES:
        message = codecs.decode_any((EXAMPLES / f"{name}.msgpack").read_bytes())
        again = codecs.decode_any(codecs.encode(message))
        assert codecs.to_obj(again) == codecs.to_obj(message)


@pytest.mark.parametrize("name", NAMES)
def test_a_prepared_message_is_the_message_with_its_stamp_and_seq_written_in(name):
    """codecs.prepare encodes ahead; stamped() writes header.stamp_ns and header.seq (as uint64)
    in place: the payload decodes to the message with those two values, and validates."""
    message = codecs.decode_any((EXAMPLES / f"{name}.msgpack").read_bytes())
    prepared = codecs.prepare(message)
    for stamp_ns, seq in ((1_765_432_100_123_456_789, 0), (0, 2**63 - 1), (5, 87)):
        payload = bytes(prepared.stamped(stamp_ns, seq))
        again = codecs.decode_any(payload)
        assert (again.header.stamp_ns, again.header.seq) == (stamp_ns, seq)
        message.header.stamp_ns, message.header.seq = stamp_ns, seq
        assert codecs.to_obj(again) == codecs.to_obj(message)
        codecs.validate_against_schema(codecs.unpack(payload))


def test_booleans_are_not_numbers():
    obj = golden_obj("ego_pose")
    obj["quality"] = True
    with pytest.raises(codecs.MessageError) as err:
        codecs.from_obj(codecs.EgoPose, obj)
    assert err.value.reason == "bad_type"


ARRAY_MUTATIONS = {
    "well formed": lambda o: None,
    "no rows": lambda o: o.update(shape=[0, 7], data=b""),
    "float dimension": lambda o: o.update(shape=[2.0, 7]),
    "float width": lambda o: o.update(shape=[2, 7.0]),
    "boolean dimension": lambda o: o.update(shape=[True, 7], data=o["data"][:56]),
    "negative rows": lambda o: o.update(shape=[-2, 7]),
    "one dimension": lambda o: o.update(shape=[14]),
    "three dimensions": lambda o: o.update(shape=[2, 7, 1]),
    "no dimension": lambda o: o.update(shape=[]),
    "shape a tuple": lambda o: o.update(shape=(2, 7)),
    "shape a string": lambda o: o.update(shape="2,7"),
    "data a string": lambda o: o.update(data="x" * 112),
    "data a bytearray": lambda o: o.update(data=bytearray(o["data"])),
    "short data": lambda o: o.update(data=o["data"][:-1]),
    "other dtype": lambda o: o.update(dtype="float32"),
    "dtype bytes": lambda o: o.update(dtype=b"float64"),
    "no dtype": lambda o: o.pop("dtype"),
    "extra key": lambda o: o.update(unit="m"),
    "nan": lambda o: o.update(data=np.full((2, 7), np.nan).tobytes()),
    "infinity": lambda o: o.update(data=np.full((2, 7), np.inf).tobytes()),
    "sum overflows": lambda o: o.update(data=np.full((2, 7), 1e308).tobytes()),
}


@pytest.mark.parametrize("case", sorted(ARRAY_MUTATIONS))
@pytest.mark.parametrize("rows_seen", [None, 2, 3])
def test_the_fast_array_decode_accepts_and_refuses_exactly_what_the_checked_one_does(case, rows_seen):
    """Array.decode's well-formed case skips the field-by-field checks (Array._checked); any
    other field goes to them: the two give the same array or the same refusal, whatever the row
    count other fields already set."""
    kind = codecs.Detections.FIELDS["boxes"]

    def outcome(decode):
        obj = array(np.arange(14.0).reshape(2, 7))
        ARRAY_MUTATIONS[case](obj)
        rows = {} if rows_seen is None else {"N": (rows_seen, "scores")}
        try:
            return "ok", decode("boxes", obj, rows).tolist(), rows
        except codecs.MessageError as err:
            return err.reason, str(err), rows

    with np.errstate(over="ignore"):  # the sum of 1e308s overflows: then each value is looked at
        fast, checked = outcome(kind.decode), outcome(kind._checked)
    assert fast == checked
    accepted = (case in ("well formed", "sum overflows") and rows_seen in (None, 2)) or (
        case == "no rows" and rows_seen is None
    )
    assert (fast[0] == "ok") == accepted, fast


def test_a_fixed_first_dimension_is_checked_on_the_fast_path_too():
    kind = codecs.EgoPose.FIELDS["matrix"]
    assert kind.decode("matrix", array(np.eye(4)), {}).tolist() == np.eye(4).tolist()
    with pytest.raises(codecs.MessageError) as err:
        kind.decode("matrix", array(np.eye(4)[:3]), {})
    assert err.value.reason == "bad_shape"


FIELD_FAULTS = {  # a fault of one array field of a two-row detections map, or none
    "none": lambda o: None,
    "nan": lambda o: o.update(data=np.full(len(o["data"]) // 8, np.nan).tobytes()),
    "infinity": lambda o: o.update(data=np.full(len(o["data"]) // 8, -np.inf).tobytes()),
    "sum overflows": lambda o: o.update(data=np.full(len(o["data"]) // 8, 1e308).tobytes()),
    "short data": lambda o: o.update(data=o["data"][:-8]),
    "other dtype": lambda o: o.update(dtype="float32"),
}


def field_by_field(cls, obj) -> tuple:
    """What decoding gave before a message's float fields were checked together: each field
    decoded and checked in full (`Array._checked`), in order, the first fault the error."""
    rows = {}
    try:
        for name, kind in cls.FIELDS.items():
            if name in obj:
                (kind._checked if isinstance(kind, codecs.Array) else kind.decode)(name, obj[name], rows)
    except codecs.MessageError as err:
        return err.reason, str(err)
    return ("ok",)


@pytest.mark.parametrize("first, second", [("boxes", "scores"), ("scores", "alpha"), ("boxes", "alpha")])
def test_a_message_refuses_its_first_faulty_field_as_field_by_field_checks_do(first, second):
    """from_obj checks the float fields of a message for NaN and infinities in one go, after their
    structure: a message is still refused for the first faulty field in the schema's order
    (boxes, scores, classes, bbox2d, alpha), whatever the later ones hold."""
    outcomes = set()
    for fault_a in FIELD_FAULTS:
        for fault_b in FIELD_FAULTS:
            obj = golden_obj("detections")
            FIELD_FAULTS[fault_a](obj[first])
            FIELD_FAULTS[fault_b](obj[second])
            with np.errstate(over="ignore", invalid="ignore"):  # sums that overflow, or add inf and -inf
                expected = field_by_field(codecs.Detections, obj)
                try:
                    codecs.from_obj(codecs.Detections, obj)
                    got = ("ok",)
                except codecs.MessageError as err:
                    got = err.reason, str(err)
            assert got == expected, (fault_a, fault_b)
            outcomes.add(got[0])
    assert outcomes == {"ok", "non_finite", "bad_shape", "bad_type"}
    obj = golden_obj("detections")
    obj["classes"] = ["Car"]  # a malformed field that is not an array, after a non-finite one
    FIELD_FAULTS["nan"](obj["scores"])
    with pytest.raises(codecs.MessageError, match="field 'scores' contains NaN"):
        codecs.from_obj(codecs.Detections, obj)


def _field_mutations(kind, value) -> dict:
    """Changes of one field's value: (label -> new value), each something a sender might get wrong."""
    changes = {"nil": None, "a string": "x", "a boolean": True, "an integer": 3, "a float": 1.5, "a map": {}}
    if isinstance(kind, codecs.Array):
        rows = value["shape"][0]
        changes |= {
            f"array {label}": (lambda o, change=change: change(o) or o)(dict(value))
            for label, change in ARRAY_MUTATIONS.items()
            if label not in ("nan", "infinity", "sum overflows", "boolean dimension")  # written for (2, 7)
        }
        item = codecs.DTYPES[value["dtype"]].itemsize
        changes |= {
            "array a row more": dict(value, shape=[rows + 1, *value["shape"][1:]], data=value["data"] * 2),
            "array all nan": dict(value, data=np.full(len(value["data"]) // item, np.nan, value["dtype"]).tobytes())
            if value["dtype"].startswith("float") and rows
            else value,
            "array a float shape": dict(value, shape=[float(s) for s in value["shape"]]),
        }
    elif isinstance(kind, codecs.Names):
        changes |= {
            "names an empty one": [*value[:-1], ""],
            "names one more": [*value, "Car"],
            "names a number": [1] * len(value),
            "names bytes": [b"Car"] * len(value),
        }
    else:
        changes |= {"nan": float("nan"), "infinity": float("inf"), "an integer float": 1.0, "bytes": b"x"}
    return changes


def _header_mutations(header: dict) -> dict:
    changes = {f"header without {name}": {k: v for k, v in header.items() if k != name} for name in header}
    for name in header:
        for label, new in (
            ("nil", None),
            ("a string", "7"),
            ("a boolean", True),
            ("an integer", 7),
            ("negative", -1),
            ("a float", 7.0),
            ("bytes", b"ego"),
            ("other frame", "world"),
            ("version 2", 2),
        ):
            changes[f"header {name} {label}"] = dict(header, **{name: new})
    changes["header an extra key"] = dict(header, colour="red")
    return changes


def _duplicated(obj: dict, name: str, second) -> bytes:
    """A msgpack map of `obj` whose key `name` comes twice, the second time with `second`."""
    packer = msgpack.Packer(use_bin_type=True)
    out = packer.pack_map_header(len(obj) + 1)
    for key, value in [*obj.items(), (name, second)]:
        out += packer.pack(key) + packer.pack(value)
    return out


def _payload_variants(name: str) -> dict:
    """A golden payload as it is, and changed in many ways (label -> payload)."""
    obj = golden_obj(name)
    cls = codecs.MESSAGE_TYPES[obj["header"]["schema"]]
    pack = codecs._pack
    variants = {
        "as it is": pack(obj),
        "a byte more": pack(obj) + b"\x00",
        "in a list": msgpack.packb([obj]),
        "an extra field": pack(dict(obj, colour="red")),
        "bin keys": msgpack.packb({k.encode(): v for k, v in obj.items()}, use_bin_type=True),
    }
    for label, header in _header_mutations(obj["header"]).items():
        variants[label] = pack(dict(obj, header=header))
    for field_name, kind in cls.FIELDS.items():
        if field_name not in obj:
            continue
        variants[f"without {field_name}"] = pack({k: v for k, v in obj.items() if k != field_name})
        for label, new in _field_mutations(kind, obj[field_name]).items():
            variants[f"{field_name} {label}"] = pack(dict(obj, **{field_name: new}))
            variants[f"{field_name} twice, then {label}"] = _duplicated(obj, field_name, new)
    return variants


def _outcome(decode, payload: bytes):
    """What decoding gives: the message's exact bytes and its arrays' flags, or the refusal."""
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            message = decode(payload)
    except codecs.MessageError as err:
        return err.reason, str(err)
    if message is None:
        return None
    arrays = {
        n: (v.dtype.str, v.shape, v.flags.writeable, v.flags.aligned)
        for n, v in vars(message).items()
        if isinstance(v, np.ndarray)
    }
    return "ok", codecs.encode(message), arrays


WIRE_DECODED = [n for n in GOLDEN if codecs.decode_any((EXAMPLES / f"{n}.msgpack").read_bytes()).WIRE_DECODER]


def test_every_message_type_has_a_wire_decoder_but_those_with_free_maps_or_lists():
    assert WIRE_DECODED == [
        "detections",
        "detections_empty",
        "ego_pose",
        "groundtruth",
        "point_cloud",
        "source_switch",
        "tracks",
    ]


@pytest.mark.parametrize("name", WIRE_DECODED)
def test_the_wire_decoder_accepts_exactly_what_the_checking_path_does_with_the_same_message(name):
    """codecs.decode takes a payload through msgspec's typed decoder first
    (`_decode_well_formed`), and through `from_obj` (the field-by-field checks, which name the
    fault) only when that one refuses it. Over every golden payload changed in 128-584 ways, the
    first accepts exactly what the second accepts, with the same message to the byte, its
    arrays read-only and aligned; decode gives the second's outcome every time, and decode_any its
    checking path's."""
    cls = codecs.MESSAGE_TYPES[golden_obj(name)["header"]["schema"]]
    accepted = set()
    for label, payload in _payload_variants(name).items():
        checked = _outcome(lambda p: codecs.from_obj(cls, codecs.unpack(p)), payload)
        wire = _outcome(lambda p: codecs._decode_well_formed(cls, p), payload)
        assert wire == (checked if checked[0] == "ok" else None), label
        assert _outcome(lambda p: codecs.decode(cls, p), payload) == checked, label
        assert _outcome(codecs.decode_any, payload) == _outcome(codecs._decode_any_checked, payload), label
        if checked[0] == "ok":
            accepted.add(label)
            assert all(aligned and not writeable for _, _, writeable, aligned in checked[2].values()), label
    assert "as it is" in accepted and len(accepted) < 0.4 * len(_payload_variants(name)), sorted(accepted)


KIND_VALUES = [
    None,
    True,
    False,
    0,
    3,
    -1,
    2**64 - 1,
    1.5,
    1.0,
    float("nan"),
    float("inf"),
    "",
    "Car",
    b"Car",
    [],
    ["Car", "Van"],
    ["Car", ""],
    [1],
    {},
    {"a": 1},
    {"a": -1},
    {"a": True},
    {"a": 1.0},
    {b"a": 1},
    {1: 1},
]
KINDS = {
    "counters": codecs.Counters(),
    "boolean": codecs.Value((bool,)),
    "number": codecs.Value((int, float)),
    "integer": codecs.Value((int,)),
    "string": codecs.Value((str,)),
    "names": codecs.Names(),
}


@pytest.mark.parametrize("kind_name", sorted(KINDS))
def test_each_field_kinds_wire_type_accepts_exactly_what_its_decode_does(kind_name):
    """A field kind's msgspec type and from_wire (the wire decoder's part) against its decode (the
    checking path's), value by value: the same value of the same type, or both refuse. Counters
    too, which no message type with a wire decoder holds yet."""
    kind = KINDS[kind_name]
    decoder = msgspec.msgpack.Decoder(kind.wire_type())
    accepted = 0
    for value in KIND_VALUES:
        payload = msgpack.packb(value, use_bin_type=True)
        try:
            checked = ("ok", kind.decode("f", codecs.unpack(msgpack.packb({"f": value}))["f"], {}))
        except (codecs.MessageError, ValueError):
            checked = None
        try:
            wire = kind.from_wire("f", decoder.decode(payload), {}, [])
            wire = None if wire is codecs._REFUSED else ("ok", wire)
        except msgspec.DecodeError:
            wire = None
        assert repr(wire) == repr(checked), value  # repr: 1, 1.0 and True differ
        accepted += checked is not None
    assert 0 < accepted < len(KIND_VALUES)
