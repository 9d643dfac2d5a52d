"""Payloads of the live key space (msgpack), and their strict decoders.

Every decoder raises `BadPayload` on anything unexpected, whatever msgpack
raised, so a process counts and drops garbage instead of crashing on it.
Packets on `tx/<id>` are the runtime's own wire format (`swarmrt.runtime.messages`);
the hub reads only their header.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import msgpack

from swarmrt.runtime import Delivery
from swarmrt.runtime.messages import VERSION
from swarmrt.commands import Command, Velocity, Wheels


class BadPayload(ValueError):
    """A payload that is not what its key carries."""


def _unpack(data: bytes) -> Any:
    try:
        return msgpack.unpackb(data, raw=False, strict_map_key=False)
    except Exception as error:  # msgpack raises several unrelated types on bad input
        raise BadPayload(f"not msgpack: {error}") from None


def _finite(value: Any) -> bool:
    kind = type(value)  # msgpack decodes exact types: a bool is not an int here
    return (kind is float or kind is int) and math.isfinite(value)


def packet_header(data: bytes) -> tuple[int, int]:
    """(sender id, sequence number) from a packet's header, reading nothing past them (BadPayload if not a packet header)."""
    unpacker = msgpack.Unpacker(raw=False, max_buffer_size=max(len(data), 1))
    unpacker.feed(data)
    try:
        if unpacker.read_array_header() != 5 or unpacker.unpack() != VERSION:
            raise BadPayload("not a packet of this version")
        sender, seq = unpacker.unpack(), unpacker.unpack()
    except BadPayload:
        raise
    except Exception as error:
        raise BadPayload(f"bad packet header: {error}") from None
    if not (type(sender) is int and type(seq) is int):
        raise BadPayload("packet sender and sequence number are not ints")
    return sender, seq


# -- rx/<id>: deliveries ---------------------------------------------------------------


def encode_deliveries(rows: list[tuple[int, float, float, float, float, bytes]], sent_before: int = 0) -> bytes:
    """A batch of (sender, distance, azimuth, sent_time, arrival_time, packet) for one receiver, after the
    `sent_before` deliveries the hub sent it before (so it can count those that never reached it); times are epoch s."""
    return msgpack.packb((sent_before, rows), use_bin_type=True)


def decode_delivery_batch(data: bytes, epoch: float) -> tuple[int, list[Delivery]]:
    """(deliveries the hub sent before this batch, the batch as runtime deliveries), times shifted to the
    run's clock (seconds since `epoch`)."""
    batch = _unpack(data)
    if not (isinstance(batch, list) and len(batch) == 2 and type(batch[0]) is int and batch[0] >= 0 and isinstance(batch[1], list)):
        raise BadPayload("a delivery batch is [deliveries sent before it, [delivery, ...]]")
    deliveries = []
    for row in batch[1]:
        if not (type(row) is list and len(row) == 6 and type(row[0]) is int and type(row[5]) is bytes):
            raise BadPayload("a delivery is [sender, distance, azimuth, sent, arrival, packet]")
        sender, distance, azimuth, sent, arrival, packet = row
        if not (_finite(distance) and _finite(azimuth) and _finite(sent) and _finite(arrival)):
            raise BadPayload("delivery measurements and times must be finite numbers")
        deliveries.append(Delivery(sender, float(distance), float(azimuth), sent - epoch, arrival - epoch, packet))
    return batch[0], deliveries


def decode_deliveries(data: bytes, epoch: float) -> list[Delivery]:
    """The deliveries of a batch (`decode_delivery_batch` without its count)."""
    return decode_delivery_batch(data, epoch)[1]


# -- pose/<id> and sense/<id> -----------------------------------------------------------


def encode_pose(x: float, y: float, theta: float, time: float) -> bytes:
    return msgpack.packb((float(x), float(y), float(theta), float(time)))


def decode_pose(data: bytes) -> tuple[float, float, float, float]:
    """(x, y, theta, time); BadPayload for anything else, a withdrawal included (see `decode_pose_update`)."""
    pose = _unpack(data)
    if not (isinstance(pose, list) and len(pose) == 4 and all(map(_finite, pose))):
        raise BadPayload("a pose is [x, y, theta, time], all finite")
    return tuple(float(v) for v in pose)


# A withdrawn pose: the robot's publisher (motion capture) lost it. Anyone holding its old pose drops it.
_LOST = "lost"


