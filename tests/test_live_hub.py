"""The hub in-process on a loopback port: deliveries, range and bearing, and garbage that must not crash it."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time

import pytest
from live_harness import packet, running_hub, wait_for

from swarmrt.bundled import SCRIPTS
from swarmrt.drivers.live import wire
from swarmrt.drivers.live.session import Keys, free_loopback_port, open_client

KEYS = Keys("hubtest")


@pytest.fixture
def hub_endpoint():
    with running_hub(KEYS.swarm, robots=3, counters_period=0.1) as running:
        yield running


def test_a_packet_reaches_robots_in_range_with_range_and_bearing_measured(hub_endpoint):
    endpoint, hub = hub_endpoint
    received: dict[int, list] = {1: [], 2: []}
    with open_client(endpoint) as session:
        for robot in (1, 2):
            session.declare_subscriber(KEYS.of("rx", robot), lambda s, r=robot: received[r].append(wire.decode_deliveries(s.payload.to_bytes(), 0.0)))
        # Robot 0 is 0.5 m north of robot 1, which faces east: robot 1 hears it at bearing +pi/2. Robot 2 is far away.
        for robot, pose in {0: (0.0, 0.5, 0.0), 1: (0.0, 0.0, 0.0), 2: (5.0, 0.0, 0.0)}.items():
            session.put(KEYS.of("pose", robot), wire.encode_pose(*pose, time.time()))
        assert wait_for(lambda: hub._poses[2, 0] == 5.0)
        session.put(KEYS.of("tx", 0), packet(0))
        assert wait_for(lambda: received[1])
        time.sleep(0.2)
    [[delivery]] = received[1]
    assert delivery.sender == 0 and delivery.packet == packet(0)
    assert delivery.distance == pytest.approx(0.5)
    assert delivery.azimuth == pytest.approx(math.pi / 2)
    assert received[2] == []
    assert hub.counters["delivered"] == 1 and hub.counters["dropped_range"] == 1


def test_garbage_on_tx_is_counted_and_dropped_and_the_hub_goes_on(hub_endpoint):
    endpoint, hub = hub_endpoint
    received = []
    with open_client(endpoint) as session:
        session.declare_subscriber(KEYS.of("rx", 1), lambda s: received.append(s.payload.to_bytes()))
        for robot in (0, 1):
            session.put(KEYS.of("pose", robot), wire.encode_pose(0.0, 0.1 * robot, 0.0, time.time()))
        session.put(KEYS.of("pose", 2), b"\xc1 not a pose")
        for garbage in (b"", b"\xc1\xc1", b"\x95\x01", b"\x95\x02\x00\x00", bytes(5000), packet(1)):
            session.put(KEYS.of("tx", 0), garbage)
        session.put(KEYS.of("tx", 7), packet(7))  # no such robot
        # The good packet is repeated until it arrives: a subscriber declared a moment ago may not
        # have reached the router yet, and a delivery before that is (rightly) lost.
        for _ in range(10):
            session.put(KEYS.of("tx", 0), packet(0))
            if wait_for(lambda: received, timeout=1.0):
                break
        assert received and hub.counters["delivered"] >= 1
    assert hub.counters["malformed"] == 4
    assert hub.counters["oversized"] == 1
    assert hub.counters["spoofed"] == 1
    assert hub.counters["unknown_robot"] == 1
    assert hub.counters["poses_malformed"] == 1


def test_gaps_in_a_robots_packet_numbers_are_counted_as_lost_between_processes():
    from swarmrt.drivers.live.hub import Hub, HubConfig, HubSection
    from swarmrt.runtime.messages import encode_packet

    hub = Hub(HubConfig(hub=HubSection(robots=4)))
    for seq in (0, 1, 4, 5):  # 2 and 3 never arrived
        assert hub._accept(3, encode_packet(3, seq, 0.0, []))
    assert hub.counters["packets_lost"] == 2
    for seq in (0, 1):  # the robot started again: numbers from 0, nothing lost
        assert hub._accept(3, encode_packet(3, seq, 0.0, []))
    assert hub._accept(2, encode_packet(2, 7, 0.0, []))  # a robot's first packet: nothing known before it
    assert hub.counters["packets_lost"] == 2


def test_a_robot_counts_the_deliveries_that_never_reached_it(tmp_path):
    from runtime_harness import load_script
    from swarmrt.config import validate
    from swarmrt.drivers.live.robot_process import RobotProcess
    from swarmrt.runtime.messages import encode_packet

    robot = RobotProcess(0, load_script(tmp_path, "def step(robot):\n    pass\n"), validate({}), "tcp/127.0.0.1:1", KEYS)
    row = (1, 0.5, 0.0, -1.0, -1.0, encode_packet(1, 0, -1.0, []))
    for sent_before, rows in ((0, [row, row]), (5, [row]), (6, [row])):  # deliveries 2-4 never arrived
        robot._rx.append(wire.encode_deliveries(rows, sent_before))
    assert len(robot._inbox(0.0)) == 4 and robot.counters["deliveries_lost"] == 3
    robot._rx.append(wire.encode_deliveries([row], 0))  # a new hub counts from 0 again: nothing lost
    assert len(robot._inbox(0.0)) == 1 and robot.counters["deliveries_lost"] == 3
    # A process started again as robot 0 (by hand) gets the hub's count of what it sent the first one:
    # none of that is this process's loss, only what goes missing after its first batch.
    again = RobotProcess(0, load_script(tmp_path, "def step(robot):\n    pass\n"), validate({}), "tcp/127.0.0.1:1", KEYS)
    for sent_before, rows in ((158, [row]), (161, [row])):  # deliveries 159-160 never arrived
        again._rx.append(wire.encode_deliveries(rows, sent_before))
    assert len(again._inbox(0.0)) == 2 and again.counters["deliveries_lost"] == 2


def test_the_hub_takes_in_only_what_had_arrived_so_it_releases_however_fast_samples_come():
    # On a machine too loaded for the hub, samples arrive as fast as it takes them in: draining until
    # empty never returned to release a delivery (200 robots on 2 cores got 1 delivery in 3).
    from swarmrt.drivers.live.hub import Hub, HubConfig, HubSection
    from swarmrt.runtime.messages import encode_packet

    hub = Hub(HubConfig(hub=HubSection(robots=4)))

    def arrive() -> None:
        hub._incoming.append(("tx", KEYS.of("tx", 1), encode_packet(1, 0, 0.0, []), 0.0))

    for _ in range(3):
        arrive()
    accept = hub._accept

    def accept_while_another_arrives(robot: int, payload: bytes) -> bool:
        if hub.counters["packets_in"] < 1000:  # bounded, so that draining until empty fails rather than hangs
            arrive()
        return accept(robot, payload)

    hub._accept = accept_while_another_arrives
    hub._drain()
    assert hub.counters["packets_in"] == 3 and len(hub._incoming) == 3


def test_deliveries_released_well_after_their_due_time_are_counted_late():
    import heapq

    from swarmrt.drivers.live.hub import LATE, Hub, HubConfig, HubSection

    hub = Hub(HubConfig(hub=HubSection(robots=4, release_window=0.002)))
    sent: list[str] = []
    session = type("Session", (), {"put": lambda self, key, payload: sent.append(key)})()
    for due in (10.0, 10.5):
        heapq.heappush(hub._due, (due, next(hub._order), 1, 0, due - 0.1, b"packet"))
    hub._release(session, now=10.5 + 0.002 + LATE / 2)  # the first one LATE behind, the second in time
    assert hub.counters["delivered"] == 2 and hub.counters["late"] == 1 and sent == [KEYS.of("rx", 1).replace("hubtest", "default")]


def test_an_empty_zenoh_runtime_variable_is_a_one_line_error_not_a_zenoh_panic():
    env = os.environ | {"ZENOH_RUNTIME": ""}
    listen = f"tcp/127.0.0.1:{free_loopback_port()}"
    done = subprocess.run([sys.executable, "-m", "swarmrt.cli", "hub", "--listen", listen, "--duration", "5"],
                          env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines()[-1].startswith("swarmrt: error: the environment variable ZENOH_RUNTIME is set but empty")
    assert "panic" not in done.stderr


@pytest.fixture
def port_in_use():
    """A loopback TCP port some other program listens on (it accepts connections and never speaks Zenoh)."""
    import socket

    holder = socket.socket()
    holder.bind(("127.0.0.1", 0))
    holder.listen()
    try:
        yield holder.getsockname()[1]
    finally:
        holder.close()


@pytest.mark.parametrize("endpoint", ["tcp/127.0.0.1:{port}", "tcp/127.0.0.1:notaport"])
def test_a_hub_that_cannot_listen_says_why_in_one_line_and_exits_2(port_in_use, endpoint, capsys):
    from swarmrt.drivers.live import cli as live_cli

    endpoint = endpoint.format(port=port_in_use)
    assert live_cli.main(["hub", "--listen", endpoint, "--duration", "5"]) == 2
    error = capsys.readouterr().err
    assert error.startswith(f"swarmrt: error: --listen {endpoint}: the hub cannot listen there: ")
    assert ("Address already in use" if "notaport" not in endpoint else "invalid port") in error
    assert "listening on" not in error and ".rs:" not in error and error.count("\n") == 1


@pytest.mark.slow
def test_a_launch_whose_hub_cannot_listen_ends_with_its_reason_instead_of_waiting(port_in_use):
    launch = subprocess.Popen([sys.executable, "-m", "swarmrt.cli", "launch", "random_walk", "--robots", "2", "--duration", "2",
                               "--listen", f"tcp/127.0.0.1:{port_in_use}"], stderr=subprocess.PIPE, text=True)
    try:
        _, error = launch.communicate(timeout=120)  # it waited for ever before
    finally:
        if launch.poll() is None:
            launch.kill()
            launch.wait()
    assert launch.returncode == 2
    [line] = error.strip().splitlines()  # before any process started: none joined the program already there
    assert line.startswith(f"swarmrt: error: --listen tcp/127.0.0.1:{port_in_use}: another program listens there "
                           "(another hub or launch?): stop it, or give this launch a free port, e.g. --listen tcp/127.0.0.1:")


def test_a_hub_that_loses_its_port_to_another_program_still_ends_the_launch_with_its_reason(port_in_use, monkeypatch, capfd):
    # The port taken after the launch looked (endpoint_taken) and before its hub bound it.
    from swarmrt.config import ConfigError, validate
    from swarmrt.drivers.live import launcher
    from swarmrt.drivers.live.session import endpoint_taken

    assert endpoint_taken(f"tcp/127.0.0.1:{port_in_use}") and endpoint_taken(f"tls/127.0.0.1:{port_in_use}")
    assert not endpoint_taken(f"tcp/127.0.0.1:{free_loopback_port()}") and not endpoint_taken(f"tcp/localhost:{port_in_use}")
    monkeypatch.setattr(launcher, "endpoint_taken", lambda endpoint: False)
    launch = launcher.Launch(SCRIPTS.path("random_walk"), validate({"run": {"robots": 2, "duration": 2.0}}),
                             endpoint=f"tcp/127.0.0.1:{port_in_use}", status_to=None)
    with pytest.raises(ConfigError, match=r"the hub could not start \(its error is above\)"):
        launch.run()
    assert "Address already in use" in capfd.readouterr().err
    assert all(child.process.poll() is not None for child in launch.children) and [c.role for c in launch.children] == ["hub"]


def test_a_stopping_hub_counts_as_left_behind_only_the_packets_it_held_longer_than_a_turn_of_its_loop():
    # Robots that go on sending while the hub stops (remote ones after a Ctrl-C) are not a hub that ran behind.
    from swarmrt.drivers.live.hub import _MAX_IDLE, Hub, HubConfig, HubSection

    hub = Hub(HubConfig(hub=HubSection(robots=2)))
    now = 1000.0
    hub._incoming.extend([("tx", "tx/0", b"", now - 5 * _MAX_IDLE), ("tx", "tx/1", b"", now - 2 * _MAX_IDLE),
                          ("pose", "pose/1", b"", now - 5 * _MAX_IDLE), ("tx", "tx/0", b"", now - _MAX_IDLE / 2)])
    assert hub._left_behind(now) == 2
