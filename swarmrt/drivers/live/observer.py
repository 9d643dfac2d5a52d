"""The live run's ground truth: every robot's pose as published on the hub, observed at every control slot.

Whoever publishes `pose/<id>` (the world process for simulated robots, motion capture
for real ones), the observer sees it, so real, simulated and mixed swarms are measured
and recorded one way: at each slot k (epoch + k / rate) it takes the latest pose of
every robot whose pose is known (a withdrawn pose is not), computes the swarm metrics
(`swarmrt.metrics.SwarmMetrics`: true lambda2, minimum distance, ...) over them, and
logs the slot's `Frame` (poses, the commands in force from `cmd/<id>`, and the links the hub
reported on `hub/links` since the previous slot) to its
sink. `robots_observed` says over how many robots a row was computed.
The launcher runs one in its own process.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import zenoh

from swarmrt.commands import Command
from swarmrt.config import Config
from swarmrt.drivers.live import wire
from swarmrt.drivers.live.process import sleep_until
from swarmrt.drivers.live.session import Keys, robot_id_of
from swarmrt.metrics import SwarmMetrics
from swarmrt.recorder import Frame, Sink



class Observer:
    def __init__(self, config: Config, keys: Keys, sink: Sink | None = None) -> None:
        self.config = config
        self.keys = keys
        self.sink = sink
        self.rows: list[tuple[float, dict[str, Any]]] = []  # (run time, swarm metrics), appended per slot
        self.malformed = 0
        self._poses: dict[int, tuple[float, float, float]] = {}
        self._commands: dict[int, Command] = {}
        self._lock = threading.Lock()
        self._metrics: SwarmMetrics | None = None
        self._metrics_ids: list[int] = []
        self._links: set[tuple[int, int]] = set()  # deliveries the hub reported since the last slot

    def listen(self, session: zenoh.Session) -> None:
        """Subscribe to every pose, and with a sink to every command and the hub's links (for as long
        as the session lives): only a recording's frames show those, and a hundred robots send a
        thousand commands a second."""
        session.declare_subscriber(self.keys.of("pose"), self._on_pose)
        if self.sink is not None:
            session.declare_subscriber(self.keys.of("cmd"), self._on_command)
            session.declare_subscriber(self.keys.links, self._on_links)

    def poses(self) -> dict[int, tuple[float, float, float]]:
        """The latest known pose of each robot (withdrawn ones left out)."""
        with self._lock:
            return dict(self._poses)

    def run(self, epoch: float, duration: float, stop: threading.Event) -> None:
        """Observe slots 0 .. duration * rate - 1 (or until `stop`), every one: a slot this thread is late
        for (a loaded machine) is observed as soon as it can be, from the poses known then."""
        period = 1.0 / self.config.run.rate
        slots = round(duration * self.config.run.rate)
        slot = 0  # from the first slot even when this thread starts late: every slot gets its row
        while slot < slots and not stop.is_set():
            sleep_until(epoch + slot * period, stop)
            if stop.is_set():
                break
            self.observe(slot, epoch)
            slot += 1

    def observe(self, slot: int, epoch: float) -> None:
        """One slot's row and frame, from the poses known now."""
        with self._lock:
            ids = sorted(self._poses)
            poses = np.array([self._poses[robot] for robot in ids], dtype=float).reshape(-1, 3)
            commands = {robot: self._commands[robot] for robot in ids if robot in self._commands}
            known = set(ids)
            links = sorted(pair for pair in self._links if pair[0] in known and pair[1] in known)
            self._links = set()
        now = slot / self.config.run.rate
        values: dict[str, Any] = {"robots_observed": len(ids)}
        if len(ids) >= 2:
            if ids != self._metrics_ids:  # a robot lost or back: speeds restart from this slot
                self._metrics, self._metrics_ids = SwarmMetrics(self.config), ids
            values |= self._metrics(poses)
        self.rows.append((now, values))
        if self.sink is not None and ids:
            slot_time = epoch + now
            self.sink.frame(Frame(slot, slot_time, ids, poses, np.array(links, dtype=np.int64).reshape(-1, 2), commands))
            self.sink.metrics(slot_time, None, values)

    def _on_pose(self, sample: zenoh.Sample) -> None:
        robot = robot_id_of(sample.key_expr)
        try:
            pose = wire.decode_pose_update(sample.payload.to_bytes())
        except wire.BadPayload:
            self.malformed += 1
            return
        if robot is None or robot >= self.config.run.robots:
            self.malformed += 1
            return
        with self._lock:
            if pose is None:
                self._poses.pop(robot, None)
            else:
                self._poses[robot] = pose[:3]

    def _on_links(self, sample: zenoh.Sample) -> None:
        try:
            pairs = wire.decode_links(sample.payload.to_bytes())
        except wire.BadPayload:
            self.malformed += 1
            return
        with self._lock:
            self._links.update(pairs)

    def _on_command(self, sample: zenoh.Sample) -> None:
        robot = robot_id_of(sample.key_expr)
        try:
            command = wire.decode_command(sample.payload.to_bytes())
        except wire.BadPayload:
            self.malformed += 1
            return
        if robot is not None:
            with self._lock:
                self._commands[robot] = command
