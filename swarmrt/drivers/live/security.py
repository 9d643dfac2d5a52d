"""Security of a hub run with `--secure`: every peer authenticates, may publish only as itself, and links off this machine are encrypted.

The user/password dictionary (Zenoh's usrpwd format, one `user:password` a line)
names who may connect; the user name decides the role:

| user | may publish | may subscribe |
|---|---|---|
| `robot<r>` | `tx/r`, `cmd/r`, `sense/r`, `log/r`, liveliness `alive/r` | `rx/r`, `sense/r`, `pose/r`, `stop`; may query `start` |
| `world*` | `pose/*`, `sense/*`, `log/world`, liveliness `alive/world` | `cmd/*`, `stop`; may query `start` |
| `mocap*` | `pose/*` (put and delete), `log/mocap`, liveliness `alive/mocap` | nothing |
| `observer*` | `stop`, and replies on `start` | everything of the swarm |

A real robot's bridge runs inside its robot process, so `robot<r>` covers both a
simulated robot and a real one (which publishes its own `sense/r` and gets its
`pose/r` from motion capture); a robot can only ever speak for itself.

Everything else coming in is denied; everything going out of the hub is
allowed. With mutual TLS, a user is also bound to its certificate: robot3's
password is good only on a link whose client certificate is named robot3.
A secure hub listens on plain TCP only on loopback; any other endpoint must be
`tls/`. docs/security.md has the threat model; docs/hub.md shows the rules.
"""

from __future__ import annotations

import ipaddress
import json
from pathlib import Path
from typing import Any, Sequence

from swarmrt.config import ConfigError
from swarmrt.drivers.live.session import HUB, Keys, Tls, endpoint_host
from swarmrt.keys.users import read_dictionary

ALL_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]


def launch_credentials(dictionary: str | Path, robots: int, services: Sequence[str] = ("world", "observer")) -> dict[str, tuple[str, str]]:
    """Who each process of a secure launch logs in as: "robot<r>" for robot r, and for each of
    `services` (the launch's other processes: "world", "observer" for the launcher, "mocap")
    the dictionary's first user whose name starts with it; ValueError naming what the dictionary lacks."""
    users = read_dictionary(dictionary)
    picked = {f"robot{r}": f"robot{r}" for r in range(robots)}
    for role in services:
        picked[role] = next((user for user in users if user.startswith(role)), role)
    missing = sorted(user for user in picked.values() if user not in users)
    if missing:
        raise ValueError(f"{dictionary}: a secure launch of {robots} robots needs users {', '.join(missing)}")
    return {role: (user, users[user]) for role, user in picked.items()}


def _rule(rule_id: str, messages: list[str], key_exprs: list[str], flow: str = "ingress") -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": key_exprs}


def robot_of_user(user: str) -> int | None:
    """The robot whose keys a user name gives (robot<r>: r), or None."""
    return int(user[5:]) if user.startswith("robot") and user[5:].isdigit() else None


def check_certificate(credentials: tuple[str, str] | None, tls: Tls | None) -> None:
    """ConfigError (of --tls-cert) unless a client certificate, if any, bears the login's user name: with --mtls the
    hub grants a user's rights only on a link whose certificate is named as the user, and denies every message of
    any other link without telling it (another role's client.crt, say robot2's for robot 3)."""
    if credentials is None or tls is None or tls.cert is None:
        return
    from cryptography import x509

    try:
        cert = x509.load_pem_x509_certificate(Path(tls.cert).read_bytes())
    except (OSError, ValueError):
        raise ConfigError(f"--tls-cert {tls.cert}: not a PEM certificate (give the client.crt of this role's key directory)") from None
    names = [str(attribute.value) for attribute in cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)]
    if credentials[0] not in names:
        raise ConfigError(f"--tls-cert {tls.cert} is {names[0] if names else 'no user'}'s certificate, and --auth logs in as "
                          f"{credentials[0]!r}: a hub with --mtls would deny everything it sends; give {credentials[0]}/client.crt "
                          "and client.key")


def check_login(role: str, robot: int | None, credentials: tuple[str, str] | None, tls: Tls | None = None) -> None:
    """ConfigError (of --auth) unless `credentials` (user, password), if any, log a process in as its role, so that
    access control lets it speak: robot r's process as robot<r>, the world as world*, motion
    capture as mocap*. The hub denies a wrong login's every message without telling it, so a
    process that would otherwise run deaf and mute is stopped here, naming both users."""
    if credentials is None:
        return
    user = credentials[0]
    if robot is not None:
        if robot_of_user(user) != robot:
            raise ConfigError(f"--auth: robot {robot} must log in as robot{robot}, but its credentials are user {user!r}: "
                             f"the hub's access control would deny everything it sends")
    elif not user.startswith(role):
        raise ConfigError(f"--auth: the {role} process must log in as a {role}* user, but its credentials are user {user!r}: "
                         f"the hub's access control would deny everything it sends")
    check_certificate(credentials, tls)


