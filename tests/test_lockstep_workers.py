"""Robots on worker processes give the one-process run bit for bit, and the workers never outlive it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from swarmrt.bundled import SCRIPTS
from swarmrt.config import validate
from swarmrt.drivers.lockstep import LockstepSim
from swarmrt.drivers import lockstep_workers
from swarmrt.drivers.lockstep_workers import WorkerDied, split_by_x
from swarmrt.recorder import Recorder
from swarmrt.runtime import Script, ScriptError
from live_harness import wait_for
from test_golden import CASES, GOLDEN, run_digest

# Robot 3 raises at its fifth step; robot 5 prints (a worker's stdout carries its protocol).
FAILING = """
def step(robot):
    if robot.id == 3 and robot.step_count == 4:
        raise RuntimeError("robot three gives up")
    if robot.id == 5:
        print("robot five says hello")
    robot.stigmergy(1).put(robot.id, robot.step_count)
    robot.log("known", robot.stigmergy(1).size())
"""

# Random clock phases on the pymunk world, lossy and jittery radio: deliveries spread over
# several grid points and packets heard by both workers at different times.
SPREAD = {
    "run": {"robots": 12, "duration": 3.0, "seed": 7, "clock_phase": "random", "clock_drift": 200},
    "world": {"kind": "pymunk", "arena": [2.0, 2.0]},
    "link": {"loss": 0.1, "jitter": 0.15, "latency": 0.02, "delay": {"max": 0.25, "variable": True}},
}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is gone for our purpose
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _wait_gone(pids: list[int], deadline: float = 20.0) -> bool:
    end = time.monotonic() + deadline
    while time.monotonic() < end:
        if not any(map(_alive, pids)):
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize("case", sorted(CASES))
def test_two_workers_give_the_pinned_run(tmp_path: Path, case: str) -> None:
    assert run_digest(tmp_path, case, workers=2) == GOLDEN[case]


def test_workers_that_decode_what_they_hear_give_the_pinned_run(tmp_path: Path) -> None:
    assert run_digest(tmp_path, "noisy", decode=True, workers=3) == GOLDEN["noisy"]


@pytest.mark.parametrize("workers", [2, 5])
def test_spread_deliveries_on_random_clocks_give_the_one_process_run(tmp_path: Path, workers: int) -> None:
    assert run_digest(tmp_path, SPREAD, workers=workers) == run_digest(tmp_path, SPREAD)


def test_robots_that_drive_give_the_one_process_run(tmp_path: Path) -> None:
    # Commands that move the robots cross back from the workers; the world moves them the same.
    tree = {"run": {"robots": 9, "duration": 3.0, "seed": 4}, "world": {"arena": [1.5, 1.5]}}
    walk = SCRIPTS.path("random_walk")
    assert run_digest(tmp_path, tree, workers=3, script=walk) == run_digest(tmp_path, tree, script=walk)


def test_a_failing_robot_on_a_worker_stops_alone_as_in_one_process(tmp_path: Path, capfd: pytest.CaptureFixture) -> None:
    path = tmp_path / "failing.py"
    path.write_text(textwrap.dedent(FAILING))
    tree = {"run": {"robots": 8, "duration": 2.0}, "world": {"arena": [1.5, 1.5]}}
    runs = {}
    for workers in (1, 2):
        sim = LockstepSim(Script.load(path), validate(tree), Recorder(events_to=None), workers=workers)
        try:
            summary = sim.run(progress=False)
            runs[workers] = (summary["failed_robots"], [(t, r, text.splitlines()[-1]) for t, r, text in sim.recorder.events],
                             sim.recorder.rows, [stats.get("packets_sent", 0) for stats in sim.robot_stats()])
        finally:
            sim.close()
    failed, events, rows, sent = runs[2]
    assert failed == [3]
    assert events == [(0.4, 3, "RuntimeError: robot three gives up")]
    assert sent[3] == 4 and all(count == 20 for i, count in enumerate(sent) if i != 3)
    assert runs[2] == runs[1]
    printed = capfd.readouterr()  # what a robot prints goes to stdout, on a worker as in the lockstep's process
    assert "robot five says hello" in printed.out and "robot five says hello" not in printed.err


def test_reset_and_run_again_is_the_one_process_run(tmp_path: Path) -> None:
    script = Script.load(SCRIPTS.path("gossip"))
    config = validate(CASES["gossip"] | {"run": {"robots": 20, "duration": 1.5, "seed": 2}})
    rows = {}
    for workers in (1, 3):
        sim = LockstepSim(script, config, Recorder(events_to=None), workers=workers)
        try:
            sim.run(progress=False)
            sim.reset()
            sim.recorder = Recorder(events_to=None)
            sim.run(progress=False)
            rows[workers] = (sim.recorder.rows, sim.robot_stats())
        finally:
            sim.close()
    assert rows[3] == rows[1]
    assert rows[1][0]  # the second run recorded


def test_stepping_by_hand_records_each_tick_as_run_does(tmp_path: Path) -> None:
    config = validate({"run": {"robots": 6, "duration": 1.0}, "world": {"arena": [1.0, 1.0]}})
    script = Script.load(SCRIPTS.path("gossip"))
    sim = LockstepSim(script, config, Recorder(events_to=None), workers=2)
    try:
        sim.step()
        sim.step()
        # Nothing of tick 1 waits for tick 2: the swarm's metrics of both ticks are there.
        assert sorted({t for t, robot, name, _ in sim.recorder.rows if name == "lambda2"}) == [0.0, 0.1]
    finally:
        sim.close()


def test_close_ends_the_workers_and_a_closed_sim_says_so() -> None:
    config = validate({"run": {"robots": 4, "duration": 0.5}})
    sim = LockstepSim(Script.load(SCRIPTS.path("gossip")), config, Recorder(events_to=None), workers=2)
    pids = sim._robot_workers.pids
    assert len(pids) == 1 and all(map(_alive, pids))  # group 0 stays in this process
    sim.run(progress=False)
    sim.close()
    assert _wait_gone(pids)
    sim.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        sim.robot_stats()


def test_a_sim_dropped_without_close_ends_its_workers() -> None:
    import gc

    config = validate({"run": {"robots": 4, "duration": 0.5}})
    sim = LockstepSim(Script.load(SCRIPTS.path("gossip")), config, Recorder(events_to=None), workers=2)
    pids = sim._robot_workers.pids
    del sim
    gc.collect()
    assert _wait_gone(pids)


def test_a_killed_worker_is_an_error_naming_it_and_ends_the_others() -> None:
    config = validate({"run": {"robots": 10, "duration": 100.0}})
    sim = LockstepSim(Script.load(SCRIPTS.path("gossip")), config, Recorder(events_to=None), workers=3)
    pids = sim._robot_workers.pids  # groups 1 and 2; group 0 is this process
    try:
        sim.step()
        os.kill(pids[1], signal.SIGKILL)
        with pytest.raises(WorkerDied, match=rf"lockstep worker 2 \(pid {pids[1]}\) exited with code -9"):
            sim.run(progress=False)
        assert _wait_gone(pids)
        assert sim.summary()["robots"] == 10  # what was recorded is still there to write
    finally:
        sim.close()


def test_a_script_that_cannot_load_is_the_same_error_and_leaves_no_worker(tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    # Every robot's instance raises as it loads (Script.load would have refused it: made by hand).
    path = tmp_path / "broken.py"
    bad = Script(path, compile("raise ValueError('no robots today')\n", str(path), "exec"))
    config = validate({"run": {"robots": 4, "duration": 0.5}})
    with pytest.raises(ScriptError) as one:
        LockstepSim(bad, config, Recorder(events_to=None))
    started = []
    popen = subprocess.Popen

    def recording_popen(*args, **kwargs):
        process = popen(*args, **kwargs)
        started.append(process.pid)
        return process

    monkeypatch.setattr(lockstep_workers.subprocess, "Popen", recording_popen)
    with pytest.raises(ScriptError) as two:
        LockstepSim(bad, config, Recorder(events_to=None), workers=3)
    assert str(two.value) == str(one.value) and "no robots today" in str(one.value)
    assert len(started) == 2 and _wait_gone(started)  # workers=3: two worker processes


@pytest.mark.parametrize("workers", [0, 5])
def test_workers_out_of_range_are_refused(workers: int) -> None:
    config = validate({"run": {"robots": 4, "duration": 0.5}})
    with pytest.raises(ValueError, match="workers: between 1 and the 4 robots"):
        LockstepSim(Script.load(SCRIPTS.path("gossip")), config, workers=workers)


def test_robots_split_into_bands_of_starting_x_the_locksteps_own_the_smaller() -> None:
    xs = np.array([5.0, 0.1, 3.0, 2.0, 4.0, 0.5, 1.0])
    groups = split_by_x(xs, 3, first_share=1.0)
    assert sorted(i for group in groups for i in group) == list(range(7))
    assert [len(group) for group in groups] == [2, 3, 2]
    assert [sorted(xs[group].tolist()) for group in groups] == [[0.1, 0.5], [1.0, 2.0, 3.0], [4.0, 5.0]]
    # The lockstep's own group is the smaller (it records while the workers step), never empty.
    assert [len(group) for group in split_by_x(np.arange(200.0), 2)] == [89, 111]
    assert [len(group) for group in split_by_x(np.arange(3.0), 3)] == [1, 1, 1]
    assert [len(group) for group in split_by_x(np.arange(5.0), 4, first_share=0.1)] == [1, 1, 1, 2]


# Every robot marks the file once it has stepped five times: the run is under way on every process.
MARKING = """
from pathlib import Path

