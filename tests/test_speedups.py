"""The optional C speedups of the receive path give exactly what the Python path gives.

`swarmrt.runtime._speedups` is built by the README's install (gcc is one of CI's system
packages), so these tests fail rather than skip where it is missing: a run without it would
test only the Python path while the bench figures come from C.
"""

from __future__ import annotations

import collections
import functools
import itertools
from pathlib import Path
from types import MappingProxyType

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmrt.runtime import RobotRuntime, messages, outbox, receive, robot, speedups, stigmergy
from swarmrt.runtime.speedups import compiled  # the C module (None where not built: the first test says so)
from swarmrt.runtime.messages import MAX_TIMESTAMP, VERSION, Entry, Kind, MalformedPacket, StigPut, decode_packet

from test_golden import GOLDEN, run_digest


def test_the_speedups_are_built_by_the_install():
    assert speedups.BUILT, "swarmrt.runtime._speedups is missing: reinstall with a C compiler (pip install -e .)"
    for module, name, _ in speedups.bindings():
        assert getattr(module, name) is getattr(compiled, name)  # bound to the C where it is built


def test_every_speedup_is_bound_and_the_python_path_switches_each():
    in_c = {name for name in dir(compiled) if not name.startswith("_")}
    assert in_c == {name for _, name, _ in speedups.bindings()}  # none built and left unused
    with speedups.python_path():
        for module, name, python in speedups.bindings():
            assert getattr(module, name) is python
    for module, name, _ in speedups.bindings():
        assert getattr(module, name) is getattr(compiled, name)  # and back


# Raw messages as msgpack decodes them: valid PUTs, PUTs one defect away, other kinds, junk.
wire_ints = st.integers(-(2**63), 2**64 - 1)  # what msgpack carries
numbers = st.one_of(wire_ints, st.floats(allow_nan=False), st.booleans())
keys = st.one_of(st.integers(-5, 5), st.sampled_from(["a", "b", "é"]), numbers, st.none(), st.binary(max_size=2))
values = st.one_of(st.none(), wire_ints, st.text(max_size=3), st.tuples(wire_ints))
good_puts = st.tuples(
    st.just(int(Kind.STIG_PUT)),
    st.integers(0, 3),
    st.one_of(st.integers(-5, 5), st.sampled_from(["a", "b", "é"])),
    values,
    st.one_of(st.integers(0, 20), st.just(MAX_TIMESTAMP)),
    st.integers(0, 4),
    st.one_of(st.floats(allow_nan=False), st.integers(-3, 3)),
)


@st.composite
def bad_puts(draw):
    put = list(draw(good_puts))
    field = draw(st.integers(0, 7))
    if field == 7:
        put = put[: draw(st.integers(0, 6))] if draw(st.booleans()) else [*put, 0]
    elif field == 2:
        put[2] = draw(keys)
    elif field == 3:
        put[3] = draw(values)
    else:
        put[field] = draw(numbers)
    return tuple(put)


others = st.one_of(
    st.tuples(st.just(int(Kind.BROADCAST)), st.text(max_size=2), values),
    st.tuples(st.just(int(Kind.SWARM_JOIN)), st.integers(0, 3)),
    st.tuples(st.sampled_from([2.0, True, 99]), wire_ints),
    st.sampled_from([(), 7, "\x02", b"\x02", MappingProxyType({0: 2})]),
)
raw_messages = st.lists(st.one_of(good_puts, good_puts, bad_puts(), others), max_size=8).map(tuple)


def _python_decode(raw: tuple) -> tuple | str:
    try:
        return messages._decode_messages(raw)
    except MalformedPacket:
        return "malformed"


def _is_put_kind(message) -> bool:
    return type(message) is tuple and len(message) > 0 and type(message[0]) is int and message[0] == Kind.STIG_PUT


def _expected_lane(raw: tuple) -> tuple[int, int] | None:
    """The rule the C lane follows, in Python: the PUTs are one block, and the Python decoder takes each of them."""
    kinds = [_is_put_kind(m) for m in raw]
    if True not in kinds:
        return None
    start = stop = kinds.index(True)
    while stop < len(raw) and kinds[stop]:
        stop += 1
    if any(kinds[stop:]) or _python_decode(raw[start:stop]) == "malformed":
        return None
    return start, stop


@settings(max_examples=600, deadline=None)
@given(raw_messages)
def test_the_put_lane_takes_exactly_the_valid_puts_the_python_decoder_takes(raw):
    lane = compiled.put_lane(raw, StigPut, Entry)
    expected = _expected_lane(raw)
    if lane is None or expected is None:
        assert lane is expected is None
        return
    start, stop, puts, vids, lane_keys, timestamps, entries = lane
    assert (start, stop) == expected
    assert puts == messages._decode_messages(raw[start:stop])
    assert all(type(p) is StigPut and type(e) is Entry for p, e in zip(puts, entries))
    assert entries == tuple(Entry(*p[2:]) for p in puts)
    assert (vids, lane_keys, timestamps) == (tuple(p.vid for p in puts), tuple(p.key for p in puts), tuple(p.timestamp for p in puts))
    # Not copies: the very objects msgpack decoded, as the Python decoder's slices hold them.
    assert all(a is b for p, m in zip(puts, raw[start:stop]) for a, b in zip(p, m[1:]))
    # Lazily, the same lane and columns, with the PUTs left as msgpack read them and no entries built.
    lazy = compiled.put_lane(raw, None, None)
    assert lazy[:2] == (start, stop) and lazy[3:6] == (vids, lane_keys, timestamps) and lazy[6] is None
    assert lazy[2] == raw[start:stop] and all(a is b for a, b in zip(lazy[2], raw[start:stop]))


