"""The C agent (agent/khepera, host build against the simulated robot) against the protocol.

Builds with make into a temporary directory once per session; a missing gcc or make
fails here with the build's message (nothing is skipped). The live tests run the agent on
a free 127.0.0.1 UDP port (it binds port 0 and prints the port it got).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import random
import re
import signal
import socket
import statistics
import subprocess
import sys
import textwrap
import time
import timeit
from collections import Counter
from dataclasses import asdict
from pathlib import Path
from typing import Callable, Iterator

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarmrt.bodies import agent_protocol as p

ROOT = Path(__file__).parents[1]
EXAMPLES = json.loads((ROOT / "agent" / "examples.json").read_text())
KEY = bytes.fromhex(EXAMPLES["key"])
OTHER_KEY = bytes(range(32, 64))
WATCHDOG_S = 0.3
TELEMETRY_PERIOD_S = 1 / 50
DEADLINE_S = 10.0  # generous bound for anything live to happen on a loaded machine


class Codec:
    """The C codec tool: one request line in, one answer line out."""

    def __init__(self, binary: Path) -> None:
        self.proc = subprocess.Popen([str(binary)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def ask(self, request: str) -> str:
        assert self.proc.stdin and self.proc.stdout
        self.proc.stdin.write(request + "\n")
        self.proc.stdin.flush()
        return self.proc.stdout.readline().strip()

    def decode(self, kind: str, data: bytes, key: bytes = KEY) -> dict:
        return json.loads(self.ask(f"decode {kind} {key.hex()} {data.hex()}"))

    def encode(self, msg: p.Message, key: bytes = KEY) -> bytes:
        kind = type(msg).__name__.lower()
        return bytes.fromhex(self.ask(f"encode {kind} {key.hex()} " + " ".join(map(str, wire_values(msg)))))

    def close(self) -> None:
        assert self.proc.stdin
        self.proc.stdin.close()
        self.proc.wait(timeout=5)


@pytest.fixture(scope="module")
def codec(build: Path) -> Iterator[Codec]:
    tool = Codec(build / "agent-codec")
    try:
        yield tool
    finally:
        tool.close()


def wire_values(msg: p.Message) -> list[int]:
    """A message's values in wire order (what `agent-codec encode` takes)."""
    if isinstance(msg, p.Hello):
        return [msg.host_id, msg.seq]
    if isinstance(msg, p.Command):
        return [msg.host_id, msg.session, msg.seq, msg.left_um_s, msg.right_um_s, *msg.leds, msg.us_mask]
    s, c = msg.sensors, msg.counters
    return [
        msg.host_id, msg.session, msg.seq, msg.ack_seq, msg.clock_ms, int(msg.flags), s.us_mask,
        s.battery_pct, *s.encoders, *s.speed, *s.set_speed, *s.ir, *s.ground, *s.ultrasound,
        s.battery_current_ma, s.battery_temp_cc, s.battery_mv, *asdict(c).values(),
    ]


def fields_of(msg: p.Message) -> dict:
    return json.loads(json.dumps(asdict(msg)))


# --- bytes: both codecs agree ----------------------------------------------------------------


@pytest.mark.parametrize("example", EXAMPLES["valid"], ids=lambda e: e["name"])
def test_c_decodes_and_encodes_the_examples(codec: Codec, example: dict) -> None:
    data = bytes.fromhex(example["hex"])
    answer = codec.decode(example["type"], data)
    assert answer["fields"] == example["fields"]
    if example["type"] == "command":
        assert answer["speed_units"] == example["speed_units"]
    assert codec.encode(p.decode(data, KEY)) == data


@pytest.mark.parametrize("example", EXAMPLES["rejects"], ids=lambda e: e["name"])
def test_c_refuses_the_invalid_examples_with_their_reason(codec: Codec, example: dict) -> None:
    assert codec.decode("command", bytes.fromhex(example["hex"])) == {"reject": example["reason"]}


u8, u16, u32, u64 = (st.integers(0, 2**n - 1) for n in (8, 16, 32, 64))
i16, i32 = st.integers(-(2**15), 2**15 - 1), st.integers(-(2**31), 2**31 - 1)
commands = st.builds(
    p.Command, st.integers(1, 2**64 - 1), u64, u32, i32, i32,
    st.tuples(*[st.integers(0, p.LED_MAX)] * 9), st.integers(0, p.US_MASK_ALL),
)
telemetries = st.builds(
    p.Telemetry, u64, u64, u32, u32, u32, st.builds(p.Flags, st.integers(0, 63)),
    st.builds(
        p.Sensors, u8, u8, st.tuples(i32, i32), st.tuples(i16, i16), st.tuples(i16, i16),
        st.tuples(*[u16] * 8), st.tuples(*[u16] * 4), st.tuples(*[i16] * 5), i16, i16, u16,
    ),
    st.builds(p.Counters, *[u32] * 8),
)


