"""The fork server's template and stop signals: a stop sent while a child is being forked, before
the child has its own handlers, ends that child by the signal itself, never through the
template's handler (whose sys.exit ran in the child's after-fork hooks and printed a traceback).

Both rules are checked deterministically: the signal is made pending inside the window itself.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest

from swarmrt.drivers.live import template

STOPS = {signal.SIGINT, signal.SIGTERM}


def _blocked_now() -> set[int]:
    return set(signal.pthread_sigmask(signal.SIG_BLOCK, []))


# Run in a fresh interpreter of one thread, as the template is: forked from this test process (xdist's
# threads and those of earlier tests), the child could wait for ever on a lock one of them held.
PENDING_STOP_AT_FORK = """
import os, signal, sys
from swarmrt.drivers.live import template

stops = {signal.SIGINT, signal.SIGTERM}
errors_read, errors_write = os.pipe()
control = os.pipe()
before = signal.pthread_sigmask(signal.SIG_BLOCK, stops)  # as _serve holds them across the fork
try:
    pid = os.fork()
    if pid == 0:  # the child, in the window: the template's handler is still in place
        try:
            os.dup2(errors_write, 2)
            signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
            os.kill(os.getpid(), signal.SIGTERM)  # a launcher's stop arrives now: held back
            template._child(["--help"], {}, control)  # --help would exit 0 if the stop were lost
        finally:
            os._exit(99)
finally:
    signal.pthread_sigmask(signal.SIG_SETMASK, before)
os.close(errors_write)
_, status = os.waitpid(pid, 0)
with os.fdopen(errors_read) as errors:
    print(os.waitstatus_to_exitcode(status), repr(errors.read()))
"""


def test_a_stop_pending_at_fork_ends_the_child_by_the_signal_without_a_traceback() -> None:
    result = subprocess.run([sys.executable, "-c", PENDING_STOP_AT_FORK], capture_output=True, text=True, timeout=60)
    assert result.stdout.split() == [str(-signal.SIGTERM), "''"], result.stdout + result.stderr


def test_the_template_holds_stops_back_only_across_each_fork(monkeypatch: pytest.MonkeyPatch) -> None:
    at_fork: list[set[int]] = []
    real_fork = os.fork

    def fork() -> int:
        at_fork.append(_blocked_now())
        return real_fork()

    monkeypatch.setattr(template.os, "fork", fork)
    monkeypatch.setattr(template, "_child", lambda argv, env, control: os._exit(0))
    requests_read, requests_write = os.pipe()
    os.write(requests_write, (json.dumps({"argv": ["robot"], "env": {}}) + "\n").encode())
    os.close(requests_write)  # then end of requests: _serve returns once it has forked
    replies_read, replies_write = os.pipe()
    with os.fdopen(requests_read) as requests, os.fdopen(replies_write, "w") as replies:
        assert not STOPS & _blocked_now()
        template._serve(requests, replies)
    with os.fdopen(replies_read) as replied:
        first = json.loads(replied.readline())
    assert len(at_fork) == 1 and STOPS <= at_fork[0]
    assert not STOPS & _blocked_now()  # the template takes a stop again at once
    assert first["pid"] > 0
