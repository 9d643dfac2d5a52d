"""Without `world.positioning` a simulated robot cannot steer in the world frame, as a real
Khepera IV without motion capture cannot: its bridge stops it and counts
`link_velocity_without_pose`; the worlds stop it and count `velocity_without_pose`."""

from __future__ import annotations

import textwrap
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import pytest

from swarmrt.commands import STOP, Command, Velocity, Wheels
from swarmrt.config import validate
from swarmrt.drivers.lockstep import LockstepSim
from swarmrt.recorder import Recorder
from swarmrt.runtime import Script
from swarmrt.worlds import World, make_world

KINDS = ["kinematic", "pymunk"]
# Far enough apart that no two robots meet in these tests' few seconds.
START = [[1.0, 1.0, 0.3], [3.0, 1.0, 2.0], [2.0, 3.0, -1.0]]
PERIOD = 0.1
COUNTER = "velocity_without_pose"


def make(kind: str, positioning: bool) -> World:
    config = validate({"world": {"kind": kind, "positioning": positioning, "arena": [4.0, 4.0]}})
    return make_world(config, np.array(START))


def drive(world: World, commands: Callable[[int], Mapping[int, Command]], steps: int) -> None:
    """`steps` control periods, applying `commands(k)` at step k, as the drivers do."""
    for k in range(steps):
        world.apply(commands(k))
        world.advance(PERIOD)


@pytest.mark.parametrize("kind", KINDS)
def test_a_world_frame_velocity_without_positioning_stops_the_robot_and_counts_each_command(kind: str) -> None:
    world = make(kind, positioning=False)
    assert world.metrics()[COUNTER] == 0  # there from the start, so a run's metrics always have it
    drive(world, lambda k: {0: Velocity(0.1, 0.05), 1: Velocity(-0.1, 0.0), 2: Velocity(0.0, 0.1)}, steps=20)
    np.testing.assert_allclose(world.poses(), START, atol=1e-12)
    assert world.metrics()[COUNTER] == 3 * 20


@pytest.mark.parametrize("kind", KINDS)
def test_a_moving_robot_commanded_a_world_frame_velocity_stops_as_stop_would(kind: str) -> None:
    def then(last: Command) -> Callable[[int], dict[int, Command]]:
        return lambda k: {row: Wheels(0.2, 0.15) if k < 10 else last for row in range(len(START))}

    world_frame, stopped = make(kind, positioning=False), make(kind, positioning=False)
    drive(world_frame, then(Velocity(0.1, 0.1)), steps=20)
    drive(stopped, then(STOP), steps=20)
    assert np.array_equal(world_frame.poses(), stopped.poses())
    assert np.linalg.norm(stopped.poses()[:, :2] - np.array(START)[:, :2], axis=1).min() > 0.1  # it did drive first
    assert world_frame.metrics()[COUNTER] == 3 * 10 and stopped.metrics()[COUNTER] == 0


@pytest.mark.parametrize("kind", KINDS)
def test_body_frame_velocities_and_wheels_move_as_with_positioning(kind: str) -> None:
    # Robot 2 asks for a world-frame velocity meanwhile: the others must not notice. (Straight
    # ahead: the kinematic world turns a robot to face its motion, so a sideways one circles.)
    commands = {0: Velocity(0.1, 0.0, frame="body"), 1: Wheels(0.1, 0.14), 2: Velocity(0.05, -0.05)}
    without, with_ = make(kind, positioning=False), make(kind, positioning=True)
    drive(without, lambda k: commands, steps=20)
    drive(with_, lambda k: commands, steps=20)
    np.testing.assert_allclose(without.poses()[:2], with_.poses()[:2], rtol=0, atol=1e-12)
    assert np.linalg.norm(without.poses()[:2, :2] - np.array(START)[:2, :2], axis=1).min() > 0.1
    np.testing.assert_allclose(without.poses()[2], START[2], atol=1e-12)  # stopped without positioning
    assert np.linalg.norm(with_.poses()[2, :2] - np.array(START)[2, :2]) > 0.05  # driven with it
    assert without.metrics()[COUNTER] == 20


@pytest.mark.parametrize("kind", KINDS)
def test_with_positioning_a_world_frame_velocity_moves_and_nothing_is_counted(kind: str) -> None:
    world = make(kind, positioning=True)
    drive(world, lambda k: {row: Velocity(0.1, 0.0) for row in range(len(START))}, steps=20)
    assert (world.poses()[:, 0] - np.array(START)[:, 0]).min() > 0.1
    assert COUNTER not in world.metrics()  # a positioning run's metrics are as they were


CRUISE = """
def step(robot):
    robot.set_velocity(0.1, 0.0, frame=robot.params["frame"])
"""


def run(tmp_path: Path, positioning: bool, frame: str) -> tuple[LockstepSim, np.ndarray]:
    script = tmp_path / "cruise.py"
    script.write_text(textwrap.dedent(CRUISE))
    tree = {
        "run": {"robots": 3, "duration": 2.0, "seed": 3},
        "world": {"positioning": positioning, "layout": "explicit", "positions": START},
        "params": {"frame": frame},
    }
    sim = LockstepSim(Script.load(script), validate(tree), Recorder(events_to=None))
    sim.run(progress=False)
    return sim, sim.world.poses()


def test_a_sim_without_positioning_records_how_many_robot_steps_asked_for_the_world_frame(tmp_path: Path) -> None:
    sim, poses = run(tmp_path, positioning=False, frame="world")
    np.testing.assert_allclose(poses, START, atol=1e-12)
    times, counts = sim.recorder.series(COUNTER)
    assert len(times) == sim.step_index == 20
    assert counts == [3 * (k + 1) for k in range(20)]  # every robot, every step, in metrics.csv

    _, moved = run(tmp_path, positioning=False, frame="body")
    _, moved_with_pose = run(tmp_path, positioning=True, frame="body")
    np.testing.assert_allclose(moved, moved_with_pose, rtol=0, atol=1e-12)
    assert np.linalg.norm(moved[:, :2] - np.array(START)[:, :2], axis=1).min() > 0.1

    sim, _ = run(tmp_path, positioning=True, frame="world")
    assert sim.recorder.series(COUNTER) == ([], [])
