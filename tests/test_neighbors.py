"""robot.neighbors: the per-step table, Buzz's query methods, and broadcast/listen/ignore."""

import contextlib
import math

import pytest

from swarmrt.runtime import MessageTooLarge, Neighbor, speedups
from swarmrt.runtime.messages import Broadcast, StigPut, UnsendableValue
from runtime_harness import HandDriver, Probe, delivery, line, wire_packet


def heard(*senders_and_geometry):
    """Deliveries of empty packets: (sender, distance, azimuth) each."""
    return [delivery(s, wire_packet(s, []), distance, azimuth) for s, distance, azimuth in senders_and_geometry]


def view(probe, inbox):
    """The neighbors the script sees in one step, as a sorted list."""
    seen = []
    probe.step(inbox, action=lambda robot: seen.extend(sorted(robot.neighbors)))
    return seen


@pytest.fixture
def probe(tmp_path):
    return Probe(tmp_path, robot_id=0)


def test_the_table_is_rebuilt_every_step_from_the_packets_received(probe):
    assert view(probe, heard((3, 0.5, 1.0), (7, 2.0, -0.5))) == [Neighbor(3, 0.5, 1.0), Neighbor(7, 2.0, -0.5)]
    assert view(probe, heard((7, 1.5, math.pi))) == [Neighbor(7, 1.5, math.pi)]
    assert view(probe, []) == []


def test_only_well_formed_packets_from_their_own_sender_make_neighbors(probe):
    impostor = delivery(4, wire_packet(8, []))  # claims to be robot 8
    inbox = [delivery(3, b"\xc1garbage"), impostor, *heard((7, 1.0, 0.0))]
    assert view(probe, inbox) == [Neighbor(7, 1.0, 0.0)]
    assert probe.runtime.stats["packets_malformed"] == 2


@pytest.fixture
def three_neighbors(probe):
    """A probe whose last step heard robots 1, 2 and 3 at 1, 2 and 3 m."""
    probe.step(heard((1, 1.0, 0.1), (2, 2.0, 0.2), (3, 3.0, 0.3)))
    return probe.robot.neighbors


def test_get_count_len_and_iteration_describe_the_same_table(three_neighbors):
    assert three_neighbors.get(2) == Neighbor(2, 2.0, 0.2)
    assert three_neighbors.get(99) is None
    assert three_neighbors.count() == len(three_neighbors) == 3
    assert sorted(n.id for n in three_neighbors) == [1, 2, 3]


def test_foreach_map_and_reduce_visit_every_neighbor_once(three_neighbors):
    visited = []
    three_neighbors.foreach(lambda n: visited.append(n.id))
    assert sorted(visited) == [1, 2, 3]
    assert three_neighbors.map(lambda n: n.distance * 10) == {1: 10.0, 2: 20.0, 3: 30.0}
    assert three_neighbors.reduce(lambda total, n: total + n.distance, 0.5) == 6.5


def test_filter_returns_a_neighbor_set_with_the_same_methods(three_neighbors):
    near = three_neighbors.filter(lambda n: n.distance < 2.5)
    assert near.count() == 2
    assert near.map(lambda n: n.azimuth) == {1: 0.1, 2: 0.2}
    assert near.get(3) is None
    assert near.filter(lambda n: n.id == 1).reduce(lambda acc, n: acc + [n.id], []) == [1]
    assert three_neighbors.count() == 3  # filtering leaves the table alone


# -- broadcast / listen / ignore -------------------------------------------------------


def listen_into(received, topic="t"):
    return lambda robot: robot.neighbors.listen(topic, lambda *args: received.append(args))


def test_a_broadcast_reaches_one_hop_neighbors_only_with_topic_value_and_sender(tmp_path):
    driver = HandDriver(tmp_path, 3, line(3))
    near, far = [], []
    driver.step({1: listen_into(near), 2: listen_into(far), 0: lambda robot: robot.neighbors.broadcast("t", 42)})
    for _ in range(4):
        driver.step()
    assert near == [("t", 42, 0)]
    assert far == []


def test_listen_is_per_topic_and_ignore_stops_delivery(tmp_path):
    driver = HandDriver(tmp_path, 2, [(0, 1)])
    received = []
    driver.step({1: listen_into(received, "wanted"), 0: lambda robot: robot.neighbors.broadcast("other", 1)})
    driver.step({0: lambda robot: robot.neighbors.broadcast("wanted", 2)})
    driver.step({1: lambda robot: robot.neighbors.ignore("wanted"), 0: lambda robot: robot.neighbors.broadcast("wanted", 3)})
    driver.step()
    assert received == [("wanted", 2, 0)]


