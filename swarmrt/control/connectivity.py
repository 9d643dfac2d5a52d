"""Algebraic connectivity of a distance-weighted swarm graph, its gradient, and the delay heuristic.

Notation follows docs/method.md: edge weight a_ij = exp((R^2 - d_ij^2)^2 / sigma) - 1 for d_ij <= R
(0 beyond), sigma = R^4 / ln 2, Laplacian L = D - A, lambda2 / v2 its Fiedler value / vector.
"""

from __future__ import annotations

import math
from functools import cache, lru_cache
from typing import Literal

import numpy as np
import scipy.sparse
import scipy.sparse.linalg
from scipy.linalg import lapack
from scipy.sparse.csgraph import connected_components
from scipy.spatial.distance import pdist, squareform

# Below this many robots the dense LAPACK solver (scipy.linalg.eigh with subset_by_index) beats
# ARPACK shift-invert (eigsh, sigma < 0) on this machine (2 cores). Measured by `swarmrt bench`
# (rows control.eigen_dense / control.eigen_sparse) on random connected layouts, positions uniform
# in a square of side 0.6 sqrt(N), R = 1; median ms dense / sparse:
#   N=100 0.24/1.17   N=200 0.98/2.34   N=300 2.38/3.00   N=400 4.31/3.80   N=600 10.4/6.6
#   N=800 21.9/9.4
SPARSE_EIGEN_MIN_N = 400

# Shift for shift-invert: L is positive semidefinite with a zero eigenvalue, so L - sigma I is
# factorizable only for sigma < 0; a small shift keeps lambda1, lambda2 the eigenvalues nearest it.
_SHIFT = -1e-2


_LN2 = np.log(2.0)


def _sigma(R: float) -> float:
    return R**4 / _LN2


def _check_radius(R: float) -> None:
    if not (math.isfinite(R) and R > 0):  # math's: np.isfinite costs a controller step 25 times as much
        raise ValueError(f"R must be a positive finite radius, got {R!r}")


def _check_square(matrix: np.ndarray, name: str) -> None:
    if matrix.ndim != 2 or matrix.shape[0] != matrix.shape[1] or matrix.shape[0] == 0:
        raise ValueError(f"{name} must be a non-empty square (N, N) array, got shape {matrix.shape}")


def edge_weights(distances: np.ndarray, R: float) -> np.ndarray:
    """Edge weights a_ij in [0, 1] for an array of distances (np.inf = unknown pair, weight 0).

    A square 2-D input is read as a pairwise distance matrix and gets a zero diagonal.
    """
    _check_radius(R)
    distances = np.asarray(distances, dtype=float)
    if np.isnan(distances).any() or (distances < 0).any():
        raise ValueError("distances must be non-negative (np.inf allowed), got NaN or negative entries")
    weights = _weights(distances, R)
    if weights.ndim == 2 and weights.shape[0] == weights.shape[1]:
        np.fill_diagonal(weights, 0.0)
    return weights


def _weights(distances: np.ndarray, R: float) -> np.ndarray:
    """edge_weights without its checks: float distances, all >= 0 or np.inf, and a valid R."""
    # A pair beyond R is taken at R, where the formula gives exactly exp(0) - 1 = 0: no mask to
    # build and apply, and far pairs cannot overflow exp. The linked ones get the same floats.
    return np.expm1((R * R - np.minimum(distances, R) ** 2) ** 2 / _sigma(R))


@lru_cache(maxsize=256)
def pair_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """np.triu_indices(n, 1) (the pairs i < j in pdist's order), read-only, once per n: it builds
    an n x n mask at every call, which was a third of the CBF's `_vertices` in a controller step."""
    i, j = np.triu_indices(n, 1)
    i.flags.writeable = j.flags.writeable = False
    return i, j


def laplacian(weights: np.ndarray) -> np.ndarray:
    """Graph Laplacian L = D - A of a symmetric (N, N) weight matrix."""
    weights = np.asarray(weights, dtype=float)
    _check_square(weights, "weights")
    result = -weights
    np.fill_diagonal(result, weights.sum(axis=1) - np.diagonal(weights))
    return result


