"""A rigid-body world of Khepera IV robots in pymunk (`world.kind = "pymunk"`).

Each robot is a dynamic disc driven top-down, as in pymunk's tank example and
ARGoS's dynamics2d differential steering: a kinematic control body moves at the
velocity the wheels ask for, and a pivot joint and a gear joint tie the robot to
it. The joints' force and torque bounds stand for the wheels' grip, so a robot
accelerates realistically, pushes and can be pushed, and stops at walls.

Geometry: `world.arena = [w, h]` puts static walls around [0, w] x [0, h];
obstacles are static rectangles (centre `x, y`, `width` along the rectangle's
own x axis, turned by `angle` about the centre) and circles.

Time: `advance(dt)` runs round(dt * physics_hz) fixed steps of 1 / physics_hz,
so `time` moves in whole physics steps. Commands are turned into wheel speeds
once per `advance` (what a robot's controller would send at the control rate)
and held during it.

Sensors (`sensors(id)`):
  "proximity": 8 infrared readings, `khepera.IR_ANGLES` order, each the distance (m)
      from the body surface to the nearest wall, obstacle or robot along the
      sensor's ray, or `khepera.IR_RANGE` (0.12) when nothing is in range; 0 when touching.
  "encoders": wheel encoder counts (left, right) of the wheel travel along the heading.
  "odometry": (x, y, theta) dead-reckoned from the encoders, in the robot's start frame.
  "pose": the true (x, y, theta), only when `world.positioning` is true.
Without it a world-frame `Velocity` stops the robot and is counted (`CommandTable`),
as the real robot's bridge does: the robot knows no heading in the arena frame.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np
import pymunk
import pymunk.batch

from swarmrt.config import Circle, Config, Rectangle
from swarmrt.bodies.diffdrive import DiffDrive
from swarmrt.geometry import wrap_angle
from swarmrt.commands import Command, Sensors
from swarmrt.worlds.base import CommandTable, checked_layout
from swarmrt.bodies.khepera import BODY_RADIUS, ENCODER_PULSE, IR_ANGLES, IR_RANGE, MASS, dead_reckon

FRICTION = 0.7  # the robot's; static shapes use 1 so that robot-wall contacts get exactly this
MAX_FORCE = 1.5  # N, the wheels' grip on the floor
MAX_TORQUE = 1.5  # N m
# pymunk's default slop (0.1) is meant for pixels; robots may overlap this much (m) before contacts push back.
COLLISION_SLOP = 0.5e-3
WALL_THICKNESS = 0.1  # m, thick enough that no robot tunnels through in one step

_FIELDS = pymunk.batch.BodyFields
_STATE_FIELDS = _FIELDS.ANGLE | _FIELDS.POSITION | _FIELDS.VELOCITY | _FIELDS.ANGULAR_VELOCITY
_STEER_FIELDS = _FIELDS.VELOCITY | _FIELDS.ANGULAR_VELOCITY


def _columns(layout: pymunk.batch.Layout, *fields: pymunk.batch.BodyFields) -> list[int]:
    """Column of each component of `fields`, in that order, in a record of `layout`."""
    columns: list[int] = []
    for field in fields:
        offset, size = layout[field]
        columns.extend(range(offset, offset + size))
    return columns


_STATE_LAYOUT = pymunk.batch.get_body_layout(_STATE_FIELDS)
_STEER_LAYOUT = pymunk.batch.get_body_layout(_STEER_FIELDS)
_ANGLE, _X, _Y = _columns(_STATE_LAYOUT, _FIELDS.ANGLE, _FIELDS.POSITION)
_POSITION = [_X, _Y]
# Velocity x, y and angular velocity: where they are in a state record and in a steering record.
_STATE_VELOCITY = _columns(_STATE_LAYOUT, _FIELDS.VELOCITY, _FIELDS.ANGULAR_VELOCITY)
_STEER_VX, _STEER_VY, _STEER_SPIN = _columns(_STEER_LAYOUT, _FIELDS.VELOCITY, _FIELDS.ANGULAR_VELOCITY)


class PymunkWorld:
    """Khepera IV robots with real collisions, infrared sensors and wheel encoders."""

    def __init__(self, ids: list[int], initial_poses: np.ndarray, config: Config, rng: np.random.Generator) -> None:
        """`rng` is part of the world contract; this world has no noise and draws nothing from it."""
        self.ids, initial_poses, self._index = checked_layout(ids, initial_poses)
        self.time = 0.0
        self._drive = DiffDrive.from_config(config)
        self._wheel_distance = config.world.wheel_distance
        self._positioning = config.world.positioning
        self._physics_hz = config.world.physics_hz
        self._physics_steps = 0
        self._collisions = 0

        self._space = pymunk.Space()
        self._space.collision_slop = COLLISION_SLOP
        self._space.on_collision(begin=self._count_contact)
        # Each robot's disc has a group of its own, so the robot's sensor rays (same filter) pass through it.
        self._filters = [pymunk.ShapeFilter(group=row + 1) for row in range(len(initial_poses))]
        robots = [self._add_robot(pose, shape_filter) for pose, shape_filter in zip(initial_poses, self._filters)]
        if config.world.arena != "none":
            self._add_walls(*config.world.arena)
        for obstacle in config.world.obstacles:
            self._add_obstacle(obstacle)

        # Bodies are read and steered in batch, in pymunk's own body order; find each robot's rows.
        self._state_buffer = pymunk.batch.Buffer()
        pymunk.batch.get_space_bodies(self._space, pymunk.batch.BodyFields.BODY_ID, self._state_buffer)
        body_ids = np.frombuffer(self._state_buffer.int_buf(), dtype=np.uintp)
        row_of_body = {body_id: row for row, body_id in enumerate(body_ids)}
        self._robot_rows = np.array([row_of_body[robot.id] for robot, _ in robots])
        self._control_rows = np.array([row_of_body[control.id] for _, control in robots])
        self._steer_records = np.zeros((len(row_of_body), _STEER_LAYOUT.float_stride))
        self._steer_buffer = pymunk.batch.Buffer()
        self._steer_buffer.set_float_buf(self._steer_records)
        self._read_state()

        n = len(self.ids)
        self._commands = CommandTable(self.ids, self._positioning)
        self._wheel_travel = np.zeros((n, 2))  # m, along the heading, since the start
        self._encoders = np.zeros((n, 2), dtype=np.int64)
        self._odometry = np.zeros((n, 3))

    def _add_robot(self, pose: np.ndarray, shape_filter: pymunk.ShapeFilter) -> tuple[pymunk.Body, pymunk.Body]:
        robot = pymunk.Body()
        robot.position = float(pose[0]), float(pose[1])
        robot.angle = float(pose[2])
        disc = pymunk.Circle(robot, BODY_RADIUS)
        disc.mass = MASS
        disc.friction = FRICTION
        disc.filter = shape_filter
        control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        control.position = robot.position
        control.angle = robot.angle
        # max_bias = 0: the joints only match velocities, they never pull the robot back onto the control body.
        grip = pymunk.PivotJoint(control, robot, (0, 0), (0, 0))
        grip.max_bias = 0
        grip.max_force = MAX_FORCE
        turn_grip = pymunk.GearJoint(control, robot, 0.0, 1.0)
        turn_grip.max_bias = 0
        turn_grip.max_force = MAX_TORQUE
        self._space.add(robot, disc, control, grip, turn_grip)
        return robot, control

    def _add_walls(self, width: float, height: float) -> None:
        # Capsules centred half a thickness outside the arena, so their inner faces lie on its edges.
        half = WALL_THICKNESS / 2
        left, bottom, right, top = -half, -half, width + half, height + half
        corners = [(left, bottom), (right, bottom), (right, top), (left, top)]
        for start, end in zip(corners, corners[1:] + corners[:1]):
            self._add_static(pymunk.Segment(self._space.static_body, start, end, half))

    def _add_obstacle(self, obstacle: Rectangle | Circle) -> None:
        if isinstance(obstacle, Circle):
            shape = pymunk.Circle(self._space.static_body, obstacle.radius, (obstacle.x, obstacle.y))
        else:
            corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * (obstacle.width / 2, obstacle.height / 2)
            cos, sin = np.cos(obstacle.angle), np.sin(obstacle.angle)
            corners = corners @ np.array([[cos, sin], [-sin, cos]]) + (obstacle.x, obstacle.y)
            shape = pymunk.Poly(self._space.static_body, corners.tolist())
        self._add_static(shape)

    def _add_static(self, shape: pymunk.Shape) -> None:
        shape.friction = 1.0
        self._space.add(shape)

    def _count_contact(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        self._collisions += 1

    def _read_state(self) -> None:
        """Fetch every body's state; keep the robots' (angle, x, y, ...) and everyone's velocities."""
        self._state_buffer.clear()
        pymunk.batch.get_space_bodies(self._space, _STATE_FIELDS, self._state_buffer)
        records = np.frombuffer(self._state_buffer.float_buf()).reshape(-1, _STATE_LAYOUT.float_stride)
        self._robot_state = records[self._robot_rows]
        # The batch setter writes every body, so the robots' own velocities must be written back unchanged.
        self._steer_records[:, [_STEER_VX, _STEER_VY, _STEER_SPIN]] = records[:, _STATE_VELOCITY]

    def apply(self, commands: Mapping[int, Command]) -> None:
        """Set the command of each robot in `commands`; the others keep theirs."""
        self._commands.update(commands, self._robot_state[:, _ANGLE])

    def advance(self, dt: float) -> None:
        """Run round(dt * physics_hz) physics steps under the current commands."""
        if dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        heading = self._robot_state[:, _ANGLE]
        wheels = np.where(
            self._commands.drives_wheels[:, None],
            self._drive.limit(self._commands.wheels),
            self._drive.wheel_speeds(self._commands.velocity, heading),
        )
        forward = wheels.mean(axis=1)
        turn_rate = (wheels[:, 1] - wheels[:, 0]) / self._wheel_distance
        self._steer_records[self._control_rows, _STEER_SPIN] = turn_rate
        step = 1 / self._physics_hz
        for _ in range(round(dt * self._physics_hz)):
            before = self._robot_state
            # pymunk moves bodies before it solves the joints, so the velocity set now carries the robot
            # through the next step. Aim it at the heading halfway through that step: the robot then moves
            # along the chords of the wheels' arc instead of sliding sideways off it.
            heading = before[:, _ANGLE] + turn_rate * (1.5 * step)
            self._steer_records[self._control_rows, _STEER_VX] = forward * np.cos(heading)
            self._steer_records[self._control_rows, _STEER_VY] = forward * np.sin(heading)
            pymunk.batch.set_space_bodies(self._space, _STEER_FIELDS, self._steer_buffer)
            self._space.step(step)
            self._read_state()
            self._count_wheel_travel(before)
            self._physics_steps += 1
        self.time = self._physics_steps / self._physics_hz
        self._update_odometry()

    def _count_wheel_travel(self, before: np.ndarray) -> None:
        # Wheels only roll along the heading: sideways pushes do not turn them.
        turn = self._robot_state[:, _ANGLE] - before[:, _ANGLE]
        mean_heading = before[:, _ANGLE] + turn / 2
        shift = self._robot_state[:, _POSITION] - before[:, _POSITION]
        along = shift[:, 0] * np.cos(mean_heading) + shift[:, 1] * np.sin(mean_heading)
        half_difference = turn * (self._wheel_distance / 2)
        self._wheel_travel[:, 0] += along - half_difference
        self._wheel_travel[:, 1] += along + half_difference

    def _update_odometry(self) -> None:
        encoders = np.floor(self._wheel_travel / ENCODER_PULSE).astype(np.int64)
        travel = (encoders - self._encoders) * ENCODER_PULSE
        self._odometry = dead_reckon(self._odometry, travel[:, 0], travel[:, 1], self._wheel_distance)
        self._encoders = encoders

    def poses(self) -> np.ndarray:
        """(N, 3) x, y, theta, rows in `ids` order."""
        return np.column_stack((self._robot_state[:, _POSITION], wrap_angle(self._robot_state[:, _ANGLE])))

    def sensors(self, robot_id: int) -> Sensors:
        """Proximity, encoders, odometry, and the true pose when the world has positioning."""
        row = self._index.get(robot_id)
        if row is None:
            raise ValueError(f"robot_id: unknown robot id {robot_id}")
        x, y = self._robot_state[row, _POSITION]
        heading = self._robot_state[row, _ANGLE]
        readings: Sensors = {
            "proximity": self._proximity(row, x, y, heading),
            "encoders": tuple(self._encoders[row].tolist()),
            "odometry": tuple(self._odometry[row].tolist()),
        }
        if self._positioning:
            readings["pose"] = (float(x), float(y), float(wrap_angle(heading)))
        return readings

    def _proximity(self, row: int, x: float, y: float, heading: float) -> list[float]:
        reach = BODY_RADIUS + IR_RANGE
        sensor_filter = self._filters[row]
        if self._space.point_query_nearest((x, y), reach, sensor_filter) is None:
            return [IR_RANGE] * len(IR_ANGLES)
        # Rays start at the centre, not the rim, so a shape pressed into the rim still reads 0.
        angles = heading + IR_ANGLES
        ends = np.column_stack((x + reach * np.cos(angles), y + reach * np.sin(angles))).tolist()
        readings = []
        for end in ends:
            hit = self._space.segment_query_first((x, y), end, 0.0, sensor_filter)
            distance = IR_RANGE if hit is None else hit.alpha * reach - BODY_RADIUS
            readings.append(min(max(distance, 0.0), IR_RANGE))
        return readings

    def metrics(self) -> dict[str, float]:
        """{"collisions": contacts started so far (robot-robot and robot-wall/obstacle)}, and without
        positioning "velocity_without_pose": world-frame velocities executed as STOP so far, summed over robots."""
        if self._positioning:
            return {"collisions": self._collisions}
        return {"collisions": self._collisions, "velocity_without_pose": self._commands.velocity_without_pose}
