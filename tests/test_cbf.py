"""The per-robot connectivity / collision CBF-QP (swarmrt.control.cbf)."""

import numpy as np
import pytest
from scipy.optimize import linprog, minimize
from scipy.spatial.distance import pdist, squareform

from swarmrt.bodies.diffdrive import DiffDrive
from swarmrt.control.cbf import REGIME_NAMES, ConnectivityQP, Regime
from swarmrt.control.connectivity import algebraic_connectivity, edge_weights, fiedler, lambda2_gradients

R, D_MIN, U_MAX, GAMMA = 1.0, 0.25, 0.2, 5.0
TOLERANCE = 1e-6


def constraint_rows(lambda2, epsilon, gradient, rel, share, sides=8):
    """The QP's constraints written out independently as G u >= h."""
    angles = 2 * np.pi * np.arange(sides) / sides
    normals = np.column_stack([np.cos(angles), np.sin(angles)])
    G = np.vstack([gradient, 2 * rel, -normals])
    h = np.concatenate(
        [
            [-(lambda2 - epsilon) * share],
            -GAMMA * (np.sum(rel**2, axis=1) - D_MIN**2) / 2,
            np.full(sides, -U_MAX * np.cos(np.pi / sides)),
        ]
    )
    return G, h


def random_instance(rng):
    rel = rng.normal(scale=0.6, size=(rng.integers(0, 7), 2))
    rel = rel[np.linalg.norm(rel, axis=1) > D_MIN]
    return dict(
        u_des=rng.normal(scale=0.3, size=2),
        lambda2=rng.uniform(0.0, 1.0),
        epsilon=0.3,
        # Log-uniform magnitude: robots far from the swarm's cut have gradients of 1e-6 and less.
        gradient=rng.normal(size=2) * 10.0 ** rng.uniform(-7, 0.5),
        rel_neighbors=rel,
        share=rng.uniform(0.05, 1.0),
    )


def least_violation(G, h, connectivity_rows=1):
    """Smallest s >= 0 with unit connectivity rows + s >= h, the other rows of G u >= h hard: an LP."""
    norms = np.linalg.norm(G, axis=1)
    unit_G, unit_h = G / norms[:, None], h / norms
    slack = np.zeros((len(G), 1))
    slack[:connectivity_rows] = 1.0
    program = linprog([0, 0, 1], A_ub=-np.hstack([unit_G, slack]), b_ub=-unit_h, bounds=[(None, None)] * 2 + [(0, None)])
    return program.fun if program.status == 0 else None


@pytest.mark.parametrize("fallback", ["stop", "relax"])
def test_solutions_are_feasible_optimal_and_infeasibility_is_real(fallback):
    """docs/method.md's rows as they are (alpha = identity)."""
    rng = np.random.default_rng(0)
    qp = ConnectivityQP(5, gamma=GAMMA, d_min=D_MIN, u_max=U_MAX, fallback=fallback, alpha="identity")
    regimes = []
    for _ in range(400):
        instance = random_instance(rng)
        result = qp.solve(**instance)
        regimes.append(result.regime)
        G, h = constraint_rows(instance["lambda2"], instance["epsilon"], instance["gradient"],
                               instance["rel_neighbors"], instance["share"])
        if result.regime == Regime.EXACT:
            assert np.all(G @ result.u >= h - TOLERANCE)
            assert np.linalg.norm(result.u) <= U_MAX + TOLERANCE
            reference = minimize(
                lambda u: 0.5 * np.sum((u - instance["u_des"]) ** 2),
                x0=np.zeros(2),
                constraints=[{"type": "ineq", "fun": lambda u: G @ u - h, "jac": lambda u: G}],
                method="SLSQP",
                options={"ftol": 1e-12},
            )
            distance, reference_distance = (np.sum((u - instance["u_des"]) ** 2) for u in (result.u, reference.x))
            assert distance <= reference_distance + 1e-7
        else:
            feasibility = linprog(np.zeros(2), A_ub=-G, b_ub=-h, bounds=[(None, None)] * 2)
            assert feasibility.status == 2, "the solver called a feasible problem infeasible"
            if fallback == "stop":
                assert result.regime == Regime.STOPPED
                np.testing.assert_array_equal(result.u, 0.0)
            else:
                # The least-violating command: collision and speed rows hold, the connectivity
                # row misses by the smallest amount any such command can (an LP says how much).
                assert result.regime == Regime.RELAXED
                assert np.all(G[1:] @ result.u >= h[1:] - TOLERANCE * np.linalg.norm(G[1:], axis=1))
                assert result.violation == pytest.approx(least_violation(G, h), abs=1e-5)
    # The instances must exercise both outcomes.
    assert regimes.count(Regime.EXACT) > 150 and len(regimes) - regimes.count(Regime.EXACT) > 50


