"""The fork server: live processes forked from one preloaded template share nothing that matters."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

from swarmrt.config import validate
from swarmrt.drivers.live.forkserver import ForkServer
from swarmrt.drivers.live.launcher import Launch
from swarmrt.drivers.live.session import free_loopback_port
from live_harness import wait_for

pytestmark = pytest.mark.slow

# The template loads this script once (to preload its imports): a robot that saw the template's
# or a sibling's module would find `owner` already set, or `loads` above one.
GLOBALS_SCRIPT = '''
owner = None
loads = 0
loads += 1

def init(robot):
    global owner
    robot.log("owner_before", repr(owner))
    robot.log("loads", loads)
    owner = robot.id

def step(robot):
    robot.log("owner", owner)
'''


def test_forked_robots_each_have_their_own_module_instance_and_session(tmp_path: Path) -> None:
    script = tmp_path / "globals.py"
    script.write_text(GLOBALS_SCRIPT)
    config = validate({"run": {"robots": 3, "duration": 1.0, "rate": 10.0}})
    launch = Launch(script, config, endpoint=f"tcp/127.0.0.1:{free_loopback_port()}", status_to=None)
    summary = launch.run()
    assert summary["live_robots_reported"] == 3 and summary["script_errors"] == 0
    rows = launch.recorder.rows
    for robot in range(3):
        assert {v for _, r, n, v in rows if r == robot and n == "owner_before"} == {"None"}
        assert {v for _, r, n, v in rows if r == robot and n == "loads"} == {1}
        assert {v for _, r, n, v in rows if r == robot and n == "owner"} == {robot}
    statuses = [launch._observed.status[str(robot)] for robot in range(3)]
    assert len({s["pid"] for s in statuses}) == 3 and str(os.getpid()) not in {s["pid"] for s in statuses}
    assert len({s["session"] for s in statuses}) == 3 and all(statuses[i]["session"] for i in range(3))


def test_children_report_their_exit_and_die_with_the_template(tmp_path: Path) -> None:
    script = tmp_path / "idle.py"
    script.write_text("def step(robot):\n    pass\n")
    server = ForkServer(script, dict(os.environ))
    try:
        # `robot --help` exits at once with status 0; a robot with no hub waits for one.
        quick = server.fork(["robot", "--help"], dict(os.environ))
        assert quick.wait(30.0) == 0
        waiting = server.fork(["robot", "--id", "0", str(script), "--hub", f"tcp/127.0.0.1:{free_loopback_port()}"], dict(os.environ))
        assert waiting.poll() is None
        # Every fork's command line is the template's: its name in ps says which process it is.
        assert wait_for(lambda: Path(f"/proc/{waiting.pid}/comm").read_text().strip() == "swarmrt robot0", timeout=10)
        waiting.kill()
        assert waiting.wait(30.0) == -signal.SIGKILL
        orphan = server.fork(["robot", "--id", "1", str(script), "--hub", f"tcp/127.0.0.1:{free_loopback_port()}"], dict(os.environ))
    finally:
        server.close()  # ends the children still running
    assert wait_for(lambda: not Path(f"/proc/{orphan.pid}").exists() or _is_zombie(orphan.pid), timeout=30.0)


def _is_zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True
