"""The lockstep driver keeps DESIGN.md's timing contract and is deterministic."""

from __future__ import annotations

import io
import math
import textwrap
from pathlib import Path

import numpy as np
import pytest

from swarmrt.bundled import SCRIPTS
from swarmrt.config import validate
from swarmrt.drivers.lockstep import LockstepSim
from swarmrt.recorder import Recorder
from swarmrt.runtime import Script


# Robot 0 writes one key at its first step; every robot logs the step at which it first knows it.
FIRST_SEEN = """
seen = None

def init(robot):
    if robot.id == 0:
        robot.stigmergy(1).put("news", 1)

def step(robot):
    global seen
    if seen is None and robot.stigmergy(1).entry("news") is not None:
        seen = robot.step_count
        robot.log("seen_at", seen)
"""

# Every robot logs what it hears: neighbor ids, distances and azimuths.
HEARING = """
def step(robot):
    for n in robot.neighbors:
        robot.log(f"d{n.id}", n.distance)
        robot.log(f"a{n.id}", n.azimuth)
    robot.log("count", robot.neighbors.count())
"""


def make_script(tmp_path: Path, source: str, name: str = "script.py") -> Script:
    path = tmp_path / name
    path.write_text(textwrap.dedent(source))
    return Script.load(path)


def line_config(robots: int, spacing: float = 0.9, **link) -> dict:
    positions = [[spacing * i, 0.0, 0.0] for i in range(robots)]
    return {
        "run": {"robots": robots, "duration": 3.0, "rate": 10.0},
        "world": {"layout": "explicit", "positions": positions},
        "link": link,
    }


def run(script: Script, tree: dict) -> LockstepSim:
    sim = LockstepSim(script, validate(tree), Recorder(events_to=None))
    sim.run(progress=False)
    return sim


def first_seen(sim: LockstepSim) -> list[int | None]:
    seen: dict[int, int] = {}
    for _time, robot, name, value in sim.recorder.rows:
        if name == "seen_at":
            seen[robot] = value
    return [seen.get(i) for i in sim.ids]


def test_zero_latency_is_one_gossip_hop_per_step(tmp_path: Path) -> None:
    sim = run(make_script(tmp_path, FIRST_SEEN), line_config(6))
    assert first_seen(sim) == [0, 1, 2, 3, 4, 5]


@pytest.mark.parametrize(
    ("latency", "steps_per_hop"),
    [(0.05, 1), (0.0999, 1), (0.1, 2), (0.15, 2), (0.25, 3), (0.3, 4)],
)
def test_latency_delays_each_hop_to_the_first_step_strictly_after_arrival(tmp_path: Path, latency: float, steps_per_hop: int) -> None:
    sim = run(make_script(tmp_path, FIRST_SEEN), line_config(4, latency=latency))
    assert first_seen(sim) == [0, steps_per_hop, 2 * steps_per_hop, 3 * steps_per_hop]


def test_receive_delay_applies_to_the_receiver_only(tmp_path: Path) -> None:
    # Robot 1 receives 0.2 s late, robot 2 on time: 0 -> 1 costs 3 steps, 1 -> 2 costs 1.
    sim = run(make_script(tmp_path, FIRST_SEEN), line_config(3, delay=[0.0, 0.2, 0.0]))
    assert first_seen(sim) == [0, 3, 4]


def test_range_cut_off_and_measured_range_and_bearing(tmp_path: Path) -> None:
    tree = line_config(3)
    # 0 and 1 are exactly at range; 2 is just beyond range of 1; robot 1 faces +y.
    tree["world"]["positions"] = [[0.0, 0.0, 0.0], [1.0, 0.0, math.pi / 2], [2.0001, 0.0, 0.0]]
    tree["run"]["duration"] = 0.3
    sim = run(make_script(tmp_path, HEARING), tree)
    last = {(robot, name): value for _t, robot, name, value in sim.recorder.rows if robot is not None}
    assert last[(0, "count")] == 1 and last[(1, "count")] == 1 and last[(2, "count")] == 0
    assert last[(1, "d0")] == pytest.approx(1.0)
    # Seen from robot 1 (heading +y), robot 0 (towards -x) lies to its left: azimuth +pi/2.
    assert last[(1, "a0")] == pytest.approx(math.pi / 2)
    assert last[(0, "a1")] == pytest.approx(0.0)


