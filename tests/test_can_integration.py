"""The same firmware over virtual CAN: robot processes on python-can's socketcand interface,
the host's devices on the hub, ODrive CANSimple frames on the wire."""
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import robots_of, wait_until

ROOT = Path(__file__).resolve().parents[1]


def test_can_and_zenoh_give_the_same_lockstep_trajectory(run):
    z = run("polygon", robots=4, duration_s=8.0, seed=2, bus="zenoh")
    c = run("polygon", robots=4, duration_s=8.0, seed=2, bus="can")
    assert c.metrics["completed"] and not c.failed and c.metrics["deadline_misses"] == 0
    assert c.metrics["robots_joined"] == 4
    # the transports carry the same frames and lockstep makes timing irrelevant: bit-identical
    assert c.metrics["trajectory_sha256"] == z.metrics["trajectory_sha256"]
    can = c.metrics["can"]
    assert sorted(can) == [f"robot{i}" for i in range(4)]
    for ch in can.values():
        # a tick: 2 encoder + 2 heartbeat + 3 RAB + 2 proximity + 3 radio + clock in; 2 set-points + radio + done out
        assert ch["frames"] >= 80 * 15 and 0.0 < ch["bus_load"] < 1.0 and ch["dropped"] == 0
        # lockstep: the bus model in emulated time; the robots on shoal's binary interface
        assert ch["clock"] == "emulated" and ch["client_modes"] == ["binary"]


def test_stock_socketcand_robots_give_the_same_run(run):
    """The robots on python-can's stock socketcand client, frame by frame in text: the same
    trajectory as on shoal's interface and, the bus being emulated in lockstep, the same bus
    statistics to the last bit (frames, load, queueing delays)."""
    fast = run("polygon", robots=3, duration_s=5.0, seed=4, bus="can")
    text = run("polygon", 'can.interface="socketcand"', robots=3, duration_s=5.0, seed=4, bus="can")
    assert text.metrics["completed"] and not text.failed and text.metrics["deadline_misses"] == 0
    assert text.metrics["trajectory_sha256"] == fast.metrics["trajectory_sha256"]
    strip = lambda can: {k: {f: v for f, v in ch.items() if f != "client_modes"} for k, ch in can.items()}
    assert strip(text.metrics["can"]) == strip(fast.metrics["can"])
    assert {tuple(ch["client_modes"]) for ch in text.metrics["can"].values()} == {("text",)}


def test_lockstep_can_reaches_the_polygon(run):
    m = run("polygon", robots=4, duration_s=30.0, seed=3, bus="can").metrics
    assert m["formation_error_final"] < 0.05 and m["shape_error_final"] < 0.05 and m["collisions"] == 0


