"""The Khepera IV agent's UDP protocol (agent/PROTOCOL.md): codec and session rules.

Pure standard library, so the bridge (host side), the robot emulator (robot side)
and the tests share one implementation of the bytes and of the rules that decide
which datagram may drive a robot. agent/PROTOCOL.md is the specification; this
module and agent/khepera/protocol.c implement it and are tested against the same
example datagrams (agent/examples.json).

Every decoder raises `ProtocolError` (with a `reason`) for anything it refuses, so a
caller counts `error.reason` and drops the datagram.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import os
import secrets
import stat
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Union

MAGIC = b"K4"
VERSION = 1
KEY_LEN = 32  # bytes of the per-robot HMAC-SHA256 key
MAC_LEN = 16  # HMAC-SHA256 truncated to its first 16 bytes
DEFAULT_PORT = 4950

# libkhepera's units (KH4_SPEED_TO_MM_S, KH4_PULSE_TO_MM) and the agent's clamp.
SPEED_UNIT_MM_S = 0.6781  # mm/s per motor speed unit
PULSE_MM = 0.006781  # mm of wheel travel per encoder pulse
MAX_SPEED_UNITS = 1200  # the agent clamps |speed| to this (813.7 mm/s)
LED_MAX = 63  # 6-bit RGB channels
US_MASK_ALL = 0x1F  # bit 0 left, 1 front-left, 2 front, 3 front-right, 4 right
US_NOTHING = 1000  # cm: no object in 25..250 cm
US_NEAR = 0  # cm: an object closer than 25 cm
US_DISABLED = 2000  # cm: the sensor is switched off by the mask


class MsgType(enum.IntEnum):
    """The type byte (offset 3) of every datagram."""

    HELLO = 1
    COMMAND = 2
    TELEMETRY = 3


class Flags(enum.IntFlag):
    """Telemetry flags (offset 32)."""

    WATCHDOG_TRIPPED = 0x01  # the wheels were stopped because the owner went silent
    OWNED = 0x02  # a host owns the robot (its commands drive the wheels)
    OWNED_BY_OTHER = 0x04  # hello reply only: the robot is owned by a host other than host_id
    HELLO_REPLY = 0x08  # this datagram answers a HELLO (ack_seq is the HELLO's seq)
    IO_ERROR = 0x10  # a robot I/O call failed; the wheels are stopped
    MOTORS_IDLE = 0x20  # the motor controller is in idle mode (wheels not driven)


# Reasons a datagram is refused; the first six are the agent's telemetry counters.
MALFORMED = "malformed"  # size, magic, version, type, reserved bytes or a zero id
BAD_MAC = "bad_mac"
WRONG_SESSION = "wrong_session"
REPLAYED = "replayed"  # sequence number not above the last accepted one
NOT_OWNER = "not_owner"
RATE_LIMITED = "rate_limited"  # a HELLO too soon after the last HELLO reply
OTHER_HOST = "other_host"  # host side: telemetry addressed to another host
NO_SESSION = "no_session"  # host side: stream telemetry before any hello reply

HELLO_REPLY_INTERVAL_S = 0.020  # the agent answers at most one HELLO per 20 ms

_HEADER = struct.Struct("<2sBB")
_HELLO = struct.Struct("<2sBBQI")
_COMMAND = struct.Struct("<2sBBQQIii9BBH")
_TELEMETRY = struct.Struct("<2sBBQQIIIHBBiihhhh12H5hhhH8I")
_BODIES = {MsgType.HELLO: _HELLO, MsgType.COMMAND: _COMMAND, MsgType.TELEMETRY: _TELEMETRY}
SIZES = {kind: body.size + MAC_LEN for kind, body in _BODIES.items()}  # 32, 60, 140


class ProtocolError(ValueError):
    """A datagram refused by the codec or the session rules; `reason` names the counter."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class Hello:
    """Host -> robot: asks for the current session nonce (answered by a HELLO_REPLY telemetry)."""

    host_id: int  # u64, random per host process, never 0
    seq: int  # u32, from the host's one increasing counter (shared with its commands)


@dataclass(frozen=True, slots=True)
class Command:
    """Host -> robot: wheel speeds, LEDs and ultrasound mask, valid only in the agent's session."""

    host_id: int  # u64
    session: int  # u64, the agent's current session nonce (from a HELLO_REPLY)
    seq: int  # u32, strictly increasing
    left_um_s: int  # i32, left wheel speed in micrometres per second (0.001 mm/s)
    right_um_s: int  # i32
    leds: tuple[int, ...] = (0,) * 9  # left R G B, right R G B, back R G B; 0..63
    us_mask: int = 0  # ultrasound sensors on (US_MASK_ALL bits)