def test_saturated_alpha_changes_only_the_rows_no_command_could_meet():
    """Where docs/method.md's QP is feasible the saturated one gives the same command bit for bit; where
    the speed limit or the collision rows made it infeasible, the capped row is feasible and gives
    the relaxed command."""
    rng = np.random.default_rng(3)
    options = dict(gamma=GAMMA, d_min=D_MIN, u_max=U_MAX)
    identity, saturated = ConnectivityQP(5, alpha="identity", **options), ConnectivityQP(5, **options)
    rescued = limited = 0
    for _ in range(300):
        instance = random_instance(rng)
        plain, capped = identity.solve(**instance), saturated.solve(**instance)
        if plain.regime == Regime.EXACT:
            assert capped.regime == Regime.EXACT and not capped.saturated
            np.testing.assert_array_equal(capped.u, plain.u)
        elif capped.regime == Regime.EXACT:
            rescued += 1
            assert capped.saturated and plain.regime == Regime.RELAXED
            np.testing.assert_allclose(capped.u, plain.u, atol=1e-6)
            # The capped row: lambda2 rises as fast as the polygon allows along the gradient.
            G, h = constraint_rows(instance["lambda2"], instance["epsilon"], instance["gradient"],
                                   instance["rel_neighbors"], instance["share"])
            assert np.all(G[1:] @ capped.u >= h[1:] - TOLERANCE * np.linalg.norm(G[1:], axis=1))
            norm = np.linalg.norm(G[0])
            if capped.collision_limited:
                # Capped further at the fastest rise the collision rows leave inside the polygon (an LP), or 0.
                limited += 1
                best = linprog(-G[0] / norm, A_ub=-G[1:], b_ub=-h[1:], bounds=[(None, None)] * 2)
                assert G[0] / norm @ capped.u == pytest.approx(max(-best.fun, 0.0), abs=1e-6)
            elif norm > 1e-12:
                corners = U_MAX * np.column_stack([np.cos(np.pi * (2 * np.arange(8) + 1) / 8), np.sin(np.pi * (2 * np.arange(8) + 1) / 8)])
                assert G[0] / norm @ capped.u == pytest.approx(np.max(corners @ (G[0] / norm)), abs=1e-6)
        else:
            assert capped.regime == plain.regime
    assert rescued > 20 and limited > 0


def feasibility_margin(G, h):
    """Largest t (capped at 1) such that some u has G u >= h + t |G| row by row: an LP."""
    unit_G = G / np.linalg.norm(G, axis=1, keepdims=True)
    unit_h = h / np.linalg.norm(G, axis=1)
    program = linprog([0, 0, -1], A_ub=np.hstack([-unit_G, np.ones((len(G), 1))]), b_ub=-unit_h,
                      bounds=[(None, None), (None, None), (None, 1)])
    return -program.fun


@pytest.mark.slow
def test_one_object_through_thousands_of_unrelated_problems_fails_only_on_slivers():
    """Warm start carried across wildly different problems must not cost correct answers."""
    rng = np.random.default_rng(7)
    # The exact solver alone (the relaxed one is checked against an LP above, on 400 problems).
    qp = ConnectivityQP(10, gamma=GAMMA, d_min=D_MIN, u_max=U_MAX, fallback="stop", alpha="identity")
    for _ in range(2000):  # each non-exact answer costs an LP (most of the time)
        rel = rng.normal(scale=0.5, size=(rng.integers(0, 10), 2))
        gradient = rng.normal(size=2) * 10.0 ** rng.uniform(-8, 1)
        u_des, lambda2, epsilon, share = rng.normal(scale=0.3, size=2), rng.uniform(), rng.uniform(), rng.uniform()
        result = qp.solve(u_des, lambda2, epsilon, gradient, rel, share=share)
        G, h = constraint_rows(lambda2, epsilon, gradient, rel, share)
        if result.regime == Regime.EXACT:
            assert np.all(G @ result.u >= h - TOLERANCE * np.linalg.norm(G, axis=1))
        else:
            # OSQP may give up only where the feasible set is a sliver thinner than 1 mm/s.
            assert feasibility_margin(G, h) < 1e-3


