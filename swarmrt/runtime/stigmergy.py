"""Virtual stigmergy: a swarm-wide key-value store kept consistent by gossip, as in Buzz.

Each key has an entry (value, timestamp, writer, origin_time). Writes raise the
key's timestamp and flood as PUTs; reads answer locally and send a QUERY so that
stale copies get refreshed. The rules are Buzz's (see docs/scripts.md), with three
deliberate fixes:

* a QUERY for a key nobody holds is forwarded at most once per robot, so it
  dies out after one sweep of the swarm instead of bouncing forever;
* a message too large for any packet is refused at the call that made it (or,
  when relayed or carried by a QUERY, dropped and counted), so it never blocks the out-queue;
* a removed key keeps its timestamp as a tombstone, so re-adding it later wins
  over the removal everywhere.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any, Callable, Iterator, NamedTuple, NoReturn

from swarmrt.runtime import speedups
from swarmrt.runtime.host import Host, check_callable
from swarmrt.runtime.messages import MAX_TIMESTAMP, Entry, Kind, Message, PutRun, StigPut, StigQuery, freeze
from swarmrt.runtime.outbox import enqueue

_new_tuple = tuple.__new__  # a named tuple from a tuple of exactly its fields
_PUT_LANE = int(Kind.STIG_PUT)  # a PUT's kind, first in its bytes, and its lane
_PUT_TYPES = (Entry, StigPut)  # what put_entry builds: the entry stored, and the PUT queued

# Forwarded-query ids are forgotten after this many steps; a query's sweep of
# the swarm takes one step per hop, so this bounds swarms to 200 hops across.
QUERY_MEMORY_STEPS = 200


def store_newer_in_python(stored: dict, keys: tuple, timestamps: tuple, entries: tuple,
                          entry_type: type | None = None) -> tuple[int, int, list[int], tuple]:
    """`_speedups.store_newer` in Python: store each entries[i] newer than `stored[keys[i]]`, up to the first
    conflict (same timestamp, another writer); returns (its index or len(keys), the change in the count
    of present keys, the indices stored, what was stored by index). That last is `entries`, unless
    `entry_type` is given: then entries[i] is a raw PUT (a lazy lane, `decode_packet`), what is stored
    for it entry_type(its last four fields), and the last result a tuple of those (None where not stored)."""
    present, indices = 0, []
    made = entries if entry_type is None else [None] * len(keys)
    writer_field = 2 if entry_type is None else 5
    for i, key in enumerate(keys):
        given, local = entries[i], stored.get(key)
        if local is given:  # entries are shared along a relay chain in lockstep
            continue
        if local is None or local[1] < timestamps[i]:
            if entry_type is None:
                entry = given
            else:
                entry = made[i] = _new_tuple(entry_type, given[3:])
            stored[key] = entry
            present += (entry[0] is not None) - (local is not None and local[0] is not None)
            indices.append(i)
        elif local[1] == timestamps[i] and local[2] != given[writer_field]:
            break
    else:
        i = len(keys)
    return i, present, indices, tuple(made)


store_newer = speedups.bind(__name__, "store_newer", store_newer_in_python)


def put_entry_in_python(lanes: list[dict], lane_of: dict, max_bytes: int, pack: Any, refuse: Callable[[Message, int], NoReturn],
                        types: tuple[type, type], freeze: Callable[[Any], Any], check_key: Callable[[Any], None],
                        entries: dict, vid: int, key: Any, value: Any, writer: int, time: float) -> int:
    """`_speedups.put_entry` in Python: `VirtualStigmergy.put` of stigmergy `vid`, whose entries are `entries`, by
    robot `writer` at `time`, queued on an out-queue (`Host.put_queue`: its lanes, lane_of, message limit, packer and
    `refuse`, which raises an oversize message's MessageTooLarge); returns the change in the count of present keys.

    `check_key` raises a bad key's error, `freeze` makes the value as received; the entry is a types[0] (Entry),
    the PUT a types[1] (StigPut). Nothing is queued or stored if it raises.
    """
    check_key(key)
    current = entries.get(key)
    if value is None and (current is None or current[0] is None):
        return 0
    # Capped so no robot ever sends a timestamp its peers would refuse; at the cap, writes tie and
    # the conflict rule decides (only a hostile PUT can bring a key there).
    timestamp = 1 if current is None else min(current[1] + 1, MAX_TIMESTAMP)
    entry_type, put_type = types
    entry = _new_tuple(entry_type, (freeze(value), timestamp, writer, time))
    message = _new_tuple(put_type, (vid, key) + entry)
    encoded = pack((_PUT_LANE,) + message)
    if len(encoded) > max_bytes:
        refuse(message, len(encoded))
    enqueue(lanes, lane_of, _PUT_LANE, (vid, key), (encoded, message, entry))
    entries[key] = entry
    return (entry[0] is not None) - (current is not None and current[0] is not None)


put_entry = speedups.bind(__name__, "put_entry", put_entry_in_python)
EntryReader = speedups.bind(__name__, "EntryReader", None)  # `entry` at C speed, or None: the method


class EntryInfo(NamedTuple):
    """What `entry(k)` returns: the entry and its age (reader's clock minus the writer's clock at the put)."""

    value: Any
    timestamp: int
    writer: int
    origin_time: float
    age: float


def _check_key(key: Any) -> None:
    if type(key) is not int and type(key) is not str:
        raise TypeError(f"stigmergy keys are int or str (what the radio carries), got {type(key).__name__}")


ConflictRule = Callable[[int | str, Entry, Entry], Entry]


def default_conflict_winner(key: int | str, local: Entry, remote: Entry) -> Entry:
    """Same timestamp, different writers: a value beats a removal, then the higher writer id wins."""
    if (local.value is None) != (remote.value is None):
        return remote if local.value is None else local
    return remote if remote.writer > local.writer else local


def _as_received(entry: Entry) -> Entry:
    """A rule-made entry as every robot will hold it: the value frozen, the fields of types the radio carries."""
    value, timestamp, writer, origin_time = entry
    if type(timestamp) is not int or not 0 <= timestamp <= MAX_TIMESTAMP or type(writer) is not int:
        raise TypeError(f"onconflict returned an entry with timestamp {timestamp!r} and writer {writer!r}; both must be ints")
    if type(origin_time) is not float and type(origin_time) is not int:
        raise TypeError(f"onconflict returned an entry with origin_time {origin_time!r}; it must be a number")
    return Entry(freeze(value), timestamp, writer, origin_time)


class VirtualStigmergy:
    def __init__(self, vid: int, host: Host) -> None:
        self.vid = vid
        self._host = host
        # Read by the runtime's receive loop to skip copies of what this robot already has; written
        # only by storing (_store, a received run's store_newer), which keeps `present` with it.
        self.entries: dict[int | str, Entry] = {}
        self.present = 0  # how many keys have a value (are not removed): size()
        self._on_conflict: ConflictRule = default_conflict_winner
        self._on_conflict_lost: Callable[[int | str, Entry], None] | None = None
        self._forwarded_queries: dict[tuple[int, int], int] = {}
        # put's every step in one call (put_entry), bound to this stigmergy and its host's out-queue
        self._put_entry = functools.partial(put_entry, *host.put_queue, _PUT_TYPES, freeze, _check_key, self.entries, vid)
        if EntryReader is not None:  # scripts read entries in loops (every key, every step): the method, in C
            self.entry = EntryReader(self.entries, host, EntryInfo)

    # -- the script's API ---------------------------------------------------

    def put(self, key: int | str, value: Any) -> None:
        """Write `value` (None removes the key) and flood it to the swarm.

        The stored value is the immutable copy every other robot receives, so
        changing the caller's object afterwards changes nothing anywhere.
        """
        self.present += self._put_entry(key, value, self._host.id, self._host.time)

    def get(self, key: int | str) -> Any:
        """The local value (None if unknown); also queries the neighbors so a stale copy gets refreshed."""
        _check_key(key)
        local = self.entries.get(key) or Entry(None, 0, self._host.id, self._host.time)
        serial = self._host.next_query_serial()
        # A QUERY is a few bytes longer than the PUT that brought the value: if it cannot fit, it
        # is dropped and counted rather than failing a read.
        self._host.send(
            StigQuery(self.vid, key, local.value, local.timestamp, local.writer, local.origin_time, self._host.id, serial),
            replaces=(self.vid, key),
            best_effort=True,
        )
        return local.value

    def entry(self, key: int | str) -> EntryInfo | None:
        """The full local entry with its age, without querying; None if unknown or removed."""
        _check_key(key)
        entry = self.entries.get(key)
        if entry is None or entry[0] is None:
            return None
        return _new_tuple(EntryInfo, entry + (self._host.time - entry[3],))

    def size(self) -> int:
        return self.present

    def keys(self) -> list[int | str]:
        if self.present == len(self.entries):  # no removed keys
            return list(self.entries)
        return [key for key, entry in self.entries.items() if entry.value is not None]

    def foreach(self, function: Callable[[int | str, Any, int], None]) -> None:
        """Call function(key, value, writer) for every present key."""
        for key, entry in list(self.entries.items()):
            if entry.value is not None:
                function(key, entry.value, entry.writer)

    def __iter__(self) -> Iterator[int | str]:
        return iter(self.keys())

    def __len__(self) -> int:
        return self.size()

    def onconflict(self, function: ConflictRule) -> None:
        """Install f(key, local, remote) -> the winning Entry, for entries of equal timestamp."""
        check_callable("onconflict", function)
        self._on_conflict = function

    def onconflictlost(self, function: Callable[[int | str, Entry], None]) -> None:
        """Install f(key, lost_local), called when this robot's own entry loses a conflict."""
        check_callable("onconflictlost", function)
        self._on_conflict_lost = function

    # -- gossip handlers (called by the runtime for each received message) ---

    def receive_put(self, message: StigPut, encoded: bytes | None = None, entry: Entry | None = None) -> None:
        """Handle a received PUT (`encoded`: its wire bytes, `entry`: its sender's entry, when they came with it)."""
        key = message.key
        local = self.entries.get(key)
        if local is None or local.timestamp < message.timestamp:
            entry = entry or _new_tuple(Entry, message[2:])
            self._store(key, entry, local)
            self._host.send(message, replaces=(self.vid, key), best_effort=True, encoded=encoded, entry=entry)  # flood it on as it came
        elif local.timestamp == message.timestamp and local.writer != message.writer:
            self._conflict(key, local, entry or _new_tuple(Entry, message[2:]))

    def receive_run(self, run: PutRun, messages: tuple[Message, ...], encoded: Sequence[bytes | None]) -> None:
        """Handle a run of PUTs of this stigmergy (`Packet.puts`).

        The same as `receive_put` on each in order, in bulk: `store_newer` stores the newer
        entries from the run's keys and entries alone, and the host relays them, up to the
        first conflict (same timestamp, another writer); `receive_from_conflict` does the rest.
        A lazy run (no `entries`: its messages are raw PUTs) has its StigPut and Entry built for
        the PUTs stored only. (The C receive path, `receive.handle_messages`, does this itself.)
        """
        _vid, start, keys, timestamps, entries = run
        if entries is None:  # lazy: the run's messages are raw PUTs, built here as stored
            raw = messages[start:start + len(keys)]
            stop, present_change, stored, stored_entries = store_newer(self.entries, keys, timestamps, raw, Entry)
        else:
            stop, present_change, stored, stored_entries = store_newer(self.entries, keys, timestamps, entries)
        self.present += present_change
        if stored:
            dropped = self._host.relay(self.vid, keys, stored, start, messages, encoded, stored_entries,
                                       StigPut if entries is None else None)
            if dropped:  # a counter that never moved stays out of the stats, as with the host's send
                self._host.stats["messages_dropped_oversize"] += dropped
        if stop < len(keys):
            self.receive_from_conflict(run, messages, encoded, stop)

    def receive_from_conflict(self, run: PutRun, messages: tuple[Message, ...], encoded: Sequence[bytes | None], stop: int) -> None:
        """The rest of a run from its PUT `stop` on, the first in conflict with what this robot holds
        (stored up to there): a conflict's rules may write other keys, so from there one by one."""
        _vid, start, keys, _timestamps, entries = run
        raw = messages[start:start + len(keys)] if entries is None else None
        remote = _new_tuple(Entry, raw[stop][3:]) if entries is None else entries[stop]
        self._conflict(keys[stop], self.entries[keys[stop]], remote)
        for j in range(stop + 1, len(keys)):
            if entries is None:  # receive_put builds the entry from the message
                self.receive_put(_new_tuple(StigPut, raw[j][1:]), encoded[start + j])
            else:
                self.receive_put(messages[start + j], encoded[start + j], entries[j])

    def receive_query(self, message: StigQuery) -> None:
        remote = Entry._make(message[2:6])
        key = message.key
        local = self.entries.get(key)
        if local is None and remote.timestamp == 0:
            self._forward_unanswered(message)
        elif local is None or local.timestamp < remote.timestamp:
            self._store_and_flood(key, remote)
        elif local.timestamp > remote.timestamp:
            self._send_put(key, local, best_effort=True)
        elif local.writer != remote.writer:
            self._conflict(key, local, remote)

    def forget_old_queries(self, step: int) -> None:
        horizon = step - QUERY_MEMORY_STEPS
        if self._forwarded_queries and next(iter(self._forwarded_queries.values())) < horizon:
            self._forwarded_queries = {q: s for q, s in self._forwarded_queries.items() if s >= horizon}

    # -- internals ------------------------------------------------------------

    def _send_put(self, key: int | str, entry: Entry, best_effort: bool = False) -> None:
        self._host.send(_new_tuple(StigPut, (self.vid, key, *entry)), replaces=(self.vid, key), best_effort=best_effort, entry=entry)

    def _store(self, key: int | str, entry: Entry, replaced: Entry | None) -> None:
        """Set key's entry (replacing `replaced`, the current one or None) and keep the present-key count."""
        self.entries[key] = entry
        self.present += (entry.value is not None) - (replaced is not None and replaced.value is not None)

    def _store_and_flood(self, key: int | str, entry: Entry) -> None:
        self._store(key, entry, self.entries.get(key))
        self._send_put(key, entry, best_effort=True)

    def _forward_unanswered(self, message: StigQuery) -> None:
        query = (message.origin, message.serial)
        if message.origin == self._host.id or query in self._forwarded_queries:
            return
        self._forwarded_queries[query] = self._host.step_count
        self._host.send(message, replaces=(self.vid, message.key), best_effort=True)

    def _conflict(self, key: int | str, local: Entry, remote: Entry) -> None:
        winner = self._on_conflict(key, local, remote)
        if not isinstance(winner, Entry):
            raise TypeError(f"onconflict must return an Entry (local or remote), got {type(winner).__name__}")
        if winner is not local and winner is not remote:
            winner = _as_received(winner)
        if winner != local:
            self._store(key, winner, self.entries.get(key))  # the rule may have written the key itself
            if local.writer == self._host.id and self._on_conflict_lost is not None:
                self._on_conflict_lost(key, local)
        # Send the winner on: the remote side learns it lost, everyone else learns the winner.
        self._send_put(key, winner, best_effort=True)
