"""The decentralized connectivity / collision CBF quadratic program of docs/method.md, solved with OSQP.

Each robot owns one `ConnectivityQP`, set up once and re-solved every control step with the new
data and OSQP's warm start. Variables: the robot's velocity u (2,). Rows of the constraint matrix:

    0              connectivity   grad . u >= -(lambda2 - epsilon) * share
    1 .. capacity  more connectivity rows (one per extra eigenvalue, if any), then
                   collision      2 (x_i - x_j) . u >= -gamma (d_ij^2 - d_min^2) / 2, one per neighbor
                                  (with a margin, or a neighbour's position of known age: see
                                  `_collision_bounds`)
    then `sides`   speed polygon  n_k . u <= u_max cos(pi / sides), inscribed in |u| <= u_max

Each connectivity and collision row is scaled to unit length before it reaches OSQP, so every
bound and every violation is a distance in velocity space (m/s).

Below epsilon (h = lambda2 - epsilon < 0) the docs/method.md row asks lambda2 to rise at the rate -h,
the class-K function alpha(h) = h, whatever the robot can do. With `alpha="saturated"` (default)
a robot is asked at most what it can deliver: its connectivity bound is capped at the speed
polygon's reach along the row, max over u in the polygon of grad . u / |grad|, i.e.
alpha_i(h) = max(h, -|grad_i| reach_i / share), reach_i that speed for robot i's own gradient. An
extended class-K function saturated at the robot's own limit: where the docs/method.md row was
feasible for the speed polygon it is unchanged (a bound is capped only where it exceeded what
any command could give), and below epsilon lambda2 still rises as fast as the limits allow.
`alpha="identity"` is the docs/method.md row everywhere.

The QP always answers with the least-violating command, in this order of priority (`Regime`):

    EXACT      the exact CBF QP above is feasible: its optimum (`QPResult.saturated` says
               whether a connectivity bound was capped). Below epsilon the cap is the fastest
               rise the speed polygon allows, and when the collision rows block that, the fastest
               rise they leave, never below 0 (`collision_limited`; the command is then the
               relaxed one, which is what the robot can do; a robot its collision rows force to
               lower lambda2 is relaxed).
    RELAXED    it is not (with alpha="identity": h < 0 and the speed box cannot make lambda2
               rise fast enough, a robot with a tiny gradient; with either alpha: collision rows
               that block every command meeting the connectivity row): among the commands that keep the
               collision and speed rows, those that miss the connectivity rows by the least
               (the largest violation over the rows is minimal: lambda2 climbs as fast as the
               limits allow), and of those the closest to u_des.
    SQUEEZED   even the collision rows and the speed polygon have no common point (the robot is
               already inside d_min of neighbours on several sides): first the worst collision
               violation is made as small as the speed polygon allows, then the connectivity
               violation, then the distance to u_des. The robot moves out of the squeeze as well
               as its speed allows. Zero velocity is a candidate, so the worst collision violation
               is never worse than stopping's; stopping would hold it while the neighbours come.
    STOPPED    no answer: the data are not finite; zero velocity, as docs/method.md asks ("the robot
               must not move blindly").

Below all of these ranks the collision margin's push-back (`_collision_bounds`): in every regime but
stopped the command is moved as far out of the band as the rows above leave room for (then the
closest to u_des), so it never changes a step's regime.

With `fallback="stop"` an infeasible exact QP gives STOPPED, as in the paper.

The relaxed problems are lexicographic linear programs in the plane, solved exactly by
enumerating vertices (`_lexicographic`): no iterations and no penalty weight to tune (OSQP, an
ADMM solver, stalled at its iteration limit on slack formulations of them). Feasibility is
checked the same way before OSQP is asked: OSQP solves the exact QP only when it has a
solution (it used to spend up to thousands of iterations proving an infeasible one), and a
saturated problem, whose feasible set can be a single vertex of the polygon where ADMM
converges slowly, is solved by the same exact geometry.

OSQP fixes the sparsity pattern at setup while the neighbor count changes every step, so the
collision rows are preallocated (dense pattern) and unused ones are disabled with bounds
-inf..inf; only when a step brings more neighbors than the capacity is the problem rebuilt, with
the capacity doubled, so a rebuild is rare and never limits the neighbor count.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Literal

import numpy as np
import osqp
import scipy.sparse

from swarmrt.control.connectivity import pair_indices

_VARIABLES = 2
_RHO = 0.1  # OSQP's default ADMM step, restored on a cold restart
# Feasibility slack of the exact geometry of the relaxed problems (m/s, unit rows): float rounding only.
_GEOMETRY_TOLERANCE = 1e-9


class Regime(IntEnum):
    """Which problem gave a robot's command; logged each step as the number (`qp_regime`)."""

    EXACT = 0
    RELAXED = 1
    SQUEEZED = 2
    STOPPED = 3


