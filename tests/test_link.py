import math

import numpy as np
import pytest

from swarmrt.config import LinkConfig, VariableDelay
from swarmrt.geometry import wrap_angle
from swarmrt.link import LinkModel


def make_link(n: int, seed: int = 0, **settings) -> LinkModel:
    return LinkModel(LinkConfig(**settings), n, np.random.default_rng(seed))


def deliveries(transmissions) -> set[tuple[int, int]]:
    return set(zip(transmissions.sender.tolist(), transmissions.receiver.tolist()))


def test_range_cut_off_is_inclusive_and_exact():
    just_beyond = np.nextafter(1.0, 2.0)
    positions = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, -1.0], [just_beyond, 0.0], [0.0, just_beyond]])
    sent = make_link(5, range=1.0).transmissions(np.array([0]), positions, 0.0)
    assert deliveries(sent) == {(0, 1), (0, 2)}
    assert sent.out_of_range == 2
    assert sent.lost == 0


def test_no_self_delivery_even_when_robots_coincide():
    positions = np.zeros((4, 2))
    sent = make_link(4).transmissions(np.arange(4), positions, 0.0)
    assert deliveries(sent) == {(s, r) for s in range(4) for r in range(4) if s != r}


def test_deliveries_are_ordered_by_sender_then_receiver():
    positions = np.random.default_rng(3).uniform(0, 2, (30, 2))
    senders = np.array([7, 2, 19])
    sent = make_link(30).transmissions(senders, positions, 0.0)
    slot = np.array([senders.tolist().index(s) for s in sent.sender])
    assert np.all(np.diff(slot * 30 + sent.receiver) > 0)


@pytest.mark.parametrize("robots", [40, 500])  # the small and the large swarm take different neighbor searches
def test_every_pair_in_range_and_no_other_is_heard(robots):
    positions = np.random.default_rng(robots).uniform(0, 0.6 * math.sqrt(robots), (robots, 2))
    senders = np.arange(0, robots, 3)
    sent = make_link(robots).transmissions(senders, positions, 0.0)
    gaps = np.linalg.norm(positions[senders, None] - positions[None, :], axis=2)
    expected = {(int(senders[i]), int(j)) for i, j in zip(*np.nonzero(gaps <= 1.0)) if senders[i] != j}
    assert deliveries(sent) == expected
    slot = np.searchsorted(senders, sent.sender)
    assert np.all(np.diff(slot * robots + sent.receiver) > 0)


def test_loss_drops_the_configured_fraction():
    n, steps, loss = 40, 25, 0.2
    link = make_link(n, seed=11, loss=loss)
    positions = np.random.default_rng(0).uniform(0, 0.5, (n, 2))  # everyone in range of everyone
    delivered = lost = 0
    for step in range(steps):
        sent = link.transmissions(np.arange(n), positions, step * 0.1)
        delivered += sent.sender.size
        lost += sent.lost
    attempts = n * (n - 1) * steps
    assert delivered + lost == attempts
    binomial_std = math.sqrt(attempts * loss * (1 - loss))
    assert abs(delivered - (1 - loss) * attempts) < 4 * binomial_std


@pytest.mark.parametrize(("loss", "expected"), [(0.0, 6), (1.0, 0)])
def test_loss_extremes(loss, expected):
    sent = make_link(3, loss=loss).transmissions(np.arange(3), np.zeros((3, 2)), 0.0)
    assert sent.sender.size == expected
    assert sent.lost == 6 - expected


def test_arrival_is_send_time_plus_latency_plus_receiver_delay_without_jitter():
    delays = [0.0, 0.05, 0.2, 0.7]
    link = make_link(4, latency=0.1, delay=delays)
    sent = link.transmissions(np.arange(4), np.zeros((4, 2)), 3.0)
    np.testing.assert_allclose(sent.arrival, 3.0 + 0.1 + np.array(delays)[sent.receiver], rtol=0, atol=1e-12)


def test_jitter_spreads_arrivals_over_its_interval():
    n, latency, jitter = 20, 0.1, 0.05
    link = make_link(n, latency=latency, jitter=jitter, delay=0.02)
    sent = link.transmissions(np.arange(n), np.zeros((n, 2)), 1.0)
    extra = sent.arrival - (1.0 + latency + 0.02)
    assert extra.min() >= 0 and extra.max() <= jitter
    assert extra.max() - extra.min() > 0.9 * jitter  # 380 uniform draws cover the interval


def test_delay_list_must_match_robot_count():
    with pytest.raises(ValueError, match="link.delay"):
        make_link(3, delay=[0.1, 0.2])


