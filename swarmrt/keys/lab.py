"""A lab's key directory: what `swarmrt keys init` writes, what `rotate` renews, and which machine needs which file.

    DIR/ca/ca.key, ca.crt          the lab CA (ca.key stays on the provisioning machine, offline)
    DIR/hub/                       ca.crt, hub.crt, hub.key, users.txt (every role's password)
    DIR/<role>/                    ca.crt, client.crt, client.key, auth.txt (`user:password`)
    DIR/robot<r>/agent.key         robot r's 32-byte MAC key (agent/PROTOCOL.md), also on the Khepera

Roles: robot0 .. robot<N-1>, world, observer (the launcher and viewers) and mocap. A role
directory is all one process needs, so each is copied as a whole to the machine that runs it.
Secret files are written with mode 0600.
"""

from __future__ import annotations

import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from swarmrt.bodies.agent_protocol import new_key
from swarmrt.keys import pki
from swarmrt.keys.users import read_dictionary

SERVICE_ROLES = ("world", "observer", "mocap")
DEFAULT_SANS = ("127.0.0.1", "localhost")
CA_DAYS = 3650
LEAF_DAYS = 365


class KeysError(Exception):
    """A key directory that cannot be written or read as asked (the message says how to fix it)."""


@dataclass(frozen=True)
class LabDir:
    """The paths of one key directory."""

    root: Path

    @property
    def ca(self) -> Path:
        return self.root / "ca"

    @property
    def hub(self) -> Path:
        return self.root / "hub"

    @property
    def users(self) -> Path:
        return self.hub / "users.txt"

    def role(self, role: str) -> Path:
        return self.root / role

    def roles(self) -> list[str]:
        """The client roles present, robots by id first."""
        robots = sorted((p.name for p in self.root.glob("robot*") if p.name[5:].isdigit()), key=lambda name: int(name[5:]))
        return robots + [role for role in SERVICE_ROLES if self.role(role).is_dir()]


def robot_role(robot: int) -> str:
    return f"robot{robot}"


def check_role(role: str) -> None:
    """ValueError unless `role` is robot<id>, a service role or hub."""
    if not (role == "hub" or role in SERVICE_ROLES or (role.startswith("robot") and role[5:].isdigit())):
        raise ValueError(f"unknown role {role!r}: expected hub, robot<id>, {', '.join(SERVICE_ROLES)}")


def _write(path: Path, data: bytes | str, secret: bool = False) -> None:
    """Write a file; a secret one is created 0600 before any byte is in it."""
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    if isinstance(data, str):
        data = data.encode()
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC
    fd = os.open(path, flags, 0o600 if secret else 0o644)
    with os.fdopen(fd, "wb") as file:
        os.fchmod(file.fileno(), 0o600 if secret else 0o644)
        file.write(data)


def _password() -> str:
    return secrets.token_urlsafe(24)


def _read_users(lab: LabDir) -> dict[str, str]:
    return read_dictionary(lab.users)


def _write_users(lab: LabDir, users: dict[str, str]) -> None:
    _write(lab.users, "".join(f"{user}:{password}\n" for user, password in users.items()), secret=True)


def _load_ca(lab: LabDir) -> pki.Issued:
    if not lab.users.is_file():
        raise KeysError(f"{lab.root} is not a key directory (it has no {lab.users.relative_to(lab.root)}): "
                        f"make one with `swarmrt keys init {lab.root} --robots N`")
    if not (lab.ca / "ca.key").is_file():
        # The usual reason: it is kept offline, as docs/security.md says. `init --force` would replace every key.
        raise KeysError(f"{lab.ca / 'ca.key'} is missing: rotate signs the new certificates with the lab CA's key; put back "
                        f"the ca/ca.key kept offline (with its ca.crt) and run rotate again")
    try:
        return pki.load(lab.ca / "ca.key", lab.ca / "ca.crt")
    except (OSError, ValueError) as error:
        raise KeysError(f"{lab.ca}: cannot read the lab CA ({error}): ca/ca.key and ca/ca.crt must be those "
                        f"`swarmrt keys init` wrote") from None


