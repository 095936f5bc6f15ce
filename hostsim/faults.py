"""Device faults on a schedule, in the small vocabulary of PX4's failure injection.

An event is a plain dict (validated by the scenario loader) active from ``at_s`` until ``until_s``
(the end of the run when absent), on ``robots`` (all when absent):

  kind = "motor"    wheel = "left"|"right"|"both", mode = "stuck" (wheel locked) | "dead"
                    (controller silent and unpowered) | "gain" (gain = achieved/commanded)
  kind = "encoder"  wheel, mode = "freeze" (count stops changing) | "drift" (drift_counts_per_s)
  kind = "rab"      mode = "noisy" (extra range_noise_m, bearing_noise_rad) | "blind" (no
                    readings with bearing in sector_rad = [from, to], CCW) | "stale" (readings
                    latency_s old)
  kind = "partition" group = [...] and versus = [...] (default: everybody else) cannot hear each other
  kind = "blackout" robots hear nobody and nobody hears them
  kind = "host"     mode = "stall": the host simulator loses stall_ms of wall time at every
                    control tick (a CPU hog on the host); in lockstep only the wall clock
                    notices, in real time the host falls behind and the run says so

Radio partitions and blackouts are handed to the radio channel up front (they are windows in
sim time); device faults switch at the first control tick at or after their times. Every switch
is appended to ``events`` (and so to the results folder's events.jsonl).
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from .radio import Partition

WHEELS = {"left": (0,), "right": (1,), "both": (0, 1)}
DEVICE_KINDS = ("motor", "encoder", "rab", "host")
RADIO_KINDS = ("partition", "blackout")
STREAM_FAULTS = 7


def radio_partitions(events: list[dict], n: int) -> list[Partition]:
    out = []
    for ev in events:
        t1, t2 = ev["at_s"], ev.get("until_s", math.inf)
        if ev["kind"] == "partition":
            group = frozenset(ev["group"])
            versus = frozenset(ev["versus"]) if "versus" in ev else None
            out.append(Partition(t1, t2, group, versus))
        elif ev["kind"] == "blackout":
            out.append(Partition.blackout(t1, t2, frozenset(ev.get("robots", range(n)))))
    return out


class FaultPlan:
    """Applies the scheduled device faults to a Simulator as sim time passes."""

    def __init__(self, events: list[dict], n: int, seed: int, control_dt_s: float) -> None:
        self.n = n
        self.pending = sorted((ev for ev in events if ev["kind"] in DEVICE_KINDS), key=lambda e: e["at_s"])
        self.active: list[dict] = []
        self.events: list[dict] = [
            {"t_s": ev["at_s"], "event": "scheduled", **ev} for ev in events if ev["kind"] in RADIO_KINDS]
        self.rngs = [np.random.default_rng([seed, i, STREAM_FAULTS]) for i in range(n)]
        self.control_dt_s = control_dt_s
        # per-robot RAB state, rebuilt when faults switch
        self.rab_extra_noise = np.zeros((n, 2))
        self.rab_blind: list[list[tuple[float, float]]] = [[] for _ in range(n)]
        self.rab_latency_ticks = np.zeros(n, dtype=int)
        self.rab_history: list[deque] = [deque(maxlen=1) for _ in range(n)]
        self.encoder_frozen: dict[tuple[int, int], int] = {}
        self.encoder_drift = np.zeros((n, 2))          # counts per second
        self.encoder_offset = np.zeros((n, 2))         # accumulated drift, counts
        self.host_stall_s = 0.0                        # wall time the host loses each control tick

    def robots(self, ev: dict) -> list[int]:
        return list(ev.get("robots", range(self.n)))

    def update(self, t_s: float, sim) -> None:
        """Switch faults on and off at this control tick."""
        changed = False
        while self.pending and self.pending[0]["at_s"] <= t_s + 1e-9:
            ev = self.pending.pop(0)
            self.active.append(ev)
            self._log(t_s, "start", ev)
            changed = True
        for ev in list(self.active):
            if ev.get("until_s", math.inf) <= t_s + 1e-9:
                self.active.remove(ev)
                self._log(t_s, "end", ev)
                changed = True
        if changed:
            self._apply(sim)
        self.encoder_offset += self.encoder_drift * self.control_dt_s

    def _log(self, t_s: float, what: str, ev: dict) -> None:
        self.events.append({"t_s": t_s, "event": what, **ev})

    def _apply(self, sim) -> None:
        """Recompute every device's fault state from the active set (so overlapping windows
        compose and ending one restores the rest)."""
        mot, board = sim.motors, sim.board
        mot.gain[:] = 1.0
        mot.stuck[:] = False
        board.dead[:] = False
        self.rab_extra_noise[:] = 0.0
        self.rab_blind = [[] for _ in range(self.n)]
        latency = np.zeros(self.n, dtype=int)
        drift = np.zeros((self.n, 2))
        frozen_now = set()
        counts = mot.encoder_counts()
        self.host_stall_s = max((ev["stall_ms"] / 1000.0 for ev in self.active if ev["kind"] == "host"), default=0.0)
        for ev in self.active:
            if ev["kind"] == "host":
                continue
            for i in self.robots(ev):
                kind, mode = ev["kind"], ev["mode"]
                for w in WHEELS[ev.get("wheel", "both")] if kind in ("motor", "encoder") else ():
                    if kind == "motor" and mode == "stuck":
                        mot.stuck[i, w] = True
                    elif kind == "motor" and mode == "dead":
                        board.dead[i, w] = True
                        mot.axis_state[i, w] = 1          # AXIS_IDLE: unpowered, the wheel stops
                        mot.setpoint_rad_s[i, w] = 0.0
                    elif kind == "motor" and mode == "gain":
                        mot.gain[i, w] = ev["gain"]
                    elif kind == "encoder" and mode == "freeze":
                        frozen_now.add((i, w))
                        self.encoder_frozen.setdefault((i, w), int(counts[i, w] + self.encoder_offset[i, w]))
                    elif kind == "encoder" and mode == "drift":
                        drift[i, w] += ev["drift_counts_per_s"]
                if kind == "rab":
                    if mode == "noisy":
                        self.rab_extra_noise[i] += (ev.get("range_noise_m", 0.0), ev.get("bearing_noise_rad", 0.0))
                    elif mode == "blind":
                        self.rab_blind[i].append(tuple(ev["sector_rad"]))
                    elif mode == "stale":
                        latency[i] = max(latency[i], int(round(ev["latency_s"] / self.control_dt_s)))
        for key in list(self.encoder_frozen):
            if key not in frozen_now:
                del self.encoder_frozen[key]
        self.encoder_drift = drift
        for i in range(self.n):
            if latency[i] != self.rab_latency_ticks[i]:
                self.rab_history[i] = deque(self.rab_history[i], maxlen=int(latency[i]) + 1)
        self.rab_latency_ticks = latency

    # ------------------------------------------------------------------ hooks used by the simulator
    def encoder_counts(self, counts: np.ndarray) -> np.ndarray:
        """The counts the encoders report: true counts, plus drift, or frozen."""
        if not self.encoder_frozen and not self.encoder_drift.any() and not self.encoder_offset.any():
            return counts
        out = counts + np.rint(self.encoder_offset).astype(np.int64)
        for (i, w), c in self.encoder_frozen.items():
            out[i, w] = c
        return out

    def rab(self, readings: list) -> list:
        """The readings the RAB boards report, after noise, blind sectors and latency."""
        out = []
        for i, (ids, ranges, bearings) in enumerate(readings):
            extra_r, extra_b = self.rab_extra_noise[i]
            if extra_r or extra_b:
                rng = self.rngs[i]
                ranges = np.maximum(ranges + rng.normal(0.0, extra_r, len(ranges)) if extra_r else ranges, 0.0)
                if extra_b:
                    bearings = np.angle(np.exp(1j * (bearings + rng.normal(0.0, extra_b, len(bearings)))))
            for a, b in self.rab_blind[i]:
                rel = np.mod(bearings - a, 2 * math.pi)
                keep = rel > np.mod(b - a, 2 * math.pi)
                ids, ranges, bearings = ids[keep], ranges[keep], bearings[keep]
            hist = self.rab_history[i]
            hist.append((ids, ranges, bearings))
            out.append(hist[0])
        return out
