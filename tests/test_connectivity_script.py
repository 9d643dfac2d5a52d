"""The example script connectivity.py and the shared distance matrix it builds from gossip."""

from __future__ import annotations

import types
from collections import Counter

import numpy as np
import pytest

from swarmrt.bodies.diffdrive import DiffDrive
from swarmrt.bundled import SCRIPTS
from swarmrt.config import validate
from swarmrt.control.cbf import REGIME_NAMES, Regime
from swarmrt.control.connectivity import algebraic_connectivity
from swarmrt.control.shared_distances import encode_row, merge_views
from swarmrt.drivers.lockstep import LockstepSim
from swarmrt.recorder import Recorder
from swarmrt.runtime import Script
from swarmrt.seeding import generator
from swarmrt.layout import random_connected_positions

SCRIPT = Script.load(SCRIPTS.path("connectivity"))


def test_fresher_view_of_a_pair_wins_and_the_matrix_is_symmetric() -> None:
    # Robot 0 measures 1 at 0.5 m. Robot 1's row (age 0.2) says 0 at 0.52 and 2 at 0.8;
    # robot 2's older row (age 0.5) says 1 at 0.9 and 3 at 0.7; robot 3 has no row yet.
    shared = {
        1: (encode_row(np.array([0, 2]), np.array([0.52, 0.8])), 0.2),
        2: (encode_row(np.array([1, 3]), np.array([0.9, 0.7])), 0.5),
    }
    ids, distances, ages = merge_views(0, np.array([1]), np.array([0.5]), shared)
    assert ids.tolist() == [0, 1, 2, 3]
    assert np.array_equal(distances, distances.T) and np.array_equal(ages, ages.T)
    assert distances[0, 1] == 0.5 and ages[0, 1] == 0.0  # own fresh measurement
    assert distances[1, 2] == 0.8 and ages[1, 2] == 0.2  # 1's row is fresher than 2's
    assert distances[2, 3] == 0.7 and ages[2, 3] == 0.5  # only 2 claims anything about (2, 3)
    # Robot 0 does not hear 2 now: its fresh "no link" beats nothing older.
    assert distances[0, 2] == np.inf and distances[0, 3] == np.inf
    assert np.all(np.diag(distances) == 0)


def test_a_fresh_row_without_a_pair_unlinks_it() -> None:
    shared = {
        1: (encode_row(np.array([2]), np.array([0.6])), 0.5),
        2: (encode_row(np.array([], dtype=int), np.array([])), 0.1),  # 2 no longer hears 1
    }
    _, distances, ages = merge_views(0, np.array([1, 2]), np.array([0.4, 0.4]), shared)
    assert distances[1, 2] == np.inf and ages[1, 2] == pytest.approx(0.1)


def test_rows_keep_millimetres_and_refuse_bad_ids() -> None:
    # Robot 2 merges 1's claim about pair (0, 1); 0 has no row of its own, so 1's claim stands.
    ids, distances, _ = merge_views(2, np.array([], dtype=int), np.array([]), {1: (encode_row(np.array([0]), np.array([0.12345])), 0.1)})
    assert ids.tolist() == [0, 1, 2] and distances[0, 1] == 0.123
    with pytest.raises(ValueError, match="robot ids"):
        encode_row(np.array([70000]), np.array([1.0]))


def paper_start(n: int, seed: int) -> list[list[float]]:
    positions = random_connected_positions(
        n, 0.6 * np.sqrt(n), 0.3, 1.0, generator(seed, "start"), accept=lambda p: algebraic_connectivity(p, 1.0) >= 0.3
    )
    return [[float(x), float(y), 0.0] for x, y in positions]


def disconnecting_run(seed: int, heuristic: str, delay: float, duration: float = 30.0) -> LockstepSim:
    tree = {
        "run": {"robots": 5, "duration": duration, "seed": seed},
        "world": {"kind": "pymunk", "layout": "explicit", "positions": paper_start(5, seed)},
        "link": {"delay": delay},
        "params": {"epsilon": 0.3, "N": 5, "k": 0.05, "heuristic": heuristic, "tau": delay, "kappa": 0.04},
    }
    sim = LockstepSim(SCRIPT, validate(tree), Recorder(events_to=None))
    sim.run(progress=False)
    return sim


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 2])
def test_the_delay_heuristic_keeps_lambda2_above_epsilon_and_without_it_it_falls(seed: int) -> None:
    """N = 5, epsilon = 0.3, delay 0.1 s, disconnecting behaviour, pymunk differential drive."""
    with_heuristic = disconnecting_run(seed, "constant", 0.1).summary()["lambda2_min"]
    without = disconnecting_run(seed, "off", 0.1).summary()["lambda2_min"]
    # Measured: 0.367 / 0.329 with the heuristic, 0.274 / 0.283 without (seeds 0 / 2).
    assert with_heuristic >= 0.3
    assert without < 0.3 - 0.01