@settings(max_examples=300, deadline=None)
@given(raw_messages, st.integers(0, 2**31), st.floats(0, 10))
def test_a_packet_decodes_the_same_with_and_without_the_speedups(raw, seq, send_time):
    data = messages.packer.pack([VERSION, 3, seq, send_time, raw])
    with_c = _decoded(data)
    with speedups.python_path():
        without = _decoded(data)
    assert with_c[0] == without[0]
    decoded, runs = with_c
    if runs is not None:  # the PUT index names exactly the packet's PUTs, in order
        indexed = [m for run in runs for m in decoded[3][run.start:run.start + len(run.keys)]]
        assert indexed == [m for m in decoded[3] if type(m) is StigPut]
        assert [k for run in runs for k in run.keys] == [m.key for m in indexed]
        assert all(m.vid == run.vid for run in runs for m in decoded[3][run.start:run.start + len(run.keys)])


def _decoded(data: bytes, lazy: bool = False):
    try:
        packet = decode_packet(data, lazy)
    except MalformedPacket:
        return ("malformed",), None
    return packet[:4], packet.puts


@settings(max_examples=300, deadline=None)
@given(raw_messages, st.integers(0, 2**31))
def test_a_lazy_decoding_refuses_what_the_full_one_refuses_and_keeps_the_raw_puts(raw, seq):
    data = messages.packer.pack([VERSION, 3, seq, 0.5, raw])
    (full, full_runs), (lazy, lazy_runs) = _decoded(data), _decoded(data, lazy=True)
    assert (full == ("malformed",)) == (lazy == ("malformed",))
    if full_runs is None:
        assert lazy == full and lazy_runs is None
        return
    assert [run[:4] for run in lazy_runs] == [run[:4] for run in full_runs] and all(run.entries is None for run in lazy_runs)
    # The lane's messages are the raw PUTs; each is the full decoding's StigPut with its kind in front.
    for run in lazy_runs:
        lane = slice(run.start, run.start + len(run.keys))
        assert [(int(Kind.STIG_PUT), *m) for m in full[3][lane]] == list(lazy[3][lane])
    outside = [i for i in range(len(full[3])) if not any(r.start <= i < r.start + len(r.keys) for r in full_runs)]
    assert [lazy[3][i] for i in outside] == [full[3][i] for i in outside]


def test_a_well_formed_packet_takes_the_c_lane():
    # The speedup must not silently fall back: an out-queue's packet (other lanes around one PUT lane) is indexed.
    raw = [(int(Kind.BROADCAST), "t", 1), *[(int(Kind.STIG_PUT), 1, k, k, 1, 2, 0.5) for k in range(5)], (int(Kind.SWARM_JOIN), 3)]
    packet = decode_packet(msgpack.packb([VERSION, 3, 0, 0.0, raw]))
    assert packet.puts is not None and [(run.vid, run.start, run.keys) for run in packet.puts] == [(1, 1, (0, 1, 2, 3, 4))]


# Anything msgpack carries, to check the C scanner's sizes of every type: nested arrays and maps,
# strings and bins of every length class, ext types, single floats (Packer(use_single_float=True)).
msgpack_values = st.recursive(
    st.one_of(st.none(), st.booleans(), wire_ints, st.floats(allow_nan=False, width=32), st.text(max_size=40),
              st.binary(max_size=300), st.builds(msgpack.ExtType, st.integers(0, 127), st.binary(max_size=20))),
    lambda inner: st.one_of(st.lists(inner, max_size=20), st.dictionaries(st.integers(-3, 300) | st.text(max_size=3), inner, max_size=17)),
    max_leaves=30,
)


