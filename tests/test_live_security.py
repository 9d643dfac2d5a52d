"""A hub with --secure: authenticated peers, and a robot that tries to speak as another is not heard."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
from live_harness import packet, running_hub, wait_for

from swarmrt.drivers.live import wire
from swarmrt.config import ConfigError
from swarmrt.drivers.live.security import access_control, check_login, example_access_control, hub_security, launch_credentials
from swarmrt.drivers.live.session import Keys, free_loopback_port, open_client

KEYS = Keys("secure")
USERS = {"robot0": "pw-zero", "robot1": "pw-one", "world": "pw-world"}


def _hub_with(tmp_path, users: dict[str, str], robots: int):
    """A hub with authentication and access control for `users` (name -> password)."""
    dictionary = tmp_path / "users.txt"
    dictionary.write_text("".join(f"{user}:{password}\n" for user, password in users.items()))
    return running_hub(KEYS.swarm, robots=robots, security=hub_security(dictionary, KEYS.swarm, robots=robots))


@pytest.fixture
def secure_hub(tmp_path):
    with _hub_with(tmp_path, USERS, robots=2) as running:
        yield running


def test_a_spoofed_publish_is_not_delivered_but_the_robots_own_is(secure_hub):
    endpoint, hub = secure_hub
    heard_by_0, heard_by_1 = [], []
    with (
        open_client(endpoint, ("robot0", USERS["robot0"])) as robot0,
        open_client(endpoint, ("robot1", USERS["robot1"])) as robot1,
        open_client(endpoint, ("world", USERS["world"])) as world,
    ):
        robot0.declare_subscriber(KEYS.of("rx", 0), lambda s: heard_by_0.extend(wire.decode_deliveries(s.payload.to_bytes(), 0.0)))
        robot1.declare_subscriber(KEYS.of("rx", 1), lambda s: heard_by_1.extend(wire.decode_deliveries(s.payload.to_bytes(), 0.0)))
        for robot in (0, 1):
            world.put(KEYS.of("pose", robot), wire.encode_pose(0.2 * robot, 0.0, 0.0, time.time()))
        assert wait_for(lambda: hub._poses[1, 0] == pytest.approx(0.2))
        time.sleep(0.3)
        robot1.put(KEYS.of("tx", 0), packet(0))  # robot 1 claims to be robot 0, header and key alike
        robot1.put(KEYS.of("pose", 1), wire.encode_pose(9.0, 9.0, 0.0, time.time()))  # and tries to move itself
        robot1.put(KEYS.of("tx", 1), packet(1))  # its own packet, which must get through
        assert wait_for(lambda: heard_by_0)
        time.sleep(0.3)
    assert [d.sender for d in heard_by_0] == [1]
    assert heard_by_1 == []
    assert hub.counters["packets_in"] == 1  # the spoofed packet never reached the hub
    assert hub._poses[1, 0] == pytest.approx(0.2)


def test_a_launch_logs_each_service_in_as_its_own_role(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("robot0:p0\nobserver-lab:po\nmocap-optitrack:pm\nworld:pw\n")
    picked = launch_credentials(users, 1, ["observer", "mocap"])
    assert picked == {"robot0": ("robot0", "p0"), "observer": ("observer-lab", "po"), "mocap": ("mocap-optitrack", "pm")}
    users.write_text("robot0:p0\nobserver:po\nworld:pw\n")
    with pytest.raises(ValueError, match="needs users mocap$"):
        launch_credentials(users, 1, ["observer", "world", "mocap"])


def test_a_user_with_no_role_is_refused():
    with pytest.raises(ValueError, match="no role"):
        access_control(["robot0", "mallory"], "secure", robots=2)
    with pytest.raises(ValueError, match="no role"):
        access_control(["robot5"], "secure", robots=2)  # ids are 0 .. robots-1


ROLE_USERS = {"robot3": "pw-three", "robot4": "pw-four", "mocap": "pw-mocap", "observer": "pw-observer"}


@pytest.fixture
def roles_hub(tmp_path):
    with _hub_with(tmp_path, ROLE_USERS, robots=5) as running:
        yield running


def what_gets_through(endpoint: str, user: str, denied: list[tuple[str, str]], allowed: tuple[str, str]) -> set[str]:
    """Keys the observer hears when `user` publishes `denied` and then `allowed` ((kind, who) pairs)."""
    heard: set[str] = set()
    with (
        open_client(endpoint, ("observer", ROLE_USERS["observer"])) as observer,
        open_client(endpoint, (user, ROLE_USERS[user])) as publisher,
    ):
        observer.declare_subscriber(f"{KEYS.prefix}/**", lambda s: heard.add(str(s.key_expr)))
        time.sleep(0.3)  # the observer's subscription has reached the hub
        deadline = time.monotonic() + 5.0
        while KEYS.of(*allowed) not in heard and time.monotonic() < deadline:
            for kind, who in [*denied, allowed]:  # in order on one link: the denied ones would arrive first
                publisher.put(KEYS.of(kind, who), b"x")
            wait_for(lambda: KEYS.of(*allowed) in heard, timeout=0.5)
    return heard


def test_a_robot_speaks_only_for_itself(roles_hub):
    endpoint, hub = roles_hub
    heard = what_gets_through(endpoint, "robot3", [("sense", 4), ("tx", 4), ("cmd", 4), ("pose", 3), ("log", 4)], ("sense", 3))
    assert heard == {KEYS.of("sense", 3)}
    assert hub.counters["packets_in"] == 0


def test_only_the_launchers_stop_reaches_a_robot(roles_hub):
    # A launch that ends early tells the robots it did not start to stop (`stop` key): the observer
    # (the launcher) may say it, a robot may hear it, and another robot may not say it for the launcher.
    endpoint, _hub = roles_hub
    heard: list[bytes] = []
    with (
        open_client(endpoint, ("robot3", ROLE_USERS["robot3"])) as robot3,
        open_client(endpoint, ("robot4", ROLE_USERS["robot4"])) as robot4,
        open_client(endpoint, ("observer", ROLE_USERS["observer"])) as launcher,
    ):
        robot3.declare_subscriber(KEYS.stop, lambda sample: heard.append(sample.payload.to_bytes()))
        deadline = time.monotonic() + 5.0
        while not heard and time.monotonic() < deadline:  # until robot 3's subscription has reached the hub
            robot4.put(KEYS.stop, b"robot4")  # on its own link, before the launcher's
            launcher.put(KEYS.stop, b"launcher")
            wait_for(lambda: heard, timeout=0.5)
        wait_for(lambda: len(heard) > 1, timeout=0.5)
    assert heard and set(heard) == {b"launcher"}


def test_motion_capture_publishes_poses_and_nothing_else(roles_hub):
    endpoint, hub = roles_hub
    heard = what_gets_through(endpoint, "mocap", [("cmd", 1), ("sense", 1), ("tx", 1), ("rx", 1)], ("pose", 1))
    assert heard == {KEYS.of("pose", 1)}
    assert wait_for(lambda: hub.counters["poses_malformed"] >= 1)  # the hub heard the pose too (b"x" is no pose)
    assert hub.counters["packets_in"] == 0


def test_the_shipped_access_control_example_is_what_the_hub_builds():
    from pathlib import Path

    import swarmrt

    profiles = Path(swarmrt.__file__).parent / "hub_profiles"
    assert (profiles / "access_control.example.json5").read_text() == example_access_control(profiles / "users.example.txt"), \
        "stale: regenerate it with python -c 'from swarmrt.drivers.live.security import example_access_control; " \
        "print(example_access_control(\"swarmrt/hub_profiles/users.example.txt\"), end=\"\")' > swarmrt/hub_profiles/access_control.example.json5"


def test_a_process_logged_in_as_another_role_is_refused_naming_both_users():
    check_login("robot", 3, None)  # no --auth: a hub without --secure
    check_login("robot", 3, ("robot3", "pw"))
    check_login("world", None, ("world-lab", "pw"))
    check_login("mocap", None, ("mocap", "pw"))
    with pytest.raises(ConfigError, match=r"^--auth: robot 3 must log in as robot3, but its credentials are user 'robot5'"):
        check_login("robot", 3, ("robot5", "pw"))
    with pytest.raises(ConfigError, match="must log in as robot0, but its credentials are user 'world'"):
        check_login("robot", 0, ("world", "pw"))
    with pytest.raises(ConfigError, match=r"^--auth: the world process must log in as a world\* user, but its credentials are user 'robot1'"):
        check_login("world", None, ("robot1", "pw"))
    with pytest.raises(ConfigError, match="the mocap process must log in as a mocap"):
        check_login("mocap", None, ("observer", "pw"))


def test_a_robot_started_with_another_robots_login_stops_before_it_connects(tmp_path):
    # Before, it ran: the hub's access control denied all it sent, and nothing said so.
    auth = tmp_path / "robot5.txt"
    auth.write_text("robot5:pw-five\n")
    auth.chmod(0o600)
    done = subprocess.run([sys.executable, "-m", "swarmrt.cli", "robot", "--id", "3", "gossip", "--auth", str(auth),
                           "--hub", f"tcp/127.0.0.1:{free_loopback_port()}", "--start", "now", "--duration", "1"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "swarmrt: error: --auth: robot 3 must log in as robot3, but its credentials are user 'robot5': "
        "the hub's access control would deny everything it sends"]


def test_a_client_certificate_of_another_user_is_refused_before_connecting(tmp_path):
    """With --mtls the hub grants robot3's rights only on a link named robot3: robot2's client.crt would leave it deaf and mute."""
    from swarmrt.drivers.live.session import Tls
    from swarmrt.keys import lab

    keys = lab.init(tmp_path / "keys", robots=4)
    robot3 = ("robot3", "pw")

    def files(role: str) -> Tls:
        return Tls(keys.role(role) / "ca.crt", keys.role(role) / "client.crt", keys.role(role) / "client.key")

    check_login("robot", 3, robot3, files("robot3"))
    check_login("robot", 3, robot3, Tls(keys.role("robot3") / "ca.crt"))  # no certificate: a hub without --mtls
    with pytest.raises(ConfigError, match=r"robot2's certificate, and --auth logs in as 'robot3'.*give robot3/client.crt"):
        check_login("robot", 3, robot3, files("robot2"))
    with pytest.raises(ConfigError, match="observer's certificate"):
        check_login("world", None, ("world", "pw"), files("observer"))
    # The robot process checks it too, before it connects (exit 2): as the user starts it.
    robot = keys.role("robot3")
    done = subprocess.run([sys.executable, "-m", "swarmrt.cli", "robot", "--id", "3", "gossip", "--auth", str(robot / "auth.txt"),
                           "--hub", f"tls/127.0.0.1:{free_loopback_port()}", "--tls-ca", str(robot / "ca.crt"),
                           "--tls-cert", str(keys.role("robot2") / "client.crt"), "--tls-key", str(keys.role("robot2") / "client.key"),
                           "--start", "now", "--duration", "1"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "robot2's certificate, and --auth logs in as 'robot3'" in done.stderr, done.stderr
    missing = subprocess.run([sys.executable, "-m", "swarmrt.cli", "robot", "--id", "3", "gossip", "--auth", str(tmp_path / "nope.txt"),
                              "--start", "now", "--duration", "1"], capture_output=True, text=True, timeout=60)
    assert missing.returncode == 2 and missing.stderr.strip().splitlines()[-1] == f"swarmrt: error: --auth: {tmp_path / 'nope.txt'}: no such file"
