"""Who may be on a run's zenoh bus, and what each may say (docs/security.md).

Each run gets fresh credentials: the launcher's router (``RunAuth``) holds a zenoh user/password
dictionary with one user per robot (``robotK``) and a random password each, and an access-control
list that lets robot K declare only its own liveliness token, publish only its own ``tx`` key and
subscribe only to its own ``rx`` key and the host's token; nothing else is allowed
(``default_permission: "deny"``). A client without valid credentials is refused at the
handshake (zenoh's ``usrpwd`` extension: the password never crosses the wire, an HMAC of a
nonce does). The host is the router's own session: ACL filters what crosses a transport (each
client's ingress, and the router's egress to it), not the router's local session, so the host's
``rx`` publications are checked only on their way out, to the robot they are addressed to.

Credentials never go on a command line: each robot gets the path of its own file (mode 0600, in
a private 0700 directory that the launcher removes at the end of the run), JSON
``{"user": ..., "password": ...}``.

A run that listens on a ``tls/`` endpoint (links that leave loopback) also makes its own TLS
certificates there (``bus.zenoh_tls``); the robot host's and the observer's files then carry a
``"tls"`` object too (``{"ca": PEM, "certificate": PEM, "private_key": PEM}``: the run's
authority and a client certificate it signed), which a session connecting to a ``tls/`` endpoint
uses (``TlsClient``). usrpwd and the ACL stay on over TLS.

Standard library only (the firmware imports it; ``bus.zenoh_tls``, which needs ``cryptography``,
only when a run listens on ``tls/``); ``apply`` takes a ``zenoh.Config``.
"""
from __future__ import annotations

import base64
import json
import os
import secrets
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from . import topics

DISABLE_ENV = "SHOAL_ZENOH_AUTH"     # "off": runs without credentials or ACL (to measure their cost)


def enabled() -> bool:
    """Whether runs secure their bus (every run does unless ``SHOAL_ZENOH_AUTH=off``)."""
    return os.environ.get(DISABLE_ENV, "on").strip().lower() not in ("off", "0", "false", "no")


OBSERVER_USER = "observer"           # read-only: may subscribe to the whole run, publish nothing


def robot_user(robot_id: int) -> str:
    return f"robot{robot_id}"


class CredentialsError(ValueError):
    """A credentials file that cannot be read."""


@dataclass(frozen=True)
class TlsClient:
    """The connecting side of a TLS link to a run's router (PEM text): the run's authority (to
    check the router's certificate, and its name: ``verify_name_on_connect``) and the client
    certificate and key the router asks for (mutual TLS). Given to zenoh inline (its
    ``*_base64`` keys), so the key is written to no other file on the robot host."""
    ca: str
    certificate: str
    private_key: str

    @classmethod
    def from_json(cls, data: dict) -> "TlsClient":
        return cls(str(data["ca"]), str(data["certificate"]), str(data["private_key"]))

    def apply(self, conf) -> None:
        tls = "transport/link/tls/"
        for key, pem in (("root_ca_certificate_base64", self.ca), ("connect_certificate_base64", self.certificate),
                         ("connect_private_key_base64", self.private_key)):
            conf.insert_json5(tls + key, json.dumps(base64.b64encode(pem.encode()).decode()))
        conf.insert_json5(tls + "enable_mtls", "true")               # send the client certificate
        conf.insert_json5(tls + "verify_name_on_connect", "true")    # the router's SAN must be the address dialled

    def __repr__(self) -> str:
        return "TlsClient(<the run's CA, a client certificate and its key>)"


@dataclass(frozen=True)
class Credentials:
    """A client's zenoh user and password (``transport/auth/usrpwd/{user,password}``), and for a
    robot host of a run listening on ``tls/``, its TLS client side (``tls``)."""
    user: str
    password: str
    tls: TlsClient | None = None

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Credentials":
        """Read a credentials file written by ``RunAuth`` (JSON with ``user`` and ``password``,
        and ``tls`` in a robot host's file of a run that listens on ``tls/``)."""
        try:
            data = json.loads(Path(path).read_text())
            tls = TlsClient.from_json(data["tls"]) if data.get("tls") is not None else None
            return cls(str(data["user"]), str(data["password"]), tls)
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            raise CredentialsError(f"cannot read zenoh credentials from {path}: {exc}") from None

    def apply(self, conf) -> None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(self.user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(self.password))

    def __repr__(self) -> str:                 # never print a password by accident
        return f"Credentials(user={self.user!r}, password=<hidden>{', tls' if self.tls else ''})"


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)