@settings(max_examples=150, deadline=None)  # generating large nested values is most of its time
@given(st.lists(msgpack_values, max_size=20), st.booleans(), st.booleans())
def test_message_bytes_slices_each_message_as_it_was_encoded(values, single_float, bin_type):
    packer = msgpack.Packer(use_single_float=single_float, use_bin_type=bin_type)
    data = packer.pack([VERSION, 3, 0, 0.5, values])
    slices = compiled.message_bytes(data)
    assert len(slices) == len(values)
    assert [slices[i] for i in range(len(values))] == [packer.pack(value) for value in values]
    with pytest.raises(IndexError):
        slices[len(values)]
    # Cut short, or with bytes after it, it is not a packet: no slices. Every cut of a short packet, and of
    # a long one about 300 spread over it plus its last 64 (the examples' objects end at different places).
    cuts = set(range(0, len(data), max(1, len(data) // 300))) | set(range(max(0, len(data) - 64), len(data)))
    assert {compiled.message_bytes(data[:cut]) for cut in cuts} == {None}
    assert compiled.message_bytes(data + b"\xc0") is None


def test_message_bytes_reads_the_long_forms_and_refuses_what_is_not_a_packet():
    long_forms = ["s" * 70_000, b"b" * 70_000, list(range(70_000)), {i: i for i in range(70_000)}, msgpack.ExtType(1, b"e" * 300)]
    slices = compiled.message_bytes(msgpack.packb([VERSION, 3, 0, 0.5, long_forms], use_bin_type=True))
    assert [slices[i] for i in range(len(long_forms))] == [msgpack.packb(v, use_bin_type=True) for v in long_forms]
    for not_a_packet in [b"", msgpack.packb([1, 2, 3, 4]), msgpack.packb([1, 2, 3, 4, 5]), msgpack.packb({"a": 1}),
                         b"\x95\x01\x03\x00\xc1\x90", b"\x95\x01\x03\x00\x00\xdd\xff\xff\xff\xff"]:
        assert compiled.message_bytes(not_a_packet) is None
    with pytest.raises(TypeError):
        compiled.message_bytes(bytearray(msgpack.packb([VERSION, 3, 0, 0.5, []])))


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=60))
def test_message_bytes_of_any_bytes_is_none_or_what_msgpack_reads(data):
    slices = compiled.message_bytes(data)
    if slices is None:
        return
    raw = msgpack.unpackb(data, strict_map_key=False, raw=True)  # the scanner found a whole packet: msgpack reads one
    assert len(raw) == 5 and len(slices) == len(raw[4])
    assert [msgpack.unpackb(slices[i], strict_map_key=False, raw=True) for i in range(len(slices))] == list(raw[4])


def test_a_decoded_packet_relays_its_puts_as_they_came(tmp_path: Path):
    from runtime_harness import Probe, delivery

    # A PUT whose timestamp is spelled as a uint64 (0xcf), longer than this runtime would write it.
    put = b"\x97\x02\x01\xa1k\xa1v\xcf" + (2).to_bytes(8, "big") + b"\x09\xcb" + (0).to_bytes(8, "big")
    data = b"\x95\x01\x09\x00\xcb" + (0).to_bytes(8, "big") + b"\x91" + put
    assert msgpack.unpackb(data)[4] == [[2, 1, "k", "v", 2, 9, 0.0]]
    probe = Probe(tmp_path, robot_id=5)
    sent = probe.runtime.step(0.0, [delivery(9, data)], {})[0]
    assert sent.endswith(put) and probe.runtime.sent.encoded == (put,)
    with speedups.python_path():  # the Python path encodes the relay again, in this runtime's spelling
        probe = Probe(tmp_path, robot_id=5)
        sent = probe.runtime.step(0.0, [delivery(9, data)], {})[0]
    assert not sent.endswith(put) and sent.endswith(messages.packer.pack((2, 1, "k", "v", 2, 9, 0.0)))


entries_dicts = st.dictionaries(st.integers(0, 6), st.builds(Entry, st.none(), st.integers(0, 4), st.integers(0, 2), st.just(0.0)), max_size=6)


def _heard(stored, heard):
    keys = tuple(h[0] for h in heard)
    timestamps = tuple(h[1] for h in heard)
    # Some PUTs carry the very entry stored (shared along a relay chain), others an equal or different copy.
    entries = tuple(stored[k] if same and k in stored else Entry(None if t % 2 else "v", t, w, 0.0) for k, t, w, same in heard)
    return keys, timestamps, entries


heard_puts = st.lists(st.tuples(st.integers(0, 6), st.integers(0, 4), st.integers(0, 2), st.booleans()), max_size=8)


@settings(max_examples=500, deadline=None)
@given(entries_dicts, heard_puts)
def test_store_newer_is_the_python_scan(stored, heard):
    keys, timestamps, entries = _heard(stored, heard)
    in_c, in_python = dict(stored), dict(stored)
    result = compiled.store_newer(in_c, keys, timestamps, entries)
    assert result == stigmergy.store_newer_in_python(in_python, keys, timestamps, entries)
    assert in_c == in_python and all(in_c[k] is in_python[k] for k in in_c)  # the very entries stored
    stop, _, stored_indices, stored_entries = result
    assert all(i < stop for i in stored_indices) and stored_indices == sorted(set(stored_indices))
    assert stored_entries is entries
    # The same PUTs as raw arrays (a lazy lane) store equal entries, built only for those stored.
    raw = tuple((int(Kind.STIG_PUT), 1, key, *entry) for key, entry in zip(keys, entries))
    lazy_c, lazy_python = dict(stored), dict(stored)
    lazy = compiled.store_newer(lazy_c, keys, timestamps, raw, Entry)
    assert lazy == stigmergy.store_newer_in_python(lazy_python, keys, timestamps, raw, Entry)
    assert lazy_c == lazy_python and len(lazy[3]) == len(keys)
    assert [i for i, entry in enumerate(lazy[3]) if entry is not None] == lazy[2]  # built only where stored
    assert all(type(lazy[3][i]) is Entry for i in lazy[2]) and all(lazy_c[keys[i]] is lazy[3][i] for i in lazy[2][-1:])
    same = [i for i, (k, entry) in enumerate(zip(keys, entries)) if stored.get(k) is entry]
    if not same:  # an entry already held, the very object, is skipped; a raw PUT never is one
        assert lazy[:3] == result[:3] and lazy_c == in_c and all(lazy[3][i] == entries[i] for i in lazy[2])


def test_store_newer_stops_at_a_conflict_and_counts_present_keys():
    stored = {"a": Entry("x", 2, 1, 0.0), "b": Entry("y", 1, 1, 0.0)}
    newer_removal, conflict, after = Entry(None, 3, 1, 0.0), Entry("z", 1, 2, 0.0), Entry("w", 1, 0, 0.0)
    for store_newer in (compiled.store_newer, stigmergy.store_newer_in_python):
        held = dict(stored)
        # "a" removed by a newer PUT (one present key fewer), "c" new (one more), "b" a conflict: stop there.
        heard = (newer_removal, after, conflict, after)
        assert store_newer(held, ("a", "c", "b", "d"), (3, 1, 1, 1), heard) == (2, 0, [0, 1], heard)
        assert held == {"a": newer_removal, "b": stored["b"], "c": after}


relays = st.lists(st.tuples(st.integers(0, 4), st.binary(min_size=1, max_size=12), st.booleans()), max_size=8)


@settings(max_examples=500, deadline=None)
@given(relays, st.lists(st.tuples(st.integers(0, 4), st.sampled_from([int(Kind.STIG_PUT), int(Kind.STIG_QUERY)])), max_size=5),
       st.integers(1, 10))
def test_queue_relays_is_the_python_loop(relayed, waiting, max_bytes):
    """Relays replace what waits under their key in any lane, skip the oversize, and encode what came without bytes."""
    keys = tuple(key for key, _, _ in relayed)
    messages = tuple(StigPut(1, key, value, 1, 0, 0.0) for key, value, _ in relayed)
    encoded = tuple(value if has_bytes else None for _, value, has_bytes in relayed)
    entries = tuple(Entry(value, 1, 0, 0.0) for _, value, _ in relayed)
    indices = list(range(len(relayed)))
    raw = tuple((int(Kind.STIG_PUT), *message) for message in messages)

    def queued():
        lanes, lane_of = [{} for _ in Kind], {}
        for key, lane in waiting:
            lanes[lane][(1, key)] = (b"old", None, None)
            lane_of[(1, key)] = lane
        return lanes, lane_of

    results = []
    for queue_relays in (compiled.queue_relays, outbox.queue_relays_in_python):
        for heard, put_type in ((messages, None), (raw, StigPut)):  # built, or raw PUTs (a lazy lane)
            lanes, lane_of = queued()
            dropped = queue_relays(lanes, lane_of, int(Kind.STIG_PUT), max_bytes, outbox._pack, 1, keys,
                                   indices, 0, heard, encoded, entries, put_type)
            results.append((dropped, [list(lane.items()) for lane in lanes], lane_of))
    assert results[0] == results[1] == results[2] == results[3]
    assert all(type(message) is StigPut for lane in results[1][1] for _, (_, message, _) in lane if message is not None)
# Ints at each edge of msgpack's int forms (fixint, [u]int8..64).
edge_ints = st.sampled_from([0, 1, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32, 2**63 - 1, 2**63, 2**64 - 1,
                             -1, -32, -33, -128, -129, -32768, -32769, -(2**31), -(2**31) - 1, -(2**63)])
# What a robot queues: (kind, text whose length sets the size, vid, key, entry known, replaces its key).
queued_messages = st.lists(st.tuples(st.sampled_from(list(Kind)), st.text(max_size=24), st.integers(0, 1), st.integers(0, 3),
                                     st.booleans(), st.booleans()), max_size=40)


_UNSENDABLE = object()  # a value msgpack cannot carry


def _messages(queued: list):
    """(message, replaces, entry) of each of `queued`, as a script and its relays push them: PUTs and queries under their key, or not."""
    for kind, text, vid, key, known, keyed in queued:
        entry = None
        if kind is Kind.STIG_PUT:
            message = StigPut(vid, key, text, 1, 0, 0.5)
            entry = Entry(text, 1, 0, 0.5) if known else None
        elif kind is Kind.STIG_QUERY:
            message = messages.StigQuery(vid, key, text, 1, 0, 0.5, 3, key)
        elif kind is Kind.BROADCAST:
            message = messages.Broadcast(text, key if known else _UNSENDABLE)
        elif kind is Kind.SWARM_LIST:
            message = messages.SwarmList(tuple(range(len(text))))
        else:
            message = (messages.SwarmJoin if kind is Kind.SWARM_JOIN else messages.SwarmLeave)(key)
        yield message, (vid, key) if keyed and kind in (Kind.STIG_PUT, Kind.STIG_QUERY) else None, entry


def _queue(box: outbox.Outbox, queued: list) -> None:
    """Push `queued` into `box`; what cannot be sent is not queued."""
    for message, replaces, entry in _messages(queued):
        try:
            box.push(message, replaces, entry=entry)
        except (outbox.MessageTooLarge, messages.UnsendableValue):
            pass


@settings(max_examples=400, deadline=None)
@given(queued_messages, st.lists(st.booleans(), min_size=1), st.integers(0, 40))
def test_queue_message_is_the_python_push(queued, with_bytes, max_bytes):
    """A message is queued in its kind's lane, under a new serial key or replacing what waits under its own in any
    lane, encoded unless its bytes came with it; over `max_bytes` or unsendable, it is not: as in Python."""
    results = []
    for queue_message in (compiled.queue_message, outbox.queue_message_in_python):
        lanes, lane_of, serial, sizes = [{} for _ in Kind], {}, itertools.count(), []
        for (message, replaces, entry), given_bytes in zip(_messages(queued), itertools.cycle(with_bytes)):
            encoded = bytes(len(message[0]) if type(message[0]) is str else 1) if given_bytes else None  # a relay's bytes, as they came
            try:
                sizes.append(queue_message(lanes, lane_of, outbox._LANE_OF, serial, max_bytes, outbox._pack, message, replaces, encoded, entry))
            except messages.UnsendableValue:
                sizes.append("unsendable")
        results.append((sizes, [list(lane.items()) for lane in lanes], lane_of, next(serial)))
    assert results[0] == results[1]


# A script's puts: keys valid and not, values that freeze to themselves or to a copy, removals, the unsendable,
# and strings whose length makes the PUT oversize for the limit drawn.
script_values = st.one_of(st.none(), wire_ints, st.floats(allow_nan=False), st.booleans(), st.text(max_size=30),
                          st.lists(st.integers(0, 3), max_size=2), st.just(_UNSENDABLE))
script_puts = st.lists(st.tuples(st.one_of(st.integers(0, 3), st.sampled_from(["a", "é"]), keys), script_values,
                                 st.integers(0, 2), st.floats(allow_nan=False) | st.integers(-3, 3)), max_size=20)
stored_entries = st.dictionaries(st.integers(0, 3), st.builds(Entry, st.none() | st.just("v"), st.integers(0, 4) | st.just(MAX_TIMESTAMP),
                                                              st.integers(0, 2), st.just(0.0)), max_size=4)


def _outcome(call, *args):
    """What `call(*args)` returns, or the type and text of what it raises."""
    try:
        return call(*args)
    except (TypeError, ValueError) as error:  # a bad key, an unsendable value, an oversize message
        return type(error), str(error)


@settings(max_examples=400, deadline=None)
@given(stored_entries, script_puts, st.integers(0, 60))
def test_put_entry_is_the_python_put(stored, puts, room):
    """A put checks its key, skips removing what is absent, raises the timestamp (capped), stores the frozen value and
    queues its PUT replacing what waits under its key, or raises before either: as in Python, error for error."""
    results = []
    for put_entry in (compiled.put_entry, stigmergy.put_entry_in_python):
        box, entries = outbox.Outbox(room + messages.HEADER_RESERVE), dict(stored)
        query = messages.StigQuery(1, 0, None, 0, 0, 0.0, 0, 1)  # waiting, for the PUT of key 0 to replace
        outbox.enqueue(box._lanes, box._lane_of, int(Kind.STIG_QUERY), (1, 0), (b"q", query, None))
        bound = functools.partial(put_entry, *box.put_queue, stigmergy._PUT_TYPES, messages.freeze, stigmergy._check_key, entries, 1)
        changes = [_outcome(bound, key, value, writer, time) for key, value, writer, time in puts]
        results.append((changes, [(key, _typed(entry)) for key, entry in entries.items()],
                        [[(key, _typed(item)) for key, item in lane.items()] for lane in box._lanes], box._lane_of))
    assert results[0] == results[1]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.text(max_size=20), script_values), max_size=12),
       st.integers(0, 40))
