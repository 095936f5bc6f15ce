"""run.mcap: what every tick of a run showed, recorded cheaply and written at the end.

The host calls ``Recorder.on_tick(tick, sim)`` after each control tick's bundles are out. It only
copies a few arrays (``TickSample``: poses, who sensed whom, proximity, radio deliveries,
wheel set-points and velocities; about 10-20 us a tick at 8 robots), so the lockstep is not
slowed; the messages are built and compressed by ``write_mcap`` after the run, through
foxglove-sdk's MCAP writer (zstd chunks). Poses come from the host's snapshots (the same
arrays as trajectory.npz), faults from the simulator's event list, metric series and telemetry
from the results, CAN frames from the hub's candump captures (``tools.can_capture``).

Levels: "default" (every channel of ``run_channels`` except the per-reading point cloud),
"full" (adds every range-and-bearing reading and every proximity beam), "off" (none).
The recording never touches the simulator's state or random draws: trajectories and
``trajectory_sha256`` are the same with it on or off.
"""
from __future__ import annotations

from dataclasses import dataclass
from itertools import chain
from operator import itemgetter
from pathlib import Path
from typing import Sequence

import numpy as np

from .run_channels import RunChannels, SceneInfo, ns

RECORD_LEVELS = ("off", "default", "full")
MCAP_NAME = "run.mcap"
_first = itemgetter(0)
WATCHDOG_BIT = 0x01000000          # hostsim.motors.ERROR_WATCHDOG_TIMER_EXPIRED (not imported: tools read it)


@dataclass
class TickSample:
    """One control tick as the devices reported it (copies; shapes over N robots)."""
    tick: int
    t_s: float
    poses: np.ndarray              # (N, 3) true poses [x m, y m, theta rad]
    rab_counts: np.ndarray         # (N,) readings per robot
    rab_ids: np.ndarray            # (R,) true id of each sensed neighbour, robot by robot
    rab_ranges_m: np.ndarray | None      # (R,) full level only
    rab_bearings_rad: np.ndarray | None  # (R,) full level only
    proximity_m: np.ndarray        # (N, beams)
    pose: np.ndarray | None        # (N, 3) localisation readings, None when not fitted
    radio_counts: list[int]        # (N,) copies delivered to each robot
    radio_srcs: list[int]          # (D,) their senders, receiver by receiver
    setpoint_rad_s: np.ndarray     # (N, 2) left, right
    velocity_rad_s: np.ndarray     # (N, 2)
    axis_error: np.ndarray         # (N, 2) ODrive error bits
    telemetry: np.ndarray          # (N, C)


def sample(tick: int, sim, full: bool = False) -> TickSample:
    """Copy what ``sim.last`` and the motors hold right now (the cheapest copies: this runs on
    the host's hot path; conversions wait for the encoder)."""
    last = sim.last
    radio = last.radio
    mot = sim.motors
    return TickSample(
        tick, sim.t_s, sim.poses.copy(), last.rab_counts.copy(), last.rab_ids.copy(),
        last.rab_ranges_m.copy() if full else None, last.rab_bearings_rad.copy() if full else None,
        last.proximity_m.copy(), None if last.pose is None else last.pose.copy(),
        list(map(len, radio)), list(map(_first, chain.from_iterable(radio))),
        mot.setpoint_rad_s.copy(), mot.velocity_rad_s.copy(), mot.axis_error.copy(), sim.telemetry.copy())


def watchdog_trips(prev: np.ndarray | None, now: np.ndarray) -> list[tuple[int, int]]:
    """(robot, wheel) whose watchdog bit came on between two axis_error samples."""
    on = (now & WATCHDOG_BIT) != 0
    if prev is not None:
        on &= (prev & WATCHDOG_BIT) == 0
    return [tuple(x) for x in np.argwhere(on).tolist()]


def drops_by_tick(drop_log: Sequence, control_dt_s: float) -> dict[int, list[tuple[int, int, str]]]:
    """RadioChannel.drop_log entries (t_s, src, dsts, cause) -> {tick: [(src, dst, cause)]}, by
    the tick they were sent at, in the order the channel dropped them."""
    out: dict[int, list] = {}
    for t_s, src, dsts, cause in drop_log:
        k = int(round(t_s / control_dt_s))
        out.setdefault(k, []).extend((int(src), int(d), cause) for d in np.asarray(dsts).tolist())
    return out


