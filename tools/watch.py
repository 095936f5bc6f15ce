"""Watching a run: the recorder (run.mcap), the live view (--live) and replay.html, as the
launcher's one ``on_tick`` observer and one step after the results are written.

  watch = Watch(sc, sim, record="default", live_port=None)   # before the run
  run_scenario(..., on_tick=watch.on_tick)
  watch.finish(out_dir, sc, sim, result, series)            # after write_results
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .recorder import MCAP_NAME, Recorder
from .replay import REPLAY_NAME, build_payload, unique_links, write_replay
from .run_channels import SceneInfo

# The series the replay page draws under the arena, first found first.
REPLAY_METRICS = ("formation error E_D", "lattice quality", "orientation error E_O", "obstacle density E_A",
                  "estimation error [m]")


class Watch:
    def __init__(self, sc, sim, *, record: str = "default", live_port: int | None = None,
                 telemetry_names: tuple[str, ...] = (), log=print) -> None:
        self.record = record
        can_channels = tuple(f"robot{i}" for i in range(sc.run.robots)) if sc.run.bus == "can" else ()
        self.info = SceneInfo.of(sc, sim, telemetry_names, can_channels if record != "off" else ())
        self.recorder = Recorder(record) if record != "off" else None
        if self.recorder is not None:
            self.recorder.attach(sim)
        self.live = None
        self.live_url = None
        self.tick_s = 0.0                  # wall time spent in on_tick (the recording's cost)
        self.finish_s = 0.0                # wall time of finish (encoding, compression, replay)
        if live_port is not None:
            from .live import LiveView
            from .results import formation_of
            form = formation_of(sc)
            try:
                self.live = LiveView(self.info, live_port, name=f"shoal {sc.name}",
                                     formation=(form[0], form[1]) if form is not None else None)
            except Exception as exc:  # noqa: BLE001 - foxglove's bind error: bad input, before anything started
                raise ValueError(f"--live {live_port}: cannot serve on 127.0.0.1:{live_port} ({exc}); "
                                 f"try another port or --live 0") from exc
            self.live_url = self.live.url
            log(f"live view: {self.live.url} (Foxglove: Open connection -> Foxglove WebSocket; loopback only)")

    def on_tick(self, tick: int, sim) -> None:
        t0 = time.perf_counter()
        s = self.recorder.on_tick(tick, sim) if self.recorder is not None else None
        if self.live is not None:
            self.live.on_tick(tick, sim, s)
        self.tick_s += time.perf_counter() - t0

    def report(self) -> dict:
        """metrics.json's "recording": the level and what watching cost (wall seconds)."""
        return {"level": self.record, "tick_s": self.tick_s, "finish_s": self.finish_s,
                "live": self.live_url}

    def stop_live(self) -> None:
        if self.live is not None:
            self.live.stop()
            self.live = None

    def finish(self, out_dir: Path, sc, sim, result, series: dict, metrics: dict | None = None,
               can_dir: Path | None = None) -> dict[str, Path]:
        """Write run.mcap (unless recording is off) and replay.html; returns their paths."""
        from .results import E_D_SERIES, SERIES_COLUMNS, goal_tracks, obstacle_tracks
        from .plots import view_box
        t0 = time.perf_counter()
        self.stop_live()
        out: dict[str, Path] = {}
        t, poses = result.t, result.poses
        dt = 1.0 / sc.run.control_hz
        if self.recorder is not None and len(t):
            frames = []
            if can_dir is not None:
                from .can_capture import read_captures
                frames = read_captures(can_dir, list(self.info.can_channels), dt)
            tel = result.extra.get("telemetry") if self.info.telemetry_names else None
            meta = {"scenario": sc.name, "robots": sc.run.robots, "seed": sc.run.seed, "clock": sc.run.clock,
                    "bus": sc.run.bus, "app": sc.app.name, "record": self.record,
                    "trajectory_sha256": (metrics or {}).get("trajectory_sha256", "")}
            out["mcap"] = self.recorder.write(
                out_dir / MCAP_NAME, self.info, sim, t, poses, dt,
                {SERIES_COLUMNS.get(k, k): v for k, v in series.items()}, tel, frames, meta)
        if len(t):
            goals = goal_tracks(sim, t)
            links = None
            if self.recorder is not None:
                by_tick = {s.tick: unique_links(s.rab_counts, s.rab_ids) for s in self.recorder.samples}
                empty = np.zeros((0, 2), np.int64)
                links = [by_tick.get(k, empty) for k in range(len(t))]
            arena = None if sc.world.arena in (None, "none") else tuple(sc.world.arena)
            metric = next((k for k in REPLAY_METRICS if k in series), None)
            faults = sorted(sim.faults.events, key=lambda e: e["t_s"]) if sim.faults is not None else []
            payload = build_payload(
                t, poses, title=f"{sc.name}: {sc.run.robots} robots, {sc.app.name}",
                body_radius_m=sim.spec.body_radius_m, view=view_box(poses, arena, sim.spec.body_radius_m, goals),
                arena=arena, obstacles=self.info.obstacles, offsets=obstacle_tracks(sim.world, t), goals=goals,
                links=links, series={k: series[k] for k in REPLAY_METRICS if k in series}, metric=metric,
                faults=faults, threshold=0.05 if metric == E_D_SERIES else None)
            out["replay"] = write_replay(out_dir / REPLAY_NAME, payload)
        self.finish_s = time.perf_counter() - t0
        return out
