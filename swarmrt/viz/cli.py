"""Command-line pieces of visualization: the recording flags of `sim` / `launch`, and `swarmrt view`."""

from __future__ import annotations

import argparse
import os
import sys
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

from swarmrt.config import Config, ConfigError
from swarmrt.recorder import Sink

if TYPE_CHECKING:
    from swarmrt.viz.blueprint import Clock

# Rerun and matplotlib are imported where they are used: the live driver's child processes
# build this parser too (`add_sink_options`) and must not pay ~2 s of imports for it.

DEFAULT_RRD_NAME = "recording.rrd"


def add_sink_options(parser: argparse.ArgumentParser) -> None:
    """--viewer, --rrd FILE, --web (Rerun sinks of a run; viewers and servers bind 127.0.0.1 only)."""
    group = parser.add_argument_group("recording (Rerun)")
    group.add_argument("--viewer", action="store_true", help="spawn the native Rerun viewer (desktop)")
    group.add_argument("--rrd", type=Path, metavar="FILE",
                       help=f"save the recording to FILE (default OUT/{DEFAULT_RRD_NAME} with --out on a machine without a display)")
    group.add_argument("--web", action="store_true", help="serve the Rerun web viewer on 127.0.0.1 and print its address")


def has_display() -> bool:
    """True on a desktop session (X11 or Wayland), where a native viewer can open."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def recording_file(args: argparse.Namespace) -> Path | None:
    """The .rrd the flags ask for: --rrd, else OUT/recording.rrd for --out with no sink flag and no display."""
    out: Path | None = getattr(args, "out", None)
    if args.rrd is None and not (args.viewer or args.web) and out is not None and not has_display():
        return out / DEFAULT_RRD_NAME
    return args.rrd


def start_viewers(args: argparse.Namespace) -> list[str]:
    """Spawn the viewers --viewer / --web ask for (detached: they stay open after the run); their gRPC urls."""
    from swarmrt.viz.processes import serve_web_viewer, spawn_viewer

    if args.viewer and not native_viewer_can_open():
        raise ConfigError("--viewer: no display for the native viewer (DISPLAY and WAYLAND_DISPLAY are unset); "
                          "use --web (a browser viewer on 127.0.0.1) or --rrd FILE instead")
    grpc_urls = []
    if args.viewer:
        try:
            process, url = spawn_viewer()
        except (RuntimeError, TimeoutError, OSError) as error:
            raise ConfigError(f"--viewer: the native Rerun viewer did not start ({error}); use --web or --rrd FILE instead") from None
        grpc_urls.append(url)
        print(f"rerun viewer: pid {process.pid}, listening on {url}")
    if args.web:
        try:
            process, url, address = serve_web_viewer()
        except (RuntimeError, TimeoutError, OSError) as error:
            raise ConfigError(f"--web: the Rerun web viewer did not start ({error}); use --rrd FILE instead") from None
        grpc_urls.append(url)
        print(f"rerun web viewer: {address}  (pid {process.pid}; stop it with `kill {process.pid}`)")
    return grpc_urls


def sinks_from_args(
    args: argparse.Namespace,
    *,
    recording_name: str,
    config: Config,
    clock: Clock = "sim",
    recording_id: str | None = None,
) -> list[Sink]:
    """The sinks the flags ask for: one Rerun recording (file, viewer, web) and, with --out, the static figures.

    Without --viewer/--rrd/--web, a run with --out on a machine without a display saves
    OUT/recording.rrd. Spawned viewers are detached: they stay open after the run.
    """
    from swarmrt.viz.blueprint import script_metric_names
    from swarmrt.viz.figures import RunFigures
    from swarmrt.viz.rerun_sink import RerunSink, open_recording

    out: Path | None = getattr(args, "out", None)
    rrd = recording_file(args)
    grpc_urls = start_viewers(args)
    sinks: list[Sink] = []
    if rrd is not None or grpc_urls:
        try:
            robot_metrics = script_metric_names(Path(args.script).read_text())
        except (AttributeError, TypeError, OSError):  # no script file to read: every panel
            robot_metrics = None
        recording = open_recording(recording_id or uuid.uuid4().hex, rrd=rrd, grpc_urls=grpc_urls, name=recording_name,
                                   clock=clock, robot_metrics=robot_metrics)
        sinks.append(RerunSink(recording, config, clock=clock))
        if rrd is not None:
            print(f"rerun recording: {rrd}  (open it with `swarmrt view {rrd}`)")
    if out is not None:
        sinks.append(RunFigures(config, out))
    return sinks


def native_viewer_can_open() -> bool:
    """False where the native viewer would fail for want of a screen: X11 or Wayland without a display (ssh, CI, a container)."""
    return sys.platform in ("darwin", "win32") or has_display()


def cmd_view(args: argparse.Namespace) -> int:
    from swarmrt.viz.processes import open_in_viewer

    if not args.rrd.is_file():
        what = "not a file" if args.rrd.exists() else "no such recording file"
        raise ConfigError(f"{args.rrd}: {what}")
    with args.rrd.open("rb") as file:
        if not file.read(len(RRD_MAGIC)).startswith(RRD_MAGIC):
            raise ConfigError(f"{args.rrd}: not a Rerun recording (an .rrd file starts with {RRD_MAGIC.decode()}); "
                              "swarmrt sim --rrd FILE or --out DIR writes one")
    if args.web_port is None and not native_viewer_can_open():
        raise ConfigError(f"{args.rrd}: no display for the native viewer (DISPLAY and WAYLAND_DISPLAY are unset); "
                          f"serve it to a browser instead: swarmrt view {args.rrd} --web-port PORT")
    try:
        return open_in_viewer(args.rrd, web_port=args.web_port)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    except (RuntimeError, TimeoutError) as error:  # the viewer died at start (e.g. the web port is taken)
        raise ConfigError(f"{args.rrd}: the Rerun viewer did not start: {error}") from None


RRD_MAGIC = b"RRF"  # every .rrd file Rerun writes opens with RRF and a format digit (RRF2 in 0.41)


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a TCP port is a number 1-65535, got {text!r}") from None
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"a TCP port is a number 1-65535, got {port}")
    return port


def add_commands(commands: argparse._SubParsersAction) -> None:
    """Register `swarmrt view FILE.rrd`."""
    view = commands.add_parser("view", help="open a saved recording (.rrd) in the Rerun viewer")
    view.add_argument("rrd", type=Path, help="the .rrd file (e.g. OUT/recording.rrd of `swarmrt sim --out OUT`)")
    view.add_argument("--web-port", type=_port, metavar="PORT", help="serve it to a browser on 127.0.0.1:PORT instead; prints the address that opens the recording "
                           "(http://127.0.0.1:PORT/?url=...); Ctrl-C or SIGTERM stops it")
    view.set_defaults(handler=cmd_view)
