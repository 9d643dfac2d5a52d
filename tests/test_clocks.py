"""Per-robot clock phases and drift (swarmrt.drivers.clocks): the same slots in lockstep and live."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

from swarmrt.config import ConfigError, load_config, validate
from swarmrt.drivers.clocks import EXACT_WORLD_GRID, RobotClocks
from swarmrt.drivers.live.robot_process import RobotProcess
from swarmrt.drivers.live.session import Keys
from swarmrt.drivers.lockstep import LockstepSim
from swarmrt.recorder import Recorder
from swarmrt.runtime import Script

# Every robot broadcasts its step number; each step it logs the latest number heard from each robot.
HEARD = """
heard = {}

def init(robot):
    robot.neighbors.listen("k", lambda topic, value, sender: heard.__setitem__(sender, value))

def step(robot):
    for sender, k in heard.items():
        robot.log(f"from{sender}", k)
    robot.neighbors.broadcast("k", robot.step_count)
    robot.log("time", robot.time)
"""


def run(tmp_path: Path, robots: int, duration: float = 2.0, **run_options) -> LockstepSim:
    path = tmp_path / "heard.py"
    path.write_text(textwrap.dedent(HEARD))
    latency = run_options.pop("latency", 0.0)
    tree = {
        "run": {"robots": robots, "duration": duration, "seed": 3, **run_options},
        "world": {"layout": "explicit", "positions": [[0.1 * i, 0.0, 0.0] for i in range(robots)]},
        "link": {"latency": latency},
    }
    sim = LockstepSim(Script.load(path), validate(tree), Recorder(events_to=None))
    sim.run(progress=False)
    return sim


def lags(sim: LockstepSim, receiver: int, sender: int) -> np.ndarray:
    """Receiver's step count minus the latest step count it processed from `sender`, step by step."""
    heard = [(t, v) for t, r, name, v in sim.recorder.rows if r == receiver and name == f"from{sender}"]
    times = [t for t, r, name, _ in sim.recorder.rows if r == receiver and name == "time"]
    k_of = {t: k for k, t in enumerate(times)}
    return np.array([k_of[t] - v for t, v in heard])


def test_aligned_clocks_are_the_classic_grid() -> None:
    clocks = RobotClocks(load_config(None, ["run.robots=3"]))
    assert clocks.grid == 1 and clocks.phases.tolist() == [0, 0, 0]
    for k in (0, 1, 7, 123):
        assert clocks.step_time(2, k) == clocks.clock(2, k) == k / 10.0  # the very floats of k / rate
    # A packet arriving at a slot is processed in the next one; just after a slot, in the next too.
    assert clocks.next_steps(np.array([0, 1, 2]), np.array([0.1, 0.1000001, 0.0999]))[0].tolist() == [2, 2, 1]


def test_random_phases_are_seeded_on_the_world_grid_and_clocks_read_own_time() -> None:
    config = load_config(None, ["run.robots=8", 'run.clock_phase="random"', "run.seed=5"])
    clocks, again = RobotClocks(config), RobotClocks(config)
    assert clocks.grid == 10  # EXACT_WORLD_GRID for the kinematic world
    np.testing.assert_array_equal(clocks.phase_steps, again.phase_steps)
    assert len(set(clocks.phase_steps.tolist())) > 1 and set(clocks.phase_steps.tolist()) <= set(range(10))
    for robot in range(8):
        assert clocks.step_time(robot, 4) == pytest.approx((4 + clocks.phases[robot]) / 10.0, abs=1e-12)
        assert clocks.clock(robot, 4) == pytest.approx(clocks.step_time(robot, 4), abs=1e-12)
    other = RobotClocks(load_config(None, ["run.robots=8", 'run.clock_phase="random"', "run.seed=6"]))
    assert other.phase_steps.tolist() != clocks.phase_steps.tolist()


def test_drift_moves_true_step_times_but_not_the_robots_own_clock() -> None:
    clocks = RobotClocks(load_config(None, ["run.robots=4", "run.clock_drift=1000"]))
    assert np.all(np.abs(clocks.speed - 1.0) <= 1e-3) and len(set(clocks.speed.tolist())) == 4
    k = 5000  # 500 s: at up to 1000 ppm a clock is up to 0.5 s off
    for robot in range(4):
        true = clocks.step_time(robot, k)
        assert true == pytest.approx(k / 10.0 / clocks.speed[robot], abs=0.5 / 100)  # on the 10 ms grid
        assert clocks.clock(robot, k) == k / 10.0
        assert clocks.step_time(robot, clocks.next_step(robot, true)) > true >= clocks.step_time(robot, clocks.next_step(robot, true) - 1)


def test_clock_options_are_validated() -> None:
    with pytest.raises(ConfigError, match="clock_phase"):
        load_config(None, ['run.clock_phase="jittery"'])
    with pytest.raises(ConfigError, match="clock_drift"):
        load_config(None, ["run.clock_drift=-1"])
    with pytest.raises(ConfigError, match="multiple"):
        load_config(None, ['run.clock_phase="random"', "run.rate=30", 'world.kind="pymunk"'])  # 100 Hz / 30 Hz is no grid
    # A kinematic world integrates any interval exactly: its grid is EXACT_WORLD_GRID points per period.
    assert RobotClocks(load_config(None, ['run.clock_phase="random"', "run.rate=30"])).grid == EXACT_WORLD_GRID