def test_push_broadcast_is_the_python_broadcast(broadcasts, room):
    """A broadcast's value is frozen and the Broadcast queued under a new serial key, or refused (oversize, unsendable)
    with the same error, nothing queued: as in Python."""
    results = []
    for push_broadcast in (compiled.push_broadcast, outbox.push_broadcast_in_python):
        box = outbox.Outbox(room + messages.HEADER_RESERVE)
        bound = functools.partial(push_broadcast, box._lanes, box._lane_of, outbox._LANE_OF, box._serial, box.max_message_bytes,
                                  outbox._pack, box._refuse, messages.freeze, messages.Broadcast)
        sizes = [_outcome(bound, topic, value) for topic, value in broadcasts]
        results.append((sizes, [[(key, _typed(item)) for key, item in lane.items()] for lane in box._lanes], next(box._serial)))
    assert results[0] == results[1]


def _typed(value):
    """`value` with the type of each part beside it: equal only if built of the same types (a PutRun, not a tuple)."""
    if isinstance(value, tuple):
        return type(value), tuple(map(_typed, value))
    return type(value), value


def _packed(pack_packet, lanes: list[dict], room: int, run_min: int, sender: int, seq: int, send_time) -> tuple:
    """pack_packet's bytes and packet, and the lanes it leaves, in order."""
    data, packet = pack_packet(lanes, lanes[int(Kind.STIG_PUT)], room, run_min, sender, seq, send_time, outbox._PACKET_TYPES)
    return data, packet, [list(lane.items()) for lane in lanes]


