"""Subcommands of the live driver: `swarmrt hub`, `robot`, `world`, `launch`, `mocap`, and the robot emulator `fake-khepera`."""

from __future__ import annotations

import argparse
import faulthandler
import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator

from swarmrt.bodies import Body, BodyError
from swarmrt.bundled import HUB_PROFILES, RUN_CONFIGS, SCRIPTS
from swarmrt.cli_common import (Parser, add_run_options, config_overrides, file_or_builtin, pose_note, print_summary, run_handler,
                                stop_on_signals)
from swarmrt.config import Config, ConfigError, load_config
from swarmrt.drivers.live import DEFAULT_ENDPOINT, DEFAULT_SWARM
from swarmrt.recorder import Sink
from swarmrt.runtime import speedups
from swarmrt.viz.cli import add_sink_options

if TYPE_CHECKING:
    from swarmrt.drivers.live.session import Tls


def _credentials(path: Path | None) -> tuple[str, str] | None:
    if path is None:
        return None
    from swarmrt.drivers.live.session import read_credentials

    try:
        return read_credentials(path)
    except (OSError, ValueError) as error:
        raise ConfigError(f"--auth: {error}") from None


def _client_tls(args: argparse.Namespace) -> Tls | None:
    """--tls-ca/--tls-cert/--tls-key for a tls/ --hub (ConfigError when missing or ignored)."""
    from swarmrt.drivers.live.session import client_tls

    try:
        return client_tls(args.hub, args.tls_ca, args.tls_cert, args.tls_key)
    except ValueError as error:
        raise ConfigError(str(error)) from None


def _hub_tls(args: argparse.Namespace) -> Tls | None:
    """The hub's --tls-* and --mtls files; they only go with --secure."""
    from swarmrt.drivers.live.session import Tls

    given = [name for name in ("tls_ca", "tls_cert", "tls_key", "mtls") if getattr(args, name)]
    if not given:
        return None
    if args.secure is None:
        raise ConfigError(f"--{given[0].replace('_', '-')} needs --secure: an encrypted link still needs its users and access control")
    if args.tls_ca is None:
        raise ConfigError("--tls-ca: a TLS hub needs the lab CA's certificate (ca.crt from `swarmrt keys init`)")
    try:
        return Tls(args.tls_ca, args.tls_cert, args.tls_key, mutual=args.mtls)
    except ValueError as error:
        raise ConfigError(str(error)) from None


def _tls_options(parser: argparse.ArgumentParser, own: str) -> None:
    group = parser.add_argument_group("TLS (a tls/ endpoint; files from `swarmrt keys init`, docs/security.md)")
    group.add_argument("--tls-ca", type=Path, metavar="CA.crt", help="the lab CA's certificate")
    group.add_argument("--tls-cert", type=Path, metavar="CERT", help=f"{own} certificate")
    group.add_argument("--tls-key", type=Path, metavar="KEY", help=f"{own} certificate's private key")


def _start(args: argparse.Namespace) -> dict[str, Any] | None:
    """--start now | EPOCH (seconds since 1970) | omitted (ask the launcher, whose start gives the duration too)."""
    if args.start is None:
        if args.duration is not None:  # it would be ignored: the launcher's start says how long the run is
            raise ConfigError(f"--duration {args.duration:g}: only with --start; without it this process takes the run's start and "
                              "duration from its launcher: leave --duration out (or give --start now or --start EPOCH too)")
        return None
    if args.start == "now":
        epoch = time.time()
    else:
        try:
            epoch = float(args.start)
        except ValueError:
            raise ConfigError(f"--start: expected `now` or a time in seconds since 1970, got {args.start!r}") from None
    return {"epoch": epoch, "duration": args.duration}


