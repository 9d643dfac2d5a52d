"""The bridge to a real Khepera IV: a `Body` that drives the on-robot agent over UDP.

`swarmrt robot --body khepera:HOST[:PORT] --body-key FILE` gives its robot process
a `KheperaBridge`. The bridge speaks agent/PROTOCOL.md through the shared codec
(`agent_protocol`): a HELLO for the agent's session, then a COMMAND at 50 Hz from
its own thread, whatever the control rate, so the robot's watchdog (300 ms) is fed
between control steps. The script's command is turned into wheel speeds by the
same `DiffDrive` as the pymunk world, so a real robot and its simulation receive
the same motor units.

Heading. `Wheels` and body-frame `Velocity` need none (a body-frame velocity is
already what the wheels execute). A world-frame `Velocity` needs the robot's pose
in the arena: the bridge uses `sensors()["pose"]`, which motion capture supplies
through `set_pose`; without a pose it stops the robot and counts
`link_velocity_without_pose`, because the odometry frame is not the arena frame.

Silence. Telemetry comes at SEND_HZ; none for `SILENCE` s (the robot died, its battery
or Wi-Fi failed) is a fault: `fault()` says so (the robot process reports it, the
launcher logs an event), `link_silences` counts it, and `sensors()` gives nothing
until telemetry flows again, so no script steers on readings from a dead robot.
The bridge keeps sending; a robot that comes back within its agent's session is
driven again, and `fault()` is None again.

Safety. The bridge sends STOP from `start` until the script's first command, and
again when the script has not commanded for `hold` seconds (a stuck step); `close`
sends STOP until the robot acknowledges it stopped (or a few tries) before letting
go. If the process is killed, the agent's watchdog stops the robot.

Sensors (`sensors()`), the pymunk world's keys and units first:
  "proximity"      8 distances (m) from the body surface, `khepera.IR_ANGLES` order
                   (counter-clockwise from the front), from the IR calibration below;
                   `khepera.IR_RANGE` when nothing is in range.
  "encoders"       (left, right) wheel pulses (`khepera.ENCODER_PULSE` m each).
  "odometry"       (x, y, theta) dead-reckoned from the encoders, in the frame the robot
                   had when the bridge first heard it.
  "pose"           (x, y, theta) from motion capture, only while it is fresh (`set_pose`).
and what only the real robot has:
  "proximity_raw"  the 8 reflected-light intensities 0-1023 behind "proximity", same order.
  "wheel_speeds"   (left, right) m/s as the motor controller measures them.
  "ground"         4 ground IR intensities 0-1023: left, front-left, front-right, right.
  "ultrasound"     5 distances (m): left, front-left, front, front-right, right; 0.0 means
                   closer than 0.25 m, inf nothing within 2.5 m, None a sensor switched off.
  "battery"        {"percent", "voltage" (V), "current" (A, negative discharging), "temperature" (deg C)}.
  "robot_clock"    the agent's clock (s since it started).

IR calibration. libkhepera gives reflected-light intensities, not distances. The
curve is the Khepera IV model of ARGoS's Khepera IV plugin (ilpincy/argos3-kheperaiv,
kheperaiv_proximity_default_sensor.cpp), a fit of normalized reading r = raw / 1023
against distance d (m) from the sensor:  r = 1 for d < 0.00989, else
r = 0.0100527 / (d + 0.000163144), and nothing beyond IR_RANGE (0.12 m). The bridge
inverts it; its limits: it is one fit for a white obstacle, the readings depend on
the obstacle's colour and on ambient light, and below r(IR_RANGE) = 0.084 (raw 85) a
reading is taken as nothing in range. For precise work, measure your robots and
replace `IR_FIT` (docs/real-robots.md).
"""

from __future__ import annotations

import atexit
import math
import socket
import statistics
import threading
import time
from collections import Counter, deque
from pathlib import Path

import numpy as np

from swarmrt.bodies import agent_protocol as proto
from swarmrt.bodies.base import LINK_COUNTERS, BodyError
from swarmrt.bodies.diffdrive import DiffDrive, motor_units
from swarmrt.bodies.khepera import ENCODER_PULSE, IR_RANGE, SPEED_UNIT, WHEEL_DISTANCE, dead_reckon
from swarmrt.commands import Command, Sensors, Velocity