@settings(max_examples=400, deadline=None)
@given(queued_messages, queued_messages, st.integers(0, 200), st.integers(1, 3), edge_ints | wire_ints, edge_ints | wire_ints,
       st.floats(allow_nan=False) | st.integers(-3, 3))
def test_pack_packet_is_the_python_pack(first, then, room, run_min, sender, seq, send_time):
    """A packet takes the lanes in order while they fit, a lane not taken whole stops the rest, its PUTs indexed
    in runs when there are run_min and all their entries are known: the same bytes, types and leftovers as in Python."""
    results = []
    for pack_packet in (compiled.pack_packet, outbox.pack_packet_in_python):
        box = outbox.Outbox(room + messages.HEADER_RESERVE)
        _queue(box, first)
        packed = [_packed(pack_packet, box._lanes, room, run_min, sender, seq, send_time)]
        _queue(box, then)  # what waited, and what came since
        packed.append(_packed(pack_packet, box._lanes, room, run_min, sender, seq, send_time))
        results.append([(data, _typed(packet), left) for data, packet, left in packed])
    assert results[0] == results[1]
    for data, packet, _ in packed:  # the bytes are the packet's, as a receiver decodes them
        assert decode_packet(data)[:4] == packet[:4] and len(data) <= room + messages.HEADER_RESERVE


def test_pack_packet_writes_the_long_array_headers():
    """16 messages and more take an array16 header, 65536 and more an array32: as msgpack writes them."""
    for count in (15, 16, 65535, 65536):
        lanes = [{i: (b"\xc0", None, None) for i in range(count)} for _ in range(2)]
        in_c = compiled.pack_packet([lanes[0]], None, count, 1, 1, 2, 0.5, outbox._PACKET_TYPES)
        in_python = outbox.pack_packet_in_python([lanes[1]], None, count, 1, 1, 2, 0.5, outbox._PACKET_TYPES)
        assert in_c == in_python and in_c[0] == messages.packer.pack([VERSION, 1, 2, 0.5, [None] * count])


