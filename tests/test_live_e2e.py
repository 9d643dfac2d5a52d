"""End to end on loopback: the launcher, real processes, and the faults a live swarm must survive.

Slow by nature (each process imports numpy and zenoh); assertions are on outcomes
(who knows what, who hears whom), with timing tolerances of whole control steps.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from live_harness import children_of, wait_for

from swarmrt.bundled import SCRIPTS
from swarmrt.commands import STOP
from swarmrt.config import validate
from swarmrt.drivers.live import wire
from swarmrt.drivers.live.launcher import Launch, write_toml
from swarmrt.drivers.live.session import Keys, free_loopback_port, open_client
from swarmrt.drivers.lockstep import LockstepSim
from swarmrt.recorder import Recorder
from swarmrt.runtime import Script

pytestmark = pytest.mark.slow

GOSSIP = SCRIPTS.path("gossip")
LIVE_CLI = [sys.executable, "-m", "swarmrt.drivers.live.cli"]

NEIGHBOR_SCRIPT = '''
def init(robot):
    robot.stigmergy(1).put(robot.id, robot.step_count)

def step(robot):
    shared = robot.stigmergy(1)
    shared.put(robot.id, robot.step_count)
    robot.log("known_keys", shared.size())
    robot.log("neighbors", " ".join(str(i) for i in sorted(robot.neighbors.ids())))
'''


def _endpoint() -> str:
    return f"tcp/127.0.0.1:{free_loopback_port()}"


def _first_time(times: list[float], values: list, target) -> float | None:
    return next((t for t, v in zip(times, values) if v == target), None)


def test_launch_gossip_converges_with_the_hop_timing_of_lockstep():
    robots = 5
    config = validate({"run": {"robots": robots, "duration": 3.0, "seed": 3}})
    sim = LockstepSim(Script.load(GOSSIP), config, Recorder(events_to=None))
    sim.run(progress=False)
    launch = Launch(GOSSIP, config, endpoint=_endpoint(), status_to=None)
    summary = launch.run()

    assert summary["live_robots_reported"] == robots and summary["failed_robots"] == []
    assert all(child.process.poll() is not None for child in launch.children)  # nothing left running
    dt = 1.0 / config.run.rate
    for robot in range(robots):
        live_times, live_known = launch.recorder.series("known_keys", robot)
        sim_times, sim_known = sim.recorder.series("known_keys", robot)
        assert live_known[-1] == robots  # this robot's stigmergy holds every robot's key
        # Multi-hop gossip: the step at which the robot knows everyone matches lockstep within a step.
        assert abs(_first_time(live_times, live_known, robots) - _first_time(sim_times, sim_known, robots)) <= dt + 1e-9
        _, live_age = launch.recorder.series("mean_age", robot)
        _, sim_age = sim.recorder.series("mean_age", robot)
        assert abs(live_age[-1] - sim_age[-1]) <= dt + 1e-9
    # Same seed, same layout; gossip robots do not move, so the true lambda2 curves agree.
    _, live_lambda2 = launch.recorder.series("lambda2")
    _, sim_lambda2 = sim.recorder.series("lambda2")
    n = min(len(live_lambda2), len(sim_lambda2))
    assert n >= len(sim_lambda2) - 1
    assert np.max(np.abs(np.array(live_lambda2[:n]) - np.array(sim_lambda2[:n]))) < 1e-9


def test_a_killed_robot_vanishes_from_neighbor_tables_and_a_restarted_one_resyncs(tmp_path):
    script = tmp_path / "neighbors.py"
    script.write_text(NEIGHBOR_SCRIPT)
    robots, victim = 4, 2
    # A line 0.5 m apart at range 1.2: everyone hears its neighbors and the victim is in the middle.
    positions = [[0.5 * i, 0.0, 0.0] for i in range(robots)]
    # Long enough for a restarted process to start on a loaded machine and be heard for a while.
    config = validate(
        {"run": {"robots": robots, "duration": 12.0}, "link": {"range": 1.2}, "world": {"layout": "explicit", "positions": positions}}
    )
    launch = Launch(script, config, endpoint=_endpoint(), status_to=None)
    result = {}
    thread = threading.Thread(target=lambda: result.update(launch.run()))
    thread.start()
    try:
        deadline = time.monotonic() + 60
        while (launch.epoch is None or time.time() < launch.epoch + 2.0) and time.monotonic() < deadline:
            time.sleep(0.05)
        [child] = [c for c in launch.children if c.robot == victim]
        child.process.send_signal(signal.SIGKILL)
        killed = time.time() - launch.epoch
        time.sleep(1.5)
        launch.spawn("robot", victim)
    finally:
        thread.join(60)
    assert not thread.is_alive()
    assert all(c.process.poll() is not None for c in launch.children)
    # The restarted robot is back from its first step on (its start-up time varies with the load).
    victim_times, _ = launch.recorder.series("known_keys", victim)
    restarted = min(t for t in victim_times if t > killed + 1.0)
    assert restarted < config.run.duration - 2.0, "the restarted robot came up too late to be heard"

    for robot in set(range(robots)) - {victim}:
        times, neighbors = launch.recorder.series("neighbors", robot)
        heard = {t: set(map(int, v.split())) for t, v in zip(times, neighbors)}
        if abs(robot - victim) * 0.5 <= 1.2:
            assert any(victim in ids for t, ids in heard.items() if t < killed)
            # Gone within a second of the kill, and back after the restart.
            assert all(victim not in ids for t, ids in heard.items() if killed + 1.0 <= t < restarted)
            assert any(victim in ids for t, ids in heard.items() if t > restarted + 0.5)
        assert max(times) >= config.run.duration - 0.2  # the others went on to the end
    times, known = launch.recorder.series("known_keys", victim)
    after = [k for t, k in zip(times, known) if t > restarted]
    assert after and after[-1] == robots  # the restarted robot learned every key again
    assert result["live_robots_reported"] == robots
    assert result["live_robots_exited"] == {victim: -signal.SIGKILL}  # the summary says so, besides the event


@pytest.fixture
def processes():
    started: list[subprocess.Popen] = []
    try:
        yield started
    finally:
        for process in started:
            if process.poll() is None:
                process.kill()
            process.wait()


def test_robots_reconnect_and_go_on_after_the_hub_restarts(tmp_path, processes):
    import zenoh


    endpoint, swarm, robots = _endpoint(), "restart", 3
    # A run long enough for any machine: it is stopped as soon as deliveries have resumed.
    config = validate({"run": {"robots": robots, "duration": 120.0}, "world": {"layout": "explicit", "positions": [[0.3 * i, 0.0] for i in range(robots)]}})
    run_file = write_toml(tmp_path / "run.toml", config.model_dump(mode="json"))
    hub_command = LIVE_CLI + ["hub", "--listen", endpoint, "--swarm", swarm, "--robots", str(robots)]
    processes.append(subprocess.Popen(hub_command))
    # No --start: like the launcher, this test fixes the start once every process is up.
    common = ["--hub", endpoint, "--swarm", swarm, "--config", str(run_file)]
    processes.append(subprocess.Popen(LIVE_CLI + ["world", *common]))
    for robot in range(robots):
        processes.append(subprocess.Popen(LIVE_CLI + ["robot", "--id", str(robot), str(GOSSIP), *common]))

    status: dict[str, dict] = {}
    alive: set[str] = set()
    keys = Keys(swarm)
    start: dict[str, float] = {}
    with open_client(endpoint) as session:
        session.declare_subscriber(keys.of("log"), lambda s: status.update({Keys.last(s.key_expr): wire.decode_report(s.payload.to_bytes()).status}))
        session.liveliness().declare_subscriber(
            keys.of("alive"), lambda s: alive.add(Keys.last(s.key_expr)) if s.kind == zenoh.SampleKind.PUT else None, history=True
        )
        session.declare_queryable(keys.start, lambda q: q.reply(keys.start, wire.encode_map(start)) if start else None)
        assert wait_for(lambda: alive >= {"world", *map(str, range(robots))}, timeout=60), f"up: {alive}"
        start.update(epoch=time.time() + 0.5, duration=config.run.duration)
        assert wait_for(lambda: all(status.get(str(r), {}).get("packets_received", 0) > 0 for r in range(robots)), timeout=30)
        processes[0].kill()
        processes[0].wait()
        before = {str(r): dict(status[str(r)]) for r in range(robots)}
        time.sleep(0.5)  # the hub stays away for a while (what is measured is what happens after)
        processes.append(subprocess.Popen(hub_command))
        # Their reports travel through the new hub, which this session reconnects to.
        resumed = lambda: all(status[str(r)]["packets_received"] >= before[str(r)]["packets_received"] + 20 for r in range(robots))
        assert wait_for(resumed, timeout=60), f"before the restart: {before}, now: {status}"
        after = {str(r): dict(status[str(r)]) for r in range(robots)}
        clients = processes[1:-1]
        for process in clients:
            process.terminate()
        for process in clients:
            process.wait(timeout=30)
    assert all(process.returncode == 0 for process in clients)
    for robot in map(str, range(robots)):
        # Stepping went on without the hub: every slot from the start to its last reported step was
        # run (or counted as a miss), and the steps taken while the hub was away count among them.
        slots = after[robot]["time"] * config.run.rate + 1
        assert after[robot]["steps"] + after[robot]["slots_skipped"] >= 0.99 * slots
        assert after[robot]["steps"] >= 0.9 * slots


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_a_stopped_launch_ends_every_process_and_still_writes_the_summary(tmp_path, stop):
    import json
    import os


    out = tmp_path / "out"
    command = [sys.executable, "-m", "swarmrt.cli", "launch", str(GOSSIP), "--robots", "3", "--duration", "60",
               "--listen", _endpoint(), "--out", str(out)]
    # Started as a shell starts a background job (`swarmrt launch ... &` in a script): SIGINT ignored,
    # inherited across the exec; a Ctrl-C (kill -INT) must stop it all the same. (By a shell, not a
    # preexec_fn: Python code between fork and exec may wait on a lock of this process's other threads.)
    launcher = subprocess.Popen(["sh", "-c", 'trap "" INT; exec "$@"', "sh", *command], start_new_session=True,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    status: list[str] = []
    reader = threading.Thread(target=lambda: status.extend(launcher.stderr), daemon=True)
    reader.start()

    def robot_steps() -> int:
        counts = [int(line.split(" steps ")[1].split()[0]) for line in list(status) if " steps " in line]
        return max(counts, default=0)

    try:
        # The robots report every 0.5 s: wait until they have stepped a while (start-up is slow on a loaded machine).
        assert wait_for(lambda: robot_steps() >= 30, timeout=60), "".join(status)
        started = children_of(launcher.pid)
        # Ctrl-C in a terminal signals the whole foreground group; a SIGTERM goes to the launcher alone.
        if stop == signal.SIGINT:
            os.killpg(launcher.pid, stop)
        else:
            launcher.send_signal(stop)
        try:
            launcher.wait(timeout=60)
        except subprocess.TimeoutExpired:
            launcher.send_signal(signal.SIGUSR1)  # the launcher prints every thread's stack (faulthandler)
            reader.join(timeout=5)
            pytest.fail("the launcher did not end within 60 s of the signal; its threads:\n" + "".join(status)[-20000:])
        reader.join(timeout=10)
        err = "".join(status)
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
    assert launcher.returncode == 128 + stop, err  # 130 after Ctrl-C, 143 after SIGTERM
    summary = json.loads((out / "summary.json").read_text())
    assert summary["live_interrupted"] is True and summary["live_robot_steps"] > 0
    # The time and steps it ran, not its 60 s duration's
    assert 0 < summary["sim_time"] < 60 and summary["steps"] == round(summary["sim_time"] * 10)
    assert summary["robot_steps_per_s"] > 0.5 * 3 * 10
    assert (out / "metrics.csv").stat().st_size > 0
    assert wait_for(lambda: not any(Path(f"/proc/{pid}").exists() for pid in started), timeout=10), "orphans left"


def test_a_secure_launch_logs_every_process_in_and_runs(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("robot0:p0\nrobot1:p1\nrobot2:p2\nworld:pw\nobserver:po\n")
    config = validate({"run": {"robots": 3, "duration": 3.0}, "world": {"layout": "explicit", "positions": [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]]}})
    launch = Launch(GOSSIP, config, endpoint=_endpoint(), swarm="securelaunch", status_to=None, secure=users)
    summary = launch.run()
    assert summary["live_robots_reported"] == 3 and summary["script_errors"] == 0
    final = {robot: value for _t, robot, name, value in launch.recorder.rows if name == "known_keys"}
    assert final == {0: 3, 1: 3, 2: 3}  # gossip went through the authenticated, access-controlled hub
    assert all(child.process.poll() is not None for child in launch.children)


def test_a_secure_launch_needs_a_user_per_process(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("robot0:p0\nworld:pw\n")
    config = validate({"run": {"robots": 2}})
    with pytest.raises(ValueError, match="needs users observer, robot1"):
        Launch(GOSSIP, config, endpoint=_endpoint(), status_to=None, secure=users)


def _waiting_for_its_hub(pid: int) -> bool:
    """The process handles SIGTERM (bit 15 of SigCgt) and has started Zenoh's threads: it is opening its session."""
    status = dict(line.split(":\t", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines() if ":\t" in line)
    return bool(int(status["SigCgt"], 16) & (1 << (signal.SIGTERM - 1))) and int(status["Threads"]) >= 3


@pytest.mark.parametrize("role", ["robot", "world"])
def test_a_process_whose_hub_never_answers_still_stops_on_sigterm(role):
    nobody = f"tcp/127.0.0.1:{free_loopback_port()}"  # nothing listens there
    command = LIVE_CLI + (["robot", "--id", "0", str(GOSSIP)] if role == "robot" else ["world"]) + ["--hub", nobody]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for(lambda: process.poll() is None and _waiting_for_its_hub(process.pid), timeout=60)
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=20) == 130  # before, Zenoh's open held the process: SIGTERM was never handled
        assert "interrupted" in process.stderr.read()
    finally:
        if process.poll() is None:
            process.kill()
        process.wait()