def test_each_robot_logs_its_estimate_and_qp_outcome() -> None:
    sim = disconnecting_run(1, "off", 0.0, duration=3.0)
    logged = Counter((robot, name) for _t, robot, name, _v in sim.recorder.rows if robot is not None)
    for robot in range(5):
        for name in ("lambda2_estimate", "qp_regime", "qp_saturated", "qp_violation", "connectivity_active", "known_keys", "mean_age"):
            assert logged[(robot, name)] == sim.steps_total
    regimes = Counter(v for _t, _r, name, v in sim.recorder.rows if name == "qp_regime")
    # Numbers, so a viewer can plot them.
    assert set(regimes) <= set(REGIME_NAMES) and all(type(v) is int for v in regimes)
    assert regimes[Regime.EXACT] > 0.9 * sum(regimes.values())
    # Without inflation, once gossip has settled, a robot's estimate is close to the truth.
    _, truth = sim.recorder.series("lambda2")
    _, estimate = sim.recorder.series("lambda2_estimate", robot=0)
    assert estimate[-1] == pytest.approx(truth[-1], abs=0.1)


def test_the_default_collision_margin_is_the_projection_distance() -> None:
    """The margin that test_cbf's sliding pair needs to keep body centres outside d_min."""
    module = SCRIPT.instantiate(0)
    module.init(types.SimpleNamespace(params={}))
    assert module.settings["collision_margin"] == DiffDrive().projection_distance
    assert module.qp.margin == DiffDrive().projection_distance


def test_a_bad_heuristic_name_stops_the_robots_with_a_clear_error() -> None:
    tree = {"run": {"robots": 3, "duration": 0.5}, "params": {"heuristic": "sometimes"}}
    sim = LockstepSim(SCRIPT, validate(tree), Recorder(events_to=None))
    summary = sim.run(progress=False)
    assert summary["failed_robots"] == [0, 1, 2]
    assert "params.heuristic must be one of" in sim.runtimes[0].failure


def coverage_tree(heuristic: str = "constant", duration: float = 15.0) -> dict:
    start = [[0.9, 1.0, 0.0], [1.5, 1.1, 0.0], [1.2, 1.5, 0.0]]  # a tight triangle, lambda2 > 0.3
    return {
        "run": {"robots": 3, "duration": duration},
        "world": {"layout": "explicit", "positions": start, "arena": [2.3, 2.3]},
        "params": {"epsilon": 0.3, "N": 3, "behavior": "coverage", "sensing_radius": 0.75, "arena": [2.3, 2.3], "heuristic": heuristic, "kappa": 0.05},
        "metrics": {"sensing_radius": 0.75},
    }


def test_coverage_spreads_the_robots_and_records_covered_area() -> None:
    sim = LockstepSim(SCRIPT, validate(coverage_tree()), Recorder(events_to=None))
    sim.run(progress=False)
    _, area = sim.recorder.series("covered_area")
    assert len(area) == sim.steps_total
    # From 3.14 m^2 towards the 3.74 m^2 a connected trio can cover at most (experiments.max_coverage).
    assert area[0] < 3.2 and area[-1] > 3.5 and max(area) < 3.74 + 0.1
    assert sim.summary()["lambda2_min"] > 0.2


def test_coverage_needs_its_params() -> None:
    tree = coverage_tree(duration=0.3)
    del tree["params"]["sensing_radius"]
    sim = LockstepSim(SCRIPT, validate(tree), Recorder(events_to=None))
    assert sim.run(progress=False)["failed_robots"] == [0, 1, 2]
    assert "needs params.sensing_radius" in sim.runtimes[0].failure


def paper_coverage_run(seed: int, eigen_gap: float) -> LockstepSim:
    start = [[float(x) + 0.5, float(y) + 0.5, 0.0] for x, y in np.array(paper_start(3, seed))[:, :2]]
    tree = coverage_tree(duration=70.0)
    tree["run"]["seed"] = seed
    tree["world"].update(kind="pymunk", positions=start)
    tree["link"] = {"latency": 0.03}
    tree["params"].update(tau=0.03, eigen_gap=eigen_gap)
    sim = LockstepSim(SCRIPT, validate(tree), Recorder(events_to=None))
    sim.run(progress=False)
    return sim


