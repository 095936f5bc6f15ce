"""``shoal run --live``: the run's channels served as a Foxglove WebSocket server while it runs.

The server (foxglove-sdk, subprotocol ``foxglove.websocket.v1``) listens on loopback only
(127.0.0.1) and advertises the same channels as run.mcap (``tools.run_channels``). While no
client subscribes, a tick costs one ``has_sinks`` check: nothing is encoded. With a client, each
published tick is encoded on the host's thread; a lockstep run that outpaces the eye is thinned
to at most ``max_rate_hz`` published ticks per wall-clock second (real-time runs publish every
tick up to that rate). A client that subscribes later gets the static scene again (arena,
obstacles, bodies). Metric series other than the formation error are computed at the end of a
run and are only in run.mcap.
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np

from .recorder import sample, watchdog_trips
from .run_channels import RunChannels, SceneInfo, ns

LIVE_HOST = "127.0.0.1"          # loopback only: the live view is never offered to the network
DEFAULT_PORT = 8765              # Foxglove's default for a WebSocket connection
MAX_RATE_HZ = 30.0


class LiveView:
    def __init__(self, info: SceneInfo, port: int = DEFAULT_PORT, *, name: str = "shoal",
                 max_rate_hz: float = MAX_RATE_HZ, formation=None) -> None:
        """formation: (edges, desired (E,)) to publish E_D on /metrics as the run goes."""
        import foxglove
        self.info = info
        self.context = foxglove.Context()
        self.channels = RunChannels(self.context, info)
        self._resend = threading.Event()
        self._resend.set()
        self.server = foxglove.start_server(name=name, host=LIVE_HOST, port=port, context=self.context,
                                            server_listener=_Listener(self._resend))
        self.port = self.server.port
        self.url = f"ws://{LIVE_HOST}:{self.port}"
        self.min_gap_s = 1.0 / max_rate_hz if max_rate_hz > 0 else 0.0
        self.formation = formation
        self._last_pub = -math.inf
        self._faults_seen = 0
        self._drops_seen = 0
        self._prev_err = None
        self.published = 0

    def on_tick(self, tick: int, sim, s=None) -> None:
        """Publish this tick if somebody listens (``s``: the recorder's sample, if it took one)."""
        ch = self.channels
        if not ch.has_sinks():
            return
        now = time.monotonic()
        if now - self._last_pub < self.min_gap_s:
            return
        self._last_pub = now
        t_ns = ns(sim.t_s)
        if self._resend.is_set():
            self._resend.clear()
            ch.log_static(t_ns)
        s = s if s is not None else sample(tick, sim)
        ch.log_tf(t_ns, s.poses, sim.world.offsets(sim.t_s) if np.any(self.info.moving) else None,
                  sim.goal_positions() if self.info.moving_goals else None)
        drops = []
        log = sim.radio.drop_log
        if log is not None:
            for t_s, src, dsts, cause in log[self._drops_seen:]:
                drops.extend((int(src), int(d), cause) for d in np.asarray(dsts).tolist())
            self._drops_seen = len(log)
        ch.log_tick(s, drops)
        if sim.faults is not None:
            for ev in sim.faults.events[self._faults_seen:]:
                ch.log_fault(ev)
            self._faults_seen = len(sim.faults.events)
        for robot, wheel in watchdog_trips(self._prev_err, s.axis_error):
            ch.log_watchdog(t_ns, robot, wheel)
        self._prev_err = s.axis_error
        if self.info.telemetry_names:
            ch.log_telemetry(t_ns, sim.t_s, s.telemetry)
        if self.formation is not None:
            from .metrics import formation_error_series
            edges, desired = self.formation
            ch.log_metrics(t_ns, sim.t_s, {"formation_error": float(
                formation_error_series(s.poses[None], edges, desired)[0])})
        self.published += 1

    def stop(self) -> None:
        self.server.stop()


class _Listener:
    """Asks for the static scene again whenever a client subscribes to /scene."""

    def __init__(self, resend: threading.Event) -> None:
        self.resend = resend

    def on_subscribe(self, client, channel) -> None:
        if channel.topic == "/scene":
            self.resend.set()

    def on_unsubscribe(self, client, channel) -> None:
        pass
