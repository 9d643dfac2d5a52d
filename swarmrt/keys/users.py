"""The users file of a secure hub: Zenoh's usrpwd dictionary, one `user:password` a line (`swarmrt keys init` writes it)."""

from __future__ import annotations

from pathlib import Path


def read_dictionary(dictionary: str | Path) -> dict[str, str]:
    """{user: password} of a usrpwd dictionary file (ValueError on a line that is not `user:password`)."""
    users = {}
    for number, line in enumerate(Path(dictionary).read_text().splitlines(), start=1):
        if not line.strip():
            continue
        user, sep, password = line.partition(":")
        if not sep or not user or not password:
            raise ValueError(f"{dictionary}:{number}: expected `user:password`")
        users[user] = password
    return users