@dataclass(frozen=True, slots=True)
class Sensors:
    """What the robot measured, in libkhepera's raw units and order (PROTOCOL.md, "TELEMETRY")."""

    us_mask: int = 0  # u8, ultrasound sensors switched on
    battery_pct: int = 0  # u8, remaining capacity %
    encoders: tuple[int, int] = (0, 0)  # i32 pulses (PULSE_MM each), left, right
    speed: tuple[int, int] = (0, 0)  # i16 measured speed units (SPEED_UNIT_MM_S each)
    set_speed: tuple[int, int] = (0, 0)  # i16 speed units the agent last set on the motors
    ir: tuple[int, ...] = (0,) * 8  # u16 0..1023: back-left, left, front-left, front,
    #                                 front-right, right, back-right, back
    ground: tuple[int, ...] = (0,) * 4  # u16 0..1023: left, front-left, front-right, right
    ultrasound: tuple[int, ...] = (US_DISABLED,) * 5  # i16 cm: left, front-left, front, front-right, right
    battery_current_ma: int = 0  # i16 mA, negative when discharging
    battery_temp_cc: int = 0  # i16 hundredths of a degree Celsius
    battery_mv: int = 0  # u16 mV


@dataclass(frozen=True, slots=True)
class Counters:
    """The agent's counters since boot (u32 each)."""

    malformed: int = 0
    bad_mac: int = 0
    wrong_session: int = 0
    replayed: int = 0
    not_owner: int = 0
    rate_limited: int = 0
    accepted: int = 0  # commands accepted
    watchdog_trips: int = 0


@dataclass(frozen=True, slots=True)
class Telemetry:
    """Robot -> host, at the telemetry rate to the owner (or former owner), and as a HELLO reply."""

    host_id: int  # u64, the host this is for (owner, former owner or HELLO sender), 0 = none
    session: int  # u64, the agent's current session nonce
    seq: int  # u32, telemetry counter since boot, strictly increasing
    ack_seq: int  # u32, last accepted command seq (a HELLO_REPLY: the HELLO's seq)
    clock_ms: int  # u32, robot monotonic clock, ms since the agent started (wraps)
    flags: Flags
    sensors: Sensors
    counters: Counters


Message = Union[Hello, Command, Telemetry]


def _mac(key: bytes, body: bytes) -> bytes:
    return hmac.new(key, body, hashlib.sha256).digest()[:MAC_LEN]


def _check_key(key: bytes) -> None:
    if len(key) != KEY_LEN:
        raise ValueError(f"key must be {KEY_LEN} bytes, got {len(key)}")


def _sign(key: bytes, body: bytes) -> bytes:
    _check_key(key)
    return body + _mac(key, body)


def _verified_body(data: bytes, key: bytes, kind: MsgType) -> tuple:
    """The unpacked fields of a datagram of `kind`, after every check the protocol makes."""
    _check_key(key)
    if len(data) < _HEADER.size:
        raise ProtocolError(MALFORMED, f"{len(data)} bytes, shorter than the header")
    magic, version, type_byte = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError(MALFORMED, f"magic {magic!r}")
    if version != VERSION:
        raise ProtocolError(MALFORMED, f"version {version}, expected {VERSION}")
    if type_byte != kind:
        raise ProtocolError(MALFORMED, f"type {type_byte}, expected {int(kind)}")
    if len(data) != SIZES[kind]:
        raise ProtocolError(MALFORMED, f"{len(data)} bytes, a {kind.name} has {SIZES[kind]}")
    body, tag = data[:-MAC_LEN], data[-MAC_LEN:]
    if not hmac.compare_digest(_mac(key, body), tag):
        raise ProtocolError(BAD_MAC)
    return _BODIES[kind].unpack(body)


def message_type(data: bytes) -> MsgType:
    """The type of a datagram from its header, before any other check (raises ProtocolError)."""
    if len(data) < _HEADER.size or data[:2] != MAGIC or data[2] != VERSION:
        raise ProtocolError(MALFORMED, "not a version-1 agent datagram")
    try:
        return MsgType(data[3])
    except ValueError:
        raise ProtocolError(MALFORMED, f"unknown type {data[3]}") from None


def encode_hello(msg: Hello, key: bytes) -> bytes:
    """The 32-byte HELLO datagram."""
    return _sign(key, _HELLO.pack(MAGIC, VERSION, MsgType.HELLO, msg.host_id, msg.seq))


