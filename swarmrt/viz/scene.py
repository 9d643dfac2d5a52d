"""Geometry every drawing of a run shares (Rerun arena view and matplotlib figures).

Sensing disks: with `metrics.sensing_radius` (m, `--set metrics.sensing_radius=0.5`)
the views draw that disk around every robot (the disks whose union is `covered_area`).
"""

from __future__ import annotations

from typing import Mapping

import matplotlib
import numpy as np
import shapely
from shapely import affinity

from swarmrt.commands import Command, Velocity, Wheels
from swarmrt.config import Circle, Rectangle, WorldConfig

_CIRCLE_SEGMENTS = 16  # per quarter circle, for drawing circular obstacles

# Robot colours (RGBA, 0-255), the same in the Rerun views and the PNG figures: matplotlib's tab20
# without its two reds, which are kept for the epsilon line (no robot's series looks like it).
ROBOT_PALETTE = np.delete(np.array(matplotlib.colormaps["tab20"].colors), [6, 7], axis=0)
EPSILON_COLOR = (214, 39, 40)  # tab:red


def robot_colors(ids) -> np.ndarray:
    """(N, 4) uint8 RGBA colour of each robot id (ROBOT_PALETTE, cycled)."""
    rgb = ROBOT_PALETTE[np.asarray(ids, dtype=np.int64) % len(ROBOT_PALETTE)]
    return np.column_stack((np.rint(rgb * 255), np.full(len(rgb), 255))).astype(np.uint8)


def obstacles(world: WorldConfig) -> list[Rectangle | Circle]:
    """The world's static obstacles; only kinds with an `obstacles` option (pymunk) have any."""
    return list(getattr(world, "obstacles", []))


def arena_outline(world: WorldConfig) -> np.ndarray | None:
    """Closed polyline (5, 2) of the arena walls around [0, w] x [0, h], or None without an arena."""
    if world.arena == "none":
        return None
    width, height = world.arena
    return np.array(shapely.box(0.0, 0.0, width, height).exterior.coords)


def obstacle_outline(obstacle: Rectangle | Circle) -> np.ndarray:
    """Closed polyline (k, 2) of one obstacle (a rectangle rotated by its angle, or a circle)."""
    if isinstance(obstacle, Circle):
        shape = shapely.Point(obstacle.x, obstacle.y).buffer(obstacle.radius, quad_segs=_CIRCLE_SEGMENTS)
    else:
        half_w, half_h = obstacle.width / 2, obstacle.height / 2
        box = shapely.box(obstacle.x - half_w, obstacle.y - half_h, obstacle.x + half_w, obstacle.y + half_h)
        shape = affinity.rotate(box, obstacle.angle, origin=(obstacle.x, obstacle.y), use_radians=True)
    return np.array(shape.exterior.coords)


def command_rows(ids: list[int], commands: Mapping[int, Command]) -> list[float]:
    """vx, vy, in the body frame (True or False) of each robot's command, one row after another in `ids`
    order; zero if none. Flat: numpy converts a list of numbers several times faster than a list of rows.

    `world_velocities` turns them into the world frame: a body-frame velocity is rotated by
    the heading; wheel speeds give their mean forward speed along the heading.
    """
    rows: list[float] = []
    for robot in ids:
        command = commands.get(robot)
        if isinstance(command, Velocity):
            rows += command.vx, command.vy, command.frame == "body"
        elif isinstance(command, Wheels):
            rows += 0.5 * (command.left + command.right), 0.0, True
        else:
            rows += 0.0, 0.0, True
    return rows


def world_velocities(rows: list[float], headings: np.ndarray) -> np.ndarray:
    """`command_rows` (of one step or of many, concatenated) in the world frame, one heading per row."""
    table = np.array(rows, dtype=float).reshape(-1, 3)
    local, body_frame = table[:, :2], table[:, 2] != 0.0
    cos, sin = np.cos(headings), np.sin(headings)
    rotated = np.column_stack((cos * local[:, 0] - sin * local[:, 1], sin * local[:, 0] + cos * local[:, 1]))
    return np.where(body_frame[:, None], rotated, local)
