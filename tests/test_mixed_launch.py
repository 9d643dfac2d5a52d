"""Mixed launches end to end on loopback: real (emulated) Khepera IVs tracked by the NatNet emulator, plus simulated ones.

Expensive (a launch of 5 robot processes, a world, a mocap process and a hub on a
shared machine), so each claim is one run:
- `test_a_mixed_swarm_runs_connectivity_with_tracked_poses`: 3 fake Kheperas (robots 0-2,
  in this test's process), the NatNet emulator driven by their true poses, 3 bridges, 2
  pymunk robots, the hub and the connectivity script for 30 s, recorded. Mid-run robot 1
  goes untracked for 2 s, later robot 2's emulator dies, and then the capture stream
  stops for 3.5 s (the real robots stand still) and resumes.
- `test_a_real_robot_that_is_not_ready_stops_the_launch_with_its_name`: no agent answers,
  or motion capture does not see the robot's rigid body.
- `test_a_sigkilled_launcher_leaves_every_real_robot_stopped`: a secure launch (every
  process logged in as its role, motion capture as `mocap`); kill -9 the launcher; the
  robot processes die with it and the emulated robot's watchdog stops it.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest
from live_harness import wait_for, wall_time_series
from rerun.chunk import RrdReader

from swarmrt.bodies import agent_protocol as proto
from swarmrt.worlds.fake_khepera import FakeKheperas, truth_name
from swarmrt.bundled import SCRIPTS
from swarmrt.config import validate
from swarmrt.drivers.live import launcher as launcher_module
from swarmrt.drivers.live.launcher import Launch, LaunchError, write_toml
from swarmrt.drivers.live.robots_file import load_robots_file
from swarmrt.drivers.live.session import free_loopback_port
from swarmrt.mocap.fake_motive import FakeMotive, TruthListener, still

pytestmark = pytest.mark.slow

REAL = [0, 1, 2]
SIMULATED = [3, 4]
# A connected diamond: real robots on the diagonal, 0.57 m apart; simulated ones beside robot 1.
START = [[0.4, 0.4, 0.0], [0.8, 0.8, 0.0], [1.2, 1.2, 0.0], [0.4, 1.2, 0.0], [1.2, 0.4, 0.0]]
WATCHDOG = 0.3


class Emulators:
    """One FakeKheperas per real robot (so one can die alone), streaming truth to a NatNet emulator."""

    def __init__(self, key: bytes, ids: list[int]) -> None:
        self.truth = TruthListener()
        self.fleets = {robot: FakeKheperas([robot], [0], key, poses=np.array([START[robot]]), watchdog=WATCHDOG,
                                           truth_to=self.truth.address) for robot in ids}
        self.stops = {robot: threading.Event() for robot in ids}
        self.threads = {robot: threading.Thread(target=fleet.run, args=(self.stops[robot],)) for robot, fleet in self.fleets.items()}
        for thread in self.threads.values():
            thread.start()
        self.motive = FakeMotive({truth_name(robot): self.truth.motion(truth_name(robot)) for robot in ids}).start()

    def kill(self, robot: int) -> None:
        self.stops[robot].set()
        self.threads[robot].join(5)
        self.fleets[robot].close()

    def close(self) -> None:
        self.motive.close()
        for robot in self.fleets:
            self.kill(robot)
        self.truth.close()


@contextmanager
def emulators(key_file: Path, ids: list[int]) -> Iterator[Emulators]:
    fleet = Emulators(proto.load_key(key_file), ids)
    try:
        yield fleet
    finally:
        fleet.close()


def lab_file(tmp_path: Path, fleet: Emulators, real: list[int], simulated: list[int]) -> Path:
    robots = [{"id": r, "body": f"khepera:127.0.0.1:{fleet.fleets[r].ports[0]}", "key_file": "robot.key"} for r in real]
    robots += [{"id": r, "body": "pymunk"} for r in simulated]
    mocap = {"source": {"kind": "natnet", "command_port": fleet.motive.address[1], "up_axis": "y"},
             "bodies": {truth_name(r): r for r in real},
             "staleness": 0.5}  # the emulators share this test's process (one GIL) on a loaded machine
    return write_toml(tmp_path / "lab.toml", {"robots": robots, "mocap": mocap})


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "robot.key"
    path.write_text(proto.new_key().hex())
    path.chmod(0o600)
    return path


def test_a_mixed_swarm_runs_connectivity_with_tracked_poses(tmp_path, key_file, monkeypatch):
    monkeypatch.setattr(launcher_module, "STARTUP_BASE", 150.0)  # 9 processes importing numpy on a shared 2-core machine
    duration, untrack_at, kill_at, stream_stop, stream_resume = 20.0, 5.0, 10.0, 13.0, 16.5
    still: dict[str, np.ndarray] = {}
    config = validate({
        "run": {"robots": 5, "duration": duration, "seed": 1},
        "world": {"kind": "pymunk", "layout": "explicit", "positions": START},
        "params": {"epsilon": 0.1, "N": 5, "behavior": "disconnect", "k": 0.05, "heuristic": "constant", "tau": 0.0},
    })
    with emulators(key_file, REAL) as fleet:
        lab = load_robots_file(lab_file(tmp_path, fleet, REAL, SIMULATED))
        rrd = tmp_path / "run.rrd"
        launch = Launch(SCRIPTS.path("connectivity"), config, endpoint=f"tcp/127.0.0.1:{free_loopback_port()}",
                        status_to=None, rrd=rrd, robots_file=lab)
        summary: dict = {}
        runner = threading.Thread(target=lambda: summary.update(launch.run()))
        runner.start()
        try:
            assert wait_for(lambda: launch.epoch is not None, timeout=120)
            time.sleep(max(0.0, launch.epoch + untrack_at - time.time()))
            fleet.motive.untrack(truth_name(1), 2.0)
            time.sleep(max(0.0, launch.epoch + kill_at - time.time()))
            fleet.kill(2)
            time.sleep(max(0.0, launch.epoch + stream_stop - time.time()))
            after_kill = launch._observed.status["2"]["link_telemetry_received"]  # a report 2-3 s after the kill
            fleet.motive.stop_stream()
            # Lost after the staleness time (0.5 s); then the scripts hold their robots still.
            for label, at in (("from", stream_stop + 1.2), ("to", stream_resume - 0.2)):
                time.sleep(max(0.0, launch.epoch + at - time.time()))
                still[label] = np.vstack([fleet.fleets[r].poses() for r in (0, 1)])
            fleet.motive.resume_stream()
        finally:
            runner.join(120)
        assert not runner.is_alive()
        moved = {r: float(np.linalg.norm(fleet.fleets[r].poses()[0, :2] - np.array(START[r][:2]))) for r in (0, 1)}

    assert summary["live_robots_reported"] == 5 and summary["failed_robots"] == []
    # The true lambda2 is recorded from the tracked and simulated poses, all five robots most of the run.
    times, lambda2 = launch.recorder.series("lambda2")
    _, observed = launch.recorder.series("robots_observed")
    assert len(lambda2) >= 0.8 * duration * config.run.rate and len(observed) == len(lambda2)
    assert min(value for value, n in zip(lambda2, observed) if n == 5) > 0  # connected whenever all five are known
    untracked = [n for t, n in zip(times, observed) if untrack_at + 0.5 < t < untrack_at + 1.5]
    assert untracked and set(untracked) == {4}  # robot 1 withdrawn while untracked
    assert observed[-1] == 5 and observed.count(5) >= 0.6 * len(observed)  # all tracked again at the end
    events = [(t, robot, text) for t, robot, text in launch.recorder.events]
    texts = [(robot, text) for _, robot, text in events]
    assert (1, "lost by motion capture: no range and bearing, no pose") in texts
    assert (1, "tracked by motion capture again") in texts
    # Robot 2's emulator died: its robot process reported the silent robot, and the launcher logged it.
    assert any(robot == 2 and text.startswith("body fault: no telemetry from the Khepera") and t > kill_at
               for t, robot, text in events), events
    assert summary["live_body_faults"] == [2]
    # The real robots' link counters, summed over the three of them.
    assert summary["live_link"]["link_telemetry_received"] > 0 and summary["live_link"]["link_sessions"] >= 3
    # While lost, connectivity.py stops its robot's wheels: no world-frame velocity without a pose (the bridge would count it).
    assert summary["live_link"]["link_velocity_without_pose"] == 0
    # The stream stopped: reported, every real robot lost, standing still until it resumed, tracked again after.
    assert any(robot is None and text == "the motion-capture stream stopped" and stream_stop < t < stream_resume
               for t, robot, text in events), events
    assert np.allclose(still["from"], still["to"], atol=1e-3), (still["from"], still["to"])
    assert {robot for t, robot, text in events if text == "tracked by motion capture again" and t > stream_resume} >= {0, 1}
    # The real robots moved as their scripts commanded (the emulator's true poses), and so did the simulated ones.
    assert min(moved.values()) > 0.02, moved
    # The robots whose emulator lives went on to the end; robot 2's bridge saw its telemetry stop.
    statuses = launch._observed.status
    assert all(statuses[str(r)]["time"] >= duration - 1.0 for r in (0, 1, 3, 4))
    # Its telemetry (50 Hz from its connection, before the run's start too) ended with the kill.
    assert 50 * kill_at <= statuses["2"]["link_telemetry_received"] == after_kill
    # The recording shows all five robots, each slot stamped on the slot clock.
    with pytest.warns(match="no footer"):
        chunks = list(RrdReader(rrd).stream().to_chunks())
    rows = wall_time_series(chunks, "/world/robots", "Points2D:positions")
    full = [positions for _, positions in rows if len(positions) == 5]
    assert len(full) >= 0.7 * len(rows) > 0
    first, last = np.array(full[0]), np.array(full[-1])
    assert np.linalg.norm(last[3:] - first[3:], axis=1).min() > 0.02  # the simulated robots moved too


@pytest.mark.parametrize("fault", ["no agent", "not tracked"])
def test_a_real_robot_that_is_not_ready_stops_the_launch_with_its_name(tmp_path, key_file, monkeypatch, fault):
    monkeypatch.setattr(launcher_module, "TRACK_TIMEOUT", 3.0)
    key = proto.load_key(key_file)
    fleet = FakeKheperas([0], [0], key, poses=np.array([START[0]]), watchdog=WATCHDOG)
    stop = threading.Event()
    serving = threading.Thread(target=fleet.run, args=(stop,))
    if fault == "not tracked":
        serving.start()
    agent = f"127.0.0.1:{fleet.ports[0]}" if fault == "not tracked" else f"127.0.0.1:{free_loopback_port()}"
    # Motive streams one rigid body, named as robot 0's only when the robot is to be tracked.
    streamed = "K99" if fault == "not tracked" else truth_name(0)
    with FakeMotive({streamed: still(0.4, 0.4)}) as motive:
        lab = write_toml(tmp_path / "lab.toml", {
            "robots": [{"id": 0, "body": f"khepera:{agent}", "key_file": "robot.key"}],
            "mocap": {"source": {"kind": "natnet", "command_port": motive.address[1], "up_axis": "y"},
                      "bodies": {truth_name(0): 0}}})
        config = validate({"run": {"robots": 1, "duration": 5.0}, "world": {"kind": "pymunk"}})
        launch = Launch(SCRIPTS.path("gossip"), config, endpoint=f"tcp/127.0.0.1:{free_loopback_port()}",
                        status_to=None, robots_file=load_robots_file(lab))
        try:
            with pytest.raises(LaunchError) as raised:
                launch.run()
        finally:
            stop.set()
            if serving.is_alive():
                serving.join(5)
            fleet.close()
    expected = (f"robot 0 (khepera:{agent}) is not ready: its robot process exited with status 2" if fault == "no agent"
                else f"robot 0 (khepera:{agent}) is not ready: motion capture does not track its rigid body '{truth_name(0)}'")
    assert str(raised.value).startswith(expected), raised.value
    assert all(child.process.poll() is not None for child in launch.children)


def test_a_sigkilled_launcher_leaves_every_real_robot_stopped(tmp_path, key_file):
    robots = [0, 1]
    users = tmp_path / "users.txt"  # no world user is needed: no robot is simulated
    users.write_text("robot0:p0\nrobot1:p1\nobserver:po\nmocap:pm\n")
    config = {"run": {"robots": 2, "duration": 60.0}, "world": {"kind": "pymunk", "layout": "explicit", "positions": START[:2]},
              "params": {"epsilon": 0.1, "N": 2, "behavior": "disconnect", "k": 0.05}}
    with emulators(key_file, robots) as fleet:
        lab = lab_file(tmp_path, fleet, robots, [])
        run = write_toml(tmp_path / "run.toml", config)
        launcher = subprocess.Popen([sys.executable, "-m", "swarmrt.cli", "launch", "connectivity", "--config", str(run),
                                     "--robots-file", str(lab), "--listen", f"tcp/127.0.0.1:{free_loopback_port()}",
                                     "--secure", str(users)],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            commanded = lambda: all(fleet.fleets[r].session(r).owner != 0 for r in robots)
            assert wait_for(commanded, timeout=120), "the bridges never took the robots"
            time.sleep(2.0)  # the run is on
            launcher.send_signal(signal.SIGKILL)
            killed = time.monotonic()
            poses = lambda: np.vstack([fleet.fleets[r].poses() for r in robots])
            # Stopped: the true poses stand still, within the watchdog and the robot processes' own exit.
            previous = poses()
            def still() -> bool:
                nonlocal previous
                now, previous = previous, poses()
                return np.allclose(now, previous, atol=1e-6)
            assert wait_for(lambda: (time.sleep(0.1), still())[1], timeout=10)
            stopped_after = time.monotonic() - killed
        finally:
            if launcher.poll() is None:
                launcher.kill()
            launcher.wait()
    assert stopped_after < 5.0
    print(f"real robots stood still {stopped_after:.2f} s after the launcher's SIGKILL")
