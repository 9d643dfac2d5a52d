"""The hub: the swarm's Zenoh router and its emulated radio.

Robots publish one packet per step on `tx/<id>`; the world (or motion capture)
publishes `pose/<id>`. For each packet the hub asks the same `LinkModel` as the
lockstep driver who hears it and when, queues the deliveries, and a scheduler on
the wall clock releases them on time, measuring range and bearing from the
latest poses at release and batching everything one receiver gets within
`hub.release_window` (2 ms by default) into a single `rx/<id>` message: robots
on one clock send together, and one message per receiver instead of one per
packet is most of the hub's CPU saved. A delivery is thus up to the window late;
`release_window = 0` releases each at its due time.

One thread owns all state: Zenoh callbacks only append to a queue and wake it.
Garbage never crashes the hub: every payload is checked and, if bad, dropped and
counted.
"""

from __future__ import annotations

import heapq
import itertools
import sys
import threading
import time
from collections import Counter, defaultdict, deque
from pathlib import Path
from typing import Any, Callable

import numpy as np
import zenoh
from pydantic import BaseModel, Field, ValidationError

from swarmrt.config import SECTION, ConfigError, LinkConfig, config_error, read_toml
from swarmrt.drivers.live import wire
from swarmrt.drivers.live.session import DEFAULT_ENDPOINT, DEFAULT_SWARM, HUB, Keys, robot_id_of, zenoh_config, zenoh_reason
from swarmrt.link import LinkModel
from swarmrt.seeding import generator

# Robots whose pose the hub has not heard yet, or whose pose was withdrawn, sit this far apart from
# everything (robot i at x = (i + 1) * _NOWHERE), out of any radio range.
_NOWHERE = 1e9
# The scheduler wakes at least this often even with nothing due, to publish counters and see `stop`.
_MAX_IDLE = 0.1
# A delivery released this long (s) after its due time plus the release window is counted `late`:
# the hub ran behind (a machine too loaded for it), and robots saw more latency than configured.
LATE = 0.01

COUNTER_NAMES = (
    "packets_in",
    "delivered",
    "dropped_loss",
    "dropped_range",
    "malformed",
    "oversized",
    "spoofed",
    "unknown_robot",
    "poses_malformed",
    "poses_withdrawn",
    "rx_messages",
    "packets_lost",
    "late",
    "unprocessed",
)


class _Section(BaseModel):
    model_config = SECTION


class HubSection(_Section):
    swarm: str = DEFAULT_SWARM
    listen: list[str] = [DEFAULT_ENDPOINT]
    robots: int = Field(100, ge=1, description="robot ids are 0 .. robots-1")
    seed: int = 0
    counters_period: float = Field(1.0, gt=0, description="seconds between two `hub/counters` messages")
    links_period: float = Field(0.1, gt=0, description="seconds between two `hub/links` messages (the launcher sets 1 / run.rate)")
    max_payload: int | None = Field(None, ge=64, description="largest tx payload accepted (bytes); default link.packet_bytes")
    release_window: float = Field(0.002, ge=0, le=0.05, description="seconds a due delivery may wait for others to the same receiver (one `rx` message for all)")


class HubConfig(_Section):
    hub: HubSection = HubSection()
    link: LinkConfig = LinkConfig()

    @property
    def max_payload(self) -> int:
        return self.hub.max_payload or self.link.packet_bytes


def load_hub_config(path: str | Path | None = None, **overrides: Any) -> HubConfig:
    """Read a hub TOML file (see hub/*.toml); `overrides` replace keys of its [hub] section. Raises ConfigError."""
    tree: dict[str, Any] = {}
    if path is not None:
        tree = read_toml(path, "hub config file")
    tree.setdefault("hub", {}).update({k: v for k, v in overrides.items() if v is not None})
    try:
        return HubConfig.model_validate(tree)
    except ValidationError as error:
        loc = error.errors()[0]["loc"]
        given = overrides.get(loc[1]) if len(loc) == 2 and loc[0] == "hub" else None
        if given is not None:  # an option of the command line: name it as typed
            raise ConfigError(f"--{str(loc[1]).replace('_', '-')} {given}: "
                              f"{error.errors()[0]['msg'].removeprefix('Value error, ')}") from None
        raise config_error(error, str(path or "hub config")) from None


