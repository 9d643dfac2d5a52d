"""Benchmark section: motion-capture pose latency, from the NatNet emulator to `pose/<id>` through the hub.

Real processes on loopback: a hub and a `swarmrt mocap` process (NatNet unicast client
through the `natnet` package); this process runs the emulator at 120 Hz and a Zenoh
client of the hub subscribed to `pose/*`. A body's x coordinate is the time (s since
the start) its frame was sent, so each pose received carries its own send time
(float32 in NatNet: microseconds at these magnitudes). The latency includes the hub's
hop to the subscribing client, which a robot process or viewer pays too. The capture
time each pose carries (`CaptureClock`) is compared with the same send time: its error
is what the pose's time stamp is off by, not what it arrives late by.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from swarmrt.bench.hub import KEYS, _hub, _row
from swarmrt.drivers.live import wire
from swarmrt.drivers.live.launcher import write_toml
from swarmrt.drivers.live.session import open_client
from swarmrt.mocap.fake_motive import FakeMotive

BODIES = 3


def run(quick: bool = False) -> list[dict]:
    seconds = 3.0 if quick else 15.0
    started = time.time()
    motions = {f"K{i:02d}": (lambda t, i=i: (t - started, 0.3 * i, 0.0)) for i in range(BODIES)}
    latencies: list[float] = []
    stamp_errors: list[float] = []

    def on_pose(sample) -> None:
        pose = wire.decode_pose_update(sample.payload.to_bytes())
        if pose is not None:
            latencies.append(time.time() - (started + pose[0]))
            stamp_errors.append(pose[3] - (started + pose[0]))

    with _hub({}, BODIES) as (endpoint, _), FakeMotive(motions) as motive, tempfile.TemporaryDirectory() as workdir:
        config = write_toml(Path(workdir) / "mocap.toml", {"mocap": {
            "source": {"kind": "natnet", "command_port": motive.address[1], "up_axis": "y"},
            "bodies": {name: i for i, name in enumerate(motions)}}})
        mocap = subprocess.Popen([sys.executable, "-m", "swarmrt.drivers.live.cli", "mocap", "--config", str(config),
                                  "--hub", endpoint, "--swarm", KEYS.swarm], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            with open_client(endpoint) as session:
                session.declare_subscriber(KEYS.of("pose"), on_pose)
                deadline = time.monotonic() + 60
                while len(latencies) < 100 and time.monotonic() < deadline:  # warm up: processes start, handshake
                    time.sleep(0.1)
                latencies.clear()
                stamp_errors.clear()
                frames = motive.counters.frames
                time.sleep(seconds)
                received, frames = len(latencies), motive.counters.frames - frames
                measured = np.array(latencies[:received]) * 1000
                errors = np.abs(np.array(stamp_errors[:received])) * 1000
        finally:
            mocap.kill()
            mocap.wait()
    if not len(measured):
        return [_row("mocap_latency", BODIES, "poses_received", 0, "poses")]
    return [
        _row("mocap_latency", BODIES, "median", float(np.median(measured)), "ms"),
        _row("mocap_latency", BODIES, "p99", float(np.percentile(measured, 99)), "ms", "< staleness (200 ms)"),
        _row("mocap_latency", BODIES, "poses_per_frame", received / max(frames, 1), "poses", f"{BODIES} (every body, every frame)"),
        _row("mocap_capture_time", BODIES, "abs_error_median", float(np.median(errors)), "ms"),
        _row("mocap_capture_time", BODIES, "abs_error_p99", float(np.percentile(errors, 99)), "ms", "< the latency's p99"),
    ]
