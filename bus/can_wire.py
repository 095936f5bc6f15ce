"""The CAN hub's two wire protocols, shared by the hub (server side) and shoal's python-can
interface (client side). Standard library only.

Both start with socketcand's handshake (the hub sends ``< hi >``; the client sends
``< open CH >`` -> ``< ok >``), then the client picks a mode:

* ``< rawmode >`` -> ``< ok >``: socketcand's text raw mode, what python-can's stock
  ``socketcand`` interface speaks: ``< send ID DLC B0 B1 ... >`` in, ``< frame ID SEC.USEC HEX >``
  out, one frame per message (``parse_send``, ``format_frame``).
* ``< binmode >`` -> ``< ok >``: shoal's binary mode (not socketcand's; a real socketcand answers
  ``< error ... >``). After the ``< ok >`` both directions carry fixed-size little-endian records,
  as many per write as the sender has (a tick's frames travel in one TCP segment):

  client -> hub, ``TX`` (16 bytes): ``u32 can_id, u8 dlc, u8 flags, 2 zero bytes, 8 data bytes``
  hub -> client, ``RX`` (24 bytes): ``f64 timestamp, u32 can_id, u8 dlc, u8 flags, 2 zero bytes,
  8 data bytes``

  ``flags`` bit 0 is the extended-id flag (IDE); every other bit, the padding and the data bytes
  past ``dlc`` must be zero. A record breaking a rule (bad flags, id out of range, DLC > 8,
  non-zero padding) is malformed: counted and dropped by its reader. Fixed sizes mean a bad
  record cannot desynchronise the stream: the next record starts 16 (24) bytes later. The
  timestamp is the end of the frame's emulated transmission (see bus.can_model).
"""
from __future__ import annotations

import struct

from .can_timing import MAX_DLC

HEX = frozenset(b"0123456789abcdefABCDEF")
MAX_MESSAGE = 4096                       # an unterminated text message longer than this is discarded

BINMODE = b"binmode"
FLAG_EXT = 0x01
TX = struct.Struct("<IBBH8s")            # client -> hub (H: the padding, zero)
RX = struct.Struct("<dIBBH8s")           # hub -> client
TX_SIZE, RX_SIZE = TX.size, RX.size
_PAD = [bytes(8 - n) for n in range(MAX_DLC + 1)]     # what must follow n data bytes in a record
_TX_PACK, _RX_PACK = TX.pack, RX.pack


def id_limit(ext: bool) -> int:
    return 0x1FFFFFFF if ext else 0x7FF


# ------------------------------------------------------------------------------------ text mode
def parse_send(words: list[bytes]) -> tuple[int, bytes, bool] | str:
    """``words`` of ``< send ID DLC B0 ... >`` (``send`` included) -> ``(can_id, data, extended)``,
    or the name of what is wrong (``bad_command``, ``bad_hex``, ``bad_dlc``, ``bad_id``)."""
    if len(words) < 3:
        return "bad_command"
    ident, dlc_s = words[1], words[2]
    if not HEX.issuperset(ident) or len(ident) > 8:
        return "bad_hex"
    if not dlc_s.isdigit() or len(dlc_s) > 2:      # socketcand reads the DLC as decimal
        return "bad_dlc"
    can_id, dlc = int(ident, 16), int(dlc_s)
    ext = len(ident) == 8
    if can_id > (0x1FFFFFFF if ext else 0x7FF):
        return "bad_id"
    if dlc > MAX_DLC:
        return "bad_dlc"
    octets = words[3:]
    if len(octets) != dlc:
        return "bad_dlc"
    for o in octets:
        if not 0 < len(o) <= 2 or not HEX.issuperset(o):
            return "bad_hex"
    return can_id, bytes(int(o, 16) for o in octets), ext


def format_frame(can_id: int, data: bytes, ext: bool, timestamp: float) -> bytes:
    """``< frame ID SEC.USEC HEXDATA >`` exactly as socketcand prints it."""
    return b"< frame %s %.6f %s >" % ((b"%08X" if ext else b"%03X") % can_id, timestamp,
                                       data.hex().upper().encode())


def format_send(can_id: int, data: bytes, ext: bool = False) -> bytes:
    """The client's ``< send ID DLC B0 ... >`` (as python-can's socketcand interface writes it)."""
    ident = (b"%08X" if ext else b"%03X") % can_id
    return b"< send %s %X %s >" % (ident, len(data), b" ".join(b"%x" % x for x in data))


# ------------------------------------------------------------------------------------ binary mode
def pack_tx(can_id: int, data: bytes, ext: bool = False) -> bytes:
    return _TX_PACK(can_id, len(data), FLAG_EXT if ext else 0, 0, data)


def pack_rx(timestamp: float, can_id: int, data: bytes, ext: bool = False) -> bytes:
    return _RX_PACK(timestamp, can_id, len(data), FLAG_EXT if ext else 0, 0, data)


def unpack_tx(buf: bytes | bytearray | memoryview) -> tuple[list[tuple[int, bytes, bool]], int, int]:
    """Complete TX records at the start of ``buf`` -> ``(frames, malformed, bytes consumed)``;
    each frame ``(can_id, data, extended)``. A trailing partial record is left unconsumed."""
    n = len(buf) - len(buf) % TX_SIZE
    frames = []
    bad = 0
    if n:
        for can_id, dlc, flags, pad, data8 in TX.iter_unpack(memoryview(buf)[:n]):
            if flags & ~FLAG_EXT or pad or dlc > MAX_DLC or can_id > (0x1FFFFFFF if flags else 0x7FF) \
                    or data8[dlc:] != _PAD[dlc]:
                bad += 1
                continue
            frames.append((can_id, data8[:dlc], flags == FLAG_EXT))
    return frames, bad, n


def unpack_rx(buf: bytes | bytearray | memoryview) -> tuple[list[tuple[int, bytes, bool, float]], int, int]:
    """Complete RX records at the start of ``buf`` -> ``(frames, malformed, bytes consumed)``;
    each frame ``(can_id, data, extended, timestamp)``."""
    n = len(buf) - len(buf) % RX_SIZE
    frames = []
    bad = 0
    if n:
        for ts, can_id, dlc, flags, pad, data8 in RX.iter_unpack(memoryview(buf)[:n]):
            if flags & ~FLAG_EXT or pad or dlc > MAX_DLC or can_id > (0x1FFFFFFF if flags else 0x7FF) \
                    or data8[dlc:] != _PAD[dlc]:
                bad += 1
                continue
            frames.append((can_id, data8[:dlc], flags == FLAG_EXT, ts))
    return frames, bad, n
