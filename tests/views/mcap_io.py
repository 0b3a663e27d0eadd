"""Reading back what the views write: an MCAP file's messages by topic (the ``mcap`` reader)
and one message decoded by the schema stored beside it (protobuf from its FileDescriptorSet,
JSON checked against its JSON schema), independent of the writer."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from mcap.reader import make_reader


def read_back(path: Path) -> dict[str, list[tuple[Any, Any, Any]]]:
    """topic -> ``(schema, channel, message)`` in the file's order."""
    out: dict[str, list[tuple[Any, Any, Any]]] = {}
    with path.open("rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append((schema, channel, msg))
    return out


def decode(schema_name: str, schema_encoding: str, schema_data: bytes, payload: bytes) -> Any:
    """One message decoded by the schema it came with: protobuf (a FileDescriptorSet) or
    JSON (checked against the schema's declared properties)."""
    if schema_encoding == "protobuf":
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
        fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
        pool = descriptor_pool.DescriptorPool()
        for f in fds.file:
            pool.Add(f)
        cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))
        return cls.FromString(payload)
    assert schema_encoding == "jsonschema", schema_encoding
    obj = json.loads(payload)
    props = json.loads(schema_data)["properties"]
    assert set(obj) <= set(props), (schema_name, set(obj) - set(props))
    return obj


def decoded(entries: list[tuple[Any, Any, Any]]) -> list[tuple[int, Any]]:
    """``(log_time, decoded message)`` of a topic's entries."""
    return [(m.log_time, decode(s.name, s.encoding, s.data, m.data)) for s, _, m in entries]


def planar(pose: Any) -> tuple[float, float, float]:
    """x, y and the yaw (rad) of a decoded ``foxglove.Pose`` (the quaternion's heading)."""
    q = pose.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return float(pose.position.x), float(pose.position.y), yaw
