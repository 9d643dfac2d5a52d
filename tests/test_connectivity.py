"""Edge weights, Laplacian spectrum, lambda2 gradient and delay heuristic (swarmrt.control.connectivity)."""

import numpy as np
import scipy.linalg
import pytest
from scipy.sparse.csgraph import connected_components
from scipy.spatial.distance import pdist, squareform

from swarmrt.control.connectivity import SPARSE_EIGEN_MIN_N
from swarmrt.control.connectivity import (
    algebraic_connectivity,
    edge_weights,
    eigen_cluster,
    fiedler,
    fiedler_value,
    gradient_norm_bounds,
    inflate,
    lambda2_gradient,
    lambda2_gradients,
    laplacian,
    pair_lambda2,
)
from swarmrt.config import validate
from swarmrt.metrics import SwarmMetrics

R = 1.0


def connected_layout(rng: np.random.Generator, n: int) -> np.ndarray:
    """Positions uniform in a square of side 0.6 sqrt(n), redrawn until connected at R."""
    while True:
        positions = rng.uniform(0.0, 0.6 * np.sqrt(n), size=(n, 2))
        if algebraic_connectivity(positions, R) > 1e-6:
            return positions


def test_weights_lie_in_unit_interval_and_hit_the_ends():
    distances = np.array([0.0, 0.3, 0.7, 0.999, 1.0, 1.5, np.inf])
    weights = edge_weights(distances, R)
    assert weights[0] == pytest.approx(1.0)
    assert np.all((weights >= 0) & (weights <= 1))
    assert np.all(np.diff(weights[:5]) < 0), "weight must fall with distance inside R"
    assert np.all(weights[4:] == 0.0)


def test_weights_are_the_formula_on_the_linked_pairs_to_the_last_bit():
    # The weights go through the formula with far pairs taken at R (no mask): the same floats as
    # the formula on the linked pairs alone, and +0.0 beyond R.
    rng = np.random.default_rng(12)
    for radius in (1.0, 0.8, 3.7):
        distances = np.concatenate([rng.uniform(0.0, 2.0 * radius, 500), [0.0, radius, np.nextafter(radius, 0.0),
                                                                          np.nextafter(radius, np.inf), 1e300, np.inf]])
        expected = np.zeros_like(distances)
        linked = distances <= radius
        expected[linked] = np.expm1((radius * radius - distances[linked] ** 2) ** 2 / (radius**4 / np.log(2.0)))
        assert edge_weights(distances, radius).tobytes() == expected.tobytes()


def test_weights_scale_with_radius():
    assert edge_weights(np.array([1.0]), 2.0)[0] == pytest.approx(edge_weights(np.array([0.5]), 1.0)[0])


def test_square_input_gets_zero_diagonal():
    weights = edge_weights(np.zeros((3, 3)), R)
    assert np.all(np.diagonal(weights) == 0)
    assert np.all(weights[~np.eye(3, dtype=bool)] == pytest.approx(1.0))


@pytest.mark.parametrize("bad", [np.array([-0.1]), np.array([np.nan])])
def test_weights_reject_bad_distances(bad):
    with pytest.raises(ValueError, match="distances"):
        edge_weights(bad, R)


@pytest.mark.parametrize("radius", [0.0, -1.0, np.inf])
def test_weights_reject_bad_radius(radius):
    with pytest.raises(ValueError, match="R"):
        edge_weights(np.array([0.5]), radius)


def test_laplacian_rows_sum_to_zero_and_ignore_self_loops():
    weights = np.array([[5.0, 1.0, 0.5], [1.0, 0.0, 2.0], [0.5, 2.0, 0.0]])
    L = laplacian(weights)
    np.testing.assert_allclose(L.sum(axis=1), 0.0)
    np.testing.assert_allclose(np.diagonal(L), [1.5, 3.0, 2.5])
    with pytest.raises(ValueError, match="weights"):
        laplacian(np.ones((2, 3)))


@pytest.mark.parametrize("n", [2, 5, 30])
def test_complete_graph_with_equal_weights(n):
    w = 0.37
    weights = w * (np.ones((n, n)) - np.eye(n))
    value, vector = fiedler(weights)
    assert value == pytest.approx(n * w)
    assert np.linalg.norm(vector) == pytest.approx(1.0)


