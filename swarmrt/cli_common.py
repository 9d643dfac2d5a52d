"""What every swarmrt command line shares: config overrides, the summary print-out, errors as exit status 2, stopping on a signal."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any, Callable, NoReturn, Sequence

from pydantic import ValidationError

from swarmrt.bundled import RUN_CONFIGS, Kind
from swarmrt.config import ConfigError, RunConfig
from swarmrt.runtime import ScriptError


class Parser(argparse.ArgumentParser):
    """swarmrt's ArgumentParser: a usage error is one line on stderr naming the (sub)command and its --help, exit status 2.

    `add_subparsers` makes subparsers of their parent's class, so a top-level `Parser` makes every
    subcommand's parser one too, wherever the subcommand is registered.
    """

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")

    def parse_args(self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None) -> argparse.Namespace:  # type: ignore[override]
        # argparse hands the arguments a subcommand does not know back to the top-level parser,
        # which would name itself: the subcommand they were given to says it.
        namespace, extras = self.parse_known_args(args, namespace)
        if extras:
            self._chosen(namespace).error(f"unrecognized arguments: {' '.join(extras)}")
        return namespace

    def _chosen(self, namespace: argparse.Namespace) -> argparse.ArgumentParser:
        """The innermost subcommand's parser that `namespace` went through (this one without subcommands)."""
        parser: argparse.ArgumentParser = self
        while True:
            commands = [action for action in parser._actions if isinstance(action, argparse._SubParsersAction)]
            chosen = commands[0].choices.get(getattr(namespace, commands[0].dest, None)) if commands else None
            if chosen is None:
                return parser
            parser = chosen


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
    parser.add_argument("--out", type=Path, help="write summary.json and metrics.csv here (sim: the figures too)")


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


# The options that set a key of the run config: --robots N is run.robots = N.
RUN_OPTIONS = ("robots", "duration", "seed")


def config_overrides(args: argparse.Namespace) -> list[str]:
    """--robots / --duration / --seed (where the command has them) as run.* overrides, then every --set.

    Each option's value is checked here against its run.* key, so a bad one is reported as the
    option the user typed (`--robots 0: ...`), not as a --set they never gave.
    """
    overrides = []
    for option in RUN_OPTIONS:
        value = getattr(args, option, None)
        if value is None:
            continue
        try:
            RunConfig.model_validate({option: value})
        except ValidationError as error:
            raise ConfigError(f"--{option} {value:g}: {error.errors()[0]['msg']}") from None
        overrides.append(f"run.{option}={value}")
    return overrides + list(args.set)


def print_summary(summary: dict[str, Any]) -> None:
    width = max(map(len, summary))
    for key, value in summary.items():
        shown = f"{value:.4g}" if isinstance(value, float) else value
        print(f"  {key:<{width}}  {shown}")


def pose_note(recorder: Any, summary: dict[str, Any]) -> str | None:
    """A note when robots were stopped for a world-frame set_velocity without a pose: simulated
    ones without world.positioning (the world's swarm metric velocity_without_pose) and real ones
    whose bridge had no pose (live_link's link_velocity_without_pose); None when none were."""
    _, simulated = recorder.series("velocity_without_pose")
    stopped = int(simulated[-1] if simulated else 0) + summary.get("live_link", {}).get("link_velocity_without_pose", 0)
    if not stopped:
        return None
    return (f"{stopped} robot steps commanded a world-frame set_velocity without a pose (world.positioning = false, or a "
            "real robot's motion capture lost it): those robots stood still, as a real robot does; steer with "
            'frame="body" or set_wheels, or give the robots a pose (docs/worlds.md#without-positioning)')


def run_handler(handler: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """Run a subcommand; a bad config or script is one line on stderr and exit status 2, Ctrl-C is 130."""
    # A process started in the background by a shell without job control (`cmd &` in a script,
    # nohup) inherits SIGINT ignored, and Python then never raises KeyboardInterrupt: a
    # `kill -INT` would be lost and a launch would run on to its end. Ctrl-C means stop, always.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        code = handler(args)
        sys.stdout.flush()  # here, where a reader that went away (`| head`) is caught, not at exit
        return code
    except (ConfigError, ScriptError) as error:
        print(f"swarmrt: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("swarmrt: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `swarmrt sweep --list | head -1`: the reader has what it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # nor a second error at exit's flush
        return 128 + signal.SIGPIPE  # as a program the signal ended (`set -o pipefail` sees it)


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM, for a process that serves until told to stop (it then ends its loop and exits cleanly)."""
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    return stop
