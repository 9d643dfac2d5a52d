"""Voronoi coverage, covered area and the maximum-coverage tool (swarmrt.control.coverage,
swarmrt.experiments.max_coverage)."""

import numpy as np
import pytest
import shapely
from scipy.optimize import approx_fprime

from swarmrt.control.connectivity import algebraic_connectivity
from swarmrt.control.coverage import arena_polygon, covered_area, lloyd_velocity, voronoi_cell
from swarmrt.experiments.max_coverage import _area_and_gradient, max_coverage

# The coverage experiment (docs/method.md).
SIDE, RADIUS, R, EPSILON = 2.3, 0.75, 1.0, 0.3
ARENA = arena_polygon(SIDE, SIDE)
DISK = np.pi * RADIUS**2
# Polygonal disks err by < 1e-7 of a disk per cut (coverage module docstring); 1e-6 leaves room.
AREA_TOLERANCE = 1e-6 * DISK


def segment(h: float) -> float:
    """Area of the part of a disk beyond a chord at distance h from its center."""
    return RADIUS**2 * np.arccos(h / RADIUS) - h * np.sqrt(RADIUS**2 - h**2)


def lens(d: float) -> float:
    """Area shared by two disks whose centers are d apart."""
    return 2 * RADIUS**2 * np.arccos(d / (2 * RADIUS)) - d / 2 * np.sqrt(4 * RADIUS**2 - d**2)


def equilateral(side: float, center=(SIDE / 2, SIDE / 2)) -> np.ndarray:
    angles = np.pi / 2 + 2 * np.pi * np.arange(3) / 3
    return np.asarray(center) + side / np.sqrt(3) * np.column_stack((np.cos(angles), np.sin(angles)))


def centroid(cell) -> np.ndarray:
    return np.asarray(cell.centroid.coords[0])


# --- covered area -----------------------------------------------------------------------------


def test_one_disk_inside_covers_pi_r_squared():
    assert covered_area(np.array([[1.15, 1.15]]), RADIUS, ARENA) == pytest.approx(DISK, abs=AREA_TOLERANCE)


@pytest.mark.parametrize("distance", [0.05, 0.4, 0.9, 1.3, 1.49])
@pytest.mark.parametrize("direction", [0.0, 0.7, 2.0])
def test_two_overlapping_disks_lose_their_lens(distance, direction):
    offset = distance / 2 * np.array([np.cos(direction), np.sin(direction)])
    positions = np.array([2.5, 2.5]) + np.vstack((-offset, offset))
    big_arena = arena_polygon(5.0, 5.0)  # no wall in reach
    assert covered_area(positions, RADIUS, big_arena) == pytest.approx(2 * DISK - lens(distance), abs=AREA_TOLERANCE)


@pytest.mark.parametrize("h", [0.0, 0.1, 0.37, 0.6, 0.74])
def test_disk_crossing_a_wall_loses_a_circular_segment(h):
    for position in ([h, 1.15], [1.15, SIDE - h]):
        area = covered_area(np.array([position]), RADIUS, ARENA)
        assert area == pytest.approx(DISK - segment(h), abs=AREA_TOLERANCE)


@pytest.mark.parametrize("corner_offset", [(0.5, 0.6), (0.7, 0.3), (0.2, 0.74)])
def test_disk_crossing_a_corner_loses_two_segments(corner_offset):
    a, b = corner_offset
    assert a * a + b * b >= RADIUS**2, "the closed form needs the corner outside the disk"
    area = covered_area(np.array([[SIDE - a, b]]), RADIUS, ARENA)
    assert area == pytest.approx(DISK - segment(a) - segment(b), abs=AREA_TOLERANCE)


def test_disk_centered_on_a_corner_keeps_a_quarter():
    assert covered_area(np.array([[0.0, SIDE]]), RADIUS, ARENA) == pytest.approx(DISK / 4, abs=AREA_TOLERANCE)


def test_union_counts_overlap_once_and_stops_at_the_arena():
    apart = np.array([[0.75, 0.75], [1.55, 1.55]])
    assert covered_area(apart, RADIUS, ARENA) == pytest.approx(2 * DISK - lens(0.8 * np.sqrt(2)), abs=AREA_TOLERANCE)
    grid = np.stack(np.meshgrid(np.linspace(0, SIDE, 7), np.linspace(0, SIDE, 7)), axis=-1).reshape(-1, 2)
    assert covered_area(grid, RADIUS, ARENA) == pytest.approx(ARENA.area)
    assert covered_area(np.empty((0, 2)), RADIUS, ARENA) == 0.0