FALLBACKS = ("relax", "stop")  # what an infeasible exact QP gives (ConnectivityQP's fallback)
ALPHAS = ("saturated", "identity")  # the connectivity row's class-K function below epsilon (ConnectivityQP's alpha)

# The legend of `qp_regime` (docs/connectivity.md, the viewer's panel title).
REGIME_NAMES = {regime.value: regime.name.lower() for regime in Regime}


@dataclass(frozen=True)
class QPResult:
    """Outcome of one QP solve.

    regime: see `Regime`. u satisfies every row within tolerance for EXACT; the collision and
    speed rows for RELAXED; the speed rows for SQUEEZED; u is zero for STOPPED.
    violation: how far u misses the connectivity rows (m/s, 0 for EXACT).
    saturated: a connectivity bound was capped at what the speed polygon allows (alpha="saturated").
    collision_limited: and capped further, at what the collision rows leave inside the polygon.
    """

    u: np.ndarray
    regime: Regime
    connectivity_active: bool
    iterations: int
    violation: float = 0.0
    saturated: bool = False
    collision_limited: bool = False


class ConnectivityQP:
    """Per-robot CBF-QP: stay close to u_des while keeping lambda2 >= epsilon and avoiding collisions.

    n_robots: swarm size N; the connectivity constraint's default share is 1/N.
    gamma: collision CBF gain (1/s). Default 5: with u_max = 0.2 m/s and d_min = 0.25 m the
        collision rows start to bite only inside about 0.34 m, and at 10 Hz gamma * dt = 0.5 < 1,
        so one discrete step cannot overshoot the barrier (it would for gamma * dt >= 1).
    d_min: minimum inter-robot distance (m). u_max: speed bound (m/s).
    epsilon: default connectivity margin, used when `solve` gets epsilon=None.
    sides: sides of the regular polygon approximating |u| <= u_max (inscribed: never exceeds it).
    max_neighbors: initial collision-row capacity (grows automatically).
    tolerance: constraint violation accepted from OSQP, and the slack under which the
        connectivity constraint counts as active; both measured as distances in velocity space
        (m/s), since every row is normalized to unit length.
    fallback: "relax" (the least-violating command, module docstring) or "stop" (the paper:
        an infeasible QP commands zero).
    alpha: "saturated" (a connectivity bound capped at what the robot can deliver, module
        docstring) or "identity" (docs/method.md's alpha(h) = h). The paper is alpha="identity",
        fallback="stop", margin=0.
    margin: collision margin (m). The collision rows are the barrier of d_min + margin, held at
        zero (no approach, no push-out) between d_min and d_min + margin, docs/method.md's row inside
        d_min: every row is at least as strict as docs/method.md's wherever d >= d_min. A robot held by
        its neighbours then sits in the band, where measurement errors (range noise, stale
        positions, tracking) no longer make its rows demand a push-out against the connectivity row.
        Inside the band a softer row pushes it back out (the barrier of d_min + margin continued,
        saturated), ranked below the connectivity row: met as far as lambda2 can spare it, so
        errors that let a robot a step into the band are undone instead of accumulating.
    """

    def __init__(
        self,
        n_robots: int,
        *,
        gamma: float = 5.0,
        d_min: float = 0.25,
        u_max: float = 0.2,
        epsilon: float = 0.1,
        sides: int = 8,
        max_neighbors: int = 16,
        tolerance: float = 1e-6,
        fallback: Literal["relax", "stop"] = "relax",
        alpha: Literal["saturated", "identity"] = "saturated",
        margin: float = 0.0,
    ) -> None:
        if n_robots < 1:
            raise ValueError(f"n_robots must be >= 1, got {n_robots!r}")
        for name, value in (("gamma", gamma), ("d_min", d_min), ("u_max", u_max), ("tolerance", tolerance)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        if not (np.isfinite(epsilon) and epsilon >= 0):
            raise ValueError(f"epsilon must be non-negative and finite, got {epsilon!r}")
        if sides < 3:
            raise ValueError(f"sides must be >= 3, got {sides!r}")
        if max_neighbors < 1:
            raise ValueError(f"max_neighbors must be >= 1, got {max_neighbors!r}")
        if fallback not in FALLBACKS:
            raise ValueError(f"fallback must be one of {FALLBACKS}, got {fallback!r}")
        if alpha not in ALPHAS:
            raise ValueError(f"alpha must be one of {ALPHAS}, got {alpha!r}")
        self.n_robots = int(n_robots)
        self.gamma = float(gamma)
        self.d_min = float(d_min)
        if not (np.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin must be non-negative and finite, got {margin!r}")
        self.margin = float(margin)
        self.u_max = float(u_max)
        self.epsilon = float(epsilon)
        self.tolerance = float(tolerance)
        self.fallback = fallback
        self.alpha = alpha
        angles = 2.0 * np.pi * np.arange(sides) / sides
        self._polygon_normals = np.column_stack([np.cos(angles), np.sin(angles)])
        self._polygon_offset = self.u_max * np.cos(np.pi / sides)
        corners = angles + np.pi / sides  # where neighbouring faces meet, on the circle |u| = u_max
        self._polygon_corners = self.u_max * np.column_stack([np.cos(corners), np.sin(corners)])
        self._build(int(max_neighbors))

    @property
    def capacity(self) -> int:
        """Collision rows currently allocated."""
        return self._capacity

    def _build(self, capacity: int) -> None:
        self._capacity = capacity
        rows = 1 + capacity + len(self._polygon_normals)
        self._matrix = np.zeros((rows, _VARIABLES))
        self._matrix[1 + capacity :] = self._polygon_normals
        self._lower = np.full(rows, -np.inf)
        self._upper = np.full(rows, np.inf)
        self._upper[1 + capacity :] = self._polygon_offset
        self._solver = _dense_solver(rows)

    def solve(
        self,
        u_des: np.ndarray,
        lambda2: float | np.ndarray,
        epsilon: float | None,
        gradient: np.ndarray,
        rel_neighbors: np.ndarray,
        share: float | None = None,
        advance: np.ndarray | None = None,
    ) -> QPResult:
        """The command closest to `u_des` (2,) under the connectivity, collision and speed rows,
        or the least-violating one when they have no common point (module docstring).

        lambda2: current (possibly delay-inflated) Fiedler value; epsilon: margin (None = the
        constructor's); gradient: d lambda2 / d x_i (2,); rel_neighbors: (k, 2) rows x_i - x_j;
        share: this robot's part of the global constraint (None = 1 / n_robots).
        advance: (k,) how far (m) each neighbour may have come closer since its position was
        measured (u_max times the position's age; None = every position is current), see
        `_collision_bounds`.
        Several connectivity rows: lambda2 (m,) and gradient (m, 2), one row per eigenvalue
        (e.g. every eigenvalue close to lambda2, whose eigenvectors the v2 gradient ignores).
        Numerical trouble never raises: it gives regime STOPPED and u = 0.
        """
        u_des = np.asarray(u_des, dtype=float)
        lambdas = np.atleast_1d(np.asarray(lambda2, dtype=float))
        gradients = np.asarray(gradient, dtype=float)
        rel_neighbors = np.asarray(rel_neighbors, dtype=float).reshape(-1, _VARIABLES)
        if u_des.shape != (_VARIABLES,):
            raise ValueError(f"u_des must have shape (2,), got {u_des.shape}")
        if gradients.shape != (len(lambdas), _VARIABLES) and not (len(lambdas) == 1 and gradients.shape == (_VARIABLES,)):
            raise ValueError(f"gradient must have shape (2,) or (m, 2) for m = {len(lambdas)} eigenvalues, got {gradients.shape}")
        gradients = gradients.reshape(-1, _VARIABLES)
        epsilon = self.epsilon if epsilon is None else float(epsilon)
        share = 1.0 / self.n_robots if share is None else float(share)
        if share < 0:
            raise ValueError(f"share must be non-negative, got {share!r}")
        advance = np.zeros(len(rel_neighbors)) if advance is None else np.asarray(advance, dtype=float)
        if advance.shape != (len(rel_neighbors),):
            raise ValueError(f"advance must have shape ({len(rel_neighbors)},), one per neighbor, got {advance.shape}")
        data = (u_des, gradients, rel_neighbors, lambdas, np.array([epsilon, share]), advance)
        if not all(np.isfinite(part).all() for part in data):
            return _stopped()

        # Row 0 is the lambda2 row; further connectivity rows share the variable block with the
        # collision rows, so the OSQP pattern stays the same whatever their count.
        self._connectivity_rows = len(lambdas)
        count = len(lambdas) - 1 + len(rel_neighbors)
        if count > self._capacity:
            self._build(max(count, 2 * self._capacity))
        active = slice(0, 1 + count)
        rows = np.vstack([gradients, 2.0 * rel_neighbors])
        collision, push = self._collision_bounds(np.einsum("ij,ij->i", rel_neighbors, rel_neighbors), advance)
        bounds = np.concatenate([-(lambdas - epsilon) * share, collision])
        # Unit rows make every bound a signed distance in velocity space (m/s): a gradient of 1e-5
        # and a neighbor row of 1 are then equally well conditioned for OSQP, and one tolerance fits all.
        norms = np.linalg.norm(rows, axis=1)
        degenerate = norms < 1e-12
        demanding = degenerate & (bounds > self.tolerance)  # no direction, yet it asks for motion
        rows[degenerate], norms[degenerate] = 0.0, 1.0
        rows /= norms[:, None]
        bounds /= norms
        m = self._connectivity_rows
        saturated = np.zeros(len(bounds), dtype=bool)
        if self.alpha == "saturated":
            # The fastest rise along each connectivity row that a command in the polygon gives (m/s);
            # a robot without a gradient can give none, so its row asks for nothing.
            reach = np.where(degenerate[:m], 0.0, np.max(rows[:m] @ self._polygon_corners.T, axis=1))
            saturated[:m] = bounds[:m] > reach
            bounds[:m] = np.minimum(bounds[:m], reach)
            demanding[:m] = False
        bounds[degenerate & ~demanding] = -np.inf
        pushing = np.isfinite(push) & ~degenerate[m:]
        push_level = (rows[m:][pushing], push[pushing])  # the band's push-back, below every other row
        self._matrix[1 : 1 + self._capacity] = 0.0
        self._lower[1 : 1 + self._capacity] = -np.inf
        self._matrix[active] = rows
        self._lower[active] = bounds

        # A demanding degenerate row, or a half-plane that misses the speed disk (hence the
        # inscribed polygon too), makes the exact QP infeasible without asking OSQP.
        capped = bool(saturated.any())
        iterations = 0
        possible = not demanding.any() and not (bounds > self.u_max).any()
        # The QP's optimum is u_des itself whenever u_des is feasible: skip the solver then (and
        # when only the band's push-back moves it, the exact geometry below does).
        desired = possible and self._satisfied(u_des)
        if desired and _meets(u_des, push_level, self.tolerance):
            return QPResult(u_des.copy(), Regime.EXACT, self._connectivity_active(u_des), 0, saturated=capped)
        feasible = desired or (possible and self._feasible())
        limited = False
        if not feasible and self.alpha == "saturated" and not demanding.any():
            feasible, limited = self._cap_at_hard_reach(rows, bounds)
            capped = capped or limited
        if feasible and not capped and not desired:
            u, iterations = self._solve_exact(u_des)
            if u is not None and _meets(u, push_level, self.tolerance):
                return QPResult(u, Regime.EXACT, self._connectivity_active(u), iterations)
        elif not desired:
            self._restart()  # as after a failed solve: the next exact problem starts cold, as it always did
        if not feasible and self.fallback == "stop":
            return _stopped(iterations)
        # Priorities: speed polygon (hard), then collision rows, then connectivity rows, then the
        # band's push-back.
        collision_rows = np.isfinite(bounds[m:])
        # On a feasible problem both levels hold and this is the exact optimum, computed exactly;
        # the band's push-back then moves it as far out as the exact rows leave room for.
        u, (collision_violation, *_) = _lexicographic(
            -self._polygon_normals, np.full(len(self._polygon_normals), -self._polygon_offset),
            [(rows[m:][collision_rows], bounds[m:][collision_rows]), (rows[:m], bounds[:m]), push_level],
            u_des,
        )
        violation = self._connectivity_violation(u)
        if feasible and collision_violation <= self.tolerance and violation <= self.tolerance:
            return QPResult(u, Regime.EXACT, self._connectivity_active(u), iterations, saturated=capped,
                            collision_limited=limited)
        if self.fallback == "stop":
            return _stopped(iterations)
        regime = Regime.RELAXED if collision_violation <= self.tolerance else Regime.SQUEEZED
        return QPResult(u, regime, True, iterations, violation, saturated=capped)  # iterations: the exact attempt

    def _collision_bounds(self, squared: np.ndarray, advance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The collision rows' bounds, 2 (x_i - x_j) . u >= bound, for measured squared distances d^2, and the
        band's push-back (m/s along the unit row, -inf where none).

        Hard rows: -gamma (d^2 - d_min^2) / 2 (docs/method.md), or with a margin the barrier of
        d_min + margin, held at 0 (no approach, no push-out) between d_min and d_min + margin.
        A neighbour whose position is `advance` old (m at u_max) is taken that much closer along
        the same line, which makes its row stricter, but never a push-out its measured
        distance does not demand: a worst-case guess is not allowed to fight the connectivity row.
        The push-back is the barrier of d_min + margin continued into the band (the distance by
        which the neighbour may have come closer included), saturated at its value at d_min; it
        ranks below every other row (`solve`), so it never makes a step infeasible and is met
        as far as the connectivity row can spare."""
        hard = self._barrier(squared)
        distance = np.sqrt(squared)
        closer = advance > 0
        nearest = np.where(closer, np.maximum(distance - advance, 1e-9), distance)
        push = self._band_push(nearest)
        if closer.any():
            stricter = self._barrier(nearest**2)
            scale = 2.0 * np.maximum(distance, 1e-12)  # the unit row's norm: bounds compared in m/s
            capped = np.minimum(stricter / (2.0 * nearest), np.maximum(hard / scale, 0.0)) * scale
            hard = np.where(closer, np.maximum(capped, hard), hard)
        return hard, push

    def _barrier(self, squared: np.ndarray) -> np.ndarray:
        """The hard rows' bounds for squared distances d^2, each neighbour where it was measured
        (`_collision_bounds`)."""
        if self.margin == 0.0:
            return -self.gamma * (squared - self.d_min**2) / 2.0
        outer = np.maximum(squared - (self.d_min + self.margin) ** 2, 0.0)
        inner = np.minimum(squared - self.d_min**2, 0.0)
        return -self.gamma * (outer + inner) / 2.0

    def _band_push(self, distance: np.ndarray) -> np.ndarray:
        """The push-back (m/s away from the neighbour) inside the band d < d_min + margin: -inf elsewhere."""
        outer = self.d_min + self.margin
        if self.margin == 0.0:
            return np.full(len(distance), -np.inf)
        ceiling = self.gamma * (outer**2 - self.d_min**2) / (4.0 * self.d_min)
        with np.errstate(divide="ignore"):
            push = np.minimum(self.gamma * (outer**2 - distance**2) / (4.0 * distance), ceiling)
        return np.where(distance < outer, push, -np.inf)

    def _cap_at_hard_reach(self, rows: np.ndarray, bounds: np.ndarray) -> tuple[bool, bool]:
        """Cap each connectivity bound at the fastest rise the robot's hard rows allow: the best
        row . u over the speed polygon cut by the collision rows, never below 0 (below epsilon a
        robot may be asked not to climb, never to descend). Called only on an infeasible exact
        problem, so a feasible one is never touched. Updates `bounds` and the OSQP bounds in
        place; returns (feasible now, some bound was capped). No common point of the collision
        rows and the polygon (squeezed), or a row still unmet, is left to the fallback."""
        m = self._connectivity_rows
        collision = np.isfinite(bounds[m:])
        hard = np.vstack([-self._polygon_normals, rows[m:][collision]])
        offsets = np.concatenate([np.full(len(self._polygon_normals), -self._polygon_offset), bounds[m:][collision]])
        corners = _vertices(hard, offsets, hard, offsets)
        if len(corners) == 0:
            return False, False
        reach = np.maximum(np.max(rows[:m] @ corners.T, axis=1), 0.0)
        limited = bounds[:m] > reach
        if not limited.any():
            return False, False
        bounds[:m] = np.minimum(bounds[:m], reach)
        self._lower[:m] = bounds[:m]
        return self._feasible(), True

    def _feasible(self) -> bool:
        """Whether the exact rows and the speed polygon have a common point, within the tolerance
        OSQP's answers are accepted with: a vertex of the (bounded) polygon they cut out."""
        rows = np.isfinite(self._lower)
        upper = np.isfinite(self._upper)
        lines = np.vstack([self._matrix[rows], -self._matrix[upper]])
        offsets = np.concatenate([self._lower[rows], -self._upper[upper]]) - self.tolerance
        return len(_vertices(lines, offsets, lines, offsets)) > 0

    def _solve_exact(self, u_des: np.ndarray) -> tuple[np.ndarray | None, int]:
        """OSQP on the exact rows: (u, iterations), u None when it is infeasible or OSQP fails."""
        self._solver.update(q=-u_des, l=self._lower, u=self._upper, Ax=self._matrix.ravel(order="F"))
        iterations = 0
        for _ in range(2):  # the warm-started solve, then at most one cold retry
            result = self._solver.solve(raise_error=False)
            status = result.info.status_val
            iterations += int(result.info.iter)
            u = np.array(result.x, dtype=float)  # a copy: the solver reuses its buffers
            solved = status in (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
            if solved and np.isfinite(u).all() and self._satisfied(u):
                return u, iterations
            # A stalled run or an infeasibility certificate leaves iterates (and an adapted rho)
            # that are a bad start for this problem or the next one: restart from scratch.
            self._restart()
            if status == osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE:
                break
        return None, iterations

    def _restart(self) -> None:
        self._solver.warm_start(x=np.zeros(_VARIABLES), y=np.zeros(len(self._lower)))
        self._solver.update_settings(rho=_RHO)

    def _violation(self, u: np.ndarray) -> np.ndarray:
        values = self._matrix @ u
        return np.maximum(self._lower - values, values - self._upper)

    def _satisfied(self, u: np.ndarray) -> bool:
        return bool(self._violation(u).max() <= self.tolerance)

    def _connectivity_violation(self, u: np.ndarray) -> float:
        return float(max(self._violation(u)[: self._connectivity_rows].max(), 0.0))

    def _connectivity_active(self, u: np.ndarray) -> bool:
        rows = slice(0, self._connectivity_rows)
        return bool((self._matrix[rows] @ u - self._lower[rows] <= self.tolerance).any())


def _lexicographic(
    hard: np.ndarray, hard_bounds: np.ndarray, levels: list[tuple[np.ndarray, np.ndarray]], u_des: np.ndarray
) -> tuple[np.ndarray, list[float]]:
    """The point closest to `u_des` of a lexicographic relaxation in the plane, and each level's violation.

    hard . u >= hard_bounds must describe a bounded, non-empty polygon. Each level (G, h), in
    order, is relaxed by the least t with G u >= h - t inside what the levels before left
    (t <= 0: the level holds as it is, and is kept exactly).

    Both steps are exact: the least worst violation max_k (h_k - G_k u) over a polygon is a
    linear program whose optimum sits where two lines meet, among the polygon's edges and the
    lines where two rows of the level are equally violated; the closest point of a polygon is
    u_des itself, a vertex, or u_des projected on an edge.
    """
    A, b = hard, hard_bounds
    violations = []
    for G, h in levels:
        if len(G) == 0:
            violations.append(-np.inf)
            continue
        i, j = pair_indices(len(G))
        points = _vertices(np.vstack([A, G[i] - G[j]]), np.concatenate([b, h[i] - h[j]]), A, b)
        t = float(np.max(h[None, :] - points @ G.T, axis=1).min())
        violations.append(t)
        # h - t loses the digits of h's magnitude: a row of a 1e-11 gradient asked for 0.01 has
        # h = 1e9 m/s, and without this slack no vertex would pass `_inside` (empty candidates).
        rounding = 16.0 * np.finfo(float).eps * np.maximum(np.abs(h), abs(t))
        A, b = np.vstack([A, G]), np.concatenate([b, h - max(t, 0.0) - rounding])
    if _inside(u_des[None, :], A, b)[0]:
        return u_des.copy(), violations
    norms = np.einsum("ij,ij->i", A, A)
    lines = norms > 1e-24
    projections = u_des - ((A[lines] @ u_des - b[lines]) / norms[lines])[:, None] * A[lines]
    candidates = np.vstack([_vertices(A, b, A, b), projections[_inside(projections, A, b)]])
    nearest = np.argmin(np.einsum("ij,ij->i", candidates - u_des, candidates - u_des))
    return candidates[nearest], violations


def _meets(u: np.ndarray, level: tuple[np.ndarray, np.ndarray], tolerance: float) -> bool:
    """Whether u meets every row G u >= h of a level."""
    G, h = level
    return bool((G @ u >= h - tolerance).all())


def _vertices(lines: np.ndarray, offsets: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Where two of the lines `lines . u = offsets` meet, inside the polygon A u >= b."""
    i, j = pair_indices(len(lines))
    determinant = lines[i, 0] * lines[j, 1] - lines[i, 1] * lines[j, 0]
    crossing = np.abs(determinant) > 1e-12
    i, j, determinant = i[crossing], j[crossing], determinant[crossing]
    points = np.column_stack([
        (offsets[i] * lines[j, 1] - offsets[j] * lines[i, 1]) / determinant,
        (lines[i, 0] * offsets[j] - lines[j, 0] * offsets[i]) / determinant,
    ])
    return points[_inside(points, A, b)]



def _inside(points: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (points @ A.T >= b - _GEOMETRY_TOLERANCE).all(axis=1)  # the method: np.all's wrapper costs more here


def _dense_solver(rows: int) -> osqp.OSQP:
    """The OSQP problem min 1/2 |u|^2 + q' u, l <= A u <= upper, whose A has a dense pattern.

    Every entry of A is a structural nonzero (explicit CSC pattern), so any row can be refilled
    later through update(Ax=...) without changing the sparsity OSQP factorized. Bounds start open.
    """
    variables = _VARIABLES
    row_indices = np.tile(np.arange(rows), variables)
    column_starts = np.arange(0, rows * variables + 1, rows)
    pattern = scipy.sparse.csc_matrix((np.ones(rows * variables), row_indices, column_starts), shape=(rows, variables))
    solver = osqp.OSQP()
    solver.setup(
        P=scipy.sparse.identity(variables, format="csc"),
        q=np.zeros(variables),
        A=pattern,
        l=np.full(rows, -np.inf),
        u=np.full(rows, np.inf),
        verbose=False,
        warm_starting=True,
        polishing=True,
        eps_abs=1e-6,
        eps_rel=1e-6,
        max_iter=4000,
        rho=_RHO,
    )
    return solver


def _stopped(iterations: int = 0) -> QPResult:
    return QPResult(np.zeros(_VARIABLES), Regime.STOPPED, False, iterations)