def _issue_hub(lab: LabDir, ca: pki.Issued, sans: list[str], days: int) -> None:
    try:
        hub = pki.issue(ca, "hub", days, server_names=sans)
    except ValueError as error:
        raise KeysError(f"--san: {error}") from None
    _write(lab.hub / "ca.crt", ca.cert_pem())
    _write(lab.hub / "hub.crt", hub.cert_pem())
    _write(lab.hub / "hub.key", hub.key_pem(), secret=True)


def _issue_role(lab: LabDir, ca: pki.Issued, role: str, users: dict[str, str], days: int) -> None:
    """New certificate, key and password for a client role (and a new MAC key for a robot)."""
    folder = lab.role(role)
    client = pki.issue(ca, role, days)
    users[role] = _password()
    _write(folder / "ca.crt", ca.cert_pem())
    _write(folder / "client.crt", client.cert_pem())
    _write(folder / "client.key", client.key_pem(), secret=True)
    _write(folder / "auth.txt", f"{role}:{users[role]}\n", secret=True)
    if role.startswith("robot"):
        _write(folder / "agent.key", new_key().hex() + "\n", secret=True)


def init(root: Path, robots: int, sans: list[str] | None = None, *, force: bool = False, days: int = LEAF_DAYS) -> LabDir:
    """Write a new key directory for robots 0 .. robots-1 (KeysError if it exists, unless `force`)."""
    if robots < 1 or days < 1:
        raise KeysError(f"--robots and --days must be at least 1, got {robots} and {days}")
    sans = list(sans or DEFAULT_SANS)
    try:
        pki.subject_alt_names(sans)  # before any file: a refused name leaves no half-made directory behind
    except ValueError as error:
        raise KeysError(f"--san: {error}") from None
    lab = LabDir(Path(root))
    if lab.root.exists() and not lab.root.is_dir():
        raise KeysError(f"{lab.root} is a file, not a directory: name a new directory for the keys")
    if lab.root.exists() and any(lab.root.iterdir()) and not force:
        raise KeysError(f"{lab.root} is not empty: it may hold the keys of a running lab. Pass --force to replace every key in it")
    if force and lab.root.exists():
        _remove_generated(lab)
    lab.root.mkdir(mode=0o700, parents=True, exist_ok=True)
    lab.root.chmod(0o700)  # only its owner may even list which roles it holds
    ca = pki.new_ca("swarmrt lab CA", CA_DAYS)
    _write(lab.ca / "ca.crt", ca.cert_pem())
    _write(lab.ca / "ca.key", ca.key_pem(), secret=True)
    _issue_hub(lab, ca, sans, days)
    users: dict[str, str] = {}
    for role in [robot_role(r) for r in range(robots)] + list(SERVICE_ROLES):
        _issue_role(lab, ca, role, users, days)
    _write_users(lab, users)
    return lab


def _remove_generated(lab: LabDir) -> None:
    """Delete the files `init` writes, so old robots do not survive a smaller `init --force`."""
    for folder in [lab.ca, lab.hub] + [lab.role(role) for role in lab.roles()]:
        for name in ("ca.key", "ca.crt", "hub.crt", "hub.key", "users.txt", "client.crt", "client.key", "auth.txt", "agent.key"):
            (folder / name).unlink(missing_ok=True)
        if folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()


