"""What every live process does the same way: die with its launcher, learn the start time, sleep to a deadline."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from typing import Any

import zenoh

from swarmrt.config import Config, ConfigError, first_difference, run_values
from swarmrt.drivers.live import wire
from swarmrt.drivers.live.session import WAIT_NOTICE, Keys
from swarmrt.lifetime import signal_on_parent_death

# Set by the launcher in its children's environment: the launcher's pid.
LAUNCHER_PID_ENV = "SWARMRT_LAUNCHER_PID"
# How often a process waiting for the start asks the launcher again.
_START_POLL = 0.1
# A process whose clock is off the launcher's by more than this share of a control period
# is refused: every process sleeps to the start epoch on its own clock (sleep_until).
CLOCK_TOLERANCE = 0.1


def die_with_launcher() -> None:
    """If started by a launcher, get SIGTERM when it dies (Linux), so no process outlives it."""
    launcher = os.environ.get(LAUNCHER_PID_ENV)
    if launcher is None or not signal_on_parent_death(signal.SIGTERM):
        return
    if os.getppid() != int(launcher):  # the launcher died before prctl took effect
        os.kill(os.getpid(), signal.SIGTERM)


def said_as(who: str) -> str | None:
    """`who`, for the waiting notices of a process started by hand; None in a launch, whose launcher
    says what its processes wait for (a hundred robots would each say it at start-up)."""
    return None if LAUNCHER_PID_ENV in os.environ else who


def wait_for_start(session: zenoh.Session, keys: Keys, stop: threading.Event, who: str | None = None) -> dict | None:
    """The run's start message ({"epoch": s, "duration": s or None}) from the launcher; None if stopped first.
    With `who`, a wait past WAIT_NOTICE s is said once on stderr (a process started by hand, no launcher).

    A launcher's reply also says its clock ("now"); the start then gets "clock_offset": the
    (least, most) the launcher's clock can be ahead of this one's, from when it was asked and
    when it answered (check_same_run)."""
    since, said = time.monotonic(), who is None
    while not stop.is_set():
        if not said and time.monotonic() - since >= WAIT_NOTICE:
            said = True
            print(f"{who}: waiting for the run's start from its launcher (without one, give --start now or --start EPOCH)",
                  file=sys.stderr, flush=True)
        asked = time.time()
        for reply in session.get(keys.start, timeout=1.0):
            answered = time.time()
            if reply.ok is None:
                continue
            try:
                start = wire.decode_map(reply.ok.payload.to_bytes())
            except wire.BadPayload:
                continue
            if isinstance(start.get("epoch"), float):
                if isinstance(start.get("now"), float):
                    start["clock_offset"] = (start["now"] - answered, start["now"] - asked)
                return start
        stop.wait(_START_POLL)
    return None


class StopWhenTold:
    """Sets `stop` when the launcher says the run ends early (`stop` key, {"why": text, "launch": id}).

    Once this process has its start (`follow`), only its own launch's word counts: the start and
    the stop carry the launch's id, and a stop of another launch that reached this hub is ignored.
    `who`, if given (a process started by hand, which no signal of the launcher reaches), says on
    stderr that it stops, with the launcher's reason."""

    def __init__(self, session: zenoh.Session, keys: Keys, stop: threading.Event, who: str | None) -> None:
        self._stop, self._who = stop, who
        self._launch: Any = None
        self._subscriber = session.declare_subscriber(keys.stop, self._on_stop)

    def follow(self, start: dict) -> None:
        """From now on obey only the launch that gave `start`."""
        self._launch = start.get("launch")

    def undeclare(self) -> None:
        self._subscriber.undeclare()

    def _on_stop(self, sample: zenoh.Sample) -> None:
        try:
            told = wire.decode_map(sample.payload.to_bytes())
        except wire.BadPayload:
            told = {}
        if self._launch is not None and told.get("launch") != self._launch:
            return
        if self._who is not None and not self._stop.is_set():
            why = told.get("why")
            print(f"{self._who}: stopping, the launch said so" + (f" ({why})" if isinstance(why, str) else ""),
                  file=sys.stderr, flush=True)
        self._stop.set()


def check_same_run(start: dict, who: str, config: Config, script: str | None = None) -> None:
    """ConfigError unless this process's config (and script SHA-256) are those the launcher's start
    carries, and its clock is the launcher's within CLOCK_TOLERANCE of a control period: a process
    started by hand elsewhere with another --config, --set or script would run another experiment
    in the same swarm, and one on a clock that is off steps out of phase with the rest. A start
    without them (given with --start) is not checked."""
    if "config" in start:
        mine = run_values(config)
        key = first_difference(mine, start["config"])
        if key is not None:
            here, there = (_value_at(values, key) for values in (mine, start["config"]))
            raise ConfigError(f"{who}: its configuration is not the launch's: {key} is {here!r} here, {there!r} in the launch; "
                              "start it with the launch's --config file and --set options, as the command the launch printed")
    if script is not None and "script" in start and start["script"] != script:
        raise ConfigError(f"{who}: its script is not the launch's (another SHA-256): copy the launch's script to this machine")
    if "clock_offset" in start:  # after the config: its rate sets the tolerance
        least, most = start["clock_offset"]
        tolerance = CLOCK_TOLERANCE / config.run.rate
        if least > tolerance or most < -tolerance:  # off by more than the tolerance, however long the reply took
            off = least if least > 0 else -most
            raise ConfigError(f"{who}: this machine's clock is {off * 1e3:.0f} ms {'behind' if least > 0 else 'ahead of'} the launch's "
                              f"(more than {tolerance * 1e3:g} ms, a tenth of a control period): every process steps on its own "
                              "clock, so synchronise this machine's clock with the launch's (NTP or chrony) and start it again")


def _value_at(values: Any, key: str) -> Any:
    for name in key.split("."):
        values = values.get(name) if isinstance(values, dict) else None
    return values


def sleep_until(deadline: float, stop: threading.Event) -> None:
    """Sleep until wall time `deadline` (time.time()) or until `stop` is set."""
    remaining = deadline - time.time()
    if remaining > 0:
        stop.wait(remaining)
