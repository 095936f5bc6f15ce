"""The Bus seam: publish / subscribe of bytes on topics, with explicit receive semantics.

``Bus`` is a template (python-can's BusABC): the public methods are written once here, the
backends (bus.zenoh_bus, bus.local) fill the private hooks ``_publish``, ``_subscribe``,
``_declare_token``, ``_watch_tokens`` and ``_close``. Topics are relative (``robot/3/rx``); a backend
scopes them under ``shoal/<run_id>/`` so two runs on one machine never hear each other.

Receive semantics are chosen per subscription:
  * ``"latest"`` - latest-wins: a new message replaces an unread one (sensor and control data);
  * ``"fifo"``   - first in, first out up to ``depth`` messages; past that the newest is dropped
                   and counted (commands and events must not be silently reordered or replaced).
Standard library only (the firmware uses this).
"""
from __future__ import annotations

import threading
from collections import deque
from typing import Callable

LATEST = "latest"
FIFO = "fifo"


class Subscription:
    """Messages for one subscription, filled by the transport's thread, drained by the owner."""

    def __init__(self, topic: str, mode: str = FIFO, depth: int = 64) -> None:
        if mode not in (LATEST, FIFO):
            raise ValueError(f"receive mode must be {LATEST!r} or {FIFO!r}, got {mode!r}")
        self.topic = topic
        self.mode = mode
        self.depth = 1 if mode == LATEST else max(1, depth)
        self._items: deque[tuple[str, bytes]] = deque()
        self._cond = threading.Condition()
        self.received = 0
        self.overwritten = 0   # latest-wins: unread messages replaced by newer ones
        self.overflowed = 0    # fifo: messages dropped because the queue was full
        self._undeclare: Callable[[], None] | None = None
        self.closed = False

    def _deliver(self, topic: str, payload: bytes) -> None:
        with self._cond:
            self.received += 1
            if self.mode == LATEST:
                if self._items:
                    self._items.clear()
                    self.overwritten += 1
            elif len(self._items) >= self.depth:
                self.overflowed += 1
                return
            self._items.append((topic, payload))
            self._cond.notify()

    def wake(self) -> None:
        """Wake a blocked ``recv`` (used on shutdown)."""
        with self._cond:
            self._cond.notify_all()

    def recv(self, timeout: float | None = None) -> tuple[str, bytes] | None:
        """Next message as ``(topic, payload)``; None on timeout, on ``wake`` or once closed."""
        with self._cond:
            if not self._items and not self.closed:
                self._cond.wait(timeout)
            return self._items.popleft() if self._items else None

    def try_recv(self) -> tuple[str, bytes] | None:
        with self._cond:
            return self._items.popleft() if self._items else None

    def drain(self) -> list[tuple[str, bytes]]:
        with self._cond:
            items = list(self._items)
            self._items.clear()
            return items

    def close(self) -> None:
        if self._undeclare is not None:
            self._undeclare()
            self._undeclare = None
        with self._cond:
            self.closed = True
            self._cond.notify_all()


TokenCallback = Callable[[str, bool], None]


class Bus:
    """Abstract message bus. Use as a context manager so the session always closes."""

    def __init__(self, run_id: str) -> None:
        if not run_id or "/" in run_id or "*" in run_id:
            raise ValueError(f"run id must be one key chunk, got {run_id!r}")
        self.run_id = run_id
        self.prefix = f"shoal/{run_id}/"
        self.sent = 0
        self._subs: list[Subscription] = []
        self._closers: list[Callable[[], None]] = []
        self._closed = False

    # ------------------------------------------------------------------ public API (written once)
    def key(self, topic: str) -> str:
        return self.prefix + topic

    def topic(self, key: str) -> str:
        return key[len(self.prefix):] if key.startswith(self.prefix) else key

    def publish(self, topic: str, payload: bytes) -> None:
        self._publish(self.key(topic), payload)
        self.sent += 1

    def subscribe(self, topic: str, mode: str = FIFO, depth: int = 64) -> Subscription:
        """Receive what is published on ``topic`` (wildcards allowed) with the given semantics.
        ``recv`` returns None on timeout or after ``wake``; ``close`` undeclares."""
        sub = self._open_subscription(self.key(topic), topic, mode, depth)
        self._subs.append(sub)
        return sub

    def declare_token(self, topic: str) -> Callable[[], None]:
        """Announce liveliness on ``topic``; it disappears when undeclared or when the process dies."""
        undeclare = self._declare_token(self.key(topic))
        self._closers.append(undeclare)
        return undeclare

    def watch_tokens(self, pattern: str, callback: TokenCallback) -> None:
        """Call ``callback(topic, alive)`` for every token matching ``pattern``, including those
        already present, and again when each disappears."""
        undeclare = self._watch_tokens(self.key(pattern), lambda k, alive: callback(self.topic(k), alive))
        self._closers.append(undeclare)

    def close(self) -> None:
        """Undeclare everything, then close the session. Idempotent."""
        if self._closed:
            return
        self._closed = True
        for sub in self._subs:
            sub.close()
        for undeclare in reversed(self._closers):
            try:
                undeclare()
            except Exception:  # noqa: BLE001 - teardown must go on
                pass
        self._close()

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ backend hooks
    def _publish(self, key: str, payload: bytes) -> None:
        raise NotImplementedError

    def _open_subscription(self, key: str, topic: str, mode: str, depth: int) -> Subscription:
        """A subscription object; by default a Python queue that ``_subscribe`` feeds (a backend
        with its own receive queues returns its own object with the same methods)."""
        sub = Subscription(topic, mode, depth)
        sub._undeclare = self._subscribe(key, sub)
        return sub

    def _subscribe(self, key: str, sub: Subscription) -> Callable[[], None]:
        raise NotImplementedError

    def _declare_token(self, key: str) -> Callable[[], None]:
        raise NotImplementedError

    def _watch_tokens(self, key: str, callback: TokenCallback) -> Callable[[], None]:
        raise NotImplementedError

    def _close(self) -> None:
        pass
