"""Benchmarks of the CAN hub: ``python -m bus.can_hub --bench`` prints ``bench_all()``.

  * ``bench_throughput(channels=N, ...)``: aggregate frames per second through the hub, N
    channels in parallel, the timing model on. On each channel a client process (python-can,
    interface ``shoal`` or ``socketcand``) sends a window of frames and an in-process endpoint
    echoes each frame it hears (as the host's devices answer a robot); when the client has heard
    its window back it sends the next one. Both directions cross the socket; the two nodes
    contend for the bus, so arbitration runs. Frames are counted by the hub (transmitted frames,
    both directions) over a measured window of wall time. On a wall-clock hub the channels are
    limited by their bitrate (8-byte frames at 500 kbit/s with worst-case stuffing: 3,703 a
    second each); ``late_p99_us`` says how late the hub delivered frames against their
    end-of-transmission instants. On an emulated hub (lockstep) nothing waits for the wall
    clock and the figure is the hub's processing rate.
  * ``bench_rtt``: round trip endpoint -> client process -> endpoint, one frame at a time.

Figures are printed, never asserted (tests use emulated time, not wall-clock thresholds).
"""
from __future__ import annotations

import argparse
import json
import logging
import statistics
import subprocess
import sys
import time

from .can_hub import CanHub
from .can_model import EMULATED, WALL
from .can_timing import frame_bits

ECHO_OFFSET = 0x80              # the endpoint answers id k with id k - 0x80 (it wins arbitration)


def _quiet_can_logs() -> None:
    logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)


def _open_bus(interface: str, host: str, port: int, channel: str):
    import can
    _quiet_can_logs()
    kwargs = {"tcp_tune": True} if interface == "socketcand" else {}
    return can.Bus(interface=interface, channel=channel, host=host, port=port, **kwargs)


# ------------------------------------------------------------------------------------ clients
def _window_client(interface: str, host: str, port: int, channel: str, window: int, seconds: float) -> None:
    """A separate process: send ``window`` 8-byte frames, wait to hear them echoed, repeat for
    ``seconds``. Frame 0x7FF first says "ready"."""
    import can
    bus = _open_bus(interface, host, port, channel)
    fast = hasattr(bus, "send_frames")
    frames = [(0x100 + (k % 64), bytes([k & 0xFF]) * 8) for k in range(window)]
    msgs = [can.Message(arbitration_id=i, data=d, is_extended_id=False) for i, d in frames]
    try:
        bus.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if fast:
                bus.send_frames(frames)
                got = 0
                while got < window:
                    batch = bus.recv_frames(5.0)
                    if not batch:
                        return
                    got += len(batch)
            else:
                for msg in msgs:
                    bus.send(msg)
                for _ in range(window):
                    if bus.recv(5.0) is None:
                        return
    finally:
        bus.shutdown()


def _echo_client(interface: str, host: str, port: int, channel: str, n: int) -> None:
    """A separate process: answer every frame with id + 1, ``n`` times (frame 0x7FF: ready)."""
    import can
    bus = _open_bus(interface, host, port, channel)
    try:
        bus.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
        for _ in range(n):
            m = bus.recv(10)
            if m is None:
                break
            bus.send(can.Message(arbitration_id=m.arbitration_id + 1, data=m.data, is_extended_id=False))
    finally:
        bus.shutdown()


def _spawn(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "bus.can_bench", *args])


