"""The out-queue: what a robot will send, filled into one packet per step.

Messages wait in one lane per kind and leave in Buzz's priority order. A packet
never exceeds its byte budget; what does not fit waits for the next step.
Stigmergy messages are keyed by (stigmergy id, key): a newer PUT or QUERY for
the same key replaces the waiting one in place, so under congestion only the
latest value travels and the queue stays as long as the number of keys.

Every message is queued as its receivers will decode it (values frozen, plain
types), so `pack` can also hand a host that delivers in-process (lockstep) the
decoded packet without decoding it: `Outbox.sent` holds it after each `pack`, with
an index of its PUTs (`Packet.puts`: keys, timestamps and the sender's entries) that
lets each receiver skip the copies it already holds in bulk.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Hashable, Iterator, Sequence
from operator import itemgetter
from typing import Any, NoReturn

from swarmrt.runtime import speedups
from swarmrt.runtime.messages import (HEADER_RESERVE, KIND_OF, Broadcast, Kind, Message, Packet, PutRun, StigPut, encode_packet, freeze,
                                      packer, put_runs)


_LANE_OF = {kind: int(lane) for kind, lane in KIND_OF.items()}  # plain ints index the lanes fastest
_pack = packer.pack
_PUT_LANE = int(Kind.STIG_PUT)
_new_tuple = tuple.__new__  # a named tuple from a tuple of exactly its fields
_first, _second, _third, _fourth = itemgetter(0), itemgetter(1), itemgetter(2), itemgetter(3)
# Fewer PUTs than this go without a `Packet.puts` index (tests raise it to take the one-by-one
# path); the check of a run costs less per PUT than one by one at every length.
RUN_MIN = 1
_NO_COLUMNS = ((), (), ())  # an empty packet's bytes, messages and entries
_PACKET_TYPES = (Packet, PutRun)  # what pack_packet builds: the packet as decoded, and its runs of PUTs


def enqueue(lanes: list[dict], lane_of: dict, lane: int, replaces: Hashable, item: tuple[bytes, Message, Any]) -> None:
    """Queue `item` in lane `lane` under key `replaces`, dropping what waits under that key in any lane."""
    # The lane a key was last queued in; `pack` leaves it behind (it may name a lane the key
    # has since left), so the entry there is dropped only if still waiting.
    previous_lane = lane_of.get(replaces)
    if previous_lane != lane:
        if previous_lane is not None:
            lanes[previous_lane].pop(replaces, None)
        lane_of[replaces] = lane
    lanes[lane][replaces] = item


def queue_relays_in_python(lanes: list[dict], lane_of: dict, lane: int, max_bytes: int, pack: Any, vid: int, keys: tuple,
                           indices: list[int], start: int, messages: tuple, encoded: Sequence, entries: tuple,
                           put_type: type | None = None) -> int:
    """`_speedups.queue_relays` in Python: `Outbox.relay`'s loop, on the outbox's lanes; returns how many were too large."""
    dropped = 0
    for i in indices:
        message, data = messages[start + i], encoded[start + i]
        if put_type is not None:  # a raw PUT, which starts with its kind (the PUT lane)
            message, data = _new_tuple(put_type, message[1:]), pack(message) if data is None else data
        elif data is None:
            data = pack((lane,) + message)
        if len(data) > max_bytes:
            dropped += 1
            continue
        enqueue(lanes, lane_of, lane, (vid, keys[i]), (data, message, entries[i]))
    return dropped


queue_relays = speedups.bind(__name__, "queue_relays", queue_relays_in_python)


def queue_message_in_python(lanes: list[dict], lane_of: dict, kinds: dict[type, int], serial: Iterator[int], max_bytes: int, pack: Any,
                            message: Message, replaces: Hashable | None, encoded: bytes | None, entry: Any) -> int:
    """`_speedups.queue_message` in Python: `Outbox.push` on the outbox's lanes, lane_of and serial keys, `kinds` the
    lane of each message type; returns the encoded size, and queues nothing if over `max_bytes`."""
    lane = kinds[type(message)]
    if encoded is None:
        # encode_message, with the kind as a plain int (the same bytes); a tuple's + costs half of (lane, *message)
        encoded = pack((lane,) + message)
    size = len(encoded)
    if size > max_bytes:
        return size
    if replaces is None:
        lanes[lane][next(serial)] = (encoded, message, entry)
    else:
        enqueue(lanes, lane_of, lane, replaces, (encoded, message, entry))
    return size


queue_message = speedups.bind(__name__, "queue_message", queue_message_in_python)


def _take_fitting(lane: dict, room: int) -> tuple[int, list[tuple[bytes, Message, Any]]]:
    """Remove and return the lane's first items while their bytes fit in `room`, with the room left."""
    taken = []
    for key, (encoded, _message, _entry) in lane.items():
        if len(encoded) > room:
            break
        room -= len(encoded)
        taken.append(key)
    return room, list(map(lane.pop, taken))


