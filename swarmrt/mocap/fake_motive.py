"""`swarmrt fake-mocap`: a NatNet server emulator (a stand-in for OptiTrack Motive) on loopback, unicast.

It answers the NatNet handshake on its command port (connect, model definitions with
its rigid-body list, command strings) and streams frames at 120 Hz to every client
that connected or sent a keep-alive lately, to the address the request came from:
NatNet's unicast mode. It never joins or sends to a multicast group.

Each rigid body moves along a `Motion`: a scripted path, or the true pose a robot
emulator streams (`swarmrt fake-khepera --truth-to`, blabbermouth's UDP pose format,
read by `TruthListener`). Faults, for tests and trials: a body goes untracked (sent
with its tracking-valid flag off, or left out of frames as some clients see it) and
comes back; the whole stream stops and resumes.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

from swarmrt.bodies import pose_stream
from swarmrt.mocap import natnet_wire as wire
from swarmrt.mocap.frame import capture_position, quaternion_of_yaw

FRAME_RATE = 120.0
LOOPBACK = "127.0.0.1"
# A unicast client that sent nothing (connect or keep-alive) for this long gets no more frames.
CLIENT_TIMEOUT = 5.0
BODY_HEIGHT = 0.05  # m: where the markers of a Khepera IV sit above the floor

# A body's arena-plane pose (x, y, yaw) at wall time t, or None when there is none to give.
Motion = Callable[[float], "tuple[float, float, float] | None"]


def circle(center: tuple[float, float], radius: float, period: float, phase: float = 0.0) -> Motion:
    """Counter-clockwise around `center`, one lap per `period` s, heading along the path."""
    def pose_at(t: float) -> tuple[float, float, float]:
        angle = phase + 2 * math.pi * t / period
        return center[0] + radius * math.cos(angle), center[1] + radius * math.sin(angle), angle + math.pi / 2

    return pose_at


def still(x: float, y: float, yaw: float = 0.0) -> Motion:
    return lambda t: (x, y, yaw)


class TruthListener:
    """The latest true pose of each body from a UDP pose stream on 127.0.0.1:port (0: a free port)."""

    def __init__(self, port: int = 0) -> None:
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._socket.bind((LOOPBACK, port))
        self._socket.settimeout(0.2)
        self.address = self._socket.getsockname()
        self.poses: dict[str, tuple[float, float, float]] = {}
        self.malformed = 0
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._receive, name="truth-listener", daemon=True)
        self._thread.start()

    def motion(self, name: str) -> Motion:
        """The motion of body `name`: its latest true pose (None until the first one arrives)."""
        return lambda t: self.poses.get(name)

    def _receive(self) -> None:
        for frame in pose_stream.receive(self._socket, self._closed):
            if frame is None:
                self.malformed += 1
                continue
            for body in frame.bodies:
                self.poses[body.name] = (body.x, body.y, body.yaw)

    def close(self) -> None:
        self._closed.set()
        self._thread.join(2)
        self._socket.close()


@dataclass
class _Body:
    body_id: int
    name: str
    motion: Motion
    untracked_until: float = -math.inf


@dataclass
class Counters:
    frames: int = 0
    requests: int = 0
    malformed: int = 0
    clients: int = 0


@dataclass
class FakeMotive:
    """The emulator; `start()` opens 127.0.0.1:`port` (0: a free one) and streams until `close()`.

    `up_axis` is the capture frame it streams in ("y" as Motive's default); `omit_untracked`
    leaves untracked bodies out of frames instead of flagging them; `frame_first` answers the
    first connect request with a frame before the server's info (Motive streaming to an address
    it already knows, faster than its reply).
    """

    bodies: dict[str, Motion]
    port: int = 0
    up_axis: str = "y"
    rate: float = FRAME_RATE
    omit_untracked: bool = False
    frame_first: bool = False
    counters: Counters = field(default_factory=Counters)
    on_frame: Callable[[int, float], None] | None = None  # (frame number, send time): for latency measurements

    def __post_init__(self) -> None:
        self._bodies = [_Body(i + 1, name, motion) for i, (name, motion) in enumerate(self.bodies.items())]
        self._clients: dict[tuple[str, int], float] = {}
        self._lock = threading.Lock()
        self._streaming = threading.Event()
        self._streaming.set()
        self._closed = threading.Event()
        self._socket: socket.socket | None = None
        self._threads: list[threading.Thread] = []
        self._started = time.monotonic()

    @property
    def address(self) -> tuple[str, int]:
        assert self._socket is not None, "start() first"
        return self._socket.getsockname()

    def start(self) -> "FakeMotive":
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._socket.bind((LOOPBACK, self.port))
        self._socket.settimeout(0.2)
        for target, name in ((self._serve_requests, "natnet-commands"), (self._stream, "natnet-frames")):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    # -- faults ---------------------------------------------------------------------

    def untrack(self, name: str, duration: float) -> None:
        """Body `name` is not tracked for the next `duration` s."""
        [body] = [b for b in self._bodies if b.name == name]
        body.untracked_until = time.monotonic() + duration

    def stop_stream(self) -> None:
        """No more frames (the command port still answers), as when Motive's streaming is switched off."""
        self._streaming.clear()

    def resume_stream(self) -> None:
        self._streaming.set()

    def close(self) -> None:
        self._closed.set()
        for thread in self._threads:
            thread.join(2)
        if self._socket is not None:
            self._socket.close()

    def __enter__(self) -> "FakeMotive":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- NatNet -----------------------------------------------------------------------

    def _serve_requests(self) -> None:
        assert self._socket is not None
        while not self._closed.is_set():
            try:
                data, client = self._socket.recvfrom(65536)
            except socket.timeout:
                continue
            except OSError:
                return
            request = wire.request_of(data)
            if request is None:
                self.counters.malformed += 1
                continue
            self.counters.requests += 1
            message_id, _ = request
            reply = None
            if message_id == wire.NAT_CONNECT:
                reply = wire.server_info()
                if self.frame_first:
                    self.frame_first = False
                    self._send(wire.frame_of_data(0, [], time.monotonic() - self._started, 0), client)
            elif message_id == wire.NAT_REQUEST_MODELDEF:
                reply = wire.model_definitions({b.body_id: b.name for b in self._bodies})
            elif message_id == wire.NAT_REQUEST:
                reply = wire.response()
            elif message_id == wire.NAT_DISCONNECT:
                with self._lock:
                    self._clients.pop(client, None)
                continue
            elif message_id != wire.NAT_KEEPALIVE:
                reply = wire.message(wire.NAT_UNRECOGNIZED_REQUEST, b"")
            with self._lock:
                self._clients[client] = time.monotonic()
                self.counters.clients = len(self._clients)
            if reply is not None:
                self._send(reply, client)

    def _stream(self) -> None:
        period = 1.0 / self.rate
        next_frame = time.monotonic()
        number = 0
        while not self._closed.is_set():
            next_frame += period
            delay = next_frame - time.monotonic()
            if delay > 0:
                self._closed.wait(delay)
            else:
                next_frame = time.monotonic()  # fell behind (a loaded machine): no burst to catch up
            if not self._streaming.is_set():
                continue
            number += 1
            now = time.monotonic()
            sent = time.time()
            samples = [s for s in (self._sample(body, sent, now) for body in self._bodies) if s is not None]
            stamp = round((now - self._started) * wire.CLOCK_HZ)
            data = wire.frame_of_data(number, samples, now - self._started, stamp)
            with self._lock:
                self._clients = {c: heard for c, heard in self._clients.items() if now - heard < CLIENT_TIMEOUT}
                clients = list(self._clients)
            for client in clients:
                self._send(data, client)
            self.counters.frames += 1
            if self.on_frame is not None:
                self.on_frame(number, sent)

    def _sample(self, body: _Body, wall: float, now: float) -> wire.RigidBodySample | None:
        pose = body.motion(wall)
        tracked = pose is not None and now >= body.untracked_until
        if not tracked:
            if self.omit_untracked:
                return None
            return wire.RigidBodySample(body.body_id, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), tracked=False)
        x, y, yaw = pose
        position = capture_position(x, y, self.up_axis, BODY_HEIGHT)
        return wire.RigidBodySample(body.body_id, position, quaternion_of_yaw(yaw, self.up_axis))

    def _send(self, data: bytes, client: tuple[str, int]) -> None:
        assert self._socket is not None
        try:
            self._socket.sendto(data, client)
        except OSError:
            pass  # a client that went away; it times out of the list