def test_a_script_error_stops_its_robot_only_and_is_said_once_with_the_time_it_happened(tmp_path, capfd):
    script = tmp_path / "raise_once.py"
    script.write_text("def step(robot):\n    if robot.id == 1 and robot.step_count == 5:\n        raise RuntimeError('boom')\n"
                      "    if robot.step_count == 0:\n        print('robot', robot.id, 'says hello')\n"
                      "    robot.log('alive', 1)\n")
    config = validate({"run": {"robots": 3, "duration": 2.0, "seed": 1}})
    launch = Launch(script, config, endpoint=_endpoint(), status_to=None)
    summary = launch.run()
    assert summary["failed_robots"] == [1]
    [(when, robot, text)] = [event for event in launch.recorder.events if "script error" in event[2]]
    assert (robot, when) == (1, 0.5) and "RuntimeError: boom" in text  # step 5 at 10 Hz, not the robot's last report
    assert len(launch.recorder.series("alive", 1)[0]) == 5  # it stopped at its failing step
    assert len(launch.recorder.series("alive", 0)[0]) >= 15  # the others went on
    err = capfd.readouterr().err
    assert err.count("script error") == 1
    assert all(f"robot {i} says hello" in err for i in range(3)), err  # a robot's print reaches the launcher's stderr


