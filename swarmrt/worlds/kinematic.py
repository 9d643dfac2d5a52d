"""The ideal world: point robots with a heading that do exactly what they are told.

A `Velocity` moves a robot at that velocity (clamped to `world.max_speed`) and
turns it to face the motion; without `world.positioning` a world-frame one stops
the robot instead and is counted (`CommandTable`), as on a real robot without a
pose. `Wheels` drive an exact unicycle: constant wheel speeds trace a circular arc
(or a straight line), integrated in closed form, so the result does not depend on
how `advance` slices time.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from swarmrt.config import Config
from swarmrt.geometry import wrap_angle
from swarmrt.commands import Command, Sensors
from swarmrt.worlds.base import CommandTable, checked_layout

_EPS = np.finfo(float).eps  # what np.sinc puts for 0; sin(eps) / eps is exactly 1
_SPEED_FLOOR = 1e-300  # a velocity's speed below it is taken at it when clamped: no division by 0


class KinematicWorld:
    """Kinematic bodies in an optional rectangular arena [0, w] x [0, h]; no collisions, no noise."""

    def __init__(self, ids: list[int], initial_poses: np.ndarray, config: Config, rng: np.random.Generator) -> None:
        """`rng` is part of the world contract; the ideal world draws nothing from it."""
        self.ids, initial_poses, self._row_of = checked_layout(ids, initial_poses)
        self.time = 0.0
        self._max_speed = config.world.max_speed
        self._wheel_distance = config.world.wheel_distance
        self._positioning = config.world.positioning
        self._arena = None if config.world.arena == "none" else np.array(config.world.arena, dtype=float)
        self._poses = initial_poses
        self._poses[:, 2] = wrap_angle(self._poses[:, 2])
        # Views into _poses (never replaced), kept so advance need not slice it each tick.
        self._xy = self._poses[:, :2]
        self._heading = self._poses[:, 2]
        self._pose_tuples: list[tuple[float, float, float]] | None = None  # the poses for sensors, made once an advance
        self._commands = CommandTable(self.ids, self._positioning)

    def apply(self, commands: Mapping[int, Command]) -> None:
        """Set the command of each robot in `commands`; the others keep theirs."""
        self._commands.update(commands, self._heading)

    def advance(self, dt: float) -> None:
        """Move every robot on by `dt` seconds under its current command."""
        if dt < 0:
            raise ValueError(f"dt must be >= 0, got {dt}")
        heading = self._heading
        wheels = self._commands.drives_wheels
        # Each robot takes one of two motions; a motion nobody takes is not computed (most
        # swarms drive one way), which changes no robot's result.
        n_wheels = np.count_nonzero(wheels)
        if n_wheels:
            wheel_speeds = self._commands.wheels
            left, right = wheel_speeds[:, 0], wheel_speeds[:, 1]
            forward = (left + right) / 2
            turn = (right - left) / self._wheel_distance * dt
            # Exact arc: the chord has length v dt sinc(turn/2) along the mean heading; sinc keeps
            # the straight case (turn = 0) on the same formula without dividing by zero. sinc as
            # np.sinc computes it (pi x, 0 replaced by eps), without its Python wrapper.
            arc = turn / (2 * np.pi)
            arc *= np.pi
            arc[arc == 0] = _EPS
            chord = forward * dt
            chord *= np.sin(arc) / arc
            mean_heading = heading + turn / 2
            wheel_step = np.empty((len(chord), 2))
            np.cos(mean_heading, out=wheel_step[:, 0])
            np.sin(mean_heading, out=wheel_step[:, 1])
            wheel_step *= chord[:, None]
        if n_wheels < len(wheels):
            velocity = self._commands.velocity
            speed = np.hypot(velocity[:, 0], velocity[:, 1])
            # Each robot's clamp factor min(1, max_speed / max(speed, floor)) is exactly 1 when no robot
            # is faster than max_speed (nor the floor): the clamp is computed only when one is (or NaN).
            if not (self._max_speed >= _SPEED_FLOOR and np.maximum.reduce(speed) <= self._max_speed):
                velocity = velocity * np.minimum(1.0, self._max_speed / np.maximum(speed, _SPEED_FLOOR))[:, None]
            velocity_heading = np.arctan2(velocity[:, 1], velocity[:, 0])
            if not np.minimum.reduce(speed) > 0:  # a robot stopped by a velocity keeps its heading
                velocity_heading = np.where(speed > 0, velocity_heading, heading)
            velocity = velocity * dt

        if n_wheels == len(wheels):
            self._xy += wheel_step
            wrap_angle(heading + turn, out=heading)
        elif not n_wheels:
            self._xy += velocity
            wrap_angle(velocity_heading, out=heading)
        else:
            self._xy += np.where(wheels[:, None], wheel_step, velocity)
            wrap_angle(np.where(wheels, heading + turn, velocity_heading), out=heading)
        if self._arena is not None:
            self._xy.clip(0.0, self._arena, out=self._xy)  # the method: np.clip's wrapper costs as much again
        self.time += dt
        self._pose_tuples = None

    def poses(self) -> np.ndarray:
        """(N, 3) copy of x, y, theta, rows in `ids` order."""
        return self._poses.copy()

    def sensors(self, robot_id: int) -> Sensors:
        """The robot's own pose when the world has positioning, else nothing."""
        row = self._row_of.get(robot_id)
        if row is None:
            raise ValueError(f"robot_id: unknown robot id {robot_id}")
        if not self._positioning:
            return {}
        if self._pose_tuples is None:  # every robot's, as Python floats in one call: each robot asks once a step
            self._pose_tuples = list(map(tuple, self._poses.tolist()))
        return {"pose": self._pose_tuples[row]}

    def metrics(self) -> dict[str, float]:
        """Without positioning {"velocity_without_pose": world-frame velocities executed as STOP
        so far, summed over robots}; with it, nothing (the ideal world counts nothing else)."""
        if self._positioning:
            return {}
        return {"velocity_without_pose": self._commands.velocity_without_pose}
