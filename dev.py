#!/usr/bin/env python3
"""Set up (or refresh) the local virtual environment, then run a project command.

    python3 dev.py demo        run the demo swarm and print its summary
    python3 dev.py test        run the whole test suite
    python3 dev.py swarmrt ... run any swarmrt command inside the environment, in the
                               current directory (so its file arguments are yours)

Needs only Python >= 3.11 with pip and venv. The environment lives in .venv and
is reinstalled only when pyproject.toml changes, so repeated runs start at once.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
STAMP = VENV / ".swarmrt-installed"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")


def _wanted_stamp() -> str:
    # The C speedups are built by the install: a changed source is a reinstall, as a changed pyproject.toml is.
    sources = [ROOT / "pyproject.toml", ROOT / "setup.py", *sorted((ROOT / "swarmrt").rglob("*.c"))]
    digest = hashlib.sha256(b"".join(path.read_bytes() for path in sources)).hexdigest()
    return f"{digest} {sys.version_info.major}.{sys.version_info.minor}"


def ensure_environment() -> None:
    if sys.version_info < (3, 11):
        sys.exit(f"swarmrt needs Python >= 3.11, this is {sys.version.split()[0]}")
    if STAMP.exists() and STAMP.read_text() == _wanted_stamp():
        return
    if not (BIN / "python").exists():
        print("dev.py: creating .venv", flush=True)
        venv.create(VENV, with_pip=True)
    print("dev.py: installing swarmrt and its dependencies into .venv", flush=True)
    pip = [str(BIN / "python"), "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "install", "--upgrade", "pip"], check=True)
    subprocess.run([*pip, "install", "-e", f"{ROOT}[test]"], check=True)
    STAMP.write_text(_wanted_stamp())


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in {"demo", "test", "swarmrt"}:
        print(__doc__.strip())
        return 2
    ensure_environment()
    command, rest = argv[0], argv[1:]
    # The tests run from the repository (their paths and pytest's settings are its); a swarmrt
    # command runs where it was typed, so its file arguments (script.py, --out DIR) are the caller's.
    cwd = ROOT if command == "test" else None
    if command == "test":
        args = [str(BIN / "python"), "-m", "pytest", *rest]
    elif command == "demo":
        args = [str(BIN / "swarmrt"), "demo", *rest]
    else:
        args = [str(BIN / "swarmrt"), *rest]
    return subprocess.run(args, cwd=cwd).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