def test_unconstrained_desire_passes_through_unchanged():
    qp = ConnectivityQP(5)
    u_des = np.array([0.05, -0.03])
    result = qp.solve(u_des, 0.8, 0.1, np.array([0.2, 0.1]), np.array([[0.6, 0.0], [0.0, -0.7]]))
    assert result.regime == Regime.EXACT
    np.testing.assert_array_equal(result.u, u_des)
    assert not result.connectivity_active


def test_connectivity_binds_when_desire_breaks_the_link():
    positions = np.array([[0.0, 0.0], [0.9, 0.0]])
    distances = squareform(pdist(positions))
    lambda2, v2 = fiedler(edge_weights(distances, R))
    gradients = lambda2_gradients(positions, distances, v2, R)
    epsilon = 0.9 * lambda2
    qp = ConnectivityQP(2)
    result = qp.solve(np.array([-0.2, 0.0]), lambda2, epsilon, gradients[0], positions[0] - positions[1:])
    assert result.regime == Regime.EXACT
    assert result.connectivity_active
    assert gradients[0] @ result.u == pytest.approx(-(lambda2 - epsilon) / 2, abs=TOLERANCE)
    assert -0.2 < result.u[0] < 0.0, "the robot may still move away, but more slowly"


def test_every_connectivity_row_of_an_eigenvalue_cluster_is_enforced():
    qp = ConnectivityQP(3, epsilon=0.3)
    lambdas = np.array([0.32, 0.33])
    gradients = np.array([[1.0, 0.0], [0.0, 1.0]])  # each eigenvalue rises along its own axis
    rel = np.array([[0.8, 0.0]])
    share = 1 / 3
    result = qp.solve(np.array([-0.15, -0.15]), lambdas, None, gradients, rel, share=share)
    assert result.regime == Regime.EXACT and result.connectivity_active
    # Both rows hold: gradient_k . u >= -(lambda_k - epsilon) share.
    assert np.all(gradients @ result.u >= -(lambdas - 0.3) * share - TOLERANCE)
    # The second row binds too: with only the lambda2 row the robot would fall along y.
    single = qp.solve(np.array([-0.15, -0.15]), lambdas[0], None, gradients[0], rel, share=share)
    assert single.u[1] < result.u[1] - 0.1


def test_speed_polygon_is_inscribed():
    qp = ConnectivityQP(3, sides=6)
    for angle in np.linspace(0, 2 * np.pi, 13):
        result = qp.solve(np.array([np.cos(angle), np.sin(angle)]), 1.0, 0.1, np.zeros(2), np.zeros((0, 2)))
        assert result.regime == Regime.EXACT
        assert U_MAX * np.cos(np.pi / 6) - TOLERANCE <= np.linalg.norm(result.u) <= U_MAX + TOLERANCE


def test_below_epsilon_out_of_reach_the_robot_climbs_lambda2_at_full_speed():
    """h < 0 and docs/method.md's row out of reach: relaxed (alpha identity) or capped (saturated), the
    command increases lambda2 as fast as the speed polygon allows."""
    gradient = np.array([0.01, 0.0])
    problem = (np.array([-0.1, 0.05]), 0.0, 0.5, gradient, np.zeros((0, 2)))
    result = ConnectivityQP(4, alpha="identity").solve(*problem, share=1.0)
    assert result.regime == Regime.RELAXED and result.connectivity_active
    assert gradient @ result.u > 0, "lambda2 must rise"
    assert result.u[0] == pytest.approx(U_MAX * np.cos(np.pi / 8), abs=1e-5)  # the polygon's face along the gradient
    assert result.violation == pytest.approx(0.5 / 0.01 - U_MAX * np.cos(np.pi / 8), abs=1e-5)
    capped = ConnectivityQP(4).solve(*problem, share=1.0)
    assert capped.regime == Regime.EXACT and capped.saturated and capped.violation == 0.0
    np.testing.assert_allclose(capped.u, [U_MAX * np.cos(np.pi / 8), 0.05], atol=1e-9)  # closest to u_des on that face
    stopped = ConnectivityQP(4, fallback="stop", alpha="identity").solve(*problem, share=1.0)
    assert stopped.regime == Regime.STOPPED and not stopped.connectivity_active
    np.testing.assert_array_equal(stopped.u, 0.0)


