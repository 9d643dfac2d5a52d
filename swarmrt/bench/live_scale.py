"""Benchmark section `live-scale`: many live robot processes on this machine (`swarmrt bench --only live-scale`).

Gossip at 10 Hz, N = 50, 100, 200 robot processes (forked from the preloaded
template), the hub and a kinematic world, all on loopback; N = 100 once more with
per-robot clock phases (`live.scale.phased`). Rows: start-up time
(launch until every process is up), deadline misses, CPU per robot-step (user +
sys of every process of the run, start-up included, over the robot-steps run),
and memory per robot process as PSS (its share of pages it shares with the
template and its siblings, sampled mid-run). Where that CPU goes: each process's
threads are read from /proc between 1 s after the start and 1 s before the end,
summed by role (robot processes, hub, world, the launcher) and, in robot
processes, split into Python's threads and Zenoh's runtime threads (rx, tx, net,
acc, app: every session starts its own).
"""

from __future__ import annotations

import os
import re
import resource
import statistics
import threading
import time
from collections import Counter
from pathlib import Path

from swarmrt.bench.hub import _stat
from swarmrt.bundled import SCRIPTS
from swarmrt.config import validate
from swarmrt.drivers.live.launcher import Launch
from swarmrt.drivers.live.session import free_loopback_port

SIZES = (50, 100, 200)
PHASED = 100  # robots of the run with random clock phases
DURATION = 20.0  # s of each live run
STARTUP_TARGET = {100: "<= 10", 200: "<= 20"}


def _row(n: int, metric: str, value: float, unit: str, target: str = "", benchmark: str = "live.scale") -> dict:
    return {"benchmark": benchmark, "n": n, "metric": metric, "value": float(value), "unit": unit, "target": target}