@pytest.mark.parametrize("n", [3, 8, 50])
def test_path_graph(n):
    weights = np.diag(np.ones(n - 1), 1) + np.diag(np.ones(n - 1), -1)
    value, vector = fiedler(weights)
    assert value == pytest.approx(2.0 * (1.0 - np.cos(np.pi / n)))
    np.testing.assert_allclose(laplacian(weights) @ vector, value * vector, atol=1e-10)
    # The path's Fiedler vector is monotone along the path; the sign convention makes it decreasing.
    assert vector[0] > 0
    assert np.all(np.diff(vector) < 0)


def test_single_robot_has_zero_connectivity():
    value, vector = fiedler(np.zeros((1, 1)))
    assert value == 0.0
    assert vector.shape == (1,)
    assert algebraic_connectivity(np.zeros((1, 2)), R) == 0.0


@pytest.mark.parametrize("seed", range(20))
def test_lambda2_positive_iff_connected(seed):
    rng = np.random.default_rng(seed)
    positions = rng.uniform(0.0, 2.5, size=(8, 2))
    distances = squareform(pdist(positions))
    components, _ = connected_components(distances <= R, directed=False)
    value = algebraic_connectivity(positions, R)
    if components == 1:
        assert value > 1e-9
    else:
        assert value == pytest.approx(0.0, abs=1e-12)


def test_unknown_pairs_count_as_no_link():
    distances = np.array([[0.0, 0.5, np.inf], [0.5, 0.0, np.inf], [np.inf, np.inf, 0.0]])
    assert fiedler(edge_weights(distances, R))[0] == pytest.approx(0.0, abs=1e-12)


def test_sign_convention_is_deterministic():
    rng = np.random.default_rng(3)
    weights = edge_weights(squareform(pdist(connected_layout(rng, 12))), R)
    _, vector = fiedler(weights)
    _, again = fiedler(weights.copy())
    np.testing.assert_array_equal(vector, again)
    assert vector[np.argmax(np.abs(vector) > 1e-9)] > 0


@pytest.mark.parametrize("seed", range(3))
def test_dense_and_sparse_solvers_agree(seed):
    rng = np.random.default_rng(seed)
    weights = edge_weights(squareform(pdist(connected_layout(rng, 60))), R)
    dense_value, dense_vector = fiedler(weights, method="dense")
    sparse_value, sparse_vector = fiedler(weights, method="sparse")
    assert sparse_value == pytest.approx(dense_value, rel=1e-9)
    np.testing.assert_allclose(sparse_vector, dense_vector, atol=1e-7)


def test_auto_method_goes_sparse_for_large_swarms():
    n = SPARSE_EIGEN_MIN_N
    weights = np.diag(np.ones(n - 1), 1) + np.diag(np.ones(n - 1), -1)
    assert fiedler(weights)[0] == pytest.approx(2.0 * (1.0 - np.cos(np.pi / n)), rel=1e-6)


def test_the_value_alone_is_fiedlers_value_to_the_last_bit():
    # The per-step swarm metric asks for lambda2 alone; recorded runs must not move by a bit.
    rng = np.random.default_rng(12)
    for n in [1, 2, 3, 4, 10, 37, 120]:
        for spread in (0.3, 0.6, 1.2):  # dense, connected at the edge, mostly disconnected
            weights = edge_weights(squareform(pdist(rng.uniform(0.0, spread * np.sqrt(n), size=(n, 2)))), R)
            assert fiedler_value(weights) == fiedler(weights)[0]


def test_the_eigenpairs_are_eighs_to_the_last_bit():
    # The controller's cluster and fiedler() call LAPACK as scipy.linalg.eigh does, without its checks.
    rng = np.random.default_rng(13)
    for n in [2, 3, 5, 10, 37]:
        for spread in (0.3, 0.6, 1.2):
            weights = edge_weights(squareform(pdist(rng.uniform(0.0, spread * np.sqrt(n), size=(n, 2)))), R)
            L = laplacian(weights)
            last = min(3, n - 1)
            values, vectors = scipy.linalg.eigh(L, subset_by_index=[1, last], check_finite=False)
            keep = values <= values[0] + 0.05
            cluster_values, cluster_vectors = eigen_cluster(weights, gap=0.05)
            assert np.array_equal(cluster_values, np.maximum(values[keep], 0.0))
            assert np.array_equal(np.abs(cluster_vectors), np.abs(vectors[:, keep]))  # up to each vector's sign
            value, vector = scipy.linalg.eigh(L, subset_by_index=[1, 1], check_finite=False)
            assert fiedler(weights, method="dense")[0] == max(float(value[0]), 0.0)
            assert np.array_equal(np.abs(fiedler(weights, method="dense")[1]), np.abs(vector[:, 0]))