def test_collision_rows_stay_hard_when_connectivity_is_relaxed():
    # lambda2 rises toward +x, but a neighbour sits 0.3 m ahead: the robot may close in only as the
    # collision barrier allows, 2 * 0.3 u_x <= GAMMA (0.3^2 - D_MIN^2) / 2.
    result = ConnectivityQP(4, alpha="identity").solve(np.zeros(2), 0.0, 0.5, np.array([0.01, 0.0]), np.array([[-0.3, 0.0]]), share=1.0)
    assert result.regime == Regime.RELAXED
    assert result.u[0] == pytest.approx(GAMMA * (0.3**2 - D_MIN**2) / (4 * 0.3), abs=1e-6)
    # Within the polygon's reach but blocked by a neighbour 0.26 m ahead: found infeasible by
    # vertex enumeration, so OSQP is never asked (no iterations spent proving it).
    blocked = ConnectivityQP(4, alpha="identity").solve(np.zeros(2), 0.25, 0.3, np.array([1.0, 0.0]), np.array([[-0.26, 0.0]]), share=1.0)
    assert blocked.regime == Regime.RELAXED and blocked.iterations == 0
    assert blocked.u[0] == pytest.approx(GAMMA * (0.26**2 - D_MIN**2) / (4 * 0.26), abs=1e-6)


def test_a_neighbour_in_the_way_caps_the_climb_at_what_the_collision_rows_allow():
    """Below epsilon, lambda2 rises toward +x, a neighbour 0.26 m ahead: the collision row lets the
    robot close in at 0.0245 m/s at most. The saturated row asks exactly that (exact, collision
    limited; the relaxed command of alpha identity); with the neighbour inside d_min it may not
    close in at all and must back off, so lambda2 must fall: a real conflict, relaxed."""
    ahead = GAMMA * (0.26**2 - D_MIN**2) / (4 * 0.26)
    args = (np.zeros(2), 0.25, 0.3, np.array([0.05, 0.0]))
    capped = ConnectivityQP(4).solve(*args, np.array([[-0.26, 0.0]]), share=1.0)
    assert capped.regime == Regime.EXACT and capped.saturated and capped.collision_limited
    assert capped.u[0] == pytest.approx(ahead, abs=1e-9) and capped.violation == 0.0
    plain = ConnectivityQP(4, alpha="identity").solve(*args, np.array([[-0.26, 0.0]]), share=1.0)
    np.testing.assert_allclose(capped.u, plain.u, atol=1e-9)
    inside = ConnectivityQP(4).solve(*args, np.array([[-0.24, 0.0]]), share=1.0)
    assert inside.regime == Regime.RELAXED and inside.u[0] < 0


def test_a_collision_margin_holds_neighbours_apart_without_pushing_them_back():
    """With margin 0.02 m the barrier is that of d_min + margin: a neighbour 0.26 m ahead may not be
    approached, but the robot is not pushed back either (u = 0 is allowed), so below epsilon a robot
    pressed against it is asked not to climb rather than to back off; inside d_min the row is docs/method.md's.
    Every row is at least as strict as docs/method.md's wherever d >= d_min."""
    args = (np.array([0.1, 0.0]), 0.25, 0.3, np.array([0.05, 0.0]))
    held = ConnectivityQP(4, margin=0.02).solve(*args, np.array([[-0.26, 0.0]]), share=1.0)
    assert held.regime == Regime.EXACT and held.collision_limited
    assert held.u[0] == pytest.approx(0.0, abs=1e-9)
    for distance in (0.24, 0.255, 0.27, 0.3, 0.5):
        squared = np.array([distance**2])
        plain, margin = ConnectivityQP(4)._collision_bounds(squared, np.zeros(1))[0], ConnectivityQP(4, margin=0.02)._collision_bounds(squared, np.zeros(1))[0]
        assert margin[0] >= plain[0] if distance >= D_MIN else margin[0] == plain[0]
    far = np.array([0.3**2])
    assert ConnectivityQP(4, margin=0.02)._collision_bounds(far, np.zeros(1))[0][0] == pytest.approx(-GAMMA * (0.3**2 - 0.27**2) / 2)