class Hub:
    """The radio between robots. `run(stop)` serves until `stop` is set and returns the final counters."""

    def __init__(self, config: HubConfig, security: dict[str, Any] | None = None) -> None:
        """`security` holds extra Zenoh config entries (access control, auth) from `swarmrt.drivers.live.security`."""
        self.config = config
        self.keys = Keys(config.hub.swarm)
        self.n_robots = config.hub.robots
        self.link = LinkModel(config.link, self.n_robots, generator(config.hub.seed, "link"))
        self.counters: Counter[str] = Counter({name: 0 for name in COUNTER_NAMES})
        # Made here, so that a bad setting is an error before the hub says it listens.
        self._zenoh_config = zenoh_config("router", listen=self.config.hub.listen, extra=security)
        self._poses = np.zeros((self.n_robots, 3))
        self._poses[:, 0] = _NOWHERE * np.arange(1, self.n_robots + 1)
        self._incoming: deque[tuple[str, str, bytes, float]] = deque()
        self._wake = threading.Event()
        # Heap of (release time, tie-breaker, receiver, sender, sent time, packet).
        self._due: list[tuple[float, int, int, int, float, bytes]] = []
        self._order = itertools.count()
        self._links: set[tuple[int, int]] = set()  # (sender, receiver) delivered since the last `hub/links`
        self._last_seq: dict[int, int] = {}  # each robot's last packet sequence number heard
        self._sent_to: Counter[int] = Counter()  # deliveries sent to each receiver so far

    def run(self, stop: threading.Event, ready: Callable[[], None] | None = None) -> Counter[str]:
        """Open the router, call `ready()` once it listens, serve until `stop` is set, publish and return
        the final counters. An endpoint it cannot listen on (a port in use, a malformed one) is a ConfigError."""
        try:
            opened = zenoh.open(self._zenoh_config)
        except zenoh.ZError as error:
            raise ConfigError(f"--listen {', '.join(self.config.hub.listen)}: the hub cannot listen there: "
                              f"{zenoh_reason(error)}") from None
        with opened as session:
            tx = session.declare_subscriber(self.keys.of("tx"), self._on_sample("tx"))
            pose = session.declare_subscriber(self.keys.of("pose"), self._on_sample("pose"))
            token = session.liveliness().declare_token(self.keys.of("alive", HUB))
            if ready is not None:
                ready()
            next_counters = next_links = time.monotonic()
            while not stop.is_set():
                self._wake.clear()
                self._drain()
                now = time.time()
                self._release(session, now)
                if time.monotonic() >= next_counters:
                    session.put(self.keys.counters, wire.encode_map(self._counters_message()))
                    next_counters = time.monotonic() + self.config.hub.counters_period
                if time.monotonic() >= next_links:
                    if self._links:  # none sent means none made: an idle hub stays quiet
                        session.put(self.keys.links, wire.encode_links(sorted(self._links)))
                        self._links.clear()
                    next_links = time.monotonic() + self.config.hub.links_period
                wait = _MAX_IDLE if not self._due else self._due[0][0] + self.config.hub.release_window - time.time()
                if not self._incoming and wait > 0:
                    self._wake.wait(min(wait, _MAX_IDLE))
            self.counters["unprocessed"] = self._left_behind(time.time())
            session.put(self.keys.counters, wire.encode_map(self._counters_message()))
            token.undeclare()
            tx.undeclare()
            pose.undeclare()
        return self.counters

    def _left_behind(self, now: float) -> int:
        """Packets received and never taken in, as the hub stops at `now`, that a hub keeping up would have
        taken in: those that waited longer than one turn of its loop (`_MAX_IDLE`). What came in that last
        turn (robots that go on sending while the hub stops, remote ones after a Ctrl-C) is not behind."""
        return sum(1 for kind, _key, _payload, received in self._incoming if kind == "tx" and received < now - _MAX_IDLE)

    def _counters_message(self) -> dict[str, int]:
        """`hub/counters`: the counters, and the deliveries scheduled but not yet made (`in_flight`)."""
        return dict(self.counters) | {"in_flight": len(self._due)}

    # -- input ------------------------------------------------------------------------

    def _on_sample(self, kind: str):
        def receive(sample: zenoh.Sample) -> None:
            self._incoming.append((kind, str(sample.key_expr), sample.payload.to_bytes(), time.time()))
            self._wake.set()

        return receive

    def _drain(self) -> None:
        """Take in what was received by now: poses as they come, packets in one batch through the link model.

        Only what had arrived when it began: on a machine too loaded for the hub to keep up, samples
        arrive as fast as they are taken in, and draining until empty would never release a delivery."""
        packets: list[tuple[int, bytes, float]] = []
        for _ in range(len(self._incoming)):
            kind, key, payload, received = self._incoming.popleft()
            robot = robot_id_of(key)
            if robot is None or robot >= self.n_robots:
                self.counters["unknown_robot"] += 1
            elif kind == "tx":
                if self._accept(robot, payload):
                    packets.append((robot, payload, received))
            else:
                if packets:  # a packet goes out from where its sender was when it was sent
                    self._transmit(packets)
                    packets = []
                self._update_pose(robot, payload)
        if packets:
            self._transmit(packets)

    def _update_pose(self, robot: int, payload: bytes) -> None:
        try:
            pose = wire.decode_pose_update(payload)
        except wire.BadPayload:
            self.counters["poses_malformed"] += 1
            return
        if pose is None:  # withdrawn (motion capture lost the robot): no range and bearing from an old pose
            self._poses[robot] = (_NOWHERE * (robot + 1), 0.0, 0.0)
            self.counters["poses_withdrawn"] += 1
        else:
            self._poses[robot] = pose[:3]

    def _accept(self, robot: int, payload: bytes) -> bool:
        """Is this a packet robot `robot` may send? Counted either way."""
        self.counters["packets_in"] += 1
        if len(payload) > self.config.max_payload:
            self.counters["oversized"] += 1
            return False
        try:
            sender, seq = wire.packet_header(payload)
        except wire.BadPayload:
            self.counters["malformed"] += 1
            return False
        if sender != robot:
            self.counters["spoofed"] += 1  # a robot speaks only as itself
            return False
        # A robot numbers its packets one by one: a gap is packets lost on the way here (Zenoh drops
        # what a loaded machine cannot carry); a lower number is a robot that started again.
        last = self._last_seq.get(robot)
        if last is not None and seq > last + 1:
            self.counters["packets_lost"] += seq - last - 1
        self._last_seq[robot] = seq
        return True

    def _transmit(self, packets: list[tuple[int, bytes, float]]) -> None:
        """Schedule the deliveries of accepted packets (sender, payload, receipt time: its send time on the radio)."""
        senders = np.array([robot for robot, _, _ in packets])
        out = self.link.transmissions(senders, self._poses[:, :2], np.array([received for _, _, received in packets]))
        self.counters["dropped_loss"] += out.lost
        self.counters["dropped_range"] += out.out_of_range
        for slot, receiver, arrival in zip(out.slot.tolist(), out.receiver.tolist(), out.arrival.tolist()):
            robot, payload, received = packets[slot]
            heapq.heappush(self._due, (arrival, next(self._order), receiver, robot, received, payload))

    # -- output -----------------------------------------------------------------------

    def _release(self, session: zenoh.Session, now: float) -> None:
        """Once the first due delivery has waited `release_window`, publish every delivery due by `now`,
        one batch per receiver, measured from the current poses."""
        if not self._due or self._due[0][0] + self.config.hub.release_window > now:
            return
        due = []
        while self._due and self._due[0][0] <= now:
            due.append(heapq.heappop(self._due))
        if not due:
            return
        senders = np.array([d[3] for d in due])
        receivers = np.array([d[2] for d in due])
        distances, azimuths = self.link.measure(senders, receivers, self._poses)
        batches: defaultdict[int, list] = defaultdict(list)
        for (arrival, _, receiver, sender, sent, packet), distance, azimuth in zip(due, distances.tolist(), azimuths.tolist()):
            batches[receiver].append((sender, distance, azimuth, sent, arrival, packet))
        for receiver, rows in batches.items():
            session.put(self.keys.of("rx", receiver), wire.encode_deliveries(rows, self._sent_to[receiver]))
            self._sent_to[receiver] += len(rows)
            self._links.update((row[0], receiver) for row in rows)
        self.counters["delivered"] += len(due)
        self.counters["rx_messages"] += len(batches)
        overdue = now - self.config.hub.release_window - LATE
        self.counters["late"] += sum(1 for delivery in due if delivery[0] < overdue)


def format_counters(counters: dict[str, int]) -> str:
    return "  ".join(f"{name}={counters.get(name, 0)}" for name in COUNTER_NAMES)


def serve(config: HubConfig, security: dict[str, Any] | None = None, duration: float | None = None) -> int:
    """Run a hub in the foreground until SIGINT/SIGTERM (or `duration` s); print the counters on exit."""
    from swarmrt.cli_common import stop_on_signals

    stop = stop_on_signals()
    hub = Hub(config, security)
    if duration is not None:
        timer = threading.Timer(duration, stop.set)
        timer.daemon = True  # a hub that fails does not wait out its duration
        timer.start()
    def listening() -> None:
        print(f"swarmrt hub: swarm {hub.keys.swarm!r}, listening on {', '.join(config.hub.listen)}", file=sys.stderr, flush=True)

    counters = hub.run(stop, listening)
    print(f"swarmrt hub: {format_counters(counters)}", flush=True)
    return 0
