"""A wall-clock limit on one robot's step: a script that never returns fails its robot, not its process.

`StepLimit(seconds)` is a context manager around a step (the inbox's listeners and conflict
rules, the script's hooks). Past `seconds` of wall time, SIGALRM raises `StepTimeLimit` in
whatever Python code is running then, which the runtime handles as the script raising: the
robot fails and stops, the swarm goes on. Signals reach the main thread only, so elsewhere
(a thread of the caller's) there is no limit. Code stuck in C without returning to Python
(a numpy call that never ends) is not interrupted either.
"""

from __future__ import annotations

import _signal  # getsignal without signal's enum conversion, a tenth of its cost: it runs every step
import signal
import threading
from types import FrameType, TracebackType


class StepTimeLimit(Exception):
    """A robot's step took longer than its limit (run.step_time_limit)."""


class StepLimit:
    def __init__(self, seconds: float | None) -> None:
        self.seconds = seconds
        self._armed = False

    def __enter__(self) -> StepLimit:
        if self.seconds is not None and threading.get_ident() == threading.main_thread().ident:
            if _signal.getsignal(signal.SIGALRM) is not _on_alarm:
                signal.signal(signal.SIGALRM, _on_alarm)
            _current[0] = self
            self._armed = True
            signal.setitimer(signal.ITIMER_REAL, self.seconds)
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None, trace: TracebackType | None) -> None:
        if self._armed:
            self._armed = False  # first: an alarm that lands from here on is ignored (_on_alarm)
            signal.setitimer(signal.ITIMER_REAL, 0)


_current: list[StepLimit | None] = [None]  # the limit armed last (one step at a time per process)


def _on_alarm(signum: int, frame: FrameType | None) -> None:
    limit = _current[0]
    if limit is not None and limit._armed:
        raise StepTimeLimit(f"the step took longer than {limit.seconds:g} s of wall time (run.step_time_limit)")
