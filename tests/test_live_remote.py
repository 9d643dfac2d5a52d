"""`swarmrt launch --remote`: robots the launch leaves to be started by hand (on another machine; here, on loopback).

The test plays the user at the other machine: it runs the command the launcher prints, and
watches what the launcher says while it waits, when a remote robot dies, and in its summary.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from live_harness import wait_for

from swarmrt.bundled import SCRIPTS
from swarmrt.config import ConfigError, validate
from swarmrt.drivers.live import wire
from swarmrt.drivers.live.launcher import Launch, LaunchError, write_toml
from swarmrt.drivers.live.session import Keys, free_loopback_port, open_client

pytestmark = pytest.mark.slow

GOSSIP = SCRIPTS.path("gossip")
LIVE_CLI = [sys.executable, "-m", "swarmrt.drivers.live.cli"]


def _endpoint() -> str:
    return f"tcp/127.0.0.1:{free_loopback_port()}"


def _lines(stream, into: list[str]) -> threading.Thread:
    reader = threading.Thread(target=lambda: into.extend(stream), daemon=True)
    reader.start()
    return reader


def _remote_robot(hint: str, robot: int, cwd: Path) -> subprocess.Popen:
    """The launcher's printed command for `robot`, run as the user would (`swarmrt` is this interpreter's CLI)."""
    command = shlex.split(hint)
    assert command[:4] == ["swarmrt", "robot", "--id", "ID"], hint
    own = [arg.replace("robotID", f"robot{robot}") for arg in command[4:]]  # a secure launch's files of robot ID, e.g. robotID/auth.txt
    return subprocess.Popen([*LIVE_CLI, "robot", "--id", str(robot), *own], cwd=cwd,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def test_a_launch_waits_for_its_remote_robots_runs_with_them_and_reports_one_that_dies_or_runs_twice(tmp_path):
    robots, swarm, endpoint, out = 4, "remote", _endpoint(), tmp_path / "out"
    config = write_toml(tmp_path / "line.toml", {"world": {"layout": "explicit", "positions": [[0.3 * i, 0.0] for i in range(robots)]}})
    command = [sys.executable, "-m", "swarmrt.cli", "launch", str(GOSSIP), "--robots", str(robots), "--duration", "5",
               "--config", str(config), "--listen", endpoint, "--swarm", swarm, "--out", str(out), "--remote", "2,3"]
    launcher = subprocess.Popen(command, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err: list[str] = []
    printed: list[str] = []
    readers = [_lines(launcher.stderr, err), _lines(launcher.stdout, printed)]
    remote: dict[int, subprocess.Popen] = {}
    steps: dict[int, int] = {}
    try:
        assert wait_for(lambda: any("waiting for remote robots 2-3 (" in line for line in err), timeout=60), "".join(err)
        [hint] = [line.strip() for line in err if line.startswith("  swarmrt robot --id ID ")]
        assert "--hub " + endpoint in hint and "--swarm remote" in hint and "--start" not in hint
        remote[2] = _remote_robot(hint, 2, tmp_path)
        # The status line follows who is still awaited, and the run does not start without robot 3.
        assert wait_for(lambda: any("waiting for remote robot 3 (" in line for line in err), timeout=60), "".join(err)
        assert not any(line.startswith("t=") for line in err)
        remote[3] = _remote_robot(hint, 3, tmp_path)
        remote[1] = _remote_robot(hint, 1, tmp_path)  # a slip at the other machine: an id the launch runs itself
        with open_client(endpoint) as session:
            keys = Keys(swarm)

            def on_report(sample) -> None:
                steps[int(Keys.last(sample.key_expr))] = wire.decode_report(sample.payload.to_bytes()).status["steps"]

            session.declare_subscriber(keys.of("log", 3), on_report)
            assert wait_for(lambda: steps.get(3, 0) >= 15, timeout=60), "".join(err)  # 1.5 s into the run
            remote[3].kill()
            remote[3].wait()
            assert wait_for(lambda: any("remote robot gone" in line for line in err), timeout=10), "".join(err)
        assert launcher.wait(timeout=60) == 0, "".join(err)
        assert remote[2].wait(timeout=20) == 0 and remote[1].wait(timeout=20) == 0  # it took the run's duration from the launcher and ended with it
        for reader in readers:
            reader.join(timeout=10)
    finally:
        for process in remote.values():
            if process.poll() is None:
                process.kill()
            process.wait()
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
    said, stdout = "".join(err), "".join(printed)
    assert f"swarmrt launch {GOSSIP}: 4 robots (2-3 remote)" in stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["live_remote_robots"] == [2, 3] and summary["live_robots_reported"] == robots
    assert list(summary["live_remote_lost"]) == ["3"] and 1.0 < summary["live_remote_lost"]["3"] < 5.0
    assert summary["live_robots_exited"] == {}  # that is for the processes the launcher started
    assert "remote robots went away before the run ended: robot 3" in said
    assert summary["live_robots_twice"] == [1]
    assert "two processes run as robot 1: robot 1 runs here, and a process elsewhere runs as it too (the remote ones are 2-3)" in said
    with open(out / "metrics.csv") as handle:
        known = {int(row["robot"]): int(row["value"]) for row in csv.DictReader(handle) if row["name"] == "known_keys"}
    # Gossip crossed both ways: the local robots learned the remote robots' keys, remote robot 2 the local ones',
    # and robot 2's last report (at the run's end) reached the launcher.
    assert known[0] == known[1] == known[2] == robots


def test_an_interrupted_launch_tells_its_remote_robot_to_stop():
    endpoint = _endpoint()
    command = [sys.executable, "-m", "swarmrt.cli", "launch", str(GOSSIP), "--robots", "2", "--duration", "60",
               "--listen", endpoint, "--swarm", "told", "--remote", "1"]
    launcher = subprocess.Popen(command, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    err: list[str] = []
    reader = _lines(launcher.stderr, err)
    robot = None
    try:
        assert wait_for(lambda: any("waiting for remote robot 1 (" in line for line in err), timeout=60), "".join(err)
        [hint] = [line.strip() for line in err if line.startswith("  swarmrt robot --id ID ")]
        robot = subprocess.Popen([*LIVE_CLI, "robot", "--id", "1", *shlex.split(hint)[4:]], stdout=subprocess.DEVNULL,
                                 stderr=subprocess.PIPE, text=True)
        assert wait_for(lambda: any(line.startswith("t=") for line in err), timeout=60), "".join(err)  # the run is on
        launcher.send_signal(signal.SIGINT)
        # Nothing but the launch's word reaches a process it did not start: without it, the robot ran its 60 s.
        _, robot_err = robot.communicate(timeout=30)
        assert robot.returncode == 0, robot_err
        assert "swarmrt robot 1: stopping, the launch said so (the launch was interrupted)" in robot_err
        launcher.wait(timeout=60)
        reader.join(timeout=10)
    finally:
        for process in (robot, launcher):
            if process is not None and process.poll() is None:
                process.kill()
                process.wait()
    assert not any("still up elsewhere" in line for line in err), "".join(err)


def test_once_started_a_process_obeys_only_its_own_launchs_stop(capsys):
    # Two launches on one hub (one joined the other's, before it could know): neither stops the other's processes.
    from types import SimpleNamespace

    from swarmrt.drivers.live.process import StopWhenTold

    class _Session:
        def declare_subscriber(self, key, callback):
            self.key, self.deliver = key, callback
            return SimpleNamespace(undeclare=lambda: None)

    def said(told: dict) -> SimpleNamespace:
        return SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: wire.encode_map(told)))

    session, stop = _Session(), threading.Event()
    told = StopWhenTold(session, Keys("two"), stop, "swarmrt robot 1")
    assert session.key == Keys("two").stop
    told.follow({"epoch": 0.0, "launch": "mine"})
    session.deliver(said({"why": "the launch was interrupted", "launch": "another"}))
    assert not stop.is_set()
    session.deliver(said({"why": "the launch was interrupted", "launch": "mine"}))
    assert stop.is_set()
    assert capsys.readouterr().err == "swarmrt robot 1: stopping, the launch said so (the launch was interrupted)\n"
    # Before its start it cannot tell its launch: any launch's stop ends its wait (and a process given --start obeys any).
    session, stop = _Session(), threading.Event()
    StopWhenTold(session, Keys("two"), stop, None)
    session.deliver(said({"why": "the launch gave up", "launch": "another"}))
    assert stop.is_set() and capsys.readouterr().err == ""


def test_a_remote_robot_behind_a_lab_router_takes_the_launch_s_start_through_it():
    from swarmrt.drivers.live.session import open_router

    hub, lab = _endpoint(), _endpoint()
    said = io.StringIO()
    launch = Launch(GOSSIP, validate({"run": {"robots": 2, "duration": 3.0}}), endpoint=hub, status_to=said, remote=[1],
                    remote_timeout=60)
    summary: dict = {}
    thread = threading.Thread(target=lambda: summary.update(launch.run()))
    thread.start()
    robot = None
    try:
        assert wait_for(lambda: "waiting for remote robot 1 (" in said.getvalue() or not thread.is_alive(), timeout=60)
        with open_router([lab], [hub]):  # the lab machine's router, peered with the hub's (docs/hub.md)
            robot = subprocess.Popen([*LIVE_CLI, "robot", "--id", "1", str(GOSSIP), "--hub", lab, "--set", "run.robots=2"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            thread.join(90)
            assert robot.wait(timeout=20) == 0
    finally:
        thread.join(90)
        if robot is not None and robot.poll() is None:
            robot.kill()
            robot.wait()
    assert summary["live_robots_reported"] == 2 and summary["live_remote_lost"] == {}, said.getvalue()
    final = {robot: value for _t, robot, name, value in launch.recorder.rows if name == "known_keys"}
    assert final == {0: 2, 1: 2}


def test_a_remote_robot_that_never_comes_ends_the_launch_with_the_command_to_start_it():
    config = validate({"run": {"robots": 2, "duration": 2.0}})
    said = io.StringIO()
    launch = Launch(GOSSIP, config, endpoint=_endpoint(), status_to=said, remote=[1], remote_args=["--config", "lab.toml"],
                    remote_timeout=2.0)
    with pytest.raises(LaunchError, match=r"remote robot 1 did not come within 2 s \(--remote-timeout\): start it on its "
                                          r"machine with `swarmrt robot --id 1 gossip --hub tcp/127\.0\.0\.1:\d+ --config lab\.toml`"):
        launch.run()
    assert all(child.process.poll() is not None for child in launch.children)  # the processes it started are stopped
    assert [child.robot for child in launch.children if child.role == "robot"] == [0]
    assert "waiting for remote robot 1 (" in said.getvalue()
    assert "is loopback: only this machine (or an SSH tunnel to it) reaches the hub" in said.getvalue()


def test_a_launch_that_gives_up_on_a_remote_robot_tells_it_to_stop_and_names_those_still_up(monkeypatch):
    from swarmrt.drivers.live import launcher as launcher_module

    monkeypatch.setattr(launcher_module, "GRACE", 0.5)
    said = io.StringIO()
    launch = Launch(GOSSIP, validate({"run": {"robots": 3, "duration": 2.0}}), endpoint=_endpoint(), status_to=said,
                    remote=[1, 2], remote_timeout=1.0)
    # Robot 2 came (its token is seen when the launch gives up on robot 1) and stays, deaf to the launch's stop.
    monkeypatch.setattr(launch, "_wait_until_alive", lambda: (launch._observed.alive.add("2"), Launch._wait_until_alive(launch)))
    told: list[dict] = []
    listen = launch._listen

    def listening(session) -> None:
        session.declare_subscriber(launch.keys.stop, lambda sample: told.append(wire.decode_map(sample.payload.to_bytes())))
        listen(session)

    monkeypatch.setattr(launch, "_listen", listening)
    with pytest.raises(LaunchError, match="remote robot 1 did not come within 1 s"):
        launch.run()
    assert wait_for(lambda: told, timeout=10)
    assert told[0]["why"].startswith("the launch gave up: remote robot 1 did not come within 1 s")
    assert told[0]["launch"] == launch.launch_id
    assert ("swarmrt launch: still up elsewhere after being told to stop, waiting for a start that will not come: remote robot 2 "
            in said.getvalue())


def test_a_secure_launch_keeps_no_credentials_of_its_remote_robots_and_tells_them_to_bring_theirs(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("robot0:p0\nrobot1:p1\nrobot2:p2\nworld:pw\nobserver:po\n")
    launch = Launch(GOSSIP, validate({"run": {"robots": 3}}), endpoint=_endpoint(), status_to=None, secure=users, remote=[2])
    assert "robot1" in launch._auth_files and "robot2" not in launch._auth_files
    assert "p2" not in "".join(path.read_text() for path in Path(launch._workdir.name).iterdir())
    assert launch.remote_command(2).endswith("--auth robot2.txt")
    # The hub logs a remote robot in from the users file: its user must be there, as a local one's.
    users.write_text("robot0:p0\nrobot1:p1\nworld:pw\nobserver:po\n")
    with pytest.raises(ValueError, match="needs users robot2"):
        Launch(GOSSIP, validate({"run": {"robots": 3}}), endpoint=_endpoint(), status_to=None, secure=users, remote=[2])


def test_a_secure_launch_of_fewer_robots_than_its_key_directory_gives_its_hub_only_their_users(tmp_path):
    from swarmrt.drivers.live.security import hub_security
    from swarmrt.keys.users import read_dictionary

    users = tmp_path / "users.txt"  # `swarmrt keys init --robots 4`, a launch of 2 (the hub refuses robot2, robot3: no role)
    users.write_text("robot0:p0\nrobot1:p1\nrobot2:p2\nrobot3:p3\nworld:pw\nobserver:po\n")
    with pytest.raises(ValueError, match="user 'robot2' has no role in a swarm of 2 robots"):
        hub_security(users, "default", 2)
    launch = Launch(GOSSIP, validate({"run": {"robots": 2}}), endpoint=_endpoint(), status_to=None, secure=users, remote=[1])
    hub = launch.command("hub")
    given = Path(hub[hub.index("--secure") + 1])
    assert read_dictionary(given) == {"robot0": "p0", "robot1": "p1", "world": "pw", "observer": "po"}
    assert given.stat().st_mode & 0o077 == 0
    hub_security(given, "default", 2)  # the hub takes it
    launch._workdir.cleanup()


def test_a_remote_robot_gone_before_its_first_report_is_said_to_have_refused_the_run(tmp_path):
    said = io.StringIO()
    launch = Launch(GOSSIP, validate({"run": {"robots": 3, "duration": 5.0}}), endpoint=_endpoint(), status_to=said, remote=[1, 2],
                    remote_args=["--set", "run.robots=3"])
    launch.epoch = time.time()
    launch._observed.alive = {"0", "1", "2"}
    launch._observed.status = {"1": {"steps": 4}}  # robot 2 never reported: it stopped at the start (check_same_run)
    launch._check_remote()
    launch._observed.alive = {"0"}
    launch._check_remote()
    launch._workdir.cleanup()
    [one, two] = said.getvalue().splitlines()
    assert "robot 1: remote robot gone (its liveliness token went away" in one
    assert ("robot 2: remote robot gone (before its first report: most likely it refused the run, started with another --config, "
            "--set or script than the launch's, or on a clock off the launch's (its error there says which); start it again with `swarmrt robot --id 2 gossip") in two
    assert sorted(launch.lost_remote) == [1, 2]


class _Bus:
    """The launcher's side of a session, without a hub: the callbacks it declares, by key."""

    def __init__(self) -> None:
        self.callbacks: dict[str, object] = {}

    def liveliness(self):
        return self

    def declare_subscriber(self, key, callback, **_):
        self.callbacks[str(key)] = callback

    def declare_queryable(self, key, callback):
        self.callbacks[str(key)] = callback

    def report(self, keys: Keys, robot: int, status: dict) -> None:
        payload = wire.encode_report(wire.Report([], status))
        sample = type("Sample", (), {"key_expr": keys.of("log", robot), "payload": type("P", (), {"to_bytes": lambda self: payload})()})
        self.callbacks[keys.of("log")](sample)


