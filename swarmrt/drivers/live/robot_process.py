"""One robot as its own process: a `RobotRuntime` on a wall-clock ticker, a Zenoh client of the hub.

Step k runs at the run's start epoch + T(k), with T(k) = k / rate for aligned
clocks and (k + phase) / rate (drift aside) with `run.clock_phase = "random"`;
`robot.time` is k / rate, resp. (k + phase) / rate: the slots of the lockstep
driver, from the same `swarmrt.drivers.clocks.RobotClocks`. Each step takes the deliveries received since the last one
(`rx/<id>`) and the body's latest sensor reading, runs the runtime, then
publishes the packet (`tx/<id>`) and gives the command to the body.

The body (`swarmrt.bodies.Body`) is either simulated in the world process
(`WorldLink`: commands out on `cmd/<id>`, readings in on `sense/<id>`) or local
to this process, such as the bridge to a real Khepera IV; a local body's readings
are published on `sense/<id>` and its commands on `cmd/<id>`, as the world does
for a simulated one, so the hub and the viewers cannot tell them apart. A local
body (as the Khepera bridge) is given, before each step (`Body.set_pose`), its pose from `pose/<id>` (motion capture) while the robot is tracked, and
None while its pose is withdrawn or older than `POSE_MAX_AGE` (the motion-capture
process died without withdrawing it). The body
is told to stop however the process ends (the end of the run, a signal, an
error); a SIGKILL is left to the robot's own watchdog. A body's fault (`Body.fault`:
a real robot that stopped answering) is printed when it starts and ends, and its
reports carry it (`body_fault`), so the launcher can tell; the script steps on. A step that ends
after its successor's slot is a deadline miss; slots the robot fell behind on
are counted as misses and as skipped, never dropped silently. Metrics the script
logs and the robot's counters go to the launcher on `log/<id>`.

With a `sink` (a Rerun recording, `swarmrt robot --rerun`) the robot also logs
what only it knows: its script's metrics and its script error, at its slot times
(epoch + T(k), wall clock).
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections import Counter, deque
from typing import Any

import zenoh

from swarmrt.config import Config
from swarmrt.drivers.clocks import RobotClocks
from swarmrt.drivers.collector import fewer_collections
from swarmrt.drivers.live import wire
from swarmrt.drivers.live.process import check_same_run, said_as, sleep_until, StopWhenTold, wait_for_start
from swarmrt.drivers.live.security import check_login
from swarmrt.drivers.live.session import HUB, Keys, Tls, open_client
from swarmrt.recorder import SCRIPT_ERROR, Sink
from swarmrt.runtime import Delivery, RobotRuntime, Script
from swarmrt.bodies import Body
from swarmrt.commands import STOP, Command, Sensors

# Seconds between two reports to the launcher.
REPORT_PERIOD = 0.5
# Seconds a body has to report before the robot gives up (a real robot: telemetry flowing).
BODY_START_TIMEOUT = 5.0
# A pose from motion capture older than this (s, by this machine's clock) is no longer given to the script.
POSE_MAX_AGE = 1.0


class WorldLink:
    """The body of a robot simulated in the world process, reached through the hub (a `Body`)."""

    def __init__(self, session: zenoh.Session, keys: Keys, robot_id: int) -> None:
        self._cmd = session.declare_publisher(keys.of("cmd", robot_id))
        self._sense_subscriber = session.declare_subscriber(keys.of("sense", robot_id), self._on_sense)
        self._raw: bytes | None = None
        self._sensors: Sensors = {}
        self._counters: Counter[str] = Counter(sense_malformed=0)

    def start(self, timeout: float) -> None:
        """Nothing to wait for: the world publishes readings from before the start on."""

    def set_pose(self, pose: tuple[float, float, float] | None) -> None:
        """Nothing: the world process is where its bodies' poses come from."""

    def command(self, command: Command) -> None:
        self._cmd.put(wire.encode_command(command))

    def sensors(self) -> Sensors:
        raw, self._raw = self._raw, None
        if raw is not None:
            try:
                self._sensors = wire.decode_sensors(raw)
            except wire.BadPayload:
                self._counters["sense_malformed"] += 1
        return self._sensors

    def counters(self) -> dict[str, float]:
        return dict(self._counters)

    def fault(self) -> str | None:
        """None: the world process is watched by the launcher, not by its robots."""
        return None

    def close(self) -> None:
        """The world stops a robot whose commands stop; say it at once."""
        self._cmd.put(wire.encode_command(STOP))
        self._cmd.undeclare()
        self._sense_subscriber.undeclare()

    def _on_sense(self, sample: zenoh.Sample) -> None:
        self._raw = sample.payload.to_bytes()