class _Host:
    id, time = 0, 7.25
    put_queue = outbox.Outbox(256).put_queue  # the stigmergy binds its put to it; the entry tests never put


@settings(max_examples=300, deadline=None)
@given(entries_dicts, st.lists(st.one_of(st.integers(0, 8), st.just("a")), max_size=6), st.floats(-5, 5) | st.integers(-3, 3))
def test_the_c_entry_reader_is_the_python_method(stored, asked, now):
    host = _Host()
    host.time = now
    read_in_c = stigmergy.VirtualStigmergy(1, host)
    with speedups.python_path():
        read_in_python = stigmergy.VirtualStigmergy(1, host)
    assert type(read_in_c.entry) is compiled.EntryReader and "entry" not in vars(read_in_python)
    for reader in (read_in_c, read_in_python):
        reader.entries.update({k: Entry("v" if k % 2 else e.value, *e[1:]) for k, e in stored.items()})
    answers = [(read_in_c.entry(key), read_in_python.entry(key)) for key in asked]
    assert all(c == p and type(c) is type(p) for c, p in answers)
    for key in ([1], 1.5, (1,), True):  # the keys a put refuses, refused alike on both paths
        for reader in (read_in_c, read_in_python):
            with pytest.raises(TypeError, match=f"stigmergy keys are int or str .*, got {type(key).__name__}"):
                reader.entry(key)


def test_a_stigmergy_reading_in_c_is_collected_with_its_robot():
    import gc
    import weakref

    host = _Host()
    host.stigmergy = stigmergy.VirtualStigmergy(1, host)  # host -> stigmergy -> its reader -> host
    gone = weakref.ref(host)
    del host
    gc.collect()
    assert gone() is None


# A receiver whose handlers log what they hear, in order; a broadcast on "boom" fails it mid-packet.
RECEIVER = """
heard = []


def init(robot):
    robot.neighbors.listen("t", lambda topic, value, sender: heard.append((topic, value, sender)))
    robot.neighbors.listen("boom", lambda topic, value, sender: 1 / 0)
    robot.stigmergy(1).onconflict(lambda key, local, remote: heard.append(("conflict", key)) or (local if key == 0 else remote))


def step(robot):
    heard.append(("step", robot.stigmergy(1).size(), robot.neighbors.count()))
"""

wire_keys = st.sampled_from([0, 1, "a"])
# Few timestamps and writers, so that PUTs often tie with what is held (a conflict); a long value
# is over the receiver's message limit (a relay dropped and counted).
heard_puts_of = st.builds(StigPut, st.sampled_from([1, 2]), wire_keys, st.sampled_from([None, "v", 1, "v" * 30]),
                          st.integers(0, 2), st.integers(0, 1), st.just(0.0))
heard_others = st.one_of(
    st.builds(messages.Broadcast, st.sampled_from(["t", "u", "boom"]), st.integers(0, 3)),
    st.builds(messages.StigQuery, st.sampled_from([1, 2]), wire_keys, st.sampled_from([None, "v"]), st.integers(0, 2),
              st.integers(0, 1), st.just(0.0), st.integers(0, 3), st.integers(0, 3)),
    st.builds(messages.SwarmJoin, st.integers(0, 2)),
    st.builds(messages.SwarmLeave, st.integers(0, 2)),
)
# Mostly as an out-queue packs them (its PUTs one block: runs), sometimes in any order (one by one).
heard_messages = st.one_of(
    st.tuples(st.lists(heard_others, max_size=2), st.lists(heard_puts_of, max_size=5), st.lists(heard_others, max_size=2))
    .map(lambda parts: [m for part in parts for m in part]),
    st.lists(st.one_of(heard_puts_of, heard_others), max_size=6),
)
# (sender, sender named, messages, as what): bytes (decoded lazily by the receiver), a packet decoded
# by the C decoder (its runs with entries), or a bare packet (no bytes, no runs); or junk bytes.
heard_packets = st.tuples(st.integers(1, 4), st.integers(1, 4) | st.just(None), heard_messages,
                          st.sampled_from(["bytes", "decoded", "bare", "junk"]))
held_entries = st.lists(st.tuples(wire_keys, st.sampled_from([None, "v"]), st.integers(0, 2), st.integers(0, 1)), max_size=4)


def _inbox(packets: list) -> list:
    from runtime_harness import delivery, wire_packet

    inbox = []
    for sender, named, heard, form in packets:
        data = wire_packet(sender if named is None else named, heard)
        if form == "junk":
            data = data[:-1] + b"\xc1"  # 0xc1: a byte msgpack never uses
        packet = decode_packet(data) if form == "decoded" else data
        if form == "bare":
            packet = decode_packet(data)._replace(encoded=None, puts=None)
        inbox.append(delivery(sender, packet, distance=float(sender)))
    return inbox


def _received(directory: Path, held: list, inboxes: list[list]) -> tuple:
    """What a receiver holds, sends and says after stepping through `inboxes` (two steps), on the current path."""
    from runtime_harness import load_script

    runtime = RobotRuntime(5, load_script(directory, RECEIVER, "receiver.py"), packet_bytes=80)
    for key, value, timestamp, writer in held:
        runtime.stigmergy(1)._store(key, Entry(value, timestamp, writer, 0.0), runtime.stigmergy(1).entries.get(key))
    sent = [runtime.step(0.1 * n, inbox, {}) for n, inbox in enumerate(inboxes)]
    stigmergies = {vid: (list(s.entries.items()), s.present) for vid, s in runtime.stigmergies.items()}
    failure = runtime.failure and runtime.failure.splitlines()[-1]
    return (sent, failure, runtime.module.heard, stigmergies, [list(lane.items()) for lane in runtime.outbox._lanes],
            dict(runtime.stats), list(runtime.neighbors._table.items()), runtime.swarms._members)