def _orient(vector: np.ndarray) -> np.ndarray:
    """Fix the sign of an eigenvector: its first clearly nonzero component is positive."""
    first = np.argmax(np.abs(vector) > 1e-9)
    return -vector if vector[first] < 0 else vector


def _dense_second_eigenpair(L: np.ndarray) -> tuple[float, np.ndarray]:
    values, vectors = _dense_eigenpairs(L, 1, 1)
    return values[0], vectors[:, 0]


def _dense_eigenpairs(L: np.ndarray, first: int, last: int, vectors: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues first..last (0-based, ascending) of the symmetric L, and their unit vectors if asked.

    `scipy.linalg.eigh(L, subset_by_index=[first, last])` bit for bit: LAPACK's dsyevr called
    as eigh calls it, without eigh's per-call checks and workspace query, which cost a robot's
    controller step more than the 10 x 10 solve itself. Without `vectors`, dsyevr still finds the
    values by bisection, so they are the same floats.
    """
    lwork, liwork = _syevr_workspace(L.shape[0])
    values, found_vectors, found, _, info = lapack.dsyevr(L, compute_v=int(vectors), range="I", il=first + 1, iu=last + 1,
                                                          lwork=lwork, liwork=liwork, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"dsyevr failed (info={info})")
    return values[:found], found_vectors[:, :found]


def _sparse_second_eigenpair(L: np.ndarray) -> tuple[float, np.ndarray]:
    sparse_L = scipy.sparse.csc_matrix(L)
    count, labels = connected_components(sparse_L, directed=False)
    if count > 1:
        # A repeated zero eigenvalue stalls ARPACK; a component indicator, made orthogonal to the
        # all-ones vector, is an exact null-space eigenvector.
        vector = (labels == labels[0]) - np.mean(labels == labels[0])
        return 0.0, vector / np.linalg.norm(vector)
    # A fixed, generic start vector keeps ARPACK deterministic (it draws a random one otherwise).
    start = np.cos(2.399963 * np.arange(len(L)))
    try:
        values, vectors = scipy.sparse.linalg.eigsh(sparse_L, k=2, sigma=_SHIFT, which="LM", v0=start)
    except scipy.sparse.linalg.ArpackNoConvergence:
        # Near-repeated small eigenvalues (links about to break) can stall ARPACK; LAPACK always answers.
        return _dense_second_eigenpair(L)
    second = np.argsort(values)[1]
    return values[second], vectors[:, second] / np.linalg.norm(vectors[:, second])


def fiedler(weights: np.ndarray, method: Literal["auto", "dense", "sparse"] = "auto") -> tuple[float, np.ndarray]:
    """lambda2 and the unit Fiedler vector v2 of the graph with (N, N) symmetric `weights`.

    v2 is oriented so its first nonzero component is positive. For N = 1 there is no second
    eigenpair: lambda2 is 0 and v2 is [0]. For a disconnected graph lambda2 is 0 and v2 is some
    unit vector of the null space. method "auto" picks the faster eigensolver for N
    (see SPARSE_EIGEN_MIN_N); "dense" / "sparse" force one.
    """
    if method not in ("auto", "dense", "sparse"):
        raise ValueError(f"method must be 'auto', 'dense' or 'sparse', got {method!r}")
    L = laplacian(weights)
    n = L.shape[0]
    if n == 1:
        return 0.0, np.zeros(1)
    # ARPACK needs k = 2 < N - 1 eigenpairs, so tiny graphs always go dense.
    if method == "dense" or n <= 3 or (method == "auto" and n < SPARSE_EIGEN_MIN_N):
        value, vector = _dense_second_eigenpair(L)
    else:
        value, vector = _sparse_second_eigenpair(L)
    # Round-off can put the (mathematically non-negative) value a hair below zero.
    return max(float(value), 0.0), _orient(vector)


@cache
def _syevr_workspace(n: int) -> tuple[int, int]:
    """The workspace `scipy.linalg.eigh` gives LAPACK's dsyevr for an (n, n) matrix (it queries the same)."""
    lwork, liwork, _ = lapack.dsyevr_lwork(n, lower=1)
    return int(lwork), int(liwork)


def fiedler_value(weights: np.ndarray) -> float:
    """lambda2 alone: `fiedler(weights)[0]` bit for bit, cheaper where the dense solver runs.

    There dsyevr finds a subset of eigenvalues by bisection whether or not it also computes
    the eigenvector, so asking for the value only (and calling LAPACK as `eigh` does, without
    its per-call checks) gives the same float; the per-step swarm metric calls this.
    """
    L = laplacian(weights)
    n = L.shape[0]
    if n == 1:
        return 0.0
    if n > 3 and n >= SPARSE_EIGEN_MIN_N:
        return fiedler(weights)[0]
    values, _ = _dense_eigenpairs(L, 1, 1, vectors=False)
    return max(float(values[0]), 0.0)


_ZERO = np.zeros(1)


def pair_lambda2(pair_distances: np.ndarray, R: float) -> float:
    """lambda2 of the swarm whose pair distances (pdist's order, finite, >= 0) are given:
    `fiedler_value(squareform(edge_weights(pair_distances, R)))` bit for bit.

    The swarm metric calls it every step; at ten robots the checks and copies of that chain cost
    more than the eigensolve, so the same operations run here without them.
    """
    pair_distances = np.asarray(pair_distances, dtype=float)
    n = (1 + math.isqrt(1 + 8 * len(pair_distances))) // 2
    if n * (n - 1) // 2 != len(pair_distances):
        raise ValueError(f"pair_distances must hold n (n - 1) / 2 pairs, got {len(pair_distances)}")
    if n == 1:
        return 0.0
    if n > 3 and n >= SPARSE_EIGEN_MIN_N:
        return fiedler_value(squareform(edge_weights(pair_distances, R)))
    _check_radius(R)
    # One take puts each pair's weight at (i, j) and (j, i) and the appended 0 on the diagonal.
    weights = np.concatenate((_weights(pair_distances, R), _ZERO)).take(_pair_spread(n))
    L = -weights
    # laplacian() subtracts the zero diagonal from the row sums: the same floats.
    L.flat[::n + 1] = weights.sum(axis=1)
    values, _ = _dense_eigenpairs(L, 1, 1, vectors=False)
    return max(float(values[0]), 0.0)


@lru_cache(maxsize=16)
def _pair_spread(n: int) -> np.ndarray:
    """The (n, n) index that takes a vector of the n (n - 1) / 2 pair values (pdist's order)
    followed by one 0 to squareform's symmetric matrix; read-only, once per n."""
    i, j = pair_indices(n)
    spread = np.full((n, n), len(i))
    spread[i, j] = spread[j, i] = np.arange(len(i))
    spread.flags.writeable = False
    return spread


def eigen_cluster(weights: np.ndarray, gap: float, max_count: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """lambda2 and every next eigenvalue within `gap` of it (at most `max_count`), with unit eigenvectors.

    Returns values (m,) ascending and vectors (N, m), oriented as in `fiedler`. When lambda3 comes
    close to lambda2 the Fiedler vector alone mispredicts how lambda2 moves (docs/method.md's weak
    spot); constraining the whole cluster keeps the CBF honest. Dense solver: meant for the
    swarm sizes a robot's shared view holds.
    """
    if gap < 0 or max_count < 1:
        raise ValueError(f"gap must be >= 0 and max_count >= 1, got {gap!r} and {max_count!r}")
    L = laplacian(weights)
    n = L.shape[0]
    if n < 2:
        return np.zeros(1), np.zeros((n, 1))
    last = 1 if gap == 0 else min(max_count, n - 1)
    values, vectors = _dense_eigenpairs(L, 1, last)
    keep = values <= values[0] + gap
    vectors = np.column_stack([_orient(vector) for vector in vectors[:, keep].T])
    return np.maximum(values[keep], 0.0), vectors


def gradient_norm_bounds(distances: np.ndarray, v2: np.ndarray, R: float) -> np.ndarray:
    """An upper bound (N,) on |d lambda2 / d x_i| of every robot, from distances alone.

    sum_j |c(d_ij)| (v2_i - v2_j)^2 d_ij bounds the gradient's norm by the triangle inequality;
    a robot that only knows the distance matrix can compute it for the whole swarm, e.g. to
    split the connectivity constraint in proportion to what each robot can do.
    """
    distances = np.asarray(distances, dtype=float)
    _check_square(distances, "distances")
    finite = np.where(np.isfinite(distances), distances, 0.0)
    factors = np.abs(_weight_slope(distances, R)) * (v2[:, None] - v2[None, :]) ** 2 * finite
    np.fill_diagonal(factors, 0.0)
    return factors.sum(axis=1)


def algebraic_connectivity(positions: np.ndarray, R: float) -> float:
    """True lambda2 of the swarm at `positions` (N, 2), with unmodified distances."""
    positions = np.asarray(positions, dtype=float)
    if positions.ndim != 2 or positions.shape[1] != 2 or len(positions) == 0:
        raise ValueError(f"positions must be a non-empty (N, 2) array, got shape {positions.shape}")
    return fiedler(edge_weights(squareform(pdist(positions)), R))[0]


def _weight_slope(distances: np.ndarray, R: float) -> np.ndarray:
    """c(d) with d a_ij / d x_i = c(d_ij) (x_i - x_j); 0 beyond R."""
    slope = np.zeros_like(distances)
    linked = distances <= R
    gap = R * R - distances[linked] ** 2
    sigma = _sigma(R)
    slope[linked] = -(4.0 / sigma) * gap * np.exp(gap * gap / sigma)
    return slope


def lambda2_gradient(
    rel: np.ndarray, distances: np.ndarray, v2_i: float, v2_j: np.ndarray, R: float
) -> np.ndarray:
    """d lambda2 / d x_i (2,) for robot i from its k neighbors.

    rel: (k, 2) rows x_i - x_j. distances: (k,) distances the weights were computed from (may be
    inflated by `inflate`, the direction still comes from `rel`). v2_i, v2_j: Fiedler vector
    components of i and of its neighbors (k,).
    """
    rel = np.asarray(rel, dtype=float).reshape(-1, 2)
    distances = np.asarray(distances, dtype=float)
    v2_j = np.asarray(v2_j, dtype=float)
    _check_radius(R)
    if distances.shape != (len(rel),) or v2_j.shape != (len(rel),):
        raise ValueError(
            f"distances {distances.shape} and v2_j {v2_j.shape} must both have shape ({len(rel)},) "
            f"to match rel {rel.shape}"
        )
    factors = _weight_slope(distances, R) * (v2_i - v2_j) ** 2
    return factors @ rel


def lambda2_gradients(positions: np.ndarray, distances: np.ndarray, v2: np.ndarray, R: float) -> np.ndarray:
    """d lambda2 / d x_i for every robot at once, (N, 2).

    positions: (N, 2); distances: (N, N) used for the weights (may be inflated, np.inf = no
    link); v2: (N,) Fiedler vector.
    """
    positions = np.asarray(positions, dtype=float)
    distances = np.asarray(distances, dtype=float)
    v2 = np.asarray(v2, dtype=float)
    _check_radius(R)
    n = len(positions)
    if positions.shape != (n, 2) or distances.shape != (n, n) or v2.shape != (n,):
        raise ValueError(
            f"positions (N, 2), distances (N, N) and v2 (N,) must agree; got {positions.shape}, "
            f"{distances.shape}, {v2.shape}"
        )
    factors = _weight_slope(distances, R) * (v2[:, None] - v2[None, :]) ** 2
    np.fill_diagonal(factors, 0.0)
    # sum_j c_ij (x_i - x_j) = x_i sum_j c_ij - sum_j c_ij x_j: no (N, N, 2) intermediate.
    return factors.sum(axis=1)[:, None] * positions - factors @ positions


def inflate(
    distances: np.ndarray, v_max: float, tau: float | np.ndarray, kappa: float
) -> np.ndarray:
    """Delay heuristic: delta = d + 2 v_max (tau + kappa), tau a scalar or per-pair ages."""
    if v_max < 0 or kappa < 0:
        raise ValueError(f"v_max and kappa must be non-negative, got v_max={v_max!r}, kappa={kappa!r}")
    tau = np.asarray(tau, dtype=float)
    if (tau < 0).any():
        raise ValueError("tau must be non-negative (a delay or an age)")
    return np.asarray(distances, dtype=float) + 2.0 * v_max * (tau + kappa)
