"""Robots of a launch on other machines (`swarmrt launch --remote IDS`): which ids they are, the hub
endpoint they dial and the TLS files it takes, as the launch checks and prints them.

A remote robot is started by hand on its machine (the command `Launch.remote_command` prints);
a secure launch takes it on a tls/ endpoint with the hub's certificate (`check_listen`), and
with mutual TLS the launch's own processes show the certificates of the key directory
`swarmrt keys init` wrote (`mtls_files`).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Collection, Mapping

from swarmrt.config import ConfigError
from swarmrt.drivers.live.security import is_loopback
from swarmrt.drivers.live.session import Tls, endpoint_host


def remote_ids(text: str, robots: int) -> list[int]:
    """--remote 7-9 or 3,5,8-9 as sorted ids, each below `robots` and named once (ConfigError otherwise)."""
    ids: list[int] = []
    for part in text.split(","):
        match = re.fullmatch(r"(\d+)(?:-(\d+))?", part.strip(), re.ASCII)
        if match is None:
            raise ConfigError(f"--remote {text}: expected robot ids and ranges separated by commas, e.g. 7-9 or 3,5,8-9; got {part.strip()!r}")
        low = int(match[1])
        high = low if match[2] is None else int(match[2])
        if high < low:
            raise ConfigError(f"--remote {text}: the range {part.strip()} runs backwards (write {high}-{low})")
        if high >= robots:
            outside = str(high) if max(low, robots) == high else f"{max(low, robots)}-{high}"
            raise ConfigError(f"--remote {text}: robot{'s' if '-' in outside else ''} {outside} "
                              f"{'are' if '-' in outside else 'is'} not in this launch of {robots} robots (ids 0-{robots - 1})")
        twice = sorted(set(ids) & set(range(low, high + 1)))
        if twice:
            raise ConfigError(f"--remote {text}: robot {twice[0]} is named twice")
        ids.extend(range(low, high + 1))
    return sorted(ids)


def id_ranges(ids: Collection[int]) -> str:
    """Robot ids as a short list of runs, `3, 5, 7-9`, the way `--remote` takes them."""
    runs: list[list[int]] = []
    for robot in sorted(ids):
        if runs and robot == runs[-1][1] + 1:
            runs[-1][1] = robot
        else:
            runs.append([robot, robot])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


def remote_said(ids: Collection[int]) -> str:
    return f"remote robot{'s' if len(ids) > 1 else ''} {id_ranges(ids)}"


def certificate_names(cert: Path) -> list[str]:
    """The host names and addresses a server certificate is valid for (ValueError for a file that is not one)."""
    from cryptography import x509

    from swarmrt.keys import pki  # cryptography: only a TLS launch needs it

    try:
        return pki.server_names(x509.load_pem_x509_certificate(Path(cert).read_bytes()))
    except x509.ExtensionNotFound:
        return []
    except (OSError, ValueError) as error:
        raise ValueError(f"--tls-cert {cert}: not a PEM certificate ({error})") from None


def check_listen(endpoint: str, secure: bool, tls: Tls | None) -> None:
    """ValueError, naming the option and the fix, for a launch's --listen and hub TLS files that do not go together.

    A secure launch listens on plain loopback, or on tls/ with the hub's certificate; that
    certificate must name the host of the endpoint, which the remote robots dial and check.
    """
    address = endpoint.partition("/")[2]
    if endpoint.startswith("tls/"):
        if not secure:
            raise ValueError(f"--listen {endpoint} needs --secure USERS: a TLS hub still needs its users and access control")
        if tls is None or tls.cert is None:
            raise ValueError(f"--listen {endpoint} needs the hub's certificate: --tls-ca, --tls-cert and --tls-key (hub/ca.crt, "
                             "hub/hub.crt, hub/hub.key from `swarmrt keys init`); without them a secure launch's hub listens on "
                             "plain loopback only (tcp/127.0.0.1:PORT)")
        names, host = certificate_names(tls.cert), endpoint_host(endpoint)
        if host not in names:
            raise ValueError(f"--listen {endpoint}: the hub's certificate {tls.cert} names {', '.join(names) or 'no host'}, not {host}, "
                             f"and a robot dialling {host} refuses it: listen on a name it has, or renew it with "
                             f"`swarmrt keys rotate DIR hub --san {host}`")
    elif tls is not None:
        raise ValueError(f"--tls-ca, --tls-cert, --tls-key and --mtls are for a tls/ --listen, and --listen {endpoint} is not one: "
                         f"give --listen tls/ADDRESS:PORT for robots on other machines, or leave them out")
    elif secure and not is_loopback(endpoint):
        raise ValueError(
            f"--listen {endpoint}: a secure launch's hub listens on plain loopback only (tcp/127.0.0.1:PORT), where its own "
            f"processes are; for robots on other machines listen on tls/{address} with --tls-ca, --tls-cert and --tls-key "
            f"(from `swarmrt keys init DIR --san {endpoint_host(endpoint)}`), or reach a loopback hub through an SSH tunnel (docs/hub.md)"
        )


def mtls_files(tls: Tls, users: Mapping[str, str]) -> dict[str, Tls]:
    """{role: its client TLS files} for a hub with mutual TLS, for `users` {role: user}: from the key directory that holds
    the hub's certificate (`swarmrt keys init`: DIR/hub/hub.crt, DIR/<user>/client.crt, client.key, the certificate named
    as the user, as access control wants); ValueError naming a missing file."""
    assert tls.cert is not None
    root = Path(tls.cert).resolve().parent.parent
    files = {role: (root / user / "client.crt", root / user / "client.key") for role, user in users.items()}
    missing = next((path for pair in files.values() for path in pair if not path.is_file()), None)
    if missing is not None:
        raise ValueError(f"--mtls: the launch's own processes show their certificates too, from the key directory of --tls-cert "
                         f"(DIR/<user>/ beside DIR/hub/, as `swarmrt keys init` writes it), and {missing} is missing")
    return {role: Tls(tls.ca, cert, key) for role, (cert, key) in files.items()}


def tls_args(tls: Tls) -> list[str]:
    """The --tls-* options of a process's command line for these files."""
    return ["--tls-ca", str(tls.ca), *(["--tls-cert", str(tls.cert), "--tls-key", str(tls.key)] if tls.cert is not None else [])]
