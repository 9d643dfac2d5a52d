"""The agent protocol's Python codec and session rules against agent/PROTOCOL.md and its examples."""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmrt.bodies import agent_protocol as p

EXAMPLES = json.loads((Path(__file__).parents[1] / "agent" / "examples.json").read_text())
KEY = bytes.fromhex(EXAMPLES["key"])
OTHER_KEY = bytes(range(32, 64))


def message_from_fields(kind: str, fields: dict) -> p.Message:
    """The dataclass an example's `fields` describe (lists become tuples)."""
    if kind == "hello":
        return p.Hello(**fields)
    if kind == "command":
        return p.Command(**{**fields, "leds": tuple(fields["leds"])})
    sensors = {k: tuple(v) if isinstance(v, list) else v for k, v in fields["sensors"].items()}
    return p.Telemetry(
        **{**fields, "flags": p.Flags(fields["flags"]), "sensors": p.Sensors(**sensors),
           "counters": p.Counters(**fields["counters"])}
    )


def fields_of(msg: p.Message) -> dict:
    """A message as the examples file writes it."""
    return json.loads(json.dumps(asdict(msg)))


ENCODERS = {"hello": p.encode_hello, "command": p.encode_command, "telemetry": p.encode_telemetry}


@pytest.mark.parametrize("example", EXAMPLES["valid"], ids=lambda e: e["name"])
def test_examples_decode_to_their_fields_and_encode_to_their_bytes(example: dict) -> None:
    data = bytes.fromhex(example["hex"])
    assert len(data) == p.SIZES[p.MsgType[example["type"].upper()]]
    assert fields_of(p.decode(data, KEY)) == example["fields"]
    assert ENCODERS[example["type"]](message_from_fields(example["type"], example["fields"]), KEY) == data


@pytest.mark.parametrize("example", EXAMPLES["rejects"], ids=lambda e: e["name"])
def test_invalid_examples_are_refused_with_their_reason(example: dict) -> None:
    with pytest.raises(p.ProtocolError) as refused:
        p.decode_command(bytes.fromhex(example["hex"]), KEY)
    assert refused.value.reason == example["reason"]


def test_command_examples_convert_to_the_documented_motor_units() -> None:
    for example in EXAMPLES["valid"]:
        if example["type"] == "command":
            f = example["fields"]
            assert [p.um_s_to_speed_units(f["left_um_s"]), p.um_s_to_speed_units(f["right_um_s"])] == example[
                "speed_units"
            ]


@given(st.integers(-p.MAX_SPEED_UNITS, p.MAX_SPEED_UNITS))
def test_quantized_speeds_survive_the_wire_exactly(units: int) -> None:
    assert p.um_s_to_speed_units(p.speed_units_to_um_s(units)) == units


@given(st.integers(-(2**31), 2**31 - 1))
def test_speed_conversion_rounds_to_the_nearest_unit_within_the_clamp(um_s: int) -> None:
    units = p.um_s_to_speed_units(um_s)
    assert abs(units) <= p.MAX_SPEED_UNITS
    if abs(um_s) < p.MAX_SPEED_UNITS * 678.1:
        assert abs(units * 678.1 - um_s) <= 678.1 / 2 + 1e-6


@settings(max_examples=300)
@given(st.binary(max_size=200))
def test_random_bytes_only_ever_raise_protocol_error(data: bytes) -> None:
    with pytest.raises(p.ProtocolError):
        p.decode(data, KEY)


@given(st.sampled_from(EXAMPLES["valid"]), st.data())
def test_any_flipped_bit_or_cut_of_a_valid_datagram_is_refused(example: dict, data: st.DataObject) -> None:
    datagram = bytearray.fromhex(example["hex"])
    if data.draw(st.booleans()):
        bit = data.draw(st.integers(0, 8 * len(datagram) - 1))
        datagram[bit // 8] ^= 1 << (bit % 8)
    else:
        datagram = datagram[: data.draw(st.integers(0, len(datagram) - 1))]
    with pytest.raises(p.ProtocolError):
        p.decode(bytes(datagram), KEY)


def test_key_files(tmp_path: Path) -> None:
    key_file = tmp_path / "robot.key"
    key_file.write_text(KEY.hex().upper() + "\n")
    key_file.chmod(0o600)
    assert p.load_key(key_file) == KEY
    key_file.write_text(KEY.hex()[:-1])
    with pytest.raises(ValueError, match="robot.key"):
        p.load_key(key_file)
    assert len(p.new_key()) == p.KEY_LEN


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660, 0o620, 0o602, 0o610, 0o601])
def test_a_key_file_group_or_others_may_access_is_refused_as_the_agent_refuses_it(tmp_path: Path, mode: int) -> None:
    key_file = tmp_path / "robot.key"
    key_file.write_text(KEY.hex() + "\n")
    key_file.chmod(mode)
    with pytest.raises(ValueError) as refused:
        p.load_key(key_file)
    assert str(refused.value) == f"{key_file}: group or others may access it (mode {mode:04o}); run chmod 600 {key_file}"
    key_file.chmod(0o600)
    assert p.load_key(key_file) == KEY


def test_a_key_path_that_is_not_a_regular_file_is_refused(tmp_path: Path) -> None:
    fifo = tmp_path / "robot.key"
    os.mkfifo(fifo, 0o600)
    with pytest.raises(ValueError, match=f"^{fifo}: not a regular file$"):  # refused, not waited on
        p.load_key(fifo)
    with pytest.raises(ValueError, match="not a regular file"):
        p.load_key(tmp_path)
    with pytest.raises(OSError):
        p.load_key(tmp_path / "missing.key")


