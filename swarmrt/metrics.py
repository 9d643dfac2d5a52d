"""Swarm-level metrics computed from ground truth (ARGoS's loop functions): what the experimenter sees, not the robots."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.spatial.distance import cdist, pdist

from swarmrt.config import Config
from swarmrt.control.connectivity import pair_indices, pair_lambda2
from swarmrt.control.coverage import arena_polygon, covered_area

_CDIST_MAX_N = 50  # see SwarmMetrics._gaps


class SwarmMetrics:
    """What is recorded every step (call once per control step, in order): true lambda2 (docs/method.md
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

    def __call__(self, poses: np.ndarray) -> dict[str, float]:
        positions = poses[:, :2]
        moved = 0.0
        if self._previous is not None:
            step = positions - self._previous
            # np.linalg.norm(step, axis=1)'s floats, averaged as ndarray.mean does (sum / n) without its Python wrapper.
            moved = float(np.add.reduce(np.sqrt(np.add.reduce(step * step, axis=1))) / len(step))
        self._previous = positions.copy()
        gaps = self._gaps(positions)  # once, for both lambda2 and the closest pair
        values = {
            "lambda2": pair_lambda2(gaps, self.connection_range),
            "min_distance": float(np.minimum.reduce(gaps)) if gaps.size else float("inf"),  # gaps.min() without its wrapper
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
        return cdist(positions, positions).take(_upper_flat(n))


@lru_cache(maxsize=64)
def _upper_flat(n: int) -> np.ndarray:
    """The flat indices of pair_indices(n) in an (n, n) matrix: take() is cheaper than indexing by (i, j)."""
    i, j = pair_indices(n)
    flat = i * n + j
    flat.flags.writeable = False
    return flat
