"""Stock CAN tools attached to the hub as docs/observability.md shows: python-can's own
``can_logger`` (socketcand interface) prints a channel's traffic while the hub carries it, and
what it printed decodes with the project's DBC."""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

can = pytest.importorskip("can", reason="python-can is not installed")
from bus import messages as m          # noqa: E402
from bus.can_hub import CanHub         # noqa: E402
from bus.dbc import load_database      # noqa: E402

CAN_LOGGER = shutil.which("can_logger") or str(Path(sys.executable).with_name("can_logger"))


@pytest.mark.skipif(not Path(CAN_LOGGER).exists(), reason="python-can's can_logger script is not on PATH")
def test_can_logger_prints_a_hub_channels_traffic():
    """can_logger without -f prints every frame it receives (unbuffered here, so the test sees
    each one as it comes; with -f FILE.log it writes the same frames as a candump log)."""
    hub = CanHub(channels=["robot0"]).start()
    proc = subprocess.Popen([CAN_LOGGER, "-i", "socketcand", "-c", "robot0", "--bus-kwargs",
                             f"host={hub.host}", f"port={hub.port}"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    out: list[str] = []
    connected, all_in = threading.Event(), threading.Event()
    frames = [m.encode(m.ClockTick(7, 700)), m.encode(m.SetInputVel(1.5, 0.0), m.ODRIVE_NODE_LEFT),
              m.encode(m.TickDone(7, 0, 0))]

    def read() -> None:
        for line in proc.stdout:
            out.append(line)
            if line.startswith("Connected to"):
                connected.set()
            if sum("ID:" in x for x in out) >= len(frames):
                all_in.set()
    threading.Thread(target=read, daemon=True).start()
    try:
        assert connected.wait(60), "".join(out)
        hub.attach("robot0", "devices").send_many(frames)
        assert all_in.wait(30), "".join(out)
    finally:
        proc.send_signal(signal.SIGINT)                 # can_logger stops on Ctrl-C
        try:
            proc.wait(30)
        finally:
            if proc.poll() is None:
                proc.kill()
            hub.stop()
    got = []
    for line in out:
        hit = re.search(r"ID:\s*([0-9a-fA-F]+).*?DL:\s*(\d+)\s+((?:[0-9a-f]{2} ?)*)", line)
        if hit:
            got.append((int(hit.group(1), 16), bytes.fromhex(hit.group(3).replace(" ", ""))[:int(hit.group(2))]))
    assert got == frames, "".join(out)
    db = load_database()
    assert [db.get_message_by_frame_id(cid).name for cid, _ in got] == ["CLOCK_TICK", "Axis1_Set_Input_Vel", "TICK_DONE"]
    assert db.decode_message(got[1][0], got[1][1])["Input_Vel"] == pytest.approx(1.5)
