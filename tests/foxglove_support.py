"""Decoding Foxglove messages the way a Foxglove client does: with the schema the channel names
(Protobuf from its FileDescriptorSet, JSON against its JSON Schema), never with our own encoder."""

from __future__ import annotations

import json
import math
from functools import cache

import jsonschema
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory


@cache
def _protobuf_class(name: str, file_descriptor_set: bytes):
    files = descriptor_pb2.FileDescriptorSet.FromString(file_descriptor_set)
    pool = descriptor_pool.DescriptorPool()
    for f in files.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def decode(encoding: str, schema_name: str, schema_encoding: str, schema: bytes, data: bytes):
    """A protobuf message object, or the JSON value after validating it against its schema."""
    if encoding == "protobuf":
        assert schema_encoding == "protobuf", schema_encoding
        return _protobuf_class(schema_name, bytes(schema)).FromString(bytes(data))
    assert encoding == "json", encoding
    value = json.loads(data)
    if schema:
        assert schema_encoding == "jsonschema", schema_encoding
        jsonschema.validate(value, json.loads(schema))
    return value


def yaw_of(q) -> float:
    """Yaw about z of a quaternion that only rotates about z."""
    assert abs(q.x) < 1e-12 and abs(q.y) < 1e-12
    return 2.0 * math.atan2(q.z, q.w)


def entity_metadata(entity) -> dict:
    return {kv.key: kv.value for kv in entity.metadata}
