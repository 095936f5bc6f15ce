"""The apps' radio payloads, one codec each, on the message catalogue's scales (angles in
pi/32767 rad as ``bus.messages.BEARING_SCALE``, lengths in mm as ``RANGE_SCALE``). A decoder
returns None for a payload that is malformed (length, tag, a non-finite or out-of-range value)."""
from __future__ import annotations

import math
import struct

from bus.messages import BEARING_SCALE, RANGE_SCALE

MILLI = 1000.0                    # speeds in mm/s and mrad/s, times in ms
F32_MAX = 3.0e38                  # struct.pack("<f") raises OverflowError above float32 max


def i16(x: float) -> int:
    """x rounded and saturated to the int16 range +-32767."""
    return max(-32767, min(32767, int(round(x))))


# --- rf-polygon: E_local and the chirality vote ------------------------------------------------
_ENERGY = struct.Struct("<f")          # energy only, 4 bytes
_ENERGY_VOTE = struct.Struct("<fb")    # energy and chirality vote, 5 bytes


def encode_energy(energy: float, vote: int | None) -> bytes:
    """rf-polygon's broadcast: E_local (clipped to float32) and, unless None, the vote."""
    e = energy if energy < F32_MAX else F32_MAX
    return _ENERGY_VOTE.pack(e, vote) if vote is not None else _ENERGY.pack(e)


def decode_energy(payload) -> tuple[float, int] | None:
    """(E_local >= 0, vote in -1..1; 0 for a 4-byte payload) from rf-polygon's broadcast."""
    if len(payload) == 5:
        val, sig = _ENERGY_VOTE.unpack(payload)
        if sig not in (-1, 0, 1):
            return None
    elif len(payload) == 4:
        val = _ENERGY.unpack(payload)[0]
        sig = 0
    else:
        return None
    if not (val >= 0.0 and math.isfinite(val)):
        return None
    return val, sig


# --- flores: the pose; ap-polygon: position and E_local ------------------------------------------
POSE_TAG = 0x46                        # "F"
AP_TAG = 0x41                          # "A"
_TAGGED3 = struct.Struct("<Bfff")      # tag and three float32: 13 bytes


def finite_pose(pose) -> tuple[float, float, float] | None:
    """(x, y, theta) as floats if ``pose`` is three finite numbers, else None."""
    try:
        x, y, th = pose
        x, y, th = float(x), float(y), float(th)
    except (TypeError, ValueError):
        return None
    if math.isfinite(x) and math.isfinite(y) and math.isfinite(th):
        return x, y, th
    return None


def encode_pose(x: float, y: float, theta: float) -> bytes | None:
    """flores' 13-byte pose broadcast, or None when a value does not fit a float32."""
    if max(abs(x), abs(y), abs(theta)) > F32_MAX:
        return None
    return _TAGGED3.pack(POSE_TAG, x, y, theta)


def decode_pose(payload) -> tuple[float, float, float] | None:
    """(x, y, theta) from a pose broadcast."""
    if not isinstance(payload, (bytes, bytearray)) or len(payload) != _TAGGED3.size:
        return None
    tag, x, y, th = _TAGGED3.unpack(payload)
    if tag != POSE_TAG:
        return None
    return finite_pose((x, y, th))


def encode_state(x: float, y: float, energy: float) -> bytes | None:
    """ap-polygon's 13-byte broadcast (x, y, E_local), or None when x or y does not fit a float32."""
    if max(abs(x), abs(y)) > F32_MAX:
        return None
    return _TAGGED3.pack(AP_TAG, x, y, min(energy, F32_MAX))


def decode_state(payload) -> tuple[float, float, float] | None:
    """(x, y, E_local >= 0) from an ap-polygon broadcast."""
    if not isinstance(payload, (bytes, bytearray)) or len(payload) != _TAGGED3.size:
        return None
    tag, x, y, e = _TAGGED3.unpack(payload)
    if tag != AP_TAG or not (math.isfinite(x) and math.isfinite(y) and math.isfinite(e)):
        return None
    if e < 0.0:
        return None
    return x, y, e


# --- lft: slot, twist, heading, hops and the bearings to the nearest robots -------------------------
LFT_TAG = 0x4C                         # "L"
LFT_MAX_ENTRIES = 8
HOPS_NONE = 255
_LFT_HEAD = struct.Struct("<BBhhhhhBB")   # tag, eta (1/255), slot (mm, mm), v (mm/s), w (mrad/s),
                                          # psi (angle), hops, count
