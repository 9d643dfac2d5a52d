"""`swarmrt mocap`: motion capture as a live process, publishing each tracked robot's pose on the hub.

Every fresh pose of a mapped rigid body goes out at once on `pose/<id>` (x, y, yaw in
the arena frame, and its capture time on this machine's clock: the frame's timestamp
mapped by `swarmrt.mocap.capture.CaptureClock`, or the arrival time for a stream that
carries no timestamp, as blabbermouth's). A robot lost by the capture system, or without a fresh pose for the
staleness time, has its pose withdrawn (`wire.encode_pose_lost`): the hub then puts
it out of radio range instead of measuring from an old pose, and the robot's own
process gives its script no `pose`. A robot tracked again is published again.

The capture client runs in its own threads (`swarmrt.mocap.capture`); this process's
loop only reads the clock, so a stream that stops or a client that hangs cannot
freeze it: its bodies go stale and are withdrawn. Losses, recoveries, the stream
stopping and resuming are printed and counted, and so, once each, is a rigid body the
stream carries but `mocap.bodies` does not map (a misspelt name shows up there); the launcher reads the counters and
the tracked robots on `log/mocap`. At exit every tracked pose is withdrawn.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import Counter
from typing import Any, Callable

import zenoh

from swarmrt.drivers.live import wire
from swarmrt.drivers.live.process import said_as
from swarmrt.drivers.live.robot_process import REPORT_PERIOD
from swarmrt.drivers.live.security import check_login
from swarmrt.drivers.live.session import Keys, Tls, open_client
from swarmrt.mocap.capture import Capture, Observe, make_capture
from swarmrt.mocap.config import MocapConfig
from swarmrt.mocap.tracker import Change, Tracker

MOCAP = "mocap"
# The loop's period: how late past the staleness time a body is withdrawn, at most.
EXPIRE_PERIOD = 0.01

CaptureFactory = Callable[[MocapConfig, Observe, Callable[[str], None]], Capture]


class MocapProcess:
    def __init__(
        self,
        config: MocapConfig,
        hub: str,
        keys: Keys,
        credentials: tuple[str, str] | None = None,
        events_to: Any = sys.stderr,
        capture: CaptureFactory = make_capture,
        tls: Tls | None = None,
    ) -> None:
        check_login("mocap", None, credentials, tls)
        self.config = config
        self.keys = keys
        self.tracker = Tracker(config.bodies, config.staleness)
        self.counters: Counter[str] = Counter(stream_stops=0, capture_errors=0)
        self.events: list[str] = []
        self._hub, self._credentials, self._events_to, self._make_capture = hub, credentials, events_to, capture
        self._tls = tls  # the lab CA (and this client's certificate) for a tls/ hub
        self._lock = threading.Lock()  # the capture's threads observe, this loop expires
        self._poses: dict[int, zenoh.Publisher] = {}
        self._last_observation: float | None = None  # no stream to stop before its first frame
        self._stream_stopped = False
        self._last_error: str | None = None
        self._unmapped: set[str] = set()  # rigid bodies in the stream that mocap.bodies does not name, said once each

    def run(self, stop: threading.Event) -> dict[str, Any]:
        """Publish poses until `stop` is set; returns the final status."""
        with open_client(self._hub, self._credentials, self._tls, stop=stop, who=said_as("swarmrt mocap")) as session:
            self._poses = {robot: session.declare_publisher(self.keys.of("pose", robot)) for robot in self.config.bodies.values()}
            log = session.declare_publisher(self.keys.of("log", MOCAP))
            token = session.liveliness().declare_token(self.keys.of("alive", MOCAP))
            capture = self._make_capture(self.config, self._observe, self._error)
            capture.start()
            try:
                next_report = 0.0
                while not stop.wait(EXPIRE_PERIOD):
                    self._expire(time.time())
                    if time.monotonic() >= next_report:
                        log.put(wire.encode_report(wire.Report([], self.status(capture))))
                        next_report = time.monotonic() + REPORT_PERIOD
            finally:
                capture.close()
                with self._lock:
                    for robot in self.tracker.tracked:
                        self._poses[robot].put(wire.encode_pose_lost(time.time()))
                    self.tracker.last_seen.clear()
                status = self.status(capture)
                log.put(wire.encode_report(wire.Report([], status)))
                token.undeclare()
        return status

    def status(self, capture: Capture) -> dict[str, Any]:
        """Counters of the tracker, the capture client and this process, and the robots tracked now."""
        with self._lock:
            return {**self.tracker.counters, **capture.counters(), **self.counters, "tracked": self.tracker.tracked,
                    "stream_stopped": self._stream_stopped, "last_error": self._last_error}

    def _observe(self, name: str, pose: tuple[float, float, float] | None, captured: float) -> None:
        with self._lock:
            self._last_observation = captured
            if self._stream_stopped:
                self._stream_stopped = False
                self._event("capture stream resumed")
            change = self.tracker.observe(name, pose, captured)
            robot = self.config.bodies.get(name)
            if robot is None and name not in self._unmapped:
                self._unmapped.add(name)
                self._event(f"rigid body {name!r} is not in mocap.bodies: ignored (mapped: {', '.join(sorted(self.config.bodies))})")
            if pose is not None and robot is not None:
                self._poses[robot].put(wire.encode_pose(*pose, captured))
            if change is not None:
                self._report(change)

    def _expire(self, now: float) -> None:
        with self._lock:
            for change in self.tracker.expire(now):
                self._report(change)
            quiet = self._last_observation is not None and now - self._last_observation > self.config.staleness
            if quiet and not self._stream_stopped:
                self._stream_stopped = True
                self.counters["stream_stops"] += 1
                self._event(f"capture stream stopped: nothing for {self.config.staleness * 1000:.0f} ms")

    def _report(self, change: Change) -> None:
        if change.pose is None:
            self._poses[change.robot].put(wire.encode_pose_lost(change.time))
            self._event(f"robot {change.robot} ({change.name}) lost: {change.reason}; pose withdrawn")
        else:
            self._event(f"robot {change.robot} ({change.name}) tracked")

    def _error(self, reason: str) -> None:
        with self._lock:
            self.counters["capture_errors"] += 1
            self._last_error = reason
        self._event(reason)

    def _event(self, text: str) -> None:
        self.events.append(text)
        if self._events_to is not None:
            print(f"swarmrt mocap: {text}", file=self._events_to, flush=True)