def _pss_kib(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return float(line.split()[1])
    except OSError:
        return None
    return None


_ZENOH_THREAD = re.compile(r"(rx|tx|net|acc|app)-\d+")


def _thread_cpu(pid: int) -> dict[tuple[int, str], float]:
    """CPU seconds (user + sys) so far of each of one process's threads, by (thread id, group):
    group "python" for Python's threads, "zenoh" for Zenoh's. A thread that ends while it is read is
    left out, not the rest of the process."""
    cpu: dict[tuple[int, str], float] = {}
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return cpu  # the process ended
    for task in tasks:
        try:
            name, seconds = _stat(Path(f"/proc/{pid}/task/{task}/stat"))
        except (OSError, IndexError, ValueError):
            continue
        cpu[(int(task), thread_group(name))] = seconds
    return cpu


def thread_group(name: str) -> str:
    """"zenoh" for a thread of Zenoh's runtimes (named rx-0, tx-0, net-0, acc-0, app-0, ...), "python"
    for the rest: a forked process's own threads go by its name ("swarmrt robot3"), a spawned one's by
    the interpreter's."""
    return "zenoh" if _ZENOH_THREAD.fullmatch(name) else "python"


def _cpu_by_thread(launch: Launch) -> dict[tuple[str, int], float]:
    """CPU seconds so far of every thread of the run, by (role, thread id); roles "robot python",
    "robot zenoh", "hub", "world", "launcher"."""
    threads: dict[tuple[str, int], float] = {}
    for child in list(launch.children):
        for (tid, group), seconds in _thread_cpu(child.process.pid).items():
            threads[(f"robot {group}" if child.role == "robot" else child.role, tid)] = seconds
    threads.update({("launcher", tid): seconds for (tid, _), seconds in _thread_cpu(os.getpid()).items()})
    return threads


def _cpu_between(before: dict[tuple[str, int], float], after: dict[tuple[str, int], float]) -> Counter[str]:
    """CPU seconds per role between two readings: each thread's growth (from 0 for one started
    between them; one that ended between them is missing, a small underestimate)."""
    by_role: Counter[str] = Counter()
    for (role, tid), seconds in after.items():
        by_role[role] += seconds - before.get((role, tid), 0.0)
    return by_role


def _sample(launch: Launch, pss: list[float], cpu: dict[str, float], duration: float, done: threading.Event) -> None:
    """PSS of every robot process a second after the start; CPU per role from then until a second before the end."""
    while launch.epoch is None and not done.is_set():
        done.wait(0.1)
    if done.wait(max(0.0, launch.epoch + 1.0 - time.time())):
        return
    robots = [child.process.pid for child in launch.children if child.role == "robot"]
    pss.extend(value for value in map(_pss_kib, robots) if value is not None)
    before, started = _cpu_by_thread(launch), time.time()
    if done.wait(max(0.0, launch.epoch + duration - 1.0 - time.time())):
        return
    cpu.update(_cpu_between(before, _cpu_by_thread(launch)))
    cpu["window"] = time.time() - started


def _cpu_seconds() -> float:
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _rows(n: int, duration: float, clock_phase: str = "aligned") -> list[dict]:
    """The rows of one live run; with `clock_phase` "random" (robots that do not all wake at once)
    they are the benchmark `live.scale.phased`, beside the aligned ones."""
    config = validate({"run": {"robots": n, "duration": duration, "rate": 10.0, "clock_phase": clock_phase}})
    launch = Launch(SCRIPTS.path("gossip"), config, endpoint=f"tcp/127.0.0.1:{free_loopback_port()}", status_to=None)
    pss: list[float] = []
    cpu_by_role: dict[str, float] = {}
    done = threading.Event()
    sampler = threading.Thread(target=_sample, args=(launch, pss, cpu_by_role, duration, done))
    sampler.start()
    cpu_before = _cpu_seconds()  # children's CPU counts once they are reaped: all of them, by the end of run()
    try:
        summary = launch.run()
    finally:
        done.set()
        sampler.join()
    cpu = _cpu_seconds() - cpu_before
    steps = max(summary["live_robot_steps"], 1)
    aligned = clock_phase == "aligned"

    def row(metric: str, value: float, unit: str, target: str = "") -> dict:
        return _row(n, metric, value, unit, target if aligned else "", "live.scale" if aligned else "live.scale.phased")

    rows = [
        row("start-up", summary["live_startup_s"], "s", STARTUP_TARGET.get(n, "")),
        row("deadline misses", 100.0 * summary["live_deadline_misses"] / steps, "% of steps", "< 1" if n <= 100 else ""),
        row("robot steps run", 100.0 * steps / (n * duration * 10.0), "% of slots"),
        row("CPU per robot-step (all processes)", 1e3 * cpu / steps, "ms"),
        # Traffic Zenoh dropped between processes because the machine could not keep up: lost, not late.
        row("packets lost between processes", 100.0 * summary["live_packets_lost"] / steps, "% of packets sent", "0"),
        row("deliveries lost between processes", 100.0 * summary["live_deliveries_lost"] / max(summary["packets_delivered"], 1),
            "% of deliveries", "0"),
        # A hub that runs behind: deliveries released over 10 ms late, packets it never took in.
        row("deliveries late (> 10 ms)", 100.0 * summary["live_deliveries_late"] / max(summary["packets_delivered"], 1), "% of deliveries"),
        row("packets the hub never took in", 100.0 * summary["live_packets_unprocessed"] / steps, "% of packets sent"),
    ]
    if pss:
        rows.append(row("PSS per robot process (median)", statistics.median(pss) / 1024, "MiB"))
    window = cpu_by_role.pop("window", 0.0)
    window_steps = window * config.run.rate * n * steps / (n * duration * config.run.rate)  # at the run's step rate
    for role in ("robot python", "robot zenoh", "hub", "world", "launcher"):
        if window_steps > 0 and role in cpu_by_role:
            rows.append(row(f"CPU per robot-step: {role}", 1e3 * cpu_by_role[role] / window_steps, "ms"))
    return rows


def run(quick: bool = False) -> list[dict]:
    if quick:
        return _rows(5, duration=4.0)  # long enough for a CPU window between its first and last second
    # N = 100 once more with per-robot clock phases: what aligned wake-ups cost the deadlines.
    return [row for n in SIZES for row in _rows(n, DURATION)] + _rows(PHASED, DURATION, "random")