def _role_rules(user: str, keys: Keys, robots: int) -> list[dict[str, Any]]:
    """The ingress rules of one user, from its name (ValueError for a name with no role)."""
    r = robot_of_user(user)
    if r is not None and r < robots:
        return [
            _rule(f"{user}-put", ["put"], [keys.of(kind, r) for kind in ("tx", "cmd", "sense", "log")]),
            _rule(f"{user}-token", ["liveliness_token"], [keys.of("alive", r)]),
            _rule(f"{user}-subscribe", ["declare_subscriber"], [*(keys.of(kind, r) for kind in ("rx", "sense", "pose")), keys.stop]),
            _rule(f"{user}-query", ["query"], [keys.start]),
            # A real robot's process holds its robot still while the hub is gone (robot_process).
            _rule(f"{user}-hub", ["declare_liveliness_subscriber", "liveliness_query"], [keys.of("alive", HUB)]),
            _rule(f"{user}-hub-token", ["liveliness_token"], [keys.of("alive", HUB)], flow="egress"),
        ]
    if user.startswith("world"):
        return [
            _rule(f"{user}-put", ["put"], [keys.of("pose"), keys.of("sense"), keys.of("log", "world")]),
            _rule(f"{user}-token", ["liveliness_token"], [keys.of("alive", "world")]),
            _rule(f"{user}-subscribe", ["declare_subscriber"], [keys.of("cmd"), keys.stop]),
            _rule(f"{user}-query", ["query"], [keys.start]),
        ]
    if user.startswith("mocap"):
        return [
            _rule(f"{user}-pose", ["put", "delete"], [keys.of("pose")]),  # delete: a lost body's pose is withdrawn
            _rule(f"{user}-log", ["put"], [keys.of("log", "mocap")]),
            _rule(f"{user}-token", ["liveliness_token"], [keys.of("alive", "mocap")]),
        ]
    if user.startswith("observer"):
        everything = [f"{keys.prefix}/**"]
        return [
            _rule(f"{user}-watch", ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"], everything),
            _rule(f"{user}-tokens", ["liveliness_token"], everything, flow="egress"),
            _rule(f"{user}-start", ["declare_queryable", "reply"], [keys.start]),
            _rule(f"{user}-stop", ["put"], [keys.stop]),
        ]
    if user.startswith("robot") and user[5:].isdigit():
        raise ValueError(f"user {user!r} has no role in a swarm of {robots} robots (ids 0 .. {robots - 1}): give the hub "
                         f"--robots {int(user[5:]) + 1} or more, or leave {user} out of the users file")
    raise ValueError(f"user {user!r} has no role: expected robot<id> (id < {robots}), world*, mocap* or observer*")


def access_control(usernames: list[str], swarm: str, robots: int, certificates: bool = False) -> dict[str, Any]:
    """Zenoh's `access_control` section for these users of swarm `swarm` with robot ids 0 .. robots-1.

    With `certificates` (mutual TLS), a user's rules apply only on a link whose client
    certificate's common name is the user name too (`swarmrt keys` names them so).
    """
    keys = Keys(swarm)
    # What the hub sends is what each may subscribe to, except liveliness tokens: a client that comes
    # in as a Zenoh router is sent every token of the routing table, whatever it subscribed, so those
    # leave the hub only to the roles that may watch them (_role_rules).
    rules = [_rule("hub-out", [m for m in ALL_MESSAGES if m != "liveliness_token"], [f"{keys.prefix}/**"], flow="egress")]
    subjects = [{"id": "everyone", "usernames": list(usernames)}]
    policies = [{"id": "hub-out", "rules": ["hub-out"], "subjects": ["everyone"]}]
    for user in usernames:
        own = _role_rules(user, keys, robots)
        rules.extend(own)
        subjects.append({"id": user, "usernames": [user], **({"cert_common_names": [user]} if certificates else {})})
        policies.append({"id": user, "rules": [rule["id"] for rule in own], "subjects": [user]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def example_access_control(users_file: str | Path, robots: int = 3) -> str:
    """The text of `hub_profiles/access_control.example.json5`: the rules `swarmrt hub --secure` builds
    for the example users (tests/test_live_security.py keeps the shipped copy current)."""
    head = (f"// Generated by swarmrt.drivers.live.security.access_control for {Path(users_file).name}, swarm \"default\", {robots} robots.\n"
            "// `swarmrt hub --secure USERS` builds this from the user file itself; this copy is for reading and review.\n"
            "// With --mtls each subject also lists \"cert_common_names\": [its user name].\n")
    return head + json.dumps({"access_control": access_control(list(read_dictionary(users_file)), "default", robots)}, indent=2) + "\n"


def is_loopback(endpoint: str) -> bool:
    """Whether a Zenoh endpoint (`proto/host:port`, maybe with ?config or #metadata) is on a loopback address."""
    host = endpoint_host(endpoint)
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name other than localhost may resolve anywhere


def check_endpoints(listen: list[str], tls: Tls | None) -> None:
    """ValueError, saying how to fix it, for a secure hub's endpoints that would leave traffic readable.

    Runs before the hub opens anything, so a refused endpoint is never bound.
    """
    encrypted = [endpoint for endpoint in listen if endpoint.startswith("tls/")]
    for endpoint in listen:
        if endpoint not in encrypted and not is_loopback(endpoint):
            address = endpoint.partition("/")[2]
            raise ValueError(
                f"--listen {endpoint} is not loopback, and a plain link there would show the swarm's traffic and passwords "
                f"to anyone on that network: listen on tls/{address} with --tls-ca, --tls-cert and --tls-key "
                "(make them with `swarmrt keys init DIR --san HOST`), or on tcp/127.0.0.1 for processes of this machine"
            )
    if encrypted and (tls is None or tls.cert is None):
        raise ValueError(f"--listen {encrypted[0]} needs the hub's certificate: --tls-ca, --tls-cert and --tls-key (from `swarmrt keys init`)")
    if tls is not None and not encrypted:
        raise ValueError("--tls-ca/--tls-cert/--tls-key are for tls/ endpoints, and no --listen endpoint is tls/")
    if tls is not None and tls.mutual and len(encrypted) < len(listen):
        plain = next(endpoint for endpoint in listen if endpoint not in encrypted)
        raise ValueError(f"--mtls identifies every peer by its certificate, and --listen {plain} has none: listen on tls/ only")


def check_hub_certificate(listen: list[str], tls: Tls) -> None:
    """ValueError, saying how to fix it, for hub TLS files that would start a hub no client can reach: a CA file or
    certificate that is not a PEM certificate, a client's certificate (`client.crt`) in place of the hub's, a hub
    certificate that the given CA did not sign, or one that names only addresses and none of a tls/ endpoint's."""
    from cryptography import x509
    from cryptography.exceptions import InvalidSignature
    from cryptography.x509.oid import ExtendedKeyUsageOID

    from swarmrt.keys import pki

    def certificate(option: str, path: Path) -> x509.Certificate:
        try:
            return x509.load_pem_x509_certificate(Path(path).read_bytes())
        except ValueError:
            raise ValueError(f"{option} {path} is not a PEM certificate: give the ca.crt and hub.crt that `swarmrt keys init` "
                             "wrote in DIR/hub/") from None

    ca = certificate("--tls-ca", tls.ca)
    if tls.cert is None:
        return
    cert = certificate("--tls-cert", tls.cert)
    common = cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)
    try:
        usages = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    except x509.ExtensionNotFound:
        usages = None
    if usages is not None and ExtendedKeyUsageOID.SERVER_AUTH not in usages:
        named = f" (of {common[0].value})" if common else ""
        raise ValueError(f"--tls-cert {tls.cert} is a client's certificate{named}, and clients refuse it from a hub: give the hub's, "
                         "DIR/hub/hub.crt with its hub.key")
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):  # another issuer's name, or its signature
        raise ValueError(f"--tls-cert {tls.cert} is not signed by --tls-ca {tls.ca}, so the clients that trust that CA refuse it: "
                         "give the ca.crt, hub.crt and hub.key of one key directory (DIR/hub/)") from None
    try:
        names = pki.server_names(cert)
    except x509.ExtensionNotFound:
        names = []
    addresses = set()
    for name in names:
        try:
            addresses.add(ipaddress.ip_address(name))
        except ValueError:
            return  # a host name: clients may dial the hub by it, whatever address it listens on
    for endpoint in listen:
        if not endpoint.startswith("tls/"):
            continue
        host = endpoint_host(endpoint)
        try:
            address = ipaddress.ip_address(host)
        except ValueError:
            continue
        if not address.is_unspecified and address not in addresses:
            raise ValueError(f"--listen {endpoint}: the hub's certificate {tls.cert} names {', '.join(names) or 'no host'}, not {host}, "
                             f"and a client dialling {host} refuses it: listen on an address it names, or renew it with "
                             f"`swarmrt keys rotate DIR hub --san {host}`")


def hub_security(dictionary: str | Path, swarm: str, robots: int, listen: list[str] | None = None, tls: Tls | None = None) -> dict[str, Any]:
    """Extra Zenoh config of a secure hub: usrpwd authentication against `dictionary`, the access control,
    and TLS on its `tls/` endpoints (ValueError for endpoints `check_endpoints` refuses)."""
    check_endpoints(list(listen or ()), tls)
    if tls is not None:
        check_hub_certificate(list(listen or ()), tls)
    dictionary = Path(dictionary).resolve()
    mutual = tls is not None and tls.mutual
    return {
        "transport/auth/usrpwd/dictionary_file": str(dictionary),
        "access_control": access_control(list(read_dictionary(dictionary)), swarm, robots, certificates=mutual),
        **(tls.settings("router") if tls is not None else {}),
    }