def test_a_remote_robot_restarted_by_hand_counts_the_steps_of_both_its_processes():
    launch = Launch(GOSSIP, validate({"run": {"robots": 2, "duration": 4.0}}), endpoint=_endpoint(), status_to=None, remote=[1])
    bus = _Bus()
    launch._listen(bus)
    bus.report(launch.keys, 0, {"steps": 40, "session": "a"})
    bus.report(launch.keys, 1, {"steps": 15, "session": "b"})  # killed 1.5 s into the run, its last report
    last, status = launch._observed.sessions[1]["b"]
    launch._observed.sessions[1]["b"] = (last - 2.0, status)  # ... 2 s before the next process reported
    bus.report(launch.keys, 1, {"steps": 20, "session": "c"})  # started again by hand 2 s later: 20 steps to the end
    launch.ran_for = 4.0
    launch._workdir.cleanup()
    summary = launch.summary()
    assert summary["live_robot_steps"] == 75 and summary["live_robots_reported"] == 2 and summary["live_robots_twice"] == []


def test_keys_rotate_prints_the_launch_on_the_hub_s_name(tmp_path, capsys):
    from swarmrt.cli import main
    from swarmrt.keys import lab

    keys = lab.init(tmp_path / "lab-keys", robots=2)
    assert main(["keys", "rotate", str(keys.root), "hub", "--san", "localhost"]) == 0
    assert f"--remote IDS --listen tls/localhost:7447 --secure {keys.users}" in capsys.readouterr().out
    assert main(["keys", "rotate", str(keys.root), "robot1"]) == 0  # the hub's certificate as it is
    printed = capsys.readouterr().out
    assert "--listen tls/localhost:7447" in printed and "HUB" not in printed