class Recorder:
    """Buffers a TickSample per control tick (``on_tick``) and writes run.mcap (``write``)."""

    def __init__(self, level: str = "default") -> None:
        if level not in RECORD_LEVELS:
            raise ValueError(f"record level must be one of {RECORD_LEVELS}, got {level!r}")
        self.level = level
        self.full = level == "full"
        self.samples: list[TickSample] = []
        self._sim = None

    def attach(self, sim) -> None:
        """Start collecting the radio's dropped copies (before the first tick)."""
        self._sim = sim
        if sim.radio.drop_log is None:
            sim.radio.drop_log = []

    def on_tick(self, tick: int, sim) -> TickSample:
        s = sample(tick, sim, self.full)
        self.samples.append(s)
        return s

    def write(self, path: Path, info: SceneInfo, sim, t: np.ndarray, poses: np.ndarray, control_dt_s: float,
              series: dict[str, np.ndarray] | None = None, telemetry: np.ndarray | None = None,
              can_frames: Sequence[dict] = (), metadata: dict[str, str] | None = None) -> Path:
        """Write every buffered tick, the snapshots (t (T,), poses (T, N, 3)), the faults, the
        series (name -> (T,)), telemetry (T, N, C) and the CAN frames ({"t_s", ...}) to ``path``."""
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions
        ctx = foxglove.Context()
        opts = MCAPWriteOptions(compression=MCAPCompression.Zstd, compression_threads=0,
                                chunk_size=4 * 1024 * 1024)
        writer = foxglove.open_mcap(str(path), allow_overwrite=True, context=ctx, writer_options=opts)
        try:
            ch = RunChannels(ctx, info, full=self.full)
            if metadata:
                writer.write_metadata("shoal", {k: str(v) for k, v in metadata.items()})
            self._write_all(ch, info, sim, t, poses, control_dt_s, series or {}, telemetry, can_frames)
        finally:
            writer.close()
        return path

    def _write_all(self, ch: RunChannels, info: SceneInfo, sim, t, poses, control_dt_s, series, telemetry,
                   can_frames) -> None:
        ch.log_static(0)
        drops = drops_by_tick(sim.radio.drop_log or (), control_dt_s)
        faults = sorted(sim.faults.events, key=lambda e: e["t_s"]) if sim.faults is not None else []
        can = sorted(can_frames, key=lambda f: f["t_s"])
        fi = ci = 0
        samples = {s.tick: s for s in self.samples}
        prev_err = None
        moving = bool(np.any(info.moving))
        for k, t_s in enumerate(np.asarray(t, dtype=np.float64).tolist()):
            t_ns = ns(t_s)
            while fi < len(faults) and faults[fi]["t_s"] <= t_s + 1e-9:
                ch.log_fault(faults[fi])
                fi += 1
            offsets = sim.world.offsets(t_s) if moving else None
            goals = sim.goal_positions(t_s) if info.moving_goals else None
            ch.log_tf(t_ns, poses[k], offsets, goals)
            if series:
                ch.log_metrics(t_ns, t_s, {name: float(v[k]) for name, v in series.items()})
            if telemetry is not None and telemetry.shape[-1] and k < len(telemetry):
                ch.log_telemetry(t_ns, t_s, telemetry[k])
            s = samples.get(k)
            if s is not None:
                ch.log_tick(s, drops.get(k, ()))
                for robot, wheel in watchdog_trips(prev_err, s.axis_error):
                    ch.log_watchdog(t_ns, robot, wheel)
                prev_err = s.axis_error
            while ci < len(can) and can[ci]["t_s"] <= t_s + 1e-9:
                ch.log_can(ns(can[ci]["t_s"]), can[ci])
                ci += 1
        for ev in faults[fi:]:
            ch.log_fault(ev)
        for fr in can[ci:]:
            ch.log_can(ns(fr["t_s"]), fr)
