"""Zenoh backend of the Bus.

The launcher opens the session in ``router`` mode, listening on loopback only; robots open
``client`` sessions that connect to it. Multicast and gossip scouting are off in every config
(a product rule: shoal never uses multicast), ``scouting/delay`` is 0 (its 500 ms default makes
every open slow), and the link lease is short so a hung robot is noticed within about a second.
The unicast transport runs in zenoh's low-latency mode (no batching, no QoS lanes: shoal sends
one message a tick each way and uses no priorities); docs/benchmarks.md has what each option
measured.

Subscriptions use zenoh's handler channels: samples wait in zenoh's own queue until the owner's
thread takes them (``recv``/``try_recv``), so no Python callback thread and no second queue sit
between the socket and the control loop. A channel has no timed receive: ``wake`` puts an empty
sample on the subscription's own key, delivered inside this session only, and a timed ``recv``
asks the bus's alarm thread to do that at its deadline. A FIFO channel that is full holds
zenoh's delivery back (back-pressure) rather than dropping. Liveliness and other rare events stay
callbacks; ``close()`` undeclares everything before closing the session, because an open
callback subscriber hangs the interpreter at exit.
"""
from __future__ import annotations

import json
import threading
import time
from typing import Callable

import zenoh

from .base import LATEST, Bus, Subscription, TokenCallback

DEFAULT_LEASE_MS = 1000       # real time: a robot silent this long (hung, cut off) is dropped
LOCKSTEP_LEASE_MS = 10_000    # lockstep: the clock waits for robots anyway (deadline misses catch
                              # a hang); a long lease keeps a starved machine or a scheduled hang
                              # from dropping sessions. A process that dies closes its socket:
                              # that is seen at once whatever the lease.


def lease_ms_for(clock: str) -> int:
    """The zenoh lease a run on ``clock`` uses (router and robots alike)."""
    return LOCKSTEP_LEASE_MS if clock == "lockstep" else DEFAULT_LEASE_MS
_LOCAL = zenoh.Locality.SESSION_LOCAL


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A loopback TCP endpoint on a port the kernel says is free now."""
    import socket                    # here: robots never need it, and it costs them ~10 ms at start
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"


def make_config(mode: str, endpoint: str, lease_ms: int = DEFAULT_LEASE_MS, auth=None, *,
                listen: tuple[str, ...] = (), connect: tuple[str, ...] = ()) -> zenoh.Config:
    """The session's config. A router listens on ``endpoint`` (and ``listen``: given explicitly,
    e.g. a LAN address for robots on other machines) and links to the routers in ``connect``; a
    client connects to ``endpoint``. ``auth``: the run's ``zenoh_auth.RunAuth`` on the router
    (user dictionary and access control), a robot's ``zenoh_auth.Credentials`` on a client, or
    None (an open bus: tests of the bus itself). A ``tls/`` endpoint among those listened on or
    connected to takes its TLS side from ``auth.tls``: the run's certificates on its router (a
    listener that requires client certificates), a robot host's ``TlsClient`` when connecting;
    ``tcp/`` links (everything on loopback) are unchanged."""
    if mode not in ("router", "client", "peer"):
        raise ValueError(f"zenoh mode must be router, client or peer, got {mode!r}")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("scouting/delay", "0")
    conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    conf.insert_json5("transport/unicast/lowlatency", "true")     # needs QoS off
    conf.insert_json5("transport/unicast/qos/enabled", "false")
    conf.insert_json5("transport/shared_memory/enabled", "false")  # bundles are far below its 3 KB threshold
    if mode == "router":
        conf.insert_json5("listen/endpoints", json.dumps([endpoint, *listen]))
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    else:
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("listen/endpoints", "[]")   # a client listens on nothing
    if auth is not None:
        auth.apply(conf)
    tls = [e for e in ((endpoint, *listen, *connect) if mode == "router" else (endpoint,)) if e.startswith("tls/")]
    if tls:
        if getattr(auth, "tls", None) is None:
            why = ("--credentials FILE: the robot-host file of a run listening on tls/ carries them" if mode != "router"
                   or tls[0] in connect else "they are made with the run's credentials, which SHOAL_ZENOH_AUTH=off "
                   "switches off")
            raise ValueError(f"{tls[0]}: a tls/ link needs the run's certificates ({why})")
        auth.tls.apply(conf)
    return conf


class _Alarm:
    """Wakes channel subscriptions blocked in ``recv`` at their deadline (one thread a bus,
    started on first use). Arming again with a later deadline, as a lockstep host does every
    tick, never wakes the thread: it finds the new deadline when the old one comes due."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._armed: dict["ChannelSubscription", tuple[float, int]] = {}
        self._next = float("inf")            # when the thread will look next
        self._closed = False
        self._thread: threading.Thread | None = None

    def arm(self, sub: "ChannelSubscription", at: float, generation: int) -> None:
        with self._cond:
            self._armed[sub] = (at, generation)
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="shoal-alarm", daemon=True)
                self._thread.start()
            elif at < self._next:
                self._cond.notify()

    def _run(self) -> None:
        with self._cond:
            while not self._closed:
                now = time.monotonic()
                due = [(sub, gen) for sub, (at, gen) in self._armed.items() if at <= now]
                for sub, gen in due:
                    del self._armed[sub]
                    if sub.generation == gen and sub.waiting:
                        sub.wake()
                self._next = min((at for at, _ in self._armed.values()), default=float("inf"))
                self._cond.wait(None if self._next == float("inf") else self._next - now)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify()