class RobotProcess:
    def __init__(
        self,
        robot_id: int,
        script: Script,
        config: Config,
        hub: str,
        keys: Keys,
        credentials: tuple[str, str] | None = None,
        sink: Sink | None = None,
        body: Body | None = None,
        tls: Tls | None = None,
    ) -> None:
        """`sink` receives the script's metrics and error (wall-clock times); its owner closes it.

        `body` is a local body (not started; this process starts and closes it), or None for a
        body simulated in the world process.
        """
        if robot_id < 0:
            raise ValueError(f"robot_id must be >= 0, got {robot_id}")
        check_login("robot", robot_id, credentials, tls)
        self.id = robot_id
        self.config = config
        self.keys = keys
        self.clocks = RobotClocks(config)
        self.runtime = RobotRuntime(robot_id, script, params=config.params, packet_bytes=config.link.packet_bytes, seed=config.run.seed,
                                    step_time_limit=config.run.step_time_limit)
        self.counters: Counter[str] = Counter(steps=0, deadline_misses=0, slots_skipped=0, rx_malformed=0, pose_malformed=0,
                                              deliveries_lost=0)
        # Deliveries the hub sent this robot's id that it has received or counted as lost; None until the first batch.
        self._rx_accounted: int | None = None
        self.sink = sink
        self._hub = hub
        self._credentials = credentials
        self._tls = tls  # files of a tls/ hub link
        self._rx: deque[bytes] = deque()
        self._held: list[Delivery] = []
        self._local_body = body
        self.body: Body | None = None
        self._rows: list[tuple[float, dict[str, Any]]] = []
        self._pose: tuple[tuple[float, float, float], float] | None = None  # (pose, received) from pose/<id>
        self._epoch = 0.0
        self._body_fault: str | None = None  # the body's fault at the last step
        self._failure_time: float | None = None  # the run time of the step the script failed in
        self._hub_up: bool | None = None  # the hub's liveliness token, watched with a local body; None: not heard yet
        self._hub_said: bool | None = None  # what was last said about it
        self._session_id = ""

    def run(self, stop: threading.Event, start: dict[str, Any] | None = None) -> dict[str, Any]:
        """Step until `stop` is set or the run's duration is over; returns the final status.

        `start` is {"epoch": s, "duration": s or None}; None means ask the launcher (`start` key).
        """
        try:
            if self._local_body is not None:
                # The robot answers or the process ends with the reason now, whether or not a hub is up.
                self._local_body.start(BODY_START_TIMEOUT)
            with open_client(self._hub, self._credentials, self._tls, stop, who=said_as(f"swarmrt robot {self.id}")) as session:
                self._session_id = str(session.info.zid())
                self.body = self._local_body or WorldLink(session, self.keys, self.id)
                try:
                    status = self._run_with(session, stop, start)
                finally:
                    if self._local_body is None:
                        self.body.close()  # through this session, so before it closes
        finally:
            if self._local_body is not None:
                self._local_body.close()  # however the run ended, even before the session opened
        return status

    def _run_with(self, session: zenoh.Session, stop: threading.Event, start: dict[str, Any] | None) -> dict[str, Any]:
        assert self.body is not None
        if self._local_body is None:
            self.body.start(BODY_START_TIMEOUT)  # a local body has started already (run)
        told = StopWhenTold(session, self.keys, stop, said_as(f"swarmrt robot {self.id}"))
        rx = session.declare_subscriber(self.keys.of("rx", self.id), lambda s: self._rx.append(s.payload.to_bytes()))
        tx = session.declare_publisher(self.keys.of("tx", self.id))
        log = session.declare_publisher(self.keys.of("log", self.id))
        local = self._local_body_publishers(session)
        token = session.liveliness().declare_token(self.keys.of("alive", self.id))
        start = start or wait_for_start(session, self.keys, stop, who=said_as(f"swarmrt robot {self.id}"))
        if start is not None:
            told.follow(start)
            check_same_run(start, f"robot {self.id}", self.config, self.runtime.script.sha256 or None)
            with fewer_collections():
                self._tick(start, stop, tx, log, local)
        self.runtime.close()
        self.body.command(STOP)
        self._log_failure()
        status = self.status()
        log.put(wire.encode_report(wire.Report(self._take_rows(), status)))
        token.undeclare()
        for entity in (told, rx, tx, log, *local):
            entity.undeclare()
        return status

    def _local_body_publishers(self, session: zenoh.Session) -> tuple[Any, ...]:
        """(sense, cmd) publishers and the pose subscriber of a local body, which publishes what the world would; () otherwise."""
        if self._local_body is None:
            return ()
        poses = session.declare_subscriber(self.keys.of("pose", self.id), self._on_pose)
        hub = session.liveliness().declare_subscriber(self.keys.of("alive", HUB), self._on_hub, history=True)
        return (session.declare_publisher(self.keys.of("sense", self.id)), session.declare_publisher(self.keys.of("cmd", self.id)),
                poses, hub)

    def _on_hub(self, sample: zenoh.Sample) -> None:
        self._hub_up = sample.kind == zenoh.SampleKind.PUT

    def _on_pose(self, sample: zenoh.Sample) -> None:
        try:
            pose = wire.decode_pose_update(sample.payload.to_bytes())
        except wire.BadPayload:
            self.counters["pose_malformed"] += 1
            return
        self._pose = None if pose is None else (pose[:3], time.monotonic())

    def _give_pose(self) -> None:
        """Tell the local body where motion capture sees it now (None: not tracked, or no fresh pose)."""
        tracked = self._pose
        self.body.set_pose(tracked[0] if tracked is not None and time.monotonic() - tracked[1] <= POSE_MAX_AGE else None)

    def status(self) -> dict[str, Any]:
        """This robot's counters and runtime stats (what the launcher sums into the summary), and who it is (process, Zenoh session)."""
        body = self.body.counters() if self.body is not None else {}
        return {**self.counters, **body, **self.runtime.counters(), "time": self.runtime.time, "failure": self.runtime.failure,
                "failure_time": self._failure_time,
                "body_fault": self._body_fault, "pid": str(os.getpid()), "session": self._session_id}

    def _tick(self, start: dict[str, Any], stop: threading.Event, tx: zenoh.Publisher, log: zenoh.Publisher,
              local: tuple[Any, ...]) -> None:
        epoch, duration = start["epoch"], start.get("duration")
        self._epoch = epoch
        last_slot = math.inf if duration is None else round(duration * self.config.run.rate)
        # A robot joining a running swarm starts at its next slot.
        slot = self.clocks.next_step(self.id, time.time() - epoch) if time.time() > epoch else 0
        next_report = time.monotonic() + REPORT_PERIOD
        while slot < last_slot and not stop.is_set():
            sleep_until(epoch + self.slot_time(slot), stop)
            if stop.is_set():
                break
            self._step(self.clocks.clock(self.id, slot), tx, local)  # as lockstep: the same float times
            self.counters["steps"] += 1
            # Slots whose time has passed while this one ran.
            behind = self.clocks.next_step(self.id, time.time() - epoch) - 1 - slot
            if behind >= 1:
                self.counters["deadline_misses"] += behind
                self.counters["slots_skipped"] += behind - 1
            slot += max(behind, 1)
            if time.monotonic() >= next_report:
                log.put(wire.encode_report(wire.Report(self._take_rows(), self.status())))
                next_report = time.monotonic() + REPORT_PERIOD

    def slot_time(self, k: int) -> float:
        """Seconds after the run's epoch at which this robot takes step k (its lockstep step time)."""
        return self.clocks.step_time(self.id, k)

    def _step(self, now: float, tx: zenoh.Publisher, local: tuple[Any, ...]) -> None:
        assert self.body is not None
        if local:
            self._give_pose()
        sensors = self.body.sensors()
        packet, command = self.runtime.step(now, self._inbox(now), sensors)
        if packet is not None:
            tx.put(packet)
        if local and not self._hub_up:
            command = STOP  # no radio, no ground truth: a real robot does not drive blind
        self.body.command(command)
        if local:
            self._watch_hub(now)
            sense, cmd, *_ = local
            sense.put(wire.encode_map(sensors))
            cmd.put(wire.encode_command(command))
        logs = self.runtime.take_logs()
        if logs:
            self._rows.append((now, dict(logs)))
            if self.sink is not None:
                self.sink.metrics(self._epoch + now, self.id, dict(logs))
        self._log_failure()
        self._watch_body(now)

    def _watch_hub(self, now: float) -> None:
        """Say when the hub goes (the robot then holds still) and when it is back, or that it has not
        been heard of a second into the run (through a router whose hub is down)."""
        up = bool(self._hub_up)
        if self._hub_said is None:
            if self._hub_up is None and self.counters["steps"] < self.config.run.rate:
                return  # its token is on its way: held still meanwhile, nothing to say yet
            if up:
                self._hub_said = True  # heard at the start
                return
        if up == self._hub_said:
            return
        self._hub_said = up
        if not up:
            self.counters["hub_losses"] += 1
        text = "the hub is back" if up else "the hub is gone: the robot holds still until it is back"
        if self._hub_up is None:
            text = "no word from the hub: the robot holds still until it is heard"
        print(f"swarmrt robot {self.id}: {text}", file=sys.stderr, flush=True)
        if self.sink is not None:
            self.sink.event(self._epoch + now, self.id, text)

    def _watch_body(self, now: float) -> None:
        """Note the body's fault (a dead robot, a silent link) when it starts or ends; the report carries it."""
        assert self.body is not None
        fault = self.body.fault()
        if fault == self._body_fault or (fault is not None and self._body_fault is not None):
            self._body_fault = fault  # the same fault, its duration grown
            return
        self._body_fault = fault
        text = f"body fault: {fault}" if fault is not None else "body reporting again"
        print(f"swarmrt robot {self.id}: {text}", file=sys.stderr, flush=True)
        if self.sink is not None:
            self.sink.event(self._epoch + now, self.id, text)

    def _log_failure(self) -> None:
        """Say once, as it happens, that the script failed (in a step or in its destroy hook): on stderr and
        to the sink; its time goes into the status (`failure_time`), for the launcher's record."""
        if self.runtime.failure is None or self._failure_time is not None:
            return
        self._failure_time = self.runtime.time
        text = f"{SCRIPT_ERROR}\n{self.runtime.failure}"
        print(f"swarmrt robot {self.id}: [t={self._failure_time:.2f} s] {text}", file=sys.stderr, flush=True)
        if self.sink is not None:
            self.sink.event(self._epoch + self._failure_time, self.id, text)

    def _inbox(self, now: float) -> list[Delivery]:
        """Deliveries received since the last step, except those of packets sent at `now` or later.

        The hub can deliver a zero-latency packet of this very slot before this robot
        steps (it woke a little late); it is held to the next step, as the timing
        contract says (a packet sent in step k is processed in step k + 1 at the earliest).
        """
        received, self._held = self._held, []
        while self._rx:
            try:
                sent_before, deliveries = wire.decode_delivery_batch(self._rx.popleft(), self._epoch)
            except wire.BadPayload:
                self.counters["rx_malformed"] += 1
                continue
            # The hub counts what it sent: a batch that starts past what arrived means batches lost on the
            # way (Zenoh drops what a loaded machine cannot carry); one that starts before is a new hub. What
            # it sent before this process's first batch went to an earlier process of this id (a robot
            # restarted by hand), or was sent before this one subscribed: none of it is this process's loss.
            if self._rx_accounted is None:
                self._rx_accounted = sent_before
            if sent_before >= self._rx_accounted:
                self.counters["deliveries_lost"] += sent_before - self._rx_accounted
            self._rx_accounted = sent_before + len(deliveries)
            received.extend(deliveries)
        inbox = [delivery for delivery in received if delivery.sent_time < now]
        self._held = [delivery for delivery in received if delivery.sent_time >= now]
        return inbox

    def _take_rows(self) -> list[tuple[float, dict[str, Any]]]:
        rows, self._rows = self._rows, []
        return rows
