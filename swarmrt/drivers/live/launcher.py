"""`swarmrt launch`: hub, world and N robot processes on this machine, one live run, the files of `swarmrt sim`.

The launcher starts every process, waits until all robots and the world are
alive, then fixes the common start (`start` queryable: epoch and duration) so
every process steps on the same slots. It shows a status line, and at the end
of the duration (or on Ctrl-C, or when the hub or world dies) stops everything:
robots first, so their last reports arrive, then the world, then the hub. Each
child also gets SIGTERM from the kernel if the launcher itself dies, so no
process outlives a run.

A mixed launch (`robots_file`, `swarmrt launch --robots-file lab.toml`) runs the world
process for the simulated robots only (`--ids`), a mocap process for the real ones,
and a robot process per real robot with its body (`--body khepera:...`); the run
starts once every real robot's process is up (its telemetry flows) and motion capture
tracks it, else a LaunchError names the robot. The ground truth of any launch (true
lambda2, ..., the recording's poses) is the launcher's `Observer`, from every
`pose/<id>` (docs/lab-guide.md).

With a recording (`rrd` and/or viewer urls) the launcher starts one Rerun
collector on 127.0.0.1 that saves the .rrd, picks one recording id, and passes
`--rerun URL --recording-id ID` to the world and the robots: the launcher logs the
ground truth and swarm metrics (its observer), the hub's packet rates and robot
process exits, the world its own counters, each robot its own metrics and errors. The collector stops
after every child has exited (each flushes its recording at exit, SIGTERM
included), so the file is then complete.

A launch with remote robots (`remote`, `swarmrt launch --remote 7-9`) runs the hub, the
world (every body, the remote robots' too) and the other robots here, and waits for the
remote ones, started by hand elsewhere without `--start` (`remote_command`), until
`remote_timeout`; they take the common start from the `start` queryable as the others do.
The launcher did not start them, so it knows them only by their liveliness tokens: a
remote robot whose token goes away before the run's end is reported as gone
(`live_remote_lost`), and at the end the launcher waits for their last reports. A remote
robot cannot reach the recording's collector, so the launcher logs the metrics of its reports
into the recording for it.

A secure launch (`secure`) listens on plain loopback only, unless it is given the hub's TLS
files (`tls`, `swarmrt launch --secure USERS --listen tls/ADDR:PORT --tls-ca ... --tls-cert ...
--tls-key ...`): then the hub listens on that tls/ endpoint for the processes of other
machines (the remote robots) and, beside it, on a plain loopback port of its own for the
launch's processes and the launcher (a secure hub takes plain links on loopback only). With
mutual TLS (`tls.mutual`) every link must show a certificate, so there is no plain port: the
launch's processes dial the tls/ endpoint too, each with its role's certificate from the key
directory `swarmrt keys init` wrote (`remote.mtls_files`).
"""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Collection, Mapping, Sequence, TextIO

import tomli_w
import zenoh

from swarmrt.bodies.base import LINK_COUNTERS
from swarmrt.bundled import SCRIPTS
from swarmrt.config import Config, ConfigError, LinkConfig, run_values
from swarmrt.drivers.live import wire
from swarmrt.drivers.live.forkserver import ForkedProcess, ForkServer
from swarmrt.drivers.live.hub import COUNTER_NAMES
from swarmrt.drivers.live.mocap_process import MOCAP
from swarmrt.drivers.live.observer import Observer
from swarmrt.drivers.live.process import LAUNCHER_PID_ENV
from swarmrt.drivers.live.remote import check_listen, id_ranges, mtls_files, remote_said, tls_args
from swarmrt.drivers.live.security import is_loopback, launch_credentials, robot_of_user
from swarmrt.drivers.live.session import (DEFAULT_ENDPOINT, DEFAULT_SWARM, HUB, Keys, Tls, endpoint_taken, free_loopback_port,
                                          open_client, robot_id_of)
from swarmrt.drivers.live.robots_file import RobotsFile
from swarmrt.drivers.live.world_process import WORLD
from swarmrt.recorder import SCRIPT_ERROR, Packets, Recorder, Sink, run_summary
from swarmrt.runtime import Script
from swarmrt.viz.processes import Collector, rerun_environment

# Start-up budget: every process imports numpy and zenoh (~0.3 s of CPU each) on a small machine.
STARTUP_BASE = 20.0
STARTUP_PER_ROBOT = 1.0
# s motion capture has, once every process is up, to see each real robot (Motive streams at 100+ Hz)
TRACK_TIMEOUT = 10.0
# Processes that outlive their end by this much are terminated, then killed.
GRACE = 3.0
# The first step comes this long after every process is known to be up.
START_MARGIN = 0.5
STATUS_PERIOD = 0.5
STATUS_FILE_PERIOD = 5.0  # s between two status lines into a file or pipe when nothing changed
# Two processes whose reports as one robot come this close (s; each reports every 0.5 s) run at once: an id
# started twice (a restarted process reports only after it has started up, over a second after the last one's end).
TWICE_WINDOW = 1.0
# Hub counters the launcher logs as packet rates (per second) into the recording. Dropped are
# the deliveries the radio lost, as in the lockstep: a pair out of range was never a delivery.
_PACKET_RATES = {
    "packets/delivered_per_s": ("delivered",),
    "packets/dropped_per_s": ("dropped_loss",),
    "packets/rejected_per_s": ("malformed", "oversized", "spoofed", "unknown_robot"),
}


