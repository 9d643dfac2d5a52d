"""A robot's receipt of its inbox, in two passes, as Buzz's host does it.

1. `accept_packets`: the deliveries whose packets decode and come from the robot they
   name become this step's neighbor table (range and bearing) and its accepted packets;
   the others are counted as malformed.
2. `handle_messages`: every accepted packet's messages go to their handlers in order:
   broadcasts to the script's listeners, stigmergy PUTs and QUERYs to their stigmergy
   (a packet's runs of PUTs, `Packet.puts`, in bulk), the rest to the swarms.

`RobotRuntime._process` calls the two. Each is a C speedup where built (`_speedups.c`),
else the Python below, with the same calls in the same order and the same results
(tests/test_speedups.py; tests/test_golden.py runs both paths).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from swarmrt.runtime import speedups
from swarmrt.runtime.messages import Broadcast, Entry, Packet, StigPut, StigQuery

_new_tuple = tuple.__new__  # a named tuple from a tuple of exactly its fields
_NOT_ENCODED = (None,)
# handle_messages' `types`: the kinds it dispatches on, and the entry a lazy run's PUTs are stored as
MESSAGE_TYPES = (Broadcast, StigPut, StigQuery, Entry)


def accept_packets_in_python(inbox: Iterable[tuple], decode: Callable[[bytes], Packet], malformed_error: type[Exception],
                             packet_type: type, neighbor_type: type) -> tuple[list[Packet], dict[int, Any], int]:
    """`_speedups.accept_packets` in Python: (the packets accepted, in order; the neighbor table, sender ->
    neighbor_type(sender, distance, azimuth); how many were malformed). A delivery is (sender, distance,
    azimuth, sent, arrival, packet); a packet that is not a `packet_type` is decoded by `decode`, which
    raises `malformed_error` for bytes no robot sends; a packet must come from the sender it names."""
    accepted: list[Packet] = []
    table: dict[int, Any] = {}
    malformed = 0
    for sender, distance, azimuth, _sent, _arrival, packet in inbox:
        if not isinstance(packet, packet_type):
            try:
                packet = decode(packet)
            except malformed_error:
                malformed += 1
                continue
        if packet[0] != sender:  # a robot may only speak as itself
            malformed += 1
            continue
        table[sender] = _new_tuple(neighbor_type, (sender, distance, azimuth))
        accepted.append(packet)
    return accepted, table, malformed


def handle_messages_in_python(accepted: list[Packet], types: tuple[type, type, type, type], stigmergies: dict,
                              make_stigmergy: Callable[[int], Any], listeners: dict, receive_other: Callable[[Any, int], None],
                              relay: Callable[..., int], stats: dict) -> int:
    """`_speedups.handle_messages` in Python: each message of the `accepted` packets to its handler, in
    order; returns how many messages there were. `types`: MESSAGE_TYPES.

    A broadcast goes to listeners[topic](topic, value, sender); a run of PUTs to its stigmergy's
    `receive_run`; a PUT to `receive_put`, unless it changes nothing there (a copy Buzz floods on:
    an older timestamp, or the same from the same writer); a QUERY to `receive_query`; anything else
    to receive_other(message, sender). A stigmergy is stigmergies[vid], made by make_stigmergy(vid)
    when new. `relay` and `stats` (the runtime's) are what the C path's runs use for what `receive_run` does.
    """
    broadcast_type, put_type, query_type, _entry_type = types
    messages_received = 0
    for sender, _seq, _time, messages, encoded, puts in accepted:
        count = len(messages)
        messages_received += count
        encoded = encoded or _NOT_ENCODED * count
        # Each run of PUTs in bulk, the other messages one by one: here rather than in a call
        # per stretch of them, as most packets have a broadcast or two besides.
        runs = iter(puts or ())
        run = next(runs, None)
        i = 0
        while i < count:
            if run is not None and i == run[1]:
                stigmergy = stigmergies.get(run[0])
                if stigmergy is None:
                    stigmergy = make_stigmergy(run[0])
                stigmergy.receive_run(run, messages, encoded)
                i += len(run[2])
                run = next(runs, None)
                continue
            message = messages[i]
            kind = type(message)
            if kind is broadcast_type:
                topic, value = message
                listener = listeners.get(topic)
                if listener is not None:
                    listener(topic, value, sender)
            elif kind is put_type:
                vid, key, _value, timestamp, writer, _origin_time = message
                stigmergy = stigmergies.get(vid)
                if stigmergy is None:
                    stigmergy = make_stigmergy(vid)
                local = stigmergy.entries.get(key)
                if local is None or local[1] < timestamp or (local[1] == timestamp and local[2] != writer):
                    stigmergy.receive_put(message, encoded[i])
            elif kind is query_type:
                stigmergy = stigmergies.get(message.vid)
                if stigmergy is None:
                    stigmergy = make_stigmergy(message.vid)
                stigmergy.receive_query(message)
            else:
                receive_other(message, sender)
            i += 1
    return messages_received


accept_packets = speedups.bind(__name__, "accept_packets", accept_packets_in_python)
handle_messages = speedups.bind(__name__, "handle_messages", handle_messages_in_python)
