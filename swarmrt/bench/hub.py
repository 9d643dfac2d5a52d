"""Benchmark section: the live hub — link emulation accuracy, deliveries per second, and the largest live swarm.

Every measurement runs real processes on loopback: a hub process, and a load
client (this process) that publishes packets with the wall time in their header
and timestamps their deliveries. Latency is end to end (client → hub → client),
so it includes two Zenoh hops on top of the emulated link.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import zenoh

from swarmrt.bundled import SCRIPTS
from swarmrt.config import validate
from swarmrt.drivers.live import wire
from swarmrt.drivers.live.launcher import Launch, write_toml
from swarmrt.drivers.live.session import Keys, free_loopback_port, open_client
from swarmrt.runtime.messages import Broadcast, decode_packet, encode_message, encode_packet

KEYS = Keys("bench")
GOSSIP = SCRIPTS.path("gossip")
# Robots of the throughput load, all in range of each other: each packet makes LOAD_ROBOTS - 1 deliveries.
LOAD_ROBOTS = 20
_CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
# A role's login: the keyword arguments of open_client (credentials, tls) for "robot<r>", "world" or "observer".
Login = Callable[[str], dict[str, Any]]


def _row(benchmark: str, n: int, metric: str, value: float, unit: str, target: str = "") -> dict:
    return {"benchmark": benchmark, "n": n, "metric": metric, "value": float(value), "unit": unit, "target": target}


def _stat(path: Path) -> tuple[str, float]:
    """(name, CPU seconds: user + sys) from a /proc stat file: a process's or one of its threads'."""
    name, fields = path.read_text().rsplit(")", 1)
    ticks = fields.split()
    return name.split("(", 1)[1], (int(ticks[11]) + int(ticks[12])) / _CLOCK_TICKS


def _cpu_seconds(pid: int) -> float:
    return _stat(Path(f"/proc/{pid}/stat"))[1]


@contextmanager
def _hub(link: dict, robots: int, endpoint: str | None = None, hub_args: tuple[str, ...] = ()) -> Iterator[tuple[str, subprocess.Popen]]:
    """A hub process on `endpoint` (default a free tcp/127.0.0.1 port), with extra command-line `hub_args` (e.g. --secure)."""
    endpoint = endpoint or f"tcp/127.0.0.1:{free_loopback_port()}"
    with tempfile.TemporaryDirectory() as workdir:
        config = write_toml(
            Path(workdir) / "hub.toml",
            {"hub": {"swarm": KEYS.swarm, "listen": [endpoint], "robots": robots, "counters_period": 0.25}, "link": link},
        )
        command = [sys.executable, "-m", "swarmrt.drivers.live.cli", "hub", "--config", str(config), *hub_args]
        process = subprocess.Popen(command, stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
        try:
            yield endpoint, process
        finally:
            process.kill()
            process.wait()


def _drive(endpoint: str, robots: int, packets: int, rate: float, login: Login | None = None) -> tuple[np.ndarray, dict, float]:
    """Publish `packets` packets round-robin from robots 1.., at `rate` per s; returns latencies at robot 0, counters, hub seconds.

    One session plays every role, or with `login` each role ("robot<r>", "world", "observer")
    has its own session, opened with the keyword arguments `login(role)` gives `open_client`
    (a secure hub lets each user speak only for itself).
    """
    latencies: list[float] = []
    counters: dict = {}
    sessions: dict[str, zenoh.Session] = {}

    def on_rx(sample) -> None:
        now = time.time()
        for delivery in wire.decode_deliveries(sample.payload.to_bytes(), 0.0):
            latencies.append(now - decode_packet(delivery.packet).send_time)

    with ExitStack() as stack:

        def session(role: str) -> zenoh.Session:
            name = role if login else "everyone"
            if name not in sessions:
                sessions[name] = stack.enter_context(open_client(endpoint, **(login(role) if login else {})))
            return sessions[name]

        session("robot0").declare_subscriber(KEYS.of("rx", 0), on_rx)
        session("observer").declare_subscriber(KEYS.counters, lambda s: counters.update(wire.decode_map(s.payload.to_bytes())))
        publishers = {r: session(f"robot{r}").declare_publisher(KEYS.of("tx", r)) for r in range(1, robots)}
        for _ in range(5):  # poses until the hub has them all (it starts with nobody in range)
            for r in range(robots):
                session("world").put(KEYS.of("pose", r), wire.encode_pose(0.01 * r, 0.0, 0.0, time.time()))
            time.sleep(0.1)
        message = [encode_message(Broadcast("load", 0))]
        started = time.perf_counter()
        for i in range(packets):
            sender = 1 + i % (robots - 1)
            publishers[sender].put(encode_packet(sender, i, time.time(), message))
            pause = started + (i + 1) / rate - time.perf_counter()
            if pause > 0:
                time.sleep(pause)
        elapsed = time.perf_counter() - started
        time.sleep(0.6)  # last deliveries and counters
    return np.array(latencies), counters, elapsed


def _accuracy_rows(packets: int) -> list[dict]:
    rows = []
    with _hub({"latency": 0.05, "jitter": 0.0}, robots=2) as (endpoint, _):
        latencies, _, _ = _drive(endpoint, 2, packets, rate=1000.0)
    rows.append(_row("hub.latency_50ms", len(latencies), "median delivery latency", np.median(latencies) * 1e3, "ms", "50 +- 2"))
    rows.append(_row("hub.latency_50ms", len(latencies), "p99 delivery latency", np.percentile(latencies, 99) * 1e3, "ms", "50 +- 5"))
    with _hub({"loss": 0.2}, robots=2) as (endpoint, _):
        latencies, counters, _ = _drive(endpoint, 2, packets, rate=1000.0)
    rows.append(_row("hub.loss_0.2", packets, "delivered fraction", 100.0 * len(latencies) / packets, "%", "80 +- 2"))
    return rows


def _throughput_rows(packets: int, rate: float, benchmark: str = "hub.load", endpoint: str | None = None,
                     hub_args: tuple[str, ...] = (), login: Login | None = None) -> list[dict]:
    """Deliveries per second, hub CPU and added latency under LOAD_ROBOTS robots' packets (arguments as `_hub`, `_drive`)."""
    with _hub({}, LOAD_ROBOTS, endpoint, hub_args) as (endpoint, hub):
        cpu_before = _cpu_seconds(hub.pid)
        latencies, counters, elapsed = _drive(endpoint, LOAD_ROBOTS, packets, rate, login)
        hub_cpu = _cpu_seconds(hub.pid) - cpu_before
    delivered = counters.get("delivered", 0)
    busy = hub_cpu / (elapsed + 0.6)
    return [
        _row(benchmark, LOAD_ROBOTS, "deliveries per s offered", delivered / elapsed, "1/s"),
        _row(benchmark, LOAD_ROBOTS, "hub CPU at that load", 100.0 * busy, "% of a core"),
        _row(benchmark, LOAD_ROBOTS, "deliveries per s on one core (extrapolated)", delivered / elapsed / max(busy, 1e-9), "1/s", ">= 10000"),
        _row(benchmark, LOAD_ROBOTS, "median added latency", np.median(latencies) * 1e3, "ms"),
        _row(benchmark, LOAD_ROBOTS, "p99 added latency", np.percentile(latencies, 99) * 1e3, "ms"),
    ]


def _swarm_rows(sizes: tuple[int, ...], duration: float) -> list[dict]:
    """Gossip at 10 Hz with N robot processes; deadline misses as a share of steps."""
    rows = []
    for n in sizes:
        config = validate({"run": {"robots": n, "duration": duration, "rate": 10.0}})
        summary = Launch(GOSSIP, config, endpoint=f"tcp/127.0.0.1:{free_loopback_port()}", status_to=None).run()
        steps = max(summary["live_robot_steps"], 1)
        rows.append(_row("hub.swarm", n, "deadline misses", 100.0 * summary["live_deadline_misses"] / steps, "% of steps", "< 1 (n >= 50)"))
        rows.append(_row("hub.swarm", n, "robot steps run", 100.0 * steps / (n * duration * 10.0), "% of slots"))
        rows.append(_row("hub.swarm", n, "start-up", summary["live_startup_s"], "s"))
    return rows


def run(quick: bool = False) -> list[dict]:
    if quick:
        return _accuracy_rows(packets=100)
    return _accuracy_rows(packets=5000) + _throughput_rows(packets=10000, rate=1000.0) + _swarm_rows((50,), duration=10.0)