def encode_pose_lost(time: float) -> bytes:
    """The withdrawal of a robot's pose at `time` (epoch s): motion capture lost the robot."""
    return msgpack.packb((_LOST, float(time)))


def decode_pose_update(data: bytes) -> tuple[float, float, float, float] | None:
    """A `pose/<id>` payload: (x, y, theta, time), or None when the pose is withdrawn (BadPayload otherwise)."""
    update = _unpack(data)
    if isinstance(update, list) and len(update) == 2 and update[0] == _LOST and _finite(update[1]):
        return None
    if not (isinstance(update, list) and len(update) == 4 and all(map(_finite, update))):
        raise BadPayload('a pose is [x, y, theta, time], all finite, or ["lost", time]')
    return tuple(float(v) for v in update)


def decode_sensors(data: bytes) -> dict[str, Any]:
    """A sensor map (sent with `encode_map`), its pose as a tuple."""
    sensors = decode_map(data)
    if "pose" in sensors:
        sensors["pose"] = tuple(sensors["pose"])
    return sensors


# -- cmd/<id> ---------------------------------------------------------------------------


def encode_command(command: Command) -> bytes:
    if isinstance(command, Wheels):
        return msgpack.packb(("wheels", command.left, command.right))
    return msgpack.packb(("velocity", command.vx, command.vy, command.frame))


def decode_command(data: bytes) -> Command:
    raw = _unpack(data)
    if isinstance(raw, list) and len(raw) == 3 and raw[0] == "wheels" and _finite(raw[1]) and _finite(raw[2]):
        return Wheels(float(raw[1]), float(raw[2]))
    if (
        isinstance(raw, list)
        and len(raw) == 4
        and raw[0] == "velocity"
        and _finite(raw[1])
        and _finite(raw[2])
        and raw[3] in ("world", "body")
    ):
        return Velocity(float(raw[1]), float(raw[2]), raw[3])
    raise BadPayload('a command is ["wheels", left, right] or ["velocity", vx, vy, frame]')


# -- log/<id>: metrics rows and status for the launcher -----------------------------------


class Report(NamedTuple):
    """What a process tells the launcher: metric rows [(time, {name: value})] and its latest status counters."""

    rows: list[tuple[float, dict[str, Any]]]
    status: dict[str, Any]


def encode_report(report: Report) -> bytes:
    return msgpack.packb({"rows": report.rows, "status": report.status}, use_bin_type=True)


def decode_report(data: bytes) -> Report:
    raw = _unpack(data)
    if not (isinstance(raw, dict) and isinstance(raw.get("rows"), list) and isinstance(raw.get("status"), dict)):
        raise BadPayload('a report is {"rows": [...], "status": {...}}')
    rows = []
    for row in raw["rows"]:
        # The values are what robot.log takes: a remote robot's odd one must not reach the recorder's files or sinks.
        if not (isinstance(row, list) and len(row) == 2 and _finite(row[0]) and isinstance(row[1], dict)
                and all(isinstance(name, str) and name and isinstance(value, int | float | str) for name, value in row[1].items())):
            raise BadPayload("a report row is [time, {name: number or str}]")
        rows.append((float(row[0]), row[1]))
    return Report(rows, raw["status"])


# -- hub/links: the deliveries the hub made ---------------------------------------------


def encode_links(pairs: list[tuple[int, int]]) -> bytes:
    """The (sender, receiver) pairs the hub delivered a packet between since its previous `hub/links`."""
    return msgpack.packb([list(pair) for pair in pairs], use_bin_type=True)


def decode_links(data: bytes) -> list[tuple[int, int]]:
    raw = _unpack(data)
    if not isinstance(raw, list) or not all(
        isinstance(pair, list) and len(pair) == 2 and all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in pair)
        for pair in raw
    ):
        raise BadPayload("links are [[sender, receiver], ...] of robot ids")
    return [(sender, receiver) for sender, receiver in raw]


def encode_map(values: dict[str, Any]) -> bytes:
    """A map with string keys (sensor readings, hub counters, the start message)."""
    return msgpack.packb(values, use_bin_type=True)


def decode_map(data: bytes) -> dict[str, Any]:
    values = _unpack(data)
    if not (isinstance(values, dict) and all(isinstance(k, str) for k in values)):
        raise BadPayload("expected a map with string keys")
    return values