def encode(msg: p.Message, key: bytes = KEY) -> bytes:
    """Any message through the Python codec."""
    if isinstance(msg, p.Hello):
        return p.encode_hello(msg, key)
    if isinstance(msg, p.Command):
        return p.encode_command(msg, key)
    return p.encode_telemetry(msg, key)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.one_of(st.builds(p.Hello, st.integers(1, 2**64 - 1), u32), commands, telemetries))
def test_python_and_c_decode_each_others_random_messages(codec: Codec, msg: p.Message) -> None:
    assert codec.decode(type(msg).__name__.lower(), encode(msg))["fields"] == fields_of(msg)
    assert p.decode(codec.encode(msg), KEY) == msg


def test_c_and_python_convert_speeds_to_the_same_motor_units(codec: Codec) -> None:
    rng = random.Random(4)
    speeds = [rng.randint(-(2**31), 2**31 - 1) for _ in range(200)] + list(range(-3000, 3000, 7))
    speeds += [round((u + 0.5) * 678.1) + d for u in range(-5, 5) for d in (-1, 0, 1)]  # near halves
    for um_s in speeds:
        answer = codec.decode("command", encode(p.Command(1, 2, 3, um_s, -um_s)))
        assert answer["speed_units"] == [p.um_s_to_speed_units(um_s), p.um_s_to_speed_units(-um_s)], um_s


# --- the running agent -----------------------------------------------------------------------


class Agent:
    """A running host build of the agent on a free loopback port."""

    def __init__(self, build: Path, key_file: Path, *args: str, env: dict[str, str] | None = None) -> None:
        self.proc = subprocess.Popen(
            [str(build / "swarmrt-agent-host"), "--key-file", str(key_file), "--port", "0", *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        )
        assert self.proc.stdout
        line = self.proc.stdout.readline()
        match = re.search(r"listening on 127\.0\.0\.1:(\d+)", line)
        assert match, f"agent did not start: {line!r} {self.proc.stderr.read() if self.proc.stderr else ''}"
        self.address = ("127.0.0.1", int(match.group(1)))

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=5)