def _client_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--hub", default=DEFAULT_ENDPOINT, help=f"the hub's endpoint (default {DEFAULT_ENDPOINT})")
    parser.add_argument("--swarm", default=DEFAULT_SWARM, help="swarm name, the key prefix swarmrt/<swarm>/")
    parser.add_argument("--config", type=file_or_builtin(RUN_CONFIGS), help="run configuration (TOML, or a built-in name), as for `swarmrt sim`")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    parser.add_argument("--duration", type=float, help="stop after this many seconds (with --start)")
    parser.add_argument("--start", help="`now` or an epoch time; default: ask the launcher of the swarm")
    parser.add_argument("--auth", type=Path, help="file with one `user:password` line, for a hub with --secure")
    _tls_options(parser, "this process's client (for a hub with --mtls)")
    group = parser.add_argument_group("recording (Rerun; `swarmrt launch --rrd/--viewer/--web` passes these)")
    group.add_argument("--rerun", action="append", default=[], metavar="URL",
                       help="log into the Rerun gRPC server at URL (e.g. rerun+http://127.0.0.1:9876/proxy), repeatable")
    group.add_argument("--recording-id", metavar="ID", help="the run's recording, shared by all its processes (required with --rerun)")


@contextmanager
def _rerun_sink(args: argparse.Namespace, config: Config) -> Iterator[Sink | None]:
    """The process's share of the run's recording (wall clock), or None without --rerun; flushed and closed on exit.

    Only its own metrics: the scene, the blueprint and the ground truth are the launcher's
    observer's. A SIGTERM ends a process's run loop normally, so its recording is closed then too.
    """
    if not args.rerun:
        yield None
        return
    if not args.recording_id:
        raise ConfigError("--rerun needs --recording-id (every process of a run logs into one recording)")
    from swarmrt.viz.rerun_sink import RerunSink, open_recording

    recording = open_recording(args.recording_id, grpc_urls=args.rerun, clock="wall", send_blueprint=False)
    sink = RerunSink(recording, config, clock="wall", scene=False)
    try:
        yield sink
    finally:
        sink.close()


def cmd_hub(args: argparse.Namespace) -> int:
    from swarmrt.drivers.live.hub import load_hub_config, serve
    from swarmrt.drivers.live.process import die_with_launcher

    tls = _hub_tls(args)
    die_with_launcher()
    config = load_hub_config(args.config, swarm=args.swarm, listen=args.listen, robots=args.robots, seed=args.seed)
    security = None
    if args.secure is not None:
        from swarmrt.drivers.live.security import hub_security

        try:
            security = hub_security(args.secure, config.hub.swarm, config.hub.robots, config.hub.listen, tls)
        except (OSError, ValueError) as error:
            raise ConfigError(f"--secure: {error}") from None
    return serve(config, security, args.duration)


def _local_body(args: argparse.Namespace, config: Config) -> Body | None:
    """The robot's own body from --body (not started), or None for a body simulated in the world process."""
    from swarmrt.bodies import WORLD_BODY, make_body, parse_body
    from swarmrt.bodies.diffdrive import DiffDrive

    try:
        spec = parse_body(args.body)
    except ValueError as error:
        raise ConfigError(f"--body: {error}") from None
    if spec.kind == WORLD_BODY:
        if args.body_key is not None:
            raise ConfigError("--body-key is for a real robot's body (--body khepera:HOST); the world body has no key")
        return None
    # A real robot's command is repeated between control steps; past a few steps without one, it stops.
    hold = max(0.5, 3.0 / config.run.rate)
    return make_body(spec, args.id, key_file=args.body_key, drive=DiffDrive.from_config(config), hold=hold)