def test_variable_delay_has_one_robot_at_max_and_the_rest_within():
    link = make_link(50, seed=5, delay=VariableDelay(max=0.1))
    assert np.count_nonzero(link.receive_delay == 0.1) >= 1
    assert np.all((link.receive_delay >= 0) & (link.receive_delay <= 0.1))
    assert np.unique(link.receive_delay).size > 40


def test_fixed_variable_delay_puts_everyone_at_max():
    link = make_link(5, delay=VariableDelay(max=0.1, variable=False))
    np.testing.assert_array_equal(link.receive_delay, np.full(5, 0.1))


def test_scalar_delay_applies_to_everyone():
    np.testing.assert_array_equal(make_link(3, delay=0.3).receive_delay, np.full(3, 0.3))


@pytest.mark.parametrize(
    ("receiver_pose", "sender_xy", "bearing"),
    [
        ((0, 0, 0), (1, 0), 0.0),
        ((0, 0, 0), (0, 2), math.pi / 2),
        ((0, 0, 0), (-1, 0), math.pi),  # straight behind: +pi, never -pi
        ((0, 0, math.pi), (1, 0), math.pi),  # heading pi, sender behind: -pi wraps to +pi
        ((0, 0, math.pi / 2), (0, 1), 0.0),  # receiver rotated to face the sender
        ((0, 0, math.pi / 2), (1, 0), -math.pi / 2),
        ((1, 1, -3 * math.pi / 4), (0, 0), 0.0),
        ((1, 1, 3 * math.pi / 4), (0, 0), math.pi / 2),
    ],
)
def test_bearing_is_in_receiver_body_frame(receiver_pose, sender_xy, bearing):
    poses = np.array([receiver_pose, (*sender_xy, 0.7)], dtype=float)
    measured_range, measured_bearing = make_link(2).measure(np.array([1]), np.array([0]), poses)
    assert measured_bearing[0] == pytest.approx(bearing, abs=1e-12)
    assert measured_range[0] == pytest.approx(math.dist(receiver_pose[:2], sender_xy), abs=1e-12)


def test_measure_is_directional():
    poses = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, math.pi]])
    measured_range, measured_bearing = make_link(2).measure(np.array([0, 1]), np.array([1, 0]), poses)
    np.testing.assert_allclose(measured_range, [5.0, 5.0])
    # Robot 1 faces -x, so the origin (world direction atan2(-4, -3)) appears at atan2(4, 3) to its left.
    np.testing.assert_allclose(measured_bearing, [math.atan2(4, 3), math.atan2(4, 3)])


def test_noisy_bearings_stay_in_half_open_interval():
    n = 200
    poses = np.random.default_rng(2).uniform(-math.pi, math.pi, (n, 3))
    link = make_link(n, bearing_noise=1.0)
    _, bearing = link.measure(np.arange(n), np.roll(np.arange(n), 1), poses)
    assert np.all((bearing > -math.pi) & (bearing <= math.pi))


def test_noise_has_the_configured_std():
    samples, range_noise, bearing_noise = 20000, 0.05, 0.1
    link = make_link(2, seed=9, range_noise=range_noise, bearing_noise=bearing_noise)
    poses = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    measured_range, measured_bearing = link.measure(np.ones(samples, int), np.zeros(samples, int), poses)
    # Std of a sample mean is sigma/sqrt(n); of a sample std about sigma/sqrt(2n).
    for values, truth, sigma in ((measured_range, 2.0, range_noise), (measured_bearing, 0.0, bearing_noise)):
        assert abs(values.mean() - truth) < 4 * sigma / math.sqrt(samples)
        assert abs(values.std(ddof=1) - sigma) < 4 * sigma / math.sqrt(2 * samples)


def test_noisy_range_is_never_negative():
    link = make_link(2, range_noise=0.5)
    measured_range, _ = link.measure(np.ones(1000, int), np.zeros(1000, int), np.zeros((2, 3)))
    assert measured_range.min() >= 0
    assert measured_range.max() > 0


def test_same_seed_and_inputs_give_identical_outputs():
    n = 60
    positions = np.random.default_rng(4).uniform(0, 3, (n, 3))
    settings = dict(loss=0.3, jitter=0.02, delay=VariableDelay(max=0.1), range_noise=0.01, bearing_noise=0.02)

    def run(seed: int):
        link = make_link(n, seed=seed, **settings)
        sent = link.transmissions(np.arange(n), positions[:, :2], 0.5)
        return (sent.sender, sent.receiver, sent.arrival, *link.measure(sent.sender, sent.receiver, positions))

    first, again, other = run(1), run(1), run(2)
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(first[2], other[2])