SEND_HZ = 50.0  # COMMANDs per second (PROTOCOL.md: faster than the watchdog)
HELLO_INTERVAL = 0.1  # s between HELLOs until one is answered
DEFAULT_HOLD = 0.5  # s a script's command is repeated without a new one before the bridge stops the robot
CLOSE_TIMEOUT = 1.0  # s of STOP commands at most at close, until one is acknowledged with the wheels at 0
RTT_WINDOW = 200  # round trips the median is taken over
SILENCE = 0.5  # s without telemetry before the robot counts as silent (25 missed datagrams; the watchdog is 0.3 s)

# libkhepera's ring order (back-left, left, front-left, front, front-right, right, back-right, back)
# index of each `khepera.IR_ANGLES` sensor (front, front-left, left, back-left, back, back-right,
# right, front-right): ring[RING_ORDER[i]] is sensor i.
RING_ORDER = (3, 2, 1, 0, 7, 6, 5, 4)
IR_FULL_SCALE = 1023
# ARGoS's Khepera IV fit r = A / (d + B) for d >= SATURATION (r = 1 below); see the module docstring.
IR_FIT = {"a": 0.0100527, "b": 0.000163144, "saturation": 0.009889556}
US_NEAR = 0.25  # m, the ultrasound's shortest distance


def ir_distance(raw: int) -> float:
    """The distance (m) a reflected-light intensity 0-1023 stands for, on the IR calibration curve."""
    reading = min(max(raw, 0), IR_FULL_SCALE) / IR_FULL_SCALE
    if reading >= 1.0:
        return IR_FIT["saturation"]
    if reading <= 0.0:
        return IR_RANGE
    return min(max(IR_FIT["a"] / reading - IR_FIT["b"], 0.0), IR_RANGE)


def ir_intensity(distance: float) -> int:
    """The intensity 0-1023 the curve gives at `distance` (m); 0 beyond IR_RANGE (the emulator's sensor model)."""
    if distance >= IR_RANGE:
        return 0
    if distance < IR_FIT["saturation"]:
        return IR_FULL_SCALE
    return min(IR_FULL_SCALE, round(IR_FULL_SCALE * IR_FIT["a"] / (distance + IR_FIT["b"])))


def _ultrasound(cm: int) -> float | None:
    if cm == proto.US_DISABLED:
        return None
    if cm == proto.US_NOTHING:
        return math.inf
    return 0.0 if cm == proto.US_NEAR else cm / 100


def readings(telemetry: proto.Telemetry) -> Sensors:
    """A telemetry's readings as `sensors()` gives them, without odometry and pose (which need history)."""
    s = telemetry.sensors
    ring = [s.ir[index] for index in RING_ORDER]
    return {
        "proximity": [ir_distance(raw) for raw in ring],
        "proximity_raw": ring,
        "encoders": tuple(s.encoders),
        "wheel_speeds": (s.speed[0] * SPEED_UNIT, s.speed[1] * SPEED_UNIT),
        "ground": list(s.ground),
        "ultrasound": [_ultrasound(cm) for cm in s.ultrasound],
        "battery": {
            "percent": s.battery_pct,
            "voltage": s.battery_mv / 1000,
            "current": s.battery_current_ma / 1000,
            "temperature": s.battery_temp_cc / 100,
        },
        "robot_clock": telemetry.clock_ms / 1000,
    }


def parse_address(address: str) -> tuple[str, int]:
    """`HOST[:PORT]` as (host, port), the agent's port by default (ValueError otherwise)."""
    host, colon, port = address.rpartition(":")
    if not colon:
        host, port = address, str(proto.DEFAULT_PORT)
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"expected HOST[:PORT], got {address!r}")
    return host, int(port)


def wheel_units(drive: DiffDrive, command: Command, heading: float | None) -> tuple[int, int] | None:
    """The motor units (left, right) `command` asks of a Khepera IV; None for a world-frame
    velocity without a heading. The pymunk world executes exactly these (`DiffDrive`)."""
    if isinstance(command, Velocity) and command.frame == "body":
        command, heading = Velocity(command.vx, command.vy, "world"), 0.0  # the body frame is the wheels' own
    elif isinstance(command, Velocity) and heading is None:
        return None
    wheels = drive.command(command, 0.0 if heading is None else heading)
    left, right = motor_units([wheels.left, wheels.right])
    return int(left), int(right)