def decode_hello(data: bytes, key: bytes) -> Hello:
    """A HELLO datagram's fields (raises ProtocolError)."""
    _, _, _, host_id, seq = _verified_body(data, key, MsgType.HELLO)
    if host_id == 0:
        raise ProtocolError(MALFORMED, "host_id 0")
    return Hello(host_id, seq)


def encode_command(msg: Command, key: bytes) -> bytes:
    """The 60-byte COMMAND datagram."""
    if len(msg.leds) != 9:
        raise ValueError(f"leds needs 9 values, got {len(msg.leds)}")
    body = _COMMAND.pack(
        MAGIC, VERSION, MsgType.COMMAND, msg.host_id, msg.session, msg.seq,
        msg.left_um_s, msg.right_um_s, *msg.leds, msg.us_mask, 0,
    )
    return _sign(key, body)


def decode_command(data: bytes, key: bytes) -> Command:
    """A COMMAND datagram's fields (raises ProtocolError)."""
    values = _verified_body(data, key, MsgType.COMMAND)
    host_id, session, seq, left, right = values[3:8]
    leds, us_mask, reserved = values[8:17], values[17], values[18]
    if host_id == 0 or reserved != 0 or us_mask & ~US_MASK_ALL or max(leds) > LED_MAX:
        raise ProtocolError(MALFORMED, "zero host_id, reserved bits set or a value out of range")
    return Command(host_id, session, seq, left, right, tuple(leds), us_mask)


def encode_telemetry(msg: Telemetry, key: bytes) -> bytes:
    """The 140-byte TELEMETRY datagram."""
    s, c = msg.sensors, msg.counters
    if len(s.ir) != 8 or len(s.ground) != 4 or len(s.ultrasound) != 5:
        raise ValueError("telemetry needs 8 ir, 4 ground and 5 ultrasound values")
    body = _TELEMETRY.pack(
        MAGIC, VERSION, MsgType.TELEMETRY, msg.host_id, msg.session, msg.seq, msg.ack_seq,
        msg.clock_ms, int(msg.flags), s.us_mask, s.battery_pct, *s.encoders, *s.speed,
        *s.set_speed, *s.ir, *s.ground, *s.ultrasound, s.battery_current_ma,
        s.battery_temp_cc, s.battery_mv,
        c.malformed, c.bad_mac, c.wrong_session, c.replayed, c.not_owner, c.rate_limited,
        c.accepted, c.watchdog_trips,
    )
    return _sign(key, body)


def decode_telemetry(data: bytes, key: bytes) -> Telemetry:
    """A TELEMETRY datagram's fields (raises ProtocolError)."""
    v = _verified_body(data, key, MsgType.TELEMETRY)
    host_id, session, seq, ack_seq, clock_ms, flags, us_mask, battery_pct = v[3:11]
    sensors = Sensors(
        us_mask=us_mask,
        battery_pct=battery_pct,
        encoders=(v[11], v[12]),
        speed=(v[13], v[14]),
        set_speed=(v[15], v[16]),
        ir=tuple(v[17:25]),
        ground=tuple(v[25:29]),
        ultrasound=tuple(v[29:34]),
        battery_current_ma=v[34],
        battery_temp_cc=v[35],
        battery_mv=v[36],
    )
    return Telemetry(host_id, session, seq, ack_seq, clock_ms, Flags(flags), sensors, Counters(*v[37:45]))


_DECODERS: dict[MsgType, Callable[[bytes, bytes], Message]] = {
    MsgType.HELLO: decode_hello,
    MsgType.COMMAND: decode_command,
    MsgType.TELEMETRY: decode_telemetry,
}


def decode(data: bytes, key: bytes) -> Message:
    """Any datagram, by its type byte (raises ProtocolError)."""
    return _DECODERS[message_type(data)](data, key)


# --- units -------------------------------------------------------------------------------


def mm_s_to_um_s(speed_mm_s: float) -> int:
    """A wheel speed in mm/s as the COMMAND's integer micrometres per second."""
    um_s = round(speed_mm_s * 1000)
    if not -(2**31) <= um_s < 2**31:
        raise ValueError(f"wheel speed {speed_mm_s} mm/s does not fit the protocol")
    return um_s


def speed_units_to_um_s(units: int) -> int:
    """The COMMAND speed that makes the agent set exactly `units` motor speed units."""
    return round(units * SPEED_UNIT_MM_S * 1000)


def um_s_to_speed_units(um_s: int) -> int:
    """What the agent sets on a motor for a commanded speed: nearest unit (halves away from
    zero), clamped to +-MAX_SPEED_UNITS. Integer arithmetic, identical to the C agent."""
    magnitude = (2 * abs(um_s) * 10 + 6781) // (2 * 6781)
    return min(magnitude, MAX_SPEED_UNITS) * (1 if um_s >= 0 else -1)


