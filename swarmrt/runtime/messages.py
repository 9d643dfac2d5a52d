"""Wire format: typed messages, packets and their msgpack encoding.

A packet is the msgpack array ``[version, sender, seq, send_time, [message, ...]]``
and a message is an array whose first item is its kind. Kinds are numbered in
Buzz's priority order, which is also the order the out-queue fills a packet.

Decoding is strict and happens once, at the edge: anything malformed raises
`MalformedPacket`, which hosts count and drop. Decoded values are immutable
(arrays become tuples, maps become read-only mappings) so one decoded packet can
be handed to every receiver without any robot aliasing another's objects.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import IntEnum
from types import MappingProxyType
from typing import Any, NamedTuple

import msgpack
import numpy as np

from swarmrt.runtime import speedups

# Where the C speedups are built (None where not: the decoder's message-by-message path, and
# decoded packets carry no wire bytes, so relays are encoded again).
put_lane = speedups.bind(__name__, "put_lane", None)
message_bytes = speedups.bind(__name__, "message_bytes", None)

# Builds a named tuple from a tuple of exactly its fields, skipping the keyword-argument machinery.
_new_tuple = tuple.__new__

VERSION = 1
# Upper bound of a packet's header and message-array prefix (array headers,
# version, sender, seq, float64 send time); the rest of the budget is messages.
HEADER_RESERVE = 40


class Kind(IntEnum):
    BROADCAST = 0
    SWARM_LIST = 1
    STIG_PUT = 2
    STIG_QUERY = 3
    SWARM_JOIN = 4
    SWARM_LEAVE = 5


class Broadcast(NamedTuple):
    topic: str
    value: Any


class SwarmList(NamedTuple):
    swarms: tuple[int, ...]


class StigPut(NamedTuple):
    vid: int
    key: int | str
    value: Any
    timestamp: int
    writer: int
    origin_time: float


class Entry(NamedTuple):
    """A stigmergy key's state, as a PUT carries it and a robot stores it. `value` None marks a removed key (a tombstone)."""

    value: Any
    timestamp: int
    writer: int
    origin_time: float


class StigQuery(NamedTuple):
    vid: int
    key: int | str
    value: Any
    timestamp: int
    writer: int
    origin_time: float
    origin: int  # robot whose get() started this query
    serial: int  # that robot's query counter: (origin, serial) names the query


class SwarmJoin(NamedTuple):
    sid: int


class SwarmLeave(NamedTuple):
    sid: int


Message = Broadcast | SwarmList | StigPut | StigQuery | SwarmJoin | SwarmLeave

KIND_OF: dict[type, Kind] = {
    Broadcast: Kind.BROADCAST,
    SwarmList: Kind.SWARM_LIST,
    StigPut: Kind.STIG_PUT,
    StigQuery: Kind.STIG_QUERY,
    SwarmJoin: Kind.SWARM_JOIN,
    SwarmLeave: Kind.SWARM_LEAVE,
}


class PutRun(NamedTuple):
    """Consecutive PUTs of one stigmergy in a packet: messages[start:start + len(keys)].

    Each PUT's key, its timestamp, and its entry (value, timestamp, writer, origin_time), so
    that a receiver tells the copies it already holds in bulk (`RobotRuntime._process`). In
    a packet its sender built (lockstep) the entry is the one the sender holds: one object
    that every robot storing it shares. A decoded packet has its own (the C decoder's), or
    none if decoded lazily (`decode_packet`): then `entries` is None.
    """

    vid: int
    start: int
    keys: tuple[int | str, ...]
    timestamps: tuple[int, ...]
    entries: tuple[Entry, ...] | None


