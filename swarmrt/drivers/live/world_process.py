"""The world as its own process: bodies in real time, driven by the robots' latest commands.

Tick k runs just before the robots' step k (epoch + k / rate - lead), so a robot
stepping at slot k senses the world of tick k. Each tick applies the latest
command of every robot (a robot silent for `command_timeout` is stopped: its
process died or hangs), advances the world by the wall time since the previous
tick, and publishes every pose (`pose/<id>`) and sensor reading (`sense/<id>`).
Before the start it publishes the initial poses, so the hub knows where robots
are from their first packet on. The world's own counters (`World.metrics()`,
e.g. pymunk's collisions) go to the launcher on `log/world`, and with a `sink`
(`swarmrt world --rerun`) into the recording, stamped with the tick's slot time
(epoch + k / rate). The swarm's ground truth (true lambda2, the recorded poses)
is not the world's job: the run's observer (`swarmrt.drivers.live.observer`)
computes it from every `pose/<id>`, whoever publishes it.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter, deque
from typing import Any

import zenoh

from swarmrt.config import Config
from swarmrt.drivers.live import wire
from swarmrt.drivers.live.process import check_same_run, said_as, sleep_until, StopWhenTold, wait_for_start
from swarmrt.drivers.live.robot_process import REPORT_PERIOD
from swarmrt.drivers.live.security import check_login
from swarmrt.drivers.live.session import Keys, Tls, open_client, robot_id_of
from swarmrt.recorder import Sink
from swarmrt.seeding import generator
from swarmrt.commands import STOP, Command
from swarmrt.worlds import make_world
from swarmrt.layout import initial_poses

WORLD = "world"


class WorldProcess:
    def __init__(
        self,
        config: Config,
        hub: str,
        keys: Keys,
        command_timeout: float = 0.5,
        credentials: tuple[str, str] | None = None,
        sink: Sink | None = None,
        ids: list[int] | None = None,
        tls: Tls | None = None,
    ) -> None:
        """`sink` receives every tick's world counters (wall-clock times); its owner closes it.

        `ids` are the robots this world simulates (default all of the run's); each starts at its
        pose of the run's layout. Commands of other robots (real ones, whose bridges publish
        `cmd/<id>` too) are not this world's and are ignored.
        """
        if command_timeout <= 0:
            raise ValueError(f"command_timeout must be > 0 s, got {command_timeout}")
        check_login("world", None, credentials, tls)
        self.config = config
        self.keys = keys
        self.period = 1.0 / config.run.rate
        self.lead = min(0.02, self.period / 4)
        self.command_timeout = command_timeout
        self.ids = list(range(config.run.robots)) if ids is None else list(ids)
        if not self.ids or not set(self.ids) <= set(range(config.run.robots)):
            raise ValueError(f"ids must be a non-empty subset of the run's robots 0..{config.run.robots - 1}, got {self.ids}")
        layout = initial_poses(config, generator(config.run.seed, "layout"))
        self.world = make_world(config, layout[self.ids], self.ids)
        self.counters: Counter[str] = Counter(ticks=0, commands_malformed=0, robots_timed_out=0)
        self.sink = sink
        self._hub = hub
        self._credentials = credentials
        self._tls = tls  # files of a tls/ hub link
        self._commands: deque[tuple[str, bytes, float]] = deque()
        self._last_heard: dict[int, float] = {}
        self._stopped: set[int] = set()
        self._rows: list[tuple[float, dict[str, Any]]] = []
        self._simulated = set(self.ids)

    def run(self, stop: threading.Event, start: dict[str, Any] | None = None) -> dict[str, Any]:
        """Run until `stop` or the end of the run's duration; returns the final counters."""
        with open_client(self._hub, self._credentials, self._tls, stop, who=said_as("swarmrt world")) as session:
            told = StopWhenTold(session, self.keys, stop, said_as("swarmrt world"))
            commands = session.declare_subscriber(self.keys.of("cmd"), self._on_command)
            token = session.liveliness().declare_token(self.keys.of("alive", WORLD))
            log = session.declare_publisher(self.keys.of("log", WORLD))
            self._publish(session)
            if start is None:
                start = self._announce_until_start(session, stop)
            if start is not None:
                told.follow(start)
                check_same_run(start, "the world", self.config)
                self._tick(session, log, start, stop)
            status = dict(self.counters)
            log.put(wire.encode_report(wire.Report(self._take_rows(), status)))
            token.undeclare()
            for entity in (told, commands, log):
                entity.undeclare()
        return status

    def _announce_until_start(self, session: zenoh.Session, stop: threading.Event) -> dict[str, Any] | None:
        """Keep publishing the initial poses (for a hub started later) while waiting for the start."""
        announcing = threading.Event()

        def announce() -> None:
            while not announcing.wait(0.1):
                self._publish(session)

        thread = threading.Thread(target=announce, daemon=True)
        thread.start()
        try:
            return wait_for_start(session, self.keys, stop, who=said_as("swarmrt world"))
        finally:
            announcing.set()
            thread.join()

    def _on_command(self, sample: zenoh.Sample) -> None:
        self._commands.append((str(sample.key_expr), sample.payload.to_bytes(), time.monotonic()))

    def _tick(self, session: zenoh.Session, log: zenoh.Publisher, start: dict[str, Any], stop: threading.Event) -> None:
        epoch, duration = start["epoch"], start.get("duration")
        last_tick = math.inf if duration is None else round(duration * self.config.run.rate)
        tick = max(0, math.ceil((time.time() - epoch) / self.period))
        previous = None
        next_report = time.monotonic() + REPORT_PERIOD
        while tick < last_tick and not stop.is_set():
            sleep_until(epoch + tick * self.period - self.lead, stop)
            if stop.is_set():
                break
            now = time.monotonic()
            latest = self._latest_commands(now)
            self.world.apply(latest)
            if previous is not None:
                self.world.advance(now - previous)
            previous = now
            self._publish(session)
            metrics = self.world.metrics()
            if metrics:
                self._rows.append((tick / self.config.run.rate, metrics))
                if self.sink is not None:
                    self.sink.metrics(epoch + tick * self.period, None, metrics)
            self.counters["ticks"] += 1
            tick = max(tick + 1, math.ceil((time.time() + self.lead - epoch) / self.period))
            if now >= next_report:
                log.put(wire.encode_report(wire.Report(self._take_rows(), dict(self.counters))))
                next_report = now + REPORT_PERIOD

    def _latest_commands(self, now: float) -> dict[int, Command]:
        """The newest command of each robot heard since the last tick, and STOP for robots gone silent."""
        latest: dict[int, Command] = {}
        while self._commands:
            key, payload, heard = self._commands.popleft()
            robot = robot_id_of(key)
            try:
                command = wire.decode_command(payload)
            except wire.BadPayload:
                self.counters["commands_malformed"] += 1
                continue
            if robot is None:
                self.counters["commands_malformed"] += 1
                continue
            if robot not in self._simulated:
                continue
            latest[robot] = command
            self._last_heard[robot] = heard
            self._stopped.discard(robot)
        for robot, heard in self._last_heard.items():
            if robot not in self._stopped and now - heard > self.command_timeout:
                latest[robot] = STOP
                self._stopped.add(robot)
                self.counters["robots_timed_out"] += 1
        return latest

    def _publish(self, session: zenoh.Session) -> None:
        stamp = time.time()
        for robot, (x, y, theta) in zip(self.ids, self.world.poses().tolist()):
            session.put(self.keys.of("pose", robot), wire.encode_pose(x, y, theta, stamp))
            session.put(self.keys.of("sense", robot), wire.encode_map(self.world.sensors(robot)))

    def _take_rows(self) -> list[tuple[float, dict[str, Any]]]:
        rows, self._rows = self._rows, []
        return rows
