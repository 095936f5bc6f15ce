"""The firmware runtime: the lockstep protocol on the in-process bus, and clean exits of a real
firmware process (SIGTERM, host gone, host killed)."""
import json
import random
import signal
import subprocess
import sys
import textwrap
import threading
import time

import pytest

from bus import messages as m
from bus import topics
from bus.frames import pack, unpack
from bus.local import LocalBus, LocalHub
from bus.robot_link import END_OF_RUN_BUNDLE, BundleLink
from bus.zenoh_bus import ZenohBus, free_tcp_endpoint
from conftest import wait_until
from firmware_py.app import App, Command, Geometry
from firmware_py.runtime import Runtime, twist_to_wheels


class Recorder(App):
    name = "test-recorder"

    def __init__(self, *a):
        super().__init__(*a)
        self.seen = []

    def step(self, obs):
        self.seen.append((obs.tick, [(n.id, round(n.range_m, 3)) for n in obs.neighbours], list(obs.radio)))
        return Command(0.1, 0.0, b"hi")


def tick_bundle(tick, counts=(0, 0), state=m.AXIS_STATE_IDLE):
    frames = []
    for node, c in zip(m.WHEEL_NODES, counts):
        frames += [m.encode(m.EncoderCount(c, c % 2048), node), m.encode(m.Heartbeat(0, state, 0, 0), node)]
    frames += [m.encode(m.RabReading.from_si(4, 1.25, 0.5, 0, 1)), m.encode(m.RadioRx(4, b"\x01\x02"))]
    return pack(frames + [m.encode(m.ClockTick(tick, tick * 100))])    # the clock frame closes a tick


@pytest.fixture
def lockstep_robot():
    hub = LocalHub()
    host, robot_bus = LocalBus("t", hub), LocalBus("t", hub)
    answers = host.subscribe(topics.robot_tx(0))
    host.declare_token(topics.HOST_ALIVE)
    app = Recorder(0, 2, {}, Geometry(), random.Random(1))
    rt = Runtime(0, BundleLink(robot_bus, 0), app, Geometry(), clock="lockstep", rate_hz=10)
    th = threading.Thread(target=rt.run)
    th.start()
    assert wait_until(lambda: rt.link.rx is not None, 5)
    yield host, answers, rt, app
    host.publish(topics.robot_rx(0), END_OF_RUN_BUNDLE)
    th.join(5)
    assert not th.is_alive()


def decoded(payload):
    return [m.decode(*f) for f in unpack(payload)]


def test_lockstep_tick_arms_motors_and_answers(lockstep_robot):
    host, answers, rt, app = lockstep_robot
    host.publish(topics.robot_rx(0), tick_bundle(0))
    _, payload = answers.recv(5)
    msgs = decoded(payload)
    kinds = [(node, type(msg).__name__) for node, msg in msgs]
    for node in m.WHEEL_NODES:      # an idle ODrive axis is put in velocity control and closed loop
        assert (node, "SetControllerMode") in kinds and (node, "SetAxisState") in kinds
        assert (node, "SetInputVel") in kinds
    assert isinstance(msgs[-1][1], m.TickDone) and msgs[-1][1].tick == 0
    assert [msg.payload for _, msg in msgs if isinstance(msg, m.RadioTx)] == [b"hi"]
    vel = [msg.input_vel_rev_s for _, msg in msgs if isinstance(msg, m.SetInputVel)]
    assert vel[0] == pytest.approx(0.1 / 0.06 / (2 * 3.141592653589793), rel=1e-6) and vel[0] == vel[1]
    assert app.seen == [(0, [(4, 1.25)], [(4, b"\x01\x02")])]
    # once the heartbeat reports closed loop, only set-points are sent
    host.publish(topics.robot_rx(0), tick_bundle(1, (100, -100), m.AXIS_STATE_CLOSED_LOOP))
    msgs = decoded(answers.recv(5)[1])
    assert not any(isinstance(msg, m.SetAxisState) for _, msg in msgs)
    assert rt.wheels[0].vel_rad_s == pytest.approx(100 * 2 * 3.141592653589793 / 2048 / 0.1)


def test_malformed_input_is_counted_not_fatal(lockstep_robot):
    host, answers, rt, _app = lockstep_robot
    host.publish(topics.robot_rx(0), b"\x60\x00\x09garbage")          # dlc 9: corrupt bundle
    host.publish(topics.robot_rx(0), pack([(0x7F0, b"\x00"), (0x700, b"\x00" * 7)]) + tick_bundle(2))
    msgs = decoded(answers.recv(5)[1])
    assert msgs[-1][1].tick == 2
    assert rt.malformed + rt.link.malformed == 3