def test_the_band_pushes_back_as_far_as_the_connectivity_row_can_spare():
    """A neighbour 0.27 m ahead, inside the band of margin 0.06 (d_min + margin = 0.31): the robot is
    pushed back at the barrier of 0.31's rate when the connectivity row does not care, at the rate
    lambda2 can spare when the gradient points at the neighbour, and not at all when it can spare
    nothing. Every one of these steps is exact: the push ranks below the connectivity row."""
    qp = ConnectivityQP(4, epsilon=0.3, margin=0.06)
    ahead = np.array([[-0.27, 0.0]])
    free = qp.solve(np.zeros(2), 0.5, None, np.array([0.0, 0.5]), ahead, share=0.5)
    assert free.regime == Regime.EXACT
    assert free.u[0] == pytest.approx(-GAMMA * (0.31**2 - 0.27**2) / (4 * 0.27), abs=1e-9)
    spared = qp.solve(np.zeros(2), 0.31, None, np.array([0.5, 0.0]), ahead, share=0.5)
    assert spared.regime == Regime.EXACT and spared.u[0] == pytest.approx(-0.01, abs=1e-9)
    held = qp.solve(np.zeros(2), 0.3, None, np.array([0.5, 0.0]), ahead, share=0.5)
    assert held.regime == Regime.EXACT and held.u[0] == pytest.approx(0.0, abs=1e-9)
    # The push: 0 at the band's edge, growing inward, saturated at its value at d_min; none outside.
    push = qp._band_push(np.array([0.05, 0.2, 0.25, 0.27, 0.30999, 0.31, 0.5]))
    ceiling = GAMMA * (0.31**2 - D_MIN**2) / (4 * D_MIN)
    np.testing.assert_allclose(push[:3], ceiling)
    assert ceiling > push[3] > push[4] > 0 and push[4] == pytest.approx(0.0, abs=1e-4)
    assert np.isneginf(push[5:]).all()
    assert np.isneginf(ConnectivityQP(4)._band_push(np.array([0.26]))).all()


def test_a_held_neighbour_counts_closer_but_never_forces_a_push_out():
    """A neighbour heard `advance` (m at u_max) ago is taken that much closer: its row is at least as
    strict as without the advance (hence as docs/method.md's wherever d >= d_min), and never demands a
    push-out that its measured distance does not; no advance changes nothing, bit for bit."""
    for margin in (0.0, 0.06):
        qp = ConnectivityQP(4, margin=margin)
        distance = np.array([0.24, 0.25, 0.26, 0.3, 0.32, 0.5, 0.9])
        measured, _ = qp._collision_bounds(distance**2, np.zeros(len(distance)))
        method, _ = ConnectivityQP(4)._collision_bounds(distance**2, np.zeros(len(distance)))
        for advance in (0.02, 0.05, 1.0):
            closer, _ = qp._collision_bounds(distance**2, np.full(len(distance), advance))
            assert (closer >= measured).all()
            assert (closer[distance >= D_MIN] >= method[distance >= D_MIN]).all()
            assert (closer <= np.maximum(measured, 0.0) + 1e-12).all()
        # 0.3 m, heard 0.1 s ago (0.02 m): the barrier of 0.28 m, not 0.3 m's.
        closer, _ = qp._collision_bounds(np.array([0.09]), np.array([0.02]))
        expected, _ = qp._collision_bounds(np.array([0.28**2]), np.zeros(1))
        assert closer[0] / 0.6 == pytest.approx(min(expected[0] / 0.56, 0.0))
    rng = np.random.default_rng(5)
    for _ in range(100):
        problem = random_instance(rng)
        plain = ConnectivityQP(8, margin=0.06).solve(**problem)
        fresh = ConnectivityQP(8, margin=0.06).solve(**problem, advance=np.zeros(len(problem["rel_neighbors"])))
        np.testing.assert_array_equal(plain.u, fresh.u)
        assert plain.regime == fresh.regime