@settings(max_examples=300, deadline=None)
@given(held_entries, st.lists(heard_packets, max_size=5), st.lists(heard_packets, max_size=3))
def test_the_c_receive_loop_does_what_the_python_loop_does(tmp_path_factory, held, first, second):
    """Every handler called in the same order with the same arguments, the same entries stored and
    relayed, the same counters, the same failure, whatever the packets' form (tests/test_golden.py
    runs whole swarms on both paths)."""
    directory = tmp_path_factory.mktemp("receiver")
    inboxes = [_inbox(first), _inbox(second)]
    in_c = _received(directory, held, inboxes)
    with speedups.python_path():
        assert robot.receive.handle_messages is receive.handle_messages_in_python
        in_python = _received(directory, held, inboxes)
    assert in_c == in_python


@pytest.mark.parametrize("case", ["ideal", "noisy"])
def test_the_python_path_gives_the_pinned_runs(tmp_path: Path, case: str) -> None:
    with speedups.python_path():
        assert messages.put_lane is None and stigmergy.store_newer is stigmergy.store_newer_in_python
        assert outbox.queue_relays is outbox.queue_relays_in_python and outbox.pack_packet is outbox.pack_packet_in_python
        assert receive.accept_packets is receive.accept_packets_in_python and receive.handle_messages is receive.handle_messages_in_python
        assert run_digest(tmp_path, case, decode=True) == GOLDEN[case]
    assert messages.put_lane is compiled.put_lane


class _Stigmergy:
    """What handle_messages reads and calls on a stigmergy, doing nothing."""

    vid, present = 1, 0

    def __init__(self, entries: dict) -> None:
        self.entries = entries

    def receive_put(self, message, encoded) -> None:
        pass

    def receive_query(self, message) -> None:
        pass

    def receive_from_conflict(self, run, messages, encoded, stop) -> None:
        pass


def _receive_through_the_c_loop(value: object, key: str) -> None:
    """accept_packets and handle_messages on packets holding `value` and `key`: accepted, stored,
    relayed, in conflict, malformed, and a listener that raises."""
    from swarmrt.runtime import Neighbor, Packet

    def decode(data):
        raise MalformedPacket("junk")

    older, newer, tie = Entry(value, 3, 2, 0.5), Entry(value, 4, 2, 0.5), Entry(value, 4, 1, 0.5)
    heard = (messages.Broadcast("t", value), StigPut(1, key, *newer), StigPut(1, key, *tie), messages.StigQuery(1, key, *older, 3, 1))
    runs = messages.put_runs(1, (1, 1), (key, key), (4, 4), (newer, tie))
    packet = Packet(3, 0, 0.5, heard, (b"b", b"p", b"q", b"s"), runs)
    bare = packet._replace(encoded=None, puts=None)
    inbox = [(3, 1.0, 0.0, 0.0, 0.0, packet), (4, 1.0, 0.0, 0.0, 0.0, packet), (5, 1.0, 0.0, 0.0, 0.0, b"junk"),
             (3, 1.0, 0.0, 0.0, 0.0, bare)]
    accepted, table, malformed = compiled.accept_packets(inbox, decode, MalformedPacket, Packet, Neighbor)
    assert (len(accepted), list(table), malformed) == (2, [3], 2)
    lanes, lane_of = [{} for _ in Kind], {}
    relay = functools.partial(compiled.queue_relays, lanes, lane_of, int(Kind.STIG_PUT), 100, outbox._pack)
    stigmergies = {1: _Stigmergy({key: older})}
    stats = collections.Counter()
    listeners = {"t": lambda topic, value, sender: None}
    types = receive.MESSAGE_TYPES
    assert compiled.handle_messages(accepted, types, stigmergies, None, listeners, print, relay, stats) == 8
    assert stigmergies[1].entries[key] is newer and lanes[int(Kind.STIG_PUT)][1, key][2] is newer
    listeners["t"] = lambda topic, value, sender: 1 / 0
    with pytest.raises(ZeroDivisionError):
        compiled.handle_messages(accepted, types, stigmergies, None, listeners, print, relay, stats)


def _pack_and_queue_through_c(value: object, key: str) -> None:
    """The send side's C on every path (runs of two stigmergies, a lane left waiting, unknown entries, each refusal)."""
    types, entry = outbox._PACKET_TYPES, Entry(value, 4, 2, 0.5)
    other = StigPut(2, key, value, 4, 2, 0.5)
    lanes = [{}, {}, {(1, key): (b"xy", StigPut(1, key, value, 4, 2, 0.5), entry), (2, key): (b"z", other, entry), 7: (b"w", other, entry)},
             {8: (b"q", value, None)}]
    compiled.pack_packet(lanes, lanes[2], 3, 1, 1, 2, 0.5, types)  # two runs; the PUT lane and the one after it wait
    compiled.pack_packet(lanes, lanes[2], 100, 1, 2**40, -(2**40), 1, types)  # the rest
    compiled.pack_packet([{key: (b"x", other, None)}], None, 10, 1, 1, 2, 0.5, types)
    waiting = [{key: (b"x", other, None)}, {key: (value, other, None)}]
    for lanes, sender in ((waiting, 2**64), (waiting, 1), ([{key: (b"x" * 20, other, None)}], 1)):
        try:  # an int msgpack cannot carry; bytes that are not; PUTs without their entries, run_min 0
            compiled.pack_packet(lanes, lanes[0], 10, 0, sender, 2, 0.5, types)
            raise AssertionError("refused")
        except (OverflowError, TypeError, IndexError):
            pass
    lanes, lane_of, serial = [{} for _ in Kind], {}, itertools.count()
    for message, encoded, replaces in ((other, b"x", (2, key)), (messages.StigQuery(2, key, value, 4, 2, 0.5, 1, 1), b"y", (2, key)),
                                       (messages.Broadcast(key, 1), None, None), (other, b"too large", None)):
        compiled.queue_message(lanes, lane_of, outbox._LANE_OF, serial, 3, outbox._pack, message, replaces, encoded, entry)
    try:
        compiled.queue_message(lanes, lane_of, outbox._LANE_OF, serial, 3, outbox._pack, other, None, None, entry)
        raise AssertionError("an object() was encoded")
    except messages.UnsendableValue:
        pass


