"""Khepera IV emulators that speak the on-robot agent's protocol (`swarmrt fake-khepera`).

What the tests drive the bridge against, and what a user tries the bridge with
before going to the lab. Each emulated robot listens on its own UDP port on
127.0.0.1 and follows the agent's rules through the shared `AgentSession`
(sessions, one owner, replay refusal, the watchdog: wheels to 0 when the owner is
silent for 300 ms), sending TELEMETRY at 50 Hz to its owner.

The robot model shares the simulation's pieces rather than copying them: motor
units become wheel speeds with `khepera.SPEED_UNIT` (as the pymunk world's
`DiffDrive` quantization assumes), bodies move in a `KinematicWorld` (exact
unicycle arcs for constant wheel speeds), encoders count `khepera.ENCODER_PULSE`
steps of wheel travel as in the pymunk world, and the IR ring reads the bridge's
calibration curve backwards (`ir_intensity`) from the distance to the other
emulated robots and the arena walls. The motion is kinematic (no acceleration,
no slip, no collisions): the emulator is for the link, the protocol and safety;
dynamics are the pymunk world's job, and a wheel command holds exactly between
datagrams, so the robot's path does not depend on how the emulator slices time.

Link faults (seeded): each datagram, in either direction, is dropped with
probability `drop`, has one bit flipped with probability `corrupt`, and is held
`delay` seconds. The true poses can be streamed as blabbermouth pose datagrams
(`pose_stream`, frame = emulator clock in ms) to `truth_to`, for motion-capture
relays and tests.
"""

from __future__ import annotations

import heapq
import json
import math
import random
import select
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, TextIO

import numpy as np

from swarmrt.bodies import agent_protocol as proto
from swarmrt.bodies.khepera import BODY_RADIUS, ENCODER_PULSE, IR_ANGLES, IR_RANGE, SPEED_UNIT
from swarmrt.bodies.khepera_bridge import RING_ORDER, ir_intensity
from swarmrt.bodies.pose_stream import BodyPose, PoseFrame, PoseSender
from swarmrt.commands import Wheels
from swarmrt.config import validate
from swarmrt.worlds.kinematic import KinematicWorld

LOOPBACK = "127.0.0.1"
GROUND_RAW = 800  # a light floor under all four ground sensors
BATTERY = proto.Sensors(battery_pct=80, battery_current_ma=-300, battery_temp_cc=2500, battery_mv=7400)


def truth_name(robot_id: int) -> str:
    """The rigid-body name of a robot in the truth stream (blabbermouth reads the id from the last two digits)."""
    return f"K{robot_id:02d}"


@dataclass(frozen=True, slots=True)
class LinkFaults:
    """What the emulated radio does to each datagram; `seed` makes it repeatable."""

    drop: float = 0.0  # probability
    corrupt: float = 0.0  # probability of one flipped bit
    delay: float = 0.0  # s
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop", "corrupt"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} is a probability in [0, 1], got {getattr(self, name)}")
        if not 0.0 <= self.delay < 10.0:
            raise ValueError(f"delay must be in [0, 10) s, got {self.delay}")


@dataclass
class _Robot:
    robot_id: int
    sock: socket.socket
    session: proto.AgentSession
    units: tuple[int, int] = (0, 0)
    us_mask: int = 0
    peer: tuple[str, int] | None = None  # where the stream goes: the owner's latest accepted COMMAND
    travel: np.ndarray = field(default_factory=lambda: np.zeros(2))  # m of wheel travel, left, right