def cmd_robot(args: argparse.Namespace) -> int:
    from swarmrt.drivers.live.process import die_with_launcher
    from swarmrt.drivers.live.robot_process import RobotProcess
    from swarmrt.drivers.live.session import Keys
    from swarmrt.runtime import Script

    tls = _client_tls(args)
    start = _start(args)
    die_with_launcher()
    stop = stop_on_signals()
    config = load_config(args.config, config_overrides(args))
    script = Script.load(args.script)
    try:
        body = _local_body(args, config)
    except BodyError as error:
        raise ConfigError(str(error)) from None
    with _rerun_sink(args, config) as sink:
        robot = RobotProcess(args.id, script, config, args.hub, Keys(args.swarm), _credentials(args.auth), sink, body, tls)
        try:
            robot.run(stop, start)  # a script error is printed as it happens
        except BodyError as error:
            raise ConfigError(f"--body {args.body}: {error}") from None  # the error names the robot
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    """Route between this machine's robots and the hub's router until SIGINT / SIGTERM."""
    from swarmrt.drivers.live.session import open_router

    for endpoint in args.listen + args.connect:
        if endpoint.startswith("tls/"):
            raise ConfigError(f"{endpoint}: a router mesh is plain TCP without a login, so a secure hub does not peer with "
                              "it; connect each process on this machine to the secure hub itself (docs/security.md)")
    stop = stop_on_signals()
    with open_router(args.listen, args.connect):
        print(f"swarmrt router: listening on {', '.join(args.listen)}, connecting to {', '.join(args.connect)}", flush=True)
        stop.wait()
    return 0


def _ids(text: str | None) -> list[int] | None:
    """--ids 0,2,5 as a list, None when omitted (all the run's robots)."""
    if text is None:
        return None
    try:
        return [int(part) for part in text.split(",")]
    except ValueError:
        raise ConfigError(f"--ids: expected robot ids separated by commas, e.g. 0,2,5; got {text!r}") from None


def cmd_world(args: argparse.Namespace) -> int:
    from swarmrt.drivers.live.process import die_with_launcher
    from swarmrt.drivers.live.session import Keys
    from swarmrt.drivers.live.world_process import WorldProcess

    tls = _client_tls(args)
    start = _start(args)
    die_with_launcher()
    stop = stop_on_signals()
    config = load_config(args.config, config_overrides(args))
    with _rerun_sink(args, config) as sink:
        world = WorldProcess(config, args.hub, Keys(args.swarm), args.command_timeout, _credentials(args.auth), sink, _ids(args.ids), tls)
        world.run(stop, start)
    return 0


def cmd_mocap(args: argparse.Namespace) -> int:
    from swarmrt.drivers.live.mocap_process import MocapProcess
    from swarmrt.drivers.live.process import die_with_launcher
    from swarmrt.drivers.live.session import Keys
    from swarmrt.mocap.config import load_mocap_config

    tls = _client_tls(args)
    die_with_launcher()
    stop = stop_on_signals()
    config = load_mocap_config(args.config)
    MocapProcess(config, args.hub, Keys(args.swarm), _credentials(args.auth), tls=tls).run(stop)
    return 0


def cmd_fake_khepera(args: argparse.Namespace) -> int:
    from swarmrt.bodies.agent_protocol import load_key
    from swarmrt.worlds.fake_khepera import FakeKheperas, LinkFaults
    from swarmrt.bodies.pose_stream import parse_address

    if args.robots < 1:
        raise ConfigError(f"--robots: at least 1, got {args.robots}")
    if not 0 <= args.port < 65536 or (args.port and args.port + args.robots > 65536):
        raise ConfigError(f"--port: {args.port} .. {args.port + args.robots - 1} are not UDP ports")
    if args.arena is not None and min(args.arena) <= 0:
        raise ConfigError(f"--arena: a width and a height in m, both > 0; got {args.arena[0]:g} {args.arena[1]:g}")
    try:
        key = load_key(args.key_file)
        faults = LinkFaults(drop=args.drop, corrupt=args.corrupt, delay=args.delay_ms / 1000, seed=args.seed)
        truth_to = parse_address(args.truth_to, "--truth-to") if args.truth_to is not None else None
    except (OSError, ValueError) as error:
        raise ConfigError(f"fake-khepera: {error}") from None
    ports = [args.port + i if args.port else 0 for i in range(args.robots)]
    ids = [args.first_id + i for i in range(args.robots)]
    poses = [[args.spacing * (i + 1), args.spacing, 0.0] for i in range(args.robots)]
    stop = stop_on_signals()
    try:
        fleet = FakeKheperas(ids, ports, key, poses=poses, watchdog=args.watchdog_ms / 1000,
                             telemetry_hz=args.telemetry_hz, faults=faults, arena=args.arena,
                             truth_to=truth_to, events=sys.stdout)
    except ValueError as error:
        raise ConfigError(f"fake-khepera: {error}") from None
    except OSError as error:
        raise ConfigError(f"fake-khepera: --port {args.port}: {error}") from None
    try:
        fleet.run(stop, args.duration)
    finally:
        fleet.close()
    return 0


