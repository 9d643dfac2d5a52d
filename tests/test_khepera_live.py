"""The bridge live, on loopback: robot processes with --body khepera against `swarmrt fake-khepera`.

The hub needs every robot's pose for range and bearing: `swarmrt mocap` reads the
emulator's true poses (its blabbermouth truth stream, through the test's `Truth`
receiver, which forwards every datagram) and publishes them on pose/<id>.
"""

from __future__ import annotations

import json
import math
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest

from live_harness import running_hub, wait_for
from swarmrt.bodies import agent_protocol as p
from swarmrt.bodies.diffdrive import DiffDrive, motor_units
from swarmrt.worlds.fake_khepera import FakeKheperas, truth_name
from swarmrt.bodies.khepera_bridge import KheperaBridge
from swarmrt.commands import Wheels
from swarmrt.bodies.pose_stream import PoseStreamError, decode
from swarmrt.config import validate
from swarmrt.drivers.live import wire
from swarmrt.drivers.live.session import Keys, open_client, robot_id_of
from swarmrt.bundled import SCRIPTS
from swarmrt.runtime import RobotRuntime, Script
from swarmrt.worlds.pymunk_world import PymunkWorld

LIVE_CLI = [sys.executable, "-m", "swarmrt.drivers.live.cli"]
HERE = Path(__file__).parent
DRIVE = HERE / "khepera_scripts" / "drive_straight.py"
RANDOM_COMMANDS = HERE / "khepera_scripts" / "random_commands.py"
WATCHDOG = 0.3
TELEMETRY_PERIOD = 0.02


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "robot.key"
    path.write_text(p.new_key().hex())
    path.chmod(0o600)
    return path


class Truth:
    """The emulator's truth stream, received on a free loopback port: the latest frame and its arrival time."""

    def __init__(self, forward_to: tuple[str, int] | None = None) -> None:
        self.forward_to = forward_to
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind(("127.0.0.1", 0))
        self.socket.settimeout(0.2)
        self.address = "127.0.0.1:%d" % self.socket.getsockname()[1]
        self.frames: queue.Queue = queue.Queue()
        self.latest: dict[int, tuple[float, float, float]] = {}
        self.listeners: list = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.socket.recv(65536)
            except (socket.timeout, OSError):
                continue
            arrived = time.monotonic()
            if self.forward_to is not None:
                self.socket.sendto(data, self.forward_to)
            try:
                frame = decode(data)
            except PoseStreamError:
                continue
            for body in frame.bodies:
                self.latest[body.body_id] = (body.x, body.y, body.yaw)
            for listener in self.listeners:
                listener(arrived, frame)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.socket.close()