class FakeKheperas:
    """Emulated Khepera IVs, one UDP port each, in one thread (`run`)."""

    def __init__(
        self,
        ids: list[int],
        ports: list[int],
        key: bytes,
        *,
        poses: np.ndarray | None = None,
        watchdog: float = 0.3,
        telemetry_hz: float = 50.0,
        faults: LinkFaults = LinkFaults(),
        arena: tuple[float, float] | None = None,
        truth_to: tuple[str, int] | None = None,
        truth_hz: float = 100.0,
        events: TextIO | None = None,
        on_units: Callable[[int, tuple[int, int]], None] | None = None,
    ) -> None:
        """`ports` may hold 0s (free ports, see `self.ports`); `events` gets one JSON line per event;
        `on_units(robot_id, units)` is told every motor command set (the tests' probe)."""
        if len(ids) != len(ports) or not ids:
            raise ValueError("ids and ports: one port per robot, at least one robot")
        if not watchdog > 0 or not telemetry_hz > 0 or not truth_hz > 0:
            raise ValueError("watchdog, telemetry_hz and truth_hz must be > 0")
        if poses is None:
            poses = np.array([[0.5 + 0.5 * i, 0.5, 0.0] for i in range(len(ids))])
        if arena is not None:
            # A robot that starts outside the walls would be clipped onto them at its first move.
            for robot_id, (x, y, _) in zip(ids, np.asarray(poses, dtype=float)):
                if not (BODY_RADIUS <= x <= arena[0] - BODY_RADIUS and BODY_RADIUS <= y <= arena[1] - BODY_RADIUS):
                    raise ValueError(f"robot {robot_id} starts at ({x:g}, {y:g}), outside the arena {arena[0]:g} x "
                                     f"{arena[1]:g} (its body, radius {BODY_RADIUS:g} m, must fit inside the walls): "
                                     f"give a larger --arena or a smaller --spacing")
        # The emulator only applies Wheels (motor units), which no pose changes; positioning
        # on or off is the bridge's business (motion capture), not the emulated body's.
        config = validate({"world": {"kind": "kinematic", "positioning": True,
                                     "arena": list(arena) if arena is not None else "none"}})
        self.world = KinematicWorld(list(ids), np.array(poses, dtype=float), config, np.random.default_rng(0))
        self.key = key
        self.period = 1.0 / telemetry_hz
        self.truth_period = 1.0 / truth_hz
        self.faults = faults
        self.arena = arena
        self._rng = random.Random(faults.seed)
        self._events = events
        self._on_units = on_units
        self._robots: list[_Robot] = []
        try:
            for robot_id, port in zip(ids, ports):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._robots.append(_Robot(robot_id, sock, proto.AgentSession(key, watchdog_s=watchdog)))
                sock.bind((LOOPBACK, port))
                sock.setblocking(False)
        except OSError:
            self.close()
            raise
        self.ports = [robot.sock.getsockname()[1] for robot in self._robots]
        self._by_socket = {robot.sock.fileno(): robot for robot in self._robots}
        self._truth = PoseSender(truth_to) if truth_to is not None else None
        self._queue: list[tuple[float, int, Callable[[float], None]]] = []  # delayed datagrams (due, n, deliver(at))
        self._queued = 0
        self._t0 = time.monotonic()
        self._last = self._t0

    # --- the loop ------------------------------------------------------------------

    def run(self, stop: threading.Event, duration: float | None = None) -> None:
        """Serve until `stop` is set (or `duration` s passed); the wheels stop when it ends."""
        for robot, port in zip(self._robots, self.ports):
            self._event("listening", robot, port=port)
        end = math.inf if duration is None else time.monotonic() + duration
        next_telemetry = next_truth = time.monotonic()
        while not stop.is_set() and time.monotonic() < end:
            now = time.monotonic()
            self._advance(now)
            self._expire(now)
            while self._queue and self._queue[0][0] <= now:
                heapq.heappop(self._queue)[2](now)
            if now >= next_telemetry:
                for robot in self._robots:
                    if robot.peer is not None:
                        telemetry = robot.session.telemetry(self._clock_ms(now), self._sensors(robot), extra=self._idle(robot))
                        self._send(robot, telemetry, robot.peer, now)
                next_telemetry = max(next_telemetry + self.period, now)
            if self._truth is not None and now >= next_truth:
                self._send_truth(now)
                next_truth = max(next_truth + self.truth_period, now)
            wakes = [next_telemetry, end] + ([next_truth] if self._truth is not None else [])
            wakes += [d for d in (robot.session.deadline() for robot in self._robots) if d is not None]
            if self._queue:
                wakes.append(self._queue[0][0])
            timeout = max(0.0, min(wakes) - time.monotonic())
            ready, _, _ = select.select(list(self._by_socket), [], [], min(timeout, 0.1))
            for fileno in ready:
                self._receive(self._by_socket[fileno])
        now = time.monotonic()
        self._advance(now)
        for robot in self._robots:
            self._set_units(robot, (0, 0))

    def close(self) -> None:
        for robot in self._robots:
            robot.sock.close()
        if getattr(self, "_truth", None) is not None:
            self._truth.close()

    def poses(self) -> np.ndarray:
        """(N, 3) true x, y, theta, rows in `ids` order."""
        return self.world.poses()

    def session(self, robot_id: int) -> proto.AgentSession:
        """The protocol state of one robot (its owner, session and counters)."""
        return next(robot.session for robot in self._robots if robot.robot_id == robot_id)

    # --- model -----------------------------------------------------------------------

    def _advance(self, now: float) -> None:
        dt = now - self._last
        if dt > 0:
            self.world.advance(dt)
            for robot in self._robots:
                robot.travel += np.array(robot.units, dtype=float) * SPEED_UNIT * dt
            self._last = now

    def _set_units(self, robot: _Robot, units: tuple[int, int]) -> None:
        robot.units = units
        self.world.apply({robot.robot_id: Wheels(units[0] * SPEED_UNIT, units[1] * SPEED_UNIT)})
        if self._on_units is not None:
            self._on_units(robot.robot_id, units)

    def _expire(self, now: float) -> None:
        for robot in self._robots:
            deadline = robot.session.deadline()
            if robot.session.expire(now):
                self._set_units(robot, (0, 0))
                silent = now - (deadline - robot.session.watchdog_s)
                self._event("watchdog", robot, silent_ms=round(1000 * silent, 1))

    def _sensors(self, robot: _Robot) -> proto.Sensors:
        row = self.world.ids.index(robot.robot_id)
        encoders = tuple(int(((np.floor(t / ENCODER_PULSE) + 2**31) % 2**32) - 2**31) for t in robot.travel)
        ring = [0] * 8
        for sensor, distance in enumerate(self._ir_distances(row)):
            ring[RING_ORDER[sensor]] = ir_intensity(distance)
        ultrasound = tuple(proto.US_NOTHING if robot.us_mask >> bit & 1 else proto.US_DISABLED for bit in range(5))
        return proto.Sensors(
            us_mask=robot.us_mask, battery_pct=BATTERY.battery_pct, encoders=encoders,
            speed=robot.units, set_speed=robot.units, ir=tuple(ring), ground=(GROUND_RAW,) * 4,
            ultrasound=ultrasound, battery_current_ma=BATTERY.battery_current_ma,
            battery_temp_cc=BATTERY.battery_temp_cc, battery_mv=BATTERY.battery_mv,
        )

    def _ir_distances(self, row: int) -> np.ndarray:
        """Distance (m) from each IR sensor on the rim to the nearest other robot or wall along its ray."""
        poses = self.world.poses()
        x, y, heading = poses[row]
        angles = heading + IR_ANGLES
        direction = np.column_stack((np.cos(angles), np.sin(angles)))
        start = np.array([x, y]) + BODY_RADIUS * direction
        distances = np.full(len(IR_ANGLES), IR_RANGE)
        others = np.delete(poses[:, :2], row, axis=0)
        for centre in others:
            # ray start + t direction against the other robot's disc: t^2 + 2 along t + (|offset|^2 - R^2) = 0
            offset = start - centre
            along = np.einsum("ij,ij->i", offset, direction)
            inside = np.einsum("ij,ij->i", offset, offset) - BODY_RADIUS**2  # < 0: the sensor is in the disc
            root = np.sqrt(np.maximum(along**2 - inside, 0.0))
            hit = (along**2 >= inside) & (root - along >= 0)
            t = np.where(inside < 0, 0.0, np.maximum(-along - root, 0.0))
            distances = np.where(hit, np.minimum(distances, t), distances)
        if self.arena is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                bound = np.where(direction > 0, np.array(self.arena), 0.0)
                t = np.where(direction != 0, (bound - start) / direction, np.inf)
            distances = np.minimum(distances, np.maximum(t.min(axis=1), 0.0))
        return distances

    # --- datagrams ---------------------------------------------------------------------

    def _receive(self, robot: _Robot) -> None:
        """Read every datagram waiting, each judged at the time it was read, after the watchdog.

        As the agent does: after a stall of this process longer than the watchdog, the
        commands queued meanwhile are stale. The watchdog trips first (a new session), so
        they are refused as wrong_session instead of driving the wheels. The clock is read
        after the datagram, so one read after a stall is always judged after it.
        """
        while True:
            try:
                data, address = robot.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP from a host that went away
                continue
            now = time.monotonic()
            self._advance(now)
            self._expire(now)
            self._through_link(data, lambda data, at, address=address: self._handle(robot, data, address, at), now)

    def _handle(self, robot: _Robot, data: bytes, address: tuple[str, int], now: float) -> None:
        """One datagram arriving (after the link) at `now`."""
        self._advance(now)
        event = robot.session.handle(data, now)
        if isinstance(event, proto.Accepted):
            command = event.command
            robot.peer = address
            robot.us_mask = command.us_mask
            units = (proto.um_s_to_speed_units(command.left_um_s), proto.um_s_to_speed_units(command.right_um_s))
            if units != robot.units:
                self._set_units(robot, units)
        elif isinstance(event, proto.HelloReply):
            reply = robot.session.telemetry(self._clock_ms(now), self._sensors(robot), hello=event.hello,
                                            extra=self._idle(robot))
            self._send(robot, reply, address, now)

    def _idle(self, robot: _Robot) -> proto.Flags:
        return proto.Flags.MOTORS_IDLE if robot.units == (0, 0) and not robot.session.owner else proto.Flags(0)

    def _send(self, robot: _Robot, telemetry: proto.Telemetry, address: tuple[str, int], now: float) -> None:
        def transmit(data: bytes, at: float) -> None:
            try:
                robot.sock.sendto(data, address)
            except OSError:  # the host's port is gone; UDP does not care
                pass

        self._through_link(proto.encode_telemetry(telemetry, self.key), transmit, now)

    def _through_link(self, data: bytes, deliver: Callable[[bytes, float], None], now: float) -> None:
        """Apply the faults to one datagram sent at `now`; `deliver(data, at)` gets the (maybe
        corrupted) bytes and the time they arrive: `now`, or when the loop finds the delay over."""
        faults = self.faults
        if faults.drop and self._rng.random() < faults.drop:
            return
        if faults.corrupt and self._rng.random() < faults.corrupt:
            at = self._rng.randrange(len(data))
            data = data[:at] + bytes([data[at] ^ (1 << self._rng.randrange(8))]) + data[at + 1:]
        if faults.delay:
            self._queued += 1
            heapq.heappush(self._queue, (now + faults.delay, self._queued, lambda at: deliver(data, at)))
        else:
            deliver(data, now)

    def _send_truth(self, now: float) -> None:
        assert self._truth is not None
        bodies = tuple(BodyPose(truth_name(robot_id), float(x), float(y), float(theta), robot_id)
                       for robot_id, (x, y, theta) in zip(self.world.ids, self.world.poses()))
        self._truth.send(PoseFrame(self._clock_ms(now), bodies))

    def _clock_ms(self, now: float) -> int:
        return int((now - self._t0) * 1000)

    def _event(self, name: str, robot: _Robot, **values: object) -> None:
        if self._events is not None:
            record = {"event": name, "robot": robot.robot_id, "clock_ms": self._clock_ms(time.monotonic()), **values}
            self._events.write(json.dumps(record) + "\n")
            self._events.flush()

