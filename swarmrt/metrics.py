"""Swarm-level metrics computed from ground truth (ARGoS's loop functions): what the experimenter sees, not the robots."""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import cdist, pdist, squareform

from swarmrt.config import Config
from swarmrt.control.connectivity import edge_weights, fiedler_value
from swarmrt.control.coverage import arena_polygon, covered_area

_CDIST_MAX_N = 50  # see SwarmMetrics._gaps


class SwarmMetrics:
    """What is recorded every step (call once per control step, in order): true lambda2 (METHOD.md
    weights at `config.connection_range`), the minimum pairwise distance, `mean_speed` (m/s, the
    robots' mean displacement since the previous step times the rate: what a controller lets the
    swarm actually do); with `metrics.sensing_radius` and an arena (`world.arena`), also
    `covered_area`, the union of the sensing disks clipped to the arena. Nothing here reads the
    script's `[params]`: what a script calls its parameters cannot move the ground truth."""

    def __init__(self, config: Config) -> None:
        self.connection_range = config.connection_range
        self.rate = config.run.rate
        self.sensing_radius = config.metrics.sensing_radius
        arena = config.world.arena
        self.arena = None if arena == "none" or self.sensing_radius is None else arena_polygon(*arena)
        self._previous: np.ndarray | None = None
        self._pairs = np.triu_indices(0, 1)  # (i, j) with i < j, pdist's order, for the last N seen

    def __call__(self, poses: np.ndarray) -> dict[str, float]:
        positions = poses[:, :2]
        moved = 0.0 if self._previous is None else float(np.linalg.norm(positions - self._previous, axis=1).mean())
        self._previous = positions.copy()
        gaps = self._gaps(positions)  # once, for both lambda2 and the closest pair
        values = {
            # Weights of the N(N-1)/2 pairs, then the square matrix: the same entries for half the work.
            "lambda2": fiedler_value(squareform(edge_weights(gaps, self.connection_range))),
            "min_distance": float(gaps.min()) if gaps.size else float("inf"),
            "mean_speed": moved * self.rate,
        }
        if self.arena is not None:
            values["covered_area"] = covered_area(positions, self.sensing_radius, self.arena)
        return values

    def _gaps(self, positions: np.ndarray) -> np.ndarray:
        """pdist(positions); for few robots picked from cdist's matrix (the same floats, a third of
        pdist's per-call cost at ten robots; from about 50 robots pdist is faster)."""
        n = len(positions)
        if n > _CDIST_MAX_N:
            return pdist(positions)
        if len(self._pairs[0]) != n * (n - 1) // 2:
            self._pairs = np.triu_indices(n, 1)
        return cdist(positions, positions)[self._pairs]
