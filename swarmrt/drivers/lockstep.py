"""The lockstep driver: every robot, the radio and the world in one process, on a virtual clock.

Each tick k (time t = k / rate), in fixed phases as in ARGoS:

1. the world advances to t (moving under the commands of tick k-1);
2. packets due by tick k are delivered, with range and bearing measured from
   the poses at t;
3. every robot steps (inbox, sensors -> packet, command);
4. the link model schedules the new packets: one sent at t with latency L is
   due in the first tick strictly after t + L (a packet leaves at the end of its
   step, so it cannot make a tick that falls exactly at t + L); with L = 0 that
   is tick k + 1, one gossip hop per step;
5. the commands go to the world; swarm metrics are recorded.

With per-robot clocks (`run.clock_phase = "random"`, `run.clock_drift`; see
swarmrt.drivers.clocks) robot i steps at its own times T_i(k) = (k + phase_i) / rate
(drift aside), on a grid of G = world.physics_hz / rate points per period. Tick k then
covers the grid points kG .. kG + G - 1 in time order; at each point where a robot
steps, phases 1-5 run for the robots stepping there (in id order): the world advances
to that point, their packets due are delivered, they step, their packets are scheduled
for each receiver's first step strictly after arrival, their commands go to the world.
Swarm metrics and the frame are recorded at kG, as with aligned clocks. Aligned clocks
are the grid G = 1: the five phases above, bit for bit.

No randomness outside seeded generators, no wall clock in the loop: the same
seed gives the same run, bit for bit. `workers=W` steps the robots on W processes
(swarmrt.drivers.lockstep_workers) and gives that same run.
"""

from __future__ import annotations

import time as wallclock
from collections import defaultdict
from dataclasses import dataclass, field
from operator import itemgetter
from typing import Any

import numpy as np
from tqdm import tqdm

from swarmrt.config import Config, LinkConfig
from swarmrt.drivers.clocks import RobotClocks
from swarmrt.drivers.collector import fewer_collections
from swarmrt.drivers.lockstep_workers import RobotWorkers, StepResult, close_group, split_by_x, step_group
from swarmrt.link import LinkModel
from swarmrt.metrics import SwarmMetrics
from swarmrt.recorder import SCRIPT_ERROR, Frame, Packets, Recorder, run_summary
from swarmrt.runtime import Packet, RobotRuntime, Script
from swarmrt.seeding import generator
from swarmrt.worlds import World, make_world
from swarmrt.layout import initial_poses


@dataclass
class _Pending:
    """Deliveries scheduled for one grid point, as parallel index arrays."""

    senders: list[np.ndarray] = field(default_factory=list)
    receivers: list[np.ndarray] = field(default_factory=list)
    sent: list[float] = field(default_factory=list)
    arrivals: list[np.ndarray] = field(default_factory=list)
    packets: list[tuple[Packet | bytes | int, ...]] = field(default_factory=list)


