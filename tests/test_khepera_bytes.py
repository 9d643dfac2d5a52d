"""The bridge and the robot emulator against agent/examples.json, the IR calibration, and fuzzing the bridge."""

from __future__ import annotations

import json
import math
import random
import re
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from swarmrt.bodies import agent_protocol as p
from swarmrt.bodies.base import BodyError, BodySpec, make_body
from swarmrt.bodies.diffdrive import DiffDrive, motor_units
from swarmrt.worlds.fake_khepera import FakeKheperas, LinkFaults
from swarmrt.bodies.khepera import IR_RANGE
from swarmrt.bodies.khepera_bridge import RING_ORDER, KheperaBridge, ir_distance, ir_intensity, wheel_units
from swarmrt.commands import Velocity, Wheels
from live_harness import wait_for

EXAMPLES = json.loads((Path(__file__).parents[1] / "agent" / "examples.json").read_text())
KEY = bytes.fromhex(EXAMPLES["key"])
VALID = {example["name"]: example for example in EXAMPLES["valid"]}
HOST_ID = VALID["hello"]["fields"]["host_id"]
SESSION = VALID["command"]["fields"]["session"]


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "robot.key"
    path.write_text(KEY.hex() + "\n")
    path.chmod(0o600)
    return path


def example_bridge(key_file: Path) -> KheperaBridge:
    """A bridge that is the examples' host and has just sent the examples' HELLO (seq 1)."""
    bridge = KheperaBridge(0, "127.0.0.1:1", key_file)
    bridge._host = p.HostSession(KEY, host_id=HOST_ID)
    bridge._host.hello()
    return bridge


def test_bridge_turns_example_telemetry_into_sensor_readings(key_file):
    bridge = example_bridge(key_file)
    bridge._handle(bytes.fromhex(VALID["telemetry_hello_reply"]["hex"]), time.monotonic())
    assert bridge._host.session == SESSION
    bridge._handle(bytes.fromhex(VALID["telemetry"]["hex"]), time.monotonic())
    s = bridge.sensors()
    ring = VALID["telemetry"]["fields"]["sensors"]["ir"]  # back-left, left, front-left, front, ...
    # Counter-clockwise from the front: front, front-left, left, back-left, back, back-right, right, front-right.
    assert s["proximity_raw"] == [ring[3], ring[2], ring[1], ring[0], ring[7], ring[6], ring[5], ring[4]]
    assert s["proximity"] == [ir_distance(raw) for raw in s["proximity_raw"]]
    assert s["proximity"][0] < 0.02 and s["proximity"][4] == IR_RANGE  # front 900: close; back 3: nothing
    assert s["encoders"] == (123456, -654321)
    assert s["ground"] == [812, 799, 805, 790]
    assert s["ultrasound"] == [math.inf, 0.87, 0.0, math.inf, None]
    assert s["battery"] == {"percent": 87, "voltage": 7.824, "current": -0.312, "temperature": 29.34}
    assert s["robot_clock"] == 4294967.28
    assert s["odometry"] == (0.0, 0.0, 0.0)  # the first reading sets the odometry frame
    assert bridge.counters()["link_telemetry_received"] == 2
    bridge._handle(bytes.fromhex(VALID["telemetry_tripped"]["hex"]), time.monotonic())
    assert bridge._host.session is None  # released by the watchdog: the bridge will HELLO again
    assert bridge.counters()["link_watchdog_trips"] == 1


def test_bridge_counts_what_it_refuses(key_file):
    bridge = example_bridge(key_file)
    bridge._handle(bytes.fromhex(VALID["telemetry"]["hex"]), time.monotonic())  # before any session
    for example in EXAMPLES["rejects"]:
        bridge._handle(bytes.fromhex(example["hex"]), time.monotonic())
    counters = bridge.counters()
    assert counters["link_rejected"] == 1 + len(EXAMPLES["rejects"])
    # "telemetry_to_robot" is valid telemetry: to the bridge, like the stream datagram, it comes before any session.
    assert counters["link_rejected_no_session"] == 2 and counters["link_telemetry_received"] == 0
    assert bridge.sensors() == {}


def test_bridge_survives_random_and_truncated_datagrams(key_file):
    bridge = example_bridge(key_file)
    bridge._handle(bytes.fromhex(VALID["telemetry_hello_reply"]["hex"]), time.monotonic())
    stream = bytes.fromhex(VALID["telemetry"]["hex"])
    rng = random.Random(7)
    sent = 0
    deadline = time.monotonic() + 1.0  # bounded time
    while time.monotonic() < deadline:
        choice = rng.random()
        if choice < 0.4:
            data = stream[: rng.randrange(len(stream))]
        elif choice < 0.8:
            data = bytearray(stream)
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
            data = bytes(data)
        else:
            data = rng.randbytes(rng.randrange(200))
        bridge._handle(data, time.monotonic())
        sent += 1
    counters = bridge.counters()
    assert counters["link_rejected"] == sent and counters["link_telemetry_received"] == 1
    assert sent > 1000


