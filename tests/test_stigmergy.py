"""Virtual stigmergy against the Buzz rules of the specification, message by message.

Single-robot rules use a `Probe` (robot 5) fed hand-written packets from robot 9,
so each test sees exactly which message a rule queues. Gossip rules use a
`HandDriver`: one hop per step, no loss.
"""

import contextlib

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarmrt.runtime import Entry, MessageTooLarge, speedups
from swarmrt.runtime.messages import MAX_TIMESTAMP, Broadcast, StigPut, StigQuery, UnsendableValue, encode_message
from runtime_harness import DT, HandDriver, Probe, line, of_kind

VID = 1
PROBE = 5  # the probe's id: writer 9 beats it in a tie, writer 2 loses to it


def put(key, value, vid=VID):
    return lambda robot: robot.stigmergy(vid).put(key, value)


def get(key, vid=VID, into=None):
    def action(robot):
        value = robot.stigmergy(vid).get(key)
        if into is not None:
            into.append(value)

    return action


def both(*actions):
    def action(robot):
        for each in actions:
            each(robot)

    return action


def stored(probe, key, vid=VID):
    info = probe.robot.stigmergy(vid).entry(key)
    return None if info is None else Entry(*info[:4])


@pytest.fixture
def probe(tmp_path):
    return Probe(tmp_path, robot_id=PROBE)


# -- put ---------------------------------------------------------------------


def test_put_on_a_new_key_stores_timestamp_one_and_queues_a_put(probe):
    probe.step()
    sent = probe.step(action=put("k", 7))
    assert sent.messages == (StigPut(VID, "k", 7, 1, PROBE, DT),)
    assert stored(probe, "k") == Entry(7, 1, PROBE, DT)


def test_put_on_an_existing_key_raises_its_timestamp_and_takes_the_writer(probe):
    probe.receive(StigPut(VID, "k", "theirs", 4, 9, 0.0))
    sent = probe.step(action=put("k", "mine"))
    assert of_kind(sent, StigPut) == [StigPut(VID, "k", "mine", 5, PROBE, DT)]
    assert stored(probe, "k") == Entry("mine", 5, PROBE, DT)


def test_timestamps_are_per_key_and_per_stigmergy(probe):
    probe.step(action=both(put("a", 1), put("a", 2), put("a", 3), put("b", 1), put("a", 9, vid=2)))
    assert stored(probe, "a").timestamp == 3
    assert stored(probe, "b").timestamp == 1
    assert stored(probe, "a", vid=2).timestamp == 1


def test_put_none_on_an_existing_key_queues_a_removal_and_hides_the_key(probe):
    probe.step(action=put("k", 1))
    seen = []
    sent = probe.step(action=both(put("k", None), get("k", into=seen)))
    stigmergy = probe.robot.stigmergy(VID)
    # The get() that followed carries the removal (one message per key), with the raised timestamp.
    (query,) = of_kind(sent, StigQuery)
    assert (query.key, query.value, query.timestamp, query.writer) == ("k", None, 2, PROBE)
    assert seen == [None]
    assert (stigmergy.size(), stigmergy.keys(), stigmergy.entry("k")) == (0, [], None)
    visited = []
    stigmergy.foreach(lambda *item: visited.append(item))
    assert visited == []


def test_put_none_alone_floods_a_put_of_none(probe):
    probe.step(action=put("k", 1))
    sent = probe.step(action=put("k", None))
    assert sent.messages == (StigPut(VID, "k", None, 2, PROBE, DT),)


def test_put_none_on_a_missing_or_removed_key_does_nothing(probe):
    assert probe.step(action=put("ghost", None)).messages == ()
    probe.step(action=both(put("k", 1), put("k", None)))
    assert probe.step(action=put("k", None)).messages == ()


def test_a_re_put_after_removal_continues_the_timestamp(probe):
    probe.step(action=both(put("k", 1), put("k", None)))
    sent = probe.step(action=put("k", 2))
    assert of_kind(sent, StigPut) == [StigPut(VID, "k", 2, 3, PROBE, DT)]