def robot_rules(prefix: str, robot_id: int) -> list[dict]:
    """The ACL rules of robot ``robot_id`` (all ``allow``; anything else is denied). ``ingress``
    is what the robot sends the router, ``egress`` what the router forwards to it. The robot's
    publisher needs to hear of the host's ``robot/*/tx`` subscriber (zenoh sends a publication
    only where a subscriber was declared), hence that declaration is let through to it."""
    k = robot_id

    def rule(flow: str, messages: list[str], keys: list[str]) -> dict:
        return {"id": f"robot{k}-{flow}-{messages[0]}", "permission": "allow", "flows": [flow],
                "messages": messages, "key_exprs": [prefix + key for key in keys]}
    return [
        rule("ingress", ["put"], [topics.robot_tx(k)]),
        rule("ingress", ["declare_subscriber"], [topics.robot_rx(k)]),
        rule("ingress", ["liveliness_token"], [topics.robot_alive(k)]),
        rule("ingress", ["declare_liveliness_subscriber"], [topics.HOST_ALIVE]),
        rule("egress", ["put"], [topics.robot_rx(k)]),
        rule("egress", ["liveliness_token"], [topics.HOST_ALIVE]),
        rule("egress", ["declare_subscriber"], [topics.ALL_ROBOT_TX]),
    ]


def observer_rules(prefix: str) -> list[dict]:
    """A watcher (a zenoh subscriber attached by hand, e.g. to record the run): it may subscribe
    to every key and token of the run and hear them, and may publish and declare nothing."""
    return [{"id": "observer-ingress", "permission": "allow", "flows": ["ingress"],
             "messages": ["declare_subscriber", "declare_liveliness_subscriber"], "key_exprs": [prefix + "**"]},
            {"id": "observer-egress", "permission": "allow", "flows": ["egress"],
             "messages": ["put", "liveliness_token"], "key_exprs": [prefix + "**"]}]


REMOTE_USER = "robothost"          # a machine running some of the robots (shoal robots): its router's link


def remote_rules(prefix: str) -> list[dict]:
    """What a robot host may do beyond its robots' own rules: ask the run which robots to start."""
    return [{"id": "robothost-ingress-query", "permission": "allow", "flows": ["ingress"],
             "messages": ["query"], "key_exprs": [prefix + "host/assign", "shoal/*/host/assign"]},
            {"id": "robothost-egress-reply", "permission": "allow", "flows": ["egress"],
             "messages": ["reply", "declare_queryable"], "key_exprs": [prefix + "host/assign"]}]