def test_emulator_follows_the_examples(key_file):
    applied: list[tuple[int, int]] = []
    fleet = FakeKheperas([0], [0], KEY, on_units=lambda robot, units: applied.append(units))
    stop = threading.Event()
    thread = threading.Thread(target=fleet.run, args=(stop,))
    host = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        host.bind(("127.0.0.1", 0))
        host.settimeout(5)
        thread.start()
        robot = ("127.0.0.1", fleet.ports[0])
        host.sendto(bytes.fromhex(VALID["hello"]["hex"]), robot)
        reply = p.decode_telemetry(host.recv(256), KEY)
        assert (reply.host_id, reply.ack_seq) == (HOST_ID, 1) and p.Flags.HELLO_REPLY in reply.flags
        fleet.session(0).session = SESSION  # the examples' session nonce
        for name in ("command", "command_clamped", "command_rounding"):
            host.sendto(bytes.fromhex(VALID[name]["hex"]), robot)
        assert wait_for(lambda: len(applied) == 3)
        assert applied == [tuple(VALID[name]["speed_units"]) for name in ("command", "command_clamped", "command_rounding")]
        for example in EXAMPLES["rejects"]:
            host.sendto(bytes.fromhex(example["hex"]), robot)
        expected = {reason: sum(e["reason"] == reason for e in EXAMPLES["rejects"]) for reason in ("malformed", "bad_mac")}
        assert wait_for(lambda: {r: getattr(fleet.session(0).counters(), r) for r in expected} == expected)
        stream = p.decode_telemetry(host.recv(256), KEY)  # the stream now goes to the owner
        assert stream.host_id == HOST_ID and p.Flags.OWNED in stream.flags
        assert len(applied) == 3  # refused datagrams moved nothing
    finally:
        stop.set()
        thread.join(5) if thread.is_alive() else None
        fleet.close()
        host.close()


def test_ir_calibration_is_the_argos_curve_and_inverts():
    assert ir_intensity(0.0) == 1023 and ir_intensity(IR_RANGE) == 0
    assert ir_intensity(0.05) == round(1023 * 0.0100527 / (0.05 + 0.000163144))
    for distance in np.linspace(0.0099, 0.119, 50):
        assert ir_distance(ir_intensity(distance)) == pytest.approx(distance, rel=0.02)
    assert ir_distance(0) == IR_RANGE and ir_distance(50) == IR_RANGE  # below the curve at IR_RANGE: nothing
    assert ir_distance(1023) < 0.01
    assert sorted(RING_ORDER) == list(range(8))


def test_wheel_commands_are_the_pymunk_worlds():
    drive = DiffDrive()
    for command, heading in [(Wheels(0.1, -0.2), 0.3), (Velocity(0.1, 0.05, "world"), 1.2), (Wheels(2.0, 1.0), 0.0)]:
        wheels = drive.command(command, heading)
        assert wheel_units(drive, command, heading) == tuple(motor_units([wheels.left, wheels.right]))
    body = drive.command(Velocity(0.1, 0.05, "body"), 0.0)
    assert wheel_units(drive, Velocity(0.1, 0.05, "body"), None) == tuple(motor_units([body.left, body.right]))
    assert wheel_units(drive, Velocity(0.1, 0.0, "world"), None) is None  # needs a pose


def test_bad_body_options_name_the_robot(key_file, tmp_path):
    with pytest.raises(BodyError, match="robot 3.*--body-key"):
        make_body(BodySpec("khepera", "127.0.0.1"), 3)
    with pytest.raises(BodyError, match="robot 3: khepera:127.0.0.1:x"):
        make_body(BodySpec("khepera", "127.0.0.1:x"), 3, key_file=key_file)
    (tmp_path / "short.key").write_text("00ff")
    (tmp_path / "short.key").chmod(0o600)
    with pytest.raises(BodyError, match="short.key: a key is 64 hex digits"):
        make_body(BodySpec("khepera", "127.0.0.1"), 3, key_file=tmp_path / "short.key")
    key_file.chmod(0o644)
    refusal = f"robot 3: khepera:127.0.0.1: {key_file}: group or others may access it (mode 0644); run chmod 600 {key_file}"
    with pytest.raises(BodyError, match=f"^{re.escape(refusal)}$"):
        make_body(BodySpec("khepera", "127.0.0.1"), 3, key_file=key_file)