# s a launch waits for its --remote robots: they are started by hand, a person walking between machines.
REMOTE_TIMEOUT = 300.0

_STOPPED_BY: list[int] = [signal.SIGINT]  # the signal that ended the launch, for its exit status


def _interrupt(signum: int, frame: object) -> None:
    _STOPPED_BY[0] = signum
    raise KeyboardInterrupt


def _remote_args(args: argparse.Namespace) -> list[str]:
    """The run's configuration as the user gave it, for a remote robot's command line (`swarmrt robot` has no --robots, --seed)."""
    config = [] if args.config is None else ["--config", args.config.stem if args.config == RUN_CONFIGS.folder / f"{args.config.stem}.toml"
                                             else str(args.config)]
    return config + [arg for override in config_overrides(args) for arg in ("--set", override)]


def cmd_launch(args: argparse.Namespace) -> int:
    from swarmrt.drivers.live.hub import load_hub_config
    from swarmrt.drivers.live.launcher import Launch, LaunchError
    from swarmrt.drivers.live.remote import id_ranges, remote_ids
    from swarmrt.runtime import Script
    from swarmrt.viz.cli import recording_file, start_viewers

    config = load_config(args.config, config_overrides(args))
    Script.load(args.script)  # fail here, with exit status 2, rather than in N robot processes
    hub_link = load_hub_config(args.hub_config).link if args.hub_config is not None else None
    robots_file = None
    if args.robots_file is not None:
        from swarmrt.drivers.live.robots_file import load_robots_file

        if args.robots is not None:  # it would be ignored: the file names every robot
            raise ConfigError(f"--robots: the robots file {args.robots_file} says which robots run; leave --robots out")

        if args.remote is not None:  # a real robot's process drives it from beside its key file, and the file says which machine
            raise ConfigError(f"--remote: not with --robots-file: a mixed launch runs every robot of {args.robots_file} on this "
                              "machine (a real robot's process holds its key and reaches its bridge from here); leave --remote out")
        robots_file = load_robots_file(args.robots_file)
        try:
            robots_file.check_world_kind(config.world.kind)
        except ValueError as error:
            raise ConfigError(f"{args.robots_file}: {error}") from None
    tls = _hub_tls(args)
    remote = [] if args.remote is None else remote_ids(args.remote, config.run.robots)
    if args.remote_timeout is not None and (args.remote is None or not args.remote_timeout > 0):
        raise ConfigError(f"--remote-timeout {args.remote_timeout:g}: " + ("a time in s, > 0" if args.remote is not None else
                                                                           "it is for --remote robots, and none are given"))
    rrd = recording_file(args)
    try:
        launch = Launch(args.script, config, hub_link=hub_link, endpoint=args.listen, swarm=args.swarm, rrd=rrd,
                        viewer_urls=start_viewers(args), secure=args.secure, robots_file=robots_file,
                        remote=remote, remote_args=_remote_args(args), remote_timeout=args.remote_timeout or REMOTE_TIMEOUT, tls=tls)
    except ValueError as error:  # each names its option
        raise ConfigError(str(error)) from None
    signal.signal(signal.SIGTERM, _interrupt)  # a launcher told to stop ends its run like Ctrl-C: children, collector, summary
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1 PID`: where every thread of a stuck launcher is
    try:
        summary = launch.run()
    except LaunchError as error:
        print(f"swarmrt launch: error: {error}", file=sys.stderr)
        return 1
    if args.out is not None:
        launch.recorder.write(args.out, summary)
    remote_said = f" ({id_ranges(remote)} remote)" if remote else ""
    print(f"swarmrt launch {args.script}: {summary['robots']} robots{remote_said}, {summary['sim_time']:.1f} s live")
    print_summary(summary)
    if args.out is not None:
        print(f"  wrote {args.out / 'summary.json'} and {args.out / 'metrics.csv'}")
    if rrd is not None:
        print(f"  wrote {rrd}  (open it with `swarmrt view {rrd}`)")
    note = overload_note(summary, config)
    if note is not None:
        print(f"swarmrt launch: note: {note}", file=sys.stderr)
    note = pose_note(launch.recorder, summary)
    if note is not None:
        print(f"swarmrt launch: note: {note}", file=sys.stderr)
    exited = summary["live_robots_exited"]
    if exited:
        gone = ", ".join(f"robot {robot} (status {code})" for robot, code in exited.items())
        print(f"swarmrt launch: note: robot processes ended before the run did: {gone}; their robots stopped, "
              "the others went on", file=sys.stderr)
    lost = summary["live_remote_lost"]
    if lost:
        gone = ", ".join(f"robot {robot} (at {when:g} s)" for robot, when in lost.items())
        print(f"swarmrt launch: note: remote robots went away before the run ended: {gone}; their robots stopped "
              "(until started again), the others went on", file=sys.stderr)
    if summary["live_robots_twice"]:
        twice = summary["live_robots_twice"]
        print(f"swarmrt launch: note: two processes ran as robot{'s' if len(twice) > 1 else ''} {id_ranges(twice)} at once (one "
              "started by hand with an id the launch runs, or started twice): their counts and radio mixed both", file=sys.stderr)
    return 128 + _STOPPED_BY[0] if summary["live_interrupted"] else 0  # 130 after Ctrl-C, 143 after SIGTERM, as a shell says


# Deadline misses above this share of the steps, or late deliveries above this share of the
# deliveries, are worth a note at the end of a launch.
MISSES_NOTED = 0.01


def overload_note(summary: dict[str, Any], config: Config, speedups_built: bool = speedups.BUILT) -> str | None:
    """What to say when many robot steps missed their deadline or traffic was lost between processes
    (the machine ran short of CPU), or None. `speedups_built`: the runtime's C speedups are built here."""
    steps = summary.get("live_robot_steps", 0)
    packets_lost = summary.get("live_packets_lost", 0) + summary.get("live_packets_unprocessed", 0)
    deliveries_lost = summary.get("live_deliveries_lost", 0)
    said = []
    if steps and summary["live_deadline_misses"] / steps > MISSES_NOTED:
        said.append(f"{100.0 * summary['live_deadline_misses'] / steps:.1f} % of robot steps missed their deadline")
    if packets_lost or deliveries_lost:
        said.append(f"{packets_lost} packets and {deliveries_lost} deliveries were lost between processes (not by the radio)")
    late = summary.get("live_deliveries_late", 0)
    if late > MISSES_NOTED * summary.get("packets_delivered", 0):
        said.append(f"the hub released {late} deliveries over 10 ms late")
    if not said:
        return None
    text = (f"{' and '.join(said)}: this machine ran short of CPU (or a script's step ran long) for {config.run.robots} robots at "
            f"{config.run.rate:g} Hz, and their timing and radio were not the configured ones. Fewer robots or a lower run.rate help")
    if config.run.clock_phase == "aligned":
        text += '; so does run.clock_phase = "random" (robots that do not all wake at once, as real ones)'
    if not speedups_built:
        text += ("; and this install lacks the runtime's C speedups (no C compiler and Python headers when it was installed): "
                 "robots decode what they hear in Python, and their runtime step costs about 1.6 times as much; reinstall with them")
    return text + " (docs/scale.md)."


def add_commands(commands: argparse._SubParsersAction) -> None:
    """Register `hub`, `robot`, `world`, `launch`, `mocap` and `fake-khepera` on the `swarmrt` command."""

    hub = commands.add_parser("hub", help="the swarm's Zenoh router and emulated radio")
    hub.add_argument("--config", type=file_or_builtin(HUB_PROFILES), help=f"hub TOML ([hub] and [link]), or a built-in profile ({', '.join(HUB_PROFILES.names())})")
    hub.add_argument("--listen", action="append", help=f"endpoint to listen on, repeatable (default {DEFAULT_ENDPOINT})")
    hub.add_argument("--swarm", help=f"swarm name (default {DEFAULT_SWARM})")
    hub.add_argument("--robots", type=int, help="robot ids are 0 .. robots-1 (hub.robots)")
    hub.add_argument("--seed", type=int, help="seed of the radio's random choices (hub.seed)")
    hub.add_argument("--secure", type=Path, metavar="DICTIONARY", help="require user/password auth (a Zenoh usrpwd dictionary) and enforce hub/ access control")
    _tls_options(hub, "the hub's")
    hub.add_argument("--mtls", action="store_true", help="mutual TLS: refuse clients without a certificate from the lab CA")
    hub.add_argument("--duration", type=float, help="serve this many seconds, then exit")
    hub.set_defaults(handler=cmd_hub)

    router = commands.add_parser("router", help="a lab machine's Zenoh router, peered with the hub's (a router mesh; docs/hub.md)")
    router.add_argument("--listen", action="append", required=True, help="endpoint this machine's robots connect to, repeatable")
    router.add_argument("--connect", action="append", required=True, help="the hub's endpoint (or another router's), repeatable")
    router.set_defaults(handler=cmd_router)

    robot = commands.add_parser("robot", help="one robot process: the script on a wall-clock ticker, a client of the hub")
    robot.add_argument("--id", type=int, required=True, help="this robot's id")
    robot.add_argument("script", type=file_or_builtin(SCRIPTS), help="controller script (a file, or an example's name)")
    robot.add_argument("--body", default="world", metavar="BODY",
                       help="`world` (simulated in the world process, the default) or a real robot, e.g. khepera:HOST[:PORT]")
    robot.add_argument("--body-key", type=Path, metavar="FILE",
                       help="the real robot's key file (64 hex digits, as given to its agent); required with --body khepera:...")
    _client_options(robot)
    robot.set_defaults(handler=cmd_robot)

    world = commands.add_parser("world", help="the world process: simulated bodies in real time")
    _client_options(world)
    world.add_argument("--robots", type=int, help="number of robots (run.robots)")
    world.add_argument("--seed", type=int, help="seed (run.seed)")
    world.add_argument("--ids", help="the robots this world simulates, e.g. 0,1,4 (default all; others are real robots)")
    world.add_argument("--command-timeout", type=float, default=0.5, help="stop a robot whose commands stop for this long (s)")
    world.set_defaults(handler=cmd_world)

    mocap = commands.add_parser("mocap", help="motion capture: every tracked robot's pose on the hub (pose/<id>)")
    mocap.add_argument("--config", type=Path, required=True, help="TOML with a [mocap] table: source, bodies, frame (docs/lab-guide.md)")
    mocap.add_argument("--hub", default=DEFAULT_ENDPOINT, help=f"the hub's endpoint (default {DEFAULT_ENDPOINT})")
    mocap.add_argument("--swarm", default=DEFAULT_SWARM, help="swarm name, the key prefix swarmrt/<swarm>/")
    mocap.add_argument("--auth", type=Path, help="file with one `user:password` line, for a hub with --secure")
    _tls_options(mocap, "motion capture's client (for a hub with --mtls)")
    mocap.set_defaults(handler=cmd_mocap)

    fake = commands.add_parser("fake-khepera", help="Khepera IV emulators speaking the on-robot agent's protocol on 127.0.0.1")
    fake.add_argument("--port", type=int, default=4950, help="UDP port of the first robot, the others on the next ports (0: free ports, printed)")
    fake.add_argument("--robots", type=int, default=1, help="number of robots (default 1)")
    fake.add_argument("--first-id", type=int, default=0, help="robot id of the first robot (its truth-stream name is K<id>)")
    fake.add_argument("--key-file", type=Path, required=True, help="the robots' key file (64 hex digits), as the agent's")
    fake.add_argument("--watchdog-ms", type=float, default=300.0, help="stop the wheels after this long without a command (default 300)")
    fake.add_argument("--telemetry-hz", type=float, default=50.0, help="telemetry rate (default 50)")
    fake.add_argument("--drop", type=float, default=0.0, help="probability of dropping each datagram, either way")
    fake.add_argument("--corrupt", type=float, default=0.0, help="probability of flipping one bit of each datagram")
    fake.add_argument("--delay-ms", type=float, default=0.0, help="hold each datagram this long")
    fake.add_argument("--seed", type=int, default=0, help="seed of the link faults")
    fake.add_argument("--spacing", type=float, default=0.5, help="start poses: robot i at (spacing (i+1), spacing), facing +x")
    fake.add_argument("--arena", type=float, nargs=2, metavar=("W", "H"), help="walls around [0, W] x [0, H] (seen by the IR ring)")
    fake.add_argument("--truth-to", metavar="HOST:PORT", help="stream the true poses there (blabbermouth pose datagrams)")
    fake.add_argument("--duration", type=float, help="exit after this many seconds")
    fake.set_defaults(handler=cmd_fake_khepera)

    launch = commands.add_parser("launch", help="hub, world and N robot processes on this machine: a live run")
    launch.add_argument("script", type=file_or_builtin(SCRIPTS), help=f"controller script: a .py file defining step(robot), or an example ({', '.join(SCRIPTS.names())})")
    add_launch_options(launch)
    launch.set_defaults(handler=cmd_launch)


def add_launch_options(launch: argparse.ArgumentParser) -> None:
    """The options of `swarmrt launch` (also those of `swarmrt demo`, a launch with its script chosen)."""
    add_run_options(launch)
    launch.add_argument("--hub-config", type=file_or_builtin(HUB_PROFILES), help="take the radio from a hub profile (a file, or a built-in such as `lab`) instead of the run's [link]")
    launch.add_argument("--listen", default=DEFAULT_ENDPOINT,
                        help=f"the hub's endpoint (default {DEFAULT_ENDPOINT}); with --secure, plain loopback or tls/ADDRESS:PORT "
                             "with the --tls-* files, where the hub also listens on a loopback port of its own for this launch")
    launch.add_argument("--swarm", default=DEFAULT_SWARM, help="swarm name")
    launch.add_argument("--secure", type=Path, metavar="DICTIONARY",
                        help="run the hub with --secure DICTIONARY; robots, world and launcher log in as robot<r>, world*, observer*")
    launch.add_argument("--robots-file", type=Path, metavar="LAB_TOML",
                        help="a mixed launch: each robot's id and body (real or simulated) and the motion capture (docs/lab-guide.md)")
    launch.add_argument("--remote", metavar="IDS",
                        help="robots started by hand on other machines, e.g. 7-9 or 3,5,8-9 (`swarmrt robot --id ID SCRIPT --hub "
                             "ENDPOINT`, no --start): the launch runs the others and starts when these are up too (docs/hub.md)")
    launch.add_argument("--remote-timeout", type=float, metavar="S",
                        help=f"give up when a --remote robot is not up after this long (default {REMOTE_TIMEOUT:g} s)")
    _tls_options(launch, "the hub's")
    launch.add_argument("--mtls", action="store_true",
                        help="mutual TLS: the hub refuses clients without a lab certificate; this launch's processes show theirs, "
                             "from the key directory holding --tls-cert (DIR/hub/hub.crt: DIR/<user>/client.crt, client.key)")
    add_sink_options(launch)


def main(argv: list[str] | None = None) -> int:
    """The live subcommands alone: what the launcher runs in its children, without the importing cost of the full CLI."""
    parser = Parser(prog="swarmrt", description="swarmrt live driver")
    add_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return run_handler(args.handler, args)


if __name__ == "__main__":
    sys.exit(main())