def test_a_pressed_pair_under_range_noise_is_pushed_back_out_instead_of_ratcheting_in():
    """Two robots that want to close in, 0.30 m apart in the band of margin 0.06, ranges with 2 cm
    noise, lambda2 a little above epsilon: a noise draw lets the outer barrier allow a step closer
    now and then. Held at zero in the band (no push-back) the pair ratcheted in to 0.2727 m and 24
    of its 600 robot-steps fell back (a neighbour measured inside d_min against the gradient); the
    push-back keeps it out (4 fallbacks, closest 0.2852 m)."""
    rng = np.random.default_rng(1)
    x = np.array([[0.0, 0.0], [0.30, 0.0]])
    qps = [ConnectivityQP(2, epsilon=0.3, margin=0.06) for _ in x]
    fallbacks, closest = 0, np.inf
    for _ in range(300):
        commands = []
        for i, j in ((0, 1), (1, 0)):
            offset = x[i] - x[j]
            away = offset / np.linalg.norm(offset)
            measured = away * (np.linalg.norm(offset) + rng.normal(0.0, 0.02))
            result = qps[i].solve(-0.1 * away, 0.31, None, -0.5 * away, measured[None], share=0.5)
            fallbacks += result.regime != Regime.EXACT
            commands.append(result.u)
        x = x + 0.1 * np.array(commands)
        closest = min(closest, np.linalg.norm(x[0] - x[1]))
    assert fallbacks <= 6 and closest >= 0.28


def test_squeezed_between_neighbours_the_robot_backs_out_of_the_worst_overlap():
    # Neighbours 0.15 m to the left and 0.17 m to the right, both inside d_min: no command keeps
    # both barriers; the answer moves away from the nearer one, never toward it.
    result = ConnectivityQP(4).solve(np.array([-0.1, 0.0]), 0.5, 0.1, np.array([0.01, 0.01]),
                                     np.array([[0.15, 0.0], [-0.17, 0.0]]))
    assert result.regime == Regime.SQUEEZED
    assert result.u[0] > 0.01 and abs(result.u[1]) < 1e-6


def test_zero_gradient_below_margin_is_relaxed_to_the_desire():
    """No gradient, no way to raise lambda2: relaxed (identity), or asked nothing (saturated)."""
    result = ConnectivityQP(4, alpha="identity").solve(np.array([0.1, 0.0]), 0.0, 0.3, np.zeros(2), np.zeros((0, 2)))
    assert result.regime == Regime.RELAXED
    np.testing.assert_allclose(result.u, [0.1, 0.0], atol=1e-5)
    capped = ConnectivityQP(4).solve(np.array([0.1, 0.0]), 0.0, 0.3, np.zeros(2), np.zeros((0, 2)))
    assert capped.regime == Regime.EXACT and capped.saturated
    np.testing.assert_array_equal(capped.u, [0.1, 0.0])


def test_a_vanishing_gradient_far_below_epsilon_still_gets_a_command():
    """A gradient of 2.5e-11 asked for 0.01: the unit row's bound is 4e8 m/s. The relaxed solver
    lost the vertex to rounding and raised, which stopped the robot's script (paper-delay, N = 10)."""
    args = (np.array([0.0421, 0.0270]), 1.23e-05, None, np.array([-2.17e-11, 1.15e-11]),
            np.array([[0.656, -0.0788], [0.806, -0.373], [0.303, -0.378]]))
    relaxed = ConnectivityQP(10, epsilon=0.1, alpha="identity").solve(*args, share=0.1)
    capped = ConnectivityQP(10, epsilon=0.1).solve(*args, share=0.1)
    assert relaxed.regime == Regime.RELAXED and capped.regime == Regime.EXACT and capped.saturated
    np.testing.assert_allclose(relaxed.u, capped.u, atol=1e-5)  # full speed along the gradient's direction
    assert np.linalg.norm(capped.u) == pytest.approx(U_MAX, abs=1e-6)


