"""The emulated radio: who hears a packet, when it arrives, and what range and bearing it carries.

`LinkModel` is pure apart from the seeded generator handed in: the lockstep
driver calls `transmissions` once per control step for all senders, the live hub
once per received packet. Both call `measure` when a packet is delivered, with
the poses at that moment (DESIGN.md, "Timing contract"); the lockstep calls the
twins without the argument checks (`*_unchecked`), its arguments being its own.
Robots are addressed by index (rows of the pose array); mapping ids to indices
is the caller's job.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np
from scipy.spatial import KDTree
from scipy.spatial.distance import cdist

from swarmrt.config import LinkConfig, VariableDelay
from swarmrt.geometry import wrap_angle


class Transmissions(NamedTuple):
    """Deliveries of one `transmissions` call, as parallel arrays ordered by sender slot, then receiver.

    `slot` is each delivery's index into the call's `senders` (one packet per slot: a robot
    may send twice in one call). A named tuple: as immutable as a frozen dataclass, built for
    half its cost (the lockstep builds one per step)."""

    slot: np.ndarray
    sender: np.ndarray
    receiver: np.ndarray
    arrival: np.ndarray
    lost: int
    out_of_range: int


class LinkModel:
    """Range-limited, lossy, delayed radio with noisy range-and-bearing sensing."""

    def __init__(self, config: LinkConfig, n_robots: int, rng: np.random.Generator) -> None:
        if n_robots < 1:
            raise ValueError(f"n_robots must be >= 1, got {n_robots}")
        self.config = config
        self.n_robots = n_robots
        self._rng = rng
        self.receive_delay: np.ndarray = _receive_delays(config.delay, n_robots, rng)
        # Loss and jitter draw a number for each pair in range, in the pairs' order: only without
        # both may the pairs be found in another order.
        self._draws_follow_pairs = config.loss > 0 or config.jitter > 0
        # Without loss, jitter and noise no draw of the stream is ever used after the delays': none
        # is made. With any of them every draw is made, each setting's or not, so that the stream
        # does not depend on which are set.
        self._draws_used = self._draws_follow_pairs or config.range_noise > 0 or config.bearing_noise > 0

    def transmissions(self, senders: np.ndarray, positions: np.ndarray, send_time: float | np.ndarray,
                      by_receiver: bool = False) -> Transmissions:
        """Who hears each sender's packet sent at `send_time` (one time, or one per sender), and when.

        A robot hears a sender within `range` (inclusive) at send time, itself excluded,
        unless the delivery is lost; it receives at send_time + latency + U(0, jitter)
        + its own receive delay. `by_receiver`: the deliveries ordered by receiver, then
        sender slot (the same deliveries, stably sorted by receiver).
        """
        senders = np.asarray(senders, dtype=np.intp)
        positions = np.asarray(positions, dtype=float)
        if positions.shape != (self.n_robots, 2):
            raise ValueError(f"positions must have shape ({self.n_robots}, 2), got {positions.shape}")
        # One reduction checks both bounds: seen as unsigned, a negative index is huge.
        if senders.ndim != 1 or (senders.size and np.maximum.reduce(senders.view(np.uintp)) >= self.n_robots):
            raise ValueError(f"senders must be a 1-D array of indices in [0, {self.n_robots})")
        send_times = np.asarray(send_time, dtype=float)
        if send_times.ndim and send_times.shape != senders.shape:
            raise ValueError(f"send_time must be one time or one per sender, got shape {send_times.shape}")
        return self.transmissions_unchecked(senders, positions, send_times if send_times.ndim else float(send_times),
                                            by_receiver)

    def transmissions_unchecked(self, senders: np.ndarray | None, positions: np.ndarray, send_time: float | np.ndarray,
                                by_receiver: bool = False) -> Transmissions:
        """`transmissions` for a caller whose arguments are right by construction (the lockstep's):
        `senders` an intp array of robot indices, or None for every robot in index order (slot i is
        robot i); `positions` a float (N, 2) array; `send_time` a float or a float array of one per sender."""
        if senders is None:
            points, n_senders = positions, self.n_robots
        else:
            # take: ndarray's fast path for gathering rows, a fraction of fancy indexing's cost on small arrays.
            points, n_senders = positions.take(senders, axis=0), senders.size
        slot, receiver = _pairs_in_range(points, positions, self.config.range, senders,
                                         by_receiver and not self._draws_follow_pairs)
        in_range = slot.size
        if self.config.loss > 0:
            delivered = self._rng.random(in_range) >= self.config.loss
            slot, receiver = slot[delivered], receiver[delivered]
            jitter = self._rng.random(slot.size)
        elif self._draws_used:
            # U[0, 1) >= 0 always: every delivery stays. The loss draw is drawn all the same, so that
            # the stream does not depend on `loss`; with the jitter's, it is one draw.
            jitter = self._rng.random(2 * in_range)[in_range:]
        start = (send_time.take(slot) if isinstance(send_time, np.ndarray) else send_time) + self.config.latency
        if self.config.jitter > 0:
            # U(0, jitter) as Generator.uniform computes it (0 + jitter U) from the same draws, then, in
            # place, in an order that adds the same numbers: (send time + latency) + jitter + delay.
            arrival = jitter * self.config.jitter
            arrival += start
            arrival += self.receive_delay.take(receiver)
        else:
            # U(0, 0) is 0, and (0 + start) + delay is delay + (start + 0.0): the same floats without
            # the jitter's array (+ 0.0 makes -0.0 +0.0, as 0 + does).
            arrival = self.receive_delay.take(receiver)
            arrival += start + 0.0
        if by_receiver and self._draws_follow_pairs:
            order = receiver.argsort(kind="stable")
            slot, receiver, arrival = slot[order], receiver[order], arrival[order]
        return Transmissions(
            slot=slot,
            sender=slot if senders is None else senders.take(slot),
            receiver=receiver,
            arrival=arrival,
            lost=in_range - slot.size,
            out_of_range=n_senders * (self.n_robots - 1) - in_range,
        )

    def measure(self, senders: np.ndarray, receivers: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Noisy range (m, >= 0) and bearing (rad, receiver's body frame, in (-pi, pi]) of each sender.

        `poses` ((N, 3): x, y, theta) are the poses at delivery time.
        """
        senders = np.asarray(senders, dtype=np.intp)
        receivers = np.asarray(receivers, dtype=np.intp)
        poses = np.asarray(poses, dtype=float)
        if poses.shape != (self.n_robots, 3):
            raise ValueError(f"poses must have shape ({self.n_robots}, 3), got {poses.shape}")
        if senders.shape != receivers.shape or senders.ndim != 1:
            raise ValueError(f"senders and receivers must be 1-D and of equal length, got {senders.shape} and {receivers.shape}")
        return self.measure_unchecked(senders, receivers, poses)

    def measure_unchecked(self, senders: np.ndarray, receivers: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`measure` for a caller whose arguments are right by construction (the lockstep's): index
        arrays of robots of equal length, a float (N, 3) poses array."""
        receiver_poses = poses.take(receivers, axis=0)
        offset = poses.take(senders, axis=0)
        offset -= receiver_poses
        dx, dy = offset[:, 0], offset[:, 1]
        distance = np.hypot(dx, dy)
        heading = np.arctan2(dy, dx)
        heading -= receiver_poses[:, 2]
        if self._draws_used:
            # One draw for both noises: the same numbers, in the same order, as two draws of n. It is
            # drawn even without noise, so the stream goes on alike. Then a zero noise adds nothing: it
            # would add +-0 to a distance >= 0 kept by the maximum, and to a bearing whose wrapping
            # starts with pi - bearing, where -0 and +0 give the same float.
            n = distance.size
            noise = self._rng.standard_normal(2 * n)
            if self.config.range_noise:
                distance = np.maximum(distance + self.config.range_noise * noise[:n], 0.0)
            if self.config.bearing_noise:
                heading += self.config.bearing_noise * noise[n:]
        return distance, wrap_angle(heading, out=heading)


# Below this many sender-robot pairs a dense distance matrix beats building KD-trees
# (measured: 10 robots 7 vs 29 us, 200 robots 256 vs 343 us, 400 robots 1094 vs 531 us).
_DENSE_PAIRS_MAX = 300 * 300


def _pairs_in_range(points: np.ndarray, positions: np.ndarray, radius: float, skip: np.ndarray | None,
                    by_column: bool) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) with |points[i] - positions[j]| <= radius and j != skip[i] (skip None: the points are
    the positions, and j != i), ordered by i then j, or with `by_column` by j then i."""
    if len(points) * len(positions) <= _DENSE_PAIRS_MAX:
        near = cdist(points, positions) <= radius
        if skip is None:
            near.put(_diagonal(len(points)), False)  # put: a third of the cost of setting near[rows, rows]
        else:
            near[np.arange(len(points)), skip] = False
        if by_column:
            j, i = near.T.nonzero()
            return i, j
        return near.nonzero()
    # Single-shot trees: skipping balancing makes the build, the dominant cost, cheaper.
    point_tree = KDTree(points, balanced_tree=False, compact_nodes=False)
    robot_tree = KDTree(positions, balanced_tree=False, compact_nodes=False)
    pairs = point_tree.sparse_distance_matrix(robot_tree, radius, output_type="ndarray")
    pairs = pairs[pairs["j"] != (pairs["i"] if skip is None else skip[pairs["i"]])]
    order = np.lexsort((pairs["i"], pairs["j"]) if by_column else (pairs["j"], pairs["i"]))
    return pairs["i"][order], pairs["j"][order]


@lru_cache(maxsize=16)
def _diagonal(n: int) -> np.ndarray:
    """The flat indices of an (n, n) matrix's diagonal, read-only, once per n."""
    diagonal = np.arange(0, n * n, n + 1)
    diagonal.flags.writeable = False
    return diagonal


def _receive_delays(delay: float | list[float] | VariableDelay, n_robots: int, rng: np.random.Generator) -> np.ndarray:
    """Per-robot extra receive delay (s) from the `link.delay` setting."""
    if isinstance(delay, VariableDelay):
        if not delay.variable:
            return np.full(n_robots, delay.max)
        delays = rng.uniform(0.0, delay.max, n_robots)
        # The sweep's "max delay" must be reached by someone, so one robot gets it exactly.
        delays[rng.integers(n_robots)] = delay.max
        return delays
    if isinstance(delay, list):
        if len(delay) != n_robots:
            raise ValueError(f"link.delay lists {len(delay)} delays but there are {n_robots} robots")
        return np.array(delay, dtype=float)
    return np.full(n_robots, float(delay))
