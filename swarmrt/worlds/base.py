"""The World contract: a simulated world owns many bodies and the simulated time.

A world owns the bodies. The drivers call, once per control step::

    world.apply(commands)   # latest command of each robot
    world.advance(dt)       # move time on by dt seconds
    world.poses()           # (N, 3) array of x, y, theta, rows in `world.ids` order
    world.sensors(id)       # what robot `id` senses now (a plain dict)

Worlds are deterministic given their seed. Units are SI, angles counter-clockwise,
body frame x forward.
"""

from __future__ import annotations

from array import array
from typing import Mapping, Protocol, Sequence

import numpy as np

from swarmrt.commands import STOP, Command, Sensors, Velocity, Wheels, world_velocity


class World(Protocol):
    ids: Sequence[int]
    time: float

    def apply(self, commands: Mapping[int, Command]) -> None: ...

    def advance(self, dt: float) -> None: ...

    def poses(self) -> np.ndarray: ...

    def sensors(self, robot_id: int) -> Sensors: ...

    def metrics(self) -> dict[str, float]:
        """Swarm-level counters the world keeps (e.g. "collisions"; "velocity_without_pose"
        when positioning is off, see `CommandTable`); may be empty."""
        ...


def checked_layout(ids: Sequence[int], initial_poses: np.ndarray) -> tuple[list[int], np.ndarray, dict[int, int]]:
    """(ids, poses as a float (N, 3) copy, id -> row) of a world's robots; ValueError naming what is wrong."""
    poses = np.array(initial_poses, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 3 or len(poses) == 0:
        raise ValueError(f"initial_poses must have shape (N, 3) with N >= 1, got {poses.shape}")
    if len(ids) != len(poses) or len(set(ids)) != len(ids):
        raise ValueError(f"ids must be {len(poses)} distinct robot ids, one per initial pose")
    return list(ids), poses, {robot_id: row for row, robot_id in enumerate(ids)}


class CommandTable:
    """The latest command of every robot, as arrays a world integrates.

    A robot drives either by its wheels (`wheels`: left, right in m/s) or by a
    world-frame velocity (`velocity`, m/s); `drives_wheels` says which, and the
    other array's row is ignored. Robots start at STOP and keep a command until a
    new one comes. A body-frame velocity is turned into the world frame with the
    heading at `update` time: re-rotating it as the robot turns would make a
    sideways command spin the robot at a rate set by the integration step.

    Without positioning a robot does not know its heading in the arena, so a
    world-frame velocity is executed as STOP and counted in `velocity_without_pose`
    (one per command received), as the real robot's bridge does
    (`link_velocity_without_pose`): a script that steers in the world frame without a
    pose stops in simulation as it would on a Khepera IV without motion capture.
    Wheels and body-frame velocities need no heading and are unaffected.
    """

    def __init__(self, ids: Sequence[int], positioning: bool) -> None:
        self._index = {robot_id: row for row, robot_id in enumerate(ids)}
        self._positioning = positioning
        n = len(ids)
        # The arrays are numpy views of Python arrays: update stores a command's numbers by the Python
        # array's item assignment, cheaper than numpy's scalar store (10 velocities: 54 -> 45 k instructions).
        self._drives_wheels = array("b", [1]) * n
        self._wheels = array("d", [0.0]) * (2 * n)  # row by row: left, right
        self._velocity = array("d", [0.0]) * (2 * n)  # row by row: vx, vy
        self.drives_wheels = np.frombuffer(self._drives_wheels, dtype=bool)
        self.wheels = np.frombuffer(self._wheels).reshape(n, 2)
        self.velocity = np.frombuffer(self._velocity).reshape(n, 2)
        self.velocity_without_pose = 0

    def update(self, commands: Mapping[int, Command], headings: np.ndarray) -> None:
        # Headings as Python floats, in one call.
        drives_wheels, wheels, velocity = self._drives_wheels, self._wheels, self._velocity
        headings = headings.tolist()
        for robot_id, command in commands.items():
            row = self._index.get(robot_id)
            if row is None:
                raise ValueError(f"commands: unknown robot id {robot_id}")
            if isinstance(command, Wheels):
                drives_wheels[row] = True
                wheels[2 * row], wheels[2 * row + 1] = command.left, command.right
            elif isinstance(command, Velocity) and command.frame == "world" and not self._positioning:
                drives_wheels[row] = True
                wheels[2 * row], wheels[2 * row + 1] = STOP.left, STOP.right
                self.velocity_without_pose += 1
            elif isinstance(command, Velocity):
                drives_wheels[row] = False
                velocity[2 * row], velocity[2 * row + 1] = world_velocity(command, headings[row])
            else:
                raise ValueError(f"commands[{robot_id}]: expected Wheels or Velocity, got {type(command).__name__}")
