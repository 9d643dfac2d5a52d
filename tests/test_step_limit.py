"""A script that never returns, exits or leaves bad state behind stops its own robot; the run goes on."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from swarmrt.config import validate
from swarmrt.drivers.lockstep import LockstepSim
from swarmrt.recorder import Recorder
from swarmrt.runtime import Script
from swarmrt.runtime import step_limit
from swarmrt.runtime.step_limit import StepLimit


def run(tmp_path: Path, source: str, workers: int = 1, **run_keys) -> LockstepSim:
    path = tmp_path / "script.py"
    path.write_text(textwrap.dedent(source))
    tree = {"run": {"robots": 3, "duration": 1.0, **run_keys}, "params": {"table": {"seen": []}}}
    sim = LockstepSim(Script.load(path), validate(tree), Recorder(events_to=None), workers=workers)
    try:
        sim.summary_ = sim.run(progress=False)
        sim.stepped = [stats.get("packets_sent", 0) for stats in sim.robot_stats()]
    finally:
        sim.close()
    return sim


@pytest.mark.parametrize("workers", [1, 2])
def test_a_step_that_never_returns_fails_its_robot_at_the_time_limit(tmp_path, workers):
    sim = run(tmp_path, """
        def step(robot):
            if robot.id == 1 and robot.step_count == 3:
                while True:
                    pass
    """, workers=workers, step_time_limit=0.3)
    assert sim.summary_["failed_robots"] == [1] and sim.summary_["script_errors"] == 1
    [(when, robot, text)] = sim.recorder.events
    assert (when, robot) == (0.3, 1) and text.splitlines()[-1].startswith("swarmrt.runtime.step_limit.StepTimeLimit: the step took")
    assert sim.stepped == [10, 3, 10]  # the others went on to the end


def test_a_script_that_exits_ends_its_robot_not_the_run(tmp_path):
    sim = run(tmp_path, """
        import sys

        def step(robot):
            if robot.id == 2 and robot.step_count == 4:
                sys.exit(0)
    """)
    assert sim.summary_["failed_robots"] == [2] and sim.stepped == [10, 10, 4]
    assert sim.recorder.events[0][2].splitlines()[-1] == "SystemExit: 0"


def test_what_a_caught_error_left_behind_fails_its_robot_when_it_goes_out(tmp_path):
    # join() records the membership before the announcement fails; the announcement goes out later.
    sim = run(tmp_path, """
        def init(robot):
            try:
                robot.swarm(2 ** 64).join()
            except Exception:
                pass

        def step(robot):
            pass
    """)
    assert sim.summary_["failed_robots"] == [0, 1, 2] and sim.summary_["steps"] == 10


def test_each_robot_has_its_own_nested_params(tmp_path):
    sim = run(tmp_path, """
        def step(robot):
            robot.params["table"]["seen"].append(robot.id)
            robot.log("seen", len(robot.params["table"]["seen"]))
    """)
    for robot in range(3):
        assert sim.recorder.series("seen", robot)[1] == list(range(1, 11))  # its own appends only


@pytest.mark.parametrize("workers", [1, 2])
def test_a_destroy_that_raises_is_said_and_counted_as_a_steps_error_is(tmp_path, workers):
    sim = run(tmp_path, """
        def step(robot):
            pass

        def destroy(robot):
            if robot.id == 1:
                raise RuntimeError("cannot let go")
    """, workers=workers)
    assert sim.summary_["failed_robots"] == [1] and sim.summary_["script_errors"] == 1
    [(when, robot, text)] = sim.recorder.events
    assert (when, robot) == (1.0, 1) and text.splitlines()[-1] == "RuntimeError: cannot let go"


def test_init_runs_before_the_first_inbox_so_its_listeners_hear_every_message(tmp_path):
    # With random clock phases a robot stepping late in the first period already has the
    # step-0 packets of the robots that stepped before it; Buzz runs init before any of them.
    path = tmp_path / "hello.py"
    path.write_text(textwrap.dedent("""
        def init(robot):
            robot.heard = set()
            robot.neighbors.listen("hello", lambda topic, value, sender: robot.heard.add(sender))

        def step(robot):
            if robot.step_count == 0:
                robot.neighbors.broadcast("hello", robot.id)
            robot.log("heard", len(robot.heard))
    """))
    tree = {"run": {"robots": 4, "duration": 0.5, "clock_phase": "random", "seed": 4}, "world": {"arena": [1.0, 1.0]}}
    sim = LockstepSim(Script.load(path), validate(tree), Recorder(events_to=None))
    sim.run(progress=False)
    assert [sim.recorder.series("heard", robot)[1][-1] for robot in range(4)] == [3, 3, 3, 3]


@pytest.mark.parametrize(("call", "message"), [
    ("robot.neighbors.listen(5, print)", "listen: a topic is a str"),
    ("robot.neighbors.listen('t', 5)", "listen: expected a function, got int 5"),
    ("robot.stigmergy(1).onconflict(5)", "onconflict: expected a function"),
    ("robot.stigmergy(1).onconflictlost(None)", "onconflictlost: expected a function"),
    ("robot.swarm(1).exec(5)", "swarm.exec: expected a function"),
    ("robot.set_velocity('a', 0)", "vx must be a number, got str 'a'"),
    ("robot.set_wheels('0.1', 0.1)", "left must be a number, got str '0.1'"),
    ("robot.set_wheels(True, 0.1)", "left must be a number, got bool True"),
])
def test_a_bad_argument_fails_at_the_call_that_took_it(tmp_path, call, message):
    sim = run(tmp_path, f"""
        def step(robot):
            if robot.id == 0:
                {call}
    """)
    assert sim.summary_["failed_robots"] == [0]
    assert sim.recorder.events[0][2].splitlines()[-1] == f"TypeError: {message}" or message in sim.recorder.events[0][2]


@pytest.fixture
def process_alarm():
    """The process's own SIGALRM handler (a test runner's timeout, say), recording when it fires."""
    fired: list[float] = []
    previous = signal.signal(signal.SIGALRM, lambda *_: fired.append(time.monotonic()))
    try:
        yield fired
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def test_a_step_keeps_the_time_left_on_the_process_own_alarm(process_alarm):
    signal.setitimer(signal.ITIMER_REAL, 5.0)
    with StepLimit(1.0):
        pass
    assert 4.5 < signal.getitimer(signal.ITIMER_REAL)[0] <= 5.0 and not process_alarm
    assert signal.getsignal(signal.SIGALRM) is not step_limit._on_alarm  # its own handler, between steps


# SIGALRM held back through a step that takes its whole limit: its alarm is taken only after the step.
LATE_ALARM = """
import signal, time
from swarmrt.runtime.step_limit import StepLimit

signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGALRM])
with StepLimit(0.05):
    end = time.monotonic() + 0.2
    while time.monotonic() < end:
        pass
signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGALRM])
print("alive")
"""


def test_the_alarm_of_a_step_that_has_just_ended_is_dropped_not_passed_on() -> None:
    # A process without a SIGALRM handler of its own: passed on, the alarm's default action would end it.
    result = subprocess.run([sys.executable, "-c", LATE_ALARM], capture_output=True, text=True, timeout=60)
    assert (result.returncode, result.stdout) == (0, "alive\n"), result.stderr


def test_the_process_own_alarm_due_during_a_step_fires_then_and_the_step_goes_on(process_alarm):
    start = time.monotonic()
    signal.setitimer(signal.ITIMER_REAL, 0.1)
    with StepLimit(5.0):
        while time.monotonic() - start < 0.4:
            pass
    assert len(process_alarm) == 1 and 0.1 <= process_alarm[0] - start < 0.4
    assert signal.getitimer(signal.ITIMER_REAL)[0] == 0.0  # spent, not set again


def test_a_run_with_step_limits_keeps_the_process_alarm_and_its_own_limit(tmp_path, process_alarm):
    start = time.monotonic()
    signal.setitimer(signal.ITIMER_REAL, 0.2)
    sim = run(tmp_path, """
        import time

        def step(robot):
            time.sleep(0.02)
            if robot.id == 1 and robot.step_count == 5:
                while True:
                    pass
    """, step_time_limit=0.3)
    assert len(process_alarm) == 1 and 0.2 <= process_alarm[0] - start < 1.0  # fired in the run, once
    assert sim.summary_["failed_robots"] == [1] and sim.stepped == [10, 5, 10]


# A lockstep run as `swarmrt sim` makes it: no alarm of the process's own, SIGALRM at its default
# (which ends the process), so the robots' limits share one timer (step_limit.shared_timer).
SHARED_TIMER = """
import json, signal, sys, textwrap, time
from pathlib import Path
from swarmrt.config import validate
from swarmrt.drivers.lockstep import LockstepSim
from swarmrt.recorder import Recorder
from swarmrt.runtime import Script

calls = []
setitimer = signal.setitimer
signal.setitimer = lambda *args: calls.append(args) or setitimer(*args)
path = Path(sys.argv[1])
path.write_text(textwrap.dedent('''
    import time

    def step(robot):
        if robot.step_count == 1 and robot.id < 2:
            time.sleep(0.6)  # robots 0 and 1 each take most of the limit, one after the other
        if robot.id == 2 and robot.step_count == 2:
            while True:
                pass
'''))
sim = LockstepSim(Script.load(path), validate({"run": {"robots": 3, "duration": 1.0, "step_time_limit": 1.0}}),
                  Recorder(events_to=None))
summary = sim.run(progress=False)
time.sleep(1.2)  # a timer left running would end this process now
print(json.dumps({"failed": summary["failed_robots"], "stepped": [s.get("packets_sent", 0) for s in sim.robot_stats()],
                  "calls": len(calls), "timer": signal.getitimer(signal.ITIMER_REAL)[0]}))
"""


def test_a_groups_steps_share_one_timer_and_each_keeps_its_own_limit(tmp_path):
    result = subprocess.run([sys.executable, "-c", SHARED_TIMER, str(tmp_path / "script.py")], capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    outcome = json.loads(result.stdout)
    # Robot 1 stepped 0.6 s after robot 0's start and took 0.6 s: past the timer robot 0 set, within its own limit.
    assert outcome["failed"] == [2] and outcome["stepped"] == [10, 10, 2]
    # Per tick one setting and one stop, the timer set again for robot 1 and for robot 2's last step, and two
    # for each destroy (robots 0 and 1; they run one by one): 26. Two per step, as before sharing, would be 48.
    assert outcome["calls"] <= 2 * 10 + 2 + 2 * 2 < 2 * (10 + 10 + 2) + 2 * 2
    assert outcome["timer"] == 0.0  # stopped with the group: the process lived through the sleep after the run
