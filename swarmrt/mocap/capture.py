"""Capture clients: each turns a motion-capture stream into observations of named rigid bodies.

An observation is (rigid-body name, arena pose (x, y, yaw) or None when the system
says the body is not tracked, capture time on this machine's clock: the frame's own
capture timestamp mapped by `CaptureClock` where the stream has one, else the arrival
time). Clients run in their own threads and
never block their owner: a stream that stops simply yields nothing, and the owner's
`swarmrt.mocap.tracker.Tracker` declares its bodies stale. A body the system leaves
out of a frame is likewise only seen as stale.

- `NatNetCapture`: OptiTrack Motive through the `natnet` package (PyPI), unicast only.
- `PoseStreamCapture`: the UDP pose stream blabbermouth takes (`swarmrt.bodies.pose_stream`).
"""

from __future__ import annotations

import socket
import threading
import time
from collections import deque
from typing import Callable, Protocol

from swarmrt.bodies import pose_stream
from swarmrt.mocap.config import MocapConfig, NatNetSource, PoseStreamSource
from swarmrt.mocap.frame import ArenaFrame

Observe = Callable[[str, "tuple[float, float, float] | None", float], None]
# How often a client without its rigid-body list asks for it again (Motive may start after us).
MODELDEF_RETRY = 1.0
# Seconds of frames the capture clock's offset is the minimum over (it follows a slow drift of the two clocks).
CLOCK_WINDOW = 10.0


class Capture(Protocol):
    def start(self) -> None: ...

    def counters(self) -> dict[str, int]: ...

    def close(self) -> None: ...


class CaptureClock:
    """Maps a capture system's frame timestamps (s since it started) onto this machine's clock.

    offset = the least (arrival - timestamp) over the last `window` s of frames: the frame
    that came fastest bounds how early every other was captured, so a frame held up by the
    network or the OS keeps its true capture time instead of its late arrival. What every
    frame shares (Motive's processing, the shortest transport) cannot be seen from here and
    stays in the offset; capture times are therefore never later than arrivals. A timestamp
    going backwards (the capture system restarted) starts the window afresh.
    """

    def __init__(self, window: float = CLOCK_WINDOW) -> None:
        self.window = window
        self._offsets: deque[tuple[float, float]] = deque()  # (arrival, offset), offsets increasing
        self._last_timestamp = -float("inf")

    def capture_time(self, timestamp: float, arrived: float) -> float:
        """This machine's time (epoch s) at which the frame stamped `timestamp` was captured."""
        if timestamp < self._last_timestamp:
            self._offsets.clear()
        self._last_timestamp = timestamp
        offset = arrived - timestamp
        while self._offsets and self._offsets[-1][1] >= offset:
            self._offsets.pop()  # never the minimum again: a newer frame came at least as fast
        self._offsets.append((arrived, offset))
        while self._offsets[0][0] < arrived - self.window:
            self._offsets.popleft()
        return timestamp + self._offsets[0][1]


def make_capture(config: MocapConfig, observe: Observe, on_error: Callable[[str], None]) -> Capture:
    """The client of `config.source`, not started; `observe` gets every observation, `on_error` a reason to report."""
    frame = ArenaFrame(config.origin, config.yaw_offset)
    if isinstance(config.source, NatNetSource):
        return NatNetCapture(config.source, frame, observe, on_error)
    return PoseStreamCapture(config.source, frame, observe)


class _CaptureThread:
    """What both clients share: `_run` in a daemon thread from `start()` until `close()`, and their counters."""

    def __init__(self, thread_name: str, counters: dict[str, int], join_timeout: float) -> None:
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, name=thread_name, daemon=True)
        self._counters = counters
        self._join_timeout = join_timeout  # how long close() waits for `_run` to see it

    def start(self) -> None:
        self._thread.start()

    def counters(self) -> dict[str, int]:
        return dict(self._counters)

    def close(self) -> None:
        self._closed.set()
        self._thread.join(self._join_timeout)

    def _run(self) -> None:
        raise NotImplementedError