@pytest.mark.parametrize(
    "positions, radius, arena, name",
    [
        (np.zeros((3, 3)), RADIUS, ARENA, "positions"),
        (np.array([[np.nan, 0.0]]), RADIUS, ARENA, "positions"),
        (np.zeros((1, 2)), 0.0, ARENA, "sensing_radius"),
        (np.zeros((1, 2)), RADIUS, shapely.Point(0, 0), "arena"),
    ],
)
def test_covered_area_rejects_bad_input(positions, radius, arena, name):
    with pytest.raises(ValueError, match=name):
        covered_area(positions, radius, arena)


def test_arena_polygon_is_the_rectangle_and_rejects_bad_sides():
    assert arena_polygon(2.0, 3.0).bounds == (0.0, 0.0, 2.0, 3.0)
    with pytest.raises(ValueError, match="height"):
        arena_polygon(2.0, -1.0)


# --- Voronoi cells ----------------------------------------------------------------------------


@pytest.mark.parametrize("others", [np.empty((0, 2)), [], np.array([[0.3, 0.3]]) + [10.0, 0.0]])
def test_robot_with_no_close_others_gets_its_disk_in_the_arena(others):
    inside = voronoi_cell(np.array([1.15, 1.15]), others, ARENA, RADIUS)
    assert inside.area == pytest.approx(DISK, abs=AREA_TOLERANCE)
    on_wall = voronoi_cell(np.array([0.3, 1.15]), others, ARENA, RADIUS)
    assert on_wall.area == pytest.approx(DISK - segment(0.3), abs=AREA_TOLERANCE)


def test_other_at_own_position_is_ignored():
    own = np.array([1.15, 1.15])
    assert voronoi_cell(own, own[None], ARENA, RADIUS).area == pytest.approx(DISK, abs=AREA_TOLERANCE)


def test_two_robots_split_at_the_perpendicular_bisector():
    own, other = np.array([0.8, 1.15]), np.array([1.5, 1.15])
    cell = voronoi_cell(own, other[None], ARENA, RADIUS)
    assert cell.bounds[2] == pytest.approx(1.15)
    assert cell.area == pytest.approx(DISK - segment(0.35), abs=AREA_TOLERANCE)
    mirrored = voronoi_cell(other, own[None], ARENA, RADIUS)
    assert cell.intersection(mirrored).area == pytest.approx(0.0, abs=1e-12)
    assert mirrored.bounds[0] == pytest.approx(1.15)


def test_collinear_robots_get_vertical_strips():
    positions = np.array([[0.5, 1.15], [1.15, 1.15], [1.8, 1.15]])
    strips = [shapely.box(0.0, 0.0, 0.825, SIDE), shapely.box(0.825, 0.0, 1.475, SIDE), shapely.box(1.475, 0.0, SIDE, SIDE)]
    wide_sensing = 10.0  # the disk holds the whole arena: pure Voronoi cells
    for i, strip in enumerate(strips):
        cell = voronoi_cell(positions[i], np.delete(positions, i, axis=0), ARENA, wide_sensing)
        assert cell.symmetric_difference(strip).area == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_cells_match_geos_voronoi_diagram_clipped_to_the_disk(seed):
    rng = np.random.default_rng(seed)
    positions = rng.uniform(0.0, SIDE, size=(7, 2))
    diagram = shapely.voronoi_polygons(shapely.MultiPoint(positions), extend_to=ARENA)
    for i, position in enumerate(positions):
        reference = next(region for region in diagram.geoms if region.contains(shapely.Point(position)))
        disk = shapely.Point(position).buffer(RADIUS, quad_segs=64)
        expected = reference.intersection(ARENA).intersection(disk)
        cell = voronoi_cell(position, np.delete(positions, i, axis=0), ARENA, RADIUS)
        # Different disk polygons (area-matched vs inscribed) differ by ~1e-4 of a disk.
        assert cell.symmetric_difference(expected).area < 2e-4 * DISK


@pytest.mark.parametrize(
    "own, others, radius, name",
    [
        (np.zeros(3), np.empty((0, 2)), RADIUS, "own"),
        (np.zeros(2), np.zeros((2, 3)), RADIUS, "others"),
        (np.zeros(2), np.empty((0, 2)), np.inf, "sensing_radius"),
    ],
)
def test_voronoi_cell_rejects_bad_input(own, others, radius, name):
    with pytest.raises(ValueError, match=name):
        voronoi_cell(own, others, ARENA, radius)


