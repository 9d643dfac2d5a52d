"""Single-integrator velocities to differential-drive wheel speeds (docs/method.md, "Differential drive").

Input-output feedback linearization: the point at distance l ahead of the wheel
axle moves with the commanded velocity u exactly (before limits), because

    v     =  cos(theta) u_x + sin(theta) u_y
    omega = (-sin(theta) u_x + cos(theta) u_y) / l

Wheel speeds over the limit are scaled down together, which keeps the ratio of
the wheels and so the direction the point moves in. Every speed is then
quantized to the motor controller's unit, so a simulated robot receives exactly
the commands a real one would. The pymunk world and the real-robot bridges
both drive through `DiffDrive`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike

from swarmrt.config import Config
from swarmrt.commands import Command, Velocity, Wheels, world_velocity
from swarmrt.bodies.khepera import MAX_WHEEL_SPEED, SPEED_UNIT, WHEEL_DISTANCE


def motor_units(speed: ArrayLike) -> np.ndarray:
    """Wheel speeds (m/s) as the nearest whole motor-controller speed units (what the robot is sent)."""
    return np.rint(np.asarray(speed, dtype=float) / SPEED_UNIT).astype(np.int64)


def quantize(speed: ArrayLike) -> np.ndarray:
    """Wheel speeds (m/s) rounded to what the motor controller can execute (m/s)."""
    return motor_units(speed) * SPEED_UNIT


@dataclass(frozen=True, slots=True)
class DiffDrive:
    """A differential-drive body's limits and its feedback-linearization point.

    projection_distance: l, the controlled point ahead of the axle (m).
    wheel_distance: b (m). max_wheel_speed: limit of each wheel (m/s).
    max_speed: limit of the commanded velocity's norm (m/s), applied before linearization.
    """

    projection_distance: float = 0.05
    wheel_distance: float = WHEEL_DISTANCE
    max_wheel_speed: float = MAX_WHEEL_SPEED
    max_speed: float = MAX_WHEEL_SPEED

    def __post_init__(self) -> None:
        for field in fields(self):
            if not getattr(self, field.name) > 0:
                raise ValueError(f"{field.name} must be > 0, got {getattr(self, field.name)}")

    @classmethod
    def from_config(cls, config: Config) -> DiffDrive:
        """The Khepera IV wheel limit with the run's projection distance, wheel distance and speed clamp."""
        return cls(
            projection_distance=config.control.projection_distance,
            wheel_distance=config.world.wheel_distance,
            max_speed=config.world.max_speed,
        )

    def wheel_speeds(self, velocity: ArrayLike, heading: ArrayLike) -> np.ndarray:
        """Executable wheel speeds (..., 2: left, right, m/s) for world-frame velocities (..., 2) at `heading` (...)."""
        velocity = np.asarray(velocity, dtype=float)
        speed = np.hypot(velocity[..., 0], velocity[..., 1])
        velocity = velocity * (self.max_speed / np.maximum(speed, self.max_speed))[..., None]
        cos, sin = np.cos(heading), np.sin(heading)
        forward = cos * velocity[..., 0] + sin * velocity[..., 1]
        turn = (cos * velocity[..., 1] - sin * velocity[..., 0]) / self.projection_distance
        half_difference = turn * (self.wheel_distance / 2)
        return self.limit(np.stack((forward - half_difference, forward + half_difference), axis=-1))

    def limit(self, wheels: ArrayLike) -> np.ndarray:
        """Wheel speeds (..., 2) scaled together into the wheel limit, then quantized."""
        wheels = np.asarray(wheels, dtype=float)
        fastest = np.abs(wheels).max(axis=-1, keepdims=True)
        return quantize(wheels * (self.max_wheel_speed / np.maximum(fastest, self.max_wheel_speed)))

    def command(self, command: Command, heading: float) -> Wheels:
        """One robot's command as the wheel speeds it executes, given its true `heading`."""
        if isinstance(command, Wheels):
            left, right = self.limit([command.left, command.right])
        elif isinstance(command, Velocity):
            left, right = self.wheel_speeds(np.array(world_velocity(command, heading)), heading)
        else:
            raise ValueError(f"command: expected Wheels or Velocity, got {type(command).__name__}")
        return Wheels(float(left), float(right))