def _put_runs(start: int, items: list[tuple[bytes, StigPut, Any]]) -> tuple[PutRun, ...] | None:
    """The PUTs `items` (taken into a packet at `start`) as runs of one stigmergy each; None if an entry is unknown."""
    entries = tuple(map(_third, items))
    if not all(entries):  # an entry is a 4-tuple or None: truth is a cheaper test than == None
        return None
    puts = tuple(map(_second, items))
    return put_runs(start, tuple(map(_first, puts)), tuple(map(_second, puts)), tuple(map(_fourth, puts)), entries)


def pack_packet_in_python(lanes: list[dict], put_lane: dict, room: int, run_min: int, sender: int, seq: int, send_time: float,
                          types: tuple[type, type]) -> tuple[bytes, Packet]:
    """`_speedups.pack_packet` in Python: `Outbox.pack` on its lanes; returns the packet's bytes and the packet decoded.

    Takes each lane's first items in priority order while their bytes fit in `room`; a lane not
    taken whole stops the lanes after it. The packet is a types[0] (Packet), with `puts` indexing
    the PUTs `put_lane` gave (runs of types[1], PutRun, as messages.put_runs makes them) when it
    gave at least `run_min` and knows each one's entry, else None.
    """
    packet_type, _run_type = types  # messages.put_runs makes its PutRuns itself
    taken: list[tuple[bytes, Message, Any]] = []
    puts = None
    for lane in lanes:
        if not lane:
            continue
        room, items = _take_fitting(lane, room)
        if lane is put_lane and len(items) >= run_min:
            puts = _put_runs(len(taken), items)
        taken += items
        if lane:
            break  # strict priority: a waiting message is not overtaken by a lower lane
    # The columns of the items in one pass (a map per column costs more).
    chosen, messages, _entries = zip(*taken) if taken else _NO_COLUMNS
    send_time = float(send_time)
    return encode_packet(sender, seq, send_time, chosen), _new_tuple(packet_type, (sender, seq, send_time, messages, chosen, puts))


pack_packet = speedups.bind(__name__, "pack_packet", pack_packet_in_python)


class MessageTooLarge(ValueError):
    """One message is larger than a whole packet may carry."""


def refuse(packet_bytes: int, max_bytes: int, message: Message, size: int) -> NoReturn:
    """Raise the MessageTooLarge of `message`, `size` bytes encoded, over the `max_bytes` limit of a `packet_bytes` packet."""
    raise MessageTooLarge(
        f"{type(message).__name__} of {size} bytes exceeds the "
        f"{max_bytes}-byte message limit of a {packet_bytes}-byte packet (link.packet_bytes)"
    )