def test_twist_saturation_keeps_curvature():
    g = Geometry()
    left, right = twist_to_wheels(5.0, 5.0, g)
    assert max(abs(left), abs(right)) == pytest.approx(g.max_wheel_speed_rad_s)
    l0, r0 = (5.0 - 0.7) / 0.06, (5.0 + 0.7) / 0.06
    assert left / right == pytest.approx(l0 / r0)


def firmware(endpoint, run_id, *extra):
    return subprocess.Popen([sys.executable, "-m", "firmware_py", "--robot-id", "0", "--run-id", run_id,
                             "--connect", endpoint, "--n-robots", "1", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def joined_robot(bus):
    seen = []
    bus.watch_tokens(topics.ALL_ROBOTS_ALIVE, lambda t, alive: seen.append(alive))
    return seen


@pytest.mark.parametrize("how", ["sigterm", "sigint", "host-closes", "end-of-run"])
def test_firmware_exits_promptly(how):
    endpoint, run_id = free_tcp_endpoint(), "x" + str(time.monotonic_ns())
    bus = ZenohBus(run_id, mode="router", endpoint=endpoint)
    try:
        bus.declare_token(topics.HOST_ALIVE)
        seen = joined_robot(bus)
        p = firmware(endpoint, run_id)
        assert wait_until(lambda: True in seen, 30)
        t0 = time.monotonic()
        if how == "sigterm":
            p.send_signal(signal.SIGTERM)
        elif how == "sigint":
            p.send_signal(signal.SIGINT)
        elif how == "end-of-run":
            bus.publish(topics.robot_rx(0), END_OF_RUN_BUNDLE)
        else:
            bus.close()
        out, _ = p.communicate(timeout=10)
        from bus.robot_link import HOST_LOST_GRACE_S       # a host gone without a word: waited for
        assert time.monotonic() - t0 < 2.0 + (HOST_LOST_GRACE_S if how == "host-closes" else 0.0), out
        assert p.returncode == 0, out
        assert "stopped" in out
    finally:
        bus.close()


def test_firmware_exits_when_the_host_process_is_killed(tmp_path):
    """hostsim dies abruptly (SIGKILL, no goodbye): the robot notices over zenoh and exits."""
    endpoint, run_id = free_tcp_endpoint(), "k" + str(time.monotonic_ns())
    host_code = textwrap.dedent(f"""
        import time
        from bus.zenoh_bus import ZenohBus
        bus = ZenohBus("{run_id}", mode="router", endpoint="{endpoint}")
        bus.declare_token("alive/host")
        bus.watch_tokens("alive/robot/*", lambda t, alive: alive and print("joined", flush=True))
        print("up", flush=True)
        time.sleep(600)
        """)
    host = subprocess.Popen([sys.executable, "-c", host_code], stdout=subprocess.PIPE, text=True)
    try:
        assert host.stdout.readline().strip() == "up"
        p = firmware(endpoint, run_id)
        assert host.stdout.readline().strip() == "joined"
        host.kill()
        t0 = time.monotonic()
        out, _ = p.communicate(timeout=15)
        from bus.robot_link import HOST_LOST_GRACE_S       # it waits that long for the host to return
        assert HOST_LOST_GRACE_S <= time.monotonic() - t0 < HOST_LOST_GRACE_S + 2.0, out
        assert "host disappeared" in out
    finally:
        host.kill()


def test_wrap_angle_and_reverse_gear():
    import math
    from firmware_py.app import reverse_gear, wrap_angle
    for a in (-7.0, -math.pi, 0.0, math.pi, 3.5, 100.0):
        w = wrap_angle(a)
        assert -math.pi < w <= math.pi and math.isclose(math.cos(w), math.cos(a), abs_tol=1e-12)
    thr = math.sin(0.3)
    assert reverse_gear(1, 1.7, thr) == (1, 1.7)                 # just behind 90 deg: stays forward
    g, err = reverse_gear(1, 2.5, thr)                           # well behind: reverse, turn away
    assert g == -1 and err == pytest.approx(2.5 - math.pi)
    assert reverse_gear(-1, 1.45, thr)[0] == -1                  # hysteresis: still reverse
    assert reverse_gear(-1, 0.5, thr) == (1, 0.5)
