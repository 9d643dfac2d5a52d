"""`swarmrt fake-mocap`: the NatNet server emulator from the command line (see `swarmrt.mocap.fake_motive`)."""

from __future__ import annotations

import argparse
import sys
import threading
import time

from swarmrt.config import ConfigError


def _circle(text: str) -> tuple[str, tuple[float, float, float, float]]:
    name, sep, numbers = text.partition("=")
    try:
        cx, cy, radius, period = (float(v) for v in numbers.split(","))
    except ValueError:
        raise ConfigError(f"--circle {text}: expected NAME=CX,CY,RADIUS,PERIOD, e.g. kh4-01=1,1,0.5,20") from None
    if not sep or not name or radius < 0 or period <= 0:
        raise ConfigError(f"--circle {text}: expected NAME=CX,CY,RADIUS,PERIOD with RADIUS >= 0, PERIOD > 0")
    return name, (cx, cy, radius, period)


def _untrack(text: str) -> tuple[str, float, float]:
    name, _, window = text.partition("@")
    start, _, duration = window.partition("+")
    try:
        return name, float(start), float(duration)
    except ValueError:
        raise ConfigError(f"--untrack {text}: expected NAME@START+DURATION (s), e.g. kh4-01@10+2") from None


def cmd_fake_mocap(args: argparse.Namespace) -> int:
    from swarmrt.cli_common import stop_on_signals
    from swarmrt.mocap.fake_motive import FakeMotive, TruthListener, circle

    stop = stop_on_signals()
    circles = dict(_circle(text) for text in args.circle)
    if not args.body and not circles:
        raise ConfigError("fake-mocap: give rigid bodies, --body NAME (with --truth-port) or --circle NAME=CX,CY,R,PERIOD")
    if args.body and args.truth_port is None:
        raise ConfigError("--body NAME follows the true pose of NAME: it needs --truth-port")
    if args.truth_port is not None and not args.body:
        raise ConfigError("--truth-port is read for --body NAME bodies; give at least one")
    truth = TruthListener(args.truth_port) if args.truth_port is not None else None
    motions = {name: truth.motion(name) for name in args.body} if truth else {}
    motions |= {name: circle((cx, cy), radius, period) for name, (cx, cy, radius, period) in circles.items()}
    faults = [_untrack(text) for text in args.untrack]
    unknown = sorted({name for name, _, _ in faults} - set(motions))
    if unknown:
        raise ConfigError(f"--untrack: no rigid body named {unknown[0]!r}")
    motive = FakeMotive(motions, port=args.port, up_axis=args.up_axis, omit_untracked=args.omit_untracked).start()
    started = time.monotonic()
    timers = [threading.Timer(begin, motive.untrack, (name, length)) for name, begin, length in faults]
    if args.stop_at is not None:
        timers.append(threading.Timer(args.stop_at, motive.stop_stream))
    for timer in timers:
        timer.daemon = True
        timer.start()
    host, port = motive.address
    print(f"swarmrt fake-mocap: NatNet 3.1 unicast on {host}:{port}, {len(motions)} rigid bodies "
          f"({', '.join(motions)}), {args.up_axis.upper()}-up", file=sys.stderr, flush=True)
    try:
        while not stop.wait(0.2):
            if args.duration is not None and time.monotonic() - started >= args.duration:
                break
    finally:
        for timer in timers:
            timer.cancel()
        motive.close()
        if truth is not None:
            truth.close()
    print(f"swarmrt fake-mocap: {motive.counters.frames} frames sent", file=sys.stderr)
    return 0


def add_commands(commands: argparse._SubParsersAction) -> None:
    fake = commands.add_parser("fake-mocap", help="a NatNet (OptiTrack Motive) server emulator on 127.0.0.1, unicast, 120 Hz")
    fake.add_argument("--port", type=int, default=1510, help="command port on 127.0.0.1 (default 1510; 0 picks a free one)")
    fake.add_argument("--up-axis", choices=("y", "z"), default="y", help="the capture frame it streams (Motive's default: y)")
    fake.add_argument("--body", action="append", default=[], metavar="NAME",
                      help="a rigid body following the true pose of NAME from --truth-port, repeatable")
    fake.add_argument("--truth-port", type=int, metavar="PORT",
                      help="receive true poses (blabbermouth's UDP pose stream, e.g. from fake-khepera --truth-to) on 127.0.0.1:PORT")
    fake.add_argument("--circle", action="append", default=[], metavar="NAME=CX,CY,R,PERIOD",
                      help="a scripted rigid body driving circles (m, s), repeatable")
    fake.add_argument("--untrack", action="append", default=[], metavar="NAME@START+DURATION",
                      help="NAME goes untracked START s after the start for DURATION s, repeatable")
    fake.add_argument("--omit-untracked", action="store_true", help="leave untracked bodies out of frames (default: flag them)")
    fake.add_argument("--stop-at", type=float, metavar="S", help="the stream stops S s after the start (the command port still answers)")
    fake.add_argument("--duration", type=float, help="exit after this many seconds")
    fake.set_defaults(handler=cmd_fake_mocap)
