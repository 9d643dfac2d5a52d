"""`swarmrt keys init DIR` and `swarmrt keys rotate DIR ROLE ...`: provision and renew a lab's keys (docs/security.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from swarmrt.config import ConfigError


def cmd_init(args: argparse.Namespace) -> int:
    from swarmrt.keys.lab import KeysError, init, manifest

    try:
        lab = init(args.dir, args.robots, args.san, force=args.force, days=args.days)
    except KeysError as error:
        raise ConfigError(f"swarmrt keys init: {error}") from None
    print(manifest(lab, hub_host=(args.san or ["127.0.0.1"])[0]))
    return 0


def cmd_rotate(args: argparse.Namespace) -> int:
    from swarmrt.keys.lab import KeysError, manifest, rotate

    if args.san and "hub" not in args.roles:
        raise ConfigError("swarmrt keys rotate: --san names the hub; it needs the role `hub`")
    try:
        lab = rotate(args.dir, args.roles, args.san, days=args.days)
    except KeysError as error:
        raise ConfigError(f"swarmrt keys rotate: {error}") from None
    print(f"renewed {', '.join(args.roles)} in {lab.root}; copy {lab.users} to the hub machine and restart the hub,")
    print("then copy each renewed role's directory (a robot's agent.key also to its Khepera) and restart its process.\n")
    from swarmrt.keys import pki

    # The commands name the hub as robots dial it: a name of its (maybe new) certificate, not a placeholder.
    names = args.san or pki.server_names(pki.load(lab.hub / "hub.key", lab.hub / "hub.crt").cert)
    print(manifest(lab, hub_host=names[0]))
    return 0


def add_commands(commands: argparse._SubParsersAction) -> None:
    """Register `keys init` and `keys rotate` on the `swarmrt` command."""
    from swarmrt.keys.lab import DEFAULT_SANS, LEAF_DAYS

    keys = commands.add_parser("keys", help="make and renew a lab's CA, certificates, passwords and robot MAC keys")
    actions = keys.add_subparsers(dest="action", required=True)

    init = actions.add_parser("init", help="a new key directory: CA, hub and client certificates, users.txt, one MAC key per robot")
    init.add_argument("dir", type=Path, help="the key directory to write")
    init.add_argument("--robots", type=int, required=True, help="robot ids are 0 .. robots-1")
    init.add_argument("--san", action="append", metavar="NAME",
                      help=f"a host name or IP address of the hub, repeatable (default {', '.join(DEFAULT_SANS)})")
    init.add_argument("--days", type=int, default=LEAF_DAYS, help=f"validity of the hub's and clients' certificates (default {LEAF_DAYS})")
    init.add_argument("--force", action="store_true", help="replace the keys of an existing directory")
    init.set_defaults(handler=cmd_init)

    rotate = actions.add_parser("rotate", help="renew some roles' secrets under the same CA (hub, robot<id>, world, observer, mocap)")
    rotate.add_argument("dir", type=Path, help="a key directory made by `swarmrt keys init`")
    rotate.add_argument("roles", nargs="+", metavar="ROLE", help="hub, robot<id> (a new id is added), world, observer or mocap")
    rotate.add_argument("--san", action="append", metavar="NAME", help="with `hub`: the hub's names (default: those of its old certificate)")
    rotate.add_argument("--days", type=int, default=LEAF_DAYS, help=f"validity of the new certificates (default {LEAF_DAYS})")
    rotate.set_defaults(handler=cmd_rotate)