class Host:
    """A host on its own loopback socket, following the host-side rules (HostSession)."""

    def __init__(self, agent: Agent | Emulator, key: bytes = KEY) -> None:
        self.agent = agent
        self.key = key
        self.session = p.HostSession(key)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sent_at: dict[int, float] = {}

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.agent.address)

    def connect(self) -> p.Telemetry:
        """HELLO until a reply is adopted."""
        deadline = time.monotonic() + DEADLINE_S
        while time.monotonic() < deadline:
            self.send(p.encode_hello(self.session.hello(), self.key))
            reply = self.receive(0.1, lambda t: p.Flags.HELLO_REPLY in t.flags)
            if reply is not None:
                return reply
        raise AssertionError("no HELLO reply")

    def command(self, left_mm_s: float, right_mm_s: float, **kwargs: object) -> p.Command:
        command = self.session.command(p.mm_s_to_um_s(left_mm_s), p.mm_s_to_um_s(right_mm_s), **kwargs)
        self.sent_at[command.seq] = time.monotonic()
        self.send(p.encode_command(command, self.key))
        return command

    def receive(self, timeout: float, condition: Callable[[p.Telemetry], bool] = lambda t: True) -> p.Telemetry | None:
        """The first accepted telemetry meeting `condition` within `timeout` seconds."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(256)
            except TimeoutError:
                return None
            try:
                telemetry = self.session.accept(data)
            except p.ProtocolError:
                continue
            if condition(telemetry):
                return telemetry
        return None

    def drive_until(self, left_mm_s: float, right_mm_s: float, condition: Callable[[p.Telemetry], bool]) -> p.Telemetry:
        """Command at 50 Hz until the telemetry meets `condition`."""
        deadline = time.monotonic() + DEADLINE_S
        while time.monotonic() < deadline:
            self.command(left_mm_s, right_mm_s)
            telemetry = self.receive(TELEMETRY_PERIOD_S, condition)
            if telemetry is not None:
                return telemetry
        raise AssertionError("the telemetry never met the condition")

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "robot.key"
    path.write_text(KEY.hex() + "\n")
    path.chmod(0o600)
    return path


@pytest.fixture
def agent(build: Path, key_file: Path) -> Iterator[Agent]:
    running = Agent(build, key_file)
    try:
        yield running
    finally:
        running.stop()


@pytest.fixture
def hosts(agent: Agent) -> Iterator[Callable[..., Host]]:
    made: list[Host] = []

    def make(key: bytes = KEY) -> Host:
        made.append(Host(agent, key))
        return made[-1]

    try:
        yield make
    finally:
        for host in made:
            host.close()


def moving(t: p.Telemetry) -> bool:
    return t.sensors.set_speed != (0, 0)


def stopped(t: p.Telemetry) -> bool:
    return t.sensors.set_speed == (0, 0) and t.sensors.speed == (0, 0) and p.Flags.MOTORS_IDLE in t.flags


def test_valid_commands_drive_the_simulated_wheels(hosts: Callable[..., Host]) -> None:
    host = hosts()
    reply = host.connect()
    assert stopped(reply) and p.Flags.OWNED not in reply.flags
    start = host.drive_until(100.0, -50.0, moving)
    assert start.sensors.set_speed == (147, -74) and p.Flags.OWNED in start.flags
    later = host.drive_until(100.0, -50.0, lambda t: t.sensors.encoders[0] > start.sensors.encoders[0] + 1000)
    assert later.sensors.encoders[1] < start.sensors.encoders[1]
    assert later.counters.accepted >= 2 and later.ack_seq <= host.session.seq


def test_a_second_host_is_refused_until_the_first_is_silent_past_the_watchdog(hosts: Callable[..., Host]) -> None:
    first, second = hosts(), hosts()
    first.connect()
    first.drive_until(100.0, 100.0, moving)
    reply = second.connect()
    assert p.Flags.OWNED_BY_OTHER in reply.flags
    for _ in range(5):
        second.command(-200.0, -200.0)
        first.command(100.0, 100.0)
    seen = first.drive_until(100.0, 100.0, lambda t: t.counters.not_owner >= 5)
    assert seen.sensors.set_speed == (147, 147)
    # The first falls silent: after the watchdog the second can take over.
    assert second_hears_trip(second)
    second.connect()
    taken = second.drive_until(-200.0, -200.0, moving)
    assert taken.sensors.set_speed == (-295, -295) and taken.host_id == second.session.host_id
    first.command(100.0, 100.0)  # the old session is gone
    refused = second.drive_until(-200.0, -200.0, lambda t: t.counters.wrong_session >= 1)
    assert refused.sensors.set_speed == (-295, -295)


def second_hears_trip(host: Host) -> bool:
    """HELLO until the reply shows the robot released and stopped."""
    deadline = time.monotonic() + DEADLINE_S
    while time.monotonic() < deadline:
        reply = host.connect()
        if p.Flags.WATCHDOG_TRIPPED in reply.flags and stopped(reply):
            return True
        time.sleep(0.03)
    return False


def test_fuzzed_datagrams_are_counted_by_reason_and_never_move_a_wheel(hosts: Callable[..., Host]) -> None:
    """Seconds of random, truncated, bit-flipped, replayed, wrong-key and wrong-session datagrams.

    The owner keeps commanding speed 0 (so its session stays alive and its old datagrams are
    replays); every forgery asks for 500 mm/s. After each burst the owner's next command is
    acknowledged only once the agent has read everything sent before it, so the counters
    can be compared exactly.
    """
    owner, intruder, attacker = hosts(), hosts(), hosts()
    owner.connect()
    intruder.connect()
    before = owner.drive_until(0.0, 0.0, lambda t: t.ack_seq >= 1).counters
    keyholder = p.HostSession(KEY)  # sends valid HELLOs faster than the agent answers them
    rng = random.Random(15)
    expected: Counter[str] = Counter()
    history: list[bytes] = []  # the owner's sent commands, to replay
    telemetry: list[p.Telemetry] = []
    deadline = time.monotonic() + 2.0

    def forged(seq_ahead: int = 1000, key: bytes = KEY, session: int | None = None) -> bytes:
        s = owner.session
        return p.encode_command(
            p.Command(s.host_id, s.session if session is None else session, s.seq + seq_ahead, 500000, 500000), key
        )

    while time.monotonic() < deadline:
        for _ in range(24):
            kind = rng.randrange(10)
            if kind == 0:
                data, reason = rng.randbytes(rng.randrange(200)), p.MALFORMED
            elif kind == 1:  # a valid header and size, random rest
                data, reason = b"K4\x01\x02" + rng.randbytes(56), p.BAD_MAC
            elif kind == 2:
                data, reason = forged()[: rng.randrange(60)], p.MALFORMED
            elif kind == 3:
                data, reason = forged() + rng.randbytes(rng.randrange(1, 100)), p.MALFORMED
            elif kind == 4:
                flipped = bytearray(forged())
                bit = rng.randrange(8 * len(flipped))
                flipped[bit // 8] ^= 1 << (bit % 8)
                data, reason = bytes(flipped), p.MALFORMED if bit < 32 else p.BAD_MAC
            elif kind == 5:
                data, reason = forged(key=OTHER_KEY), p.BAD_MAC
            elif kind == 6:
                data, reason = forged(session=rng.getrandbits(64)), p.WRONG_SESSION
            elif kind == 7 and history:
                data, reason = rng.choice(history), p.REPLAYED
            elif kind == 8:
                data, reason = p.encode_hello(keyholder.hello(), KEY), "hello"
            else:
                command = intruder.session.command(500000, 500000)
                data, reason = p.encode_command(command, KEY), p.NOT_OWNER
            attacker.send(data)
            expected[reason] += 1
        command = owner.command(0.0, 0.0)
        history.append(p.encode_command(command, KEY))
        seen = owner.receive(DEADLINE_S, lambda t, seq=command.seq: t.ack_seq >= seq)
        assert seen is not None, "the agent stopped acknowledging its owner"
        telemetry.append(seen)

    last = telemetry[-1]
    assert owner.agent.proc.poll() is None, "the agent died"
    replies = 0
    attacker.sock.settimeout(0.2)
    try:
        while p.Flags.HELLO_REPLY in p.decode_telemetry(attacker.sock.recv(256), KEY).flags:
            replies += 1
    except TimeoutError:
        pass
    hellos = expected.pop("hello")
    expected[p.RATE_LIMITED] = hellos - replies
    assert 0 < replies < hellos
    counted = {reason: getattr(last.counters, reason) - getattr(before, reason) for reason in expected}
    assert counted == dict(expected)
    assert last.counters.accepted - before.accepted == len(history)
    assert all(t.sensors.set_speed == (0, 0) and t.sensors.speed == (0, 0) for t in telemetry)
    assert len({t.sensors.encoders for t in telemetry}) == 1
    print(f"\nfuzz: {sum(expected.values())} datagrams in 2 s, refused by reason {dict(expected)}")


def watchdog_latency(host: Host) -> float:
    """Drive, fall silent, and return the time from the last command to the telemetry showing the stop."""
    host.connect()
    host.drive_until(100.0, 100.0, moving)
    last_sent = host.sent_at[host.session.seq]
    seen = host.receive(DEADLINE_S, stopped)
    assert seen is not None and p.Flags.WATCHDOG_TRIPPED in seen.flags
    return time.monotonic() - last_sent


@pytest.mark.slow
def test_watchdog_stops_the_wheels_within_its_time_plus_one_telemetry_period(hosts: Callable[..., Host]) -> None:
    latencies = []
    host = hosts()
    for _ in range(20):
        latencies.append(watchdog_latency(host))
    # Never early (the agent's clock counts whole ms); typically late by at most one telemetry
    # period; the maximum allows for this test process being descheduled on a loaded machine.
    shown = [round(x * 1000, 1) for x in latencies]
    assert min(latencies) >= WATCHDOG_S - 0.0015, shown
    assert statistics.median(latencies) <= WATCHDOG_S + TELEMETRY_PERIOD_S + 0.010, shown
    assert max(latencies) <= WATCHDOG_S + TELEMETRY_PERIOD_S + 0.150, shown
    print(
        f"\nwatchdog stop latency over {len(latencies)} trials: median {statistics.median(latencies) * 1000:.1f} ms,"
        f" max {max(latencies) * 1000:.1f} ms, min {min(latencies) * 1000:.1f} ms"
    )


HOST_SCRIPT = textwrap.dedent(
    """
    import socket, sys, time
    from swarmrt.bodies import agent_protocol as p
    key, port = bytes.fromhex(sys.argv[1]), int(sys.argv[2])
    host = p.HostSession(key)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.1)
    while host.session is None:
        sock.sendto(p.encode_hello(host.hello(), key), ("127.0.0.1", port))
        try:
            host.accept(sock.recv(256))
        except (TimeoutError, p.ProtocolError):
            pass
    print("driving", flush=True)
    while True:
        sock.sendto(p.encode_command(host.command(100000, 100000), key), ("127.0.0.1", port))
        time.sleep(0.02)
    """
)


def test_killing_the_host_process_stops_the_robot_by_watchdog(agent: Agent, hosts: Callable[..., Host]) -> None:
    driver = subprocess.Popen(
        [sys.executable, "-c", HOST_SCRIPT, KEY.hex(), str(agent.address[1])],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        assert driver.stdout and driver.stdout.readline().strip() == "driving"
        observer = hosts()
        deadline = time.monotonic() + DEADLINE_S
        while not moving(observer.connect()):
            assert time.monotonic() < deadline, "the driver never moved the robot"
            time.sleep(0.03)
        driver.kill()
        killed = time.monotonic()
        assert second_hears_trip(observer)
        # The observer polls every ~50 ms, so this bounds the stop loosely; the 20-trial test measures it.
        assert time.monotonic() - killed < WATCHDOG_S + 0.3
    finally:
        driver.kill()
        driver.wait(timeout=5)


def test_sigterm_stops_the_wheels_and_exits_0(agent: Agent, hosts: Callable[..., Host]) -> None:
    host = hosts()
    host.connect()
    host.drive_until(100.0, 100.0, moving)
    agent.proc.send_signal(signal.SIGTERM)
    final = host.receive(DEADLINE_S, stopped)
    assert final is not None and p.Flags.WATCHDOG_TRIPPED not in final.flags
    assert agent.proc.wait(timeout=DEADLINE_S) == 0


def wait_until_stopped(proc: subprocess.Popen) -> None:
    """Wait for a SIGSTOP to take hold (state T in /proc), so no datagram sent after it is read before it."""
    deadline = time.monotonic() + DEADLINE_S
    while Path(f"/proc/{proc.pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "T":
        assert time.monotonic() < deadline, "the process did not stop"
        time.sleep(0.001)


class Emulator:
    """`swarmrt fake-khepera` (one robot) on a free loopback port, as an `Agent` is used."""

    def __init__(self, key_file: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "swarmrt.drivers.live.cli", "fake-khepera", "--port", "0", "--key-file", str(key_file)],
            stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)},
        )
        assert self.proc.stdout
        event = json.loads(self.proc.stdout.readline())
        assert event["event"] == "listening", event
        self.address = ("127.0.0.1", int(event["port"]))

    def stop(self) -> None:
        self.proc.kill()
        self.proc.wait(timeout=5)


@pytest.mark.parametrize("robot", ["agent", "emulator"])
def test_a_stall_longer_than_the_watchdog_stops_the_wheels_despite_queued_commands(
    build: Path, key_file: Path, robot: str
) -> None:
    """The robot's process is stopped (SIGSTOP) for 1.5 s while its host keeps commanding at 50 Hz.

    When it runs again, the commands queued during the stall are stale: the watchdog judges
    by the last command accepted before the stall, so the first telemetry after it shows the
    wheels stopped and a trip counted, and every queued command is refused as one of the
    old session's (none is accepted, none drives the wheels). The C agent and the emulator alike.
    """
    target = Agent(build, key_file) if robot == "agent" else Emulator(key_file)
    host = Host(target)
    try:
        stall_and_check(target, host)
    finally:
        host.close()
        target.stop()


def stall_and_check(target: Agent | Emulator, host: Host) -> None:
    host.connect()
    before = host.drive_until(100.0, 100.0, moving)
    accepted_before = host.connect().counters.accepted  # the HELLO reply comes after every command sent
    target.proc.send_signal(signal.SIGSTOP)
    stale = 0
    try:
        wait_until_stopped(target.proc)
        stall_end = time.monotonic() + 1.5
        while time.monotonic() < stall_end:
            host.command(100.0, 100.0)
            stale += 1
            time.sleep(TELEMETRY_PERIOD_S)
    finally:
        target.proc.send_signal(signal.SIGCONT)
    first = host.receive(DEADLINE_S, lambda t: t.clock_ms > before.clock_ms + 1000)  # sent after the stall
    assert first is not None, "no telemetry after the stall"
    assert stopped(first) and p.Flags.WATCHDOG_TRIPPED in first.flags and p.Flags.OWNED not in first.flags, first
    assert first.counters.watchdog_trips == before.counters.watchdog_trips + 1
    reply = host.connect()  # answered after every queued command was read
    assert stopped(reply) and p.Flags.WATCHDOG_TRIPPED in reply.flags
    assert reply.counters.accepted == accepted_before
    assert reply.counters.wrong_session - before.counters.wrong_session == stale
    assert target.proc.poll() is None


SHIM = textwrap.dedent(
    r"""
    /* LD_PRELOAD shim for the agent's fatal-error tests. SHIM_FAIL=nonce: every /dev/urandom
     * open after the first (the start-up nonce) fails; SHIM_FAIL=ppoll: ppoll fails. */
    #define _GNU_SOURCE
    #include <dlfcn.h>
    #include <errno.h>
    #include <fcntl.h>
    #include <poll.h>
    #include <signal.h>
    #include <stdarg.h>
    #include <stdlib.h>
    #include <string.h>
    #include <sys/types.h>

    static int failing(const char *what) { const char *f = getenv("SHIM_FAIL"); return f && strcmp(f, what) == 0; }

    int open(const char *path, int flags, ...)
    {
        static int urandom_opens;
        mode_t mode = 0;
        if (flags & O_CREAT) { va_list ap; va_start(ap, flags); mode = (mode_t)va_arg(ap, int); va_end(ap); }
        if (failing("nonce") && strcmp(path, "/dev/urandom") == 0 && ++urandom_opens > 1) { errno = EIO; return -1; }
        int (*real)(const char *, int, ...) = (int (*)(const char *, int, ...))dlsym(RTLD_NEXT, "open");
        return real(path, flags, mode);
    }

    int ppoll(struct pollfd *fds, nfds_t n, const struct timespec *timeout, const sigset_t *mask)
    {
        if (failing("ppoll")) { errno = ENOMEM; return -1; }
        int (*real)(struct pollfd *, nfds_t, const struct timespec *, const sigset_t *) =
            (int (*)(struct pollfd *, nfds_t, const struct timespec *, const sigset_t *))dlsym(RTLD_NEXT, "ppoll");
        return real(fds, n, timeout, mask);
    }
    """
)


@pytest.fixture(scope="module")
def shim(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("shim")
    (folder / "shim.c").write_text(SHIM)
    subprocess.run(["gcc", "-shared", "-fPIC", "-o", str(folder / "shim.so"), str(folder / "shim.c"), "-ldl"],
                   check=True, capture_output=True, text=True)
    return folder / "shim.so"


def _exit_and_stderr(running: Agent, status: int) -> str:
    """What the agent said on stderr, once it has exited with `status`."""
    assert running.proc.wait(timeout=DEADLINE_S) == status
    assert running.proc.stderr
    return running.proc.stderr.read()


def test_a_failed_session_nonce_is_reported_as_such_and_stops_the_wheels(
    build: Path, key_file: Path, shim: Path
) -> None:
    """The watchdog trips, the new session nonce cannot be drawn: the agent says so (not "robot I/O
    error"), leaves the wheels stopped and exits 1."""
    running = Agent(build, key_file, env={**os.environ, "LD_PRELOAD": str(shim), "SHIM_FAIL": "nonce"})
    host = Host(running)
    try:
        host.connect()
        host.drive_until(100.0, 100.0, moving)
        final = host.receive(DEADLINE_S, stopped)
        assert final is not None and p.Flags.IO_ERROR not in final.flags
        stderr = _exit_and_stderr(running, 1)
        assert "no new session nonce from /dev/urandom" in stderr and "robot I/O" not in stderr, stderr
    finally:
        host.close()
        running.stop()


def test_a_failed_ppoll_is_reported_as_such(build: Path, key_file: Path, shim: Path) -> None:
    running = Agent(build, key_file, env={**os.environ, "LD_PRELOAD": str(shim), "SHIM_FAIL": "ppoll"})
    try:
        stderr = _exit_and_stderr(running, 1)
        assert "ppoll failed: Cannot allocate memory" in stderr and "robot I/O" not in stderr, stderr
    finally:
        running.stop()


@pytest.mark.parametrize("where", ["port", "bind"])
def test_an_address_the_agent_cannot_listen_on_exits_2_naming_the_option(
    build: Path, key_file: Path, where: str
) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        args = ["--port", str(taken.getsockname()[1])] if where == "port" else ["--bind", "192.0.2.1"]  # TEST-NET-1
        result = subprocess.run([str(build / "swarmrt-agent-host"), "--key-file", str(key_file), *args],
                                capture_output=True, text=True, timeout=10)
    assert result.returncode == 2, result.stderr
    expected = "Address already in use" if where == "port" else "Cannot assign requested address"
    assert f"--bind {'127.0.0.1' if where == 'port' else '192.0.2.1'} --port" in result.stderr
    assert expected in result.stderr and result.stderr.count("\n") == 1, result.stderr


@pytest.mark.parametrize("mode", [0o600, 0o400, 0o700, 0o640, 0o604, 0o620, 0o602, 0o610, 0o601, 0o644])
def test_the_agent_and_the_python_loader_refuse_the_same_key_file_modes(build: Path, tmp_path: Path, mode: int) -> None:
    key = tmp_path / "robot.key"
    key.write_text(KEY.hex())
    key.chmod(mode)
    if mode & 0o077:  # group or others may access it
        result = subprocess.run([str(build / "swarmrt-agent-host"), "--key-file", str(key), "--port", "0"],
                                capture_output=True, text=True, timeout=10)
        assert result.returncode == 2 and f"chmod 600 {key}" in result.stderr
        with pytest.raises(ValueError, match=f"^{re.escape(str(key))}: .*chmod 600 {re.escape(str(key))}$"):
            p.load_key(key)
    else:
        running = Agent(build, key)  # starts: it printed where it listens
        running.stop()
        assert p.load_key(key) == KEY


@pytest.mark.parametrize(
    ("args", "mode", "message"),
    [
        ([], None, "--key-file is required"),
        (["--key-file", "{key}"], 0o644, "swarmrt-agent: --key-file {key}: group or others may access it; run chmod 600"),
        (["--key-file", "{missing}"], None, "swarmrt-agent: --key-file {missing}: No such file"),
        (["--key-file", "{key}", "--watchdog-ms", "0"], 0o600, "--watchdog-ms"),
        (["--key-file", "{key}", "--bind", "localhost"], 0o600, "--bind"),
        (["--key-file", "{key}", "--telemetry-hz", "many"], 0o600, "--telemetry-hz"),
    ],
)
def test_the_agent_refuses_to_start_without_a_usable_key_or_with_a_bad_option(
    build: Path, tmp_path: Path, args: list[str], mode: int | None, message: str
) -> None:
    key = tmp_path / "robot.key"
    key.write_text(KEY.hex())
    if mode is not None:
        key.chmod(mode)
    argv = [a.format(key=key, missing=tmp_path / "none.key") for a in args]
    result = subprocess.run([str(build / "swarmrt-agent-host"), *argv], capture_output=True, text=True, timeout=10)
    assert result.returncode == 2 and message.format(key=key, missing=tmp_path / "none.key") in result.stderr, result.stderr


def test_a_key_that_is_not_64_hex_digits_is_refused(build: Path, tmp_path: Path) -> None:
    key = tmp_path / "robot.key"
    key.write_text(KEY.hex()[:-2] + "zz")
    key.chmod(0o600)
    result = subprocess.run([str(build / "swarmrt-agent-host"), "--key-file", str(key)], capture_output=True, text=True)
    assert result.returncode == 2 and f"swarmrt-agent: --key-file {key}: not a key" in result.stderr, result.stderr


@pytest.mark.parametrize("telemetry_hz", [50, 1000])
def test_command_round_trip(build: Path, key_file: Path, codec: Codec, telemetry_hz: int) -> None:
    """Command sent -> first telemetry acknowledging it, and what the MAC costs of that."""
    # A watchdog longer than the test: this process descheduled past the default 300 ms on a loaded machine
    # would lose its session, and the next command its acknowledgement (the watchdog tests measure that).
    running = Agent(build, key_file, "--telemetry-hz", str(telemetry_hz), "--watchdog-ms", "60000")
    host = Host(running)
    try:
        host.connect()
        rtts = []
        phase = random.Random(telemetry_hz)
        for _ in range(100):
            time.sleep(phase.uniform(0, 1 / telemetry_hz))  # commands at any point of the telemetry period
            command = host.command(0.0, 0.0)
            seen = host.receive(DEADLINE_S, lambda t, seq=command.seq: t.ack_seq >= seq)
            assert seen is not None
            rtts.append(time.monotonic() - host.sent_at[command.seq])
    finally:
        host.close()
        running.stop()
    c_cost = json.loads(codec.ask("bench 5000"))
    py_mac_us = min(timeit.repeat(lambda: p.encode_command(p.Command(1, 2, 3, 4, 5), KEY), number=500, repeat=3)) / 500 * 1e6
    py_verify_us = min(timeit.repeat(lambda: p.decode_telemetry(TELEMETRY, KEY), number=500, repeat=3)) / 500 * 1e6
    rtts.sort()
    assert rtts[49] < 1 / telemetry_hz + 0.05
    print(
        f"\nround trip at {telemetry_hz} Hz telemetry: median {rtts[49] * 1000:.2f} ms, p95 {rtts[94] * 1000:.2f} ms;"
        f" C MAC {c_cost['mac_command_ns'] / 1000:.2f} us per command, {c_cost['mac_telemetry_ns'] / 1000:.2f} us"
        f" per telemetry, command decode {c_cost['verify_command_ns'] / 1000:.2f} us;"
        f" Python encode_command {py_mac_us:.2f} us, decode_telemetry {py_verify_us:.2f} us"
    )


TELEMETRY = bytes.fromhex(next(e["hex"] for e in EXAMPLES["valid"] if e["name"] == "telemetry"))


# --- the C rules and the Python rules (the emulator's) decide alike -------------------------

HOST_IDS = (11, 22, 33)
operations = st.lists(
    st.one_of(
        st.tuples(st.just("advance"), st.integers(0, 400)),
        st.tuples(st.just("hello"), st.sampled_from(HOST_IDS)),
        st.tuples(
            st.just("command"), st.sampled_from(HOST_IDS), st.sampled_from(["current", "old", "random"]),
            st.sampled_from(["next", "same", "older", "jump"]), st.booleans(),
        ),
        st.tuples(st.just("garbage"), st.binary(max_size=80)),
        st.tuples(st.just("expire")),
        st.tuples(st.just("telemetry"), st.sampled_from((None, *HOST_IDS))),
    ),
    max_size=60,
)
EVENTS = {p.Accepted: "command", p.HelloReply: "hello", p.Rejected: "rejected"}


def python_state(agent: p.AgentSession) -> dict:
    return {
        "session": agent.session, "owner": agent.owner, "peer": agent.peer, "ack_seq": agent.ack_seq,
        "watchdog_tripped": agent.watchdog_tripped, "counters": asdict(agent.counters()),
    }


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(operations, st.randoms(use_true_random=False))
def test_the_c_and_python_session_rules_agree(codec: Codec, ops: list[tuple], rng: random.Random) -> None:
    """Random sequences of datagrams, silences and watchdog checks give the C agent's session
    (session.c) and AgentSession (what the emulator runs) the same decisions and counters."""
    nonces = [json.loads(codec.ask("session-init 300"))["session"]]
    agent = p.AgentSession(KEY, watchdog_s=300, nonce=nonces.pop, hello_interval_s=20)  # times in ms
    now, seqs, sessions = 0, dict.fromkeys(HOST_IDS, 0), [agent.session]
    for op in ops:
        if op[0] == "advance":
            now += op[1]
            continue
        if op[0] == "expire":
            answer = json.loads(codec.ask(f"session-expire {now}"))
            nonces.append(answer["state"]["session"])
            assert agent.expire(now) == (answer["tripped"] == 1)
            nonces.clear()
            sessions.append(agent.session)
            assert python_state(agent) == answer["state"]
            continue
        if op[0] == "telemetry":
            hello = None if op[1] is None else p.Hello(op[1], seqs[op[1]])
            c_side = json.loads(codec.ask("session-telemetry" + ("" if hello is None else f" {hello.host_id} {hello.seq}")))
            t = agent.telemetry(0, p.Sensors(), hello=hello)
            assert (t.host_id, t.session, t.seq, t.ack_seq, int(t.flags)) == tuple(
                c_side[k] for k in ("host_id", "session", "seq", "ack_seq", "flags")
            )
            continue
        if op[0] == "garbage":
            data = op[1]
        elif op[0] == "hello":
            seqs[op[1]] += 1
            data = p.encode_hello(p.Hello(op[1], seqs[op[1]]), KEY)
        else:
            _, host, which, step, good_key = op
            session = {"current": agent.session, "old": rng.choice(sessions), "random": rng.getrandbits(64)}[which]
            seqs[host] = {"next": seqs[host] + 1, "same": seqs[host], "older": max(seqs[host] - 3, 0),
                          "jump": seqs[host] + 1000}[step]
            data = p.encode_command(p.Command(host, session, seqs[host], 1000, -1000), KEY if good_key else OTHER_KEY)
        answer = json.loads(codec.ask(f"session-handle {KEY.hex()} {now} {data.hex()}"))
        assert EVENTS[type(agent.handle(data, now))] == answer["event"]
        assert python_state(agent) == answer["state"]


def test_the_c_mac_is_hmac_sha256_truncated_for_every_length(codec):
    """Our SHA-256 and HMAC (no libcrypto) against Python's, across every padding case and block boundary."""
    rng = random.Random(11)
    for length in range(0, 301):
        key, data = rng.randbytes(32), rng.randbytes(length)
        expected = hmac.new(key, data, hashlib.sha256).digest()[: p.MAC_LEN]
        assert codec.ask(f"mac {key.hex()} {data.hex()}".strip()) == expected.hex(), length