def packet_rates(counter_rates: Mapping[str, float]) -> dict[str, float]:
    """The swarm's packet-rate metrics from the hub's counters' rates (per second)."""
    return {path: sum(counter_rates.get(name, 0.0) for name in names) for path, names in _PACKET_RATES.items()}


# Processes on the bus that are not robots.
_SERVICES = {WORLD, MOCAP, HUB}


class LaunchError(RuntimeError):
    """The run could not go on (a process missing at start, the hub or world died)."""


def write_toml(path: Path, tree: dict[str, Any]) -> Path:
    """Write `tree` as TOML (None values left out: TOML has no null) so a child process reads exactly this configuration."""
    path.write_text(tomli_w.dumps(_without_none(tree)))
    return path


def _without_none(value: Any) -> Any:
    if isinstance(value, dict):
        return {key: _without_none(item) for key, item in value.items() if item is not None}
    if isinstance(value, list):
        return [_without_none(item) for item in value]
    return value


@dataclass
class _Child:
    role: str
    process: subprocess.Popen | ForkedProcess
    robot: int | None = None
    reported_exit: bool = False


@dataclass
class _Observed:
    """What the launcher hears on the bus; written by Zenoh callbacks, read by the main loop."""

    alive: set[str] = field(default_factory=set)
    status: dict[str, dict[str, Any]] = field(default_factory=dict)
    rows: list[tuple[float, int | None, dict[str, Any]]] = field(default_factory=list)
    counters: dict[str, int] = field(default_factory=dict)
    counters_time: float = 0.0
    counters_stamp: float = 0.0  # wall time the last counters arrived
    rates: dict[str, float] = field(default_factory=dict)  # per second, between the hub's last two counter messages
    malformed: int = 0
    # robot -> {its reporting sessions: (monotonic time, status) of their last report}: a robot process restarted by
    # hand (or one id run twice) counts every process's steps
    sessions: dict[int, dict[str, tuple[float, dict[str, Any]]]] = field(default_factory=dict)
    twice: set[int] = field(default_factory=set)  # robots two processes reported as at once
    lock: threading.Lock = field(default_factory=threading.Lock)


class _Shared:
    """A sink two threads log into (the observer's and the launcher's main loop)."""

    def __init__(self, sink: Sink) -> None:
        self._sink, self._lock = sink, threading.Lock()

    def frame(self, frame: Any) -> None:
        with self._lock:
            self._sink.frame(frame)

    def metrics(self, time_: float, robot: int | None, values: Any) -> None:
        with self._lock:
            self._sink.metrics(time_, robot, values)

    def event(self, time_: float, robot: int | None, text: str) -> None:
        with self._lock:
            self._sink.event(time_, robot, text)

    def close(self) -> None:
        with self._lock:
            self._sink.close()


