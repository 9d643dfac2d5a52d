"""A secure hub on tls/ endpoints (127.0.0.1, free ports): who gets a session, who is delivered, and what is refused before any bind."""

from __future__ import annotations

import socket
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import pytest
import zenoh
from live_harness import packet, running_hub, wait_for

from swarmrt.drivers.live import cli as live_cli
from swarmrt.drivers.live import wire
from swarmrt.drivers.live.mocap_process import MocapProcess
from swarmrt.drivers.live.security import check_endpoints, hub_security
from swarmrt.drivers.live.session import Keys, Tls, free_loopback_port, zenoh_config
from swarmrt.keys import lab, pki
from swarmrt.mocap.config import validate_mocap

KEYS = Keys("tls")
ROBOTS = 2


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> lab.LabDir:
    return lab.init(tmp_path_factory.mktemp("lab") / "keys", robots=ROBOTS)


@pytest.fixture(scope="module")
def stranger(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A CA and a client certificate that are not the lab's: ca.crt, client.crt, client.key."""
    folder = tmp_path_factory.mktemp("stranger")
    ca = pki.new_ca("another lab", 30)
    client = pki.issue(ca, "robot0", 30)
    (folder / "ca.crt").write_bytes(ca.cert_pem())
    (folder / "client.crt").write_bytes(client.cert_pem())
    (folder / "client.key").write_bytes(client.key_pem())
    return folder


def client_tls(folder: Path, with_cert: bool = True, ca: Path | None = None) -> Tls:
    return Tls(ca or folder / "ca.crt", folder / "client.crt" if with_cert else None, folder / "client.key" if with_cert else None)


def login(keys: lab.LabDir, role: str) -> tuple[str, str]:
    user, _, password = (keys.role(role) / "auth.txt").read_text().strip().partition(":")
    return user, password


@contextmanager
def tls_hub(keys: lab.LabDir, mutual: bool) -> Iterator[tuple[str, object]]:
    endpoint = f"tls/127.0.0.1:{free_loopback_port()}"
    tls = Tls(keys.hub / "ca.crt", keys.hub / "hub.crt", keys.hub / "hub.key", mutual=mutual)
    with running_hub(KEYS.swarm, ROBOTS, hub_security(keys.users, KEYS.swarm, ROBOTS, [endpoint], tls), endpoint=endpoint) as running:
        yield running


def session_or_none(endpoint: str, credentials: tuple[str, str] | None, tls: Tls | None) -> zenoh.Session | None:
    """A client session, or None when the hub does not give one within 2 s."""
    config = zenoh_config("client", connect=[endpoint], credentials=credentials, tls=tls)
    config.insert_json5("connect/timeout_ms", "2000")  # give up instead of retrying forever, as live clients do
    config.insert_json5("connect/exit_on_failure", "true")
    try:
        return zenoh.open(config)
    except zenoh.ZError:
        return None


def delivered(endpoint: str, keys: lab.LabDir, sender: tuple[str, str], tls: Tls) -> bool:
    """Whether robot1 (logged in as `sender`) gets a packet through to robot0 (the lab's robot0, with its certificate)."""
    heard: list[int] = []
    with (
        zenoh.open(zenoh_config("client", connect=[endpoint], credentials=login(keys, "robot0"), tls=client_tls(keys.role("robot0")))) as robot0,
        zenoh.open(zenoh_config("client", connect=[endpoint], credentials=login(keys, "world"), tls=client_tls(keys.role("world")))) as world,
        zenoh.open(zenoh_config("client", connect=[endpoint], credentials=sender, tls=tls)) as robot1,
    ):
        robot0.declare_subscriber(KEYS.of("rx", 0), lambda s: heard.extend(d.sender for d in wire.decode_deliveries(s.payload.to_bytes(), 0.0)))
        for robot in range(ROBOTS):
            world.put(KEYS.of("pose", robot), wire.encode_pose(0.2 * robot, 0.0, 0.0, time.time()))
        time.sleep(0.3)  # the hub has both poses, and robot0's subscription reached it
        deadline = time.monotonic() + 3.0
        while not heard and time.monotonic() < deadline:
            robot1.put(KEYS.of("tx", 1), packet(1))
            wait_for(lambda: heard, timeout=0.3)
    return heard[:1] == [1]


@pytest.mark.slow
def test_a_tls_hub_delivers_to_a_client_that_trusts_the_lab_ca_and_no_one_else_gets_a_session(keys, stranger):
    with tls_hub(keys, mutual=False) as (endpoint, hub):
        assert delivered(endpoint, keys, login(keys, "robot1"), client_tls(keys.role("robot1"), with_cert=False))
        for credentials, tls in [
            (login(keys, "robot1"), client_tls(stranger, with_cert=False)),  # trusts another CA: the hub is not its hub
            (login(keys, "robot1"), None),  # plain TCP on the TLS port
        ]:
            plain = endpoint.replace("tls/", "tcp/") if tls is None else endpoint
            session = session_or_none(plain, credentials, tls)
            assert session is None
        assert session_or_none(endpoint, ("robot1", "wrong password"), client_tls(keys.role("robot1"))) is None


@pytest.mark.slow
def test_mutual_tls_refuses_clients_without_a_lab_certificate(keys, stranger):
    with tls_hub(keys, mutual=True) as (endpoint, hub):
        robot1 = login(keys, "robot1")
        assert session_or_none(endpoint, robot1, client_tls(keys.role("robot1"), with_cert=False)) is None
        assert session_or_none(endpoint, robot1, client_tls(stranger, ca=keys.role("robot1") / "ca.crt")) is None
        assert delivered(endpoint, keys, robot1, client_tls(keys.role("robot1")))


def test_with_mutual_tls_a_password_is_good_only_with_its_own_certificate(keys):
    with tls_hub(keys, mutual=True) as (endpoint, hub):
        # robot1's password on robot0's certificate: a session, but the hub takes nothing from it
        assert not delivered(endpoint, keys, login(keys, "robot1"), client_tls(keys.role("robot0")))
        assert hub.counters["packets_in"] == 0


def test_a_client_refuses_a_hub_whose_certificate_names_another_host(keys, tmp_path):
    ca = pki.load(keys.ca / "ca.key", keys.ca / "ca.crt")
    elsewhere = pki.issue(ca, "hub", 30, server_names=["hub.example"])
    (tmp_path / "hub.crt").write_bytes(elsewhere.cert_pem())
    (tmp_path / "hub.key").write_bytes(elsewhere.key_pem())
    endpoint = f"tls/127.0.0.1:{free_loopback_port()}"
    tls = Tls(keys.hub / "ca.crt", tmp_path / "hub.crt", tmp_path / "hub.key")
    with running_hub(KEYS.swarm, ROBOTS, hub_security(keys.users, KEYS.swarm, ROBOTS, [endpoint], tls), endpoint=endpoint):
        assert session_or_none(endpoint, login(keys, "robot1"), client_tls(keys.role("robot1"))) is None


class SteadyCapture:
    """A capture client that sees rigid body K00 at (0.4, 0.2), facing +x, every 50 ms."""

    def __init__(self, config, observe, on_error) -> None:
        self._observe, self._closed = observe, threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._closed.wait(0.05):
            self._observe("K00", (0.4, 0.2, 0.0), time.time())

    def start(self) -> None:
        self._thread.start()

    def counters(self) -> dict[str, int]:
        return {}

    def close(self) -> None:
        self._closed.set()
        self._thread.join(2)


def test_motion_capture_on_another_machine_reaches_a_mutual_tls_hub_with_its_own_login(keys):
    mocap_keys = keys.role("mocap")
    config = validate_mocap({"source": {"kind": "pose_stream", "listen": f"127.0.0.1:{free_loopback_port()}"}, "bodies": {"K00": 0}}, "test")
    with tls_hub(keys, mutual=True) as (endpoint, hub), \
            zenoh.open(zenoh_config("client", connect=[endpoint], credentials=login(keys, "observer"),
                                    tls=client_tls(keys.role("observer")))) as observer:
        poses: list[object] = []
        observer.declare_subscriber(KEYS.of("pose", 0), lambda sample: poses.append(wire.decode_pose_update(sample.payload.to_bytes())))
        process = MocapProcess(config, endpoint, KEYS, login(keys, "mocap"), events_to=None, capture=SteadyCapture,
                               tls=client_tls(mocap_keys))
        stop = threading.Event()
        thread = threading.Thread(target=process.run, args=(stop,))
        thread.start()
        try:
            assert wait_for(lambda: poses, timeout=20)
        finally:
            stop.set()
            thread.join(15)
    assert poses[0][:3] == pytest.approx((0.4, 0.2, 0.0))


@pytest.mark.parametrize("endpoint", ["tcp/192.0.2.10:7447", "udp/192.0.2.10:7447", "tcp/hub.example:7447"])
def test_a_secure_hub_refuses_a_plain_endpoint_off_loopback_before_binding_anything(keys, endpoint, monkeypatch, capsys):
    def no_bind(*args, **kwargs):
        raise AssertionError("the hub opened a session")

    monkeypatch.setattr(zenoh, "open", no_bind)
    assert live_cli.main(["hub", "--listen", endpoint, "--secure", str(keys.users), "--duration", "1"]) == 2
    error = capsys.readouterr().err
    assert f"--listen {endpoint} is not loopback" in error and f"tls/{endpoint.partition('/')[2]}" in error and "swarmrt keys init" in error


def test_loopback_stays_plain_and_tls_options_must_match_the_endpoints(keys):
    hub_tls = Tls(keys.hub / "ca.crt", keys.hub / "hub.crt", keys.hub / "hub.key")
    check_endpoints(["tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/localhost:7447"], None)
    check_endpoints(["tls/192.0.2.10:7447", "tcp/127.0.0.1:7447"], hub_tls)
    with pytest.raises(ValueError, match="needs the hub's certificate"):
        check_endpoints(["tls/192.0.2.10:7447"], None)
    with pytest.raises(ValueError, match="no --listen endpoint is tls/"):
        check_endpoints(["tcp/127.0.0.1:7447"], hub_tls)
    with pytest.raises(ValueError, match="--mtls"):
        check_endpoints(["tls/192.0.2.10:7447", "tcp/127.0.0.1:7447"], Tls(hub_tls.ca, hub_tls.cert, hub_tls.key, mutual=True))


def test_a_secure_hub_refuses_tls_files_no_client_would_take(keys, tmp_path, monkeypatch):
    """Each of these hubs would start and then give no client a session, each waiting for the hub with no reason."""
    ca = pki.load(keys.ca / "ca.key", keys.ca / "ca.crt")
    only_there = pki.issue(ca, "hub", 30, server_names=["192.0.2.5"])
    (tmp_path / "there.crt").write_bytes(only_there.cert_pem())
    other = pki.new_ca("another lab", 30)
    (tmp_path / "other-ca.crt").write_bytes(other.cert_pem())
    endpoint = "tls/127.0.0.1:7447"
    for ca_file, cert, key, message in (
        (keys.hub / "ca.crt", tmp_path / "there.crt", keys.hub / "hub.key", "names 192.0.2.5, not 127.0.0.1"),
        (keys.hub / "ca.crt", keys.role("observer") / "client.crt", keys.role("observer") / "client.key", r"a client's certificate \(of observer\)"),
        (keys.hub / "hub.key", keys.hub / "hub.crt", keys.hub / "hub.key", "--tls-ca .* is not a PEM certificate"),
        (tmp_path / "other-ca.crt", keys.hub / "hub.crt", keys.hub / "hub.key", "is not signed by --tls-ca"),
    ):
        with pytest.raises(ValueError, match=message):
            hub_security(keys.users, KEYS.swarm, ROBOTS, [endpoint], Tls(ca_file, cert, key))
    # Only the hub's Zenoh config is built here: nothing binds these addresses (nor opens a session).
    monkeypatch.setattr(socket.socket, "bind", lambda *args: pytest.fail("a socket was bound"))
    monkeypatch.setattr(zenoh, "open", lambda *args, **kwargs: pytest.fail("a Zenoh session was opened"))
    hub_security(keys.users, KEYS.swarm, ROBOTS, ["tls/192.0.2.5:7447"], Tls(keys.hub / "ca.crt", tmp_path / "there.crt", keys.hub / "hub.key"))
    hub_security(keys.users, KEYS.swarm, ROBOTS, ["tls/192.0.2.7:7447"], Tls(keys.hub / "ca.crt", keys.hub / "hub.crt", keys.hub / "hub.key"))  # localhost: a name


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["robot", "--id", "0", "gossip", "--hub", "tls/127.0.0.1:7447"], "give --tls-ca"),
        (["robot", "--id", "0", "gossip", "--tls-ca", "CA"], "are for a tls/ hub"),
        (["world", "--hub", "tls/127.0.0.1:7447", "--tls-ca", "CA", "--tls-cert", "CERT"], "needs its private key"),
        (["hub", "--tls-ca", "CA"], "needs --secure"),
        (["mocap", "--config", "mocap.toml", "--hub", "tls/127.0.0.1:7447"], "give --tls-ca"),
        (["mocap", "--config", "mocap.toml", "--tls-ca", "CA"], "are for a tls/ hub"),
        (["router", "--listen", "tcp/127.0.0.1:7448", "--connect", "tls/127.0.0.1:7447"], "a secure hub does not peer with it"),
    ],
)
def test_tls_options_that_would_be_missing_or_ignored_are_errors(keys, argv, message, monkeypatch, capsys):
    monkeypatch.setattr(zenoh, "open", lambda *a, **k: pytest.fail("opened a session"))
    argv = [str(keys.hub / "ca.crt") if arg == "CA" else str(keys.role("world") / "client.crt") if arg == "CERT" else arg for arg in argv]
    assert live_cli.main(argv) == 2
    assert message in capsys.readouterr().err


