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


def _claim_subnet(dev: str, tag: str) -> int:
    """k of a 10.k.0.0/24 no other namespace pair of this machine uses (two test workers at once),
    its 10.k.0.1 put on ``dev``: the first free one from a start drawn from ``tag``; an address
    another process took meanwhile ("File exists") moves on to the next."""
    start = int(tag) % 100 if tag.isdigit() else sum(map(ord, tag)) % 100
    used = _sh("ip -o -4 addr show").stdout
    for step in range(100):
        k = 100 + (start + step) % 100
        if f" 10.{k}.0." in used:
            continue
        r = _sh(f"ip addr add 10.{k}.0.1/24 dev {dev}")
        if r.returncode == 0:
            return k
        if "exists" not in r.stderr:
            raise NamespaceError(f"ip addr add 10.{k}.0.1/24 dev {dev}: {r.stderr.strip()}")
    raise NamespaceError("no free 10.k.0.0/24 (k = 100-199) for a namespace pair")


@contextlib.contextmanager
def other_host(tag: str | None = None):
    """``with other_host() as (ns, here, there):`` a namespace ``ns`` with its own loopback,
    reachable at address ``there`` from ``here`` (an address of this namespace). Removed on exit."""
    tag = tag or str(os.getpid())
    ns, a, b = f"shoal{tag}", f"sha{tag}"[:15], f"shb{tag}"[:15]
    made = _sh(f"ip netns add {ns}")
    if made.returncode:
        raise NamespaceError(f"ip netns add: {made.stderr.strip() or made.returncode}")
    try:
        for cmd in (f"ip link add {a} type veth peer name {b}", f"ip link set {b} netns {ns}"):
            r = _sh(cmd)
            if r.returncode:
                raise NamespaceError(f"{cmd}: {r.stderr.strip()}")
        k = _claim_subnet(a, tag)
        for cmd in (f"ip link set {a} up",
                    f"ip netns exec {ns} ip addr add 10.{k}.0.2/24 dev {b}",
                    f"ip netns exec {ns} ip link set {b} up", f"ip netns exec {ns} ip link set lo up"):
            r = _sh(cmd)
            if r.returncode:
                raise NamespaceError(f"{cmd}: {r.stderr.strip()}")
        yield ns, f"10.{k}.0.1", f"10.{k}.0.2"
    finally:
        _sh(f"ip netns del {ns}")
        _sh(f"ip link del {a}")
