"""Payloads of the live key space, the key space itself, and the config files the launcher hands its children."""

from __future__ import annotations

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmrt.bundled import HUB_PROFILES
from swarmrt.config import ConfigError, load_config, validate
from swarmrt.drivers.live import wire
from swarmrt.drivers.live.hub import load_hub_config
from swarmrt.drivers.live.launcher import write_toml
from swarmrt.drivers.live.session import Keys, robot_id_of
from swarmrt.runtime.messages import Broadcast, encode_message, encode_packet
from swarmrt.commands import Velocity, Wheels



def test_packet_header_reads_the_sender_and_sequence_number_of_a_runtime_packet():
    assert wire.packet_header(encode_packet(7, 3, 1.5, [encode_message(Broadcast("t", 1))])) == (7, 3)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=64))
def test_garbage_is_a_bad_payload_never_another_exception(data):
    for decode in (wire.packet_header, wire.decode_pose, wire.decode_command, wire.decode_report, wire.decode_map, wire.decode_links):
        try:
            decode(data)
        except wire.BadPayload:
            pass
    try:
        wire.decode_deliveries(data, 0.0)
    except wire.BadPayload:
        pass


def test_deliveries_round_trip_on_the_runs_clock():
    packet = encode_packet(2, 0, 0.0, [])
    [delivery] = wire.decode_deliveries(wire.encode_deliveries([(2, 0.5, -1.0, 100.25, 100.5, packet)]), epoch=100.0)
    assert delivery == (2, 0.5, -1.0, 0.25, 0.5, packet)
    # Integer measurements are numbers too; anything else in a row spoils the whole batch.
    assert wire.decode_deliveries(wire.encode_deliveries([(2, 1, 0, 100, 101, packet)]), epoch=100.0) == [(2, 1.0, 0.0, 0, 1, packet)]
    for bad in [(2, float("nan"), 0.0, 0.0, 0.0, packet), (2, 0.5, True, 0.0, 0.0, packet), (True, 0.5, 0.0, 0.0, 0.0, packet),
                (2, 0.5, 0.0, 0.0, float("inf"), packet), (2, 0.5, 0.0, 0.0, 0.0, "text"), (2, 0.5, 0.0, 0.0, packet)]:
        with pytest.raises(wire.BadPayload):
            wire.decode_deliveries(wire.encode_deliveries([(2, 0.5, -1.0, 100.25, 100.5, packet), bad]), 0.0)


@pytest.mark.parametrize("command", [Wheels(0.1, -0.2), Velocity(0.3, 0.0, "body")])
def test_commands_round_trip(command):
    assert wire.decode_command(wire.encode_command(command)) == command


def test_links_round_trip_and_refuse_anything_but_pairs_of_robot_ids():
    assert wire.decode_links(wire.encode_links([(0, 1), (2, 0)])) == [(0, 1), (2, 0)]
    for bad in ([[0]], [[0, -1]], [[0, True]], [[0, 1.5]], {"0": 1}):
        with pytest.raises(wire.BadPayload):
            wire.decode_links(wire.encode_map({"x": 1}) if isinstance(bad, dict) else msgpack.packb(bad))


def test_keys_name_every_robot_and_refuse_a_swarm_that_would_break_the_key_space():
    keys = Keys("lab")
    assert keys.of("tx", 3) == "swarmrt/lab/tx/3" and robot_id_of(keys.of("tx", 3)) == 3
    assert robot_id_of(keys.of("log", "world")) is None
    with pytest.raises(ValueError, match="swarm"):
        Keys("a/b")


def test_the_run_config_written_for_the_children_reads_back_identical(tmp_path):
    config = validate(
        {
            "run": {"robots": 3, "seed": 4},
            "link": {"delay": {"max": 0.1, "variable": True}, "loss": 0.1},
            "world": {"kind": "pymunk", "layout": "explicit", "positions": [[0, 0], [1, 0, 0.5], [2, 0]], "obstacles": [{"type": "circle", "x": 1, "y": 1, "radius": 0.2}]},
            "params": {"R": 1.2, "name": "x", "gains": [1, 2]},
        }
    )
    assert load_config(write_toml(tmp_path / "run.toml", config.model_dump(mode="json"))) == config


@pytest.mark.parametrize("profile", HUB_PROFILES.names())
def test_the_shipped_hub_profiles_are_valid_and_loopback(profile):
    config = load_hub_config(HUB_PROFILES.path(profile))
    assert all(endpoint.startswith("tcp/127.0.0.1:") for endpoint in config.hub.listen)
    if profile == "ideal":
        assert config.link.loss == config.link.latency == config.link.jitter == 0
    if profile == "lab":
        assert 0 < config.link.loss <= 0.05 and 0.01 <= config.link.latency <= 0.1


def test_a_wrong_hub_key_is_an_error_naming_it(tmp_path):
    bad = tmp_path / "hub.toml"
    bad.write_text("[hub]\nrobots = 0\n")
    with pytest.raises(ConfigError, match="hub.robots"):
        load_hub_config(bad)


def test_a_delivery_batch_carries_how_many_deliveries_the_hub_sent_before_it():
    packet = encode_packet(2, 0, 0.0, [])
    sent_before, [delivery] = wire.decode_delivery_batch(wire.encode_deliveries([(2, 0.5, -1.0, 1.0, 1.5, packet)], 41), 0.0)
    assert sent_before == 41 and delivery.sender == 2
    for count in (-1, True, 1.5, None):
        with pytest.raises(wire.BadPayload):
            wire.decode_delivery_batch(msgpack.packb((count, [])), 0.0)


def test_a_report_row_holds_only_what_robot_log_takes():
    good = wire.Report([(0.5, {"known": 3, "age": 0.25, "mode": "explore", "ok": True})], {"steps": 5})
    assert wire.decode_report(wire.encode_report(good)) == good
    # Anything else would reach metrics.csv and the Rerun sink (which sends values in bulk, at its next flush).
    for bad in [{"known": [1, 2]}, {"known": None}, {"known": {"a": 1}}, {"": 1}, {3: 1}, {"known": b"\x00"}]:
        with pytest.raises(wire.BadPayload):
            wire.decode_report(msgpack.packb({"rows": [[0.5, bad]], "status": {}}, use_bin_type=True))