def test_a_stale_put_does_not_resurrect_a_removed_key(probe):
    probe.receive(StigPut(VID, "k", "old", 1, 9, 0.0))
    probe.receive(StigPut(VID, "k", None, 2, 9, 0.0))
    sent = probe.receive(StigPut(VID, "k", "old", 1, 9, 0.0))
    assert sent.messages == ()
    assert probe.robot.stigmergy(VID).entry("k") is None


def test_removal_and_re_add_reach_every_robot(tmp_path):
    driver = HandDriver(tmp_path, 3, line(3))
    driver.step({0: put("k", 1)})
    driver.settle()
    driver.step({2: put("k", None)})
    driver.settle()
    assert [driver.visible_store(i, VID) for i in range(3)] == [{}, {}, {}]
    driver.step({0: put("k", 3)})
    driver.settle()
    assert all(driver.visible_store(i, VID)["k"][:3] == (3, 3, 0) for i in range(3))


# -- get -------------------------------------------------------------------------


def test_get_returns_the_local_value_and_queries_with_the_local_entry(probe):
    probe.receive(StigPut(VID, "k", "v", 3, 9, 0.25))
    seen = []
    sent = probe.step(action=get("k", into=seen))
    (query,) = sent.messages
    assert seen == ["v"]
    assert type(query) is StigQuery
    assert query[:6] == (VID, "k", "v", 3, 9, 0.25)
    assert query.origin == PROBE


def test_get_of_an_unknown_key_returns_none_and_queries_with_timestamp_zero(probe):
    seen = []
    sent = probe.step(action=get("k", into=seen))
    (query,) = sent.messages
    assert seen == [None]
    assert (type(query), query.value, query.timestamp, query.origin) == (StigQuery, None, 0, PROBE)
    assert probe.robot.stigmergy(VID).size() == 0


def test_every_get_is_a_new_query(probe):
    first = probe.step(action=get("k")).messages[0]
    second = probe.step(action=get("k")).messages[0]
    assert first.serial != second.serial


# -- received PUT --------------------------------------------------------------------


def test_a_put_for_an_unknown_key_is_stored_and_flooded_on(probe):
    remote = StigPut(VID, "k", "v", 2, 9, 0.5)
    sent = probe.receive(remote)
    assert sent.messages == (remote,)
    assert stored(probe, "k") == Entry("v", 2, 9, 0.5)


def test_a_newer_put_replaces_the_local_entry_and_is_flooded_on(probe):
    probe.step(action=put("k", "mine"))
    newer = StigPut(VID, "k", "theirs", 2, 2, 0.0)
    assert probe.receive(newer).messages == (newer,)
    assert stored(probe, "k") == Entry("theirs", 2, 2, 0.0)


@pytest.mark.parametrize(
    "remote",
    [StigPut(VID, "k", "older", 1, 9, 0.0), StigPut(VID, "k", "same writer and ts", 2, 9, 0.0)],
    ids=["older", "same-writer-same-timestamp"],
)
def test_an_older_or_identical_put_is_ignored(probe, remote):
    probe.receive(StigPut(VID, "k", "local", 2, 9, 0.0))
    assert probe.receive(remote).messages == ()
    assert stored(probe, "k") == Entry("local", 2, 9, 0.0)


def test_a_put_floods_one_hop_per_step(tmp_path):
    driver = HandDriver(tmp_path, 5, line(5))
    driver.step({0: put("k", "v")})
    for step in range(1, 5):
        holders = [i for i in range(5) if driver.visible_store(i, VID)]
        assert holders == list(range(step))
        driver.step()
    assert all(driver.visible_store(i, VID) == {"k": ("v", 1, 0, 0.0)} for i in range(5))


# -- received QUERY ------------------------------------------------------------------


def query(value, timestamp, writer=9, origin=9, serial=1, key="k"):
    return StigQuery(VID, key, value, timestamp, writer, 0.0, origin, serial)


def test_a_query_for_a_key_unknown_here_and_there_is_forwarded_unchanged(probe):
    unanswered = query(None, 0)
    assert probe.receive(unanswered).messages == (unanswered,)
    assert stored(probe, "k") is None