def test_counters_account_for_every_possible_delivery(tmp_path: Path) -> None:
    tree = {"run": {"robots": 12, "duration": 5.0}, "link": {"loss": 0.3}}
    sim = run(make_script(tmp_path, HEARING), tree)
    summary = sim.summary()
    possible = summary["packets_sent"] * (summary["robots"] - 1)
    accounted = ("packets_delivered", "packets_in_flight", "packets_dropped_loss", "packets_dropped_range")
    assert sum(summary[name] for name in accounted) == possible
    delivered_share = summary["packets_delivered"] / (summary["packets_delivered"] + summary["packets_dropped_loss"])
    assert delivered_share == pytest.approx(0.7, abs=0.05)


def noisy_random_walk(seed: int) -> dict:
    return {
        "run": {"robots": 15, "duration": 4.0, "seed": seed},
        "link": {"loss": 0.1, "jitter": 0.05, "latency": 0.02, "range_noise": 0.01, "bearing_noise": 0.02},
    }


def test_same_seed_gives_identical_metrics_csv(tmp_path: Path) -> None:
    script = Script.load(SCRIPTS.path("random_walk"))
    outputs = []
    for run_index, seed in enumerate((7, 7, 8)):
        sim = run(script, noisy_random_walk(seed))
        out = tmp_path / f"run{run_index}"
        sim.recorder.write(out, sim.summary())
        outputs.append((out / "metrics.csv").read_bytes())
    assert outputs[0] == outputs[1]
    assert outputs[0] != outputs[2]


def test_a_crashing_script_stops_its_robot_and_the_swarm_goes_on(tmp_path: Path) -> None:
    script = make_script(
        tmp_path,
        """
        def step(robot):
            robot.set_velocity(0.1, 0.0)
            if robot.id == 2 and robot.step_count == 5:
                raise RuntimeError("boom")
            robot.log("alive", 1)
        """,
    )
    recorder = Recorder(events_to=None)
    tree = line_config(4)
    sim = LockstepSim(script, validate(tree), recorder)
    summary = sim.run(progress=False)
    assert summary["script_errors"] == 1 and summary["failed_robots"] == [2]
    errors = [text for _t, robot, text in recorder.events if robot == 2]
    assert len(errors) == 1 and "RuntimeError: boom" in errors[0]
    poses = sim.world.poses()
    # The crashed robot moved for 5 steps (0.5 s at 0.1 m/s) and then stood still; the others kept going.
    assert poses[2, 0] == pytest.approx(1.8 + 0.05, abs=1e-9)
    assert np.allclose(poses[[0, 1, 3], 0] - np.array([0.0, 0.9, 2.7]), 0.1 * 2.9)
    alive_steps = sum(1 for _t, robot, name, _v in recorder.rows if name == "alive" and robot == 3)
    assert alive_steps == sim.steps_total


def test_the_same_script_error_in_many_robots_is_printed_in_full_once(tmp_path: Path) -> None:
    script = make_script(
        tmp_path,
        """
        def step(robot):
            if robot.step_count == 2:
                raise RuntimeError("needs positioning" if robot.id < 3 else f"robot {robot.id} is odd")
        """,
    )
    said = io.StringIO()
    recorder = Recorder(events_to=said)
    LockstepSim(script, validate(line_config(4)), recorder).run(progress=False)
    lines = said.getvalue().splitlines()
    assert sum("Traceback" in line for line in lines) == 2  # robot 0's error, and robot 3's other one
    assert "[t=0.20 s] robot 1: script error, robot stopped: the same as robot 0's above" in lines
    assert "[t=0.20 s] robot 2: script error, robot stopped: the same as robot 0's above" in lines
    assert any("RuntimeError: robot 3 is odd" in line for line in lines)
    assert all(text.count("\n") > 1 for _t, _robot, text in recorder.events)  # the events keep every traceback whole


