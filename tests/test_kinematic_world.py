import math

import numpy as np
import pytest

from swarmrt.config import validate
from swarmrt.commands import STOP, Velocity, Wheels
from swarmrt.worlds import make_world
from swarmrt.worlds.kinematic import KinematicWorld

WHEEL_DISTANCE = 0.1054
MAX_SPEED = 0.813


def make(poses, **world) -> KinematicWorld:
    poses = np.array(poses, dtype=float)
    config = validate({"world": world})
    return KinematicWorld(list(range(10, 10 + len(poses))), poses, config, np.random.default_rng(0))


def run(world: KinematicWorld, commands, steps: list[float]) -> None:
    world.apply(commands)
    for dt in steps:
        world.advance(dt)


def test_make_world_builds_the_kinematic_world():
    world = make_world(validate({}), np.zeros((3, 3)))
    assert isinstance(world, KinematicWorld)
    assert world.ids == [0, 1, 2]


def test_straight_wheels_move_along_the_heading():
    heading = math.pi / 6
    world = make([[1.0, 2.0, heading]])
    run(world, {10: Wheels(0.1, 0.1)}, [0.3, 0.7, 1.0])
    np.testing.assert_allclose(world.poses()[0], [1 + 0.2 * math.cos(heading), 2 + 0.2 * math.sin(heading), heading], atol=1e-12)
    assert world.time == pytest.approx(2.0)


def test_wheels_trace_the_exact_arc_whatever_the_time_slicing():
    x0, y0, theta0 = 0.5, -1.0, 2.5
    left, right, duration = 0.05, 0.15, 3.0
    speed, turn_rate = (left + right) / 2, (right - left) / WHEEL_DISTANCE
    theta = theta0 + turn_rate * duration
    expected = [
        x0 + speed / turn_rate * (math.sin(theta) - math.sin(theta0)),
        y0 - speed / turn_rate * (math.cos(theta) - math.cos(theta0)),
        math.remainder(theta, 2 * math.pi),
    ]
    for steps in ([duration], [0.1] * 30, [1.7, 0.05, 1.25]):
        world = make([[x0, y0, theta0]])
        run(world, {10: Wheels(left, right)}, steps)
        np.testing.assert_allclose(world.poses()[0], expected, atol=1e-12)



def test_wheel_step_is_the_sinc_chord_bit_for_bit():
    # advance computes np.sinc inline; straight (turn 0, sinc's special case) and turning robots.
    poses = np.array([[0.5, 0.5, 0.3], [0.2, 0.8, -2.0], [0.1, 0.1, 3.0], [0.7, 0.3, 1.0]])
    wheels = [(0.1, 0.1), (0.05, 0.15), (0.0, 0.0), (-0.2, 0.1)]
    world = make(poses)
    run(world, {10 + i: Wheels(*w) for i, w in enumerate(wheels)}, [0.1])
    left, right = np.array(wheels).T
    turn = (right - left) / WHEEL_DISTANCE * 0.1
    chord = (left + right) / 2 * 0.1 * np.sinc(turn / (2 * np.pi))
    mean_heading = poses[:, 2] + turn / 2
    expected_xy = poses[:, :2] + np.column_stack((chord * np.cos(mean_heading), chord * np.sin(mean_heading)))
    np.testing.assert_array_equal(world.poses()[:, :2], expected_xy)

def test_opposite_wheels_turn_in_place():
    world = make([[1.0, 1.0, 0.0]])
    run(world, {10: Wheels(-0.1, 0.1)}, [0.5] * 4)
    expected_theta = math.remainder(0.2 / WHEEL_DISTANCE * 2.0, 2 * math.pi)
    np.testing.assert_allclose(world.poses()[0], [1.0, 1.0, expected_theta], atol=1e-12)


def test_velocity_moves_exactly_and_faces_the_motion():
    world = make([[0.0, 0.0, 0.0]])
    run(world, {10: Velocity(-0.1, 0.2)}, [0.5, 0.5])
    np.testing.assert_allclose(world.poses()[0], [-0.1, 0.2, math.atan2(0.2, -0.1)], atol=1e-12)


def test_velocity_is_clamped_to_max_speed_keeping_direction():
    world = make([[0.0, 0.0, 0.0]])
    run(world, {10: Velocity(3.0, 4.0)}, [1.0])
    np.testing.assert_allclose(world.poses()[0], [0.6 * MAX_SPEED, 0.8 * MAX_SPEED, math.atan2(4, 3)], atol=1e-12)


def test_body_frame_velocity_is_rotated_by_the_heading():
    world = make([[0.0, 0.0, math.pi / 2], [0.0, 0.0, 0.0]])
    run(world, {10: Velocity(0.1, 0.0, "body"), 11: Velocity(0.0, 0.1, "body")}, [1.0])
    np.testing.assert_allclose(world.poses(), [[0.0, 0.1, math.pi / 2], [0.0, 0.1, math.pi / 2]], atol=1e-12)


def test_zero_velocity_keeps_the_heading():
    world = make([[0.3, 0.4, -2.0]])
    run(world, {10: Velocity(0.0, 0.0)}, [1.0])
    np.testing.assert_allclose(world.poses()[0], [0.3, 0.4, -2.0])