def test_a_query_carrying_a_value_for_an_unknown_key_is_stored_and_put(probe):
    sent = probe.receive(query("v", 2))
    assert sent.messages == (StigPut(VID, "k", "v", 2, 9, 0.0),)
    assert stored(probe, "k") == Entry("v", 2, 9, 0.0)


def test_a_query_newer_than_the_local_entry_is_stored_and_put(probe):
    probe.receive(StigPut(VID, "k", "old", 1, 2, 0.0))
    sent = probe.receive(query("new", 3))
    assert sent.messages == (StigPut(VID, "k", "new", 3, 9, 0.0),)
    assert stored(probe, "k") == Entry("new", 3, 9, 0.0)


@pytest.mark.parametrize("carried", [query(None, 0), query("stale", 1)], ids=["unknown-there", "stale-there"])
def test_a_query_older_than_the_local_entry_gets_the_local_entry_as_the_only_reply(probe, carried):
    probe.receive(StigPut(VID, "k", "fresh", 4, 2, 0.125))
    assert probe.receive(carried).messages == (StigPut(VID, "k", "fresh", 4, 2, 0.125),)
    assert stored(probe, "k") == Entry("fresh", 4, 2, 0.125)


def test_a_query_with_the_local_entry_needs_no_reply(probe):
    probe.receive(StigPut(VID, "k", "v", 2, 9, 0.0))
    assert probe.receive(query("v", 2)).messages == ()


def test_a_query_in_a_tie_with_another_writer_is_a_conflict(probe):
    probe.step(action=put("k", "mine"))
    lost = []
    probe.robot.stigmergy(VID).onconflictlost(lambda key, entry: lost.append((key, entry)))
    probe.receive(query("theirs", 1, writer=9))
    assert stored(probe, "k") == Entry("theirs", 1, 9, 0.0)
    assert lost == [("k", Entry("mine", 1, PROBE, 0.0))]


# -- unanswered queries die out -------------------------------------------------------


def test_a_query_for_a_key_nobody_holds_is_forwarded_once_per_robot_then_dies(tmp_path):
    ring = line(6) + [(5, 0)]
    driver = HandDriver(tmp_path, 6, ring)
    driver.step({0: get("ghost")})
    driver.settle()
    senders = [i for packets in driver.history for i, p in packets.items() if of_kind(p, StigQuery)]
    assert sorted(senders) == list(range(6))
    assert all(driver.visible_store(i, VID) == {} for i in range(6))


def test_unanswered_queries_are_told_apart_by_origin_and_serial(probe):
    first = query(None, 0, origin=9, serial=1)
    assert probe.receive(first).messages == (first,)
    assert probe.receive(first).messages == ()
    again_later = query(None, 0, origin=9, serial=2)
    assert probe.receive(again_later).messages == (again_later,)
    from_elsewhere = query(None, 0, origin=7, serial=1)
    assert probe.receive(from_elsewhere).messages == (from_elsewhere,)


def test_a_robot_does_not_forward_its_own_unanswered_query(probe):
    own = probe.step(action=get("ghost")).messages[0]
    assert probe.receive(own).messages == ()


# -- conflicts -----------------------------------------------------------------------


def test_by_default_the_higher_writer_wins_a_tie(probe):
    probe.step(action=put("k", "mine"))
    probe.receive(StigPut(VID, "k", "lower", 1, 2, 0.0))
    assert stored(probe, "k").value == "mine"
    probe.receive(StigPut(VID, "k", "higher", 1, 9, 0.0))
    assert stored(probe, "k").value == "higher"


def test_by_default_a_value_beats_a_removal_whatever_the_writers(probe):
    probe.step(action=both(put("k", "mine"), put("k", None)))  # own tombstone at ts 2, writer 5
    probe.receive(StigPut(VID, "k", "lower writer", 2, 2, 0.0))
    assert stored(probe, "k").value == "lower writer"
    probe.receive(StigPut(VID, "k", None, 2, 9, 0.0))
    assert stored(probe, "k").value == "lower writer"