def test_start_fails_naming_robot_and_address_when_nothing_answers(key_file):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))  # a port that receives and never answers
        port = silent.getsockname()[1]
        bridge = KheperaBridge(4, f"127.0.0.1:{port}", key_file)
        with pytest.raises(BodyError, match=f"robot 4: no telemetry from the Khepera agent at 127.0.0.1:{port}.*HELLO"):
            bridge.start(0.3)


def test_start_with_another_key_says_so(tmp_path, key_file):
    other = tmp_path / "other.key"
    other.write_text(bytes(range(32, 64)).hex())
    fleet = FakeKheperas([0], [0], bytes(range(32, 64)))
    stop = threading.Event()
    thread = threading.Thread(target=fleet.run, args=(stop,))
    thread.start()
    try:
        bridge = KheperaBridge(1, f"127.0.0.1:{fleet.ports[0]}", key_file)
        with pytest.raises(BodyError, match="no answer to HELLO"):
            bridge.start(0.3)
        assert fleet.session(0).counters().bad_mac >= 1
    finally:
        stop.set()
        thread.join(5)
        fleet.close()


def test_the_emulators_corrupt_fault_flips_exactly_one_bit():
    """--corrupt P: a corrupted datagram differs from the sent one in one bit (as documented)."""
    fleet = FakeKheperas([0], [0], KEY, faults=LinkFaults(corrupt=1.0, seed=5))
    try:
        sent = p.encode_telemetry(p.Telemetry(1, 2, 3, 4, 5, p.Flags(0), p.Sensors(), p.Counters()), KEY)
        for _ in range(200):
            arrived: list[bytes] = []
            fleet._through_link(sent, lambda data, at: arrived.append(data), 0.0)
            assert len(arrived) == 1 and len(arrived[0]) == len(sent)
            assert sum(bin(a ^ b).count("1") for a, b in zip(arrived[0], sent)) == 1
    finally:
        fleet.close()


def test_bridge_drives_the_emulator_and_stops_it_at_close(key_file):
    fleet = FakeKheperas([0], [0], KEY, poses=[[0.0, 0.0, 0.0]], faults=LinkFaults(drop=0.05, corrupt=0.05, seed=3))
    stop = threading.Event()
    thread = threading.Thread(target=fleet.run, args=(stop,))
    thread.start()
    bridge = KheperaBridge(0, f"127.0.0.1:{fleet.ports[0]}", key_file)
    try:
        bridge.start(5)
        start = time.monotonic()
        while time.monotonic() - start < 0.5:
            bridge.command(Wheels(0.2, 0.2))
            time.sleep(0.05)
        assert wait_for(lambda: bridge.sensors()["odometry"][0] > 0.05)
        # 5 % of datagrams each way are corrupted, which ones depends on how commands and telemetry
        # interleave: keep the link up (the bridge sends at 50 Hz) until each side has seen one.
        corrupted_both_ways = lambda: (bridge.counters()["link_rejected"] > 0
                                       and fleet.session(0).counters().bad_mac + fleet.session(0).counters().malformed > 0)
        assert wait_for(corrupted_both_ways, timeout=30)
        bridge.close()
        stopped = fleet.poses()[0, 0]
        time.sleep(0.2)
        assert fleet.poses()[0, 0] == stopped  # acknowledged STOP before the bridge let go
        counters = bridge.counters()
        assert counters["link_rejected"] > 0  # corrupted telemetry was refused, not used
        assert counters["link_rtt_ms_median"] < 100
        assert fleet.session(0).counters().bad_mac + fleet.session(0).counters().malformed > 0
    finally:
        bridge.close()
        stop.set()
        thread.join(5)
        fleet.close()


def test_the_emulator_refuses_robots_that_start_outside_its_arena(key_file, capsys):
    """--arena 1 1 with 3 robots at the default spacing (0.5 m: x = 0.5, 1.0, 1.5) put two of them
    outside the walls, where the kinematic world clips them onto the wall at their first move."""
    from swarmrt.cli import main

    args = ["fake-khepera", "--port", "0", "--key-file", str(key_file), "--duration", "0.1"]
    assert main([*args, "--robots", "3", "--arena", "1", "1"]) == 2
    assert ("fake-khepera: robot 1 starts at (1, 0.5), outside the arena 1 x 1 (its body, radius 0.0704 m, must fit inside "
            "the walls): give a larger --arena or a smaller --spacing") in capsys.readouterr().err
    assert main([*args, "--robots", "3", "--arena", "1", "1", "--spacing", "0.25"]) == 0