def test_robots_start_stopped_and_keep_their_last_command():
    world = make([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
    world.advance(1.0)
    np.testing.assert_array_equal(world.poses()[:, :2], [[0.0, 0.0], [5.0, 0.0]])
    world.apply({10: Velocity(0.1, 0.0), 11: Wheels(0.2, 0.2)})
    world.advance(1.0)
    world.apply({11: STOP})
    world.advance(1.0)
    np.testing.assert_allclose(world.poses()[:, :2], [[0.2, 0.0], [5.2, 0.0]], atol=1e-12)


def test_mixed_commands_match_robots_simulated_alone():
    rng = np.random.default_rng(7)
    poses = rng.uniform(-1, 1, (6, 3))
    commands = [Wheels(0.1, 0.3), Velocity(0.2, -0.1), Wheels(-0.2, 0.1), Velocity(0.5, 0.9, "body"), STOP, Wheels(0.4, 0.4)]
    together = make(poses)
    run(together, {10 + i: c for i, c in enumerate(commands)}, [0.1] * 5)
    for i, command in enumerate(commands):
        alone = make(poses[i : i + 1])
        run(alone, {10: command}, [0.1] * 5)
        np.testing.assert_allclose(together.poses()[i], alone.poses()[0], atol=1e-12)


def test_arena_clamps_positions():
    world = make([[0.9, 0.5, 0.0], [0.1, 0.5, 0.0]], arena=[1.0, 2.0])
    run(world, {10: Velocity(0.5, 0.0), 11: Velocity(-0.5, 0.5)}, [1.0])
    np.testing.assert_allclose(world.poses()[:, :2], [[1.0, 0.5], [0.0, 1.0]], atol=1e-12)


def test_unbounded_world_lets_robots_go_anywhere():
    world = make([[0.0, 0.0, 0.0]])
    run(world, {10: Velocity(-0.5, -0.5)}, [2.0])
    np.testing.assert_allclose(world.poses()[0, :2], [-1.0, -1.0])


def test_theta_stays_wrapped():
    world = make([[0.0, 0.0, 3.0 * math.pi]])
    assert world.poses()[0, 2] == pytest.approx(math.pi)
    run(world, {10: Wheels(-0.3, 0.3)}, [0.1] * 50)
    thetas = world.poses()[:, 2]
    assert np.all((thetas > -math.pi) & (thetas <= math.pi))


def test_sensors_report_pose_only_with_positioning():
    assert make([[1.0, 2.0, 0.5]]).sensors(10) == {"pose": (1.0, 2.0, 0.5)}
    assert make([[1.0, 2.0, 0.5]], positioning=False).sensors(10) == {}


def test_sensors_report_the_pose_of_the_latest_advance():
    # The poses are made Python floats once an advance, for all robots, at the first robot's ask.
    world = make([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]])
    for step in range(3):
        for robot, row in ((11, 1), (10, 0), (11, 1)):
            assert world.sensors(robot) == {"pose": tuple(world.poses()[row].tolist())}
        world.apply({10: Velocity(0.1, 0.02 * step), 11: Wheels(0.1, 0.2)})
        world.advance(0.1)


def test_velocity_step_is_the_general_formula_bit_for_bit():
    """advance clamps only when a robot is faster than max_speed and picks between the new and the
    old heading only when one is stopped: whichever runs, the poses are the general formula's."""
    rng = np.random.default_rng(3)
    poses = rng.uniform(-1, 1, (5, 3))
    slow = rng.uniform(-0.3, 0.3, (5, 2))
    cases = {"slow": slow, "one too fast": np.vstack([slow[:4], [[3.0, -4.0]]]),
             "one stopped": np.vstack([[[0.0, 0.0]], slow[1:]]), "both": np.vstack([[[0.0, 0.0]], slow[1:4], [[3.0, -4.0]]])}
    for name, velocity in cases.items():
        world = make(poses)
        before = world.poses()
        run(world, {10 + i: Velocity(vx, vy) for i, (vx, vy) in enumerate(velocity.tolist())}, [0.1])
        speed = np.hypot(velocity[:, 0], velocity[:, 1])
        clamped = velocity * np.minimum(1.0, MAX_SPEED / np.maximum(speed, 1e-300))[:, None]
        heading = np.where(speed > 0, np.arctan2(clamped[:, 1], clamped[:, 0]), before[:, 2])
        expected = np.column_stack((before[:, :2] + clamped * 0.1, np.pi - np.mod(np.pi - heading, 2 * np.pi)))
        assert world.poses().tobytes() == expected.tobytes(), name


def test_poses_are_a_copy_and_metrics_empty():
    world = make([[1.0, 2.0, 0.5]])
    world.poses()[0, 0] = 99.0
    assert world.poses()[0, 0] == 1.0
    assert world.metrics() == {}


def test_bad_inputs_name_the_argument():
    world = make([[0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="commands"):
        world.apply({99: STOP})
    with pytest.raises(ValueError, match="commands"):
        world.apply({10: (0.1, 0.1)})
    with pytest.raises(ValueError, match="robot_id"):
        world.sensors(99)
    with pytest.raises(ValueError, match="dt"):
        world.advance(-0.1)
    with pytest.raises(ValueError, match="ids"):
        KinematicWorld([1, 1], np.zeros((2, 3)), validate({}), np.random.default_rng(0))
    with pytest.raises(ValueError, match="initial_poses"):
        KinematicWorld([1, 2], np.zeros((2, 2)), validate({}), np.random.default_rng(0))