HOOK_COUNTER = """
calls = []

def init(robot):
    calls.append("init")

def reset(robot):
    calls.append("reset")

def step(robot):
    robot.log("calls", ",".join(calls))
"""


def test_resetting_the_driver_calls_each_robots_reset_hook(tmp_path: Path) -> None:
    sim = LockstepSim(make_script(tmp_path, HOOK_COUNTER), validate({"run": {"robots": 2, "duration": 0.2}}), Recorder(events_to=None))
    sim.run(progress=False)
    sim.reset()
    assert sim.step_index == 0 and not sim.done
    sim.run(progress=False)
    assert [runtime.module.calls for runtime in sim.runtimes] == [["init", "reset"]] * 2
    assert sim.summary()["steps"] == 2


def test_the_summary_counts_the_messages_robots_queued_and_never_sent(tmp_path: Path) -> None:
    # 300 broadcasts a step do not fit a 1024-byte packet: the out-queue grows with the run, as Buzz's.
    flood = make_script(tmp_path, "def step(robot):\n    for i in range(300):\n        robot.neighbors.broadcast('x', i)\n")
    waiting = {}
    for duration in (2.0, 4.0):
        sim = LockstepSim(flood, validate({**line_config(3), "run": {"robots": 3, "duration": duration}}), Recorder(events_to=None))
        summary = sim.run(progress=False)
        waiting[duration] = summary["messages_waiting"]
        assert waiting[duration] == sum(len(runtime.outbox) for runtime in sim.runtimes) == sum(
            stats.get("messages_waiting", 0) for stats in sim.robot_stats())
    assert waiting[4.0] > 1.9 * waiting[2.0] > 0
    fits = make_script(tmp_path, "def step(robot):\n    robot.neighbors.broadcast('x', 1)\n", "fits.py")
    sim = run(fits, line_config(3))
    assert sim.summary()["messages_waiting"] == 0 and all("messages_waiting" not in stats for stats in sim.robot_stats())


def test_sim_and_launch_write_one_summary() -> None:
    from swarmrt.drivers.live.launcher import Launch

    config = validate({"run": {"robots": 2, "duration": 0.2}})
    sim = LockstepSim(Script.load(SCRIPTS.path("gossip")), config, Recorder(events_to=None))
    lockstep = sim.run(progress=False)
    live = Launch(SCRIPTS.path("gossip"), config, endpoint="tcp/127.0.0.1:1", status_to=None).summary()  # never run
    assert list(lockstep) == [key for key in live if not key.startswith("live_")]
    assert "packets_in_flight" in live


def test_a_run_collects_garbage_less_often_and_restores_the_collector_after(tmp_path: Path) -> None:
    # Short-lived tuples by the thousand per step: CPython's default threshold (700) made
    # collections a third of a decoding run. The run raises it; the caller gets its own back.
    import gc

    from swarmrt.drivers.collector import GEN0_THRESHOLD

    script = make_script(tmp_path, "import gc\n\ndef step(robot):\n    robot.log('gen0', gc.get_threshold()[0])\n")
    before = gc.get_threshold()
    gc.set_threshold(123, before[1], before[2])
    try:
        sim = run(script, line_config(2))
        assert {value for _t, _robot, name, value in sim.recorder.rows if name == "gen0"} == {GEN0_THRESHOLD}
        assert gc.get_threshold() == (123, before[1], before[2])
    finally:
        gc.set_threshold(*before)


# Every robot broadcasts its step number, logs what it heard in the order it heard it, where its
# neighbours are, and wanders.
INBOX = """
heard = []

def init(robot):
    robot.neighbors.listen("k", lambda topic, value, sender: heard.append(f"{sender}:{value}"))

def step(robot):
    robot.log("heard", ",".join(heard))
    heard.clear()
    for n in robot.neighbors:
        robot.log(f"d{n.id}", n.distance)
        robot.log(f"a{n.id}", n.azimuth)
    robot.neighbors.broadcast("k", robot.step_count)
    vx, vy = robot.rng.uniform(-0.2, 0.2, 2)
    robot.set_velocity(vx, vy)
"""