# --- keys --------------------------------------------------------------------------------


def parse_key(text: str) -> bytes:
    """A key file's text (64 hex digits, surrounding whitespace allowed) as its 32 bytes."""
    digits = text.strip()
    if len(digits) != 2 * KEY_LEN:
        raise ValueError(f"a key is {2 * KEY_LEN} hex digits, got {len(digits)} characters")
    try:
        return bytes.fromhex(digits)
    except ValueError:
        raise ValueError("a key is hex digits only") from None


def load_key(path: str | Path) -> bytes:
    """The key in a key file, refused as the agent refuses it (agent/khepera/keyfile.c).

    Raises ValueError naming the file if it is not a regular file, if group or others may
    access it (the fix is `chmod 600 FILE`), or if it is not a key; OSError if it cannot be
    opened.
    """
    # O_NONBLOCK: a FIFO is refused below instead of blocking the open; fstat of the open
    # file, so the file checked is the file read.
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise ValueError(f"{path}: not a regular file")
        if mode & 0o077:
            access = f"mode {stat.S_IMODE(mode):04o}"
            raise ValueError(f"{path}: group or others may access it ({access}); run chmod 600 {path}")
        with os.fdopen(fd, "rb", closefd=False) as file:
            data = file.read()
    finally:
        os.close(fd)
    try:
        return parse_key(data.decode("ascii"))
    except (ValueError, UnicodeDecodeError) as error:
        raise ValueError(f"{path}: {error}") from None


def new_key() -> bytes:
    """A fresh random key."""
    return secrets.token_bytes(KEY_LEN)


def _random_u64() -> int:
    return secrets.randbits(64) or 1  # 0 means "none" on the wire


# --- session rules -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Accepted:
    """The datagram was a valid command from the owner: drive the wheels with it."""

    command: Command


@dataclass(frozen=True, slots=True)
class HelloReply:
    """The datagram was a valid HELLO: send `AgentSession.telemetry(..., hello=this)` to its sender."""

    hello: Hello


@dataclass(frozen=True, slots=True)
class Rejected:
    """The datagram was refused and counted under `reason`; nothing moves."""

    reason: str


AgentEvent = Union[Accepted, HelloReply, Rejected]


@dataclass
class AgentSession:
    """The robot side's rules (PROTOCOL.md, "Sessions"): who may drive, and when the wheels stop.

    `now` is a monotonic time in seconds (any unit works if `watchdog_s` and
    `hello_interval_s` use it too). The agent starts a new random session nonce at
    boot and whenever its owner is released; a command must carry the current nonce and a
    sequence number above the last accepted one, and the first valid command of a session
    makes its sender the owner until it has been silent for `watchdog_s`.
    """

    key: bytes
    watchdog_s: float = 0.3
    nonce: Callable[[], int] = _random_u64
    hello_interval_s: float = HELLO_REPLY_INTERVAL_S
    session: int = field(init=False)
    owner: int = field(init=False, default=0)  # host_id of the owner, 0 = none
    peer: int = field(init=False, default=0)  # owner or former owner, whom the stream is for
    ack_seq: int = field(init=False, default=0)
    watchdog_tripped: bool = field(init=False, default=False)
    _last_command: float = field(init=False, default=0.0)
    _last_hello_reply: float = field(init=False, default=float("-inf"))
    _telemetry_seq: int = field(init=False, default=0)
    _counts: dict[str, int] = field(init=False)

    def __post_init__(self) -> None:
        _check_key(self.key)
        self.session = self.nonce()
        self._counts = dict.fromkeys(Counters.__dataclass_fields__, 0)

    def handle(self, data: bytes, now: float) -> AgentEvent:
        """Decide on one received datagram; refusals are counted."""
        try:
            msg = decode(data, self.key)
        except ProtocolError as error:
            return self._reject(error.reason)
        if isinstance(msg, Hello):
            if now - self._last_hello_reply < self.hello_interval_s:
                return self._reject(RATE_LIMITED)
            self._last_hello_reply = now
            return HelloReply(msg)
        if not isinstance(msg, Command):  # a telemetry datagram sent to the robot
            return self._reject(MALFORMED)
        if msg.session != self.session:
            return self._reject(WRONG_SESSION)
        if self.owner not in (0, msg.host_id):
            return self._reject(NOT_OWNER)
        if msg.seq <= self.ack_seq:
            return self._reject(REPLAYED)
        self.owner = self.peer = msg.host_id
        self.ack_seq = msg.seq
        self.watchdog_tripped = False
        self._last_command = now
        self._counts["accepted"] += 1
        return Accepted(msg)

    def expire(self, now: float) -> bool:
        """Release a silent owner; True exactly when the caller must stop the wheels now."""
        if self.owner == 0 or now - self._last_command < self.watchdog_s:
            return False
        self.release(tripped=True)
        return True

    def release(self, tripped: bool = False) -> None:
        """Drop the owner and start a new session (every old command becomes stale)."""
        self.owner = 0
        self.ack_seq = 0
        self.session = self.nonce()
        if tripped:
            self.watchdog_tripped = True
            self._counts["watchdog_trips"] += 1

    def deadline(self) -> float | None:
        """When the watchdog trips if no command comes (None without an owner)."""
        return self._last_command + self.watchdog_s if self.owner else None

    def counters(self) -> Counters:
        """The counters as the telemetry reports them."""
        return Counters(**self._counts)

    def telemetry(
        self, clock_ms: int, sensors: Sensors, hello: Hello | None = None, extra: Flags = Flags(0)
    ) -> Telemetry:
        """The next telemetry datagram's fields: the stream (for `peer`) or a reply to `hello`."""
        self._telemetry_seq += 1
        flags = extra
        if self.owner:
            flags |= Flags.OWNED
        if self.watchdog_tripped:
            flags |= Flags.WATCHDOG_TRIPPED
        if hello is None:
            host_id, ack = self.peer, self.ack_seq
        else:
            host_id, ack = hello.host_id, hello.seq
            flags |= Flags.HELLO_REPLY
            if self.owner not in (0, hello.host_id):
                flags |= Flags.OWNED_BY_OTHER
        return Telemetry(
            host_id, self.session, self._telemetry_seq, ack, clock_ms & 0xFFFFFFFF,
            flags, sensors, self.counters(),
        )

    def _reject(self, reason: str) -> Rejected:
        self._counts[reason] += 1
        return Rejected(reason)