class LockstepSim:
    """One run of a script on a swarm. `reset()` then `step()` until `done`, or just `run()`."""

    def __init__(self, script: Script, config: Config, recorder: Recorder | None = None, decode: bool = False,
                 workers: int = 1) -> None:
        """`decode`: every receiver decodes the bytes it hears, as a live robot does, instead of
        taking the packet its sender's out-queue built (slower; the same run bit for bit).
        `workers`: robots stepped on this many processes (1: in this one); the same run bit for
        bit. Call close() to end them when done (run() does not, so reset() can run again)."""
        if not 1 <= workers <= config.run.robots:
            raise ValueError(f"workers: between 1 and the {config.run.robots} robots, got {workers}")
        self.workers = workers
        self._robot_workers: RobotWorkers | None = None
        self.script = script
        self.decode = decode
        self.config = config
        self.recorder = recorder if recorder is not None else Recorder()
        self.dt = 1.0 / config.run.rate  # one control period (s)
        self.steps_total = max(1, round(config.run.duration * config.run.rate))
        self.swarm_metrics = SwarmMetrics(config)
        self.ids = list(range(config.run.robots))
        self.runtimes: list[RobotRuntime] = []  # in this process; empty with workers
        self.world: World | None = None
        self.reset()

    # -- Gymnasium-style contract ------------------------------------------

    def reset(self) -> None:
        """Fresh world and radio from the config's seed; the robots start over.

        The first reset loads the script into every robot (its init(robot) runs); a later one
        keeps the robots' script instances and calls their reset(robot), as ARGoS resets its
        controllers: the runtime's tables, queues and rng restart, the script resets its own globals.
        """
        config = self.config
        seed = config.run.seed
        poses = initial_poses(config, generator(seed, "layout"))
        self.world = make_world(config, poses, self.ids)
        self.link = LinkModel(config.link, len(self.ids), generator(seed, "link"))
        self.clocks = RobotClocks(config)
        if self.runtimes or self._robot_workers is not None:  # loaded by an earlier reset
            for runtime in self.runtimes:
                runtime.reset()
            if self._robot_workers is not None:
                self._robot_workers.reset()
        elif self.workers > 1:
            self._robot_workers = RobotWorkers(self.script, split_by_x(poses[:, 0], self.workers), len(self.ids),
                                               params=config.params, packet_bytes=config.link.packet_bytes, seed=seed,
                                               decode=self.decode, step_time_limit=config.run.step_time_limit)
        else:
            self.runtimes = [
                RobotRuntime(i, self.script, params=config.params, packet_bytes=config.link.packet_bytes, seed=seed,
                             step_time_limit=config.run.step_time_limit)
                for i in self.ids
            ]
        self.step_index = 0
        self.counters: defaultdict[str, int] = defaultdict(int)
        self._pending: defaultdict[int, _Pending] = defaultdict(_Pending)
        self._reported_failures: set[int] = set()
        self.wall_time = 0.0
        robots = np.arange(len(self.ids))
        self._next_k = np.zeros(len(self.ids), dtype=np.int64)  # each robot's next step number
        self._next_at = self.clocks.grid_index(robots, self._next_k)  # and its grid point
        # Aligned clocks: every robot takes its step k at grid point k, so who steps needs no search.
        self._all_step_together = self.clocks.grid == 1
        self._inbox_ordered_batches = _batches_in_inbox_order(config.link)  # asked of every batch: once
        self._robot_rows = robots.tolist()
        self._world_at = 0  # grid point the world has reached
        self._links: list[np.ndarray] = []  # deliveries since the last frame
        self._commands: dict[int, Any] = {}
        self._radio_mark = (0, 0)  # delivered, lost at the last metrics record
        self._unrecorded: tuple | None = None  # (frame, time, poses, counters) of a record point (_record_swarm)

    @property
    def time(self) -> float:
        return self.step_index / self.config.run.rate

    @property
    def done(self) -> bool:
        return self.step_index >= self.steps_total

    def step(self) -> None:
        """One control tick k: every grid point of [k / rate, (k + 1) / rate) where robots step (module docstring)."""
        self._tick()
        self._record_swarm()

    def _tick(self) -> None:
        """step() but for the swarm's last record, which may wait (_record_swarm)."""
        grid = self.clocks.grid
        start, end = self.step_index * grid, (self.step_index + 1) * grid
        point = start
        while point < end:
            self._step_point(point, record=point == start)
            if point + 1 == end:  # the tick's last grid point (with aligned clocks, its only one)
                break
            following = int(self._next_at.min())
            point = following if following > point else point + 1
        self.step_index += 1

    def _step_point(self, point: int, record: bool) -> None:
        """Phases 1-5 at one grid point for the robots stepping there; metrics and frame when `record`."""
        world = self.world
        if point > self._world_at:
            world.advance((point - self._world_at) / (self.config.run.rate * self.clocks.grid))
            self._world_at = point
        now = point / (self.config.run.rate * self.clocks.grid)
        poses = world.poses()
        due = self._due(point, poses)
        if self.recorder.sinks:  # only a sink draws them
            links = np.empty((len(due[0]), 2), dtype=np.int64)  # (sender, receiver) rows; np.column_stack costs twice this
            links[:, 0], links[:, 1] = due[1], due[0]
            self._links.append(links)
        stepping, steps, times = self._stepping(point)
        packets: dict[int, bytes | None] = {}
        commands = {}
        logged = []
        for time, (i, packet, command, failure, logs) in zip(times, self._step_robots(stepping, steps, times, due)):
            robot_id = self.ids[i]
            packets[i] = packet
            commands[robot_id] = command
            if failure is not None:
                self._report_failure(now, robot_id, failure)
            if logs:
                logged.append((time, robot_id, dict(logs)))
        if logged:  # one call for the point's robots, rows in id order
            self.recorder.metrics_batch(logged)
        self._schedule(now, packets, poses)
        world.apply(commands)
        self._commands.update(commands)
        if not record:
            return
        frame = None
        if self.recorder.sinks:
            links = np.concatenate(self._links) if len(self._links) > 1 else self._links[0]
            frame = Frame(self.step_index, now, self.ids, poses, links, dict(self._commands))
        self._links = []
        rate = self.config.run.rate
        delivered_before, lost_before = self._radio_mark
        radio = {
            "packets/delivered_per_s": (self.counters["delivered"] - delivered_before) * rate,
            "packets/dropped_per_s": (self.counters["lost"] - lost_before) * rate,
        }
        self._radio_mark = (self.counters["delivered"], self.counters["lost"])
        self._unrecorded = (frame, now, poses, radio | world.metrics())
        if self._robot_workers is None:
            self._record_swarm()

    def _stepping(self, point: int) -> tuple[list[int], list[int], list[float]]:
        """The robots stepping at grid point `point` (ascending), their step numbers and their
        clocks' readings; each one's next step moves on."""
        clocks = self.clocks
        if self._all_step_together:
            self._next_k += 1
            self._next_at += 1
            return self._robot_rows, [point] * len(self._robot_rows), [clocks.clock(0, point)] * len(self._robot_rows)
        rows = np.flatnonzero(self._next_at == point)
        stepping, steps = rows.tolist(), self._next_k[rows].tolist()
        self._next_k[rows] += 1
        self._next_at[rows] = clocks.grid_index(rows, self._next_k[rows])
        return stepping, steps, list(map(clocks.clock, stepping, steps))

    def _record_swarm(self) -> None:
        """The frame and swarm metrics of the last record point, if not yet recorded. With
        workers this waits until the next point's robots are stepping, so that the lockstep's
        own work overlaps theirs; the recorder sees the same calls in the same order."""
        if self._unrecorded is None:
            return
        frame, now, poses, counters = self._unrecorded
        self._unrecorded = None
        if frame is not None:
            self.recorder.frame(frame)
        swarm = self.swarm_metrics(poses)
        self.recorder.metrics(now, None, swarm | counters)

    def _report_failure(self, now: float, robot_id: int, failure: str) -> None:
        """Record a robot's script error, once."""
        if robot_id not in self._reported_failures:
            self._reported_failures.add(robot_id)
            self.recorder.event(now, robot_id, f"{SCRIPT_ERROR}\n{failure}")

    def run(self, progress: bool = True) -> dict[str, Any]:
        """Step to the end; returns the summary (also what `summary.json` holds)."""
        started = wallclock.perf_counter()
        with fewer_collections(), tqdm(total=self.steps_total, unit="step", delay=2.0, disable=not progress, leave=False) as bar:
            try:
                while not self.done:
                    self._tick()
                    bar.update()
            finally:
                self._record_swarm()
                self.wall_time += wallclock.perf_counter() - started
                failed = close_group(self.runtimes)
                if self._robot_workers is not None:
                    failed += self._robot_workers.finish()
                for i, failure in failed:  # a destroy(robot) that raised, said as a step's error is
                    self._report_failure(self.time, self.ids[i], failure)
                self.recorder.close()
        return self.summary()

    def close(self) -> None:
        """End the worker processes, if any; a sim with workers cannot step after it. Idempotent."""
        if self._robot_workers is not None:
            self._robot_workers.close()

    def robot_stats(self) -> list[dict[str, int]]:
        """Each robot's counters (RobotRuntime.counters), in id order, wherever the robots run."""
        if self._robot_workers is not None:
            return self._robot_workers.stats()
        return [runtime.counters() for runtime in self.runtimes]

    def summary(self) -> dict[str, Any]:
        robot_stats = defaultdict(int)
        for stats in self.robot_stats():
            for name, count in stats.items():
                robot_stats[name] += count
        _, lambda2 = self.recorder.series("lambda2")
        packets = Packets(
            sent=self.counters["sent"],
            delivered=self.counters["delivered"],
            in_flight=sum(len(r) for pending in self._pending.values() for r in pending.receivers),
            dropped_loss=self.counters["lost"],
            dropped_range=self.counters["out_of_range"],
        )
        rate = len(self.ids) * self.step_index / self.wall_time if self.wall_time else None
        return run_summary(robots=len(self.ids), seed=self.config.run.seed, steps=self.step_index, sim_time=self.time,
                           wall_time=self.wall_time, robot_steps_per_s=rate, packets=packets, robot_counts=robot_stats,
                           failed_robots=list(self._reported_failures), lambda2=lambda2)

    # -- radio ----------------------------------------------------------------

    def _step_robots(self, stepping: list[int], steps: list[int], times: list[float],
                     due: tuple[np.ndarray, ...]) -> list[StepResult]:
        """Phase 3: the robots stepping at this point (ascending), in this process or on the workers."""
        world = self.world
        sensors = [world.sensors(self.ids[i]) for i in stepping]
        if self._robot_workers is not None:
            self._robot_workers.send(stepping, steps, times, sensors, due)
            try:
                self._record_swarm()  # while they step
            finally:
                results = self._robot_workers.receive(stepping)  # the streams stay in step, come what may
            return results
        *columns, packets = due
        return step_group(self.runtimes, stepping, times, sensors, tuple(columns), packets)

    # -- radio ----------------------------------------------------------------

    def _schedule(self, now: float, packets: dict[int, bytes | None], poses: np.ndarray) -> None:
        """Each delivery of the packets sent at `now`, due at its receiver's first step strictly after arrival."""
        sender_list = [i for i, packet in packets.items() if packet is not None]
        if not sender_list:
            return
        senders = None if sender_list == self._robot_rows else np.array(sender_list, dtype=np.intp)  # None: every robot, in order
        self.counters["sent"] += len(sender_list)
        out = self.link.transmissions_unchecked(senders, poses[:, :2], now, by_receiver=self._inbox_ordered_batches)
        self.counters["lost"] += out.lost
        self.counters["out_of_range"] += out.out_of_range
        if self._robot_workers is not None:
            # Packets by name (sender, step); a worker holds each its robots hear (lockstep_workers).
            steps = self._next_k - 1 if senders is None else self._next_k[senders] - 1
            refs = self._robot_workers.sent(sender_list, steps.tolist(), [packets[i] for i in sender_list],
                                            np.bincount(out.slot, minlength=len(sender_list))).tolist()
        else:
            # Each sender's packet as its receivers decode it, built by its out-queue (no decoding
            # needed), or its bytes with `decode` (each receiver decodes them, as a live robot does).
            refs = [packets[i] if self.decode else self.runtimes[i].sent for i in sender_list]
        if out.receiver.size == 0:
            return
        for point, chosen in self.clocks.by_next_step(out.receiver, out.arrival):
            pending = self._pending[point]
            pending.senders.append(out.sender[chosen])
            pending.receivers.append(out.receiver[chosen])
            pending.arrivals.append(out.arrival[chosen])
            pending.sent.append(now)
            pending.packets.append(_picked(refs, out.slot[chosen].tolist()))

    def _due(self, point: int, poses: np.ndarray) -> tuple[np.ndarray, ...]:
        """Phase 2: what is delivered at grid point `point`, as columns sorted by receiver, then
        arrival: (receivers, senders, distances, azimuths, sent, arrivals, packets)."""
        pending = self._pending.pop(point, None)
        if pending is None:
            empty = np.empty(0, dtype=np.int64)
            nothing = np.empty(0)
            return empty, empty, nothing, nothing, nothing, nothing, np.empty(0, dtype=np.int64) if self._robot_workers else []
        batches = len(pending.senders)
        if batches == 1:  # usually (no per-robot delays): nothing to join
            senders, receivers, arrivals, packets = pending.senders[0], pending.receivers[0], pending.arrivals[0], pending.packets[0]
            sent = np.empty(len(receivers))  # one send time for all, in any order
            sent.fill(pending.sent[0])  # np.full's wrapper costs as much again
        else:
            senders = np.concatenate(pending.senders)
            receivers = np.concatenate(pending.receivers)
            arrivals = np.concatenate(pending.arrivals)
            packets = [p for chunk in pending.packets for p in chunk]
            sent = np.repeat(pending.sent, list(map(len, pending.senders)))
        distances, azimuths = self.link.measure_unchecked(senders, receivers, poses)
        self.counters["delivered"] += len(receivers)
        if batches > 1 or not self._inbox_ordered_batches:  # else the one batch came in inbox order
            order = _inbox_order(receivers, arrivals, in_arrival_order=self.config.link.jitter == 0)
            receivers, senders, distances, azimuths, arrivals = receivers[order], senders[order], distances[order], azimuths[order], arrivals[order]
            if batches > 1:
                sent = sent[order]
            packets = _picked(packets, order.tolist())
        if self._robot_workers:
            packets = np.asarray(packets, dtype=np.int64)
        return receivers, senders, distances, azimuths, sent, arrivals, packets


