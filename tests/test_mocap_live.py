"""Motion capture live on loopback: the NatNet emulator, `swarmrt mocap` and the hub, in one test process.

The hub and the mocap process run in threads of the test; every socket is on
127.0.0.1 and every port is picked free. Conditions are waited for with generous
deadlines (the machine is shared), and bounds are stated in control terms.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from typing import Iterator

import pytest

from live_harness import packet, running_hub, wait_for
from swarmrt.bodies.pose_stream import BodyPose, PoseFrame, PoseSender
from swarmrt.drivers.live import wire
from swarmrt.drivers.live.mocap_process import MocapProcess
from swarmrt.drivers.live.session import Keys, open_client
from swarmrt.mocap.capture import NatNetCapture
from swarmrt.mocap.config import validate_mocap
from swarmrt.mocap.fake_motive import FakeMotive, circle, still
from swarmrt.mocap.frame import ArenaFrame

SWARM = "mocaptest"
KEYS = Keys(SWARM)
STALENESS = 0.2


def test_the_natnet_client_reads_the_emulator_poses_and_flags(  ):
    observed: list[tuple[str, object, float]] = []
    with FakeMotive({"K00": still(1.0, 0.5, 0.3), "K01": circle((1.0, 1.0), 0.5, 10.0)}) as motive:
        source = validate_mocap({"source": {"kind": "natnet", "command_port": motive.address[1], "up_axis": "y"},
                                 "bodies": {"K00": 0, "K01": 1}}, "test").source
        capture = NatNetCapture(source, ArenaFrame(), lambda *o: observed.append(o), lambda reason: None)
        capture.start()
        try:
            assert wait_for(lambda: len([o for o in observed if o[0] == "K00"]) >= 60, timeout=30)
            motive.untrack("K00", 0.5)
            assert wait_for(lambda: any(o[0] == "K00" and o[1] is None for o in observed), timeout=10)
        finally:
            capture.close()
    assert capture.counters()["connects"] == 1
    k00 = [pose for name, pose, _ in observed if name == "K00" and pose is not None]
    assert k00[0] == pytest.approx((1.0, 0.5, 0.3), abs=1e-6)  # Y-up capture frame -> arena frame
    k01 = [pose for name, pose, _ in observed if name == "K01" and pose is not None]
    assert all(abs((x - 1.0) ** 2 + (y - 1.0) ** 2 - 0.25) < 1e-5 for x, y, _ in k01)  # on its circle


def test_a_frame_before_the_servers_info_costs_one_connect_not_the_client():
    observed: list[tuple[str, object, float]] = []
    with FakeMotive({"K00": still(1.0, 0.5)}, frame_first=True) as motive:
        source = validate_mocap({"source": {"kind": "natnet", "command_port": motive.address[1], "up_axis": "y"},
                                 "bodies": {"K00": 0}}, "test").source
        errors: list[str] = []
        capture = NatNetCapture(source, ArenaFrame(), lambda *o: observed.append(o), errors.append)
        capture.start()
        try:
            assert wait_for(lambda: any(name == "K00" and pose is not None for name, pose, _ in observed), timeout=30)
        finally:
            capture.close()
    assert capture.counters()["connect_errors"] == 1 and capture.counters()["connects"] == 1
    assert errors and errors[0].startswith("NatNet client: TypeError") and errors[0].endswith("connecting again")


@contextmanager
def mocap_process(config: dict, endpoint: str) -> Iterator[MocapProcess]:
    process = MocapProcess(validate_mocap(config, "test"), endpoint, KEYS, events_to=None)
    stop = threading.Event()
    thread = threading.Thread(target=process.run, args=(stop,))
    thread.start()
    try:
        yield process
    finally:
        stop.set()
        thread.join(15)


class Bus:
    """What a client of the hub sees: the latest pose update of each robot and the senders delivered to robot 1."""

    def __init__(self, session) -> None:
        self.poses: dict[int, object] = {}
        self.delivered_to_1: list[tuple[float, int]] = []
        session.declare_subscriber(KEYS.of("pose"), self._on_pose)
        session.declare_subscriber(KEYS.of("rx", 1), self._on_rx)

    def _on_pose(self, sample) -> None:
        robot = int(str(sample.key_expr).rsplit("/", 1)[1])
        self.poses[robot] = wire.decode_pose_update(sample.payload.to_bytes())

    def _on_rx(self, sample) -> None:
        for sender, *_ in wire.decode_deliveries(sample.payload.to_bytes(), 0.0):
            self.delivered_to_1.append((time.monotonic(), sender))


def test_an_untracked_body_is_withdrawn_gets_no_range_and_bearing_and_comes_back():
    bodies = {"K00": still(0.2, 0.2), "K01": still(0.5, 0.2)}  # 0.3 m apart, within the 1 m radio range
    with running_hub(SWARM, robots=2) as (endpoint, hub), FakeMotive(bodies) as motive, \
            mocap_process({"source": {"kind": "natnet", "command_port": motive.address[1], "up_axis": "y"},
                           "bodies": {"K00": 0, "K01": 1}, "staleness": STALENESS}, endpoint) as mocap, \
            open_client(endpoint) as session:
        bus = Bus(session)
        tx = session.declare_publisher(KEYS.of("tx", 0))
        sending = threading.Event()

        def send() -> None:  # robot 0 transmits at 10 Hz throughout
            while not sending.wait(0.1):
                tx.put(packet(0))

        sender = threading.Thread(target=send)
        sender.start()
        try:
            assert wait_for(lambda: bus.poses.get(0) is not None and bus.poses.get(1) is not None, timeout=30)
            assert bus.poses[0][:2] == pytest.approx((0.2, 0.2), abs=1e-6)
            assert wait_for(lambda: bus.delivered_to_1, timeout=10)
            motive.untrack("K00", 2.0)
            untracked = time.monotonic()
            assert wait_for(lambda: bus.poses.get(0, ()) is None, timeout=10)
            assert hub.counters["poses_withdrawn"] >= 1
            withdrawn = time.monotonic()
            assert wait_for(lambda: bus.poses.get(0) is not None, timeout=10)
            back = time.monotonic()
            assert back - untracked >= 1.5  # it stayed withdrawn while untracked
            assert wait_for(lambda: any(t > back for t, _ in bus.delivered_to_1), timeout=10)  # heard again
        finally:
            sending.set()
            sender.join()
        # While withdrawn (give in-flight packets 0.2 s), robot 1 heard nothing from robot 0.
        assert not [t for t, _ in bus.delivered_to_1 if withdrawn + 0.2 < t < back - 0.05]
        assert mocap.tracker.counters["lost"] >= 1 and mocap.tracker.counters["tracked"] >= 3
        assert any("robot 0 (K00) lost" in e for e in mocap.events)


def test_a_stopped_stream_is_reported_and_every_pose_withdrawn_within_the_staleness():
    with running_hub(SWARM, robots=2) as (endpoint, hub), \
            FakeMotive({"K00": still(0.2, 0.2), "K01": still(0.5, 0.2)}, omit_untracked=True) as motive, \
            mocap_process({"source": {"kind": "natnet", "command_port": motive.address[1], "up_axis": "y"},
                           "bodies": {"K00": 0, "K01": 1}, "staleness": STALENESS}, endpoint) as mocap, \
            open_client(endpoint) as session:
        bus = Bus(session)
        assert wait_for(lambda: bus.poses.get(0) is not None and bus.poses.get(1) is not None, timeout=30)
        stopped = time.monotonic()
        motive.stop_stream()
        assert wait_for(lambda: bus.poses.get(0, ()) is None and bus.poses.get(1, ()) is None, timeout=10)
        took = time.monotonic() - stopped
        assert took < STALENESS + 0.5  # staleness, plus the loop's period and a loaded machine's slack
        assert wait_for(lambda: mocap.counters["stream_stops"] == 1, timeout=5)
        motive.resume_stream()
        assert wait_for(lambda: bus.poses.get(0) is not None and bus.poses.get(1) is not None, timeout=10)
        assert any("capture stream resumed" in e for e in mocap.events)


def test_the_blabbermouth_pose_stream_feeds_the_hub_too():
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with running_hub(SWARM, robots=4) as (endpoint, _), \
            mocap_process({"source": {"kind": "pose_stream", "listen": f"127.0.0.1:{port}"}, "bodies": {"K03": 3},
                           "origin": [1.0, 0.0]}, endpoint), open_client(endpoint) as session:
        bus = Bus(session)
        sender = PoseSender(("127.0.0.1", port))
        try:
            assert wait_for(lambda: (sender.send(PoseFrame(1, (BodyPose("K03", 0.5, 0.25, 1.0),))), bus.poses.get(3))[1], timeout=30)
        finally:
            sender.close()
        assert bus.poses[3][:3] == pytest.approx((1.5, 0.25, 1.0), abs=1e-6)  # shifted by the origin
