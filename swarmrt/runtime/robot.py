"""RobotRuntime: one robot's script and state, driven by Buzz's host protocol.

Every control step the host (a driver) calls::

    packet, command = runtime.step(now, inbox, sensors)

and the runtime (1) processes every packet delivered since the last step,
(2) reads the sensors, (3) runs the script's step(robot), (4) emits one packet
from its out-queue, (5) emits one actuator command; at the first step the
script's init(robot) runs before (1), as Buzz's does. The runtime is pure: no
clock, no I/O, no shared state with other robots.
"""

from __future__ import annotations

import functools
import math
import numbers
import traceback
from collections import Counter
from typing import Any, Iterable, NamedTuple

import numpy as np

from swarmrt.runtime.messages import MalformedPacket, Message, Packet, UnsendableValue, decode_packet
from swarmrt.runtime.neighbors import Neighbor, Neighbors
from swarmrt.runtime.outbox import MessageTooLarge, Outbox
from swarmrt.runtime import receive  # its functions are looked up at each call: speedups.python_path() swaps them
from swarmrt.runtime.script import Script
from swarmrt.runtime.step_limit import StepLimit
from swarmrt.runtime.stigmergy import VirtualStigmergy
from swarmrt.runtime.swarms import Swarm, Swarms
from swarmrt.seeding import generator
from swarmrt.commands import STOP, Command, Sensors, Velocity, Wheels

_decode_lazily = functools.partial(decode_packet, lazy=True)  # builds only the PUTs a robot stores
_LOGGABLE = frozenset({int, float, str, bool})  # what robot.log keeps as it is


class Delivery(NamedTuple):
    """A packet as a receiver gets it: who sent it, where from (measured at delivery), and when."""

    sender: int
    distance: float
    azimuth: float
    sent_time: float
    arrival_time: float
    packet: Packet | bytes  # raw bytes are decoded by the receiver; hosts may pass a packet decoded once for all


class RobotRuntime:
    def __init__(
        self,
        robot_id: int,
        script: Script,
        *,
        params: dict[str, Any] | None = None,
        packet_bytes: int = 1024,
        seed: int = 0,
        step_time_limit: float | None = None,
    ) -> None:
        self.id = robot_id
        self.script = script
        self.params = _own_tables(dict(params or {}))  # nested tables too: robots share no memory
        self._limit = StepLimit(step_time_limit)
        self.seed = seed
        self.packet_bytes = packet_bytes
        self.module = script.instantiate(robot_id)
        self.robot = Robot(self)
        self._clear()

    def _clear(self) -> None:
        self.time = 0.0
        self.step_count = 0
        self.sensors: Sensors = {}
        self.rng = generator(self.seed, "robot", self.id)
        self.stats: Counter[str] = Counter()
        self.failure: str | None = None
        self.neighbors = Neighbors(self)
        self.swarms = Swarms(self)
        self.stigmergies: dict[int, VirtualStigmergy] = {}
        self.outbox = Outbox(self.packet_bytes)
        self.relay = self.outbox.relay  # the Host's relay: the stigmergies queue their stored runs' relays straight into it
        self.push_broadcast = self.outbox.push_broadcast  # the Host's push_broadcast: a script's broadcast queued in one call
        self.put_queue = self.outbox.put_queue  # the Host's put_queue: a stigmergy's put queues its PUT on it in C
        self.command: Command = STOP
        self.logs: list[tuple[str, Any]] = []
        self.sent: Packet | None = None  # the last packet sent, as its receivers decode it
        self._started = False
        self._seq = 0
        self._query_serial = 0

    # -- host protocol -------------------------------------------------------

    def step(self, now: float, inbox: Iterable[Delivery], sensors: Sensors) -> tuple[bytes | None, Command]:
        """Run control step `step_count` at time `now`; returns (packet bytes or None, command)."""
        self.time = now
        if self.failure is not None:
            return None, STOP
        try:
            with self._limit:
                self.sensors = sensors
                if not self._started:  # before any message is handled, as Buzz: its listeners and rules hear them all
                    self._started = True
                    self._call("init")
                self._process(inbox)
                self._call("step")
                # Inside: what the script made (a swarm id, a key) goes out here and may fail its robot.
                self.swarms.tick()
                for stigmergy in self.stigmergies.values():
                    stigmergy.forget_old_queries(self.step_count)
        except (Exception, SystemExit):  # a script's sys.exit() ends its robot, not the run
            self._fail()
            return None, STOP
        packet = self.outbox.pack(self.id, self._seq, now)
        self.sent = self.outbox.sent
        self._seq += 1
        self.step_count += 1
        self.stats["packets_sent"] += 1
        self.stats["bytes_sent"] += len(packet)
        return packet, self.command

    def reset(self) -> None:
        """Back to the start: empty tables and queues, fresh rng, then the script's reset(robot) if it has one."""
        self._clear()
        self._started = True
        try:
            with self._limit:
                self._call("reset")
        except (Exception, SystemExit):
            self._fail()

    def close(self) -> None:
        """End of run: the script's destroy(robot), if any, unless the robot has failed."""
        if self.failure is None:
            try:
                with self._limit:
                    self._call("destroy")
            except (Exception, SystemExit):
                self._fail()

    def counters(self) -> dict[str, int]:
        """`stats`, plus `messages_waiting`: the messages queued and not yet sent, when there are any.
        Sent at the end of a run, they are what the swarm never heard: a script that queues more
        than its packets carry (link.packet_bytes) sees it grow with the run. PUTs and queries
        replace the waiting message of their key, so only broadcasts grow without bound, as in Buzz."""
        waiting = len(self.outbox)
        return {**self.stats, "messages_waiting": waiting} if waiting else dict(self.stats)

    def take_logs(self) -> list[tuple[str, Any]]:
        """The (name, value) pairs the script logged since the last call."""
        logs, self.logs = self.logs, []
        return logs

    # -- services for the script's handles -------------------------------------

    def send(
        self, message: Message, replaces: Any = None, best_effort: bool = False, encoded: bytes | None = None, entry: Any = None
    ) -> None:
        """Queue a message; an oversize or unsendable one raises, or with best_effort is dropped and counted.

        Calls a script made are not best effort (the error names the call); relays are. The
        message must be what its receivers decode (frozen values, plain types); `encoded` its
        bytes when known (a relay of a message that came with them); `entry`, for a PUT, the
        stigmergy entry this robot holds for it.
        """
        try:
            self.outbox.push(message, replaces, encoded, entry)
        except (MessageTooLarge, UnsendableValue):
            if not best_effort:
                raise
            self.stats["messages_dropped_oversize"] += 1

    def next_query_serial(self) -> int:
        self._query_serial += 1
        return self._query_serial

    def stigmergy(self, vid: int) -> VirtualStigmergy:
        if type(vid) is int:  # the usual call: a plain int, and one this robot already has
            stigmergy = self.stigmergies.get(vid)
            if stigmergy is not None:
                return stigmergy
        if not isinstance(vid, int) or isinstance(vid, bool):
            raise TypeError(f"stigmergy id must be an int, got {type(vid).__name__}")
        if vid not in self.stigmergies:
            self.stigmergies[vid] = VirtualStigmergy(int(vid), self)  # a plain int, as receivers decode it
        return self.stigmergies[vid]

    # -- internals ------------------------------------------------------------

    def _call(self, hook: str) -> None:
        function = getattr(self.module, hook, None)
        if callable(function):
            function(self.robot)

    def _fail(self) -> None:
        self.failure = traceback.format_exc()
        self.command = STOP
        self.stats["script_errors"] += 1

    def _process(self, inbox: Iterable[Delivery]) -> None:
        """Rebuild the neighbor table from the packets heard, then handle their messages, packet by packet, in order."""
        accepted, table, malformed = receive.accept_packets(inbox, _decode_lazily, MalformedPacket, Packet, Neighbor)
        if malformed:  # a counter that never moved stays out of the stats
            self.stats["packets_malformed"] += malformed
        self.neighbors.rebuild(table)
        messages_received = receive.handle_messages(accepted, receive.MESSAGE_TYPES, self.stigmergies, self.stigmergy,
                                                    self.neighbors.listeners, self.swarms.receive, self.relay, self.stats)
        self.stats["packets_received"] += len(accepted)
        self.stats["messages_received"] += messages_received