def test_remote_robots_and_a_robots_file_do_not_mix():
    from swarmrt.drivers.live.robots_file import RobotsFile

    with pytest.raises(ValueError, match="a mixed launch"):
        Launch(GOSSIP, validate({}), status_to=None, robots_file=RobotsFile.model_construct(), remote=[0])


@pytest.mark.parametrize("mutual", [False, True], ids=["tls", "mtls"])
def test_a_secure_launch_takes_its_remote_robot_over_tls_and_its_own_processes_on_loopback(tmp_path, mutual):
    from swarmrt.keys import lab

    keys = lab.init(tmp_path / "lab-keys", robots=3)  # names the hub 127.0.0.1 and localhost
    endpoint, out = f"tls/127.0.0.1:{free_loopback_port()}", tmp_path / "out"
    # The launch as `swarmrt keys init` prints it, on a free port (and without --mtls for plain TLS).
    manifest = lab.manifest(keys, hub_host="127.0.0.1").replace("\\\n", "")
    [printed_launch] = [line for line in manifest.splitlines() if line.strip().startswith("swarmrt launch SCRIPT ")]
    given = [arg for arg in shlex.split(printed_launch.replace("tls/127.0.0.1:7447", endpoint)) if mutual or arg != "--mtls"]
    assert ("--mtls" in given) == mutual and given[:3] == ["swarmrt", "launch", "SCRIPT"] and "IDS" in given
    command = [sys.executable, "-m", "swarmrt.cli", "launch", str(GOSSIP), *("2" if arg == "IDS" else arg for arg in given[3:]),
               "--duration", "3", "--set", "world.layout=\"explicit\"", "--set", "world.positions=[[0.0, 0.0], [0.3, 0.0], [0.6, 0.0]]",
               "--out", str(out)]
    launcher = subprocess.Popen(command, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err: list[str] = []
    printed: list[str] = []
    readers = [_lines(launcher.stderr, err), _lines(launcher.stdout, printed)]
    remote = None
    try:
        assert wait_for(lambda: any("waiting for remote robot 2 (" in line for line in err), timeout=60), "".join(err)
        [hint] = [line.strip() for line in err if line.startswith("  swarmrt robot --id ID ")]
        client = "--tls-cert robotID/client.crt --tls-key robotID/client.key"
        assert f"--hub {endpoint} " in hint and "--auth robotID/auth.txt --tls-ca robotID/ca.crt" in hint
        assert (client in hint) == mutual, hint
        # Run from the key directory: the command names robot2/, as `swarmrt keys init` wrote it.
        remote = _remote_robot(hint, 2, keys.root)
        assert launcher.wait(timeout=60) == 0, "".join(err)
        assert remote.wait(timeout=20) == 0  # it took the launch's start and duration over TLS
        for reader in readers:
            reader.join(timeout=10)
    finally:
        if remote is not None and remote.poll() is None:
            remote.kill()
            remote.wait()
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
    assert f"swarmrt launch {GOSSIP}: 3 robots (2 remote)" in "".join(printed)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["live_remote_robots"] == [2] and summary["live_robots_reported"] == 3 and summary["live_remote_lost"] == {}
    with open(out / "metrics.csv") as handle:
        known = {int(row["robot"]): int(row["value"]) for row in csv.DictReader(handle) if row["name"] == "known_keys"}
    assert known == {0: 3, 1: 3, 2: 3}  # gossip crossed both ways between the loopback robots and the TLS one


@pytest.mark.parametrize("mutual", [False, True], ids=["tls", "mtls"])
def test_a_tls_launch_s_own_processes_reach_the_hub_on_loopback_or_with_their_certificates(tmp_path, mutual):
    import tomllib

    from swarmrt.drivers.live.session import Tls
    from swarmrt.keys import lab

    keys = lab.init(tmp_path / "lab-keys", robots=3)
    endpoint = f"tls/127.0.0.1:{free_loopback_port()}"
    tls = Tls(keys.hub / "ca.crt", keys.hub / "hub.crt", keys.hub / "hub.key", mutual=mutual)
    launch = Launch(GOSSIP, validate({"run": {"robots": 3}}), endpoint=endpoint, status_to=None, secure=keys.users, remote=[2], tls=tls)
    listen = tomllib.loads(launch._hub_file.read_text())["hub"]["listen"]
    hub = launch.command("hub")
    assert hub[hub.index("--tls-cert") + 1] == str(keys.hub / "hub.crt") and ("--mtls" in hub) == mutual
    robot = launch.command("robot", 0)
    if mutual:  # every link shows a certificate: no plain port, each process its own user's
        assert listen == [endpoint] and launch.local_endpoint == endpoint
        assert robot[robot.index("--tls-cert") + 1] == str((keys.role("robot0") / "client.crt").resolve())
        assert launch._client_tls["observer"].cert == (keys.role("observer") / "client.crt").resolve()
    else:
        assert listen == [endpoint, launch.local_endpoint] and launch.local_endpoint.startswith("tcp/127.0.0.1:")
        assert "--tls-ca" not in robot and "--tls-cert" not in robot
    assert robot[robot.index("--hub") + 1] == launch.local_endpoint
    assert launch.remote_command(2).startswith(f"swarmrt robot --id 2 gossip --hub {endpoint} ")


def test_a_robot_started_by_hand_with_another_config_or_script_is_refused_at_the_start(tmp_path):
    # The launch hands its config's values (all but run.duration, which the start carries) and its
    # script's SHA-256 with the start; a process started by hand compares its own before its first step.
    from live_harness import running_hub

    from swarmrt.config import first_difference, run_values
    from swarmrt.drivers.live.process import check_same_run
    from swarmrt.runtime import Script

    launch_config = validate({"run": {"robots": 2, "duration": 3.0, "seed": 4}, "params": {"gain": 0.5}})
    assert first_difference(run_values(launch_config), run_values(validate({"run": {"robots": 2, "duration": 60.0, "seed": 4},
                                                                             "params": {"gain": 0.5}}))) is None
    assert first_difference(run_values(launch_config), run_values(validate({"run": {"robots": 2, "seed": 4},
                                                                             "params": {"gain": 1}}))) == "params.gain"
    edited = tmp_path / "gossip.py"
    edited.write_text(GOSSIP.read_text() + "\n# edited\n")
    start = {"epoch": 0.0, "duration": 3.0, "config": run_values(launch_config), "script": Script.load(GOSSIP).sha256}
    check_same_run(start, "robot 1", launch_config, Script.load(GOSSIP).sha256)
    check_same_run({"epoch": 0.0, "duration": 3.0}, "robot 1", validate({}), "anything")  # --start now: nothing to compare
    with pytest.raises(ConfigError, match="robot 1: its script is not the launch's"):
        check_same_run(start, "robot 1", launch_config, Script.load(edited).sha256)

    with running_hub("handmade", robots=2) as (endpoint, _hub), open_client(endpoint) as launcher:
        epoch = time.time() + 1.0
        launcher.declare_queryable(Keys("handmade").start, lambda query: query.reply(
            Keys("handmade").start, wire.encode_map({**start, "epoch": epoch})))
        common = [*LIVE_CLI, "robot", "--id", "1", str(GOSSIP), "--hub", endpoint, "--swarm", "handmade",
                  "--set", "run.robots=2", "--set", "params.gain=0.5"]
        refused = subprocess.run([*common, "--set", "run.seed=5"], capture_output=True, text=True, timeout=60)
        assert refused.returncode == 2
        assert refused.stderr.strip().splitlines()[-1] == (
            "swarmrt: error: robot 1: its configuration is not the launch's: run.seed is 5 here, 4 in the launch; "
            "start it with the launch's --config file and --set options, as the command the launch printed")
        same = subprocess.run([*common, "--set", "run.seed=4"], capture_output=True, text=True, timeout=60)
        assert same.returncode == 0, same.stderr


def test_a_process_whose_clock_is_off_the_launchers_is_refused_at_the_start(tmp_path):
    # The launcher's reply says its clock; the process bounds the offset by when it asked and when it was answered.
    from live_harness import running_hub

    from swarmrt.drivers.live.process import check_same_run

    config = validate({"run": {"rate": 10.0}})  # tolerance: a tenth of 0.1 s
    for offset in [(-0.004, 0.003), (0.009, 0.4), (-0.4, -0.009), (-2.0, 2.0)]:  # within, or a reply too slow to tell
        check_same_run({"epoch": 0.0, "clock_offset": offset}, "robot 1", config)
    with pytest.raises(ConfigError, match=r"robot 1: this machine's clock is 12 ms behind the launch's \(more than 10 ms"):
        check_same_run({"epoch": 0.0, "clock_offset": (0.012, 0.013)}, "robot 1", config)
    with pytest.raises(ConfigError, match="robot 1: this machine's clock is 300 ms ahead of the launch's"):
        check_same_run({"epoch": 0.0, "clock_offset": (-0.31, -0.3)}, "robot 1", config)

    # A robot process on a clock half a second ahead: the launcher's queryable says its own time.
    ahead = tmp_path / "ahead"
    ahead.mkdir()
    (ahead / "sitecustomize.py").write_text("import time\n_time = time.time\ntime.time = lambda: _time() + 0.5\n")
    with running_hub("skewed", robots=2) as (endpoint, _hub), open_client(endpoint) as launcher:
        epoch = time.time() + 1.0
        launcher.declare_queryable(Keys("skewed").start, lambda query: query.reply(
            Keys("skewed").start, wire.encode_map({"epoch": epoch, "duration": 1.0, "now": time.time()})))
        command = [*LIVE_CLI, "robot", "--id", "1", str(GOSSIP), "--hub", endpoint, "--swarm", "skewed", "--set", "run.robots=2"]
        skewed = subprocess.run(command, capture_output=True, text=True, timeout=60,
                                env={**os.environ, "PYTHONPATH": os.pathsep.join([str(ahead), os.environ.get("PYTHONPATH", "")])})
        assert skewed.returncode == 2, skewed.stderr
        assert re.search(r"robot 1: this machine's clock is (4[5-9]\d|500) ms ahead of the launch's", skewed.stderr), skewed.stderr
        on_time = subprocess.run(command, capture_output=True, text=True, timeout=60)
        assert on_time.returncode == 0, on_time.stderr