@pytest.mark.slow
def test_constraining_the_eigenvalue_cluster_keeps_coverage_connected() -> None:
    """Coverage drives three robots to a near-equilateral triangle, where lambda2 = lambda3: the paper's
    v2-only gradient lets lambda2 slide below epsilon; constraining lambda3 too keeps it above."""
    paper = paper_coverage_run(0, eigen_gap=0.0).summary()["lambda2_min"]
    cluster = paper_coverage_run(0, eigen_gap=0.1).summary()["lambda2_min"]
    # Measured: 0.244 with v2 only, 0.366 with the cluster (epsilon 0.3).
    assert paper < 0.3 - 0.03
    assert cluster >= 0.3


def test_a_covering_robot_places_robots_it_cannot_hear_from_their_shared_positions() -> None:
    # Robot 2 is 1.2 m from robot 0 (beyond the 1 m radio range) yet within 2 R_sensing = 1.5 m, so it
    # cuts robot 0's cell; robot 1 hears both and relays robot 2's shared position.
    tree = coverage_tree(duration=0.5)
    tree["world"]["positions"] = [[0.5, 0.5, 0.0], [1.3, 1.1, 0.0], [0.5, 1.7, 0.0]]
    tree["params"]["epsilon"] = 0.0
    sim = LockstepSim(SCRIPT, validate(tree), Recorder(events_to=None))
    sim.run(progress=False)
    robot0 = sim.runtimes[0]
    assert 2 not in robot0.neighbors
    own = np.array([0.5, 0.5])
    rel = own - np.array([[1.3, 1.1]])
    others = robot0.module.known_positions(robot0.robot, own, rel, heard={1})
    # Where robot 2 is now, up to the two gossip hops (0.2 s at most 0.2 m/s) its shared position is old.
    robot2 = sim.world.poses()[2, :2]
    assert any(np.linalg.norm(position - robot2) < 0.05 for position in others[1:])


@pytest.mark.parametrize("fallback, alpha", [("relax", "saturated"), ("stop", "identity")])
def test_the_readme_example_below_epsilon_recovers_instead_of_freezing(fallback: str, alpha: str) -> None:
    """Issue 14: 8 robots, pymunk, epsilon 0.3, the default random start (true lambda2 0.048)."""
    tree = {"run": {"robots": 8, "duration": 3.5}, "world": {"kind": "pymunk"},
            "params": {"epsilon": 0.3, "fallback": fallback, "alpha": alpha}}
    sim = LockstepSim(SCRIPT, validate(tree), Recorder(events_to=None))
    sim.run(progress=False)
    _, truth = sim.recorder.series("lambda2")
    regimes = Counter(v for _t, _r, name, v in sim.recorder.rows if name == "qp_regime")
    saturated = sum(v for _t, _r, name, v in sim.recorder.rows if name == "qp_saturated")
    assert truth[0] < 0.05
    if fallback == "relax":
        # Measured: lambda2 reaches 0.3 after 2.6 s; no robot is ever stopped by its QP. The climb
        # from below epsilon is the saturated CBF (each robot asked what its speed allows), not a fallback.
        assert regimes[Regime.STOPPED] == 0 and saturated > 0
        assert regimes[Regime.EXACT] > 0.97 * sum(regimes.values())
        assert max(truth) >= 0.3
    else:
        # The paper's rule (zero velocity when infeasible) freezes the swarm below epsilon.
        assert regimes[Regime.STOPPED] > 0.9 * sum(regimes.values())
        assert max(truth) < 0.1


@pytest.mark.parametrize("hold", [0.25, 0.0])
def test_a_neighbour_missing_for_a_step_is_held_not_unlinked(hold: float) -> None:
    """Robots on their own clock phases with jitter: some steps bring no packet from a neighbour."""
    tree = {"run": {"robots": 3, "duration": 4.0, "clock_phase": "random"},
            "world": {"layout": "explicit", "positions": [[0.0, 0.0], [0.4, 0.0], [0.8, 0.0]]},
            "link": {"jitter": 0.09},
            "params": {"behavior": "none", "heuristic": "off", "neighbor_hold": hold}}
    sim = LockstepSim(SCRIPT, validate(tree), Recorder(events_to=None))
    sim.run(progress=False)
    _, truth = sim.recorder.series("lambda2")
    estimates = [v for t, _r, name, v in sim.recorder.rows if name == "lambda2_estimate" and t > 1.0]
    if hold:
        assert min(estimates) == pytest.approx(truth[-1], rel=0.05)  # every pair present in every step
    else:
        assert min(estimates) < 0.5 * truth[-1]  # a missing packet unlinks a pair for that step