# --- Lloyd ------------------------------------------------------------------------------------


def test_lloyd_velocity_points_at_the_centroid_and_saturates():
    cell = shapely.box(1.0, 1.0, 2.0, 2.0)
    own = np.array([1.4, 1.6])
    np.testing.assert_allclose(lloyd_velocity(own, cell, 0.5, 1.0), [0.05, -0.05])
    capped = lloyd_velocity(np.array([0.0, 1.5]), cell, 2.0, 0.2)
    np.testing.assert_allclose(capped, [0.2, 0.0])
    np.testing.assert_array_equal(lloyd_velocity(own, shapely.Polygon(), 1.0, 0.2), [0.0, 0.0])
    with pytest.raises(ValueError, match="u_max"):
        lloyd_velocity(own, cell, 1.0, -0.2)


@pytest.mark.parametrize("n", [3, 4, 5])
def test_lloyd_converges_to_a_centroidal_configuration(n):
    rng = np.random.default_rng(n)
    positions = rng.uniform(0.2, 0.8, size=(n, 2))  # bunched in a corner
    start_area = covered_area(positions, RADIUS, ARENA)

    def cells(positions):
        return [voronoi_cell(positions[i], np.delete(positions, i, axis=0), ARENA, RADIUS) for i in range(n)]

    for _ in range(400):
        velocities = np.array([lloyd_velocity(p, cell, 1.0, 0.2) for p, cell in zip(positions, cells(positions))])
        positions = positions + 0.1 * velocities
    gaps = [np.linalg.norm(centroid(cell) - p) for p, cell in zip(positions, cells(positions))]
    assert max(gaps) < 3e-3
    assert covered_area(positions, RADIUS, ARENA) > start_area + 1.0


# --- maximum coverage -------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(3))
def test_area_gradient_matches_finite_differences(seed):
    positions = np.random.default_rng(seed).uniform(0.0, SIDE, size=(4, 2))
    area, gradient = _area_and_gradient(positions, RADIUS, ARENA)
    numeric = approx_fprime(positions.ravel(), lambda flat: covered_area(flat.reshape(-1, 2), RADIUS, ARENA), 1e-7)
    assert area == covered_area(positions, RADIUS, ARENA)
    np.testing.assert_allclose(gradient.ravel(), numeric, atol=1e-5)


def test_max_coverage_is_connected_and_between_a_feasible_layout_and_the_unconstrained_optimum():
    area, positions = max_coverage(3, RADIUS, ARENA, R, EPSILON, rng=np.random.default_rng(0), starts=6)
    free_area, free_positions = max_coverage(3, RADIUS, ARENA, R, 0.0, rng=np.random.default_rng(0), starts=6)
    assert positions.shape == (3, 2) and ARENA.covers(shapely.MultiPoint(positions))
    assert algebraic_connectivity(positions, R) >= EPSILON
    assert area == pytest.approx(covered_area(positions, RADIUS, ARENA))
    # Equilateral triangle: lambda2 = 3 a(side), so a = epsilon / 3 fixes the widest feasible side.
    widest_side = np.sqrt(R**2 - np.sqrt(R**4 * np.log1p(EPSILON / 3) / np.log(2.0)))
    triangle = equilateral(widest_side - 1e-6)
    assert algebraic_connectivity(triangle, R) >= EPSILON
    assert area >= covered_area(triangle, RADIUS, ARENA) - 1e-4
    assert free_area > area + 0.5, "dropping the connectivity constraint must let the robots spread"
    assert free_area <= min(ARENA.area, 3 * DISK)


def test_max_coverage_is_deterministic_for_a_seed():
    first = max_coverage(3, RADIUS, ARENA, R, EPSILON, rng=np.random.default_rng(7), starts=2)
    second = max_coverage(3, RADIUS, ARENA, R, EPSILON, rng=np.random.default_rng(7), starts=2)
    assert first[0] == second[0]
    np.testing.assert_array_equal(first[1], second[1])


def test_max_coverage_rejects_non_rectangular_arena_and_bad_counts():
    triangle = shapely.Polygon([(0, 0), (2, 0), (0, 2)])
    with pytest.raises(ValueError, match="arena"):
        max_coverage(3, RADIUS, triangle, R, EPSILON, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="starts"):
        max_coverage(3, RADIUS, ARENA, R, EPSILON, rng=np.random.default_rng(0), starts=0)
