"""Fuzzing: generated inputs thrown at everything that parses bytes or text from outside.

  python -m tools.fuzz [--target T ...] [--n 100000] [--seed S] [--json]

Each target is a seeded, bounded loop: a generator builds an input (well-formed most of the
time, so that the parser gets past its first check, then mutated at the byte or value level:
bit flips, truncation, duplication, splices, out-of-range fields, wrong types) and hands it to
the product's own entry point. An input the product rejects in its documented way (a counter it
keeps, e.g. a ``malformed`` count, or its rejection error, e.g. ScenarioError) is counted as
rejected; any other exception is a bug and is reported with the input that raised it (the run
stops at the first one: ``--keep-going`` collects them all).

Targets (``--target``; default all):

  fw-bundle    the firmware's ``Runtime.ingest`` (bundle unpacking, the drivers' fast paths,
               radio reassembly), then a control step; checked against ``messages.decode``
  host-tx      the host's ``Simulation.apply`` of a robot's tx bundle (bundle unpacking,
               ``messages.decode``, the radio module's reassembly), then sense/advance
  hub-text     the CAN hub's connection parser (socketcand text mode and the switch to shoal's
               binary mode) fed streams in random chunks; ``parse_send`` directly
  hub-binary   ``can_wire.unpack_tx`` / ``unpack_rx`` (both ends' record parsers), the hub's
               binary-mode stream and the shoal python-can interface's reader
  hub-socket   a real hub on a real TCP socket: a short stream per connection, then the hub must
               still answer a good client (slow: a few hundred inputs a second)
  scenario     ``validate_scenario`` of random TOML trees (built-in scenarios mutated) and
               ``load_scenario`` of random TOML text
  set          ``parse_set`` and ``load_scenario`` with random ``--set`` overrides

Bugs it found (fixed in the product, docs/reliability.md): see the ``## Fuzzing`` section.
"""
from __future__ import annotations

import argparse
import json
import random
import struct
import sys
import time
from typing import Callable

from bus import frames as bundles
from bus import messages as m
from bus.robot_link import NullLink as _NullLink   # a runtime driven directly (tests use the name)

from .fuzz_config import target_scenario, target_scenario_text, target_set
from .fuzz_core import _F32, FuzzBug, Outcome, _bug, _rand_data, mutate_bytes  # noqa: F401  (re-exported)
from .fuzz_hub import target_hub_binary, target_hub_socket, target_hub_text

# ------------------------------------------------------------------------------ frames a robot gets

_RX_IDS = ([m.ClockTick.CAN_ID, m.RabReading.CAN_ID, m.RadioRx.CAN_ID, m.PoseXY.CAN_ID,
            m.PoseTheta.CAN_ID, m.GoalReading.CAN_ID]
           + [m.PROXIMITY_BASE_ID + k for k in range(m.PROXIMITY_MAX_FRAMES)]
           + [m.odrive_id(node, cmd) for node in m.WHEEL_NODES for cmd in m.MOTOR_MESSAGES])
_ALL_IDS = sorted(set(_RX_IDS) | set(m.OWN_MESSAGES))


def _radio_rx_frames(rng: random.Random) -> list[tuple[int, bytes]]:
    """RADIO_RX fragments of one message (sometimes with a bad fragment byte)."""
    src = rng.choice((0, 1, 2, 3, 0xFFFF, rng.randrange(65536)))
    payload = _rand_data(rng, rng.randint(0, m.MAX_RADIO_PAYLOAD))
    seq = rng.randrange(4)
    frags = m.fragments(payload, m.RADIO_RX_CHUNK, seq)
    if rng.random() < 0.3:
        rng.shuffle(frags)
    if rng.random() < 0.3 and len(frags) > 1:
        del frags[rng.randrange(len(frags))]
    out = []
    for frag, part in frags:
        if rng.random() < 0.15:
            frag = rng.randrange(256)                       # any fragment byte, e.g. index >= count
        out.append((m.RadioRx.CAN_ID, struct.pack("<HB", src, frag) + part))
    return out