def push_broadcast_in_python(lanes: list[dict], lane_of: dict, kinds: dict[type, int], serial: Iterator[int], max_bytes: int, pack: Any,
                             refuse: Any, freeze: Any, broadcast_type: type, topic: str, value: Any) -> int:
    """`_speedups.push_broadcast` in Python: `Outbox.push` of broadcast_type(topic, freeze(value)), on an outbox's
    queue_message arguments; `refuse(message, size)` raises an oversize message's MessageTooLarge. Returns the size."""
    message = _new_tuple(broadcast_type, (topic, freeze(value)))
    size = queue_message(lanes, lane_of, kinds, serial, max_bytes, pack, message, None, None, None)
    if size > max_bytes:
        refuse(message, size)
    return size


push_broadcast = speedups.bind(__name__, "push_broadcast", push_broadcast_in_python)


class Outbox:
    def __init__(self, packet_bytes: int) -> None:
        self.packet_bytes = packet_bytes
        self.max_message_bytes = packet_bytes - HEADER_RESERVE
        # Per lane: key -> (bytes, message, entry); entry is a PUT's stored entry, else None.
        self._lanes: list[dict[Hashable, tuple[bytes, Message, Any]]] = [{} for _ in Kind]
        self._put_lane = self._lanes[_PUT_LANE]
        self.sent: Packet | None = None
        self._lane_of: dict[Hashable, int] = {}
        self._serial = itertools.count()
        # relay(vid, keys, indices, start, messages, encoded, entries, put_type=None) -> dropped: queue the
        # PUTs of stigmergy `vid` a robot stored from a received run and floods on: for each i of
        # `indices`, push(messages[start + i], (vid, keys[i]), encoded[start + i], entries[i]), in order.
        # With `put_type` (StigPut) the messages are raw PUTs (a lazy run, `decode_packet`), each pushed
        # as put_type(raw[1:]). Returns how many were over the message limit and not queued (a relay is
        # best effort). Bound to this outbox's lanes once: every received run calls it, with no Python
        # frame in between where the speedups are built.
        self.relay = functools.partial(queue_relays, self._lanes, self._lane_of, _PUT_LANE, self.max_message_bytes, _pack)
        # What a stigmergy's put queues its PUT on (stigmergy.put_entry): the lanes, lane_of, the message limit, the
        # packer and the MessageTooLarge of an oversize message.
        # (A partial, not a bound method: the outbox holds it, and holding itself it would wait for the cycle collector.)
        self._refuse = functools.partial(refuse, packet_bytes, self.max_message_bytes)
        self.put_queue = (self._lanes, self._lane_of, self.max_message_bytes, _pack, self._refuse)
        # push_broadcast(topic, value) -> size: a script's broadcast, its value frozen, pushed in one call
        self.push_broadcast = functools.partial(push_broadcast, self._lanes, self._lane_of, _LANE_OF, self._serial, self.max_message_bytes,
                                                _pack, self._refuse, freeze, Broadcast)

    def push(self, message: Message, replaces: Hashable | None = None, encoded: bytes | None = None, entry: Any = None) -> int:
        """Queue `message`; with `replaces`, drop any waiting message queued under the same key.

        `message` must be what a receiver decodes from its bytes (`encoded`, when already
        known); `entry`, for a PUT, the entry its sender stores from it (handed on in
        `Packet.puts`). Returns the encoded size. Raises MessageTooLarge (the message can
        never be sent) or messages.UnsendableValue; nothing is queued then.
        """
        size = queue_message(self._lanes, self._lane_of, _LANE_OF, self._serial, self.max_message_bytes, _pack, message, replaces, encoded, entry)
        if size > self.max_message_bytes:
            self._refuse(message, size)
        return size

    def __len__(self) -> int:
        return sum(len(lane) for lane in self._lanes)

    def pack(self, sender: int, seq: int, send_time: float) -> bytes:
        """Take messages in priority order while they fit, and return the packet bytes (`sent`: the same, decoded)."""
        packet, self.sent = pack_packet(self._lanes, self._put_lane, self.max_message_bytes, RUN_MIN, sender, seq, send_time, _PACKET_TYPES)
        return packet
