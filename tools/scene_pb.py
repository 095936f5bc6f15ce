"""A ``foxglove.SceneUpdate`` of line lists, protobuf-encoded with numpy instead of one Python
object per point.

The recording's heaviest messages are lines: who sensed whom and the proximity rays, thousands
of points a tick at 120 robots. Built through foxglove-sdk's classes (one ``Point3`` object per
point) they took most of run.mcap's writing time; here the points are one structured array and
the message is laid out by hand in protobuf's wire format, against Foxglove's own schema
(``foxglove.SceneUpdate``'s descriptor, which the channel carries). Field numbers, from that
descriptor:

  SceneUpdate   entities = 2
  SceneEntity   timestamp = 1 (seconds = 1, nanos = 2), frame_id = 2, id = 3, lines = 11
  LinePrimitive type = 1 (LINE_LIST = 2), pose = 2, thickness = 3, points = 5, color = 6,
                indices = 8 (fixed32, packed)
  Pose          position = 1 (Vector3: x, y, z = 1, 2, 3), orientation = 2 (Quaternion: w = 4)
  Point3 / Color  doubles x, y, z = 1, 2, 3 / r, g, b, a = 1, 2, 3, 4
The points' height goes in the line's pose, so each point is x and y only (20 bytes).

tests/test_scene_pb.py decodes these bytes with the schema and compares them with the same
message built by foxglove-sdk.
"""
from __future__ import annotations

import struct
from typing import Sequence

import numpy as np

LINE_LIST = 2
_POINT = np.dtype([("tag", "u1"), ("len", "u1"), ("tx", "u1"), ("x", "<f8"), ("ty", "u1"), ("y", "<f8")])
                                                    # one LinePrimitive.points entry: 20 bytes


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _field(number: int, payload: bytes) -> bytes:
    """A length-delimited field."""
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


def _double(number: int, value: float) -> bytes:
    return _varint(number << 3 | 1) + struct.pack("<d", value)


def line_list(points_xy: np.ndarray, indices: Sequence[int] | np.ndarray | None, rgba: Sequence[float],
              thickness: float, z: float) -> bytes:
    """One LinePrimitive (LINE_LIST) of points (P, 2) at height z, with index pairs (or, without
    indices, consecutive point pairs)."""
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    rec = np.empty(len(pts), dtype=_POINT)
    rec["tag"], rec["len"], rec["tx"], rec["ty"] = 5 << 3 | 2, 18, 0x09, 0x11
    rec["x"], rec["y"] = pts[:, 0], pts[:, 1]
    color = b"".join(_double(k + 1, float(c)) for k, c in enumerate(rgba))
    pose = _field(1, _double(3, z)) + _field(2, _double(4, 1.0))
    out = [_varint(1 << 3) + _varint(LINE_LIST), _field(2, pose), _double(3, thickness), rec.tobytes(),
           _field(6, color)]
    if indices is not None and len(indices):
        out.append(_field(8, np.asarray(indices, dtype="<u4").tobytes()))
    return b"".join(out)


def scene_update(t_ns: int, frame_id: str, entity_id: str, lines: Sequence[bytes]) -> bytes:
    """A SceneUpdate with one entity holding the given encoded LinePrimitives."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    stamp = (_varint(1 << 3) + _varint(sec) if sec else b"") + (_varint(2 << 3) + _varint(nsec) if nsec else b"")
    entity = b"".join([_field(1, stamp), _field(2, frame_id.encode()), _field(3, entity_id.encode()),
                       *(_field(11, line) for line in lines)])
    return _field(2, entity)