def access_control(run_id: str, n_robots: int, remote: frozenset[int] = frozenset()) -> dict:
    """The router's ``access_control`` section for robots ``0..n_robots-1`` of run ``run_id``,
    its read-only observer and (with ``remote`` robots) the robot hosts' link: the rules of those
    robots, together, and the assignment query."""
    prefix = f"shoal/{run_id}/"
    rules, subjects, policies = [], [], []
    per_robot = [(robot_user(k), robot_rules(prefix, k)) for k in range(n_robots)]
    for user, mine in per_robot + [(OBSERVER_USER, observer_rules(prefix))]:
        rules += mine
        subjects.append({"id": user, "usernames": [user]})
        policies.append({"id": user, "rules": [r["id"] for r in mine], "subjects": [user]})
    if remote:
        extra = remote_rules(prefix)
        rules += extra
        mine = [r["id"] for k in sorted(remote) for r in per_robot[k][1]] + [r["id"] for r in extra]
        subjects.append({"id": REMOTE_USER, "usernames": [REMOTE_USER]})
        policies.append({"id": REMOTE_USER, "rules": mine, "subjects": [REMOTE_USER]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


OWNER_FILE = "owner"        # in a run's credentials directory: "<pid> <process start time>" of its launcher


def _process_start(pid: int) -> str | None:
    """The start time of process ``pid`` (field 22 of /proc/PID/stat), None if there is none."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
    except OSError:
        return None
    return stat[stat.rindex(b")") + 2:].split()[19].decode()


def sweep_orphans(parent: str | os.PathLike | None = None) -> list[Path]:
    """Remove the credentials directories of runs whose launcher died without removing them (a
    SIGKILL, a power cut): those in ``parent`` (default: the temporary directory) whose owner
    file names a process that no longer exists (pid and start time, so a reused pid does not keep
    one alive). Directories of other users, and those without an owner file, are left alone.
    Returns what was removed."""
    root = Path(parent or tempfile.gettempdir())
    removed = []
    for d in root.glob("shoal-*-*"):
        try:
            if not d.is_dir() or d.is_symlink() or d.stat().st_uid != os.getuid():
                continue
            pid, start = (d / OWNER_FILE).read_text().split()
        except (OSError, ValueError):
            continue
        if _process_start(int(pid)) != start:
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
    return removed


class RunAuth:
    """One run's credentials: ``RunAuth(run_id, n_robots)`` writes a private directory with the
    router's user/password dictionary, one credentials file per robot (``path(k)``) and the
    observer's (``observer_path``); ``apply(conf)`` configures the router; ``close()`` removes
    the directory. With ``tls/`` endpoints in ``listen`` it also makes the run's TLS
    certificates there (``tls``: a ``zenoh_tls.RunCertificates``, None without) and puts the
    client side in the robot host's and the observer's files."""

    def __init__(self, run_id: str, n_robots: int, parent: str | os.PathLike | None = None,
                 remote: frozenset[int] = frozenset(), listen: tuple[str, ...] = ()) -> None:
        self.run_id, self.n_robots, self.remote = run_id, n_robots, frozenset(remote)
        sweep_orphans(parent)
        self.directory = Path(tempfile.mkdtemp(prefix=f"shoal-{run_id}-", dir=parent))   # mode 0700
        self.observer_path = self.directory / "observer.json"
        self.remote_path = self.directory / "robothost.json"     # for shoal robots on other machines
        self.tls = None
        try:
            _write_private(self.directory / OWNER_FILE, f"{os.getpid()} {_process_start(os.getpid())}\n")
            tls_listen = [e for e in listen if e.startswith("tls/")]
            if tls_listen:
                from . import zenoh_tls                          # cryptography: host side, TLS runs only
                self.tls = zenoh_tls.RunCertificates.generate(
                    self.directory, run_id, [zenoh_tls.endpoint_host(e) for e in tls_listen])
            files = {robot_user(k): self.path(k) for k in range(n_robots)} | {OBSERVER_USER: self.observer_path}
            if self.remote:
                files[REMOTE_USER] = self.remote_path
            passwords = {user: secrets.token_urlsafe(24) for user in files}                # no ':' in them
            self.dictionary = self.directory / "users.txt"
            _write_private(self.dictionary, "".join(f"{user}:{pw}\n" for user, pw in passwords.items()))
            bundle = {"tls": self.tls.client_bundle()} if self.tls is not None else {}
            for user, path in files.items():
                extra = bundle if user in (REMOTE_USER, OBSERVER_USER) else {}
                _write_private(path, json.dumps({"user": user, "password": passwords[user], **extra}) + "\n")
        except BaseException:
            self.close()
            raise

    def path(self, robot_id: int) -> Path:
        """Robot ``robot_id``'s credentials file."""
        return self.directory / f"robot_{robot_id}.json"

    def credentials(self, robot_id: int) -> Credentials:
        return Credentials.load(self.path(robot_id))

    def apply(self, conf) -> None:
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(self.dictionary)))
        conf.insert_json5("access_control", json.dumps(access_control(self.run_id, self.n_robots, self.remote)))

    def close(self) -> None:
        shutil.rmtree(self.directory, ignore_errors=True)

    def __enter__(self) -> "RunAuth":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["Credentials", "CredentialsError", "DISABLE_ENV", "OBSERVER_USER", "RunAuth", "TlsClient", "access_control",
           "enabled", "observer_rules", "robot_rules", "robot_user", "sweep_orphans"]
