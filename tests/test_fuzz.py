"""A short slice of the fuzz run (tools/fuzz.py; the full run's figures are in docs/reliability.md)
and regressions for the bugs it found."""
from __future__ import annotations

import struct

import pytest

from bus import frames as bundles
from bus import messages as m
from tools import fuzz

# inputs per target in the slice (a few seconds in all); hub-socket and scenario-text take their
# share of --n (1 % and 10 %)
SLICE = {"fw-bundle": 2000, "host-tx": 600, "hub-text": 1500, "hub-binary": 1500, "hub-socket": 2000,
         "scenario": 600, "scenario-text": 1000, "set": 300}


@pytest.mark.parametrize("target", sorted(fuzz.TARGETS))
def test_fuzz_slice_finds_no_unhandled_exception(target):
    out = fuzz.run_target(target, SLICE[target], seed=12345, keep_going=True)
    assert out.bugs == []
    # the generators reach both sides of the parser: some inputs are rejected, some are not
    assert 0 < out.rejected < out.inputs, (out.rejected, out.inputs)


def test_fuzz_is_seeded():
    a = fuzz.run_target("fw-bundle", 300, seed=3)
    b = fuzz.run_target("fw-bundle", 300, seed=3)
    assert (a.rejected, a.counters) == (b.rejected, b.counters)


def _rx(src: int, frag: int, part: bytes = b"ab") -> tuple[int, bytes]:
    return m.RadioRx.CAN_ID, struct.pack("<HB", src, frag) + part


def test_firmware_counts_a_radio_fragment_past_its_count_and_goes_on():
    from firmware_py.app import Geometry
    from firmware_py.runtime import Runtime
    rt = Runtime(0, fuzz._NullLink(), None, Geometry())     # ingest only: no app needed
    bad = m.radio_frag(0, 5, 2)                               # fragment 5 of 2 (was IndexError)
    single_bad = m.radio_frag(0, 3, 1)                        # fragment 3 of 1
    good = m.fragments(b"0123456789", m.RADIO_RX_CHUNK, 1)
    rt.ingest(bundles.pack([_rx(1, bad), _rx(1, single_bad)] + [_rx(1, f, p) for f, p in good]))
    assert rt.malformed == 2
    assert rt.radio.take() == [(1, b"0123456789")]


def test_reassembler_rejects_a_fragment_past_its_count():
    r = m.Reassembler()
    with pytest.raises(m.MalformedFrame):
        r.feed(0, m.radio_frag(0, 7, 3), b"x")
    assert r.feed(0, m.radio_frag(0, 0, 1), b"x") == b"x"


def _sim():
    from tools.launcher import build_simulator
    from tools.scenario import load_scenario
    return build_simulator(load_scenario("polygon", ["run.robots=3"]))


def test_host_drops_a_radio_packet_longer_than_the_radio_carries():
    """8 RADIO_TX fragments of 7 bytes reassemble to 56 bytes; the radio module carries 40: the
    host counted nothing and raised ValueError when it fragmented the delivery for RADIO_RX."""
    sim = _sim()
    frames = [(m.RadioTx.CAN_ID, bytes((m.radio_frag(0, k, 8),)) + bytes(7)) for k in range(8)]
    frames.append((m.RadioTx.CAN_ID, bytes((m.radio_frag(1, 6, 2),)) + b"x"))   # index past count
    sim.apply(0, bundles.pack(frames + [(m.TickDone.CAN_ID, m.TickDone.FMT.pack(0, 0, 0))]))
    assert sim.counters.malformed == 2 and sim.counters.radio_broadcasts == 0
    sim.sense(0)                                                # nothing to deliver, nothing raised
    ok = [(m.RadioTx.CAN_ID, bytes((f,)) + p) for f, p in m.fragments(bytes(40), m.RADIO_TX_CHUNK, 2)]
    sim.apply(0, bundles.pack(ok))
    assert sim.counters.radio_broadcasts == 1
    sim.sense(1)


def test_a_scenario_file_that_is_not_utf8_is_a_scenario_error(tmp_path):
    from tools.scenario import ScenarioError, load_scenario
    p = tmp_path / "bad.toml"
    p.write_bytes(b'name = "x\xff"\n')
    with pytest.raises(ScenarioError, match="not UTF-8"):
        load_scenario(str(p))