class KheperaBridge:
    """One Khepera IV through its agent (a `Body`; see the module docstring)."""

    def __init__(
        self,
        robot_id: int,
        address: str,
        key_file: str | Path | None = None,
        drive: DiffDrive | None = None,
        hold: float = DEFAULT_HOLD,
    ) -> None:
        if key_file is None:
            raise BodyError(f"robot {robot_id}: a khepera body needs the robot's key (--body-key FILE)")
        try:
            self.key = proto.load_key(key_file)
            self.address = parse_address(address)
        except (OSError, ValueError) as error:
            raise BodyError(f"robot {robot_id}: khepera:{address}: {error}") from None
        if not hold > 0:
            raise BodyError(f"robot {robot_id}: hold must be > 0 s, got {hold}")
        self.robot_id = robot_id
        self.drive = drive or DiffDrive(wheel_distance=WHEEL_DISTANCE)
        self.hold = hold
        self._host = proto.HostSession(self.key)
        self._lock = threading.Lock()
        self._counters: Counter[str] = Counter(
            {f"{LINK_COUNTERS}{name}": 0 for name in ("commands_sent", "telemetry_received", "rejected", "hellos_sent",
                                              "sessions", "watchdog_trips", "held_stops", "velocity_without_pose",
                                              "silences")}
        )
        self._rejected_by: Counter[str] = Counter()
        self._units: tuple[int, int] = (0, 0)  # what is being sent
        self._commanded_at = -math.inf  # monotonic time of the script's last command()
        self._scripted = False  # the script has commanded at least once
        self._telemetry: proto.Telemetry | None = None
        self._heard_at = -math.inf  # monotonic time of the last telemetry
        self._silent = False
        self._stream = threading.Event()  # stream telemetry (not a HELLO reply) has arrived
        self._refused_hello: str | None = None
        self._sent_at: dict[int, float] = {}  # seq -> send time, of commands not acknowledged yet
        self._rtt: deque[float] = deque(maxlen=RTT_WINDOW)
        self._agent_first: proto.Counters | None = None
        self._tripped = False
        self._encoders: tuple[int, int] | None = None
        self._odometry = np.zeros((1, 3))
        self._pose: tuple[float, float, float] | None = None
        self._socket: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._closing = threading.Event()
        self._close_seq: int | None = None  # the first STOP sent while closing
        self._closed = False

    # --- Body ------------------------------------------------------------------------

    def start(self, timeout: float) -> None:
        """Connect; return once telemetry flows (the robot held stopped), or raise BodyError."""
        host, port = self.address
        try:
            family, _, _, _, sockaddr = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0]
            self._socket = socket.socket(family, socket.SOCK_DGRAM)
            self._socket.connect(sockaddr)  # picks the local address facing the robot; drops other senders
        except OSError as error:
            raise BodyError(f"robot {self.robot_id}: khepera {host}:{port}: {error}") from None
        atexit.register(self.close)
        self._thread = threading.Thread(target=self._run, name=f"khepera-bridge-{self.robot_id}", daemon=True)
        self._thread.start()
        if not self._stream.wait(timeout):
            reason = self._why_silent()
            self.close()
            raise BodyError(f"robot {self.robot_id}: no telemetry from the Khepera agent at {host}:{port} "
                            f"within {timeout:g} s: {reason}")

    def command(self, command: Command) -> None:
        """Drive with the script's latest command (sent at SEND_HZ by the bridge's thread)."""
        pose = self._pose
        heading = pose[2] if pose is not None else None
        units = wheel_units(self.drive, command, heading)
        with self._lock:
            if units is None:
                units = (0, 0)
                self._counters[f"{LINK_COUNTERS}velocity_without_pose"] += 1
            self._units = units
            self._commanded_at = time.monotonic()
            self._scripted = True

    def sensors(self) -> Sensors:
        with self._lock:
            telemetry, odometry, pose = self._telemetry, self._odometry[0], self._pose
        if telemetry is None or self._check_silence():
            return {}
        values = readings(telemetry)
        values["odometry"] = tuple(float(v) for v in odometry)
        if pose is not None:
            values["pose"] = pose
        return values

    def set_pose(self, pose: tuple[float, float, float] | None) -> None:
        """The robot's arena pose from motion capture (x, y, theta), or None when it is not tracked."""
        self._pose = None if pose is None else (float(pose[0]), float(pose[1]), float(pose[2]))

    def counters(self) -> dict[str, float]:
        """Link quality: integer counts (summed over robots by the launcher) and round-trip times (ms)."""
        with self._lock:
            values: dict[str, float] = dict(self._counters)
            values.update({f"{LINK_COUNTERS}rejected_{reason}": n for reason, n in self._rejected_by.items()})
            if self._rtt:
                values[f"{LINK_COUNTERS}rtt_ms_median"] = round(1000 * statistics.median(self._rtt), 3)
                values[f"{LINK_COUNTERS}rtt_ms_last"] = round(1000 * self._rtt[-1], 3)
            if self._telemetry is not None and self._agent_first is not None:
                now, first = self._telemetry.counters, self._agent_first
                refused = ("malformed", "bad_mac", "wrong_session", "replayed", "not_owner", "rate_limited")
                # max(0, ...): an agent that restarted counts from 0 again
                values[f"{LINK_COUNTERS}robot_refused"] = max(0, sum(getattr(now, n) - getattr(first, n) for n in refused))
        return values

    def fault(self) -> str | None:
        """None while telemetry flows; once the robot has been silent for SILENCE s, the reason."""
        if not self._check_silence():
            return None
        host, port = self.address
        return f"no telemetry from the Khepera at {host}:{port} for {time.monotonic() - self._heard_at:.1f} s"

    def _check_silence(self) -> bool:
        """Is the robot silent now (after start)? Counts each new silence."""
        with self._lock:
            silent = self._stream.is_set() and time.monotonic() - self._heard_at > SILENCE
            if silent and not self._silent:
                self._counters[f"{LINK_COUNTERS}silences"] += 1
            self._silent = silent
        return silent

    def close(self) -> None:
        """Stop the robot (STOP until it is acknowledged at zero speed, at most CLOSE_TIMEOUT) and let go; idempotent."""
        if self._closed:
            return
        self._closed = True
        with self._lock:
            self._units = (0, 0)
            self._scripted = True
            self._commanded_at = math.inf  # STOP stands
        thread = self._thread
        if thread is not None and thread.is_alive():
            self._closing.set()
            thread.join(timeout=CLOSE_TIMEOUT + 1.0)
        if self._socket is not None:
            self._socket.close()
        atexit.unregister(self.close)

    # --- the bridge's thread -----------------------------------------------------------

    def _run(self) -> None:
        assert self._socket is not None
        period = 1.0 / SEND_HZ
        next_send = time.monotonic()
        next_hello = next_send
        stops_acked, closing_since = False, None
        while True:
            now = time.monotonic()
            if self._closing.is_set():
                closing_since = now if closing_since is None else closing_since
                if stops_acked or now - closing_since >= CLOSE_TIMEOUT or self._host.session is None:
                    return  # without a session the agent has already released us: its watchdog stopped the wheels
            if self._host.session is None:
                if now >= next_hello:
                    self._send_hello()
                    next_hello = now + HELLO_INTERVAL
                wake = min(next_hello, now + period)
            else:
                if now >= next_send:
                    self._send_command(now)
                    next_send = max(next_send + period, now)
                wake = next_send
            self._receive_until(wake)
            if self._closing.is_set():
                stops_acked = self._stopped_since_closing()

    def _send_hello(self) -> None:
        hello = self._host.hello()
        self._transmit(proto.encode_hello(hello, self.key))
        with self._lock:
            self._counters[f"{LINK_COUNTERS}hellos_sent"] += 1

    def _send_command(self, now: float) -> None:
        with self._lock:
            if self._scripted and now - self._commanded_at > self.hold:
                if self._units != (0, 0):
                    self._counters[f"{LINK_COUNTERS}held_stops"] += 1
                self._units = (0, 0)
            left, right = self._units
        msg = self._host.command(proto.speed_units_to_um_s(left), proto.speed_units_to_um_s(right),
                                 us_mask=proto.US_MASK_ALL)
        self._transmit(proto.encode_command(msg, self.key))
        with self._lock:
            self._counters[f"{LINK_COUNTERS}commands_sent"] += 1
            self._sent_at[msg.seq] = now
            if len(self._sent_at) > 4 * RTT_WINDOW:  # never acknowledged (lost): forget the oldest
                for seq in sorted(self._sent_at)[: len(self._sent_at) - RTT_WINDOW]:
                    del self._sent_at[seq]
            if self._closing.is_set() and self._close_seq is None:
                self._close_seq = msg.seq

    def _transmit(self, data: bytes) -> None:
        assert self._socket is not None
        try:
            self._socket.send(data)
        except OSError:  # e.g. ICMP unreachable from an earlier datagram; the link counters show it
            with self._lock:
                self._counters[f"{LINK_COUNTERS}send_errors"] += 1

    def _receive_until(self, deadline: float) -> None:
        assert self._socket is not None
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            self._socket.settimeout(remaining)
            try:
                data = self._socket.recv(2048)
            except socket.timeout:
                return
            except OSError:  # ICMP port unreachable (no agent yet) or the socket closed under us
                if self._socket.fileno() < 0:
                    return
                time.sleep(min(remaining, 0.01))
                continue
            self._handle(data, time.monotonic())

    def _handle(self, data: bytes, now: float) -> None:
        """One datagram from the robot: accepted and used, or dropped and counted."""
        try:
            telemetry = self._host.accept(data)
        except proto.ProtocolError as error:
            with self._lock:
                self._counters[f"{LINK_COUNTERS}rejected"] += 1
                self._rejected_by[error.reason] += 1
            return
        with self._lock:
            self._counters[f"{LINK_COUNTERS}telemetry_received"] += 1
            self._heard_at = now
            if proto.Flags.HELLO_REPLY in telemetry.flags:
                self._counters[f"{LINK_COUNTERS}sessions"] += 1
                if proto.Flags.OWNED_BY_OTHER in telemetry.flags:
                    self._refused_hello = "the robot is driven by another host (it frees up 300 ms after that host falls silent)"
                    self._host.session = None  # ask again later
                if self._telemetry is None:
                    self._telemetry = telemetry
                return
            sent = self._sent_at.pop(telemetry.ack_seq, None)
            if sent is not None:
                self._rtt.append(now - sent)
                for seq in [s for s in self._sent_at if s < telemetry.ack_seq]:
                    del self._sent_at[seq]
            tripped = proto.Flags.WATCHDOG_TRIPPED in telemetry.flags
            if tripped and not self._tripped:
                self._counters[f"{LINK_COUNTERS}watchdog_trips"] += 1
            self._tripped = tripped
            if self._agent_first is None:
                self._agent_first = telemetry.counters
            self._update_odometry(telemetry.sensors.encoders)
            self._telemetry = telemetry
        self._stream.set()

    def _update_odometry(self, encoders: tuple[int, int]) -> None:
        if self._encoders is not None:
            # i32 counters: take the short way round a wrap
            delta = [((new - old + 2**31) % 2**32) - 2**31 for new, old in zip(encoders, self._encoders)]
            travel = np.array(delta, dtype=float) * ENCODER_PULSE
            self._odometry = dead_reckon(self._odometry, travel[:1], travel[1:], self.drive.wheel_distance)
        self._encoders = encoders

    def _stopped_since_closing(self) -> bool:
        """The robot has acknowledged a STOP sent while closing and reports its wheels at zero."""
        with self._lock:
            telemetry, seq = self._telemetry, self._close_seq
        return (telemetry is not None and seq is not None and telemetry.ack_seq >= seq
                and telemetry.sensors.set_speed == (0, 0))

    def _why_silent(self) -> str:
        if self._refused_hello:
            return self._refused_hello
        with self._lock:
            rejected = dict(self._rejected_by)
        if rejected.get(proto.BAD_MAC):
            return "its datagrams fail the MAC: the agent has another key than --body-key"
        if self._host.session is None:
            return "no answer to HELLO (is swarmrt-agent running there, on that port, with this key?)"
        return "it answered HELLO but sent no telemetry after our commands"
