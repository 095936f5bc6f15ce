"""Bundles: the frames one robot sends or receives in one tick, packed into one bus message.

The zenoh transport carries a robot's internal-bus frames bundled (one publication a tick each
way), which is what keeps the traffic shape linear in the number of robots (BUS_NOTES: fan-out of
every robot's state saturates two cores at 60 robots). Each frame is ``u16 can_id, u8 dlc, data``,
exactly the frame a CAN transport would put on the wire. Standard library only.
"""
from __future__ import annotations

import struct

from .messages import MAX_DLC, MalformedFrame, Message, encode

_HDR = struct.Struct("<HB")
_HDR_PACK, _HDR_UNPACK_FROM = _HDR.pack, _HDR.unpack_from
assert _HDR.size == 3
Frame = tuple[int, bytes]


def frame_header(can_id: int, dlc: int) -> bytes:
    """The 3 bytes ``pack`` puts before a frame's ``dlc`` bytes of data (for encoders that write
    a device's frames straight from the catalogue's layouts)."""
    return _HDR_PACK(can_id, dlc)


def pack(frames: list[Frame]) -> bytes:
    parts = []
    append = parts.append
    hdr = _HDR_PACK
    for can_id, data in frames:
        n = len(data)
        if not 0 <= can_id <= 0x7FF or n > MAX_DLC:
            raise ValueError(f"not a classic CAN frame: id 0x{can_id:X}, {n} bytes")
        append(hdr(can_id, n))
        append(data)
    return b"".join(parts)


# Bundle layouts seen, by payload length: (the struct of the whole bundle, its frames' dlcs).
# A robot's rx bundle keeps its layout from tick to tick while its neighbour count stays the
# same, so one C-level unpack of the whole bundle replaces the frame-by-frame loop.
_LAYOUTS: dict[int, tuple] = {}
_LAYOUTS_MAX = 128


def unpack(payload: bytes) -> list[Frame]:
    """Split a bundle into frames; raises MalformedFrame if it is truncated or corrupt.

    Fast path: the bundle is unpacked with the layout last seen at its length, and that is
    accepted only when every frame's dlc field is the layout's and every id is an 11-bit one:
    then the frame-by-frame walk would read exactly these headers at exactly these offsets (it
    ends at the end of the payload), so the frames are the same. Otherwise the walk decides."""
    if type(payload) is not bytes:
        payload = memoryview(payload).tobytes()     # slices of bytes are bytes: each frame's data
    n = len(payload)
    layout = _LAYOUTS.get(n)
    if layout is not None:
        fields = layout[0](payload)
        if fields[1::3] == layout[1]:
            ids = fields[0::3]
            if max(ids) <= 0x7FF:
                return list(zip(ids, fields[2::3]))
    frames = _walk(payload)
    if frames:
        dlcs = tuple(len(d) for _, d in frames)
        if len(_LAYOUTS) >= _LAYOUTS_MAX:
            _LAYOUTS.clear()
        _LAYOUTS[n] = (struct.Struct("<" + "".join([f"HB{d}s" for d in dlcs])).unpack, dlcs)
    return frames


def _walk(payload: bytes) -> list[Frame]:
    """unpack, frame by frame (``payload`` is bytes)."""
    frames: list[Frame] = []
    append = frames.append
    hdr = _HDR_UNPACK_FROM
    pos, end = 0, len(payload)
    while pos < end:
        if end - pos < 3:
            raise MalformedFrame(f"bundle truncated at byte {pos}")
        can_id, dlc = hdr(payload, pos)
        pos += 3
        nxt = pos + dlc
        if dlc > MAX_DLC or can_id > 0x7FF or nxt > end:
            raise MalformedFrame(f"bad frame header at byte {pos - 3}: id 0x{can_id:X} dlc {dlc}")
        append((can_id, payload[pos:nxt]))
        pos = nxt
    return frames


class BundleWriter:
    """Collects the frames of one tick; reused every tick (no per-tick allocation of the list)."""
    __slots__ = ("frames",)

    def __init__(self) -> None:
        self.frames: list[Frame] = []

    def add(self, msg: Message, node: int | None = None) -> None:
        self.frames.append(encode(msg, node))

    def add_frame(self, can_id: int, data: bytes) -> None:
        self.frames.append((can_id, data))

    def take(self) -> bytes:
        payload = pack(self.frames)
        self.frames.clear()
        return payload
