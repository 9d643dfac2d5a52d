"""The largest area N robots can cover while the swarm stays connected (lambda2 >= epsilon).

The coverage experiment (docs/method.md) reports covered area against this maximum. It is a
constrained optimization over the robots' positions:

    maximize covered_area(x)  subject to  lambda2(x) >= epsilon,  x inside the arena,

solved by SLSQP from several random feasible starts; the best local optimum wins. Both
gradients are exact: the area's from the exposed boundary of each disk (forward differences on
the polygonal area are too rough for SLSQP to converge), lambda2's from
swarmrt.control.connectivity. lambda2 is the true one (unmodified distances).

    python -m swarmrt.experiments.max_coverage            # the coverage experiment's parameters
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.optimize
import shapely
from scipy.spatial.distance import pdist, squareform
from shapely.geometry import Polygon

from swarmrt.control.connectivity import algebraic_connectivity, edge_weights, fiedler, lambda2_gradients
from swarmrt.control.coverage import arena_polygon, covered_area, sensing_disks
from swarmrt.seeding import generator

# The optimizer aims this far above epsilon, so that an optimum on the constraint still passes
# the exact check lambda2 >= epsilon after SLSQP's own tolerance.
_LAMBDA2_MARGIN = 1e-6
# Random starts drawn per start before giving up on finding one with lambda2 >= epsilon.
_MAX_DRAWS = 10_000
# Length of SLSQP's first step, as a fraction of R. Its first step follows the raw area gradient
# (about a metre long); a step that long breaks every link, lambda2 and its gradient vanish there,
# and SLSQP never finds its way back.
_FIRST_STEP = 0.1


def _area_and_gradient(positions: np.ndarray, sensing_radius: float, arena: Polygon) -> tuple[float, np.ndarray]:
    """Covered area and its gradient (N, 2) in the positions.

    Moving disk i changes the area only through the part of its boundary that is exposed
    (outside the other disks, inside the arena): d area / d x_i is the integral of the outward
    normal over that part, which for a counter-clockwise chain from P to Q is Q - P turned by
    -90 degrees.
    """
    disks = sensing_disks(positions, sensing_radius)
    gradient = np.zeros_like(positions)
    for i, disk in enumerate(disks):
        exposed = disk.exterior.difference(shapely.union_all(np.delete(disks, i))).intersection(arena)
        for chain in shapely.get_parts(exposed):
            coords = np.asarray(chain.coords)
            if len(coords) < 2:
                continue
            # Overlay does not promise to keep the ring's direction: read it off the first segment.
            radial, tangent = coords[0] - positions[i], coords[1] - coords[0]
            direction = np.sign(radial[0] * tangent[1] - radial[1] * tangent[0])
            chord = coords[-1] - coords[0]
            gradient[i] += direction * np.array([chord[1], -chord[0]])
    return covered_area(positions, sensing_radius, arena), gradient


def _lambda2_and_gradient(positions: np.ndarray, R: float) -> tuple[float, np.ndarray]:
    distances = squareform(pdist(positions))
    lambda2, v2 = fiedler(edge_weights(distances, R))
    return lambda2, lambda2_gradients(positions, distances, v2, R)


def _feasible_start(n: int, bounds: np.ndarray, R: float, epsilon: float, rng: np.random.Generator) -> np.ndarray:
    """Positions uniform in the arena, redrawn until the true lambda2 reaches epsilon."""
    for _ in range(_MAX_DRAWS):
        positions = rng.uniform(bounds[0], bounds[1], size=(n, 2))
        if algebraic_connectivity(positions, R) >= epsilon + _LAMBDA2_MARGIN:
            return positions
    raise RuntimeError(f"no start with lambda2 >= {epsilon} in {_MAX_DRAWS} uniform draws; is epsilon reachable?")


def max_coverage(
    n: int,
    sensing_radius: float,
    arena: Polygon,
    R: float,
    epsilon: float,
    *,
    rng: np.random.Generator,
    starts: int = 20,
) -> tuple[float, np.ndarray]:
    """Best covered area (m^2) and its (n, 2) positions over `starts` local optimizations.

    arena must be an axis-aligned rectangle (positions are bounded by it). R is the
    communication range of the lambda2 weights; epsilon = 0 drops the connectivity constraint
    (lambda2 >= 0 always holds). The returned configuration has true lambda2 >= epsilon.
    Deterministic for a given rng state.
    """
    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"n must be a positive number of robots, got {n!r}")
    if not (isinstance(arena, Polygon) and arena.equals(shapely.box(*arena.bounds)) and arena.area > 0):
        raise ValueError(f"arena must be an axis-aligned rectangular shapely Polygon, got {arena!r}")
    if not (np.isfinite(epsilon) and epsilon >= 0):
        raise ValueError(f"epsilon must be a non-negative finite lambda2 bound, got {epsilon!r}")
    if not (isinstance(starts, (int, np.integer)) and starts >= 1):
        raise ValueError(f"starts must be a positive count, got {starts!r}")
    corners = np.reshape(arena.bounds, (2, 2))
    bounds = scipy.optimize.Bounds(np.tile(corners[0], n), np.tile(corners[1], n))

    def connectivity_slack(flat: np.ndarray) -> float:
        return _lambda2_and_gradient(flat.reshape(n, 2), R)[0] - epsilon - _LAMBDA2_MARGIN

    def connectivity_slack_gradient(flat: np.ndarray) -> np.ndarray:
        return _lambda2_and_gradient(flat.reshape(n, 2), R)[1].ravel()

    constraints = [{"type": "ineq", "fun": connectivity_slack, "jac": connectivity_slack_gradient}] if epsilon > 0 else []
    best_area, best_positions = -np.inf, None
    for _ in range(starts):
        start = _feasible_start(n, corners, R, epsilon, rng)
        slope = float(np.linalg.norm(_area_and_gradient(start, sensing_radius, arena)[1]))
        scale = _FIRST_STEP * R / slope if slope > 0 else 1.0

        def scaled_negative_area(flat: np.ndarray) -> tuple[float, np.ndarray]:
            area, gradient = _area_and_gradient(flat.reshape(n, 2), sensing_radius, arena)
            return -scale * area, -scale * gradient.ravel()

        result = scipy.optimize.minimize(
            scaled_negative_area, start.ravel(), jac=True, method="SLSQP", bounds=bounds, constraints=constraints
        )
        positions = np.clip(result.x.reshape(n, 2), corners[0], corners[1])
        area = covered_area(positions, sensing_radius, arena)
        if area > best_area and algebraic_connectivity(positions, R) >= epsilon:
            best_area, best_positions = area, positions
    if best_positions is None:
        raise RuntimeError(f"no start of {starts} ended with lambda2 >= {epsilon}")
    return best_area, best_positions


def main(argv: list[str] | None = None) -> int:
    """Print the maximum covered area and its configuration, with and without the constraint."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=3, help="robots [3]")
    parser.add_argument("--sensing-radius", type=float, default=0.75, help="m [0.75]")
    parser.add_argument("--width", type=float, default=2.3, help="arena width, m [2.3]")
    parser.add_argument("--height", type=float, default=2.3, help="arena height, m [2.3]")
    parser.add_argument("--R", type=float, default=1.0, help="communication range, m [1.0]")
    parser.add_argument("--epsilon", type=float, default=0.3, help="lambda2 bound [0.3]")
    parser.add_argument("--starts", type=int, default=20, help="random starts [20]")
    parser.add_argument("--seed", type=int, default=0, help="seed [0]")
    args = parser.parse_args(argv)
    arena = arena_polygon(args.width, args.height)
    for label, epsilon in (("lambda2 >= epsilon", args.epsilon), ("unconstrained", 0.0)):
        began = time.perf_counter()
        rng = generator(args.seed, "max_coverage")
        area, positions = max_coverage(args.n, args.sensing_radius, arena, args.R, epsilon, rng=rng, starts=args.starts)
        elapsed = time.perf_counter() - began
        lambda2 = algebraic_connectivity(positions, args.R)
        print(
            f"{label} (epsilon = {epsilon}): area {area:.4f} of {arena.area:.4f} m^2, "
            f"lambda2 {lambda2:.6f}, {elapsed:.1f} s"
        )
        print("  positions (m):", np.array2string(positions, precision=4, separator=", ").replace("\n", ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