def test_the_swarm_metric_is_the_checked_chain_to_the_last_bit():
    # pair_lambda2 skips the checks and copies of fiedler_value(squareform(edge_weights(...))).
    rng = np.random.default_rng(17)
    for n in [1, 2, 3, 4, 10, 37, SPARSE_EIGEN_MIN_N]:
        for spread in (0.3, 0.6, 1.2, 3.0):  # the widest leaves most of them apart: lambda2 = 0
            distances = pdist(rng.uniform(0.0, spread * np.sqrt(n), size=(n, 2)))
            assert pair_lambda2(distances, 0.8) == fiedler_value(squareform(edge_weights(distances, 0.8)))
    with pytest.raises(ValueError, match="R must be"):
        pair_lambda2(np.ones(3), 0.0)
    with pytest.raises(ValueError, match="pairs"):
        pair_lambda2(np.ones(44), 0.8)
    metrics = SwarmMetrics(validate({"run": {"robots": 10}}))
    before, after = rng.uniform(0.0, 2.0, size=(2, 10, 3))
    metrics(before)
    values = metrics(after)
    assert values["mean_speed"] == float(np.linalg.norm(after[:, :2] - before[:, :2], axis=1).mean()) * 10.0
    assert values["lambda2"] == fiedler_value(edge_weights(squareform(pdist(after[:, :2])), 1.0))


def test_the_swarm_metrics_are_the_plain_numpy_values_to_the_last_bit():
    # SwarmMetrics picks its pair distances from cdist's matrix for few robots and averages without
    # ndarray.mean: neither may move a recorded metric by a bit, on either side of the cdist limit.
    rng = np.random.default_rng(19)
    for n in [2, 3, 10, 50, 51, 120]:
        metrics = SwarmMetrics(validate({"run": {"robots": n}}))
        before, after = rng.uniform(0.0, 0.6 * np.sqrt(n), size=(2, n, 3))
        metrics(before)
        values = metrics(after)
        distances = pdist(after[:, :2])
        assert values["min_distance"] == float(distances.min())
        assert values["mean_speed"] == float(np.linalg.norm(after[:, :2] - before[:, :2], axis=1).mean()) * 10.0
        assert values["lambda2"] == fiedler_value(squareform(edge_weights(distances, 1.0)))


def test_sparse_method_on_disconnected_graph():
    n = 40
    weights = np.zeros((n, n))
    weights[:10, :10] = 0.5  # one cluster, thirty isolated robots
    value, vector = fiedler(weights, method="sparse")
    assert value == 0.0
    np.testing.assert_allclose(laplacian(weights) @ vector, 0.0, atol=1e-12)
    assert np.linalg.norm(vector) == pytest.approx(1.0)
    assert abs(vector.sum()) < 1e-12


def test_sparse_method_on_tiny_graph_and_unknown_method():
    assert fiedler(np.ones((3, 3)), method="sparse")[0] == pytest.approx(3.0)
    with pytest.raises(ValueError, match="method"):
        fiedler(np.ones((3, 3)), method="fast")


def finite_difference_gradients(positions: np.ndarray, step: float = 1e-6) -> np.ndarray:
    result = np.zeros_like(positions)
    for index in np.ndindex(positions.shape):
        ahead, behind = positions.copy(), positions.copy()
        ahead[index] += step
        behind[index] -= step
        result[index] = (algebraic_connectivity(ahead, R) - algebraic_connectivity(behind, R)) / (2 * step)
    return result


@pytest.mark.parametrize("seed", range(8))
def test_gradient_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    n = 6
    while True:
        positions = connected_layout(rng, n)
        distances = squareform(pdist(positions))
        spectrum = np.linalg.eigvalsh(laplacian(edge_weights(distances, R)))
        # A simple lambda2 is differentiable; a near-repeated one is not.
        if spectrum[2] - spectrum[1] > 0.05:
            break
    _, v2 = fiedler(edge_weights(distances, R))
    analytic = lambda2_gradients(positions, distances, v2, R)
    np.testing.assert_allclose(analytic, finite_difference_gradients(positions), atol=1e-6)
    assert np.abs(analytic).max() > 1e-3, "a connected layout must have some nonzero gradient"