def step(robot):
    if robot.step_count == 5:
        Path(robot.params["marks"], str(robot.id)).touch()
"""


STUCK = """
import time
from pathlib import Path

def step(robot):
    if robot.step_count == 3:
        Path(robot.params["marks"], str(robot.id)).touch()
        time.sleep(1000)  # as a call into C that never returns, with a step limit longer than the test
"""


@pytest.mark.slow
@pytest.mark.parametrize(("source", "marked", "interrupts"), [
    (MARKING, 6, 1),  # every robot stepped: Ctrl-C ends the run at the end of the exchange
    (STUCK, 3, 2),  # the first robot of each group (the lockstep's, 2 workers') stuck: the exchange never ends
], ids=["ctrl-c", "twice, workers stuck"])
def test_ctrl_c_stops_a_run_on_workers_cleanly_and_keeps_what_was_recorded(tmp_path: Path, source: str, marked: int,
                                                                          interrupts: int) -> None:
    script, marks, out = tmp_path / "script.py", tmp_path / "marks", tmp_path / "out"
    script.write_text(textwrap.dedent(source))
    marks.mkdir()
    # Its own process group, as a terminal's foreground job: Ctrl-C reaches every process in it.
    sim = subprocess.Popen([sys.executable, "-m", "swarmrt.cli", "sim", str(script), "--robots", "6", "--duration", "10000",
                            "--workers", "3", "--set", f'params.marks="{marks}"', "--set", "run.step_time_limit=1000",
                            "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           start_new_session=True)
    try:
        assert wait_for(lambda: len(list(marks.iterdir())) == marked, timeout=60)
        workers = [int(pid) for pid in Path(f"/proc/{sim.pid}/task/{sim.pid}/children").read_text().split()]
        assert len(workers) == 2
        for _ in range(interrupts):
            time.sleep(0.5)  # the lockstep has taken the one before
            os.killpg(sim.pid, signal.SIGINT)
        _, err = sim.communicate(timeout=60)
    finally:
        if sim.poll() is None:
            sim.kill()
            sim.wait()
    assert sim.returncode == 130, err
    assert err.strip().splitlines()[-1] == "swarmrt: interrupted" and "Traceback" not in err
    assert (out / "metrics.csv").read_text().count("\n") > 6  # the steps before Ctrl-C are there
    assert _wait_gone(workers)