def put_runs(start: int, vids: tuple[int, ...] | list[int], keys: tuple, timestamps: tuple, entries: tuple | None) -> tuple[PutRun, ...]:
    """Consecutive PUTs (at `start` of a packet's messages, given column by column) as runs of one stigmergy each."""
    if vids.count(vids[0]) == len(vids):  # the usual case: one stigmergy
        return (_new_tuple(PutRun, (vids[0], start, keys, timestamps, entries)),)
    runs = []
    begin = 0
    for end in range(1, len(vids) + 1):
        if end == len(vids) or vids[end] != vids[begin]:
            runs.append(PutRun(vids[begin], start + begin, keys[begin:end], timestamps[begin:end],
                               None if entries is None else entries[begin:end]))
            begin = end
    return tuple(runs)


class Packet(NamedTuple):
    sender: int
    seq: int
    send_time: float
    messages: tuple[Message, ...]
    # Each message's wire bytes: when the packet was built by its sender (lockstep), or sliced
    # from the bytes it was decoded from (the C speedups' MessageBytes, a sequence); a relay
    # then sends those bytes on instead of encoding the message again.
    encoded: Sequence[bytes] | None = None
    # Its PUTs, consecutive (the out-queue's PUT lane): when built by its sender, or decoded by the
    # C speedups. Decoded lazily, their messages are the raw PUT arrays (decode_packet).
    puts: tuple[PutRun, ...] | None = None


class MalformedPacket(ValueError):
    """Bytes that are not a packet of this version."""


class UnsendableValue(TypeError):
    """A value msgpack cannot carry (e.g. an arbitrary object)."""


def _to_wire(value: Any) -> Any:
    if isinstance(value, MappingProxyType):
        return dict(value)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise UnsendableValue(f"a value of type {type(value).__name__} cannot be sent over the radio")


packer = msgpack.Packer(default=_to_wire, use_bin_type=True)  # the one encoder of the wire format


def encode_message(message: Message) -> bytes:
    """The wire bytes of one message (raises UnsendableValue)."""
    return packer.pack((KIND_OF[type(message)], *message))


_PACKET_PREFIX = packer.pack_array_header(5) + packer.pack(VERSION)  # the same in every packet: packed once
_pack = packer.pack
_pack_array_header = packer.pack_array_header


def encode_packet(sender: int, seq: int, send_time: float, encoded_messages: Sequence[bytes]) -> bytes:
    """Assemble a packet from already-encoded messages (each message is encoded once, when queued)."""
    # One join of the parts: chained + would copy the growing packet once per part.
    return b"".join((
        _PACKET_PREFIX,
        _pack(sender),
        _pack(seq),
        _pack(float(send_time)),
        _pack_array_header(len(encoded_messages)),
        b"".join(encoded_messages),
    ))


# Timestamps above this are refused at decoding: a robot must always be able to send ts + 1.
MAX_TIMESTAMP = 2**63 - 1


# Exact type checks: msgpack decodes to plain int/float/str, and `type(x) is int` rejects bools.
def _is_int(value: Any) -> bool:
    return type(value) is int


def _is_number(value: Any) -> bool:
    return type(value) is float or type(value) is int


def _entry_ok(_kind: Any, vid: Any, key: Any, _value: Any, timestamp: Any, writer: Any, origin_time: Any, *_rest: Any) -> bool:
    """Are the stigmergy fields of a raw PUT or QUERY (`_entry_ok(*raw_message)`) of the types and range the radio allows?"""
    return (
        type(vid) is int
        and (type(key) is int or type(key) is str)
        and type(timestamp) is int
        and 0 <= timestamp <= MAX_TIMESTAMP
        and type(writer) is int
        and (type(origin_time) is float or type(origin_time) is int)
    )


def _decode_message(raw: Any) -> Message:
    if not isinstance(raw, tuple) or not raw or not _is_int(raw[0]):
        raise MalformedPacket("a message is not an array starting with its kind")
    kind, fields = raw[0], raw[1:]
    if kind == Kind.STIG_PUT and len(fields) == 6 and _entry_ok(*raw):
        return StigPut(*fields)
    if kind == Kind.STIG_QUERY and len(fields) == 8 and _entry_ok(*raw) and _is_int(fields[6]) and _is_int(fields[7]):
        return StigQuery(*fields)
    if kind == Kind.BROADCAST and len(fields) == 2 and isinstance(fields[0], str):
        return Broadcast(*fields)
    if kind == Kind.SWARM_LIST and len(fields) == 1 and isinstance(fields[0], tuple) and all(map(_is_int, fields[0])):
        return SwarmList(*fields)
    if kind == Kind.SWARM_JOIN and len(fields) == 1 and _is_int(fields[0]):
        return SwarmJoin(*fields)
    if kind == Kind.SWARM_LEAVE and len(fields) == 1 and _is_int(fields[0]):
        return SwarmLeave(*fields)
    raise MalformedPacket(f"bad message of kind {kind!r}")