def test_onconflict_decides_and_sees_key_local_and_remote(probe):
    seen = []

    def keep_local(key, local, remote):
        seen.append((key, local, remote))
        return local

    probe.step(action=both(lambda robot: robot.stigmergy(VID).onconflict(keep_local), put("k", "mine")))
    probe.receive(StigPut(VID, "k", "theirs", 1, 9, 0.5))
    assert stored(probe, "k").value == "mine"
    assert seen == [("k", Entry("mine", 1, PROBE, 0.0), Entry("theirs", 1, 9, 0.5))]


def test_onconflictlost_fires_only_when_this_robots_own_entry_loses(probe):
    lost = []
    probe.step(action=put("own", "mine"))
    probe.robot.stigmergy(VID).onconflictlost(lambda key, entry: lost.append((key, entry)))
    probe.receive(StigPut(VID, "own", "loser", 1, 2, 0.0))
    assert lost == []
    probe.receive(StigPut(VID, "relayed", "from 7", 1, 7, 0.0))
    probe.receive(StigPut(VID, "relayed", "from 9", 1, 9, 0.0))
    assert lost == []
    probe.receive(StigPut(VID, "own", "winner", 1, 9, 0.0))
    assert lost == [("own", Entry("mine", 1, PROBE, 0.0))]


def test_simultaneous_writes_settle_on_the_higher_writer_everywhere(tmp_path):
    driver = HandDriver(tmp_path, 4, line(4))
    lost = []
    driver.step(
        {
            0: both(lambda robot: robot.stigmergy(VID).onconflictlost(lambda k, e: lost.append(e)), put("k", "zero")),
            3: put("k", "three"),
        }
    )
    driver.settle()
    assert all(driver.visible_store(i, VID) == {"k": ("three", 1, 3, 0.0)} for i in range(4))
    assert lost == [Entry("zero", 1, 0, 0.0)]


# -- out-queue -----------------------------------------------------------------------


def congest(robot):
    """Fill this step's packet with a broadcast, so stigmergy messages must wait."""
    robot.neighbors.broadcast("filler", "x" * 960)


def test_under_congestion_only_the_latest_message_per_key_travels(probe):
    sent = probe.step(action=both(congest, put("k", 1), put("k", 2), put("k", 3), put("k", 4, vid=2)))
    assert of_kind(sent, Broadcast) and not of_kind(sent, StigPut)
    assert probe.step().messages == (StigPut(VID, "k", 3, 3, PROBE, 0.0), StigPut(2, "k", 4, 1, PROBE, 0.0))
    assert probe.step().messages == ()


def test_a_waiting_put_is_replaced_by_a_later_query_for_the_same_key(probe):
    probe.step(action=both(congest, put("k", 1), get("k")))
    (only,) = probe.step().messages
    assert type(only) is StigQuery and only[:5] == (VID, "k", 1, 1, PROBE)


# -- inspection ------------------------------------------------------------------------


def test_size_keys_foreach_and_entry_report_present_keys_with_their_age(tmp_path):
    driver = HandDriver(tmp_path, 2, [(0, 1)])
    driver.step()
    driver.step({0: both(put("a", 1), put("b", 2), put("c", 3), put("c", None))})
    for _ in range(3):
        driver.step()
    reader = driver.robot(1).stigmergy(VID)  # robot 1's clock is now 4 * DT, the put was at 1 * DT
    visited = []
    reader.foreach(lambda key, value, writer: visited.append((key, value, writer)))
    assert (reader.size(), sorted(reader.keys()), sorted(visited)) == (2, ["a", "b"], [("a", 1, 0), ("b", 2, 0)])
    info = reader.entry("a")
    assert (info.value, info.timestamp, info.writer, info.origin_time) == (1, 1, 0, DT)
    assert info.age == pytest.approx(3 * DT)


# -- oversize messages -------------------------------------------------------------------


def test_an_oversize_put_raises_at_the_call_and_blocks_nothing(probe):
    outcome = []

    def oversize_then_small(robot):
        with pytest.raises(MessageTooLarge, match="bytes"):
            robot.stigmergy(VID).put("big", "x" * 2000)
        robot.stigmergy(VID).put("small", 1)
        outcome.append(robot.stigmergy(VID).entry("big"))

    sent = probe.step(action=oversize_then_small)
    assert outcome == [None]
    assert probe.runtime.failure is None
    assert sent.messages == (StigPut(VID, "small", 1, 1, PROBE, 0.0),)