@pytest.mark.parametrize("tree", [
    {"run": {"robots": 8, "duration": 3.0, "seed": 2}},
    {"run": {"robots": 8, "duration": 3.0, "seed": 2}, "link": {"loss": 0.2}},
    {"run": {"robots": 8, "duration": 3.0, "seed": 2}, "link": {"loss": 0.2, "range_noise": 0.01, "bearing_noise": 0.02}},
    {"run": {"robots": 8, "duration": 3.0, "seed": 2}, "link": {"latency": 0.03, "delay": {"max": 0.25, "variable": True}}},
    {"run": {"robots": 8, "duration": 3.0, "seed": 2, "clock_phase": "random"}, "link": {"delay": {"max": 0.25, "variable": True}}},
], ids=["ideal", "aligned with loss", "aligned", "aligned with delays", "phases with delays"])
def test_the_shortcuts_of_aligned_clocks_and_of_no_jitter_give_the_general_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                               tree: dict) -> None:
    """Aligned clocks step every robot at every point without searching for who steps; without
    jitter each inbox is sorted by receiver alone, and without noise too a point's one packet batch
    is scheduled in inbox order, not sorted. The general search and sort give the same run."""
    import swarmrt.drivers.lockstep as lockstep

    def recorded(general: bool) -> tuple[list, dict]:
        sim = LockstepSim(make_script(tmp_path, INBOX), validate(tree), Recorder(events_to=None))
        assert sim._all_step_together == (tree["run"].get("clock_phase", "aligned") == "aligned")
        if general:
            sim._all_step_together = False
        summary = sim.run(progress=False)
        for volatile in ("wall_time", "robot_steps_per_s"):
            summary.pop(volatile)
        return sim.recorder.rows, summary

    shortcut = recorded(general=False)
    inbox_order = lockstep._inbox_order
    mixed = []  # inboxes with deliveries sent at different times: their order needs the arrivals

    def general_order(receivers: np.ndarray, arrivals: np.ndarray, in_arrival_order: bool) -> np.ndarray:
        order = inbox_order(receivers, arrivals, in_arrival_order=False)
        sorted_receivers, sorted_arrivals = receivers[order], arrivals[order]
        mixed.append(bool(((sorted_receivers[1:] == sorted_receivers[:-1]) & (sorted_arrivals[1:] != sorted_arrivals[:-1])).any()))
        return order

    monkeypatch.setattr(lockstep, "_inbox_order", general_order)
    monkeypatch.setattr(lockstep, "_batches_in_inbox_order", lambda link: False)
    assert recorded(general=True) == shortcut
    assert any(mixed) == ("clock_phase" in tree["run"])


def test_each_delivery_carries_its_own_send_time(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Without jitter a delivery arrives at (send time + latency) + its receiver's delay: in the inbox
    columns of a point that joins packets sent at several times, send times and arrivals agree row by row."""
    tree = {"run": {"robots": 8, "duration": 3.0, "seed": 2}, "link": {"latency": 0.03, "delay": {"max": 0.25, "variable": True}}}
    sim = LockstepSim(make_script(tmp_path, INBOX), validate(tree), Recorder(events_to=None))
    due = sim._due
    joined = []

    def checked(point: int, poses: np.ndarray) -> tuple[np.ndarray, ...]:
        columns = due(point, poses)
        receivers, _, _, _, sent, arrivals, _ = columns
        assert arrivals.tobytes() == ((sent + 0.03) + sim.link.receive_delay[receivers]).tobytes()
        joined.append(np.unique(sent).size > 1)
        return columns

    monkeypatch.setattr(sim, "_due", checked)
    sim.run(progress=False)
    assert any(joined)
