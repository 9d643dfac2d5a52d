"""What every swarmrt command line shares: config overrides, the summary print-out, errors as exit status 2, stopping on a signal."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path
from typing import Any, Callable

from swarmrt.bundled import RUN_CONFIGS, Kind
from swarmrt.config import ConfigError
from swarmrt.runtime import ScriptError


def file_or_builtin(kind: Kind) -> Callable[[str], Path]:
    """An argparse `type`: a file path, or the name of a bundled file of `kind` (see swarmrt.bundled)."""

    def resolve(argument: str) -> Path:
        try:
            return kind.resolve(argument)
        except ConfigError as error:
            raise argparse.ArgumentTypeError(str(error)) from None

    resolve.__name__ = kind.noun  # argparse names the type in its messages
    return resolve


def add_run_options(parser: argparse.ArgumentParser) -> None:
    """What every run takes (`sim`, `launch`, `demo`): size, duration, seed, config file, overrides, output directory."""
    parser.add_argument("--robots", type=int, help="number of robots (run.robots)")
    parser.add_argument("--duration", type=float, help="seconds to run (run.duration)")
    parser.add_argument("--seed", type=int, help="seed of every random choice (run.seed)")
    parser.add_argument("--config", type=file_or_builtin(RUN_CONFIGS), help=f"TOML configuration file, or a built-in one ({', '.join(RUN_CONFIGS.names())})")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key, e.g. link.loss=0.1")
    parser.add_argument("--out", type=Path, help="write summary.json, metrics.csv and figures here")


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def config_overrides(args: argparse.Namespace) -> list[str]:
    """--robots / --duration / --seed (where the command has them) as run.* overrides, then every --set."""
    picked = {"run.robots": getattr(args, "robots", None), "run.duration": getattr(args, "duration", None), "run.seed": getattr(args, "seed", None)}
    return [f"{key}={value}" for key, value in picked.items() if value is not None] + list(args.set)


def print_summary(summary: dict[str, Any]) -> None:
    width = max(map(len, summary))
    for key, value in summary.items():
        shown = f"{value:.4g}" if isinstance(value, float) else value
        print(f"  {key:<{width}}  {shown}")


def run_handler(handler: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """Run a subcommand; a bad config or script is one line on stderr and exit status 2, Ctrl-C is 130."""
    # A process started in the background by a shell without job control (`cmd &` in a script,
    # nohup) inherits SIGINT ignored, and Python then never raises KeyboardInterrupt: a
    # `kill -INT` would be lost and a launch would run on to its end. Ctrl-C means stop, always.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return handler(args)
    except (ConfigError, ScriptError) as error:
        print(f"swarmrt: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("swarmrt: interrupted", file=sys.stderr)
        return 130


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM, for a process that serves until told to stop (it then ends its loop and exits cleanly)."""
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    return stop