def test_bad_inputs_name_the_argument():
    link = make_link(3)
    with pytest.raises(ValueError, match="positions"):
        link.transmissions(np.array([0]), np.zeros((3, 3)), 0.0)
    with pytest.raises(ValueError, match="senders"):
        link.transmissions(np.array([3]), np.zeros((3, 2)), 0.0)
    with pytest.raises(ValueError, match="poses"):
        link.measure(np.array([0]), np.array([1]), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="receivers"):
        link.measure(np.array([0, 1]), np.array([1]), np.zeros((3, 3)))


@pytest.mark.parametrize(("angle", "wrapped"), [(math.pi, math.pi), (-math.pi, math.pi), (3 * math.pi, math.pi), (0.5 - 4 * math.pi, 0.5)])
def test_wrap_angle(angle, wrapped):
    assert wrap_angle(angle) == pytest.approx(wrapped, abs=1e-12)


def test_a_batch_of_packets_each_leaves_at_its_own_time_and_keeps_its_slot():
    """The hub sends every packet it took in at once: a robot may send twice, each packet at its own time."""
    positions = np.array([[0.0, 0.0], [0.5, 0.0], [5.0, 0.0]])
    sent = make_link(3, latency=0.01, range=1.0).transmissions(np.array([0, 1, 0]), positions, np.array([1.0, 2.0, 3.0]))
    rows = sorted(zip(sent.slot.tolist(), sent.sender.tolist(), sent.receiver.tolist(), sent.arrival.tolist()))
    assert rows == [(0, 0, 1, pytest.approx(1.01)), (1, 1, 0, pytest.approx(2.01)), (2, 0, 1, pytest.approx(3.01))]
    with pytest.raises(ValueError, match="one per sender"):
        make_link(3).transmissions(np.array([0, 1]), positions, np.array([1.0, 2.0, 3.0]))


@pytest.mark.parametrize("senders", [[-1], [0, 3], [[0, 1]]])
def test_a_sender_that_is_no_robot_index_is_refused(senders):
    link = make_link(3)
    with pytest.raises(ValueError, match=r"senders must be a 1-D array of indices in \[0, 3\)"):
        link.transmissions(np.array(senders), np.zeros((3, 2)), 0.0)


def test_no_senders_is_no_delivery():
    out = make_link(3).transmissions(np.array([], dtype=np.int64), np.zeros((3, 2)), 0.0)
    assert out.receiver.size == 0 and out.lost == 0 and out.out_of_range == 0


def test_without_loss_the_loss_draw_is_still_made():
    # Later jitter and noise draws depend on it: loss 0 draws as any loss that drops nothing does.
    positions = np.random.default_rng(5).uniform(0, 0.5, (6, 2))
    none, tiny = make_link(6, seed=2, jitter=0.01), make_link(6, seed=2, jitter=0.01, loss=1e-300)
    a, b = (link.transmissions(np.arange(6), positions, 0.0) for link in (none, tiny))
    np.testing.assert_array_equal(a.arrival, b.arrival)
    assert none._rng.bit_generator.state == tiny._rng.bit_generator.state


def test_range_noise_is_drawn_before_bearing_noise():
    link = make_link(3, seed=4, range_noise=1.0, bearing_noise=1.0)
    poses = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    measured_range, measured_bearing = link.measure(np.array([1, 2]), np.array([0, 0]), poses)
    noise = np.random.default_rng(4).standard_normal(4)  # range noise for both deliveries, then bearing noise
    np.testing.assert_array_equal(measured_range, np.maximum(np.array([3.0, 4.0]) + noise[:2], 0.0))
    np.testing.assert_array_equal(measured_bearing, wrap_angle(np.array([0.0, np.pi / 2]) + noise[2:]))


def test_jitter_is_what_generator_uniform_draws_after_the_loss_draw():
    positions = np.random.default_rng(5).uniform(0, 0.5, (6, 2))
    for loss in (0.0, 0.3):
        out = make_link(6, seed=3, jitter=0.07, latency=0.03, loss=loss).transmissions(np.arange(6), positions, 1.25)
        rng = np.random.default_rng(3)
        kept = rng.random(6 * 5) >= loss  # every other robot is in range
        assert kept.sum() == out.slot.size
        expected = rng.uniform(0.0, 0.07, out.slot.size) + (1.25 + 0.03) + 0.0  # (jitter + send time + latency) + delay
        assert out.arrival.tobytes() == expected.tobytes()


