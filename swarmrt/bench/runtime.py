"""Lockstep throughput: robot-steps per second of whole simulated swarms (runtime + radio + world + metrics)."""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from swarmrt.bundled import SCRIPTS
from swarmrt.config import validate
from swarmrt.drivers.lockstep import LockstepSim
from swarmrt.recorder import Recorder
from swarmrt.runtime import Script, speedups

RATE = 10.0  # Hz; real time means RATE steps of every robot per second
BUSY = Path(__file__).with_name("busy_script.py")


def robot_steps_per_second(script: Path, robots: int, steps: int, repeats: int, recorded: bool = False, tree: dict | None = None,
                           decode: bool = False, python: bool = False, workers: int = 1) -> float:
    """Median over `repeats` runs of robots * steps / wall time (of `run()`: with `workers`, their
    start-up is not in it; `start_up_seconds` measures that).

    `recorded`: as `swarmrt sim --out` without the figures: a Rerun .rrd, then metrics.csv and
    summary.json, all inside the timed span. `decode`: receivers decode every packet from its
    bytes, as live robots do (`LockstepSim(decode=True)`). `python`: the runtime's Python path,
    without its C speedups (`speedups.python_path`). `workers`: `LockstepSim(workers=...)`.
    """
    if python:
        with speedups.python_path():
            return robot_steps_per_second(script, robots, steps, repeats, recorded, tree, decode, workers=workers)
    config = validate({"run": {"robots": robots, "duration": steps / RATE, "rate": RATE}} | (tree or {}))
    loaded = Script.load(script)
    rates = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as scratch:
            sinks = []
            if recorded:
                from swarmrt.viz.rerun_sink import RerunSink, open_recording

                sinks = [RerunSink(open_recording("bench", rrd=Path(scratch) / "recording.rrd"), config)]
            sim = LockstepSim(loaded, config, Recorder(events_to=None, sinks=sinks), decode=decode, workers=workers)
            try:
                started = time.perf_counter()
                summary = sim.run(progress=False)
                if recorded:
                    sim.recorder.write(scratch, summary)
                rates.append(robots * steps / (time.perf_counter() - started))
            finally:
                sim.close()
    return statistics.median(rates)


def start_up_seconds(script: Path, robots: int, workers: int, repeats: int) -> float:
    """Median wall time of `LockstepSim(workers=...)` until it can step (its worker processes loaded)."""
    config = validate({"run": {"robots": robots, "duration": 1.0, "rate": RATE}})
    loaded = Script.load(script)
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        sim = LockstepSim(loaded, config, Recorder(events_to=None), workers=workers)
        times.append(time.perf_counter() - started)
        sim.close()
    return statistics.median(times)


def run(quick: bool = False) -> list[dict]:
    cases = [
        # (name, script, robots, extra config, recorded, target)
        ("lockstep.gossip", SCRIPTS.path("gossip"), 10, None, False, "real-time factor >= 100"),
        ("lockstep.gossip", SCRIPTS.path("gossip"), 50, None, False, ""),
        # The default layout (side 0.6 sqrt(N), range 1 m) is a random graph of mean degree ~8.
        ("lockstep.gossip", SCRIPTS.path("gossip"), 200, None, False, ""),
        # The same run on two worker processes (issue 13 allows it when one core is not enough).
        ("lockstep.gossip_workers2", SCRIPTS.path("gossip"), 200, None, False, ">= 5000 robot-steps/s"),
        ("lockstep.gossip_python", SCRIPTS.path("gossip"), 200, None, False, ""),
        # What a live robot's runtime does at N = 100 (issue 13's live target): decode what it hears.
        ("lockstep.gossip_decoded", SCRIPTS.path("gossip"), 100, None, False, ""),
        ("lockstep.gossip_decoded_python", SCRIPTS.path("gossip"), 100, None, False, ""),
        ("lockstep.random_walk", SCRIPTS.path("random_walk"), 1000, None, False, ""),
        # Ten robots that stay in range (1 m arena) and record: rrd + metrics.csv + summary.json.
        ("lockstep.busy_recorded", BUSY, 10, {"world": {"arena": [1.0, 1.0]}}, True, ">= 10000 robot-steps/s"),
    ]
    # Which receive path the rows measured; the *_python rows are the Python path in any case.
    rows = [dict(benchmark="runtime.speedups", n=0, metric="C speedups built", value=float(speedups.BUILT), unit="1 = yes", target="1")]
    rates = {}
    for name, script, robots, tree, recorded, target in cases:
        n = min(robots, 20) if quick else robots
        steps = 10 if quick else max(30, (10000 if recorded else 3000) // robots)
        workers = 2 if name.endswith("_workers2") else 1
        rate = robot_steps_per_second(script, n, steps, repeats=1 if quick else 3, recorded=recorded, tree=tree,
                                      decode="_decoded" in name, python=name.endswith("_python"), workers=workers)
        rates[name, n] = rate
        rate_target = target if "robot-steps" in target else ""
        rows.append(dict(benchmark=name, n=n, metric="robot-steps/s", value=rate, unit="1/s", target=rate_target))
        rows.append(dict(benchmark=name, n=n, metric="real-time factor", value=rate / (n * RATE), unit="x",
                         target="" if rate_target else target))
        with_c = rates.get((name.removesuffix("_python"), n)) if name.endswith("_python") else None
        if with_c is not None:
            rows.append(dict(benchmark=name.removesuffix("_python"), n=n, metric="speedups: C / Python", value=with_c / rate,
                             unit="x", target=""))
        one_process = rates.get((name.removesuffix("_workers2"), n)) if workers > 1 else None
        if one_process is not None:
            rows.append(dict(benchmark=name, n=n, metric="workers / one process", value=rate / one_process, unit="x", target=""))
            rows.append(dict(benchmark=name, n=n, metric="workers start-up", unit="s", target="",
                             value=start_up_seconds(script, n, workers, repeats=1 if quick else 3)))
    return rows
