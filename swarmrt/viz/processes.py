"""The Rerun processes swarmrt starts: a collector that saves, the native viewer, the web viewer.

Every one of them is the `rerun` command-line binary shipped with rerun-sdk, started
with an explicit loopback bind (the binary listens on every interface unless told otherwise, and the
Python SDK's `serve_grpc` / `spawn` offer no bind address) and with Rerun's usage
analytics off (see `rerun_environment`).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import TracebackType
from urllib.parse import quote

from swarmrt.lifetime import signal_on_parent_death

LOOPBACK = "127.0.0.1"
_READY_TIMEOUT = 10.0  # s a fresh rerun process gets to open its port
_STOP_TIMEOUT = 5.0  # s a rerun process gets to write its file after SIGINT
_WRITTEN_QUIET = 0.5  # s a collector's file must keep its size before the collector is stopped
_WRITTEN_TIMEOUT = 10.0  # s the longest a closing collector waits for its file to keep its size
_WRITTEN_POLL = 0.05  # s between two looks at the file's size


def rerun_environment() -> dict[str, str]:
    """This process's environment with Rerun's usage analytics off, for every rerun process we start.

    rerun 0.41 has no dedicated opt-out variable: the documented opt-out is the per-user
    config written by `rerun analytics disable`. Its analytics pipeline, however, switches
    itself off whenever `CI` is set (crates/utils/re_analytics native pipeline), unless
    `FORCE_RERUN_ANALYTICS` forces it on; so we set the one and drop the other, which
    turns analytics off for our children without touching the user's config.
    """
    environment = {name: value for name, value in os.environ.items() if name != "FORCE_RERUN_ANALYTICS"}
    environment["CI"] = "1"
    return environment


def rerun_executable() -> str:
    """Path of the `rerun` binary bundled with rerun-sdk (the `rerun` script on PATH only wraps it)."""
    import rerun_cli

    binary = Path(rerun_cli.__file__).with_name("rerun.exe" if sys.platform.startswith("win") else "rerun")
    if not binary.exists():
        raise FileNotFoundError(f"rerun binary not found at {binary}; is rerun-sdk installed?")
    return str(binary)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind((LOOPBACK, 0))
        return probe.getsockname()[1]


def grpc_url(port: int) -> str:
    """The address an SDK logs to (`GrpcSink`) for a rerun gRPC server on 127.0.0.1:port."""
    return f"rerun+http://{LOOPBACK}:{port}/proxy"


def _wait_for_port(process: subprocess.Popen, port: int) -> None:
    deadline = time.monotonic() + _READY_TIMEOUT
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"rerun exited with status {process.returncode} before opening port {port}")
        try:
            with socket.create_connection((LOOPBACK, port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    stop(process)
    raise TimeoutError(f"rerun did not open port {port} within {_READY_TIMEOUT} s")


def start_rerun(arguments: list[str], port: int, *, detached: bool = False, owned: bool = False) -> subprocess.Popen:
    """Start `rerun --bind 127.0.0.1 --port PORT ARGUMENTS` and wait until it listens.

    `detached` puts it in its own session, out of reach of the terminal's Ctrl-C: a viewer
    then outlives swarmrt, a collector lives until its owner stops it. Either way the
    caller owns a process it did not leave to the user and must `stop` it. `owned`: it gets
    SIGINT (it finishes its file) when the thread that started it ends, even by SIGKILL.
    """
    command = [rerun_executable(), "--bind", LOOPBACK, "--port", str(port), *arguments]
    process = subprocess.Popen(
        command,
        env=rerun_environment(),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=detached,
        preexec_fn=_finish_with_owner if owned else None,
    )
    _wait_for_port(process, port)
    return process


def _finish_with_owner() -> None:
    signal_on_parent_death(signal.SIGINT)


def stop(process: subprocess.Popen) -> None:
    """Stop one rerun process we started: SIGINT (it finishes its file), then SIGKILL if it hangs."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(_STOP_TIMEOUT)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
            # Never silent: a collector killed here may not have written its last rows.
            print(f"swarmrt: rerun (pid {process.pid}) did not exit within {_STOP_TIMEOUT:g} s of SIGINT and was killed; "
                  "a file it was saving may miss its last rows", file=sys.stderr)


def _wait_until_written(path: Path) -> None:
    """Return once `path` has kept its size for _WRITTEN_QUIET s (at most _WRITTEN_TIMEOUT s).

    A collector writes what it receives as it comes, but SIGINT drops what it has received
    and not yet written: stopped the moment its last sender's flush returned, it lost up to
    5 % of the rows sent last (3 bursts of 600,000 rows lost 22,000, 0 and 32,000).
    """
    def size() -> int:
        try:
            return path.stat().st_size
        except FileNotFoundError:  # nothing received yet
            return -1

    last, since, deadline = size(), time.monotonic(), time.monotonic() + _WRITTEN_TIMEOUT
    while time.monotonic() - since < _WRITTEN_QUIET:
        if time.monotonic() > deadline:
            print(f"swarmrt: {path} was still growing {_WRITTEN_TIMEOUT:g} s after its senders closed; "
                  "stopping its collector anyway", file=sys.stderr)
            return
        time.sleep(_WRITTEN_POLL)
        now = size()
        if now != last:
            last, since = now, time.monotonic()