def test_phased_lockstep_is_deterministic(tmp_path: Path) -> None:
    first = run(tmp_path, 5, clock_phase="random", clock_drift=200, latency=0.03)
    second = run(tmp_path, 5, clock_phase="random", clock_drift=200, latency=0.03)
    assert first.recorder.rows == second.recorder.rows
    assert first.world.poses().tolist() == second.world.poses().tolist()


def test_a_latency_below_one_period_costs_a_step_for_some_phase_pairs_only(tmp_path: Path) -> None:
    """0.05 s at 10 Hz: a packet sent at the sender's slot arrives half a period later and waits for
    the receiver's first slot strictly after that. It costs one more step than zero latency
    exactly when the receiver's phase is 1..5 grid points (of 10 ms) after the sender's."""
    robots = 6
    instant = run(tmp_path, robots, clock_phase="random")
    delayed = run(tmp_path, robots, clock_phase="random", latency=0.05)
    phases = instant.clocks.phase_steps
    costs = []
    for receiver in range(robots):
        for sender in range(robots):
            if receiver == sender:
                continue
            extra = lags(delayed, receiver, sender)[-10:] - lags(instant, receiver, sender)[-10:]
            expected = 1 if 1 <= (phases[receiver] - phases[sender]) % 10 <= 5 else 0
            assert extra.tolist() == [expected] * 10, (receiver, sender, phases[receiver], phases[sender])
            costs.append(expected)
    assert 0 < sum(costs) < len(costs), "both cases must occur"


def test_with_aligned_clocks_a_latency_below_one_period_costs_nothing(tmp_path: Path) -> None:
    instant, delayed = run(tmp_path, 3), run(tmp_path, 3, latency=0.05)
    for receiver, sender in ((0, 1), (2, 0)):
        np.testing.assert_array_equal(lags(delayed, receiver, sender), lags(instant, receiver, sender))


def test_live_robot_process_uses_the_lockstep_slots(tmp_path: Path) -> None:
    path = tmp_path / "heard.py"
    path.write_text(textwrap.dedent(HEARD))
    config = load_config(None, ["run.robots=6", 'run.clock_phase="random"', "run.clock_drift=50", "run.seed=9", 'world.kind="pymunk"'])
    sim_clocks = RobotClocks(config)
    for robot in range(6):
        process = RobotProcess(robot, Script.load(path), config, "tcp/127.0.0.1:1", Keys())
        for k in (0, 1, 9, 250):
            assert process.slot_time(k) == sim_clocks.step_time(robot, k)
            assert process.clocks.clock(robot, k) == sim_clocks.clock(robot, k)


@pytest.mark.parametrize("run_options", [{}, {"clock_phase": "random"}, {"clock_phase": "random", "clock_drift": 80.0}],
                         ids=["aligned", "phases", "phases and drift"])
def test_one_robots_slots_are_the_swarms_slots_for_it(run_options) -> None:
    """The live robot's scalar `next_step` and `step_time` give what the lockstep's vectorized ones give."""
    clocks = RobotClocks(validate({"run": {"robots": 6, "seed": 9, **run_options}, "world": {"kind": "pymunk"}}))
    rng = np.random.default_rng(4)
    robots, times = rng.integers(0, 6, 3000), np.concatenate([rng.uniform(0, 1e4, 2000), rng.integers(0, 10000, 1000) / 100])
    steps, index = clocks.next_steps(robots, times)
    assert [clocks.next_step(int(r), float(t)) for r, t in zip(robots, times)] == steps.tolist()
    assert [clocks.step_time(int(r), int(k)) for r, k in zip(robots, steps)] == (index / (clocks.rate * clocks.grid)).tolist()


@pytest.mark.parametrize("run_options", [{}, {"clock_phase": "random"}, {"clock_phase": "random", "clock_drift": 80.0}],
                         ids=["aligned", "phases", "phases and drift"])
def test_grouping_by_next_step_is_next_steps_grouped(run_options) -> None:
    """`by_next_step` (with aligned clocks from the earliest and latest time alone, when they share
    a step) puts each robot where `next_steps` puts it, whether the times fall in one step or in several."""
    clocks = RobotClocks(validate({"run": {"robots": 6, "seed": 9, **run_options}, "world": {"kind": "pymunk"}}))
    rng = np.random.default_rng(5)
    spreads = [0.0, 1e-12, 0.03, 0.25, 3.0]
    starts = [2.0, 2.0999999999, 4.1 - 1e-10, 7.3]  # with aligned clocks: on a step, just below one, within the tolerance
    cases = [(robots, start + spread * rng.random(40)) for robots in (rng.integers(0, 6, 40), np.full(40, 2))
             for start in starts for spread in spreads]
    for robots, times in cases:
        _, index = clocks.next_steps(robots, times)
        expected = {point: (index == point).tolist() for point in np.unique(index).tolist()}
        grouped = clocks.by_next_step(robots, times)
        assert [point for point, _ in grouped] == sorted(expected)
        for point, chosen in grouped:
            mask = np.zeros(40, dtype=bool)
            mask[chosen] = True
            assert mask.tolist() == expected[point]
    several = sum(len(clocks.by_next_step(robots, times)) > 1 for robots, times in cases)
    assert 0 < several < len(cases)  # both cases: one step for all and several
