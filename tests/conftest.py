"""Fixtures shared by several test files."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

AGENT_SOURCE = Path(__file__).parents[1] / "agent" / "khepera"


@pytest.fixture(scope="session")
def build(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The host agent and the codec tool, built with the tree's Makefile."""
    if shutil.which("make") is None or shutil.which("gcc") is None:
        pytest.fail("building the C agent needs make and gcc (apt install gcc make)")
    out = tmp_path_factory.mktemp("agent-build")
    result = subprocess.run(
        ["make", "-j2", "-C", str(AGENT_SOURCE), "host", "host-test", f"OUT={out}"], capture_output=True, text=True
    )
    if result.returncode != 0:
        pytest.fail(f"make host host-test failed:\n{result.stdout}\n{result.stderr}")
    return out