_LFT_ENTRY = struct.Struct("<Bh")         # neighbour id, bearing (angle)


def encode_lft(eta: float, slot: tuple[float, float], v: float, w: float, psi: float, hops: int,
               near: list) -> bytes:
    """lft's broadcast; ``near`` lists (id, (range, bearing)), at most LFT_MAX_ENTRIES."""
    head = _LFT_HEAD.pack(LFT_TAG, max(0, min(255, int(round(eta * 255.0)))),
                          i16(slot[0] * RANGE_SCALE), i16(slot[1] * RANGE_SCALE),
                          i16(v * MILLI), i16(w * MILLI),
                          i16(psi * BEARING_SCALE), min(hops, HOPS_NONE), len(near))
    return head + b"".join(_LFT_ENTRY.pack(j, i16(rb[1] * BEARING_SCALE)) for j, rb in near)


def decode_lft(data, n: int, src: int):
    """(eta, slot, v, w, psi, hops, {id: bearing}) from an lft broadcast by ``src`` in a swarm
    of ``n`` robots; None when malformed (tag, count, length, an id >= n or the sender's own)."""
    if len(data) < _LFT_HEAD.size:
        return None
    tag, eta, sf, sl, v, w, psi, hops, cnt = _LFT_HEAD.unpack_from(data, 0)
    if tag != LFT_TAG or cnt > LFT_MAX_ENTRIES or len(data) != _LFT_HEAD.size + cnt * _LFT_ENTRY.size:
        return None
    bear = {}
    for k in range(cnt):
        j, b = _LFT_ENTRY.unpack_from(data, _LFT_HEAD.size + k * _LFT_ENTRY.size)
        if j >= n or j == src:
            return None
        bear[j] = b / BEARING_SCALE
    return (eta / 255.0, (sf / RANGE_SCALE, sl / RANGE_SCALE), v / MILLI, w / MILLI,
            psi / BEARING_SCALE, hops, bear)


# --- observer-lf: the flags and the (estimated) state with its time stamp ------------------------
OBS_TAG = 0x4F                         # "O"
_OBS = struct.Struct("<BBffhhhI")      # tag, flags, x, y (float32 m), theta (angle), v (mm/s),
                                       # w (mrad/s), time stamp (ms, mod 2^32)


def encode_observer(flags: int, x: float, y: float, th: float, v: float, w: float, t_s: float) -> bytes:
    """observer-lf's broadcast; th is wrapped by the caller, x and y must fit a float32."""
    return _OBS.pack(OBS_TAG, flags, x, y, i16(th * BEARING_SCALE), i16(v * MILLI),
                     i16(w * MILLI), int(round(t_s * MILLI)) & 0xFFFFFFFF)


def decode_observer(data):
    """(flags, x, y, theta, v, w, stamp ms) from an observer-lf broadcast; None when malformed
    (length, tag, non-finite position, unknown flags)."""
    if len(data) != _OBS.size:
        return None
    tag, flags, x, y, th, v, w, t_ms = _OBS.unpack(data)
    if tag != OBS_TAG or not (math.isfinite(x) and math.isfinite(y)) or flags > 7:
        return None
    return flags, x, y, th / BEARING_SCALE, v / MILLI, w / MILLI, t_ms


def ingest_energies(items, rx_e: list, rx_s: list, rx_t: list, t_s: float) -> None:
    """Store each well-formed rf-polygon broadcast of ``items`` ((source, payload) pairs) as the
    source's latest energy rx_e, vote rx_s and arrival time rx_t = t_s; skip malformed ones."""
    # decode_energy, inlined (a call per message a tick: 7 % of rf-polygon's robot time)
    unpack_ev, unpack_e, isfinite = _ENERGY_VOTE.unpack, _ENERGY.unpack, math.isfinite
    for src, payload in items:
        size = len(payload)
        if size == 5:
            val, sig = unpack_ev(payload)
            if sig not in (-1, 0, 1):
                continue
        elif size == 4:
            val = unpack_e(payload)[0]
            sig = 0
        else:
            continue
        if val >= 0.0 and isfinite(val):
            rx_e[src] = val
            rx_s[src] = sig
            rx_t[src] = t_s