class Collector:
    """One gRPC server on 127.0.0.1 that every process of a live run logs into; it saves one .rrd.

    Processes join by logging with the same application id and recording id to `url`
    (see `swarmrt.viz.rerun_sink.open_recording(..., grpc_urls=[collector.url])`).
    Use as a context manager, or call `close()`: the file is complete once it returns.
    It runs in its own session, so a Ctrl-C reaches only its owner, which closes it after
    the processes logging into it have flushed (else their last rows would be lost).
    """

    def __init__(self, rrd: str | Path, port: int | None = None) -> None:
        self.rrd = Path(rrd)
        self.rrd.parent.mkdir(parents=True, exist_ok=True)
        self.port = port if port is not None else free_port()
        self.process = start_rerun(["--save", str(self.rrd)], self.port, detached=True, owned=True)

    @property
    def url(self) -> str:
        return grpc_url(self.port)

    @property
    def pid(self) -> int:
        return self.process.pid

    def close(self) -> None:
        """Stop the collector once it has written everything sent to it: call it after every sender flushed."""
        if self.process.poll() is None:
            _wait_until_written(self.rrd)
        stop(self.process)

    def __enter__(self) -> "Collector":
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None, trace: TracebackType | None) -> None:
        self.close()


def spawn_viewer(port: int | None = None) -> tuple[subprocess.Popen, str]:
    """The native viewer (desktop), listening on 127.0.0.1; returns (process, gRPC url to log to)."""
    port = port if port is not None else free_port()
    return start_rerun([], port, detached=True), grpc_url(port)


def serve_web_viewer(grpc_port: int | None = None, web_port: int | None = None) -> tuple[subprocess.Popen, str, str]:
    """The web viewer and its gRPC server, both on 127.0.0.1; returns (process, gRPC url, browser address)."""
    grpc_port = grpc_port if grpc_port is not None else free_port()
    web_port = web_port if web_port is not None else free_port()
    process = start_rerun(["--serve-web", "--web-viewer-port", str(web_port)], grpc_port, detached=True)
    _wait_for_port(process, web_port)
    return process, grpc_url(grpc_port), f"http://{LOOPBACK}:{web_port}/?url={quote(grpc_url(grpc_port), safe='')}"


def open_in_viewer(rrd: str | Path, *, web_port: int | None = None) -> int:
    """Show a saved recording, in the foreground, until the viewer closes; returns its exit status.

    With `web_port` the file is served to a browser on 127.0.0.1:web_port instead of opening
    the native viewer, and the address that opens the recording (with its `?url=`) is printed.
    SIGTERM, like Ctrl-C, stops the viewer before this returns (130 or 143).
    """
    path = Path(rrd)
    if not path.is_file():
        raise ValueError(f"rrd: no such recording file: {path}")
    if web_port is not None:
        # Another server on the port would answer our readiness probe: the address printed would
        # be that server's, and rerun would exit a moment later ("Address already in use").
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
                probe.bind((LOOPBACK, web_port))
        except OSError as error:
            raise ValueError(f"--web-port {web_port}: {LOOPBACK}:{web_port} is not free ({error.strerror}); "
                             "choose another port") from None
    grpc_port = free_port()
    web = [] if web_port is None else ["--serve-web", "--web-viewer-port", str(web_port)]
    command = [rerun_executable(), "--bind", LOOPBACK, "--port", str(grpc_port), *web, str(path)]
    environment = rerun_environment()
    # Rerun's own INFO lines name other addresses (a `localhost` one among them): ours is the line to open.
    environment.setdefault("RUST_LOG", "warn")
    stopping = False

    def terminated(signum: int, frame: object) -> None:
        nonlocal stopping
        if not stopping:  # a second SIGTERM (`timeout`, a process group's) while stopping: already on it
            stopping = True
            raise _Terminated

    previous = signal.signal(signal.SIGTERM, terminated)
    process = subprocess.Popen(command, env=environment, stdin=subprocess.DEVNULL)
    try:
        if web_port is not None:
            _wait_for_port(process, web_port)
            print(f"rerun web viewer: open http://{LOOPBACK}:{web_port}/?url={quote(grpc_url(grpc_port), safe='')}  "
                  f"(Ctrl-C or `kill {os.getpid()}` stops it)", flush=True)
        return process.wait()
    except _Terminated:
        return 128 + signal.SIGTERM
    finally:
        stopping = True
        stop(process)
        signal.signal(signal.SIGTERM, previous)


class _Terminated(Exception):
    """SIGTERM reached `open_in_viewer`."""