def _fw_frame(rng: random.Random) -> list[tuple[int, bytes]]:
    """One well-formed-ish frame (or a few) a robot's bus could carry."""
    kind = rng.randrange(10)
    if kind == 0:
        return [(m.ClockTick.CAN_ID, m.ClockTick.FMT.pack(rng.randrange(1 << 32), rng.randrange(1 << 32)))]
    if kind == 1:                                           # a RAB reading set
        count = rng.randint(0, 6)
        out = []
        for k in range(max(count, 1)):
            idx = k if rng.random() < 0.9 else rng.randrange(256)
            out.append((m.RabReading.CAN_ID, m.RabReading.FMT.pack(
                rng.choice((0, 1, 2, m.ANONYMOUS_ID, rng.randrange(65536))), rng.randrange(65536),
                rng.randint(-32768, 32767), idx, count if rng.random() < 0.9 else rng.randrange(256))))
        return out
    if kind == 2:
        return _radio_rx_frames(rng)
    if kind == 3:
        return [(m.PoseXY.CAN_ID, m.PoseXY.FMT.pack(rng.choice(_F32), rng.choice(_F32))),
                (m.PoseTheta.CAN_ID, m.PoseTheta.FMT.pack(rng.choice(_F32), rng.randrange(1 << 32)))]
    if kind == 4:
        count = rng.randint(0, 4)
        return [(m.GoalReading.CAN_ID, m.GoalReading.FMT.pack(rng.randrange(65536), rng.randint(-32768, 32767),
                                                              k, count, rng.randrange(65536)))
                for k in range(max(count, 1))]
    if kind == 5:
        k = rng.randrange(m.PROXIMITY_MAX_FRAMES)
        return [(m.PROXIMITY_BASE_ID + k, m.Proximity.FMT.pack(*(rng.randrange(65536) for _ in range(4))))]
    if kind == 6:
        node = rng.choice(m.WHEEL_NODES)
        return [(m.odrive_id(node, m.EncoderCount.CMD),
                 m.EncoderCount.FMT.pack(rng.randint(-2**31, 2**31 - 1), rng.randint(-2**31, 2**31 - 1))),
                (m.odrive_id(node, m.Heartbeat.CMD),
                 m.Heartbeat.FMT.pack(rng.randrange(1 << 32), rng.randrange(256), rng.randrange(256), rng.randrange(256)))]
    if kind == 7:                                           # any known id, any length
        return [(rng.choice(_ALL_IDS), _rand_data(rng))]
    if kind == 8:                                           # any 11-bit id
        return [(rng.randrange(0x800), _rand_data(rng))]
    return [(m.RunControl.CAN_ID, _rand_data(rng, rng.choice((1, 1, 0, 2))))]


def fw_bundle_input(rng: random.Random) -> bytes:
    frames: list[tuple[int, bytes]] = []
    for _ in range(rng.randint(0, 12)):
        frames += _fw_frame(rng)
    if rng.random() < 0.7:
        frames.append((m.ClockTick.CAN_ID, m.ClockTick.FMT.pack(rng.randrange(1000), rng.randrange(100000))))
    payload = bundles.pack(frames[:200])
    return mutate_bytes(rng, payload) if rng.random() < 0.5 else payload


# ------------------------------------------------------------------------------ targets

def _walk_reference(payload: bytes):
    """bus.frames' frame-by-frame walk: the fast path must give the same frames or reject."""
    try:
        return bundles._walk(payload)
    except m.MalformedFrame:
        return None


def target_fw_bundle(rng: random.Random, n: int, out: Outcome, keep_going: bool) -> None:
    from firmware_py.app import App, Command, Geometry
    from firmware_py.runtime import Runtime

    class Echo(App):
        """An app that reads everything the drivers decoded and answers with a radio payload."""
        name = "fuzz-echo"

        def step(self, obs):
            s = sum(nb.range_m + nb.bearing_rad + nb.id for nb in obs.neighbours)
            s += sum(obs.proximity_m) + sum(len(p) for _, p in obs.radio) + sum(g[0] for g in obs.goals)
            return Command(v_mps=s % 1.0, omega_rad_s=0.1, radio=bytes(obs.radio[-1][1]) if obs.radio else None)

    geometry = Geometry()
    rt = Runtime(0, _NullLink(), Echo(0, 4, {}, geometry, random.Random(0)), geometry, proximity_beams=rng.choice((0, 5, 8, 13)))
    malformed = incomplete = 0
    for k in range(n):
        payload = fw_bundle_input(rng)
        out.inputs += 1
        before = rt.malformed
        try:
            ref = _walk_reference(payload)
            try:
                got = bundles.unpack(payload)
            except m.MalformedFrame:
                got = None
            if got != ref:
                raise AssertionError(f"frames.unpack's fast path gives {got!r}, the walk {ref!r}")
            rt.ingest(payload)
            if rt.clock.fresh:
                rt.clock.fresh = False
                rt.step(rt.clock.tick, rt.clock.t_s)
        except Exception as exc:  # noqa: BLE001 - a fuzzer's catch-all: this is what it looks for
            _bug(out, exc, payload, keep_going)
        if rt.malformed != before:
            out.rejected += 1
        if k % 5000 == 4999:       # a fresh runtime now and then: states from the start again
            malformed, incomplete = malformed + rt.malformed, incomplete + rt.radio._rx.incomplete
            rt = Runtime(0, _NullLink(), Echo(0, 4, {}, geometry, random.Random(k)), geometry,
                         proximity_beams=rng.choice((0, 5, 8, 13)))
    out.counters.update(malformed_frames=malformed + rt.malformed,
                        radio_incomplete=incomplete + rt.radio._rx.incomplete)