def _put_through_c(value: object, key: str) -> None:
    """put_entry on every path (a new key, a newer value, a removal, one of an absent key, each refusal); push_broadcast's."""
    lanes, entries, refuse = [{} for _ in Kind], {}, functools.partial(outbox.refuse, 80, 40)
    put = functools.partial(compiled.put_entry, lanes, {}, 40, outbox._pack, refuse, stigmergy._PUT_TYPES, messages.freeze,
                            stigmergy._check_key, entries, 1)
    for written, time in ((key, 0.5), (1.5, 1), (None, 2.0), (None, 2.5)):
        put(key, written, 2, time)
    for bad_key, written in ((value, 1), (key, value), (key, key * 9)):  # a bad key, an unsendable value, an oversize PUT
        try:
            put(bad_key, written, 2, 0.5)
            raise AssertionError("a put that cannot be sent was queued")
        except (TypeError, outbox.MessageTooLarge):
            pass
    broadcast = functools.partial(compiled.push_broadcast, lanes, {}, outbox._LANE_OF, itertools.count(), 40, outbox._pack, refuse,
                                  messages.freeze, messages.Broadcast)
    for written in (key, [key], value, key * 9):  # frozen as it is, frozen by a copy, unsendable, oversize
        try:
            broadcast(key, written)
        except (TypeError, outbox.MessageTooLarge):
            pass


def test_the_c_functions_hold_no_reference_they_do_not_hand_back():
    # A leaked or missing reference count in C shows as a count that moves after results are dropped.
    import sys

    value, key = object(), "k-" + "x" * 8
    good = (int(Kind.STIG_PUT), 1, key, value, 3, 2, 0.5)
    raws = [(good,) * 4, (good, (int(Kind.SWARM_JOIN), 1)), (good, (int(Kind.STIG_PUT), 1, key, value, -1, 2, 0.5)), (good, (), good)]
    stored = {key: Entry(value, 3, 2, 0.5)}
    before = sys.getrefcount(value), sys.getrefcount(key)
    for _ in range(1000):
        for raw in raws:
            compiled.put_lane(raw, StigPut, Entry)
        held = dict(stored)
        _, _, indices, made = compiled.store_newer(held, (key, key), (3, 4), (Entry(value, 3, 2, 0.5), Entry(value, 4, 2, 0.5)))
        compiled.store_newer(dict(stored), (key, key), (3, 4), ((2, 1, key, value, 3, 2, 0.5), (2, 1, key, value, 4, 2, 0.5)), Entry)
        lanes, lane_of = [{}, {}, {(1, key): b""}], {(1, key): 2}
        put = StigPut(1, key, value, 4, 2, 0.5)
        compiled.queue_relays(lanes, lane_of, 1, 100, outbox._pack, 1, (key, key), indices, 0, (put, put), (None, b"x"), made)
        compiled.queue_relays(lanes, lane_of, 1, 0, outbox._pack, 1, (key,), [0], 0, (put,), (b"x",), (None,))  # dropped
        compiled.queue_relays([{}, {}, {}], {}, 2, 100, outbox._pack, 1, (key,), [0], 0, (good,), (b"x",), (None,), StigPut)
        try:  # `value` cannot be encoded: the error leaves no reference behind (nor the traceback, dropped here)
            compiled.queue_relays([{}, {}, {}], {}, 2, 100, outbox._pack, 1, (key,), [0], 0, (good,), (None,), (None,), StigPut)
            raise AssertionError("an object() was encoded")
        except messages.UnsendableValue:
            pass
        compiled.put_lane(raws[0], None, None)
        slices = compiled.message_bytes(messages.packer.pack([VERSION, 3, 0, 0.5, [key, [key, key]]]))
        slices[0], slices[1]
        compiled.queue_relays([{}, {}, {}], {}, 2, 100, outbox._pack, 1, (key,), [0], 0, (good,), slices, (None,), StigPut)
        del slices
        _pack_and_queue_through_c(value, key)
        reader = compiled.EntryReader({key: Entry(value, 3, 2, 0.5)}, _Host(), stigmergy.EntryInfo)
        reader(key), reader("other")
        del reader
        _receive_through_the_c_loop(value, key)
        _put_through_c(value, key)
        del held, lanes, lane_of, put, made
    assert (sys.getrefcount(value), sys.getrefcount(key)) == before
    lane = compiled.put_lane(raws[0], StigPut, Entry)
    assert sys.getrefcount(value) == before[0] + 8  # four PUTs and four entries hold it, nothing else
    del lane
    assert sys.getrefcount(value) == before[0]
