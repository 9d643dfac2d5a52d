"""What a bench run measured on: its cores, its load, and a yardstick of one core's speed.

The rates of `swarmrt bench` are wall-clock figures, and a shared virtual machine's cores
do not keep one speed from day to day (docs/benchmarks.md, "The machine drifts"). The yardstick
is a fixed pure-Python loop of dictionary look-ups, tuples and float arithmetic, the kind of
work a robot step is made of, timed at the start and at the end of the run. It takes the
best of five short runs, not their median: it measures what the core could do, where the
load average says how busy the machine was. Two bench runs compare by their rates, each
divided by its yardstick.
"""

from __future__ import annotations

import os
import time
from typing import Any

YARDSTICK_LOOPS = 200_000  # ~50 ms a run on this machine
YARDSTICK_RUNS = 5


def rows(when: str) -> list[dict[str, Any]]:
    """The machine rows of one moment of the run: `when` is "start" or "end" (cores only at the start)."""
    if when not in ("start", "end"):
        raise ValueError(f"when must be 'start' or 'end', got {when!r}")
    found = [] if when == "end" else [_row("cores", os.cpu_count() or 0, "")]
    return found + [
        _row(f"load average (1 min) at {when}", os.getloadavg()[0], ""),
        _row(f"yardstick at {when}: one core, Python", yardstick(), "M loops/s"),
    ]


def yardstick(loops: int = YARDSTICK_LOOPS, runs: int = YARDSTICK_RUNS) -> float:
    """Millions of iterations per second of `_loop`, best of `runs`."""
    best = min(_timed(loops) for _ in range(runs))
    return loops / best / 1e6


def _timed(loops: int) -> float:
    started = time.perf_counter()
    _loop(loops)
    return time.perf_counter() - started


def _loop(loops: int) -> float:
    """A stand-in for a robot step's Python: keep the newer of two entries under a small key, sum floats."""
    table: dict[int, tuple[int, float]] = {}
    total = 0.0
    for i in range(loops):
        key = i & 255
        held = table.get(key)
        table[key] = (i, total) if held is None or held[0] < i else held
        total += i * 0.5
    return total


def _row(metric: str, value: float, unit: str) -> dict[str, Any]:
    return dict(benchmark="machine", n=0, metric=metric, value=float(value), unit=unit, target="")