def rotate(root: Path, roles: list[str], sans: list[str] | None = None, days: int = LEAF_DAYS) -> LabDir:
    """New secrets for `roles`, signed by the existing CA: a client role gets a new certificate, key and
    password (a robot also a new MAC key; a robot id not yet in the directory is added); `hub` gets a new
    server certificate (for `sans`, default the old certificate's names). users.txt is updated."""
    if days < 1:
        raise KeysError(f"--days must be at least 1, got {days}")
    lab = LabDir(Path(root))
    for role in roles:
        try:
            check_role(role)
        except ValueError as error:
            raise KeysError(str(error)) from None
    if sans:
        try:
            pki.subject_alt_names(sans)  # before any role is renewed: users.txt must stay in step with each auth.txt
        except ValueError as error:
            raise KeysError(f"--san: {error}") from None
    ca = _load_ca(lab)
    users = _read_users(lab)
    for role in roles:
        if role == "hub":
            _issue_hub(lab, ca, list(sans or pki.server_names(pki.load(lab.hub / "hub.key", lab.hub / "hub.crt").cert)), days)
        else:
            _issue_role(lab, ca, role, users, days)
    _write_users(lab, users)
    return lab


def manifest(lab: LabDir, hub_host: str = "HUB") -> str:
    """Which files go to which machine, and the command line each machine runs."""
    robots = [role for role in lab.roles() if role.startswith("robot")]
    services = [role for role in lab.roles() if not role.startswith("robot")]
    root = lab.root
    hub = f"tls/{hub_host}:7447"

    def client_flags(role: str) -> str:
        folder = root / role
        return f"--hub {hub} --auth {folder}/auth.txt --tls-ca {folder}/ca.crt --tls-cert {folder}/client.crt --tls-key {folder}/client.key"

    count = max(int(r[5:]) for r in robots) + 1 if robots else 0
    hub_files = f"--tls-ca {lab.hub}/ca.crt --tls-cert {lab.hub}/hub.crt --tls-key {lab.hub}/hub.key --mtls"
    lines = [
        f"Key directory {root} (secret files are mode 0600; copy them with scp or a USB stick, never by e-mail or chat).",
        "",
        f"Keep offline (only `swarmrt keys rotate` needs it): {lab.ca / 'ca.key'}",
        "",
        f"Hub machine: copy {lab.hub}/ (ca.crt, hub.crt, hub.key, users.txt), then run",
        f"  swarmrt hub --listen tls/{hub_host}:7447 --robots {count} --secure {lab.users} \\",
        f"    {hub_files}",
        "",
        "Or one launch on the hub machine (the hub, the world and every robot but the --remote ones, which are started by hand",
        "elsewhere): copy hub/ and, beside it (--mtls takes its processes' certificates from there), world/, observer/ and",
        "the robot<r>/ of the robots it runs; each remote robot's machine gets its robot<r>/ and runs the command the launch prints",
        f"  swarmrt launch SCRIPT --robots {count} --remote IDS --listen tls/{hub_host}:7447 --secure {lab.users} \\",
        f"    {hub_files}",
        "",
        "Each Khepera IV r: copy robot<r>/agent.key only (the agent's --key-file), e.g.",
        f"  scp {root}/robot0/agent.key root@kh4-00:swarmrt-agent.key   # then: swarmrt-agent --key-file swarmrt-agent.key",
        "",
        "The lab PC that runs the robot processes (the bridges) and the other roles: copy the role's directory, then",
        "(every process started by hand also takes the run's common start: --start EPOCH, the same for all)",
    ]
    for role in robots[:1] + services:
        if role == "observer":
            lines.append(f"  {role}/: the launcher's and viewers' login: {client_flags(role)}")
            continue
        command = "mocap --config MOCAP.toml" if role == "mocap" else role
        if role.startswith("robot"):
            command = f"robot --id {role[5:]} SCRIPT --body khepera:KHEPERA:4950 --body-key {root / role}/agent.key"
        lines.append(f"  {role}/: swarmrt {command} {client_flags(role)}")
    if len(robots) > 1:
        lines.append(f"  ... and likewise {', '.join(robots[1:])} (robot<r>/ holds robot r's agent.key for its bridge)")
    lines.append("")
    lines.append(f"Lost a machine or a file? `swarmrt keys rotate {root} ROLE ...` renews that role's secrets (docs/security.md).")
    return "\n".join(lines)