# ------------------------------------------------------------------------------------ benchmarks
def bench_throughput(channels: int = 8, seconds: float = 3.0, *, clock: str = WALL,
                     interface: str = "shoal", bitrate: int = 500_000, window: int = 32,
                     stuffing: str = "worst", warmup_s: float = 1.0) -> dict:
    """Aggregate frames/s through one hub with ``channels`` channels in parallel (see the
    module's docstring). Returns the figures as a JSON-safe dict."""
    names = [f"robot{i}" for i in range(channels)]
    with CanHub(bitrate=bitrate, stuffing=stuffing, tx_queue_len=max(64, 2 * window), clock=clock) as hub:
        ready = set()
        eps = {}

        def echo_for(name):
            def on_frame(f):
                if f.can_id == 0x7FF:
                    ready.add(name)
                else:                               # from the hub's thread: enqueued at once
                    eps[name].send(f.can_id - ECHO_OFFSET, f.data)
            return on_frame
        for name in names:
            eps[name] = hub.attach(name, "echo", on_frame=echo_for(name))
        total_s = warmup_s + seconds + 2.0
        procs = [_spawn("--window-client", interface, hub.host, str(hub.port), name, str(window),
                        repr(total_s)) for name in names]
        try:
            deadline = time.monotonic() + 60
            while len(ready) < channels and time.monotonic() < deadline:
                time.sleep(0.01)
            if len(ready) < channels:
                raise RuntimeError(f"only {len(ready)} of {channels} bench clients started")
            time.sleep(warmup_s)
            hub.reset_stats()
            t0 = time.monotonic()
            time.sleep(seconds)
            st = hub.stats()
            wall = time.monotonic() - t0
        finally:
            for p in procs:
                try:
                    p.wait(total_s + 30)
                except subprocess.TimeoutExpired:
                    p.kill()
    per = st["channels"]
    frames = sum(c["frames"] for c in per.values())
    out = {"clock": clock, "interface": interface, "channels": channels, "bitrate": bitrate,
           "stuffing": stuffing, "window": window, "wall_s": wall, "frames": frames,
           "frames_per_s": frames / wall,
           "per_channel_frames_per_s": frames / wall / channels,
           "dropped": sum(c["dropped"] for c in per.values()),
           "malformed": st["malformed_total"],
           "bus_load_mean": statistics.mean(c["load"] for c in per.values()),
           "queue_delay_mean_us": 1e6 * statistics.mean(c["delay_s"]["mean"] for c in per.values())}
    if clock == WALL:
        out["bus_limit_frames_per_s"] = channels * bitrate / frame_bits(8, stuffing=stuffing)
        out["late_p99_us"] = 1e6 * max(c["late_s"]["p99"] for c in per.values())
        out["late_max_us"] = 1e6 * max(c["late_s"]["max"] for c in per.values())
    return out