def test_a_refused_put_is_refused_alike_on_both_paths_and_changes_nothing(tmp_path):
    """A bad key, an unsendable value, an oversize value: the same error (type and text) with the C put as in Python,
    and nothing stored or queued; the puts around them, a removal and a removal of what is absent, as in Python."""
    puts = [("a", 1), (1.5, 1), ("b", object()), ("c", "x" * 2000), ("a", [2]), ("b", 3), ("b", None), ("b", None), (True, 0)]

    def run(python):
        with speedups.python_path() if python else contextlib.nullcontext():
            probe = Probe(tmp_path)
        outcomes = []

        def put_all(robot):
            for key, value in puts:
                try:
                    robot.stigmergy(VID).put(key, value)
                    outcomes.append((robot.stigmergy(VID).size(), sorted(robot.stigmergy(VID).entries.items())))
                except (TypeError, ValueError) as error:
                    outcomes.append((type(error), str(error)))

        sent = probe.step(action=put_all)
        return outcomes, sent.messages

    in_c = run(python=False)
    assert in_c == run(python=True)
    errors = [outcome[0] for outcome in in_c[0] if isinstance(outcome[0], type)]
    assert errors == [TypeError, UnsendableValue, MessageTooLarge, TypeError]
    assert in_c[1] == (StigPut(VID, "a", (2,), 2, PROBE, 0.0), StigPut(VID, "b", None, 2, PROBE, 0.0))


def test_a_relayed_put_too_big_for_the_relays_packets_is_dropped_and_counted(tmp_path):
    driver = HandDriver(tmp_path, 3, line(3), packet_bytes={0: 1024, 1: 256, 2: 1024})
    driver.step({0: put("big", "x" * 500)})
    driver.step({1: put("small", 1)})
    driver.settle()
    relay = driver.runtimes[1]
    assert relay.stats["messages_dropped_oversize"] == 1
    assert relay.failure is None
    assert set(driver.visible_store(1, VID)) == {"big", "small"}
    assert set(driver.visible_store(2, VID)) == {"small"}


def largest_putable_value(packet_bytes: int, writer: int) -> str:
    """A string whose PUT is exactly as large as a packet may carry."""
    limit = packet_bytes - 40
    value = "x"
    while len(encode_message(StigPut(VID, "k", value + "x", 1, writer, 0.0))) <= limit:
        value += "x"
    return value


def test_reading_any_value_that_could_be_put_never_raises(tmp_path):
    # A QUERY is a few bytes longer than the PUT that brought the value: the read must still answer.
    driver = HandDriver(tmp_path, 2, [(0, 1)])
    value = largest_putable_value(1024, writer=0)
    driver.step({0: put("k", value)})
    read = []
    driver.step({1: get("k", into=read)})
    assert driver.runtimes[1].failure is None
    assert read == [value]
    assert driver.runtimes[1].stats["messages_dropped_oversize"] == 1


@pytest.mark.parametrize("key", [1.5, (1, 2), None, True], ids=["float", "tuple", "None", "bool"])
def test_a_key_the_wire_cannot_carry_is_refused_at_the_call(tmp_path, key):
    driver = HandDriver(tmp_path, 2, [(0, 1)])
    refused = []

    def attempt(robot):
        for call in (lambda: robot.stigmergy(VID).put(key, "v"), lambda: robot.stigmergy(VID).get(key)):
            with pytest.raises(TypeError, match="int or str"):
                call()
            refused.append(call)

    driver.step({0: attempt})
    driver.step()
    assert len(refused) == 2
    assert driver.runtimes[1].stats["packets_malformed"] == 0


def test_mutating_a_value_after_put_does_not_split_the_swarm(tmp_path):
    driver = HandDriver(tmp_path, 3, [(0, 1)])
    value = [1]
    driver.step({0: put("k", value)})
    driver.settle()
    value.append(2)
    driver.connect(0, 2)  # a robot arriving later asks for the key
    driver.step({2: get("k")})
    driver.settle()
    wire = [msgpack.packb(driver.visible_store(i, VID)["k"][0]) for i in range(3)]
    assert wire[1] == wire[2]