def _tx_frame(rng: random.Random) -> list[tuple[int, bytes]]:
    """Frames a robot sends: set-points, arming, radio fragments, telemetry, TICK_DONE."""
    kind = rng.randrange(7)
    node = rng.choice(m.WHEEL_NODES + (0, 3, 31))
    if kind == 0:
        return [(m.odrive_id(node, m.SetInputVel.CMD), m.SetInputVel.FMT.pack(rng.choice(_F32), rng.choice(_F32)))]
    if kind == 1:
        cls = rng.choice(list(m.MOTOR_MESSAGES.values()))
        return [(m.odrive_id(node, cls.CMD), _rand_data(rng, cls.FMT.size if rng.random() < 0.8 else None))]
    if kind == 2:                                           # a radio broadcast, fragmented
        payload = _rand_data(rng, rng.randint(0, 60))
        seq = rng.randrange(4)
        chunk = m.RADIO_TX_CHUNK
        parts = [payload[i:i + chunk] for i in range(0, len(payload), chunk)] or [b""]
        out = []
        for k, part in enumerate(parts[:8]):
            frag = m.radio_frag(seq, k, min(len(parts), 8))
            if rng.random() < 0.15:
                frag = rng.randrange(256)
            out.append((m.RadioTx.CAN_ID, bytes((frag,)) + part))
        return out
    if kind == 3:
        return [(m.Telemetry.CAN_ID, _rand_data(rng, m.Telemetry.FMT.size if rng.random() < 0.8 else None))]
    if kind == 4:
        return [(rng.choice(_ALL_IDS), _rand_data(rng))]
    if kind == 5:
        return [(m.FwHello.CAN_ID, _rand_data(rng))]
    return [(m.TickDone.CAN_ID, m.TickDone.FMT.pack(rng.randrange(4), rng.randrange(65536), rng.randrange(65536)))]


def target_host_tx(rng: random.Random, n: int, out: Outcome, keep_going: bool) -> None:
    from tools.launcher import build_simulator
    from tools.scenario import load_scenario
    sc = load_scenario("polygon", ["run.robots=4", "sensors.pose.enabled=true"])
    sim = build_simulator(sc)
    sim.set_telemetry(2)
    tick = malformed = stale = 0
    for k in range(n):
        frames: list[tuple[int, bytes]] = []
        for _ in range(rng.randint(0, 8)):
            frames += _tx_frame(rng)
        if rng.random() < 0.8:
            frames.append((m.TickDone.CAN_ID, m.TickDone.FMT.pack(tick, 0, 0)))
        payload = bundles.pack(frames[:200])
        if rng.random() < 0.5:
            payload = mutate_bytes(rng, payload)
        out.inputs += 1
        before = sim.counters.malformed
        try:
            sim.apply(rng.randrange(sim.n), payload, expect_tick=tick if rng.random() < 0.5 else None)
            if k % 4 == 3:
                sim.sense(tick)
                sim.advance(0.1)
                tick += 1
        except Exception as exc:  # noqa: BLE001
            _bug(out, exc, payload, keep_going)
        if sim.counters.malformed != before:
            out.rejected += 1
        if k % 2000 == 1999 or k == n - 1:      # the robots drive off or wedge; start over
            malformed, stale = malformed + sim.counters.malformed, stale + sim.counters.stale
            sim = build_simulator(sc)
            sim.set_telemetry(2)
    out.counters.update(malformed_frames=malformed, stale_bundles=stale)


# ------------------------------------------------------------------------------ driver

TARGETS: dict[str, tuple[Callable, float]] = {        # name -> (function, share of --n for it)
    "fw-bundle": (target_fw_bundle, 1.0),
    "host-tx": (target_host_tx, 1.0),
    "hub-text": (target_hub_text, 1.0),
    "hub-binary": (target_hub_binary, 1.0),
    "hub-socket": (target_hub_socket, 0.01),          # a real socket each: 1 % of --n
    "scenario": (target_scenario, 1.0),
    "scenario-text": (target_scenario_text, 0.1),     # a file write each: 10 % of --n
    "set": (target_set, 1.0),
}


def run_target(name: str, n: int, seed: int, keep_going: bool = False) -> Outcome:
    fn, share = TARGETS[name]
    out = Outcome(name)
    rng = random.Random(f"{seed}:{name}")
    t0 = time.perf_counter()
    try:
        fn(rng, max(1, int(n * share)), out, keep_going)
    except FuzzBug:
        pass
    out.seconds = time.perf_counter() - t0
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.fuzz", description=__doc__.split("\n\n")[0])
    p.add_argument("--target", action="append", choices=list(TARGETS), help="(repeatable; default all)")
    p.add_argument("--n", type=int, default=100_000, help="inputs per target (hub-socket: 1 %%, scenario-text: 10 %%)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--keep-going", action="store_true", help="collect every bug instead of stopping at the first")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = p.parse_args(argv)
    if args.n < 1:
        p.error("--n must be >= 1")
    results = []
    for name in args.target or list(TARGETS):
        o = run_target(name, args.n, args.seed, args.keep_going)
        results.append(o)
        if not args.json:
            print(f"{o.target:<14} {o.inputs:>8} inputs  {o.rejected:>8} rejected  {o.seconds:7.1f} s  "
                  f"{len(o.bugs)} bug(s)  {json.dumps(o.counters)}", flush=True)
            for b in o.bugs[:5]:
                print(f"    BUG {b['error']}\n        at {b['where']}\n        input {b['input']}", flush=True)
    if args.json:
        print(json.dumps([o.__dict__ for o in results], indent=1))
    return 1 if any(o.bugs for o in results) else 0


if __name__ == "__main__":
    sys.exit(main())
