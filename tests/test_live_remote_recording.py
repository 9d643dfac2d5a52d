"""A recorded launch with a remote robot: the launcher logs that robot's script metrics into the recording.

A remote robot (started by hand on another machine; here, on loopback, from the command the
launch prints) cannot reach the recording's collector on 127.0.0.1, so the launcher logs the
metric rows of its reports for it, on the paths and slot times a local robot's own sink uses.
"""

from __future__ import annotations

import shlex
import subprocess
import sys
import threading

import numpy as np
import pytest
from live_harness import wait_for, wall_time_series
from rerun.chunk import RrdReader

from swarmrt.bundled import SCRIPTS
from swarmrt.config import validate
from swarmrt.drivers.live.launcher import Launch
from swarmrt.drivers.live.session import free_loopback_port

pytestmark = pytest.mark.slow

GOSSIP = SCRIPTS.path("gossip")
LIVE_CLI = [sys.executable, "-m", "swarmrt.drivers.live.cli"]
ROBOTS, DURATION, SEED, FAIL_AT = 2, 3.0, 4, 25


class _Said:
    """A status stream the launch writes to from its thread; the test reads what it said."""

    def __init__(self) -> None:
        self.text = ""

    def write(self, text: str) -> None:
        self.text += text

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return False


def test_the_recording_holds_a_remote_robots_metrics_and_script_error_logged_by_the_launcher(tmp_path):
    rrd, said = tmp_path / "run.rrd", _Said()
    script = tmp_path / "gossip.py"  # gossip, whose robot 1 fails in its last half second (both robots run it)
    script.write_text(GOSSIP.read_text() + f"\n    if robot.id == 1 and robot.step_count == {FAIL_AT}:\n        raise RuntimeError('boom')\n")
    config = validate({"run": {"robots": ROBOTS, "duration": DURATION, "seed": SEED}})
    # The run's configuration as `swarmrt launch --robots 2 --duration 3 --seed 4` hands it to the printed command.
    remote_args = ["--set", f"run.robots={ROBOTS}", "--set", f"run.duration={DURATION}", "--set", f"run.seed={SEED}"]
    launch = Launch(script, config, endpoint=f"tcp/127.0.0.1:{free_loopback_port()}", status_to=said, rrd=rrd,
                    remote=[1], remote_args=remote_args, remote_timeout=60.0)
    runner = threading.Thread(target=launch.run)
    remote = None
    runner.start()
    try:
        assert wait_for(lambda: "  swarmrt robot --id ID " in said.text, timeout=60), said.text
        [hint] = [line.strip() for line in said.text.splitlines() if line.startswith("  swarmrt robot --id ID ")]
        remote = subprocess.Popen([*LIVE_CLI, "robot", "--id", "1", *shlex.split(hint)[4:]],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        assert wait_for(lambda: not runner.is_alive(), timeout=90), said.text
        assert remote.wait(timeout=20) == 0  # it took the run's start and duration from the launcher
    finally:
        if remote is not None and remote.poll() is None:
            remote.kill()
            remote.wait()
        for child in launch.children:  # a launch that hung: its processes go with the test
            if child.process.poll() is None:
                child.process.kill()
                child.process.wait()
        if launch.collector is not None and launch.collector.process.poll() is None:
            launch.collector.process.kill()
            launch.collector.process.wait()
        runner.join(30)
    assert not runner.is_alive()
    assert launch.epoch is not None
    with pytest.warns(match="no footer"):  # the collector streams; it writes no footer
        chunks = list(RrdReader(rrd).stream().to_chunks())
    for robot in range(ROBOTS):  # the remote robot's rows (logged by the launcher) as the local robot's (its own sink)
        rows = wall_time_series(chunks, f"/robot_metrics/known_keys/{robot}", "Scalars:scalars")
        times, known = launch.recorder.series("known_keys", robot)  # what it reported over Zenoh (metrics.csv)
        assert len(rows) >= 0.8 * DURATION * config.run.rate, (robot, len(rows))
        assert [value for _, value in rows] == [[float(k)] for k in known]  # each row once: a local one is not logged twice
        np.testing.assert_allclose([t for t, _ in rows], launch.epoch + np.array(times), atol=1e-6)  # its slot times
        assert launch.epoch <= rows[0][0] and rows[-1][0] <= launch.epoch + DURATION
        assert all(1.0 <= value[0] <= ROBOTS for _, value in rows) and rows[-1][1] == [float(ROBOTS)]  # gossip converged
    assert said.text.count("swarmrt launch: waiting for remote robot 1") == 1
    # Its script error: in the recording at the step it failed in, and said here (only its own machine printed it).
    errors = [(t, text) for t, [text] in wall_time_series(chunks, "/events", "TextLog:text") if text.startswith("robot 1: script error")]
    assert len(errors) == 1 and "RuntimeError: boom" in errors[0][1], errors
    assert errors[0][0] == pytest.approx(launch.epoch + FAIL_AT / config.run.rate, abs=1e-6)
    assert [(robot, text.splitlines()[0]) for _, robot, text in launch.recorder.events if "script error" in text] == [
        (1, "script error, robot stopped:")]
    assert launch.summary()["failed_robots"] == [1]