_STIG_PUT = int(Kind.STIG_PUT)  # a plain int compares faster than the enum member

_UNPACK_OPTIONS = dict(use_list=False, raw=False, strict_map_key=False, object_hook=MappingProxyType)


_INT_MIN, _INT_MAX = -(2**63), 2**64 - 1  # what msgpack can carry


def freeze(value: Any) -> Any:
    """`value` as every receiver will see it: immutable, and detached from the caller's objects."""
    kind = type(value)
    # Scalars that survive the round trip unchanged are already their own frozen copy.
    if kind is float or value is None or kind is bool or (kind is int and _INT_MIN <= value <= _INT_MAX) or (kind is str and value.isascii()):
        return value
    return msgpack.unpackb(packer.pack(value), **_UNPACK_OPTIONS)


def decode_packet(data: bytes, lazy: bool = False) -> Packet:
    """Decode and validate a packet; raise MalformedPacket on anything unexpected.

    `lazy`, for a robot that receives it (`RobotRuntime`): where the C speedups take its PUTs,
    they are validated but not built. Each stays the array msgpack read, (kind, vid, key, value,
    timestamp, writer, origin_time), in `messages` as in its run, whose `entries` are None;
    the robot builds a StigPut and an Entry only for the PUTs it stores, most being copies of
    what it holds. Without the speedups `lazy` changes nothing.
    """
    try:
        raw = msgpack.unpackb(data, **_UNPACK_OPTIONS)
    except Exception as error:  # msgpack raises several unrelated types on bad input
        raise MalformedPacket(f"not msgpack: {error}") from None
    if not isinstance(raw, tuple) or len(raw) != 5:
        raise MalformedPacket("a packet is a 5-item array")
    version, sender, seq, send_time, messages = raw
    if version != VERSION:
        raise MalformedPacket(f"packet version {version!r}, expected {VERSION}")
    if not (_is_int(sender) and _is_int(seq) and _is_number(send_time) and isinstance(messages, tuple)):
        raise MalformedPacket("bad packet header")
    # The PUT lane at C speed when the speedups are built: it takes exactly the PUTs the
    # message-by-message path would, and leaves it the rest (and anything it refuses, to name).
    lane = None if put_lane is None else put_lane(messages, None, None) if lazy else put_lane(messages, StigPut, Entry)
    if lane is None:
        return Packet(sender, seq, float(send_time), _decode_messages(messages))
    start, stop, puts, vids, keys, timestamps, entries = lane
    if stop - start < len(messages):
        puts = _decode_messages(messages[:start]) + puts + _decode_messages(messages[stop:])
    encoded = message_bytes(data) if type(data) is bytes else None  # relays go on as they came
    return _new_tuple(Packet, (sender, seq, float(send_time), puts, encoded, put_runs(start, vids, keys, timestamps, entries)))


def _decode_messages(raw_messages: tuple) -> tuple[Message, ...]:
    """Decode and validate messages one by one."""
    decoded = []
    append = decoded.append
    for raw_message in raw_messages:
        # Most messages are stigmergy PUTs: taken on a short path, the rest by kind.
        if type(raw_message) is tuple and len(raw_message) == 7 and raw_message[0] == _STIG_PUT and type(raw_message[0]) is int:
            if _entry_ok(*raw_message):
                append(_new_tuple(StigPut, raw_message[1:]))
                continue
        append(_decode_message(raw_message))
    return tuple(decoded)