# --- session rules ---------------------------------------------------------------------------


def connect(agent: p.AgentSession, host: p.HostSession, now: float) -> None:
    """The HELLO exchange, through the bytes."""
    event = agent.handle(p.encode_hello(host.hello(), KEY), now)
    assert isinstance(event, p.HelloReply)
    host.accept(p.encode_telemetry(agent.telemetry(0, p.Sensors(), hello=event.hello), KEY))


def send(agent: p.AgentSession, command: p.Command, now: float, key: bytes = KEY) -> p.AgentEvent:
    return agent.handle(p.encode_command(command, key), now)


def test_first_commander_owns_the_robot_until_silent_past_the_watchdog() -> None:
    agent = p.AgentSession(KEY, watchdog_s=0.3)
    first, second = p.HostSession(KEY), p.HostSession(KEY)
    connect(agent, first, 0.0)
    connect(agent, second, 0.05)
    assert isinstance(send(agent, first.command(1000, 1000), 0.1), p.Accepted)
    assert send(agent, second.command(1000, 1000), 0.15) == p.Rejected(p.NOT_OWNER)
    assert not agent.expire(0.39)
    assert agent.expire(0.41)
    assert agent.watchdog_tripped and agent.owner == 0
    # The old session is gone for both hosts; the second takes over after a new HELLO.
    assert send(agent, second.command(1000, 1000), 0.42) == p.Rejected(p.WRONG_SESSION)
    connect(agent, second, 0.45)
    assert isinstance(send(agent, second.command(1000, 1000), 0.46), p.Accepted)
    assert agent.owner == second.host_id and not agent.watchdog_tripped
    c = agent.counters()
    assert (c.accepted, c.not_owner, c.wrong_session, c.watchdog_trips) == (2, 1, 1, 1)


def test_replayed_reordered_and_forged_commands_are_refused() -> None:
    agent = p.AgentSession(KEY)
    host = p.HostSession(KEY)
    connect(agent, host, 0.0)
    early, late = host.command(1, 1), host.command(2, 2)
    assert isinstance(send(agent, late, 0.01), p.Accepted)
    assert send(agent, early, 0.02) == p.Rejected(p.REPLAYED)
    assert send(agent, late, 0.03) == p.Rejected(p.REPLAYED)
    assert send(agent, host.command(3, 3), 0.04, key=OTHER_KEY) == p.Rejected(p.BAD_MAC)
    assert agent.handle(b"\x00" * 60, 0.05) == p.Rejected(p.MALFORMED)
    assert agent.ack_seq == late.seq


def test_hellos_are_rate_limited() -> None:
    agent = p.AgentSession(KEY)
    host = p.HostSession(KEY)
    assert isinstance(agent.handle(p.encode_hello(host.hello(), KEY), 1.0), p.HelloReply)
    assert agent.handle(p.encode_hello(host.hello(), KEY), 1.01) == p.Rejected(p.RATE_LIMITED)
    assert isinstance(agent.handle(p.encode_hello(host.hello(), KEY), 1.03), p.HelloReply)


def test_host_refuses_stale_hello_replies_and_foreign_telemetry() -> None:
    agent = p.AgentSession(KEY)
    host = p.HostSession(KEY)
    old = agent.handle(p.encode_hello(host.hello(), KEY), 0.0)
    old_reply = p.encode_telemetry(agent.telemetry(0, p.Sensors(), hello=old.hello), KEY)
    connect(agent, host, 1.0)
    with pytest.raises(p.ProtocolError, match=p.REPLAYED):
        host.accept(old_reply)
    assert isinstance(send(agent, host.command(5, 5), 1.1), p.Accepted)
    stream = p.encode_telemetry(agent.telemetry(1, p.Sensors()), KEY)
    assert host.accept(stream).ack_seq == host.seq
    with pytest.raises(p.ProtocolError, match=p.REPLAYED):
        host.accept(stream)
    stranger = p.HostSession(KEY)
    with pytest.raises(p.ProtocolError, match=p.OTHER_HOST):
        stranger.accept(p.encode_telemetry(agent.telemetry(2, p.Sensors()), KEY))
    agent.expire(5.0)
    released = host.accept(p.encode_telemetry(agent.telemetry(3, p.Sensors()), KEY))
    assert p.Flags.WATCHDOG_TRIPPED in released.flags and host.session is None
    with pytest.raises(RuntimeError):
        host.command(5, 5)
    with pytest.raises(p.ProtocolError, match=p.NO_SESSION):
        host.accept(p.encode_telemetry(agent.telemetry(4, p.Sensors()), KEY))


def test_telemetry_flags_follow_ownership() -> None:
    agent = p.AgentSession(KEY)
    owner, other = p.HostSession(KEY), p.HostSession(KEY)
    connect(agent, owner, 0.0)
    send(agent, owner.command(0, 0), 0.01)
    reply = agent.telemetry(0, p.Sensors(), hello=other.hello())
    assert reply.flags == p.Flags.HELLO_REPLY | p.Flags.OWNED | p.Flags.OWNED_BY_OTHER
    assert reply.host_id == other.host_id
    agent.expire(1.0)
    stream = agent.telemetry(0, p.Sensors(), extra=p.Flags.MOTORS_IDLE)
    assert stream.flags == p.Flags.WATCHDOG_TRIPPED | p.Flags.MOTORS_IDLE
    assert stream.host_id == owner.host_id  # the former owner keeps hearing the robot