def _own_tables(value: Any) -> Any:
    """`value` with every dict and list in it copied, so that a robot's `params` are its own; other
    objects (a config's numbers and strings, a test's callables) are shared as they are."""
    if isinstance(value, dict):
        return {key: _own_tables(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_own_tables(item) for item in value]
    return value


def _finite(name: str, value: float) -> float:
    # "0.1" and True are not speeds. A float (numpy's too) passes first: numbers.Real costs more than the rest of the call.
    if not isinstance(value, float) and (not isinstance(value, numbers.Real) or isinstance(value, bool)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__} {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return number


class Robot:
    """The handle a controller script receives: this robot's view of itself and the swarm."""

    def __init__(self, runtime: RobotRuntime) -> None:
        self._runtime = runtime

    @property
    def id(self) -> int:
        return self._runtime.id

    @property
    def time(self) -> float:
        """Seconds since the start of the run."""
        return self._runtime.time

    @property
    def step_count(self) -> int:
        return self._runtime.step_count

    @property
    def params(self) -> dict[str, Any]:
        return self._runtime.params

    @property
    def rng(self) -> np.random.Generator:
        return self._runtime.rng

    @property
    def pose(self) -> tuple[float, float, float] | None:
        """(x, y, theta) when the body has positioning, else None."""
        pose = self._runtime.sensors.get("pose")
        return None if pose is None else tuple(pose)

    @property
    def sensors(self) -> Sensors:
        return self._runtime.sensors

    @property
    def neighbors(self) -> Neighbors:
        return self._runtime.neighbors

    @property
    def stats(self) -> Counter[str]:
        return self._runtime.stats

    def stigmergy(self, vid: int) -> VirtualStigmergy:
        return self._runtime.stigmergy(vid)

    def swarm(self, sid: int) -> Swarm:
        return self._runtime.swarms.swarm(sid)

    def set_wheels(self, left: float, right: float) -> None:
        """Wheel speeds in m/s; the world clamps them to the body's limit."""
        self._runtime.command = Wheels(_finite("left", left), _finite("right", right))

    def set_velocity(self, vx: float, vy: float, frame: str = "world") -> None:
        """A single-integrator velocity (m/s) in the world frame or this robot's body frame."""
        if frame not in ("world", "body"):
            raise ValueError(f'frame must be "world" or "body", got {frame!r}')
        self._runtime.command = Velocity(_finite("vx", vx), _finite("vy", vy), frame)

    def stop(self) -> None:
        self._runtime.command = STOP

    def log(self, name: str, value: float | int | bool | str) -> None:
        """Record a per-robot metric with this robot's id and the current time."""
        if not isinstance(name, str) or not name:
            raise ValueError("metric name must be a non-empty str")
        if type(value) not in _LOGGABLE:  # the usual values skip the two checks below
            if isinstance(value, np.generic):
                value = value.item()
            if not isinstance(value, int | float | str):
                raise TypeError(f"metric {name!r} must be a number, bool or str, got {type(value).__name__}")
        self._runtime.logs.append((name, value))

    def __repr__(self) -> str:
        return f"Robot(id={self.id}, step={self.step_count}, time={self.time:.2f})"
