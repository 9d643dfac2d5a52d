"""Zenoh plumbing shared by every live process: the key space and the one place sessions are configured.

Every session has multicast and gossip scouting off: processes find the hub only
through the endpoints they are given (loopback by default), never by probing the
network. The hub is a Zenoh router; every other process is a client of it.
"""

from __future__ import annotations

import errno
import ipaddress
import json
import os
import re
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import zenoh

from swarmrt.config import ConfigError
from swarmrt.drivers.live import DEFAULT_ENDPOINT, DEFAULT_SWARM

__all__ = ["DEFAULT_ENDPOINT", "DEFAULT_SWARM", "HUB", "Keys", "Tls", "client_tls", "free_loopback_port", "open_client", "open_router", "read_credentials", "robot_id_of", "zenoh_config", "zenoh_reason"]


# The hub's liveliness token is alive/<HUB>: a robot process driving a real body watches it and
# holds its robot still while the hub is gone.
HUB = "hub"


@dataclass(frozen=True)
class Keys:
    """The key space of one swarm, `swarmrt/<swarm>/...` (docs/hub.md lists every key)."""

    swarm: str = DEFAULT_SWARM

    def __post_init__(self) -> None:
        if not self.swarm or any(c in self.swarm for c in "/*$?#"):
            raise ValueError(f"swarm must be a non-empty name without / * $ ? #, got {self.swarm!r}")

    @property
    def prefix(self) -> str:
        return f"swarmrt/{self.swarm}"

    def of(self, kind: str, who: int | str = "*") -> str:
        """`swarmrt/<swarm>/<kind>/<who>`; `who` "*" is the wildcard over every robot."""
        return f"{self.prefix}/{kind}/{who}"

    @property
    def start(self) -> str:
        """Queryable of the launcher: the run's common start time."""
        return f"{self.prefix}/start"

    @property
    def stop(self) -> str:
        """The launcher's word that the run ends early ({"why": text, "launch": id}): every robot and world of that launch stops at it."""
        return f"{self.prefix}/stop"

    @property
    def counters(self) -> str:
        """The hub's counters, published periodically."""
        return f"{self.prefix}/hub/counters"

    @property
    def links(self) -> str:
        """The hub's deliveries (sender, receiver) since its previous message, published at the control rate."""
        return f"{self.prefix}/hub/links"

    @staticmethod
    def last(key: object) -> str:
        """The last chunk of a key (a robot id, or "world")."""
        return str(key).rsplit("/", 1)[-1]


def robot_id_of(key: object) -> int | None:
    """The robot id a key ends with, or None if it does not end with a non-negative integer."""
    last = Keys.last(key)
    return int(last) if last.isdigit() else None


def read_credentials(path: str | Path) -> tuple[str, str]:
    """(user, password) from a file holding one `user:password` line (ValueError naming the file)."""
    try:
        text = Path(path).read_text().strip()
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except OSError as error:
        raise ValueError(f"{path}: cannot read it ({error.strerror})") from None
    user, sep, password = text.partition(":")
    if not sep or not user or not password or "\n" in text:
        raise ValueError(f"{path}: credentials file must hold one line `user:password`")
    return user, password


@dataclass(frozen=True)
class Tls:
    """The files of a TLS link (docs/security.md): the lab CA's certificate, and this process's
    certificate and private key (PEM). A hub always has its own; a client has one for mutual
    TLS. `mutual` (hub only) makes the hub refuse clients without a certificate from the CA."""

    ca: Path
    cert: Path | None = None
    key: Path | None = None
    mutual: bool = False

    def __post_init__(self) -> None:
        if (self.cert is None) != (self.key is None):
            raise ValueError("a TLS certificate needs its private key and the other way round (--tls-cert with --tls-key)")
        for name, path in (("--tls-ca", self.ca), ("--tls-cert", self.cert), ("--tls-key", self.key)):
            if path is not None and not Path(path).is_file():
                raise ValueError(f"{name} {path}: no such file")

    def settings(self, mode: str) -> dict[str, object]:
        """Zenoh's `transport/link/tls` entries for a router (listening) or a client (connecting)."""
        tls = "transport/link/tls"
        settings: dict[str, object] = {f"{tls}/root_ca_certificate": str(Path(self.ca).resolve())}
        side = "listen" if mode == "router" else "connect"
        if self.cert is not None and self.key is not None:
            settings[f"{tls}/{side}_certificate"] = str(Path(self.cert).resolve())
            settings[f"{tls}/{side}_private_key"] = str(Path(self.key).resolve())
        elif mode == "router":
            raise ValueError("a hub listening on tls/ needs its certificate and key (--tls-cert, --tls-key)")
        # On a client, enable_mtls sends its certificate; on the hub it demands one.
        settings[f"{tls}/enable_mtls"] = self.mutual if mode == "router" else self.cert is not None
        settings[f"{tls}/verify_name_on_connect"] = True
        return settings


def client_tls(hub: str, ca: Path | None, cert: Path | None = None, key: Path | None = None) -> Tls | None:
    """A client's TLS files for hub endpoint `hub` (ValueError for a tls/ hub without a CA, or files a plain hub would ignore)."""
    if hub.startswith("tls/"):
        if ca is None:
            raise ValueError(f"--hub {hub} is a TLS link: give --tls-ca, the lab CA's certificate (ca.crt from `swarmrt keys init`)")
        return Tls(ca, cert, key)
    if ca is not None or cert is not None or key is not None:
        raise ValueError(f"--tls-ca, --tls-cert and --tls-key are for a tls/ hub, and --hub {hub} is not one")
    return None