class ChannelSubscription(Subscription):
    """A subscription over a zenoh handler channel (FIFO of ``depth``, or a ring of one for
    latest-wins); same methods as ``base.Subscription``. ``received`` counts samples taken;
    the overflow counters stay 0 (a full FIFO channel back-pressures; a ring drops unread)."""

    def __init__(self, bus: "ZenohBus", key: str, topic: str, mode: str, depth: int) -> None:
        super().__init__(topic, mode, depth)
        handler = zenoh.handlers.RingChannel(1) if mode == LATEST else zenoh.handlers.FifoChannel(self.depth)
        self._bus = bus
        self._sub = bus.session.declare_subscriber(key, handler)
        # Where wake() puts its empty sample: the key itself, or a concrete key under a wildcard.
        self._wake_key = key.replace("**", "wake").replace("*", "wake")
        self._strip = len(bus.prefix)
        self.generation = 0
        self.waiting = False

    def _take(self, sample) -> tuple[str, bytes] | None:
        payload = sample.payload.to_bytes()
        key = str(sample.key_expr)
        if not payload and key == self._wake_key:
            return None
        self.received += 1
        return key[self._strip:], payload

    def recv(self, timeout: float | None = None) -> tuple[str, bytes] | None:
        """Next message as ``(topic, payload)``; None on ``wake``, at ``timeout`` or once closed."""
        if self.closed:
            return None
        sample = self._sub.try_recv()
        if sample is None:
            if timeout is not None and timeout <= 0:
                return None
            self.generation += 1
            if timeout is not None:
                self._bus.alarm.arm(self, time.monotonic() + timeout, self.generation)
            self.waiting = True
            try:
                sample = self._sub.recv()
            except zenoh.ZError:           # the subscriber or session closed under us
                return None
            finally:
                self.waiting = False
        return self._take(sample)

    def try_recv(self) -> tuple[str, bytes] | None:
        while not self.closed:
            sample = self._sub.try_recv()
            if sample is None:
                return None
            item = self._take(sample)
            if item is not None:
                return item
        return None

    def drain(self) -> list[tuple[str, bytes]]:
        out = []
        while not self.closed:
            sample = self._sub.try_recv()
            if sample is None:
                break
            item = self._take(sample)
            if item is not None:
                out.append(item)
        return out

    def wake(self) -> None:
        """Make a blocked (or the next) ``recv`` return None; safe from any thread or a signal handler."""
        if not self.closed:
            try:
                self._bus.session.put(self._wake_key, b"", allowed_destination=_LOCAL)
            except zenoh.ZError:
                pass

    def close(self) -> None:
        if self.closed:
            return
        self.wake()
        self.closed = True
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass


class ZenohBus(Bus):
    """``ZenohBus(run_id, mode="client", endpoint="tcp/127.0.0.1:7447", auth=None)``; ``auth`` as
    ``make_config`` takes it. A client the router refuses (no or wrong credentials, or no
    router) raises ``ConnectionError``."""

    def __init__(self, run_id: str, mode: str = "client", endpoint: str = "tcp/127.0.0.1:7447",
                 lease_ms: int = DEFAULT_LEASE_MS, auth=None, *, listen: tuple[str, ...] = (),
                 connect: tuple[str, ...] = ()) -> None:
        super().__init__(run_id)
        self.mode = mode
        self.endpoint = endpoint
        self.lease_s = lease_ms / 1000.0
        try:
            self.session = zenoh.open(make_config(mode, endpoint, lease_ms, auth, listen=tuple(listen),
                                                  connect=tuple(connect)))
        except zenoh.ZError as exc:
            if mode != "client":
                raise
            who = f"as {auth.user}" if getattr(auth, "user", None) else "without credentials"
            raise ConnectionError(f"cannot join the zenoh router at {endpoint} {who}: no router there, or it "
                                  f"refused these credentials (a run's router admits only its robots, each with "
                                  f"the file the launcher gives it: --credentials FILE) [{exc}]") from None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self.alarm = _Alarm()

    def _publish(self, key: str, payload: bytes) -> None:
        pub = self._publishers.get(key)
        if pub is None:
            pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            self._publishers[key] = pub
        pub.put(payload)

    def _open_subscription(self, key: str, topic: str, mode: str, depth: int) -> Subscription:
        return ChannelSubscription(self, key, topic, mode, depth)

    def _declare_token(self, key: str) -> Callable[[], None]:
        return self.session.liveliness().declare_token(key).undeclare

    def _watch_tokens(self, key: str, callback: TokenCallback) -> Callable[[], None]:
        put = zenoh.SampleKind.PUT

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == put)

        return self.session.liveliness().declare_subscriber(key, on_sample, history=True).undeclare

    def serve(self, topic: str, handler: Callable[[bytes], bytes]) -> None:
        """Answer zenoh queries on ``topic``: ``handler(request payload) -> reply payload``, on
        zenoh's thread. An answer that raises is a reply with an error, not a dead queryable."""
        key = self.key(topic)

        def on_query(query) -> None:
            try:
                reply = handler(query.payload.to_bytes() if query.payload is not None else b"")
            except Exception as exc:  # noqa: BLE001 - the asker gets the error; the run goes on
                reply = json.dumps({"error": f"{exc.__class__.__name__}: {exc}"}).encode()
            query.reply(key, reply)
        self._closers.append(self.session.declare_queryable(key, on_query).undeclare)

    def _close(self) -> None:
        self.alarm.close()
        for pub in self._publishers.values():
            try:
                pub.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self._publishers.clear()
        self.session.close()
