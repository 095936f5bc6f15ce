"""A second "machine" on this one: a network namespace joined to this one by a veth pair, for the
multi-host tests and ``shoal bench split``. Created and removed by whoever uses it (root needed)."""
from __future__ import annotations

import contextlib
import os
import subprocess


class NamespaceError(RuntimeError):
    """The kernel (or the missing privileges) refused; the message says which command and why."""


def _sh(cmd: str) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, shell=True, capture_output=True, text=True)


@contextlib.contextmanager
def other_host(tag: str | None = None):
    """``with other_host() as (ns, here, there):`` a namespace ``ns`` with its own loopback,
    reachable at address ``there`` from ``here`` (an address of this namespace). Removed on exit."""
    tag = tag or str(os.getpid())
    k = 100 + int(tag) % 100 if tag.isdigit() else 100 + sum(map(ord, tag)) % 100
    ns, a, b = f"shoal{tag}", f"sha{tag}"[:15], f"shb{tag}"[:15]
    made = _sh(f"ip netns add {ns}")
    if made.returncode:
        raise NamespaceError(f"ip netns add: {made.stderr.strip() or made.returncode}")
    try:
        for cmd in (f"ip link add {a} type veth peer name {b}", f"ip link set {b} netns {ns}",
                    f"ip addr add 10.{k}.0.1/24 dev {a}", f"ip link set {a} up",
                    f"ip netns exec {ns} ip addr add 10.{k}.0.2/24 dev {b}",
                    f"ip netns exec {ns} ip link set {b} up", f"ip netns exec {ns} ip link set lo up"):
            r = _sh(cmd)
            if r.returncode:
                raise NamespaceError(f"{cmd}: {r.stderr.strip()}")
        yield ns, f"10.{k}.0.1", f"10.{k}.0.2"
    finally:
        _sh(f"ip netns del {ns}")
        _sh(f"ip link del {a}")
