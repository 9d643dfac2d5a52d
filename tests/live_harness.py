"""Shared pieces of the live-driver tests: an in-process hub on a free loopback port, packets, waiting."""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

from swarmrt.config import LinkConfig
from swarmrt.drivers.live.hub import Hub, HubConfig, HubSection
from swarmrt.drivers.live.session import free_loopback_port
from swarmrt.runtime.messages import Broadcast, encode_message, encode_packet


def packet(sender: int, topic: str = "hello") -> bytes:
    """A well-formed one-broadcast packet from `sender`."""
    return encode_packet(sender, 0, 0.0, [encode_message(Broadcast(topic, sender))])


def wait_for(condition: Callable[[], object], timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.02)
    return bool(condition())


@contextmanager
def running_hub(swarm: str, robots: int, security: dict | None = None, endpoint: str | None = None,
                **hub_settings) -> Iterator[tuple[str, Hub]]:
    """(endpoint, hub) of a hub running in a thread on `endpoint` (default a free tcp/127.0.0.1 port), stopped on exit."""
    endpoint = endpoint or f"tcp/127.0.0.1:{free_loopback_port()}"
    config = HubConfig(hub=HubSection(swarm=swarm, listen=[endpoint], robots=robots, **hub_settings), link=LinkConfig(range=1.0))
    hub = Hub(config, security)
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(target=hub.run, args=(stop, ready.set))
    thread.start()
    try:
        assert ready.wait(10), "the hub did not come up"
        yield endpoint, hub
    finally:
        stop.set()
        thread.join(10)


def _live_processes() -> Iterator[tuple[int, list[str]]]:
    """(pid, its /proc stat fields after the command name: state, ppid, pgrp, ...) of every live (not zombie) process."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # the process ended while we looked
        if fields[0] != "Z":
            yield int(stat.parent.name), fields


def children_of(pid: int) -> set[int]:
    """Pids of the live (not zombie) processes whose parent is `pid`, from /proc."""
    return {child for child, fields in _live_processes() if int(fields[1]) == pid}


def group_members(group: int) -> set[int]:
    """Pids of the live (not zombie) processes of process group `group`, from /proc."""
    return {member for member, fields in _live_processes() if int(fields[2]) == group}


def wall_time_series(chunks, path: str, component: str) -> list[tuple[float, list]]:
    """(wall time s, value) rows of one entity's temporal chunks in a recording (RrdReader), sorted by time."""
    import pyarrow as pa

    rows = []
    for chunk in chunks:
        if chunk.entity_path == path and not chunk.is_static:
            batch = chunk.to_record_batch()
            times = batch.column("wall_time").cast(pa.int64()).to_numpy() / 1e9
            rows.extend(zip(times.tolist(), batch.column(component).to_pylist()))
    return sorted(rows, key=lambda row: row[0])