class Launch:
    """One live run of `script` with `config`; `run()` returns the summary."""

    def __init__(
        self,
        script: str | Path,
        config: Config,
        *,
        hub_link: LinkConfig | None = None,
        endpoint: str = DEFAULT_ENDPOINT,
        swarm: str = DEFAULT_SWARM,
        status_to: TextIO | None = sys.stderr,
        command_timeout: float = 0.5,
        rrd: str | Path | None = None,
        viewer_urls: Sequence[str] = (),
        secure: str | Path | None = None,
        fork: bool = True,
        robots_file: RobotsFile | None = None,
        remote: Collection[int] = (),
        remote_args: Sequence[str] = (),
        remote_timeout: float | None = None,
        tls: Tls | None = None,
    ) -> None:
        """`hub_link` replaces `config.link` for the hub's radio (a profile from hub/); default the run's own.

        `rrd` saves the run's Rerun recording there; `viewer_urls` are gRPC servers
        (viewers) every process also logs to. `secure` (a usrpwd dictionary) runs the hub with
        authentication and access control, and every process logs in as its role's user
        (`security.launch_credentials`); raises ValueError when the dictionary lacks one.
        `fork` starts the hub, world and robot processes as forks of one preloaded
        template (`forkserver`), not each as a new interpreter.
        `robots_file` makes a mixed launch: it sets the robot count, which robots are real (a robot
        process with its own body each, poses from a mocap process) and which are simulated (in one
        world process, of the file's world kind, which must be `config.world.kind`).
        `remote` are robot ids this launch does not start: each is started by hand on another machine
        (`remote_command`, which ends with `remote_args`: the run's configuration as the user gave it)
        and is waited for up to `remote_timeout` s (None: until the launch is stopped); the world still simulates its body.
        `tls` (with `secure` and a tls/ `endpoint`) are the hub's TLS files (`remote.check_listen`): the hub listens on `endpoint`
        for processes of other machines and, unless `tls.mutual`, on a plain loopback port for those of this launch.
        Raises ValueError, naming the option as `swarmrt launch` takes it, for a wrong `endpoint`, `tls` or `secure`.
        """
        if remote and robots_file is not None:
            raise ValueError("a mixed launch (a robots file) runs every robot of its file on this machine")
        if not set(remote) <= set(range(config.run.robots)):
            raise ValueError(f"remote robots {id_ranges(set(remote) - set(range(config.run.robots)))} are not among "
                             f"the ids 0-{config.run.robots - 1}")
        check_listen(endpoint, secure is not None, tls)
        if robots_file is not None:
            robots_file.check_world_kind(config.world.kind)
            config = config.model_copy(update={"run": config.run.model_copy(update={"robots": len(robots_file.robots)})})
        self.robots_file = robots_file
        self.simulated = list(range(config.run.robots)) if robots_file is None else robots_file.simulated
        self.real = {} if robots_file is None else robots_file.real
        self.remote = sorted(remote)
        self.local = [robot for robot in range(config.run.robots) if robot not in self.remote]  # the robot processes started here
        self.remote_args = list(remote_args)
        self.remote_timeout = remote_timeout
        self.lost_remote: dict[int, float] = {}  # remote robot -> run time its token first went away before the end
        self._remote_gone: set[int] = set()  # remote robots whose token was gone at the last look
        self._said_twice: set[int] = set()
        self.script = Path(script)
        self._script_sha256 = Script.load(self.script).sha256  # handed with the start: robots started by hand compare theirs
        self.launch_id = uuid.uuid4().hex  # in the start and the stop: a process obeys only its own launch's stop
        self.config = config
        self.hub_link = hub_link or config.link
        self.endpoint = endpoint
        self.keys = Keys(swarm)
        self.status_to = status_to
        self.command_timeout = command_timeout
        self.recorder = Recorder(events_to=status_to)
        self.children: list[_Child] = []
        self.epoch: float | None = None
        self.interrupted = False
        self.ran_for = 0.0  # s of the run's time that passed before it ended (its duration, unless interrupted)
        self.exited_robots: dict[int, int] = {}  # robot -> exit status of a robot process that ended before the run
        self.startup_time = 0.0
        self.wall_time = 0.0
        self._observed = _Observed()
        self._status_news: object = None
        self._status_written = -STATUS_FILE_PERIOD
        self.observer = Observer(config, self.keys)
        self._tracked = set(self.real)  # real robots motion capture tracked at the last look
        self._body_faults: dict[int, str | None] = {}  # each robot's body fault at the last look
        self.faulted_robots: set[int] = set()  # robots whose body reported a fault during the run
        self._stream_stopped = False
        self.rrd = None if rrd is None else Path(rrd)
        self.viewer_urls = list(viewer_urls)
        self.recording_id = uuid.uuid4().hex if self.rrd is not None or self.viewer_urls else None
        self.collector: Collector | None = None
        self._recording_urls: list[str] = []
        self._rerun: Sink | None = None  # the launcher's own share of the recording
        self._workdir = tempfile.TemporaryDirectory(prefix="swarmrt-launch-")
        self.fork = fork
        self._forks: ForkServer | None = None
        self.tls = tls
        self.secure = None if secure is None else Path(secure).resolve()
        try:
            self._credentials = {} if self.secure is None else launch_credentials(
                self.secure, config.run.robots, ["observer", *(["world"] if self.simulated else []), *([MOCAP] if self.real else [])])
        except (OSError, ValueError) as error:
            raise ValueError(f"--secure: {error}") from None
        # Every robot's user must be in the dictionary (the hub logs the remote ones in), but only the
        # processes started here get a credentials file: a remote robot brings its own.
        remote_users = {f"robot{robot}" for robot in self.remote}
        own = {role: login for role, login in self._credentials.items() if role not in remote_users}
        self._auth_files = {role: self._write_auth(role, *login) for role, login in own.items()}
        self._hub_users = None if self.secure is None else self._users_for_hub(self.secure, config.run.robots)
        # Where this launch's processes and the launcher reach the hub: a plain loopback port beside the tls/ one, so they need
        # no certificate and their traffic no encryption (a secure hub takes plain links on loopback only), unless mutual TLS
        # wants a certificate on every link.
        mutual = tls is not None and tls.mutual
        self.local_endpoint = f"tcp/127.0.0.1:{free_loopback_port()}" if tls is not None and not mutual else endpoint
        self._client_tls = mtls_files(tls, {role: user for role, (user, _) in own.items()}) if mutual else {}
        self._run_file = write_toml(Path(self._workdir.name) / "run.toml", config.model_dump(mode="json"))
        self._mocap_file = None
        if robots_file is not None and robots_file.mocap is not None:
            self._mocap_file = write_toml(Path(self._workdir.name) / "mocap.toml", {"mocap": robots_file.mocap.model_dump(mode="json")})
        self._hub_file = write_toml(
            Path(self._workdir.name) / "hub.toml",
            {
                "hub": {"swarm": swarm, "listen": list(dict.fromkeys([endpoint, self.local_endpoint])), "robots": config.run.robots,
                        "seed": config.run.seed, "links_period": 1.0 / config.run.rate},
                "link": self.hub_link.model_dump(mode="json"),
            },
        )

    # -- processes ----------------------------------------------------------------------

    def _users_for_hub(self, users: Path, robots: int) -> Path:
        """The dictionary the hub takes: `users` without the robot users of ids this launch has not (robot7 in a launch of 4),
        which a secure hub refuses (a user with no role): the key directory of a whole lab (`swarmrt keys init --robots 10`)
        serves a launch of fewer robots. `users` itself when it has none."""
        lines = users.read_text().splitlines()

        def outside(line: str) -> bool:
            robot = robot_of_user(line.partition(":")[0].strip())
            return robot is not None and robot >= robots

        if not any(outside(line) for line in lines):
            return users
        path = Path(self._workdir.name) / "hub-users.txt"
        path.touch(mode=0o600)
        path.write_text("".join(f"{line}\n" for line in lines if not outside(line)))
        return path

    def _write_auth(self, role: str, user: str, password: str) -> Path:
        path = Path(self._workdir.name) / f"auth-{role}.txt"
        path.touch(mode=0o600)
        path.write_text(f"{user}:{password}\n")
        return path

    def command(self, role: str, robot: int | None = None) -> list[str]:
        """The command line of one child (also what a user runs by hand to add or restart a process)."""
        base = [sys.executable, "-m", "swarmrt.drivers.live.cli"]
        if role == "hub":
            return base + ["hub", "--config", str(self._hub_file), *(["--secure", str(self._hub_users)] if self._hub_users else []),
                           *(tls_args(self.tls) if self.tls else []), *(["--mtls"] if self.tls and self.tls.mutual else [])]
        if role == MOCAP:
            return base + [MOCAP, "--config", str(self._mocap_file), "--hub", self.local_endpoint, "--swarm", self.keys.swarm,
                           *self._login_args(MOCAP)]
        common = ["--hub", self.local_endpoint, "--swarm", self.keys.swarm, "--config", str(self._run_file)]
        if self._recording_urls:
            common += [*(arg for url in self._recording_urls for arg in ("--rerun", url)), "--recording-id", self.recording_id]
        common += self._login_args("world" if role == "world" else f"robot{robot}")
        if role == "world":
            ids = ["--ids", ",".join(map(str, self.simulated))] if self.robots_file is not None else []
            return base + ["world", *common, "--command-timeout", str(self.command_timeout), *ids]
        body = []
        if robot in self.real:
            assert self.robots_file is not None
            key = self.robots_file.key_file(robot)
            body = ["--body", str(self.real[robot]), *(["--body-key", str(key)] if key is not None else [])]
        return base + ["robot", "--id", str(robot), str(self.script), *common, *body]

    def _login_args(self, role: str) -> list[str]:
        """A child's --auth file and, with mutual TLS, its certificate (none without --secure)."""
        login = self._auth_files.get(role)
        files = self._client_tls.get(role)
        return [*(["--auth", str(login)] if login is not None else []), *(tls_args(files) if files is not None else [])]

    def remote_command(self, robot: int | str) -> str:
        """What to run on another machine for remote robot `robot` (a shell line; `robot` may be a placeholder)."""
        script = self.script.stem if self.script == SCRIPTS.folder / f"{self.script.stem}.py" else str(self.script)
        swarm = ["--swarm", self.keys.swarm] if self.keys.swarm != DEFAULT_SWARM else []
        if self.tls is not None:  # the files of its directory robot<r>/ from `swarmrt keys init`, copied to that machine
            folder = f"robot{robot}"
            login = ["--auth", f"{folder}/auth.txt", "--tls-ca", f"{folder}/ca.crt",
                     *(["--tls-cert", f"{folder}/client.crt", "--tls-key", f"{folder}/client.key"] if self.tls.mutual else [])]
        else:
            login = ["--auth", f"robot{robot}.txt"] if self.secure else []  # its own `robot<r>:password` line of the users file
        return shlex.join(["swarmrt", "robot", "--id", str(robot), script, "--hub", self.endpoint, *swarm, *self.remote_args, *login])

    def spawn(self, role: str, robot: int | None = None) -> _Child:
        env = rerun_environment() | {LAUNCHER_PID_ENV: str(os.getpid())}
        command = self.command(role, robot)
        if self._forks is not None:
            process = self._forks.fork(command[3:], env)  # the arguments after `python -m swarmrt.drivers.live.cli`
        else:
            # New session: a Ctrl-C reaches the launcher only, which then stops children in order.
            process = subprocess.Popen(command, env=env, start_new_session=True,
                                       stdout=sys.stderr if role == "robot" else subprocess.DEVNULL)  # as the template's
        child = _Child(role, process, robot)
        self.children.append(child)
        return child

    # -- run ----------------------------------------------------------------------------

    def run(self) -> dict[str, Any]:
        started = time.monotonic()
        try:
            # Else this launch's processes could join the hub already there before its own hub gives up on the port.
            if endpoint_taken(self.endpoint):
                raise ConfigError(f"--listen {self.endpoint}: another program listens there (another hub or launch?): stop it, "
                                  f"or give this launch a free port, e.g. --listen tcp/127.0.0.1:{free_loopback_port()}")
            self._open_recording()
            if self.fork:
                env = rerun_environment() | {LAUNCHER_PID_ENV: str(os.getpid())}
                self._forks = ForkServer(self.script, env, preload_rerun=bool(self._recording_urls))
            self.spawn("hub")
            # Waiting for the hub ends if it exits (a port in use): its error is above, the reason here.
            with open_client(self.local_endpoint, self._credentials.get("observer"), self._client_tls.get("observer"),
                             check=lambda: self._check_children(starting=True)) as session:
                try:
                    self._run_with(session, started)
                except LaunchError as error:
                    self._stop_remote(session, f"the launch gave up: {error}")
                    raise
        finally:
            self._stop_children(("robot", "world", MOCAP, "hub"), wait=GRACE)
            if self._forks is not None:
                self._forks.close()
            self._close_recording()
            self.wall_time = time.monotonic() - started
            self._workdir.cleanup()
        self._record()
        return self.summary()

    def _run_with(self, session: zenoh.Session, started: float) -> None:
        """The run, from the launcher's session to the hub: its processes up, its duration, its processes stopped."""
        self._listen(session)
        self.observer.listen(session)
        if self.simulated:
            self.spawn("world")
        if self.real:
            self.spawn(MOCAP)
        for robot in self.local:
            self.spawn("robot", robot)
        self._say_how_to_start_remote()
        observing = threading.Event()
        try:
            self._wait_until_alive()
            self._wait_until_tracked()
            self.startup_time = time.monotonic() - started
            self.epoch = time.time() + START_MARGIN
            observer = threading.Thread(target=self.observer.run, args=(self.epoch, self.config.run.duration, observing))
            observer.start()
            try:
                self._watch(self.epoch + self.config.run.duration)
                observer.join(GRACE)  # a late observer finishes the run's last slots
            finally:
                observing.set()
                observer.join()
        except KeyboardInterrupt:
            self.interrupted = True  # Ctrl-C ends the run like its duration does, summary included
            self._status(None)
        if self.epoch is not None:
            self.ran_for = min(self.config.run.duration, max(0.0, time.time() - self.epoch))
        # Robots first: a real robot's process stops its robot as it exits.
        self._stop_children(("robot",), wait=GRACE, let_finish=not self.interrupted)
        if self.interrupted:
            self._stop_remote(session, "the launch was interrupted")
        else:
            self._wait_for_remote_end()
        self._stop_children(("world", MOCAP), wait=GRACE)
        self._stop_children(("hub",), wait=GRACE)
        time.sleep(0.2)  # the hub's final counters are on their way to this session

    def _open_recording(self) -> None:
        """The collector (with `rrd`) and the launcher's own sink; the children get their urls in `command`."""
        if self.recording_id is None:
            return
        from swarmrt.viz.blueprint import script_metric_names
        from swarmrt.viz.rerun_sink import RerunSink, open_recording  # rerun: ~1 s to import, only when recording

        urls = list(self.viewer_urls)
        if self.rrd is not None:
            self.collector = Collector(self.rrd)
            urls.insert(0, self.collector.url)
        self._recording_urls = urls
        # The launcher observes the ground truth (observer.py), so its share holds the scene and the blueprint.
        recording = open_recording(self.recording_id, grpc_urls=self._recording_urls, clock="wall", send_blueprint=True,
                                   robot_metrics=script_metric_names(self.script.read_text()))  # the panels its robots fill
        self._rerun = _Shared(RerunSink(recording, self.config, clock="wall", scene=True))
        self.observer.sink = self._rerun  # the observer logs from its own thread

    def _close_recording(self) -> None:
        """Flush the launcher's sink, then stop the collector: every child has exited, so the file is complete."""
        if self._rerun is not None:
            self._rerun.close()
        if self.collector is not None:
            self.collector.close()

    def _listen(self, session: zenoh.Session) -> None:
        observed = self._observed
        remote = frozenset(self.remote)

        def on_alive(sample: zenoh.Sample) -> None:
            with observed.lock:
                who = Keys.last(sample.key_expr)
                (observed.alive.add if sample.kind == zenoh.SampleKind.PUT else observed.alive.discard)(who)

        def on_report(sample: zenoh.Sample) -> None:
            who = Keys.last(sample.key_expr)
            try:
                report = wire.decode_report(sample.payload.to_bytes())
            except wire.BadPayload:
                observed.malformed += 1
                return
            robot = robot_id_of(sample.key_expr)
            now = time.monotonic()
            with observed.lock:
                if robot is not None:
                    session = str(report.status.get("session"))
                    reported = observed.sessions.setdefault(robot, {})
                    if any(other != session and now - last < TWICE_WINDOW for other, (last, _) in reported.items()):
                        observed.twice.add(robot)
                    reported[session] = (now, report.status)
                failed_before = (observed.status.get(who) or {}).get("failure")
                observed.status[who] = report.status
                observed.rows.extend((t, robot, values) for t, values in report.rows)
            # A remote robot cannot reach the recording's collector (on 127.0.0.1 here): the launcher logs its
            # script's metrics and its script error for it, on its paths and slot times (epoch + run time), as a
            # local robot's own sink does.
            if robot in remote and self._rerun is not None and self.epoch is not None:
                for t, values in report.rows:
                    self._rerun.metrics(self.epoch + t, robot, values)
                failure = report.status.get("failure")
                if failure and not failed_before:
                    self._rerun.event(self.epoch + report.status.get("failure_time", 0.0), robot, f"{SCRIPT_ERROR}\n{failure}")

        def on_counters(sample: zenoh.Sample) -> None:
            try:
                counters = wire.decode_map(sample.payload.to_bytes())
            except wire.BadPayload:
                observed.malformed += 1
                return
            now = time.monotonic()
            if observed.counters and now > observed.counters_time:
                elapsed = now - observed.counters_time
                observed.rates = {name: (counters.get(name, 0) - observed.counters.get(name, 0)) / elapsed for name in COUNTER_NAMES}
            observed.counters, observed.counters_time, observed.counters_stamp = counters, now, time.time()

        def on_start(query: zenoh.Query) -> None:
            if self.epoch is not None:
                query.reply(self.keys.start, wire.encode_map({"epoch": self.epoch, "duration": self.config.run.duration,
                                                              "config": run_values(self.config), "script": self._script_sha256,
                                                              "launch": self.launch_id, "now": time.time()}))

        # Entities live as long as the session (undeclared when it closes).
        session.liveliness().declare_subscriber(self.keys.of("alive"), on_alive, history=True)
        session.declare_subscriber(self.keys.of("log"), on_report)
        session.declare_subscriber(self.keys.counters, on_counters)
        session.declare_queryable(self.keys.start, on_start)

    def _wait_until_tracked(self) -> None:
        """Every real robot has a pose from motion capture, or a LaunchError names the first that has none."""
        deadline = time.monotonic() + TRACK_TIMEOUT
        while True:
            untracked = sorted(set(self.real) - set(self.observer.poses()))
            if not untracked:
                return
            self._check_children(starting=True)
            if time.monotonic() > deadline:
                robot = untracked[0]
                assert self.robots_file is not None
                raise LaunchError(f"robot {robot} ({self.real[robot]}) is not ready: motion capture does not track its "
                                  f"rigid body {self.robots_file.rigid_body(robot)!r}")
            time.sleep(0.05)

    def _wait_until_alive(self) -> None:
        """Every process of the launch is up, and every remote robot (its own deadline: started by hand)."""
        started = {str(i) for i in self.local} | ({WORLD} if self.simulated else set()) | ({MOCAP} if self.real else set())
        remote = {str(i) for i in self.remote}
        budget = STARTUP_BASE + STARTUP_PER_ROBOT * len(self.local)
        since = time.monotonic()
        next_status = 0.0
        while True:
            with self._observed.lock:
                missing, awaited = started - self._observed.alive, sorted(int(r) for r in remote - self._observed.alive)
            if not missing and not awaited:
                return
            self._check_children(starting=True)
            now = time.monotonic()
            if missing and now > since + budget:
                raise LaunchError(f"not up after {budget:.0f} s: {', '.join(sorted(missing))}")
            if awaited and self.remote_timeout is not None and now > since + self.remote_timeout:
                one = awaited[0] if len(awaited) == 1 else "ID"
                raise LaunchError(f"{remote_said(awaited)} did not come within {self.remote_timeout:g} s "
                                  f"(--remote-timeout): start {'it' if len(awaited) == 1 else 'each'} on its machine with "
                                  f"`{self.remote_command(one)}`")
            if now >= next_status:
                up = len(started) + len(remote) - len(missing) - len(awaited)
                waiting = f", waiting for {remote_said(awaited)} ({now - since:.0f} s)" if awaited else ""
                self._status(f"starting: {up}/{len(started) + len(remote)} processes up{waiting}", news=(up, tuple(awaited)))
                next_status = now + STATUS_PERIOD
            time.sleep(0.05)

    def _say_how_to_start_remote(self) -> None:
        """Once, before waiting: the command each remote robot is started with, and what stops it reaching the hub."""
        if not self.remote or self.status_to is None:
            return
        lines = [f"swarmrt launch: waiting for {remote_said(self.remote)}: start each on its machine with",
                 f"  {self.remote_command('ID')}",
                 "  (the same swarmrt version, script and config files there; no --start: it takes this launch's)"]
        if self.tls is not None:
            lines.append("  (and there robotID/ of the key directory from `swarmrt keys init`: its auth.txt, ca.crt"
                         f"{', client.crt and client.key' if self.tls.mutual else ''})")
        if is_loopback(self.endpoint):
            # A secure launch takes no plain endpoint off loopback (check_listen).
            listen = ("tcp/ADDRESS:PORT" if not self.secure else "tls/ADDRESS:PORT (a name of the hub's certificate)" if self.tls
                      else "tls/ADDRESS:PORT with --tls-ca, --tls-cert and --tls-key")
            lines.append(f"  note: {self.endpoint} is loopback: only this machine (or an SSH tunnel to it) reaches the hub; "
                         f"give --listen {listen} for the lab's network")
        self.status_to.write("\n".join(lines) + "\n")
        self.status_to.flush()

    def _remote_alive(self) -> list[int]:
        with self._observed.lock:
            return [robot for robot in self.remote if str(robot) in self._observed.alive]

    def _check_remote(self) -> None:
        """An event for every remote robot whose liveliness token went away, or came back, since the last look.

        The launcher has no process of a remote robot to watch: its token is what tells. It goes away
        when the process ends (a killed one's too: its socket closes) or its link to the hub breaks
        (once Zenoh's lease expires).
        """
        if self._over():
            return  # a remote robot ends by itself at the end of the run, as the others
        gone = set(self.remote) - set(self._remote_alive())
        with self._observed.lock:
            reported = set(self._observed.status)
        for robot in sorted(gone - self._remote_gone):
            self.lost_remote.setdefault(robot, round(max(0.0, time.time() - self.epoch), 2))
            if str(robot) in reported:
                why = "its liveliness token went away: its process ended or its link to the hub broke"
            else:  # check_same_run: a robot started with another config, script or clock stops at the start, before its first report
                why = ("before its first report: most likely it refused the run, started with another --config, --set or "
                       "script than the launch's, or on a clock off the launch's (its error there says which); "
                       f"start it again with `{self.remote_command(robot)}`")
            self._event(robot, f"remote robot gone ({why}): its robot stopped, the others go on")
        for robot in sorted(self._remote_gone - gone):
            self._event(robot, "remote robot back: it joined the run again")
        self._remote_gone = gone

    def _report_twice(self) -> None:
        """An event, once, for each robot id two processes run as: a remote robot started with a wrong id, or twice."""
        with self._observed.lock:
            twice = self._observed.twice - self._said_twice
        for robot in sorted(twice):
            where = (f"remote robot {robot} was started twice" if robot in self.remote else
                     f"robot {robot} runs here, and a process elsewhere runs as it too"
                     + (f" (the remote ones are {id_ranges(self.remote)})" if self.remote else ""))
            self._event(robot, f"two processes run as robot {robot}: {where}; its reports and radio mix both, stop one")
        self._said_twice |= twice

    def _wait_for_remote_end(self) -> None:
        """Up to GRACE s for the remote robots to end by themselves: a robot's token goes after its last report."""
        deadline = time.monotonic() + GRACE
        while self._remote_alive() and time.monotonic() < deadline:
            time.sleep(0.05)

    def _stop_remote(self, session: zenoh.Session, why: str) -> None:
        """After a Ctrl-C or a LaunchError: tell the swarm's processes to stop (`stop` key; the local
        ones are stopped by signal too), wait up to GRACE s for the remote robots' tokens to go, and
        name any still up, with what it does and how to stop it."""
        session.put(self.keys.stop, wire.encode_map({"why": why, "launch": self.launch_id}))
        self._wait_for_remote_end()
        alive = self._remote_alive()
        if not alive or self.status_to is None:
            return
        doing = ("waiting for a start that will not come" if self.epoch is None else
                 f"running on without a hub to the run's end ({self.config.run.duration:g} s after its start)")
        self.status_to.write(f"swarmrt launch: still up elsewhere after being told to stop, {doing}: {remote_said(alive)} "
                             "(Ctrl-C there)\n")
        self.status_to.flush()

    def _watch(self, end: float) -> None:
        logged_stamp = 0.0
        while time.time() < end + 0.2:
            time.sleep(STATUS_PERIOD)
            self._check_children(starting=False)
            self._check_remote()
            self._report_twice()
            self._report_tracking()
            self._report_body_faults()
            rates, stamp = self._observed.rates, self._observed.counters_stamp
            if self._rerun is not None and rates and stamp > logged_stamp:
                self._rerun.metrics(stamp, None, packet_rates(rates))
                logged_stamp = stamp
            rate = rates.get("delivered", 0.0)
            with self._observed.lock:
                alive = len(self._observed.alive - _SERVICES)
                robots = [s for who, s in self._observed.status.items() if who not in _SERVICES]
            steps = sum(s.get("steps", 0) for s in robots)
            misses = sum(s.get("deadline_misses", 0) for s in robots)
            self._status(
                f"t={max(0.0, time.time() - self.epoch):5.1f}/{self.config.run.duration:g} s  "
                f"alive {alive}/{self.config.run.robots}  steps {steps}  deliveries/s {rate:6.0f}  deadline misses {misses}",
                news=(alive, misses),
            )
        self._status(None)

    def _report_tracking(self) -> None:
        """An event for every real robot motion capture lost or tracked again since the last look."""
        with self._observed.lock:
            mocap = self._observed.status.get(MOCAP, {})
        tracked = set(mocap.get("tracked", self.real))
        for robot, text in [(r, "lost by motion capture: no range and bearing, no pose") for r in sorted(self._tracked - tracked)] + \
                [(r, "tracked by motion capture again") for r in sorted(tracked - self._tracked)]:
            self._event(robot, text)
        if mocap.get("stream_stopped") and not self._stream_stopped:
            self._event(None, "the motion-capture stream stopped")
        self._stream_stopped = bool(mocap.get("stream_stopped"))
        self._tracked = tracked

    def _report_body_faults(self) -> None:
        """An event for every robot whose body's fault (a real robot silent) began or ended since the last look."""
        with self._observed.lock:
            faults = {int(who): s.get("body_fault") for who, s in self._observed.status.items() if who not in _SERVICES}
        for robot, fault in sorted(faults.items()):
            was = self._body_faults.get(robot)
            if (fault is None) != (was is None):
                self._event(robot, f"body fault: {fault}" if fault is not None else "body reporting again")
            if fault is not None:
                self.faulted_robots.add(robot)
        self._body_faults = faults

    def _event(self, robot: int | None, text: str) -> None:
        self.recorder.event(time.time() - self.epoch, robot, text)
        if self._rerun is not None:
            self._rerun.event(time.time(), robot, text)

    def _status(self, line: str | None, news: object = None) -> None:
        """Show `line` (None: end the status line). On a terminal it is redrawn in place; into a
        file or pipe it is written when `news` (what a reader cares about) changes, or every
        STATUS_FILE_PERIOD s."""
        if self.status_to is None:
            return
        if self.status_to.isatty():
            self.status_to.write("\r\033[K" + (line or ""))
        elif line is not None:
            now = time.monotonic()
            if news == self._status_news and now < self._status_written + STATUS_FILE_PERIOD:
                return
            self._status_news, self._status_written = news, now
            self.status_to.write(line + "\n")
        self.status_to.flush()

    def _check_children(self, starting: bool) -> None:
        for child in self.children:
            code = child.process.poll()
            if code is None or child.reported_exit:
                continue
            child.reported_exit = True
            if code == 0 and self._over():
                continue  # a process ends by itself at the end of the run
            if child.robot in self.real and starting:
                raise LaunchError(f"robot {child.robot} ({self.real[child.robot]}) is not ready: its robot process exited "
                                  f"with status {code} (its error is above)")
            if child.role == "hub" and code == 2 and starting:  # it refused its endpoint: bad input, as its error says
                raise ConfigError("the hub could not start (its error is above)")
            if child.role != "robot" or starting:
                name = child.role if child.robot is None else f"robot {child.robot}"
                raise LaunchError(f"the {name} process exited with status {code}")
            self.exited_robots[child.robot] = code
            self._event(child.robot, f"robot process ended before the run did, with status {code}: its robot stopped, the others go on")

    def _over(self) -> bool:
        """True from the last control slot of the run on."""
        last_slot = self.config.run.duration - 1.0 / self.config.run.rate
        return self.epoch is not None and time.time() >= self.epoch + last_slot

    def _stop_children(self, roles: tuple[str, ...], wait: float, let_finish: bool = False) -> None:
        """SIGTERM to the running children of these roles, SIGKILL to those still up `wait` s later.

        `let_finish` first gives them `wait` s to end by themselves (robots do at the end of the duration).
        """
        chosen = [c for c in self.children if c.role in roles]
        deadline = time.monotonic() + wait
        if let_finish:
            while any(c.process.poll() is None for c in chosen) and time.monotonic() < deadline:
                time.sleep(0.05)
            deadline = time.monotonic() + wait
        for child in chosen:
            if child.process.poll() is None:
                child.process.send_signal(signal.SIGTERM)
        for child in chosen:
            try:
                child.process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                child.process.kill()
                child.process.wait()

    # -- results ------------------------------------------------------------------------

    def _record(self) -> None:
        with self._observed.lock:
            observed = self._observed.rows + [(time_, None, values) for time_, values in self.observer.rows]
            rows = sorted(observed, key=lambda row: (row[0], -1 if row[1] is None else row[1]))
        for time_, robot, values in rows:
            self.recorder.metrics(time_, robot, values)
        for who, status in self._observed.status.items():
            if status.get("failure"):  # a local robot's process printed it when it happened; a remote one's, on its machine
                robot = robot_id_of(who)
                self.recorder.event(status.get("failure_time", status.get("time", 0.0)), robot,
                                    f"{SCRIPT_ERROR}\n{status['failure']}", printed=robot not in self.remote)

    def summary(self) -> dict[str, Any]:
        """The keys of `swarmrt sim`'s summary, from the robots' and the hub's last reports, plus live-only counters."""
        robots = {who: s for who, s in self._observed.status.items() if who not in _SERVICES}
        totals: defaultdict[str, int] = defaultdict(int)
        # Every process's counts: a robot restarted by hand (or run twice) reported from each of its processes.
        for status in [status for sessions in self._observed.sessions.values() for _, status in sessions.values()]:
            for name, value in status.items():
                if isinstance(value, int) and not isinstance(value, bool):
                    totals[name] += value
        hub = self._observed.counters
        _, lambda2 = self.recorder.series("lambda2")
        robot_steps = totals["steps"]
        packets = Packets(
            sent=hub.get("packets_in", 0),
            delivered=hub.get("delivered", 0),
            in_flight=hub.get("in_flight", 0),
            dropped_loss=hub.get("dropped_loss", 0),
            dropped_range=hub.get("dropped_range", 0),
        )
        failed = [int(who) for who, s in robots.items() if s.get("failure")]
        run = self.config.run
        # An interrupted run ends early: its steps and time are those it ran, not its duration's.
        ran = self.ran_for
        summary = run_summary(robots=run.robots, seed=run.seed, steps=round(ran * run.rate), sim_time=ran,
                              wall_time=self.wall_time, robot_steps_per_s=robot_steps / ran if ran else None, packets=packets,
                              robot_counts=totals, failed_robots=failed, lambda2=lambda2)
        link = {name: total for name, total in sorted(totals.items()) if name.startswith(LINK_COUNTERS)}
        return summary | {
            "live_startup_s": round(self.startup_time, 2),
            "live_robot_steps": robot_steps,
            "live_deadline_misses": totals["deadline_misses"],
            # Lost between processes, not by the radio: robot -> hub packets, hub -> robot deliveries.
            "live_packets_lost": hub.get("packets_lost", 0),
            "live_deliveries_lost": totals["deliveries_lost"],
            # Released over 10 ms behind schedule, and packets the hub never took in: it ran behind.
            "live_deliveries_late": hub.get("late", 0),
            "live_packets_unprocessed": hub.get("unprocessed", 0),
            "live_robots_reported": len(robots),
            "live_body_faults": sorted(self.faulted_robots | {int(who) for who, s in robots.items() if s.get("body_fault")}),
            "live_interrupted": self.interrupted,
            # Robot processes that ended before the run did (a crash, a kill): robot -> exit status.
            "live_robots_exited": dict(sorted(self.exited_robots.items())),
            # Robots started by hand elsewhere (--remote), and those whose token went away before the end: robot -> s.
            "live_remote_robots": self.remote,
            "live_remote_lost": dict(sorted(self.lost_remote.items())),
            # Robot ids two processes ran as at once (one started by hand with a wrong id): their counts mix both.
            "live_robots_twice": sorted(self._observed.twice),
            "live_hub_rejected": sum(hub.get(name, 0) for name in COUNTER_NAMES if name in ("malformed", "oversized", "spoofed", "unknown_robot")),
        } | ({"live_link": link} if link else {})  # the real robots' links (docs/real-robots.md), summed
