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
seed gives the same run, bit for bit.
"""

from __future__ import annotations

import time as wallclock
from collections import defaultdict
from dataclasses import dataclass, field
from itertools import repeat
from typing import Any

import numpy as np
from tqdm import tqdm

from swarmrt.config import Config
from swarmrt.drivers.clocks import RobotClocks
from swarmrt.drivers.collector import fewer_collections
from swarmrt.link import LinkModel
from swarmrt.metrics import SwarmMetrics
from swarmrt.recorder import Frame, Packets, Recorder, run_summary
from swarmrt.runtime import Delivery, Packet, RobotRuntime, Script
from swarmrt.seeding import generator
from swarmrt.worlds import World, make_world
from swarmrt.layout import initial_poses

_new_tuple = tuple.__new__  # a named tuple from a tuple of exactly its fields

@dataclass
class _Pending:
    """Deliveries scheduled for one grid point, as parallel index arrays."""

    senders: list[np.ndarray] = field(default_factory=list)
    receivers: list[np.ndarray] = field(default_factory=list)
    sent: list[float] = field(default_factory=list)
    arrivals: list[np.ndarray] = field(default_factory=list)
    packets: list[list[Packet | bytes]] = field(default_factory=list)


class LockstepSim:
    """One run of a script on a swarm. `reset()` then `step()` until `done`, or just `run()`."""

    def __init__(self, script: Script, config: Config, recorder: Recorder | None = None, decode: bool = False) -> None:
        """`decode`: every receiver decodes the bytes it hears, as a live robot does, instead of
        taking the packet its sender's out-queue built (slower; the same run bit for bit)."""
        self.script = script
        self.decode = decode
        self.config = config
        self.recorder = recorder if recorder is not None else Recorder()
        self.dt = 1.0 / config.run.rate  # one control period (s)
        self.steps_total = max(1, round(config.run.duration * config.run.rate))
        self.swarm_metrics = SwarmMetrics(config)
        self.ids = list(range(config.run.robots))
        self.runtimes: list[RobotRuntime] = []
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
        if self.runtimes:
            for runtime in self.runtimes:
                runtime.reset()
        else:
            self.runtimes = [
                RobotRuntime(i, self.script, params=config.params, packet_bytes=config.link.packet_bytes, seed=seed)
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
        self._world_at = 0  # grid point the world has reached
        self._links: list[np.ndarray] = []  # deliveries since the last frame
        self._commands: dict[int, Any] = {}
        self._radio_mark = (0, 0)  # delivered, lost at the last metrics record

    @property
    def time(self) -> float:
        return self.step_index / self.config.run.rate

    @property
    def done(self) -> bool:
        return self.step_index >= self.steps_total

    def step(self) -> None:
        """One control tick k: every grid point of [k / rate, (k + 1) / rate) where robots step (module docstring)."""
        grid = self.clocks.grid
        start, end = self.step_index * grid, (self.step_index + 1) * grid
        point = start
        while point < end:
            self._step_point(point, record=point == start)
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
        inboxes, links = self._deliver(point, poses)
        self._links.append(links)
        stepping = np.flatnonzero(self._next_at == point)
        packets: dict[int, bytes | None] = {}
        commands = {}
        clock = self.clocks.clock
        for i, k in zip(stepping.tolist(), self._next_k[stepping].tolist()):
            runtime = self.runtimes[i]
            packet, command = runtime.step(clock(i, k), inboxes[i], world.sensors(runtime.id))
            packets[i] = packet
            commands[runtime.id] = command
            if runtime.failure is not None and runtime.id not in self._reported_failures:
                self._reported_failures.add(runtime.id)
                self.recorder.event(now, runtime.id, f"script error, robot stopped:\n{runtime.failure}")
            logs = runtime.take_logs()
            if logs:
                self.recorder.metrics(runtime.time, runtime.id, dict(logs))
        self._next_k[stepping] += 1
        self._next_at[stepping] = self.clocks.grid_index(stepping, self._next_k[stepping])
        self._schedule(now, packets, poses)
        world.apply(commands)
        self._commands.update(commands)
        if not record:
            return
        if self.recorder.sinks:
            links = np.concatenate(self._links) if len(self._links) > 1 else links
            self.recorder.frame(Frame(self.step_index, now, self.ids, poses, links, dict(self._commands)))
        self._links = []
        rate = self.config.run.rate
        delivered_before, lost_before = self._radio_mark
        radio = {
            "packets/delivered_per_s": (self.counters["delivered"] - delivered_before) * rate,
            "packets/dropped_per_s": (self.counters["lost"] - lost_before) * rate,
        }
        self._radio_mark = (self.counters["delivered"], self.counters["lost"])
        self.recorder.metrics(now, None, self.swarm_metrics(poses) | radio | world.metrics())

    def run(self, progress: bool = True) -> dict[str, Any]:
        """Step to the end; returns the summary (also what `summary.json` holds)."""
        started = wallclock.perf_counter()
        with fewer_collections(), tqdm(total=self.steps_total, unit="step", delay=2.0, disable=not progress, leave=False) as bar:
            try:
                while not self.done:
                    self.step()
                    bar.update()
            finally:
                self.wall_time += wallclock.perf_counter() - started
                for runtime in self.runtimes:
                    runtime.close()
                self.recorder.close()
        return self.summary()

    def summary(self) -> dict[str, Any]:
        robot_stats = defaultdict(int)
        for runtime in self.runtimes:
            for name, count in runtime.stats.items():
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

    def _schedule(self, now: float, packets: dict[int, bytes | None], poses: np.ndarray) -> None:
        """Each delivery of the packets sent at `now`, due at its receiver's first step strictly after arrival."""
        senders = np.array([i for i, packet in packets.items() if packet is not None], dtype=np.int64)
        if senders.size == 0:
            return
        self.counters["sent"] += senders.size
        # Each sender's packet as its receivers decode it, built by its out-queue (no decoding
        # needed), or its bytes with `decode` (each receiver decodes them, as a live robot does).
        decoded = [packets[i] if self.decode else self.runtimes[i].sent for i in senders.tolist()]
        out = self.link.transmissions(senders, poses[:, :2], now)
        self.counters["lost"] += out.lost
        self.counters["out_of_range"] += out.out_of_range
        if out.receiver.size == 0:
            return
        _, due = self.clocks.next_steps(out.receiver, out.arrival)
        first, last = int(due.min()), int(due.max())
        # Usually every delivery is due at one grid point (no jitter or per-robot delay): no masks then.
        for point in [first] if first == last else np.unique(due).tolist():
            chosen = slice(None) if first == last else due == point
            pending = self._pending[point]
            pending.senders.append(out.sender[chosen])
            pending.receivers.append(out.receiver[chosen])
            pending.arrivals.append(out.arrival[chosen])
            pending.sent.append(now)
            pending.packets.append(list(map(decoded.__getitem__, out.slot[chosen].tolist())))

    def _deliver(self, point: int, poses: np.ndarray) -> tuple[list[list[Delivery]], np.ndarray]:
        """Each robot's inbox at grid point `point`, and the (sender, receiver) pairs delivered."""
        pending = self._pending.pop(point, None)
        if pending is None:
            return [[] for _ in self.ids], np.empty((0, 2), dtype=np.int64)
        senders = np.concatenate(pending.senders)
        receivers = np.concatenate(pending.receivers)
        arrivals = np.concatenate(pending.arrivals)
        sent = np.concatenate([np.full(len(s), t) for s, t in zip(pending.senders, pending.sent)])
        packets = [p for chunk in pending.packets for p in chunk]
        distances, azimuths = self.link.measure(senders, receivers, poses)
        order = np.lexsort((arrivals, receivers))  # each inbox in arrival order
        # Python scalars once for all (tolist), the deliveries built at C level, then each
        # receiver's run of them (sorted by receiver) is its inbox.
        fields = zip(
            senders[order].tolist(), distances[order].tolist(), azimuths[order].tolist(),
            sent[order].tolist(), arrivals[order].tolist(), map(packets.__getitem__, order.tolist()),
        )
        deliveries = list(map(_new_tuple, repeat(Delivery), fields))
        ends = np.cumsum(np.bincount(receivers, minlength=len(self.ids))).tolist()
        inboxes = [deliveries[begin:end] for begin, end in zip([0, *ends], ends)]
        self.counters["delivered"] += len(order)
        return inboxes, np.column_stack((senders, receivers))