def _batches_in_inbox_order(link: LinkConfig) -> bool:
    """Whether _schedule asks for each packet batch's deliveries in inbox order (by receiver, then sender
    slot: transmissions' `by_receiver`), so that a grid point's one batch needs no sort: without jitter a
    receiver's deliveries of one batch arrive together, and without noise measure's draws add nothing,
    so its results do not depend on the deliveries' order."""
    return link.jitter == 0 and link.range_noise == 0 and link.bearing_noise == 0


def _inbox_order(receivers: np.ndarray, arrivals: np.ndarray, in_arrival_order: bool) -> np.ndarray:
    """The order that sorts deliveries by receiver, then arrival, ties as they come. When the
    deliveries of each receiver already come in arrival order (`in_arrival_order`), by receiver
    alone: without jitter a delivery arrives at send time + latency + its receiver's delay, and the
    deliveries due at one point are scheduled in send-time order (a stable sort costs half a lexsort)."""
    if in_arrival_order:
        return receivers.argsort(kind="stable")
    return np.lexsort((arrivals, receivers))


def _picked(items: list, indices: list[int]) -> tuple:
    """The items at `indices` (non-empty), in their order: itemgetter takes them for half of map's cost."""
    return itemgetter(*indices)(items) if len(indices) > 1 else (items[indices[0]],)