def test_non_finite_data_stops_the_robot():
    result = ConnectivityQP(4).solve(np.array([0.1, 0.0]), np.nan, 0.3, np.ones(2), np.zeros((0, 2)))
    assert result.regime == Regime.STOPPED
    np.testing.assert_array_equal(result.u, 0.0)


def test_regimes_are_numbers_with_a_legend():
    assert [int(regime) for regime in Regime] == [0, 1, 2, 3]
    assert REGIME_NAMES == {0: "exact", 1: "relaxed", 2: "squeezed", 3: "stopped"}


def test_bad_shapes_raise_value_errors_naming_the_argument():
    qp = ConnectivityQP(4)
    with pytest.raises(ValueError, match="u_des"):
        qp.solve(np.zeros(3), 0.5, 0.1, np.zeros(2), np.zeros((0, 2)))
    with pytest.raises(ValueError, match="gradient"):
        qp.solve(np.zeros(2), 0.5, 0.1, np.zeros(3), np.zeros((0, 2)))
    with pytest.raises(ValueError, match="share"):
        qp.solve(np.zeros(2), 0.5, 0.1, np.zeros(2), np.zeros((0, 2)), share=-1.0)
    with pytest.raises(ValueError, match="u_max"):
        ConnectivityQP(4, u_max=0.0)
    with pytest.raises(ValueError, match="sides"):
        ConnectivityQP(4, sides=2)
    with pytest.raises(ValueError, match="fallback"):
        ConnectivityQP(4, fallback="hope")
    with pytest.raises(ValueError, match="alpha"):
        ConnectivityQP(4, alpha="linear")


def test_default_epsilon_and_share_come_from_the_constructor():
    gradient, u_des = np.array([1.0, 0.0]), np.array([-0.2, 0.0])
    explicit = ConnectivityQP(4).solve(u_des, 0.5, 0.3, gradient, np.zeros((0, 2)), share=0.25)
    defaults = ConnectivityQP(4, epsilon=0.3).solve(u_des, 0.5, None, gradient, np.zeros((0, 2)))
    np.testing.assert_allclose(defaults.u, explicit.u, atol=TOLERANCE)
    assert explicit.u[0] == pytest.approx(-0.05, abs=TOLERANCE)


def test_rows_of_departed_neighbors_are_released():
    qp = ConnectivityQP(4, max_neighbors=4)
    u_des = np.array([0.2, 0.0])
    # Neighbors ahead, the nearer one inside d_min: the robot must back off, 2 * 0.2 u_x <= GAMMA (0.2^2 - D_MIN^2) / 2.
    crowded = qp.solve(u_des, 1.0, 0.1, np.zeros(2), np.array([[-0.2, 0.0], [-0.3, 0.05]]))
    np.testing.assert_allclose(crowded.u, [GAMMA * (0.2**2 - D_MIN**2) / (4 * 0.2), 0.0], atol=TOLERANCE)
    alone = qp.solve(u_des * 0.5, 1.0, 0.1, np.zeros(2), np.zeros((0, 2)))
    np.testing.assert_array_equal(alone.u, u_des * 0.5)


def test_capacity_grows_beyond_max_neighbors():
    qp = ConnectivityQP(30, max_neighbors=2)
    angles = np.linspace(0, 2 * np.pi, 20, endpoint=False)
    rel = 0.26 * np.column_stack([np.cos(angles), np.sin(angles)])
    result = qp.solve(np.array([0.2, 0.1]), 1.0, 0.1, np.zeros(2), rel, share=1.0)
    assert qp.capacity >= 20
    assert result.regime == Regime.EXACT
    G, h = constraint_rows(1.0, 0.1, np.zeros(2), rel, share=1.0)
    assert np.all(G @ result.u >= h - TOLERANCE)
    # Surrounded at almost d_min on every side, the robot can barely move.
    assert np.linalg.norm(result.u) < 0.025


def test_warm_start_makes_a_repeated_solve_cheaper():
    instance = dict(u_des=np.array([-0.2, 0.05]), lambda2=0.4, epsilon=0.3, gradient=np.array([1.0, 0.3]),
                    rel_neighbors=np.array([[0.4, 0.1], [-0.3, 0.2]]))
    warm = ConnectivityQP(3)
    first = warm.solve(**instance)
    second = warm.solve(**instance)
    assert first.regime == second.regime == Regime.EXACT
    assert second.iterations < first.iterations
    np.testing.assert_allclose(second.u, first.u, atol=TOLERANCE)


