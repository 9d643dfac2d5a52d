"""When each robot steps: its control slots, the same in the lockstep and the live driver.

Real robots do not tick together: each runs its own loop at `run.rate` with its own phase,
and its crystal runs a little fast or slow. Robot i's k-th step is at true time

    T_i(k) = (k + phase_i) / (rate (1 + drift_i))        rounded to the grid 1 / (rate G)

and in it the robot's own clock (`robot.time`) reads (k + phase_i) / rate. G is the number of
world steps per control period in a fixed-step world (pymunk: `world.physics_hz / run.rate`, 10
by default): the lockstep driver advances the world between robot steps, so a step must fall
on the world's grid. A world that integrates any interval exactly (kinematic) uses G = 10.
phase_i is uniform on {0, 1/G, ..., (G-1)/G} and drift_i uniform in [-clock_drift, clock_drift]
ppm, both drawn per robot from the run seed ("clocks" stream), so a run is reproducible.

`run.clock_phase = "aligned"` without drift is the classic lockstep: G = 1, every phase 0,
T_i(k) = k / rate exactly (the same floats as before phases existed).

A packet arriving at time a is processed in the receiver's first step strictly after a
(`next_step`): with phases a latency below one period sometimes costs a step and sometimes not.
"""

from __future__ import annotations

import math

import numpy as np

from swarmrt.config import Config
from swarmrt.seeding import generator

# Grid points per control period in worlds without a fixed step.
EXACT_WORLD_GRID = 10

# An arrival within this fraction of a grid step of a step time counts as at that step, so
# float rounding of t + L never moves a packet by a whole step.
_TOLERANCE = 1e-9


class RobotClocks:
    """The control slots of every robot of a run (indexed by robot id 0..N-1)."""

    def __init__(self, config: Config) -> None:
        run = config.run
        n = run.robots
        self.rate = run.rate
        aligned = run.clock_phase == "aligned" and run.clock_drift == 0
        # Config guarantees physics_hz / rate is an integer >= 2 whenever the clocks are not aligned.
        physics_hz = getattr(config.world, "physics_hz", None)
        self.grid = 1 if aligned else EXACT_WORLD_GRID if physics_hz is None else round(physics_hz / run.rate)
        rng = generator(run.seed, "clocks")
        self.phase_steps = rng.integers(0, self.grid, n) if run.clock_phase == "random" else np.zeros(n, dtype=np.int64)
        self.speed = 1.0 + 1e-6 * rng.uniform(-run.clock_drift, run.clock_drift, n) if run.clock_drift > 0 else np.ones(n)

    @property
    def phases(self) -> np.ndarray:
        """Each robot's phase, as a fraction of a period in [0, 1)."""
        return self.phase_steps / self.grid

    def grid_index(self, robots: np.ndarray | int, k: np.ndarray | int) -> np.ndarray:
        """The grid step (of 1 / (rate G) s) at which each of `robots` takes its k-th step."""
        if self.grid == 1:  # aligned: step k is grid point k
            return np.array(k, dtype=np.int64)
        exact = (np.asarray(k, dtype=np.int64) * self.grid + self.phase_steps[robots]) / self.speed[robots]
        # Without drift the division is by 1.0 and exact; with it, the step goes to the nearest grid point.
        return np.rint(exact).astype(np.int64)

    def step_time(self, robot: int, k: int) -> float:
        """True time (s since the run's start) of `robot`'s k-th step."""
        return self._grid_point(robot, k) / (self.rate * self.grid)

    def _grid_point(self, robot: int, k: int) -> int:
        """`grid_index` of one robot in Python floats (a live robot asks every step; numpy's
        per-call cost is most of the answer). round() rounds half to even, as np.rint does."""
        return round((k * self.grid + int(self.phase_steps[robot])) / float(self.speed[robot]))

    def clock(self, robot: int, k: int) -> float:
        """What `robot`'s own clock reads in its k-th step: (k + phase) / rate."""
        if self.grid == 1:
            return k / self.rate
        return (k + int(self.phase_steps[robot]) / self.grid) / self.rate

    def next_steps(self, robots: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For each robot, the first k whose step time is strictly after its `t` (up to float
        rounding), and that step's grid index."""
        robots = np.asarray(robots, dtype=np.intp)
        limit = np.asarray(t, dtype=float) * self.rate * self.grid + _TOLERANCE
        if self.grid == 1:  # aligned: step k is grid point k, so the answer is the first k above the limit
            k = np.maximum(np.floor(limit), 0).astype(np.int64)
            k += k <= limit
            return k, k.copy()
        k = np.maximum(np.floor((limit * self.speed[robots] - self.phase_steps[robots]) / self.grid), 0).astype(np.int64)
        # The estimate is the last step at or before t; rounding under drift can be one off either way.
        early = (k > 0) & (self.grid_index(robots, np.maximum(k - 1, 0)) > limit)
        k -= early
        index = self.grid_index(robots, k)
        while (late := index <= limit).any():
            k += late
            index = np.where(late, self.grid_index(robots, k), index)
        return k, index

    def by_next_step(self, robots: np.ndarray, t: np.ndarray) -> list[tuple[int, slice | np.ndarray]]:
        """`robots` (non-empty) grouped by the grid index of their first step strictly after their
        `t` (`next_steps`): (grid index, which of them: a boolean mask, or slice(None) for all),
        ascending."""
        if self.grid == 1:
            # Aligned: every robot's step k is grid index k and the next one follows from the time
            # alone, never decreasing with it, so when the earliest and the latest time share it,
            # every time does (two reductions, not next_steps' dozen array operations).
            first = self.next_step(0, float(np.minimum.reduce(t)))
            if first == self.next_step(0, float(np.maximum.reduce(t))):
                return [(first, slice(None))]
        _, index = self.next_steps(robots, t)
        first, last = int(np.minimum.reduce(index)), int(np.maximum.reduce(index))
        if first == last:
            return [(first, slice(None))]
        return [(point, index == point) for point in np.unique(index).tolist()]

    def next_step(self, robot: int, t: float) -> int:
        """The first k whose step time is strictly after `t` (`next_steps` for one robot, in Python floats)."""
        limit = t * self.rate * self.grid + _TOLERANCE
        if self.grid == 1:  # aligned: next_steps' first k above the limit, without a robot's phase and speed
            return max(math.floor(limit) + 1, 0)
        k = max(math.floor((limit * float(self.speed[robot]) - int(self.phase_steps[robot])) / self.grid), 0)
        if k > 0 and self._grid_point(robot, k - 1) > limit:
            k -= 1
        while self._grid_point(robot, k) <= limit:
            k += 1
        return k