def test_a_timestamp_no_robot_could_raise_is_dropped_at_decoding(probe):
    probe.receive(StigPut(VID, "k", "v", 2**64 - 1, 9, 0.0))
    assert probe.runtime.stats["packets_malformed"] == 1
    probe.step(action=put("k", "mine"))
    assert probe.runtime.failure is None
    assert stored(probe, "k") == Entry("mine", 1, PROBE, DT)


def test_a_write_over_the_largest_accepted_timestamp_keeps_the_writer_readable(probe):
    probe.receive(StigPut(VID, "k", "v", MAX_TIMESTAMP, 9, 0.0))
    probe.step(action=put("k", "mine"))  # the harness decodes what the robot emits
    assert probe.runtime.failure is None


# -- convergence -------------------------------------------------------------------------


@st.composite
def swarm_scenarios(draw):
    n = draw(st.integers(2, 7))
    tree = [(draw(st.integers(0, i - 1)), i) for i in range(1, n)]
    extra = draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), max_size=n))
    edges = tree + [(a, b) for a, b in extra if a != b]
    writes = draw(
        st.lists(
            st.tuples(
                st.integers(0, 6),  # step
                st.integers(0, n - 1),  # writer robot
                st.sampled_from(["a", "b", 0, 1]),
                # Small enough for the smallest budget: an oversize put would stop the robot.
                st.one_of(st.none(), st.integers(-3, 3), st.text("xyz", max_size=4)),
            ),
            max_size=25,
        )
    )
    packet_bytes = draw(st.sampled_from([64, 100, 1024]))
    return n, edges, writes, packet_bytes


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(scenario=swarm_scenarios())
def test_random_writes_on_random_topologies_converge_to_one_store(tmp_path, scenario):
    n, edges, writes, packet_bytes = scenario
    driver = HandDriver(tmp_path, n, edges, packet_bytes=packet_bytes)
    for step in range(7):
        actions = {}
        for when, robot, key, value in writes:
            if when == step:
                previous = actions.get(robot)
                actions[robot] = put(key, value) if previous is None else both(previous, put(key, value))
        driver.step(actions)
        assert all(len(data) <= packet_bytes for data in driver.in_flight.values())
    driver.settle()
    assert all(runtime.failure is None for runtime in driver.runtimes)
    stores = [driver.visible_store(i, VID) for i in range(n)]
    assert all(store == stores[0] for store in stores)


def test_a_rule_made_winner_is_held_and_sent_frozen_and_bad_fields_stop_the_robot(probe):
    made = [1, [2, 3]]
    probe.step(action=both(lambda robot: robot.stigmergy(VID).onconflict(lambda k, local, remote: Entry(made, 1, 7, 0.0)),
                           put("k", "mine")))
    sent = probe.receive(StigPut(VID, "k", "theirs", 1, 9, 0.5))
    made.append("changed later")
    assert stored(probe, "k") == Entry((1, (2, 3)), 1, 7, 0.0)
    assert sent.messages == (StigPut(VID, "k", (1, (2, 3)), 1, 7, 0.0),)
    probe.robot.stigmergy(VID).onconflict(lambda k, local, remote: Entry("x", 1.5, 7, 0.0))
    probe.receive(StigPut(VID, "k", "other", 1, 8, 0.5))
    assert "timestamp 1.5" in probe.runtime.failure


def test_a_stigmergy_id_is_a_plain_int_whatever_was_made_before(tmp_path):
    from enum import IntEnum

    class Channel(IntEnum):
        ONE = 1

    probe = Probe(tmp_path)
    made = []
    probe.step(action=lambda robot: made.extend([robot.stigmergy(1), robot.stigmergy(1), robot.stigmergy(Channel.ONE)]))
    assert made[0] is made[1] is made[2] and type(made[0].vid) is int
    for vid in (True, 1.0, "1", None):  # True == 1 and hashes as 1: refused all the same
        errors = []

        def ask(robot, vid=vid):
            try:
                robot.stigmergy(vid)
            except TypeError as error:
                errors.append(str(error))

        probe.step(action=ask)
        assert errors == [f"stigmergy id must be an int, got {type(vid).__name__}"]
