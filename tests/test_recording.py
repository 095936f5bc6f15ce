"""run.mcap, read back with the standard MCAP reader (mcap, mcap-protobuf-support), of real runs:
channels and schemas, one pose per robot per snapshot equal to trajectory.npz, message counts
equal to the run's own counters, the same content for the same seed, and recording that changes
nothing about the run (same trajectory hash with it on, full or off)."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tools.recorder import drops_by_tick, watchdog_trips

ROOT = Path(__file__).resolve().parents[1]
mcap_reader = pytest.importorskip("mcap.reader", reason="the test extra 'mcap' is not installed")
mcap_protobuf = pytest.importorskip("mcap_protobuf.decoder", reason="the test extra 'mcap-protobuf-support' is not installed")

# A 3-robot polygon, 4 s: lossy radio (drops of every kind the channel logs), a motor fault and a
# localisation sensor (rf-polygon does not use it; its readings are recorded all the same).
RUN_ARGS = ["polygon", "--robots", "3", "--duration", "4", "--seed", "3", "--loss", "0.3", "--quiet",
            "--set", "sensors.pose.enabled=true", "--set", "sensors.pose.position_noise_m=0.01",
            "--set", "faults.events=[{kind='motor', at_s=1.0, until_s=2.5, mode='stuck', wheel='left', robots=[1]}]"]


def shoal_run(out: Path, *extra: str) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "-m", "tools.cli", "run", *RUN_ARGS, "--out", str(out), *extra],
                       capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return r


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("rec")
    out = {}
    for name, extra in (("default", ()), ("full", ("--record", "full")), ("off", ("--no-record",))):
        r = shoal_run(base / name, *extra)
        out[name] = (base / name, r)
    return out


def read(path: Path):
    """(summary, [(topic, log_time, decoded)]) with protobuf decoded and JSON parsed."""
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f, decoder_factories=[mcap_protobuf.DecoderFactory()])
        summary = reader.get_summary()
        msgs = []
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.message_encoding == "json":
                msgs.append((channel.topic, message.log_time, json.loads(message.data)))
            else:
                msgs.append((channel.topic, message.log_time, message.data))
    return summary, msgs


def decoded(path: Path, topic: str):
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f, decoder_factories=[mcap_protobuf.DecoderFactory()])
        return [(m.log_time, d) for _, _, m, d in reader.iter_decoded_messages(topics=[topic])]


def by_topic(msgs, topic):
    return [(t, m) for top, t, m in msgs if top == topic]


def test_channels_and_schemas(runs):
    out, _ = runs["default"]
    summary, _ = read(out / "run.mcap")
    got = {c.topic: (c.message_encoding, summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding)
           for c in summary.channels.values()}
    assert got == {
        "/scene": ("protobuf", "foxglove.SceneUpdate", "protobuf"),
        "/tf": ("protobuf", "foxglove.FrameTransforms", "protobuf"),
        "/sensing/rab": ("protobuf", "foxglove.SceneUpdate", "protobuf"),
        "/sensing/proximity": ("protobuf", "foxglove.SceneUpdate", "protobuf"),
        "/radio": ("protobuf", "foxglove.SceneUpdate", "protobuf"),
        "/radio/copies": ("json", "shoal.RadioCopies", "jsonschema"),
        "/motors": ("json", "shoal.Motors", "jsonschema"),
        "/faults": ("protobuf", "foxglove.Log", "protobuf"),
        "/metrics": ("json", "shoal.Metrics", "jsonschema"),
        "/sensing/localisation": ("protobuf", "foxglove.PosesInFrame", "protobuf"),
    }
    for c in summary.channels.values():
        assert summary.schemas[c.schema_id].data, c.topic         # self-describing: the schema is in the file
    meta = {}
    with open(out / "run.mcap", "rb") as f:
        for m in mcap_reader.make_reader(f).iter_metadata():
            meta[m.name] = m.metadata
    metrics = json.loads((out / "metrics.json").read_text())
    assert meta["shoal"]["trajectory_sha256"] == metrics["trajectory_sha256"]


def test_one_pose_per_robot_per_snapshot_equal_to_trajectory(runs):
    out, _ = runs["default"]
    traj = np.load(out / "trajectory.npz")
    t, poses = traj["t"], traj["poses"]
    tf = decoded(out / "run.mcap", "/tf")
    assert [lt for lt, _ in tf] == [int(round(x * 1e9)) for x in t]          # log time = sim time
    for k, (_, msg) in enumerate(tf):
        robots = {tr.child_frame_id: tr for tr in msg.transforms if tr.child_frame_id.startswith("robot")}
        assert sorted(robots) == [f"robot{i}" for i in range(poses.shape[1])]
        for i in range(poses.shape[1]):
            tr = robots[f"robot{i}"]
            assert tr.parent_frame_id == "world"
            assert (tr.translation.x, tr.translation.y) == (poses[k, i, 0], poses[k, i, 1])   # bit for bit
            heading = 2.0 * math.atan2(tr.rotation.z, tr.rotation.w)
            assert math.remainder(heading - poses[k, i, 2], 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


def test_localisation_readings_are_the_noisy_poses(runs):
    out, _ = runs["default"]
    poses = np.load(out / "trajectory.npz")["poses"]
    loc = decoded(out / "run.mcap", "/sensing/localisation")
    assert len(loc) == len(poses) - 1                       # one a control tick
    for k, (_, msg) in enumerate(loc):
        got = np.array([(p.position.x, p.position.y) for p in msg.poses])
        assert got.shape == (3, 2) and msg.frame_id == "world"
        err = np.hypot(*(got - poses[k, :, :2]).T)
        assert (err < 0.08).all() and (err > 0).any()       # 1 cm noise: near, not equal


def test_counts_match_the_runs_counters(runs):
    out, _ = runs["default"]
    metrics = json.loads((out / "metrics.json").read_text())
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    _, msgs = read(out / "run.mcap")
    ticks = len(np.load(out / "trajectory.npz")["t"]) - 1
    copies = by_topic(msgs, "/radio/copies")
    assert len(copies) == ticks
    radio = metrics["links"]["radio"]
    assert radio["dropped"] > 0                                     # the test means something
    assert sum(m["delivered"] for _, m in copies) == radio["delivered"]
    assert sum(len(m["delivered_src"]) for _, m in copies) == radio["delivered"]
    assert sum(m["dropped"] for _, m in copies) == radio["dropped"]
    causes: dict[str, int] = {}
    for _, m in copies:
        for c in m["dropped_cause"]:
            causes[c] = causes.get(c, 0) + 1
    assert causes == radio["dropped_by_cause"]
    for _, m in copies:
        assert all(s != d for s, d in zip(m["delivered_src"], m["delivered_dst"]))
    assert len(by_topic(msgs, "/motors")) == ticks
    assert len(by_topic(msgs, "/sensing/rab")) == ticks
    assert len(by_topic(msgs, "/metrics")) == ticks + 1
    faults = decoded(out / "run.mcap", "/faults")
    assert len(faults) == len(events) == 2
    assert [lt for lt, _ in faults] == [int(round(e["t_s"] * 1e9)) for e in events]
    assert "motor start" in faults[0][1].message and "motor end" in faults[1][1].message


def test_full_adds_every_reading_and_same_seed_same_content(runs):
    (d_out, _), (f_out, _) = runs["default"], runs["full"]
    _, d = read(d_out / "run.mcap")
    _, f = read(f_out / "run.mcap")
    assert {top for top, _, _ in f} - {top for top, _, _ in d} == {"/sensing/rab/readings"}
    same = lambda msgs: [m for m in msgs if m[0] not in ("/sensing/proximity", "/sensing/rab/readings")]  # noqa: E731
    assert same(d) == same(f)                          # two runs, same seed: the same messages
    links = decoded(f_out / "run.mcap", "/sensing/rab")
    clouds = decoded(f_out / "run.mcap", "/sensing/rab/readings")
    assert len(links) == len(clouds)
    for (_, su), (_, pc) in zip(links, clouds):
        pairs = len(su.entities[0].lines[0].indices) // 2 if su.entities[0].lines else 0
        assert len(pc.data) == pairs * pc.point_stride
        assert [fl.name for fl in pc.fields][:2] == ["x", "y"]


def test_recording_leaves_the_run_alone(runs):
    hashes = {name: json.loads((out / "metrics.json").read_text())["trajectory_sha256"] for name, (out, _) in runs.items()}
    assert len(set(hashes.values())) == 1, hashes
    off, _ = runs["off"]
    assert not (off / "run.mcap").exists() and (off / "replay.html").exists()
    out, r = runs["default"]
    assert "run.mcap (open in Foxglove)" in r.stdout and "zenoh router tcp/127.0.0.1:" in r.stdout
    assert "Ignoring" not in r.stderr and "Warning" not in r.stderr      # no library warning leaks


def test_drops_are_grouped_by_the_tick_they_were_sent_at():
    log = [(0.1, 2, np.array([0, 1]), "random"), (0.1, 0, np.array([2]), "burst"), (0.3, 1, np.array([0]), "range")]
    assert drops_by_tick(log, 0.1) == {1: [(2, 0, "random"), (2, 1, "random"), (0, 2, "burst")], 3: [(1, 0, "range")]}


def test_watchdog_trips_are_the_bits_that_came_on():
    bit = 0x01000000
    prev = np.array([[0, bit], [0, 0]])
    now = np.array([[bit, bit], [0, bit | 1]])
    assert watchdog_trips(prev, now) == [(0, 0), (1, 1)]
    assert watchdog_trips(None, now) == [(0, 0), (0, 1), (1, 1)]


def test_can_run_records_every_frame_raw_and_decoded(tmp_path):
    """A CAN run: every frame of every robot's channel in /can/robotK (hub's own count), raw and
    decoded with bus/shoal.dbc, at the sim time of its tick; the captures it was read from are
    not left behind unless --record-can asked for them."""
    out = tmp_path / "can"
    r = subprocess.run([sys.executable, "-m", "tools.cli", "run", "polygon", "--robots", "2", "--duration", "2",
                        "--bus", "can", "--quiet", "--out", str(out)], capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "CAN hub socketcand 127.0.0.1:" in r.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    _, msgs = read(out / "run.mcap")
    for ch in ("robot0", "robot1"):
        frames = by_topic(msgs, f"/can/{ch}")
        assert len(frames) == metrics["can"][ch]["frames"] > 0
        names = {m["name"] for _, m in frames}
        assert {"CLOCK_TICK", "TICK_DONE", "Axis1_Set_Input_Vel", "Axis2_Set_Input_Vel"} <= names
        for t_ns, m in frames:
            assert t_ns == int(round(m["t_s"] * 1e9)) and m["t_s"] == pytest.approx(m["tick"] * 0.1)
            if m["name"] == "CLOCK_TICK":
                assert m["signals"]["Tick"] == m["tick"] and bytes.fromhex(m["data"])[:4] == m["tick"].to_bytes(4, "little")
    assert not (out / "can").exists()
