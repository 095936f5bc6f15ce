"""CAN frames of a run for run.mcap: the hub's candump captures read back, timed in sim time and
decoded with the project's DBC (bus/shoal.dbc).

A capture's timestamps are the hub's clock, not the simulation's. A channel's frames come in
bus order, and each tick's traffic is bracketed by the lockstep's own frames: the host's
sensor frames end with CLOCK_TICK (0x700: tick, t_ms), the robot's answer with TICK_DONE
(0x701). So a frame is put at the time of the tick it belongs to (tick * control_dt): CLOCK_TICK
names its tick, and after a TICK_DONE for tick k the frames belong to tick k + 1.
"""
from __future__ import annotations

import struct
from pathlib import Path

CLOCK_TICK_ID = 0x700       # bus.messages.ClockTick.CAN_ID
TICK_DONE_ID = 0x701        # bus.messages.TickDone.CAN_ID


def read_capture(path: Path, channel: str, control_dt_s: float, db=None) -> list[dict]:
    """Every frame of one candump log as shoal.CanFrame dicts (see tools.run_channels), in
    order: t_s, tick, channel, id, extended, dlc, data (hex), name and signals (DBC, if known)."""
    import can
    out = []
    tick = 0
    with can.LogReader(str(path)) as reader:
        for msg in reader:
            data = bytes(msg.data)
            cid = msg.arbitration_id
            if not msg.is_extended_id and cid == CLOCK_TICK_ID and len(data) >= 4:
                tick = struct.unpack_from("<I", data)[0]
            name, signals = _decode(db, cid, data, msg.is_extended_id)
            out.append({"t_s": tick * control_dt_s, "tick": tick, "channel": channel, "id": cid,
                        "extended": bool(msg.is_extended_id), "dlc": len(data), "data": data.hex(),
                        "name": name, "signals": signals})
            if not msg.is_extended_id and cid == TICK_DONE_ID and len(data) >= 4:
                tick = struct.unpack_from("<I", data)[0] + 1
    return out


def _decode(db, cid: int, data: bytes, extended: bool) -> tuple[str | None, dict]:
    if db is None:
        return None, {}
    try:
        msg = db.get_message_by_frame_id(cid)
    except KeyError:
        return None, {}
    try:
        sig = msg.decode(data, decode_choices=False, allow_truncated=True)
    except Exception:  # noqa: BLE001 - a frame the DBC cannot read is kept raw
        return msg.name, {}
    return msg.name, {k: (float(v) if isinstance(v, float) else int(v) if isinstance(v, (int, bool)) else str(v))
                      for k, v in sig.items()}


def read_captures(folder: Path, channels: list[str], control_dt_s: float) -> list[dict]:
    """Every channel's capture in ``folder`` (``<channel>.log``), decoded with bus/shoal.dbc."""
    from bus.dbc import load_database
    db = load_database()
    frames = []
    for ch in channels:
        path = Path(folder) / f"{ch}.log"
        if path.exists():
            frames += read_capture(path, ch, control_dt_s, db)
    return frames
