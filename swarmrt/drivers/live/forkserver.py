"""A fork server for live processes: one template imports everything once, each process is a fork of it.

A robot process spends about a CPU-second importing numpy, zenoh, pydantic, the
runtime and its script's libraries; a hundred of them starting together on a
small machine take a minute. The launcher instead starts one template process
(`python -m swarmrt.drivers.live.template SCRIPT`) that imports all that (and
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

This module is the launcher's side (`ForkServer`); the template is a program of its own
(`swarmrt.drivers.live.template`), so that neither imports the other.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path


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
            try:
                os.kill(self.pid, signum)
            except ProcessLookupError:
                pass  # it has just ended; the template's word of its exit is on its way (as Popen.send_signal)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class ForkServer:
    """The launcher's side: starts the template, asks it for robot processes, learns their exits."""

    def __init__(self, script: str | Path, env: dict[str, str], preload_rerun: bool = False) -> None:
        command = [sys.executable, "-m", "swarmrt.drivers.live.template", str(script), *(["--rerun"] if preload_rerun else [])]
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