def test_closed_loop_keeps_the_swarm_connected():
    """Single integrators with the disconnecting behaviour: one QP object per robot, reused every step."""
    n, epsilon, dt, gain = 5, 0.1, 0.1, 0.05
    positions = np.array([[0.0, 0.0], [0.5, 0.1], [0.2, 0.55], [0.75, 0.6], [0.4, 1.0]])
    angles = 2 * np.pi * np.arange(1, n + 1) / (n + 1)
    desired = gain * np.column_stack([np.cos(angles), np.sin(angles)])
    controllers = [ConnectivityQP(n) for _ in range(n)]
    lowest = np.inf
    for _ in range(300):
        distances = squareform(pdist(positions))
        lambda2, v2 = fiedler(edge_weights(distances, R))
        lowest = min(lowest, lambda2)
        gradients = lambda2_gradients(positions, distances, v2, R)
        velocities = np.zeros_like(positions)
        for i, controller in enumerate(controllers):
            near = (distances[i] <= R) & (np.arange(n) != i)
            result = controller.solve(desired[i], lambda2, epsilon, gradients[i], positions[i] - positions[near])
            assert result.regime == Regime.EXACT
            velocities[i] = result.u
        positions = positions + dt * velocities
    assert lowest >= epsilon * 0.95
    assert algebraic_connectivity(positions, R) < 0.2, "the swarm must have been pulled to the margin"
    assert pdist(positions).min() >= D_MIN


def _sliding_pair(margin: float, steps: int = 400) -> tuple[int, float]:
    """Two Khepera-like bodies 0.30 m apart, headings 45 degrees off the line between them, each pulled
    toward the other by its connectivity row (lambda2 just below epsilon) while it wants to slide past
    (the disconnecting behaviour's tangential u_des). Each QP sees the true centre-to-centre offset;
    its command drives the point `projection_distance` ahead of the axle (`DiffDrive`, quantized
    wheels), integrated as arcs. Returns (steps off EXACT, closest centre distance)."""
    drive = DiffDrive(max_speed=U_MAX)
    poses = np.array([[0.0, 0.0, np.pi / 4], [0.30, 0.0, -3 * np.pi / 4]])
    controllers = [ConnectivityQP(2, epsilon=0.3, margin=margin) for _ in poses]
    fallbacks, closest = 0, np.inf
    for _ in range(steps):
        wheels = []
        for i, controller in enumerate(controllers):
            offset = poses[i, :2] - poses[1 - i, :2]
            away = offset / np.linalg.norm(offset)
            result = controller.solve(0.05 * np.array([-away[1], away[0]]), 0.29, None, -0.5 * away, offset[None], share=0.5)
            fallbacks += result.regime != Regime.EXACT
            wheels.append(drive.wheel_speeds(result.u, poses[i, 2]))
        forward = np.array([(left + right) / 2 for left, right in wheels])
        turn = np.array([(right - left) / drive.wheel_distance for left, right in wheels])
        for _ in range(10):  # 10 ms sub-steps of the 0.1 s control period
            poses[:, 0] += forward * np.cos(poses[:, 2]) * 0.01
            poses[:, 1] += forward * np.sin(poses[:, 2]) * 0.01
            poses[:, 2] += turn * 0.01
            closest = min(closest, float(np.linalg.norm(poses[0, :2] - poses[1, :2])))
    return fallbacks, closest


def test_a_margin_of_the_projection_distance_covers_the_differential_drive_swing():
    """The QP steers the point l ahead of the axle; the distances are the centres'. A robot whose point
    slides sideways turns, and its centre then advances along its heading, toward the neighbour the
    QP held it off (connectivity.py's default collision_margin is l for this reason). With a margin
    of one step at u_max (0.02 m) the centres come inside d_min, where the push-out fights the
    connectivity row; with a margin of l they stay outside, and every step is exact."""
    l = DiffDrive().projection_distance
    fallbacks, closest = _sliding_pair(margin=0.02)
    assert closest < D_MIN and fallbacks > 0
    fallbacks, closest = _sliding_pair(margin=l)
    assert closest >= D_MIN and fallbacks == 0