@dataclass
class HostSession:
    """The host side's rules: one increasing sequence counter, sessions learnt from HELLO replies.

    A HELLO reply is adopted only if it answers this host's latest HELLO (ack_seq at least
    that HELLO's seq), so a replayed old reply cannot hand the host an old session. Stream
    telemetry must carry a telemetry seq above the last accepted; one with another session
    is still accepted (it shows the robot stopped by its watchdog) and leaves the host
    without a session (`session is None`): send `hello()` again before commanding.
    """

    key: bytes
    host_id: int = field(default_factory=_random_u64)
    session: int | None = field(init=False, default=None)
    seq: int = field(init=False, default=0)  # last sequence number sent
    _last_hello_seq: int = field(init=False, default=0)
    _telemetry_floor: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        _check_key(self.key)
        if not 0 < self.host_id < 2**64:
            raise ValueError("host_id must be a non-zero u64")

    def hello(self) -> Hello:
        """The next HELLO to send (ask for the session)."""
        self._last_hello_seq = self._next_seq()
        return Hello(self.host_id, self._last_hello_seq)

    def command(
        self, left_um_s: int, right_um_s: int, leds: tuple[int, ...] = (0,) * 9, us_mask: int = 0
    ) -> Command:
        """The next COMMAND to send (raises RuntimeError before a session is known)."""
        if self.session is None:
            raise RuntimeError("no session yet: send hello() and wait for its reply")
        return Command(self.host_id, self.session, self._next_seq(), left_um_s, right_um_s, leds, us_mask)

    def accept(self, data: bytes) -> Telemetry:
        """A received telemetry datagram, checked against the rules (raises ProtocolError)."""
        t = decode_telemetry(data, self.key)
        if t.host_id != self.host_id:
            raise ProtocolError(OTHER_HOST)
        if Flags.HELLO_REPLY in t.flags:
            if not self._last_hello_seq <= t.ack_seq <= self.seq:
                raise ProtocolError(REPLAYED, "a reply to an older HELLO")
            self.session = t.session
            self._telemetry_floor = t.seq
            self._last_hello_seq = self.seq + 1  # one reply per HELLO; a replay of it is stale now
            return t
        if self.session is None:
            raise ProtocolError(NO_SESSION)
        if t.seq <= self._telemetry_floor:
            raise ProtocolError(REPLAYED)
        self._telemetry_floor = t.seq
        if t.session != self.session:
            self.session = None  # the agent released this host (watchdog) or restarted: hello() again
        return t

    def _next_seq(self) -> int:
        if self.seq >= 2**32 - 1:
            raise RuntimeError("sequence numbers exhausted: start a new HostSession")
        self.seq += 1
        return self.seq
