"""Fixtures shared by several test files."""

from __future__ import annotations

import faulthandler
import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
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


# pytest-timeout's alarm fails a test that runs past its timeout and still runs the test's teardown, which ends
# its processes. It cannot interrupt a test stuck where Python never runs (native code holding the GIL), nor a
# teardown that hangs after it fired: CI would wait to its own limit. faulthandler's watchdog is a C thread. A
# margin past the timeout, it writes every thread's stack and ends the process: xdist reports the worker
# crashed and goes on, and the summary shows the stacks.
WATCHDOG_MARGIN_S = 60
_WATCHDOG_DIR = pytest.StashKey[Path]()
_WATCHDOG_FILE = pytest.StashKey[object]()


def pytest_configure(config: pytest.Config) -> None:
    workerinput = getattr(config, "workerinput", None)
    if workerinput is None:  # the controller, or the only process (-n 0): its stderr is the terminal
        config.stash[_WATCHDOG_DIR] = Path(tempfile.mkdtemp(prefix="swarmrt-tests-watchdog-"))
        config.stash[_WATCHDOG_FILE] = os.fdopen(os.dup(2), "w")
    else:  # an xdist worker: its stderr reaches no one, so a file the controller prints
        path = Path(workerinput["swarmrt_watchdog_dir"]) / f"{workerinput['workerid']}-{os.getpid()}.txt"
        config.stash[_WATCHDOG_FILE] = path.open("w")


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node) -> None:  # xdist, in the controller: where its workers write
    node.workerinput["swarmrt_watchdog_dir"] = str(node.config.stash[_WATCHDOG_DIR])


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    marker = item.get_closest_marker("timeout")
    given = item.config.getoption("timeout")  # --timeout S, over the ini's
    timeout = float(marker.args[0] if marker and marker.args else given if given is not None else item.config.getini("timeout") or 0)
    if not timeout:
        return (yield)
    out = item.config.stash[_WATCHDOG_FILE]
    if hasattr(item.config, "workerinput"):  # a worker's own file names the test (on stderr, the stack does)
        out.seek(0)
        out.truncate()
        out.write(f"{item.nodeid} ran past its {timeout:g} s timeout and {WATCHDOG_MARGIN_S} s more:\n")
        out.flush()
    faulthandler.dump_traceback_later(timeout + WATCHDOG_MARGIN_S, exit=True, file=out)
    try:
        return (yield)
    finally:
        faulthandler.cancel_dump_traceback_later()


def pytest_unconfigure(config: pytest.Config) -> None:
    out = config.stash.get(_WATCHDOG_FILE, None)
    if out is not None:
        out.close()
        if hasattr(config, "workerinput"):
            Path(out.name).unlink()  # it ended by itself: nothing to show


def pytest_terminal_summary(terminalreporter, config: pytest.Config) -> None:
    directory = config.stash.get(_WATCHDOG_DIR, None)
    if directory is None:
        return
    for path in sorted(directory.glob("*.txt")):
        text = path.read_text()
        if "Timeout (" in text:  # faulthandler's line: the watchdog fired in that worker
            terminalreporter.section(f"watchdog ({path.stem})", sep="=", red=True)
            terminalreporter.write(text)
    shutil.rmtree(directory, ignore_errors=True)