def test_a_secure_launch_listens_on_plain_loopback_or_on_tls_with_the_hubs_certificate(keys, monkeypatch, capsys):
    from swarmrt.cli import main

    monkeypatch.setattr(zenoh, "open", lambda *a, **k: pytest.fail("opened a session"))
    for endpoint, fix in (("tcp/192.0.2.10:7447", "listen on tls/192.0.2.10:7447 with --tls-ca, --tls-cert and --tls-key"),
                          ("tls/127.0.0.1:7447", "needs the hub's certificate: --tls-ca, --tls-cert and --tls-key")):
        assert main(["launch", "gossip", "--robots", "2", "--secure", str(keys.users), "--listen", endpoint]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"swarmrt: error: --listen {endpoint}") and fix in err and err.count("\n") == 1


def test_a_robot_may_watch_the_hubs_liveliness_and_no_other_robots(keys):
    with tls_hub(keys, mutual=True) as (endpoint, hub), \
            zenoh.open(zenoh_config("client", connect=[endpoint], credentials=login(keys, "robot1"),
                                    tls=client_tls(keys.role("robot1")))) as robot1, \
            zenoh.open(zenoh_config("client", connect=[endpoint], credentials=login(keys, "robot0"),
                                    tls=client_tls(keys.role("robot0")))) as robot0:
        token = robot1.liveliness().declare_token(KEYS.of("alive", 1))  # kept: a dropped token is undeclared
        seen: set[str] = set()
        for key in (KEYS.of("alive", "hub"), KEYS.of("alive")):  # its right, and more than its right
            robot0.liveliness().declare_subscriber(key, lambda sample: seen.add(str(sample.key_expr)), history=True)
        assert wait_for(lambda: seen, timeout=10)
        time.sleep(0.5)  # anything else the hub would let through has come by now
        token.undeclare()
    assert seen == {KEYS.of("alive", "hub")}