def zenoh_config(
    mode: str,
    *,
    listen: list[str] | tuple[str, ...] = (),
    connect: list[str] | tuple[str, ...] = (),
    credentials: tuple[str, str] | None = None,
    tls: Tls | None = None,
    extra: dict[str, object] | None = None,
) -> zenoh.Config:
    """The Zenoh configuration of every live process.

    `mode` is "router" (the hub) or "client"; `credentials` (user, password)
    authenticate a client to a hub running with access control; `tls` holds the
    files for `tls/` endpoints; `extra` maps config paths (e.g. "access_control")
    to JSON values, for the hub's security.
    """
    if mode not in ("router", "client"):
        raise ValueError(f'mode must be "router" or "client", got {mode!r}')
    if os.environ.get("ZENOH_RUNTIME", "unset").strip() == "":
        # Zenoh reads it when its first session opens, and panics on an empty one with a Rust backtrace.
        raise ConfigError("the environment variable ZENOH_RUNTIME is set but empty, which Zenoh cannot start with: "
                          "unset it, or give Zenoh's runtime settings, e.g. ZENOH_RUNTIME='(app: (worker_threads: 2))'")
    config = zenoh.Config()
    settings: dict[str, object] = {
        "mode": mode,
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "listen/endpoints": list(listen),
        "connect/endpoints": list(connect),
    }
    if mode == "client":
        # A client keeps trying its hub forever, at open and after losing it (hub restart).
        settings["connect/timeout_ms"] = -1
        settings["connect/exit_on_failure"] = False
    if credentials is not None:
        settings["transport/auth/usrpwd/user"], settings["transport/auth/usrpwd/password"] = credentials
    if tls is not None:
        settings.update(tls.settings(mode))
    settings.update(extra or {})
    for path, value in settings.items():
        config.insert_json5(path, json.dumps(value))
    return config


def zenoh_reason(error: Exception) -> str:
    """A Zenoh error in words, without the Rust source locations it carries (" at /path/file.rs:61")."""
    return re.sub(r" at /[^\s\]]+?\.rs:\d+\.?", "", str(error)).strip()


class ConnectStopped(KeyboardInterrupt):
    """A process was told to stop (its `stop` event set by a signal) before its hub answered; an interrupt."""


# ms one attempt to open a session waits for the hub before it is tried again
_OPEN_ATTEMPT_MS = 500


# s without a session before a waiting process says so (`open_client`'s `who`)
WAIT_NOTICE = 3.0


def open_client(hub: str, credentials: tuple[str, str] | None = None, tls: Tls | None = None,
                stop: threading.Event | None = None, check: Callable[[], None] | None = None,
                who: str | None = None) -> zenoh.Session:
    """A client session to the hub at endpoint `hub` (e.g. "tcp/127.0.0.1:7447", or "tls/HOST:PORT" with `tls`).

    It waits for the hub as long as it takes, in attempts of _OPEN_ATTEMPT_MS: Zenoh's open
    blocks in native code, where Python runs no signal handler, so between attempts a SIGTERM
    is handled, and once it has set `stop` the wait ends with ConnectStopped. `check`, called
    between attempts too, ends the wait by raising (the launcher's: its hub process has died).
    With `who` (e.g. "swarmrt robot 3"), a wait past WAIT_NOTICE s is said once on stderr: Zenoh
    tells a hub that is not there from one that refuses this login or certificate only in its logs.
    (Opening in a helper thread instead left sessions that did not reconnect after a hub restart.)
    """
    config = zenoh_config("client", connect=[hub], credentials=credentials, tls=tls,
                          extra={"connect/timeout_ms": _OPEN_ATTEMPT_MS, "connect/exit_on_failure": True})
    since, said = time.monotonic(), who is None
    while True:
        try:
            return zenoh.open(config)
        except zenoh.ZError:
            if stop is not None and stop.is_set():
                raise ConnectStopped(f"stopped before the hub at {hub} answered") from None
            if check is not None:
                check()
            if not said and time.monotonic() - since >= WAIT_NOTICE:
                said = True
                print(f"{who}: waiting for the hub at {hub} (is it running and listening there, and does it take "
                      "this process's login and certificate?)", file=sys.stderr, flush=True)
            # not up yet (or refused us): try again


def open_router(listen: list[str], connect: list[str]) -> zenoh.Session:
    """A plain Zenoh router (no hub logic) listening on `listen` and peering with the routers at `connect`.

    On a lab machine, its robots connect to this router, which carries their traffic to
    and from the hub's router over one link (a router mesh; docs/hub.md). Its links are plain
    TCP without a login, so it is for a lab network the lab trusts, not for a hub with --secure.
    """
    return zenoh.open(zenoh_config("router", listen=listen, connect=connect))


def endpoint_host(endpoint: str) -> str:
    """The host of a Zenoh endpoint `proto/host:port[?config][#metadata]`, an IP address in its normal form."""
    host = endpoint.partition("/")[2].split("?")[0].split("#")[0].rpartition(":")[0].strip("[]")
    try:
        return str(ipaddress.ip_address(host))
    except ValueError:
        return host


def endpoint_taken(endpoint: str) -> bool:
    """Whether another program listens on a tcp/ or tls/ endpoint of an IP address (binding it fails
    with EADDRINUSE). False where it cannot tell: a host name, options after the port, an address
    that is not this machine's (the hub's own error says so)."""
    kind, _, address = endpoint.partition("/")
    port = address.rpartition(":")[2]
    host = endpoint_host(endpoint)
    try:
        family = socket.AF_INET6 if ipaddress.ip_address(host).version == 6 else socket.AF_INET
    except ValueError:
        return False
    if kind not in ("tcp", "tls") or not port.isdigit():
        return False
    with socket.socket(family) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as a listener does: only a live socket is in the way
        try:
            probe.bind((host, int(port)))
        except OSError as error:
            return error.errno == errno.EADDRINUSE
    return False


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for tests and throwaway hubs)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]
