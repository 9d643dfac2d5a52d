"""A wall-clock limit on one robot's step: a script that never returns fails its robot, not its process.

`StepLimit(seconds)` is a context manager around a step (the inbox's listeners and conflict
rules, the script's hooks). Past `seconds` of wall time, SIGALRM raises `StepTimeLimit` in
whatever Python code is running then, which the runtime handles as the script raising: the
robot fails and stops, the swarm goes on. Signals reach the main thread only, so elsewhere
(a thread of the caller's) there is no limit. Code stuck in C without returning to Python
(a numpy call that never ends) is not interrupted either.

The process may have an alarm of its own (a test runner's timeout, a program embedding the
simulator): a step keeps it. Its handler is called for its alarm during a step and is back in
place between steps; the time left on its timer runs on after the step, and one that fell due
during the step fires when the step ends. An alarm of a limit that lands just after its step
ended (the step took the whole limit) is dropped, never passed on.

A driver that steps many robots one after another wraps them in `shared_timer()`: their limits
then share one timer, armed by the first step and re-armed only when it fires during a step that
still has time left, so a step costs no system call (two per step were most of a step limit's
cost). A process with an alarm of its own keeps the exact per-step timers above.
"""

from __future__ import annotations

import _signal  # getsignal without signal's enum conversion, a tenth of its cost: it runs every step
import os
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType, TracebackType
from typing import Any


class StepTimeLimit(Exception):
    """A robot's step took longer than its limit (run.step_time_limit)."""


class StepLimit:
    def __init__(self, seconds: float | None) -> None:
        self.seconds = seconds
        self._armed = False
        self._shared = False  # this step's limit is on the shared timer (shared_timer)
        self._mine_at = 0.0  # when this step's limit falls due (monotonic)
        self._outer_at = 0.0  # when the process's own alarm falls due; 0.0: it has none
        self._outer_interval = 0.0

    def __enter__(self) -> StepLimit:
        if self.seconds is None:
            return self
        if _sharing[0] == threading.get_ident():
            if _signal.getsignal(signal.SIGALRM) is not _on_alarm:  # a script replaced it (the usual step: no call)
                _take_alarm()
            self._mine_at = time.monotonic() + self.seconds
            _current[0] = self
            self._armed = self._shared = True
            due = _timer_at[0]
            if not due or due > self._mine_at:  # idle, or set for a longer limit: set for this one
                signal.setitimer(signal.ITIMER_REAL, self.seconds)
                _timer_at[0] = self._mine_at
        elif threading.get_ident() == threading.main_thread().ident:
            _take_alarm()
            _current[0] = self
            self._armed = True
            delay, self._outer_interval = signal.setitimer(signal.ITIMER_REAL, self.seconds)
            _outer_pending[0] = False  # its time left, if any, is in `delay`: this step keeps it
            if delay > 0.0:  # rare: only a process with an alarm of its own reads the clock
                now = time.monotonic()
                self._mine_at, self._outer_at = now + self.seconds, now + delay
                if delay < self.seconds:
                    signal.setitimer(signal.ITIMER_REAL, delay)
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None, trace: TracebackType | None) -> None:
        if self._armed:
            self._armed = False  # first: an alarm that lands from here on is not this limit's (_on_alarm)
            if self._shared:  # the timer runs on for the next step; shared_timer stops it
                self._shared = False
                return
            signal.setitimer(signal.ITIMER_REAL, 0)
            if self._outer_at:
                # One that fell due meanwhile fires now, as it would have without the step.
                signal.setitimer(signal.ITIMER_REAL, max(self._outer_at - time.monotonic(), 1e-6), self._outer_interval)
                self._outer_at = 0.0
                _outer_pending[0] = True
            _give_alarm_back()

    def _outer_fell_due(self) -> bool:
        """Whether the alarm now is the process's own, due before this limit; if so the timer is
        set again for what is due next."""
        if not self._outer_at:
            return False
        now = time.monotonic()
        if now >= self._mine_at:
            return False
        self._outer_at = self._outer_at + self._outer_interval if self._outer_interval else 0.0
        signal.setitimer(signal.ITIMER_REAL, max(min(self._mine_at, self._outer_at or self._mine_at) - now, 1e-6))
        return True

    def _exceeded(self) -> StepTimeLimit:
        return StepTimeLimit(f"the step took longer than {self.seconds:g} s of wall time (run.step_time_limit)")


_current: list[StepLimit | None] = [None]  # the limit armed last (one step at a time per process)
_sharing = [0]  # the thread whose steps share one timer (shared_timer), 0 for none
_timer_at = [0.0]  # while shared: when the timer fires (monotonic), 0.0 if it is not running
_outer_handler: list[Any] = [signal.SIG_DFL]  # the process's own SIGALRM handler, kept for its alarms
_outer_pending = [False]  # the timer runs for the process's own alarm, set again after a step


def _on_alarm(signum: int, frame: FrameType | None) -> None:
    limit = _current[0]
    if _sharing[0]:
        _timer_at[0] = 0.0
        if limit is None or not (limit._armed and limit._shared):
            return  # between two steps: the limit of the one before, which ended in time
        left = limit._mine_at - time.monotonic()
        if left > 0.0:  # set by an earlier step: this one has time left
            signal.setitimer(signal.ITIMER_REAL, left)
            _timer_at[0] = limit._mine_at
            return
        raise limit._exceeded()
    if limit is not None and limit._armed:
        if not limit._outer_fell_due():
            raise limit._exceeded()
    elif _outer_pending[0]:
        _outer_pending[0] = False
    else:
        return  # the limit of a step that has just ended: not the process's
    handler = _outer_handler[0]
    if callable(handler):
        handler(signum, frame)
    elif handler == signal.SIG_DFL:  # SIGALRM's default action ends the process: so it does
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGALRM)


@contextmanager
def shared_timer() -> Iterator[None]:
    """The steps taken within it, one after another in this thread, share one timer (module docstring).

    Where steps cannot share it, each keeps its own: off the main thread (no limit there), within
    another shared_timer, or while the process's own alarm runs (its time left must be kept).
    """
    if _sharing[0] or threading.get_ident() != threading.main_thread().ident or signal.getitimer(signal.ITIMER_REAL)[0] > 0.0:
        yield
        return
    _take_alarm()
    _sharing[0] = threading.get_ident()
    try:
        yield
    finally:
        _sharing[0] = 0  # first: an alarm that lands from here on is a step's that has ended (_on_alarm drops it)
        if _timer_at[0]:
            _timer_at[0] = 0.0
            signal.setitimer(signal.ITIMER_REAL, 0)
        _give_alarm_back()


def _take_alarm() -> None:
    """This module's SIGALRM handler in place for a step, the process's own kept for its alarms
    (also one a script set during a run of steps)."""
    handler = _signal.getsignal(signal.SIGALRM)
    if handler is not _on_alarm:
        _outer_handler[0] = handler
        signal.signal(signal.SIGALRM, _on_alarm)


def _give_alarm_back() -> None:
    """The process's own handler back in place between steps; with none (the default, which would
    end the process) this module's stays, to drop a limit's alarm that lands late."""
    handler = _outer_handler[0]
    if handler is not None and handler != signal.SIG_DFL:
        signal.signal(signal.SIGALRM, handler)