@contextmanager
def mocap(tmp_path: Path, endpoint: str, swarm: str, robots: int) -> Iterator[tuple[str, int]]:
    """`swarmrt mocap` reading a blabbermouth pose stream on a free port (yielded), robot i = rigid body K0i."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    config = tmp_path / "mocap.toml"
    bodies = "\n".join(f"{truth_name(robot)} = {robot}" for robot in range(robots))
    # A generous staleness: on a loaded machine the relay can stall, and a lost pose stops a world-frame drive.
    config.write_text(f'[mocap]\nstaleness = 1.0\n[mocap.bodies]\n{bodies}\n[mocap.source]\nkind = "pose_stream"\nlisten = "127.0.0.1:{port}"\n')
    process = subprocess.Popen(LIVE_CLI + ["mocap", "--config", str(config), "--hub", endpoint, "--swarm", swarm])
    try:
        yield "127.0.0.1", port
    finally:
        process.kill()
        process.wait(10)


@contextmanager
def fake_kheperas(key_file: Path, robots: int, truth: Truth, spacing: float = 0.5) -> Iterator[tuple[list[int], queue.Queue]]:
    """`swarmrt fake-khepera` on free ports: (ports, queue of its JSON events); killed on exit."""
    process = subprocess.Popen(
        LIVE_CLI + ["fake-khepera", "--port", "0", "--robots", str(robots), "--key-file", str(key_file),
                    "--truth-to", truth.address, "--spacing", str(spacing)],
        stdout=subprocess.PIPE, text=True,
    )
    events: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [events.put(json.loads(line)) for line in process.stdout], daemon=True).start()
    try:
        ports = []
        while len(ports) < robots:
            event = events.get(timeout=60)
            if event["event"] == "listening":
                ports.append(event["port"])
        yield ports, events
    finally:
        process.kill()
        process.wait(10)


@contextmanager
def robot_processes(commands: list[list[str]]) -> Iterator[list[subprocess.Popen]]:
    started = [subprocess.Popen(LIVE_CLI + command) for command in commands]
    try:
        yield started
    finally:
        for process in started:
            if process.poll() is None:
                process.kill()
            process.wait(10)


def robot_command(robot: int, script: Path, port: int, key_file: Path, endpoint: str, swarm: str, *extra: str) -> list[str]:
    return ["robot", "--id", str(robot), str(script), "--body", f"khepera:127.0.0.1:{port}", "--body-key", str(key_file),
            "--hub", endpoint, "--swarm", swarm, *extra]


def watchdog_trials(key_file: Path, trials: int) -> tuple[list[float], list[float]]:
    """kill -9 a driving robot process `trials` times: (kill -> wheels stopped on the truth stream,
    last command -> watchdog stop as the emulator reports it), in seconds."""
    swarm = "kh4watchdog"
    kill_to_stop, silent = [], []
    truth = Truth()
    try:
        with running_hub(swarm, 1) as (endpoint, _), fake_kheperas(key_file, 1, truth) as (ports, events):
            for _ in range(trials):
                moving = threading.Event()
                track: list[tuple[float, float]] = []

                def watch(arrived, frame) -> None:
                    track.append((arrived, frame.bodies[0].x))
                    if len(track) > 1 and track[-1][1] != track[-2][1]:
                        moving.set()

                truth.listeners.append(watch)
                command = robot_command(0, DRIVE, ports[0], key_file, endpoint, swarm, "--start", "now",
                                        "--duration", "60", "--set", "params.speed=0.05", "--set", "params.drive_time=60")
                with robot_processes([command]) as [process]:
                    assert moving.wait(60), "the robot never moved"
                    time.sleep(0.3)
                    process.send_signal(signal.SIGKILL)
                    killed = time.monotonic()
                    event = events.get(timeout=5)
                    assert event["event"] == "watchdog"
                    silent.append(event["silent_ms"] / 1000)
                    time.sleep(0.2)
                truth.listeners.remove(watch)
                final = track[-1][1]
                stopped = next(arrived for arrived, x in track if x == final)
                kill_to_stop.append(stopped - killed)
    finally:
        truth.close()
    return kill_to_stop, silent


@pytest.mark.slow
def test_a_killed_robot_process_leaves_its_robot_stopped_by_the_watchdog(key_file):
    kill_to_stop, silent = watchdog_trials(key_file, trials=3)
    print(f"kill -> stopped (s): {kill_to_stop}; last command -> watchdog stop (s): {silent}")
    # Within the watchdog plus one telemetry period, with 50 ms for a loaded machine's scheduling.
    assert max(silent) <= WATCHDOG + TELEMETRY_PERIOD + 0.05
    assert max(kill_to_stop) <= WATCHDOG + TELEMETRY_PERIOD + 0.05
    assert min(silent) >= WATCHDOG


def test_a_terminated_robot_process_stops_its_robot_before_it_exits(key_file):
    swarm = "kh4term"
    truth = Truth()
    track: list[tuple[float, float]] = []
    truth.listeners.append(lambda arrived, frame: track.append((arrived, frame.bodies[0].x)))
    try:
        with running_hub(swarm, 1) as (endpoint, _), fake_kheperas(key_file, 1, truth) as (ports, events):
            command = robot_command(0, DRIVE, ports[0], key_file, endpoint, swarm, "--start", "now", "--duration", "60",
                                    "--set", "params.speed=0.05", "--set", "params.drive_time=60")
            with robot_processes([command]) as [process]:
                assert wait_for(lambda: len(track) > 1 and track[-1][1] != track[0][1], 60), "the robot never moved"
                process.send_signal(signal.SIGTERM)
                terminated = time.monotonic()
                assert process.wait(30) == 0
            time.sleep(0.5)
            final = track[-1][1]
            stopped = next(arrived for arrived, x in track if x == final)
            # STOP was acknowledged before the process let go: sooner than the watchdog would have.
            assert stopped - terminated < WATCHDOG
            assert events.get(timeout=5)["event"] == "watchdog"  # then the agent released the silent host
    finally:
        truth.close()


def test_fake_khepera_refuses_a_key_file_others_may_read_as_the_agent_does(key_file):
    key_file.chmod(0o644)
    result = subprocess.run(LIVE_CLI + ["fake-khepera", "--port", "0", "--key-file", str(key_file)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert f"{key_file}: group or others may access it (mode 0644); run chmod 600 {key_file}" in result.stderr


def test_the_bridge_drives_the_c_agent_host_build(key_file, build):
    agent = subprocess.Popen([str(build / "swarmrt-agent-host"), "--key-file", str(key_file), "--port", "0"],
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        port = int(agent.stdout.readline().rsplit(":", 1)[1])
        bridge = KheperaBridge(0, f"127.0.0.1:{port}", key_file)
        try:
            bridge.start(10)
            start = time.monotonic()
            while time.monotonic() - start < 0.6:
                bridge.command(Wheels(0.1, 0.1))
                time.sleep(0.05)
            assert wait_for(lambda: bridge.sensors()["odometry"][0] > 0.02)
            assert bridge.sensors()["wheel_speeds"][0] == pytest.approx(0.1, rel=0.02)
        finally:
            bridge.close()
        assert bridge.sensors()["wheel_speeds"] == (0.0, 0.0)  # it let go only once the robot had stopped
        assert bridge.counters()["link_rejected"] == 0
    finally:
        agent.kill()
        agent.wait(10)


@pytest.mark.slow
def test_three_robot_processes_drive_fake_kheperas_through_the_hub(key_file, tmp_path):
    swarm, robots, drive_time, speed, rate, duration = "kh4e2e", 3, 4.0, 0.25, 10.0, 10.0
    keys = Keys(swarm)
    senses: dict[int, list[float]] = {robot: [] for robot in range(robots)}
    tracked: dict[int, int] = {robot: 0 for robot in range(robots)}
    reports: dict[int, dict] = {}
    known: dict[int, int] = {}

    def on_sense(sample) -> None:
        robot = robot_id_of(sample.key_expr)
        senses[robot].append(time.monotonic())
        tracked[robot] += "pose" in wire.decode_sensors(sample.payload.to_bytes())

    def on_log(sample) -> None:
        robot = robot_id_of(sample.key_expr)
        if robot is None:  # log/mocap
            return
        report = wire.decode_report(sample.payload.to_bytes())
        reports[robot] = report.status
        known.update({robot: values["known_keys"] for _, values in report.rows if "known_keys" in values})

    with running_hub(swarm, robots) as (endpoint, hub), mocap(tmp_path, endpoint, swarm, robots) as mocap_address:
        truth = Truth(forward_to=mocap_address)
        try:
            with fake_kheperas(key_file, robots, truth, spacing=0.4) as (ports, _), open_client(endpoint) as observer:
                alive: set[int] = set()
                start: dict[str, float] = {}

                def on_alive(sample) -> None:
                    alive.add(robot_id_of(sample.key_expr))
                    if len(alive) == robots and not start:  # everyone is up: start together, as a launcher does
                        start.update(epoch=time.time() + 0.5, duration=duration)

                def on_start(query) -> None:
                    if start:
                        query.reply(keys.start, wire.encode_map(start))

                entities = [observer.declare_subscriber(keys.of("sense"), on_sense),
                            observer.declare_subscriber(keys.of("log"), on_log),
                            observer.liveliness().declare_subscriber(keys.of("alive"), on_alive, history=True),
                            observer.declare_queryable(keys.start, on_start)]
                assert wait_for(lambda: len(truth.latest) == robots, 30)
                start_poses = dict(truth.latest)
                common = ["--set", f"run.rate={rate}"]
                # Robot 0 drives by its wheels: a world-frame drive would also depend on motion capture keeping up
                # (a lost pose stops the robot, by design), which a loaded test machine does not promise.
                commands = [robot_command(0, DRIVE, ports[0], key_file, endpoint, swarm, *common,
                                          "--set", f"params.speed={speed}", "--set", f"params.drive_time={drive_time}")]
                commands += [robot_command(r, SCRIPTS.path("gossip"), ports[r], key_file, endpoint, swarm, *common) for r in (1, 2)]
                with robot_processes(commands) as started:
                    assert wait_for(lambda: all(process.poll() is not None for process in started), 90)
                    assert [process.returncode for process in started] == [0] * robots
                for entity in entities:
                    entity.undeclare()
                end_poses = dict(truth.latest)
        finally:
            truth.close()
    # Packets flowed: every robot's stigmergy learned every robot's key through the hub.
    assert known == {robot: robots for robot in range(robots)}
    assert hub.counters["delivered"] > 0
    # Motion capture tracked every robot: the script and the bridge had its pose.
    assert all(count > 0 for count in tracked.values())
    # Robot 0 drove straight: 1 m within 2 %, not turning; the others stood still.
    (x0, y0, yaw0), (x1, y1, yaw1) = start_poses[0], end_poses[0]
    assert math.hypot(x1 - x0, y1 - y0) == pytest.approx(speed * drive_time, rel=0.02)
    assert abs(y1 - y0) < 1e-3 and abs(yaw1 - yaw0) < 1e-3
    assert end_poses[1] == start_poses[1] and end_poses[2] == start_poses[2]
    # Telemetry at the control rate: sense/<id> every step, the agent's 50 Hz under the bridge.
    for robot in range(robots):
        stamps = np.array(senses[robot])
        assert len(stamps) >= 0.9 * duration * rate
        assert np.median(np.diff(stamps)) == pytest.approx(1 / rate, rel=0.2)
        status = reports[robot]
        # The agent streams at 50 Hz; a loaded machine slows the emulator, but never below the control rate.
        print(f"robot {robot}: telemetry {status['link_telemetry_received'] / status['time']:.1f} per run second, "
              f"rtt median {status['link_rtt_ms_median']} ms")
        assert status["link_telemetry_received"] >= rate * status["time"]
        assert status["link_rejected"] == 0 and status["link_watchdog_trips"] == 0


@pytest.mark.parametrize("tracked", [True, False], ids=["with a pose", "without a pose"])
def test_a_world_frame_drive_needs_the_pose_and_stops_without_one(key_file, tracked):
    config = validate({"params": {"steer": "world", "speed": 0.25, "drive_time": 1.0}})
    fleet = FakeKheperas([0], [0], p.load_key(key_file), poses=np.zeros((1, 3)))
    stop = threading.Event()
    thread = threading.Thread(target=fleet.run, args=(stop,))
    thread.start()
    bridge = KheperaBridge(0, f"127.0.0.1:{fleet.ports[0]}", key_file, drive=DiffDrive.from_config(config))
    runtime = RobotRuntime(0, Script.load(DRIVE), params=config.params, packet_bytes=config.link.packet_bytes, seed=0)
    try:
        bridge.start(10)
        epoch = time.monotonic()
        for k in range(15):  # 1.5 s at 10 Hz: 1 s of driving, then STOP
            while time.monotonic() < epoch + k / 10:
                time.sleep(0.002)
            bridge.set_pose(tuple(fleet.poses()[0]) if tracked else None)  # motion capture, or none
            _, command = runtime.step(k / 10, [], bridge.sensors())
            bridge.command(command)
        time.sleep(0.1)
    finally:
        bridge.close()
        stop.set()
        thread.join(5)
        fleet.close()
    x = fleet.poses()[0, 0]
    if tracked:
        assert x == pytest.approx(0.25, rel=0.05) and bridge.counters()["link_velocity_without_pose"] == 0
    else:
        assert x == 0.0 and bridge.counters()["link_velocity_without_pose"] == 10


def test_a_robot_that_falls_silent_is_a_fault_and_gives_no_readings_until_it_answers_again(key_file):
    fleet = FakeKheperas([0], [0], p.load_key(key_file), poses=np.zeros((1, 3)))
    stops = [threading.Event()]
    threads = [threading.Thread(target=fleet.run, args=(stops[0],))]
    threads[0].start()
    bridge = KheperaBridge(0, f"127.0.0.1:{fleet.ports[0]}", key_file)
    try:
        bridge.start(10)
        assert bridge.fault() is None and "proximity" in bridge.sensors()
        stops[0].set()  # the robot dies: no more telemetry
        threads[0].join(5)
        assert wait_for(lambda: bridge.fault() is not None, timeout=10)
        assert bridge.fault().startswith(f"no telemetry from the Khepera at 127.0.0.1:{fleet.ports[0]} for ")
        assert bridge.sensors() == {}  # nothing to steer on
        stops.append(threading.Event())  # it comes back, same agent session
        threads.append(threading.Thread(target=fleet.run, args=(stops[1],)))
        threads[1].start()
        assert wait_for(lambda: bridge.fault() is None, timeout=10)
        assert "proximity" in bridge.sensors() and bridge.counters()["link_silences"] == 1
    finally:
        bridge.close()
        stops[-1].set()
        for thread in threads:
            thread.join(5)
        fleet.close()


def test_the_same_script_and_seed_command_the_same_wheels_on_pymunk_and_on_the_emulator(key_file):
    config = validate({"run": {"robots": 1, "seed": 5}, "world": {"kind": "pymunk"}})
    drive = DiffDrive.from_config(config)
    script, dt, steps = Script.load(RANDOM_COMMANDS), 1 / config.run.rate, 15

    world = PymunkWorld([0], np.zeros((1, 3)), config, np.random.default_rng(5))
    simulated = RobotRuntime(0, script, params=config.params, packet_bytes=config.link.packet_bytes, seed=config.run.seed)
    expected = []
    for k in range(steps):
        _, command = simulated.step(k * dt, [], world.sensors(0))
        heading = world.poses()[0, 2]
        wheels = drive.command(command, heading)  # what the pymunk world executes (its DiffDrive, its true heading)
        expected.append(tuple(int(u) for u in motor_units([wheels.left, wheels.right])))
        world.apply({0: command})
        world.advance(dt)

    applied: list[tuple[int, int]] = []
    fleet = FakeKheperas([0], [0], p.load_key(key_file), poses=np.zeros((1, 3)), on_units=lambda _, units: applied.append(units))
    stop = threading.Event()
    thread = threading.Thread(target=fleet.run, args=(stop,))
    thread.start()
    bridge = KheperaBridge(0, f"127.0.0.1:{fleet.ports[0]}", key_file, drive=drive)
    real = RobotRuntime(0, script, params=config.params, packet_bytes=config.link.packet_bytes, seed=config.run.seed)
    try:
        bridge.start(10)
        for k in range(steps):
            bridge.set_pose(tuple(fleet.poses()[0]))  # motion capture of the emulated robot
            _, command = real.step(k * dt, [], bridge.sensors())
            bridge.command(command)
            assert wait_for(lambda: applied and applied[-1] == expected[k], 2), f"step {k}: {applied[-1]} != {expected[k]}"
    finally:
        bridge.close()
        stop.set()
        thread.join(5)
        fleet.close()
    assert len(set(expected)) > 5  # the commands really varied