def test_receivers_share_no_mutable_state_with_each_other_or_the_sender(tmp_path):
    driver = HandDriver(tmp_path, 3, [(0, 1), (0, 2)], share_decoded=True)
    original = {"path": [1, 2]}
    at_two = []

    def send_then_mutate(robot):
        robot.neighbors.broadcast("t", original)
        original["path"].append(99)

    def tamper(topic, value, sender):
        for attempt in (lambda: value["path"].append(3), lambda: value.__setitem__("path", None)):
            try:
                attempt()
            except (AttributeError, TypeError):
                pass  # an immutable value refuses; a private copy would accept

    driver.step(
        {
            0: send_then_mutate,
            1: lambda robot: robot.neighbors.listen("t", tamper),
            2: lambda robot: robot.neighbors.listen("t", lambda t, value, s: at_two.append(value)),
        }
    )
    driver.step()
    assert len(at_two) == 1
    assert dict(at_two[0]) == {"path": (1, 2)}


def test_a_broadcast_that_can_never_be_sent_raises_at_the_call(probe):
    refused = []

    def try_all(robot):
        for topic, value, error in [("t", "x" * 2000, MessageTooLarge), ("t", object(), UnsendableValue), (7, 1, TypeError)]:
            with pytest.raises(error):
                robot.neighbors.broadcast(topic, value)
            refused.append(error)
        robot.neighbors.broadcast("t", "fine")

    sent = probe.step(action=try_all)
    assert probe.runtime.failure is None
    assert len(refused) == 3
    assert [m.value for m in sent.messages] == ["fine"]


def test_a_broadcast_is_sent_or_refused_alike_on_both_paths(tmp_path):
    """The C push_broadcast raises what the Python path raises (type and text), queues nothing then, and sends the
    rest as Python does (a list frozen to a tuple, a str subclass sent as a str)."""
    class Topic(str):
        pass

    def run(python):
        with speedups.python_path() if python else contextlib.nullcontext():
            probe = Probe(tmp_path, robot_id=0)
        outcomes = []

        def try_all(robot):
            for topic, value in [("t", "x" * 2000), ("t", object()), (7, 1), ("t", [1, 2]), (Topic("u"), 2.5), ("t", None)]:
                try:
                    outcomes.append(robot.neighbors.broadcast(topic, value))
                except (TypeError, ValueError) as error:
                    outcomes.append((type(error), str(error)))

        probe.step(action=try_all)
        return outcomes, [(type(m.topic), type(m.value), m) for m in probe.runtime.sent.messages]  # as queued, not as decoded

    in_c = run(python=False)
    assert in_c == run(python=True)
    assert [outcome[0] for outcome in in_c[0][:3]] == [MessageTooLarge, UnsendableValue, TypeError]
    assert in_c[1] == [(str, tuple, Broadcast("t", (1, 2))), (str, float, Broadcast("u", 2.5)), (str, type(None), Broadcast("t", None))]


def test_the_runtime_is_the_host_its_services_are_written_against(probe):
    # Neighbours, stigmergy and swarms know the runtime only as a Host (swarmrt/runtime/host.py):
    # a member renamed on one side and not the other fails here, not in a robot's step.
    from swarmrt.runtime.host import Host, SwarmMembership

    assert isinstance(probe.runtime, Host) and isinstance(probe.runtime.swarms, SwarmMembership)
    del probe.runtime.step_count  # the check reads every member: without one the runtime is no Host
    assert not isinstance(probe.runtime, Host)




def _put(vid, key):
    return StigPut(vid, key, key, 1, 9, 0.0)


@pytest.mark.parametrize("python", [False, True], ids=["speedups", "python"])
@pytest.mark.parametrize(("messages", "expected"), [
    # One block of PUTs: the speedups take it as runs, one per stigmergy.
    ([Broadcast("t", 0), _put(1, "a"), _put(1, "b"), _put(2, "c"), Broadcast("t", 1)], [(0, 0, 0), (1, 2, 1)]),
    # Broadcasts between the PUTs: one by one.
    ([_put(1, "a"), Broadcast("t", 0), _put(2, "c"), _put(2, "d"), Broadcast("t", 1)], [(0, 1, 0), (1, 1, 2)]),
], ids=["runs", "one-by-one"])
def test_a_packets_messages_are_handled_in_packet_order(probe, python, messages, expected):
    """A listener hears each broadcast after the PUTs before it in the packet and before those after it."""
    seen = []

    def note(topic, value, sender):
        seen.append((value, probe.robot.stigmergy(1).size(), probe.robot.stigmergy(2).size()))

    probe.step(action=lambda robot: robot.neighbors.listen("t", note))
    with speedups.python_path() if python else contextlib.nullcontext():
        probe.receive(*messages)
    assert seen == expected
