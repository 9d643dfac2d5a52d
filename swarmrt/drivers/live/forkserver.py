"""A fork server for live processes: one template imports everything once, each process is a fork of it.

A robot process spends about a CPU-second importing numpy, zenoh, pydantic, the
runtime and its script's libraries; a hundred of them starting together on a
small machine take a minute. The launcher instead starts one template process
(`python -m swarmrt.drivers.live.forkserver SCRIPT`) that imports all that (and
the hub's and the world's modules) and loads the script once (so its imports
are loaded too), then forks one child per process on request: the hub, the
world and every robot. A child shares nothing that matters with its siblings:
after the fork it runs `swarmrt robot ...` (or `hub`, `world`) exactly as the
command line would, so a robot loads its own instance of the script module,
builds its own runtime and opens its own Zenoh session (the template never
opens one, and has no other threads, so forking it is safe).

Protocol on the template's stdin / stdout, one JSON object per line:
launcher -> template `{"argv": [...], "env": {...}}` (the arguments of
`swarmrt.drivers.live.cli`); template -> launcher `{"pid": P}` per fork and
`{"exit": P, "code": C}` when a child ends (the template is the children's
parent and reaps them). The template exits when its stdin closes, after
SIGTERM (then SIGKILL) to the children still running; it gets SIGTERM itself if the launcher
dies, and its children get SIGTERM if it dies.
"""

from __future__ import annotations

import gc
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import IO

from swarmrt.drivers.live.process import LAUNCHER_PID_ENV

# How often the template looks for ended children while waiting for requests.
_REAP_PERIOD = 0.05
_END_GRACE = 2.0  # s a child gets to end after SIGTERM when the template ends


class ForkedProcess:
    """A process forked by the template, with the part of `subprocess.Popen`'s interface the launcher uses."""

    def __init__(self, pid: int, server: ForkServer) -> None:
        self.pid = pid
        self._server = server

    @property
    def returncode(self) -> int | None:
        return self._server.exit_codes.get(self.pid)

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.returncode is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(f"forked process {self.pid}", timeout)
            self._server.exited.wait(0.05)
        return self.returncode

    def send_signal(self, signum: int) -> None:
        if self.returncode is None:  # a reaped pid may already belong to another process
            os.kill(self.pid, signum)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class ForkServer:
    """The launcher's side: starts the template, asks it for robot processes, learns their exits."""

    def __init__(self, script: str | Path, env: dict[str, str], preload_rerun: bool = False) -> None:
        command = [sys.executable, "-m", "swarmrt.drivers.live.forkserver", str(script), *(["--rerun"] if preload_rerun else [])]
        # New session: a Ctrl-C reaches the launcher only, which then stops the processes in order.
        self.process = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, start_new_session=True, text=True)
        self.exit_codes: dict[int, int] = {}
        self.exited = threading.Event()  # pulsed at every exit
        self._pids: list[int] = []
        self._pid_arrived = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def fork(self, argv: list[str], env: dict[str, str], timeout: float = 60.0) -> ForkedProcess:
        """A new child running `swarmrt.drivers.live.cli` with `argv` in environment `env`."""
        with self._pid_arrived:
            count = len(self._pids)
            self.process.stdin.write(json.dumps({"argv": argv, "env": env}) + "\n")
            self.process.stdin.flush()
            if not self._pid_arrived.wait_for(lambda: len(self._pids) > count or self.process.poll() is not None, timeout):
                raise RuntimeError(f"the fork server did not answer within {timeout:g} s")
            if len(self._pids) == count:
                raise RuntimeError(f"the fork server exited with status {self.process.returncode}")
            return ForkedProcess(self._pids[count], self)

    def close(self) -> None:
        """End the template (it SIGTERMs children still running) and wait for it."""
        if self.process.stdin and not self.process.stdin.closed:
            try:
                self.process.stdin.close()
            except BrokenPipeError:
                pass
        try:
            self.process.wait(5.0)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self._reader.join(1.0)

    def _read(self) -> None:
        for line in self.process.stdout:
            message = json.loads(line)
            if "pid" in message:
                with self._pid_arrived:
                    self._pids.append(message["pid"])
                    self._pid_arrived.notify_all()
            elif "exit" in message:
                self.exit_codes[message["exit"]] = message["code"]
                self.exited.set()
                self.exited.clear()
        with self._pid_arrived:
            self._pid_arrived.notify_all()


# -- the template process ---------------------------------------------------------------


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


def _child(argv: list[str], env: dict[str, str], control: tuple[int, int]) -> None:
    """In the fork: become the process `argv` asks for (robot, hub, world) and never return."""
    code = 1
    try:
        os.setsid()
        devnull = os.open(os.devnull, os.O_RDWR)
        for fd in control:  # the template's pipes to the launcher; robots' stdout is thrown away, as before
            os.dup2(devnull, fd)
        os.close(devnull)
        sys.stdin = open(os.devnull)
        sys.stdout = open(os.devnull, "w")
        for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGCHLD):
            signal.signal(signum, signal.SIG_DFL)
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
                pid = os.fork()
                if pid == 0:
                    _child(request["argv"], request["env"], control)
                children.add(pid)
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
