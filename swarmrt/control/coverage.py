"""Voronoi coverage (Lloyd's algorithm) and the covered-area metric (docs/method.md, "Coverage").

Each robot's cell is the set of arena points within its sensing disk that are closer to it than
to any robot it knows of; it moves toward the cell's centroid. The swarm's covered area is the
area of the union of the sensing disks, clipped to the arena.

Disks are regular 256-gons scaled so that their area is exactly pi r^2 (an inscribed 256-gon
would be 1.0e-4 short). A disk cut by a wall or by another disk then errs by less than 1e-7 of
pi r^2 per cut (measured against closed forms, see tests/test_coverage.py).
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Point, Polygon

# Segments per quarter circle: 256 vertices per disk. covered_area of 50 robots takes 2-3.5 ms on
# this machine (2 cores); 32 saves little (2.6 ms), 128 costs 6 ms for no visible gain.
_QUAD_SEGMENTS = 64

_unit_polygon = Point(0.0, 0.0).buffer(1.0, quad_segs=_QUAD_SEGMENTS)
# Area-preserving polygon: its vertices lie slightly outside the unit circle, its edge midpoints
# slightly inside, so the errors of a clipped piece mostly cancel instead of adding up short.
_UNIT_DISK = np.asarray(_unit_polygon.exterior.coords) * np.sqrt(np.pi / _unit_polygon.area)


def arena_polygon(width: float, height: float) -> Polygon:
    """The rectangular arena [0, width] x [0, height] (m)."""
    if not (np.isfinite(width) and width > 0):
        raise ValueError(f"width must be a positive finite length, got {width!r}")
    if not (np.isfinite(height) and height > 0):
        raise ValueError(f"height must be a positive finite length, got {height!r}")
    return shapely.box(0.0, 0.0, width, height)


def _check_radius(sensing_radius: float) -> None:
    if not (np.isfinite(sensing_radius) and sensing_radius > 0):
        raise ValueError(f"sensing_radius must be a positive finite length, got {sensing_radius!r}")


def _check_arena(arena: Polygon) -> None:
    if not isinstance(arena, Polygon) or arena.is_empty or not arena.is_valid:
        raise ValueError(f"arena must be a valid, non-empty shapely Polygon, got {arena!r}")


def _points(values: np.ndarray, name: str) -> np.ndarray:
    points = np.asarray(values, dtype=float)
    if points.size == 0:
        points = points.reshape(0, 2)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"{name} must be a (k, 2) array of positions, got shape {points.shape}")
    if not np.isfinite(points).all():
        raise ValueError(f"{name} must be finite, got {points!r}")
    return points


def _point(value: np.ndarray, name: str) -> np.ndarray:
    point = np.asarray(value, dtype=float)
    if point.shape != (2,) or not np.isfinite(point).all():
        raise ValueError(f"{name} must be a finite (2,) position, got {value!r}")
    return point


def sensing_disks(centers: np.ndarray, sensing_radius: float) -> np.ndarray:
    """Array (N,) of shapely Polygons: the sensing disk at each of the (N, 2) `centers`."""
    centers = _points(centers, "centers")
    _check_radius(sensing_radius)
    return shapely.polygons(centers[:, None, :] + sensing_radius * _UNIT_DISK[None])


def voronoi_cell(
    own: np.ndarray, others: np.ndarray, arena: Polygon, sensing_radius: float
) -> shapely.Geometry:
    """The Voronoi cell of `own` among `others`, clipped to `arena` and own's sensing disk.

    own: (2,) position; others: (k, 2) world-frame positions of the robots it knows of (k may be
    0). Others farther than 2 sensing_radius cannot cut the disk and are skipped; an other at
    own's exact position has no bisector and is skipped too. The result is a Polygon (in a
    non-convex arena possibly a MultiPolygon); it has no area only when own stands so far outside
    the arena that the part of the arena its disk reaches is all closer to others.
    """
    own = _point(own, "own")
    others = _points(others, "others")
    _check_arena(arena)
    _check_radius(sensing_radius)
    offsets = others - own
    separation = np.hypot(offsets[:, 0], offsets[:, 1])
    cutting = (separation > 0) & (separation < 2 * sensing_radius)
    toward = offsets[cutting] / separation[cutting, None]
    across = toward @ np.array([[0.0, 1.0], [-1.0, 0.0]])
    midpoints = own + 0.5 * offsets[cutting]
    # Own's side of each bisector as a rectangle on the midpoint: every point of the disk lies
    # within 2 r of the midpoint (midpoint within r of own), so 2 r each way covers the disk.
    reach = 2.0 * sensing_radius
    shells = np.stack(
        (
            midpoints + reach * across,
            midpoints + reach * (across - toward),
            midpoints - reach * (across + toward),
            midpoints - reach * across,
        ),
        axis=1,
    )
    disk = sensing_disks(own[None], sensing_radius)[0]
    return shapely.intersection_all([arena, disk, *shapely.polygons(shells)])


def lloyd_velocity(own: np.ndarray, cell: shapely.Geometry, gain: float, u_max: float) -> np.ndarray:
    """Desired velocity (2,) toward the centroid of `cell`: gain (centroid - own), norm at most u_max.

    A cell without area (no arena in sight) gives zero velocity.
    """
    own = _point(own, "own")
    if not (np.isfinite(gain) and gain >= 0):
        raise ValueError(f"gain must be a non-negative finite number, got {gain!r}")
    if not (np.isfinite(u_max) and u_max >= 0):
        raise ValueError(f"u_max must be a non-negative finite speed, got {u_max!r}")
    if cell.area == 0:
        return np.zeros(2)
    centroid = cell.centroid
    velocity = gain * (np.array([centroid.x, centroid.y]) - own)
    speed = np.hypot(*velocity)
    return velocity * (u_max / speed) if speed > u_max else velocity


def covered_area(positions: np.ndarray, sensing_radius: float, arena: Polygon) -> float:
    """Area (m^2) of the union of the sensing disks at (N, 2) `positions`, clipped to `arena`."""
    _check_arena(arena)
    disks = sensing_disks(_points(positions, "positions"), sensing_radius)
    return float(shapely.union_all(disks).intersection(arena).area)