def bench_rtt(n: int = 1000, *, interface: str = "shoal", bitrate: int = 500_000, clock: str = WALL) -> dict:
    """Round trip host endpoint -> firmware-like client process (``interface``) -> endpoint."""
    with CanHub(bitrate=bitrate, tx_queue_len=1 << 16, clock=clock) as hub:
        ep = hub.attach("robot0", "host")
        proc = _spawn("--echo-client", interface, hub.host, str(hub.port), "robot0", str(n))
        rtts = []
        try:
            ready = ep.recv(30)
            if ready is None or ready.can_id != 0x7FF:
                raise RuntimeError("echo client did not start")
            for i in range(n):
                t = time.monotonic()
                ep.send(0x100, i.to_bytes(4, "little") + bytes(4))
                m = ep.recv(5)
                if m is None:
                    break
                rtts.append(time.monotonic() - t)
        finally:
            proc.wait(20)
    rtts.sort()
    return {"interface": interface, "clock": clock, "bitrate": bitrate, "n": len(rtts),
            "p50_us": 1e6 * rtts[len(rtts) // 2], "p99_us": 1e6 * rtts[int(len(rtts) * 0.99)],
            "emulated_bus_time_us": 2e6 * frame_bits(8) / bitrate}


def _tick_bundle(tick: int, k: int = 0) -> list[tuple[int, bytes]]:
    """A polygon tick's device frames for one robot (ids and sizes of a real capture: encoder
    counts and estimates, heartbeats, 5 RAB readings, 2 proximity, 5 radio fragments, clock)."""
    from . import messages as m
    b = bytes([k & 0xFF]) * 8
    frames = [(0x02A, b), (0x029, b), (0x021, b[:7]), (0x04A, b), (0x049, b), (0x041, b[:7])]
    frames += [(0x100, b)] * 5 + [(0x110, b), (0x111, b)] + [(0x181, b)] * 5
    frames.append(m.encode(m.ClockTick(tick, tick * 100)))
    return frames


def _lockstep_robot(interface: str, host: str, port: int, channel: str, robot_id: int) -> None:
    """A separate process: the firmware's CanLink (a batch per tick, closed by CLOCK_TICK)
    answering every tick with a fixed set of a polygon robot's frames (two set-points, a radio
    fragment, TICK_DONE), decoding and computing nothing (as tools.bench_echo on zenoh)."""
    from . import messages as m
    from .robot_link import CanLink
    answer = [m.encode(m.SetInputVel(0.0, 0.0), 1), m.encode(m.SetInputVel(0.0, 0.0), 2),
              m.encode(m.RadioTx(b"\0\0\0\0")), m.encode(m.TickDone(0, 0, 0))]
    link = CanLink(_open_bus(interface, host, port, channel), robot_id)
    stop = []
    link.open(stop.append)
    try:
        while not stop:
            if link.recv(0.5):
                link.send(answer)
    finally:
        link.close()


def bench_lockstep(robots: int = 6, ticks: int = 300, *, interface: str = "shoal", clock: str = EMULATED,
                   bitrate: int = 500_000) -> dict:
    """The CAN transport's lockstep floor: the host's CanTransport sends every robot a polygon
    tick's frames (19) and waits for every TICK_DONE; the robots are processes running the
    firmware's CanLink that answer at once with 4 fixed frames (the counterpart of the zenoh
    floor's tools.bench_echo). Robot-ticks/s over ``ticks`` ticks."""
    import threading

    from hostsim.transport import CanTransport, channel_name
    from .frames import pack
    with CanHub(bitrate=bitrate, clock=clock) as hub:
        tr = CanTransport(hub, lockstep=True)
        joined = set()
        cond = threading.Condition()

        def on_robot(rid, alive):
            with cond:
                if alive:
                    joined.add(rid)
                cond.notify_all()
        tr.start(robots, on_robot)
        procs = [_spawn("--lockstep-robot", interface, hub.host, str(hub.port), channel_name(i), str(i))
                 for i in range(robots)]
        try:
            with cond:
                if not cond.wait_for(lambda: len(joined) == robots, 60):
                    raise RuntimeError(f"only {len(joined)} of {robots} bench robots joined")
            bundles = [[pack(_tick_bundle(t, k)) for k in range(robots)] for t in range(ticks + 10)]
            t0 = 0.0
            for t in range(ticks + 10):
                if t == 10:
                    t0 = time.perf_counter()              # 10 warm-up ticks
                for rid in range(robots):
                    tr.send(rid, bundles[t][rid])
                for _ in range(robots):
                    if tr.recv(5.0) is None:
                        raise RuntimeError("a bench robot did not answer within 5 s")
            dt = time.perf_counter() - t0
            st = hub.stats("robot0")
        finally:
            tr.end_of_run()
            for p in procs:
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
    return {"interface": interface, "clock": clock, "robots": robots, "ticks": ticks,
            "robot_ticks_per_s": ticks * robots / dt, "ms_per_tick": 1e3 * dt / ticks,
            "frames_per_tick_per_channel": st["frames"] / (ticks + 10), "bus_load": st["load"]}


def bench(bitrate: int = 500_000, n_rtt: int = 1000) -> dict:
    """Round trips over both interfaces, wall clock and emulated."""
    return {f"rtt_{iface}_{clock}": bench_rtt(n_rtt, interface=iface, bitrate=bitrate, clock=clock)
            for iface in ("shoal", "socketcand") for clock in (WALL, EMULATED)}


def bench_all(bitrate: int = 500_000, channels: int = 8, seconds: float = 3.0) -> dict:
    out = bench(bitrate)
    for clock in (WALL, EMULATED):
        for iface in ("shoal", "socketcand"):
            out[f"throughput_{iface}_{clock}"] = bench_throughput(
                channels, seconds, clock=clock, interface=iface, bitrate=bitrate)
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m bus.can_bench")
    p.add_argument("--window-client", nargs=6, metavar=("IFACE", "HOST", "PORT", "CH", "W", "S"))
    p.add_argument("--echo-client", nargs=5, metavar=("IFACE", "HOST", "PORT", "CH", "N"))
    p.add_argument("--lockstep-robot", nargs=5, metavar=("IFACE", "HOST", "PORT", "CH", "ID"))
    p.add_argument("--lockstep", action="store_true", help="the lockstep floor (bench_lockstep)")
    p.add_argument("--robots", type=int, default=6)
    p.add_argument("--channels", type=int, default=8)
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--clock", choices=(WALL, EMULATED), default=None)
    p.add_argument("--interface", choices=("shoal", "socketcand"), default=None)
    p.add_argument("--bitrate", type=int, default=500_000)
    a = p.parse_args(argv)
    if a.window_client:
        iface, host, port, ch, w, s = a.window_client
        return _window_client(iface, host, int(port), ch, int(w), float(s))
    if a.echo_client:
        iface, host, port, ch, n = a.echo_client
        return _echo_client(iface, host, int(port), ch, int(n))
    if a.lockstep_robot:
        iface, host, port, ch, rid = a.lockstep_robot
        return _lockstep_robot(iface, host, int(port), ch, int(rid))
    if a.lockstep:
        print(json.dumps(bench_lockstep(a.robots, interface=a.interface or "shoal",
                                        clock=a.clock or EMULATED, bitrate=a.bitrate), indent=2))
        return
    if a.clock or a.interface:
        print(json.dumps(bench_throughput(a.channels, a.seconds, clock=a.clock or WALL,
                                          interface=a.interface or "shoal", bitrate=a.bitrate), indent=2))
        return
    print(json.dumps(bench_all(a.bitrate, a.channels, a.seconds), indent=2))


if __name__ == "__main__":
    main()