class RecordingBody:
    """A local body (as the Khepera bridge is) that keeps every command with its monotonic time."""

    def __init__(self) -> None:
        self.commands: list[tuple[float, object]] = []

    def start(self, timeout: float) -> None:
        pass

    def set_pose(self, pose) -> None:
        pass

    def command(self, command) -> None:
        self.commands.append((time.monotonic(), command))

    def sensors(self) -> dict:
        return {}

    def counters(self) -> dict:
        return {}

    def fault(self) -> None:
        return None

    def close(self) -> None:
        pass

    def driving_since(self, moment: float) -> bool:
        return any(t > moment and c != STOP for t, c in self.commands)

    def stopped_since(self, moment: float) -> bool:
        later = [c for t, c in self.commands if t > moment]
        return bool(later) and all(c == STOP for c in later[-3:])


def test_a_real_robot_holds_still_while_its_hub_is_gone_and_drives_again_when_it_is_back(tmp_path, capfd):
    from swarmrt.drivers.live.robot_process import RobotProcess

    script = tmp_path / "drive.py"
    script.write_text("def step(robot):\n    robot.set_wheels(0.05, 0.05)\n")
    endpoint = _endpoint()
    hub_command = [*LIVE_CLI, "hub", "--listen", endpoint, "--robots", "1", "--swarm", "hubloss"]

    def start_hub() -> subprocess.Popen:
        return subprocess.Popen(hub_command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    hub = start_hub()
    body = RecordingBody()
    robot = RobotProcess(0, Script.load(script), validate({}), endpoint, Keys("hubloss"), body=body)
    stop = threading.Event()
    thread = threading.Thread(target=robot.run, args=(stop, {"epoch": time.time() + 0.5, "duration": None}))
    thread.start()
    try:
        assert wait_for(lambda: body.driving_since(0.0), timeout=30)
        killed = time.monotonic()
        hub.kill()  # SIGKILL: no goodbye from the hub
        hub.wait()
        assert wait_for(lambda: body.stopped_since(killed), timeout=5)
        # Within a control step or two of the hub's death (10 Hz), not at the end of the run.
        first_stop = next(t for t, c in body.commands if t > killed and c == STOP)
        assert first_stop - killed < 0.5
        back = time.monotonic()
        hub = start_hub()
        assert wait_for(lambda: body.driving_since(back), timeout=30)
    finally:
        stop.set()
        thread.join(15)
        hub.kill()
        hub.wait()
    err = capfd.readouterr().err
    assert "the hub is gone: the robot holds still until it is back" in err and "the hub is back" in err
    assert robot.counters["hub_losses"] == 1


def test_a_robot_check_without_robot_or_hub_fails_within_seconds_with_the_reason(tmp_path):
    key = tmp_path / "robot.key"
    key.write_text("ab" * 32 + "\n")
    key.chmod(0o600)
    nowhere = f"127.0.0.1:{free_loopback_port()}"  # no agent there, and no hub on the other port either
    started = time.monotonic()
    result = subprocess.run([*LIVE_CLI, "robot", "--id", "3", "gossip", "--body", f"khepera:{nowhere}", "--body-key", str(key),
                             "--hub", _endpoint(), "--start", "now", "--duration", "5"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "no answer to HELLO" in result.stderr
    assert result.stderr.count("robot 3:") == 1 and result.stderr.startswith(f"swarmrt: error: --body khepera:{nowhere}: robot 3:")
    assert time.monotonic() - started < 20  # the bridge's 5 s, plus the start-up of a Python process


def test_a_robot_process_says_when_its_hub_does_not_answer():
    robot = subprocess.Popen([*LIVE_CLI, "robot", "--id", "0", "gossip", "--hub", _endpoint(), "--start", "now"],
                             stderr=subprocess.PIPE, text=True)
    try:
        import select

        ready, _, _ = select.select([robot.stderr], [], [], 30)  # it waits for its hub as long as it takes, and says so
        line = robot.stderr.readline() if ready else ""
    finally:
        robot.kill()
        robot.wait()
    assert "swarmrt robot 0: waiting for the hub at tcp/127.0.0.1:" in line and "is it running" in line


def test_a_robot_started_by_hand_without_a_start_says_what_it_waits_for():
    import select

    from live_harness import running_hub

    with running_hub("default", robots=1) as (endpoint, hub):
        robot = subprocess.Popen([*LIVE_CLI, "robot", "--id", "0", "gossip", "--hub", endpoint], stderr=subprocess.PIPE, text=True)
        try:
            ready, _, _ = select.select([robot.stderr], [], [], 30)
            line = robot.stderr.readline() if ready else ""
        finally:
            robot.kill()
            robot.wait()
    assert line.startswith("swarmrt robot 0: waiting for the run's start from its launcher (without one, give --start now")
