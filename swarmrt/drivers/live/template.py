"""The template process of the fork server (`swarmrt.drivers.live.forkserver` has the protocol).

`python -m swarmrt.drivers.live.template SCRIPT [--rerun]` imports what every live process
needs and loads SCRIPT once, then forks a child per request; each child runs
`swarmrt.drivers.live.cli` with the arguments it was sent, as the command line would.
"""

from __future__ import annotations

import ctypes
import gc
import json
import os
import select
import signal
import sys
import time
import traceback
from typing import IO

from swarmrt.drivers.live.process import LAUNCHER_PID_ENV

# How often the template looks for ended children while waiting for requests.
_REAP_PERIOD = 0.05
_END_GRACE = 2.0  # s a child gets to end after SIGTERM when the template ends
_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}
_PR_SET_NAME = 15  # prctl option: this thread's (and a single-threaded process's) name


def _preload(script: str, rerun: bool) -> None:
    """Import what every robot needs, and what its script imports (by loading it once)."""
    import numpy  # noqa: F401
    import zenoh  # noqa: F401

    import swarmrt.drivers.live.cli  # noqa: F401  (argument parsing, config: pydantic)
    import swarmrt.drivers.live.hub  # noqa: F401
    import swarmrt.drivers.live.robot_process  # noqa: F401
    import swarmrt.drivers.live.world_process  # noqa: F401
    import swarmrt.worlds.pymunk_world  # noqa: F401
    from swarmrt.runtime import Script, ScriptError

    if rerun:
        import swarmrt.viz.rerun_sink  # noqa: F401
    try:
        Script.load(script)
    except ScriptError:
        pass  # each robot reports it, as it would without the template


def process_name(argv: list[str]) -> str:
    """The name a forked process goes by in ps and top ("swarmrt robot3", "swarmrt hub"): every fork's
    command line is the template's, so its name is what tells them apart (Linux keeps 15 bytes)."""
    name = f"swarmrt {argv[0]}" if argv else "swarmrt"
    if "--id" in argv[:-1]:
        name += argv[argv.index("--id") + 1]
    return name[:15]


def _child(argv: list[str], env: dict[str, str], control: tuple[int, int]) -> None:
    """In the fork: become the process `argv` asks for (robot, hub, world) and never return."""
    code = 1
    try:
        if sys.platform.startswith("linux"):
            ctypes.CDLL(None).prctl(_PR_SET_NAME, process_name(argv).encode(), 0, 0, 0)
        os.setsid()
        devnull = os.open(os.devnull, os.O_RDWR)
        for fd in control:  # the template's pipes to the launcher
            os.dup2(devnull, fd)
        os.close(devnull)
        sys.stdin = open(os.devnull)
        # What a robot's script prints goes to the launcher's stderr; the services' own stdout is not news.
        # Line-buffered: each line one write, so that the lines of many robots do not interleave.
        sys.stdout = open(os.dup(2), "w", buffering=1) if argv[:1] == ["robot"] else open(os.devnull, "w")
        for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGCHLD):
            signal.signal(signum, signal.SIG_DFL)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)  # a stop sent meanwhile ends the child now
        os.environ.clear()
        os.environ.update(env)
        os.environ[LAUNCHER_PID_ENV] = str(os.getppid())  # die with the template, which dies with the launcher
        sys.argv = ["swarmrt", *argv]
        from swarmrt.drivers.live.cli import main

        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else 1
    except BaseException:
        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def _serve(requests: IO[str], replies: IO[str]) -> None:
    children: set[int] = set()
    buffer = ""
    control = (requests.fileno(), replies.fileno())
    try:
        while True:
            readable, _, _ = select.select([requests], [], [], _REAP_PERIOD)
            while children:
                pid, status = os.waitpid(-1, os.WNOHANG)
                if pid == 0:
                    break
                children.discard(pid)
                replies.write(json.dumps({"exit": pid, "code": os.waitstatus_to_exitcode(status)}) + "\n")
                replies.flush()
            if not readable:
                continue
            chunk = os.read(requests.fileno(), 65536).decode()
            if not chunk:
                return  # the launcher closed the pipe (or died)
            buffer += chunk
            while "\n" in buffer:
                line, buffer = buffer.split("\n", 1)
                request = json.loads(line)
                # Held back until the child has its own handlers: the template's (sys.exit) would run in
                # the child's after-fork hooks, which print it as an ignored exception.
                signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
                try:
                    pid = os.fork()
                    if pid == 0:
                        _child(request["argv"], request["env"], control)
                    children.add(pid)
                finally:
                    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)
                replies.write(json.dumps({"pid": pid}) + "\n")
                replies.flush()
    finally:
        _end(children)


def _end(children: set[int]) -> None:
    """SIGTERM to the children still running, SIGKILL to those still up _END_GRACE s later (a
    child that cannot end in time, e.g. a script stuck in a step, must not outlive its launcher)."""
    for signum in (signal.SIGTERM, signal.SIGKILL):
        for pid in children:
            try:
                os.kill(pid, signum)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + _END_GRACE
        while children and time.monotonic() < deadline:
            pid, _ = os.waitpid(-1, os.WNOHANG)
            if pid == 0:
                time.sleep(_REAP_PERIOD)
            children.discard(pid)


def main() -> None:
    from swarmrt.drivers.live.process import die_with_launcher

    die_with_launcher()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # ends _serve, which SIGTERMs the children
    _preload(sys.argv[1], rerun="--rerun" in sys.argv[2:])
    # Everything imported stays out of the children's collections: they never scan it, and its
    # pages stay shared with the template instead of being copied when a collection touches them.
    gc.freeze()
    _serve(sys.stdin, sys.stdout)


if __name__ == "__main__":
    main()