def test_a_client_that_comes_in_as_a_router_is_sent_only_the_tokens_its_role_may_watch(keys):
    with tls_hub(keys, mutual=False) as (endpoint, hub), \
            zenoh.open(zenoh_config("client", connect=[endpoint], credentials=login(keys, "robot1"),
                                    tls=client_tls(keys.role("robot1")))) as robot1:
        token = robot1.liveliness().declare_token(KEYS.of("alive", 1))  # kept: a dropped token is undeclared
        # It listens on loopback: a router with no endpoint of its own would take Zenoh's default, all interfaces.
        as_router = zenoh_config("router", listen=[f"tcp/127.0.0.1:{free_loopback_port()}"], connect=[endpoint],
                                 credentials=login(keys, "robot0"), tls=client_tls(keys.role("robot0")))
        with zenoh.open(as_router) as robot0:
            seen: set[str] = set()
            robot0.liveliness().declare_subscriber(f"{KEYS.prefix}/alive/**", lambda sample: seen.add(str(sample.key_expr)),
                                                   history=True)
            # Absence can only be waited for: robot 1's token came within a second before the fix.
            assert not wait_for(lambda: KEYS.of("alive", 1) in seen, timeout=3)
        token.undeclare()
    assert seen <= {KEYS.of("alive", "hub")}