def test_per_robot_gradient_equals_row_of_all_gradients():
    rng = np.random.default_rng(11)
    positions = connected_layout(rng, 10)
    distances = inflate(squareform(pdist(positions)), v_max=0.2, tau=0.1, kappa=0.04)
    _, v2 = fiedler(edge_weights(distances, R))
    every = lambda2_gradients(positions, distances, v2, R)
    for i in range(10):
        others = np.flatnonzero(np.arange(10) != i)
        own = lambda2_gradient(positions[i] - positions[others], distances[i, others], v2[i], v2[others], R)
        np.testing.assert_allclose(own, every[i], atol=1e-14)


def test_gradient_ignores_pairs_beyond_range():
    rel = np.array([[1.5, 0.0], [0.0, 0.8]])
    far = lambda2_gradient(rel, np.array([1.5, np.inf]), 0.5, np.array([-0.5, -0.5]), R)
    np.testing.assert_array_equal(far, 0.0)


def test_gradient_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="distances"):
        lambda2_gradient(np.zeros((3, 2)), np.ones(2), 0.1, np.zeros(3), R)
    with pytest.raises(ValueError, match="positions"):
        lambda2_gradients(np.zeros((3, 2)), np.ones((3, 3)), np.zeros(4), R)


def test_inflate_adds_worst_case_separation():
    distances = np.array([[0.0, 0.5], [0.5, 0.0]])
    np.testing.assert_allclose(inflate(distances, 0.2, 0.3, 0.04), distances + 2 * 0.2 * 0.34)
    ages = np.array([[0.0, 0.1], [0.2, 0.0]])
    np.testing.assert_allclose(inflate(distances, 0.2, ages, 0.0), distances + 0.4 * ages)
    assert inflate(np.array([np.inf]), 0.2, 0.1, 0.04)[0] == np.inf


def test_inflation_never_raises_connectivity():
    rng = np.random.default_rng(5)
    distances = squareform(pdist(connected_layout(rng, 10)))
    true_value = fiedler(edge_weights(distances, R))[0]
    assert fiedler(edge_weights(inflate(distances, 0.2, 0.1, 0.04), R))[0] < true_value


@pytest.mark.parametrize("kwargs", [dict(v_max=-0.1), dict(kappa=-0.1), dict(tau=-1.0)])
def test_inflate_rejects_negative_parameters(kwargs):
    arguments = dict(v_max=0.2, tau=0.1, kappa=0.04) | kwargs
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        inflate(np.array([0.5]), **arguments)


def test_algebraic_connectivity_rejects_bad_positions():
    with pytest.raises(ValueError, match="positions"):
        algebraic_connectivity(np.zeros((4, 3)), R)


def test_eigen_cluster_returns_the_eigenvalues_near_lambda2():
    # Equilateral triangle: lambda2 = lambda3 = 3 a(d), a repeated eigenvalue.
    side = 0.8
    triangle = np.array([[0.0, 0.0], [side, 0.0], [side / 2, side * np.sqrt(3) / 2]])
    weights = edge_weights(squareform(pdist(triangle)), 1.0)
    values, vectors = eigen_cluster(weights, gap=0.05)
    assert values.shape == (2,) and values[0] == pytest.approx(values[1])
    assert values[0] == pytest.approx(fiedler(weights)[0])
    assert np.allclose(vectors.T @ vectors, np.eye(2), atol=1e-9)
    assert np.allclose(laplacian(weights) @ vectors, vectors * values, atol=1e-9)
    # With no gap only lambda2 itself is kept.
    assert eigen_cluster(weights, gap=0.0)[0].shape[0] >= 1
    path = edge_weights(squareform(pdist(np.column_stack((np.arange(5) * 0.6, np.zeros(5))))), 1.0)
    values, _ = eigen_cluster(path, gap=1e-6)
    assert values.shape == (1,)


@pytest.mark.parametrize("seed", range(5))
def test_gradient_norm_bounds_bound_the_true_gradients(seed):
    positions = connected_layout(np.random.default_rng(seed), 8)
    distances = squareform(pdist(positions))
    _, v2 = fiedler(edge_weights(distances, 1.0))
    gradients = lambda2_gradients(positions, distances, v2, 1.0)
    bounds = gradient_norm_bounds(distances, v2, 1.0)
    assert np.all(np.linalg.norm(gradients, axis=1) <= bounds + 1e-12)
    assert bounds.max() > 0