def test_without_noise_the_noise_is_drawn_and_adds_nothing():
    # Bit for bit what adding zero times the noise gives, -0.0 bearings included (a sender straight
    # ahead at y = -0.0), and the stream goes on as with noise (here for the jitter's draws).
    poses = np.array([[0.0, 0.0, 0.0], [1.0, -0.0, 0.0], [0.3, 0.4, 2.0], [0.0, 0.0, -3.0]])
    senders, receivers = np.array([1, 2, 3, 0, 1]), np.array([0, 0, 0, 3, 2])
    quiet = make_link(4, seed=6, jitter=0.01)
    measured_range, measured_bearing = quiet.measure(senders, receivers, poses)
    rng = np.random.default_rng(6)
    noise = rng.standard_normal(10)
    offset = poses[senders] - poses[receivers]
    distance = np.hypot(offset[:, 0], offset[:, 1])
    heading = np.arctan2(offset[:, 1], offset[:, 0]) - poses[receivers, 2]
    assert np.signbit(heading[0])
    assert measured_range.tobytes() == np.maximum(distance + 0.0 * noise[:5], 0.0).tobytes()
    assert measured_bearing.tobytes() == wrap_angle(heading + 0.0 * noise[5:]).tobytes()
    assert quiet._rng.bit_generator.state == rng.bit_generator.state


def test_an_ideal_link_draws_nothing_and_gives_what_drawing_gives():
    """Without loss, jitter and noise no draw is ever used: none is made, and every delivery, arrival,
    range and bearing is what the link that draws (as with any of them set) gives."""
    n = 12
    rng = np.random.default_rng(8)
    ideal, drawing = make_link(n, seed=1, latency=0.03, delay=VariableDelay(max=0.1)), make_link(n, seed=1, latency=0.03, delay=VariableDelay(max=0.1))
    drawing._draws_used = True
    start = ideal._rng.bit_generator.state
    for step in range(5):
        poses = rng.uniform(0, 2, (n, 3))
        senders = np.arange(n) if step % 2 else np.array([3, 0, 7])
        a, b = (link.transmissions(senders, poses[:, :2], 0.1 * step, by_receiver=step > 2) for link in (ideal, drawing))
        assert all(np.asarray(x).tobytes() == np.asarray(y).tobytes() for x, y in zip(a, b))
        assert all(x.tobytes() == y.tobytes() for x, y in zip(ideal.measure(a.sender, a.receiver, poses), drawing.measure(a.sender, a.receiver, poses)))
    assert ideal._rng.bit_generator.state == start != drawing._rng.bit_generator.state


@pytest.mark.parametrize("settings", [{}, {"loss": 0.3}, {"jitter": 0.05, "latency": 0.02}, {"delay": VariableDelay(max=0.2), "range_noise": 0.1}],
                         ids=["ideal", "loss", "jitter", "delays and noise"])
@pytest.mark.parametrize("robots", [40, 500])  # the small and the large swarm take different neighbor searches
def test_by_receiver_is_the_deliveries_stably_sorted_by_receiver(settings, robots):
    """by_receiver gives the deliveries (and draws the stream) as the sender slot order does, sorted by
    receiver, ties in slot order; every robot in order (senders None) is np.arange's slots."""
    positions = np.random.default_rng(robots).uniform(0, 0.6 * math.sqrt(robots), (robots, 2))
    for senders in (np.arange(robots), np.array([5, 1, 5, 9, 2]), None):
        by_slot, by_receiver = make_link(robots, seed=4, **settings), make_link(robots, seed=4, **settings)
        times = 2.0 if senders is None or len(senders) == robots else np.linspace(1.0, 2.0, len(senders))
        expected = by_slot.transmissions(np.arange(robots) if senders is None else senders, positions, times)
        got = by_receiver.transmissions_unchecked(senders, positions, times, by_receiver=True)
        order = expected.receiver.argsort(kind="stable")
        assert np.all(np.diff(got.receiver * robots + got.slot) > 0)
        for name in ("slot", "sender", "receiver", "arrival"):
            assert getattr(got, name).tobytes() == getattr(expected, name)[order].tobytes(), name
        assert (got.lost, got.out_of_range) == (expected.lost, expected.out_of_range)
        assert by_slot._rng.bit_generator.state == by_receiver._rng.bit_generator.state


def test_without_jitter_an_arrival_is_the_jittered_sum_with_zero_jitter():
    """(0 + jitter U + (send time + latency)) + delay with jitter 0, bit for bit, -0.0 included."""
    delays = [-0.0, 0.0, 0.05, 0.3]
    positions = np.zeros((4, 2))
    for send_time in (-0.0, 0.0, 1.7, np.array([0.0, -0.0, 2.5, 0.1])):
        for latency in (-0.0, 0.0, 0.03):
            sent = make_link(4, seed=2, latency=latency, delay=delays).transmissions(np.arange(4), positions, send_time)
            start = (send_time[sent.slot] if isinstance(send_time, np.ndarray) else send_time) + latency
            expected = 0.0 * np.random.default_rng(2).random(2 * 12)[12:] + start + np.array(delays)[sent.receiver]
            assert sent.arrival.tobytes() == expected.tobytes()