def test_record_can_decodes_with_cantools(tmp_path, run):
    out = tmp_path / "o"
    from tools.launcher import run_scenario
    from tools.scenario import load_scenario
    sc = load_scenario("polygon", [], {"run.robots": 3, "run.duration_s": 2.0, "run.bus": "can"})
    run_scenario(sc, out, record_can=True)
    log = out / "can" / "robot1.log"
    text = log.read_text().splitlines()
    assert text and all(" robot1 " in l for l in text)
    env = dict(os.environ)
    p = subprocess.run([sys.executable, "-m", "cantools", "decode", "--no-strict", str(ROOT / "bus" / "shoal.dbc")],
                       stdin=open(log), capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode == 0, p.stderr
    assert "Input_Vel" in p.stdout and "Shadow_Count" in p.stdout and "Range" in p.stdout


def test_killed_can_robot_is_detected(tmp_path):
    import threading
    out = tmp_path / "o"
    p = subprocess.Popen([sys.executable, "-m", "tools.cli", "run", "polygon", "--bus", "can", "--robots", "3",
                          "--duration", "3600", "--quiet", "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    threading.Thread(target=lambda: lines.extend(iter(p.stderr.readline, "")), daemon=True).start()
    try:
        assert wait_until(lambda: any("3 of 3 robots joined" in l for l in lines), 60), lines
        victim = robots_of(p.pid)[1]
        os.kill(victim, signal.SIGKILL)
        assert wait_until(lambda: any("robot 1 lost" in l for l in lines), 20), lines
        p.send_signal(signal.SIGINT)
        p.wait(30)
    finally:
        p.kill()
    m = json.loads((out / "metrics.json").read_text())
    assert [d["robot"] for d in m["robots_died"]] == [1]
    for r in (0, 2):
        assert "stopped (end of run)" in (out / "logs" / f"robot_{r}.log").read_text()


def start_external_run(tmp_path, *args):
    """Start `shoal run` with robot 0 external; return the process, its stderr lines and the printed command."""
    import shlex
    import threading
    p = subprocess.Popen([sys.executable, "-m", "tools.cli", "run", "polygon", "--bus", "can", "--quiet",
                          "--external", "0", "--out", str(tmp_path / "o"), *args],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    threading.Thread(target=lambda: lines.extend(iter(p.stderr.readline, "")), daemon=True).start()
    assert wait_until(lambda: any("-m firmware_py" in l for l in lines), 60), lines
    return p, lines, shlex.split([l for l in lines if "-m firmware_py" in l][0])


def test_bare_python_can_bus_drives_an_emulated_odrive(tmp_path):
    """No firmware: raw CANSimple frames from a stock python-can bus arm axis 1, command 2 rev/s
    and read Get_Encoder_Estimates back, as against a real ODrive."""
    import struct
    import time

    import can
    p, lines, cmd = start_external_run(tmp_path, "--robots", "1", "--clock", "realtime", "--duration", "60")
    bus = None
    try:
        port = int(cmd[cmd.index("--can-port") + 1])
        bus = can.Bus(interface="socketcand", channel="robot0", host="127.0.0.1", port=port)
        send = lambda cid, data: bus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
        send(0x703, struct.pack("<HB", 0, 1))                       # FW_HELLO: "robot 0 is on the bus"
        node = 1
        send(node << 5 | 0x00B, struct.pack("<II", 2, 1))           # Set_Controller_Mode: velocity, passthrough
        send(node << 5 | 0x007, struct.pack("<I", 8))               # Set_Axis_State: closed loop
        est, end = [], time.monotonic() + 30
        while time.monotonic() < end and (len(est) < 5 or est[-1][1] < 1.9):
            send(node << 5 | 0x00D, struct.pack("<ff", 2.0, 0.0))   # Set_Input_Vel 2 rev/s, inside the watchdog
            msg = bus.recv(0.05)
            while msg is not None:
                if msg.arbitration_id == (node << 5 | 0x009):        # Get_Encoder_Estimates
                    est.append(struct.unpack("<ff", msg.data))
                msg = bus.recv(0)
        assert est and est[-1][1] == pytest.approx(2.0, abs=0.1), est[-5:]
        assert est[-1][0] > est[0][0] + 0.1                          # position in turns grows
        hb = None
        end = time.monotonic() + 5
        while hb is None and time.monotonic() < end:
            send(node << 5 | 0x00D, struct.pack("<ff", 2.0, 0.0))
            msg = bus.recv(0.05)
            if msg is not None and msg.arbitration_id == (node << 5 | 0x001):
                hb = msg.data
        assert hb is not None and hb[4] == 8                          # Heartbeat: axis state closed loop
    finally:
        if bus is not None:
            bus.shutdown()
        p.send_signal(signal.SIGINT)
        p.wait(30)


def test_external_firmware_over_can(tmp_path):
    p, lines, cmd = start_external_run(tmp_path, "--robots", "3", "--duration", "3")
    try:
        assert "--die-with-parent" not in cmd and "--can-port" in cmd
        ext = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        p.wait(60)
    finally:
        p.kill()
    assert p.returncode == 0 and ext.returncode == 0, "".join(lines) + ext.stdout + ext.stderr
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["robots_joined"] == 3 and m["completed"] and m["bus"] == "can"


def vcan_available() -> tuple[bool, str]:
    """python-can's socketcan interface needs the kernel's CAN stack (a vcan0 to test against)."""
    if Path("/sys/class/net/vcan0").exists():
        return True, ""
    p = subprocess.run(["ip", "link", "add", "dev", "vcan0", "type", "vcan"], capture_output=True, text=True)
    if p.returncode == 0:
        subprocess.run(["ip", "link", "set", "up", "vcan0"], capture_output=True)
        return True, ""
    return False, f"no vcan on this machine (ip link add ... type vcan: {p.stderr.strip() or p.returncode})"


def test_firmware_link_over_socketcan_vcan():
    ok, why = vcan_available()
    if not ok:
        pytest.skip(why)
    import can
    from bus import messages as m
    from bus.robot_link import CanLink
    fw = CanLink(can.Bus(interface="socketcan", channel="vcan0"), 0)
    peer = can.Bus(interface="socketcan", channel="vcan0")
    try:
        stops = []
        fw.open(stops.append)
        hello = peer.recv(2.0)
        assert hello.arbitration_id == m.FwHello.CAN_ID
        for cid, data in [m.encode(m.RabReading.from_si(3, 1.0, 0.5, 0, 1)), m.encode(m.ClockTick(7, 700))]:
            peer.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
        batch = fw.recv(2.0)
        assert [cid for cid, _ in batch] == [m.RabReading.CAN_ID, m.ClockTick.CAN_ID]
    finally:
        fw.close()
        peer.shutdown()
