"""`shoal run --live`: a real run serves its channels as a Foxglove WebSocket server on loopback;
a WebSocket client sees them advertised, subscribes, and gets the messages, in sim time, while
the run goes on.

Subprotocol: foxglove-sdk 0.30 speaks the Foxglove WebSocket protocol v1 under the name
``foxglove.sdk.v1`` (the same messages as ``foxglove.websocket.v1``, renamed; it refuses the old
name with HTTP 400). The client offers both, as current Foxglove and Lichtblick do."""
from __future__ import annotations

import json
import re
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ws_client = pytest.importorskip("websockets.sync.client", reason="the test extra 'websockets' is not installed")
SUBPROTOCOL = "foxglove.sdk.v1"
OLD_SUBPROTOCOL = "foxglove.websocket.v1"
OP_MESSAGE_DATA = 0x01


def test_live_view_advertises_and_delivers(tmp_path):
    # Real time: the run lasts its 6 simulated seconds of wall time, the window to watch it in.
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "run", "polygon", "--robots", "2", "--duration", "6",
                             "--clock", "realtime", "--live", "0", "--quiet", "--out", str(tmp_path / "run")],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    url_found = threading.Event()

    def read_stderr() -> None:
        for line in proc.stderr:
            lines.append(line)
            if "live view: ws://" in line:
                url_found.set()
    threading.Thread(target=read_stderr, daemon=True).start()
    try:
        end = time.monotonic() + 60
        while not url_found.wait(0.2) and proc.poll() is None and time.monotonic() < end:
            pass
        assert url_found.is_set(), "".join(lines)
        url = re.search(r"(ws://127\.0\.0\.1:\d+)", "".join(lines)).group(1)
        with ws_client.connect(url, subprotocols=[SUBPROTOCOL, OLD_SUBPROTOCOL], open_timeout=10) as ws:
            assert ws.subprotocol == SUBPROTOCOL
            channels = {}
            end = time.monotonic() + 30
            while time.monotonic() < end and not {"/tf", "/scene", "/motors"} <= set(channels):
                msg = json.loads(ws.recv(timeout=10))
                if msg.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
            assert {"/scene", "/tf", "/sensing/rab", "/radio/copies", "/motors"} <= set(channels), sorted(channels)
            assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms" and channels["/tf"]["encoding"] == "protobuf"
            assert channels["/motors"]["encoding"] == "json"
            subs = {1: "/tf", 2: "/scene", 3: "/motors"}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": sid, "channelId": channels[topic]["id"]} for sid, topic in subs.items()]}))
            got: dict[str, list[tuple[int, bytes]]] = {t: [] for t in subs.values()}
            end = time.monotonic() + 30
            while time.monotonic() < end and (len(got["/tf"]) < 5 or not got["/scene"] or not got["/motors"]):
                frame = ws.recv(timeout=10)
                if isinstance(frame, bytes) and frame[0] == OP_MESSAGE_DATA:
                    sid, t_ns = struct.unpack_from("<IQ", frame, 1)
                    got[subs[sid]].append((t_ns, frame[13:]))
        assert len(got["/tf"]) >= 5 and got["/scene"] and got["/motors"], {k: len(v) for k, v in got.items()}
        times = [t for t, _ in got["/tf"]]
        assert times == sorted(times) and times[-1] <= 6_000_000_000          # log time = sim time, ns
        assert all(b"robot0" in p and b"robot1" in p and b"world" in p for _, p in got["/tf"])
        assert b"arena" in got["/scene"][0][1]                                  # the static scene, sent on subscribe
        motors = json.loads(got["/motors"][-1][1])
        assert len(motors["left_velocity_rad_s"]) == 2
    finally:
        try:
            proc.wait(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode in (0, 3), "".join(lines)      # 3: a loaded machine did not keep real time
    assert (tmp_path / "run" / "run.mcap").exists()