class NatNetCapture(_CaptureThread):
    """A NatNet unicast client (the `natnet` package) in its own threads, reconnecting until closed."""

    def __init__(self, source: NatNetSource, frame: ArenaFrame, observe: Observe, on_error: Callable[[str], None]) -> None:
        self.source, self.frame, self._observe, self._on_error = source, frame, observe, on_error
        self._names: dict[int, str] = {}
        self._clock = CaptureClock()
        counters = {"frames": 0, "connects": 0, "connect_timeouts": 0, "connect_errors": 0, "receive_errors": 0,
                    "unnamed_bodies": 0}
        super().__init__("natnet-client", counters, join_timeout=source.connect_timeout + 2)

    def _run(self) -> None:
        while not self._closed.is_set():
            client = _unicast_client(self.source)
            client.on_data_description_received_event.handlers.append(self._on_descriptions)
            client.on_data_frame_received_event.handlers.append(self._on_frame)
            try:
                client.connect(timeout=self.source.connect_timeout)  # bounded: raises TimeoutError
            except TimeoutError:
                self._counters["connect_timeouts"] += 1
                self._on_error(f"no answer from NatNet server {self.source.server}:{self.source.command_port} "
                               f"within {self.source.connect_timeout:g} s")
                continue
            except Exception as error:  # OSError, or natnet's own: 0.3 fails on a frame that comes before the server's info
                client.shutdown()
                self._counters["connect_errors"] += 1
                self._on_error(f"NatNet client: {type(error).__name__}: {error}; connecting again")
                self._closed.wait(MODELDEF_RETRY)
                continue
            self._counters["connects"] += 1
            client.run_async()
            # Frames of bodies without a name are useless: ask for the rigid-body list until it comes.
            client.request_modeldef()
            while not self._closed.wait(MODELDEF_RETRY) and _receiving(client):
                if not self._names:
                    client.request_modeldef()
            if not self._closed.is_set():
                self._counters["receive_errors"] += 1
                self._on_error("NatNet client: its receiving thread failed on a packet; connecting again")
            client.shutdown()

    def _on_descriptions(self, descriptions) -> None:
        self._names = {body.id_num: body.name for body in descriptions.rigid_bodies}

    def _on_frame(self, frame) -> None:
        captured = self._clock.capture_time(frame.suffix.timestamp, time.time())
        self._counters["frames"] += 1
        for body in frame.rigid_bodies:
            name = self._names.get(body.id_num)
            if name is None:
                self._counters["unnamed_bodies"] += 1
                continue
            pose = None
            if body.tracking_valid:
                try:
                    pose = self.frame.rigid_body(body.pos, body.rot, self.source.up_axis)
                except ValueError:
                    pose = None  # a zero quaternion: no orientation, treat as untracked
            self._observe(name, pose, captured)


def _receiving(client) -> bool:
    """Are both of natnet's receiving threads alive? An exception on a packet ends one silently."""
    threads = (client._NatNetClient__command_thread, client._NatNetClient__data_thread)  # natnet 0.3's own
    return all(thread is not None and thread.is_alive() for thread in threads)


def _unicast_client(source: NatNetSource):
    """A `natnet.NatNetClient` in unicast mode whose every socket is bound to `source.local`.

    In unicast mode Motive sends frames to the address of the client's command socket
    (the one that sends connect and keep-alive requests), which natnet binds to the local
    address; natnet 0.3.0 also opens a data socket it does not need then and binds it to
    all interfaces. The subclass binds that one to the local address too.
    """
    from natnet import NatNetClient  # imported here: only a NatNet source needs it

    class UnicastClient(NatNetClient):
        def _NatNetClient__create_data_socket(self, port: int) -> socket.socket:  # natnet's private hook
            data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            data.bind((source.local, 0))
            data.settimeout(0.0)
            return data

    return UnicastClient(server_ip_address=source.server, local_ip_address=source.local,
                         command_port=source.command_port, use_multicast=False)


class PoseStreamCapture(_CaptureThread):
    """Receives blabbermouth pose-stream datagrams on `source.listen` in a thread."""

    def __init__(self, source: PoseStreamSource, frame: ArenaFrame, observe: Observe) -> None:
        host, port = pose_stream.parse_address(source.listen, "listen")
        self.frame, self._observe = frame, observe
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._socket.bind((host, port))
        self._socket.settimeout(0.2)
        super().__init__("pose-stream", {"frames": 0, "frames_malformed": 0}, join_timeout=2.0)

    @property
    def address(self) -> tuple[str, int]:
        return self._socket.getsockname()

    def close(self) -> None:
        super().close()
        self._socket.close()

    def _run(self) -> None:
        for frame in pose_stream.receive(self._socket, self._closed):
            arrived = time.time()
            if frame is None:
                self._counters["frames_malformed"] += 1
                continue
            self._counters["frames"] += 1
            for body in frame.bodies:
                self._observe(body.name, self.frame.planar(body.x, body.y, body.yaw), arrived)
