"""The Rerun servers a run starts (the collector, the web viewer) bind 127.0.0.1 only, and run with analytics off."""

from __future__ import annotations

import subprocess
import sys
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

import swarmrt.viz.processes as processes
from swarmrt.viz.processes import LOOPBACK, Collector, rerun_environment, serve_web_viewer, stop

def _listening_addresses(port: int) -> set[str]:
    """Local IPv4 addresses with a listening TCP socket on `port` (from /proc/net/tcp)."""
    addresses = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        address, port_hex = local.split(":")
        if state == "0A" and int(port_hex, 16) == port:  # 0A = LISTEN
            addresses.add(".".join(str(int(address[i:i + 2], 16)) for i in (6, 4, 2, 0)))
    return addresses


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs /proc/net/tcp to see bind addresses")
def test_the_collector_listens_on_loopback_only(tmp_path):
    # What the processes of a launch log into it, one recording, is checked in test_live_viz.py.
    with Collector(tmp_path / "live.rrd") as collector:
        assert _listening_addresses(collector.port) == {LOOPBACK}
        assert collector.url.startswith(f"rerun+http://{LOOPBACK}:{collector.port}/")
    assert collector.process.poll() is not None


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs /proc/net/tcp to see bind addresses")
def test_web_viewer_listens_on_loopback_only():
    process, url, address = serve_web_viewer()
    try:
        grpc_port = int(url.rsplit(":", 1)[1].split("/")[0])
        web_port = int(address.split(":")[2].split("/")[0])
        assert _listening_addresses(grpc_port) == {LOOPBACK}
        assert _listening_addresses(web_port) == {LOOPBACK}
        assert address.startswith(f"http://{LOOPBACK}:")
    finally:
        stop(process)


def test_children_run_with_analytics_off(monkeypatch):
    monkeypatch.setenv("FORCE_RERUN_ANALYTICS", "1")
    environment = rerun_environment()
    assert environment["CI"] == "1" and "FORCE_RERUN_ANALYTICS" not in environment


def test_a_rerun_process_that_ignores_sigint_is_killed_and_says_so(monkeypatch, capsys):
    """stop() gives a rerun process _STOP_TIMEOUT to finish its file; killing it after that may lose rows, so it says so."""
    monkeypatch.setattr(processes, "_STOP_TIMEOUT", 0.5)
    stubborn = "import signal, sys, time; signal.signal(signal.SIGINT, signal.SIG_IGN); print('ready', flush=True); time.sleep(60)"
    process = subprocess.Popen([sys.executable, "-c", stubborn], stdout=subprocess.PIPE, text=True)
    try:
        assert process.stdout.readline() == "ready\n"  # the handler is in place before the signal comes
        stop(process)
        assert process.returncode == -9
        assert f"rerun (pid {process.pid}) did not exit within 0.5 s of SIGINT and was killed" in capsys.readouterr().err
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        process.stdout.close()


def test_a_closed_collector_has_written_every_row_its_senders_flushed(tmp_path):
    """Stopped the moment the sender's flush returned, the collector dropped up to 5 % of the last rows."""
    rrd, sent = tmp_path / "burst.rrd", 0
    with Collector(rrd) as collector:
        recording = rr.RecordingStream("swarmrt", recording_id="burst")
        recording.connect_grpc(collector.url)
        for batch in range(200):
            times = np.arange(2000, dtype=float) + batch * 2000
            recording.send_columns(f"burst/{batch % 20}", [rr.TimeColumn("wall_time", timestamp=times)], rr.Scalars.columns(scalars=times))
            sent += len(times)
        recording.flush(timeout_sec=10)
        recording.disconnect()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a streaming collector writes no footer
        chunks = list(RrdReader(rrd).stream().to_chunks())
    assert sum(chunk.num_rows for chunk in chunks if chunk.entity_path.startswith("/burst/") and not chunk.is_static) == sent


def test_a_collector_file_that_keeps_growing_is_given_up_on_and_said_so(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(processes, "_WRITTEN_TIMEOUT", 0.6)
    path, done = tmp_path / "growing.rrd", threading.Event()

    def grow() -> None:
        with path.open("ab") as file:
            while not done.wait(0.02):
                file.write(b"x")
                file.flush()

    writer = threading.Thread(target=grow)
    writer.start()
    try:
        processes._wait_until_written(path)
    finally:
        done.set()
        writer.join()
    assert f"{path} was still growing 0.6 s after its senders closed" in capsys.readouterr().err


def test_a_collector_ends_when_its_owner_is_killed(tmp_path):
    import os
    import signal
    import time

    owner = subprocess.Popen([sys.executable, "-c", "import sys, time\nfrom swarmrt.viz.processes import Collector\n"
                              f"c = Collector({str(tmp_path / 'run.rrd')!r})\nprint(c.pid, flush=True)\ntime.sleep(60)\n"],
                             stdout=subprocess.PIPE, text=True)
    collector = None
    try:
        collector = int(owner.stdout.readline())
        owner.kill()  # SIGKILL: the owner cannot stop it
        owner.wait()
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and not _ended(collector):
            time.sleep(0.05)
        assert _ended(collector)
    finally:
        if owner.poll() is None:
            owner.kill()
            owner.wait()
        if collector is not None and Path(f"/proc/{collector}").exists():
            try:
                os.kill(collector, signal.SIGKILL)  # ours: the collector this test's owner started
            except ProcessLookupError:
                pass


def _ended(pid: int) -> bool:
    """The process is gone, or a zombie (its parent, init here, has not reaped it yet)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True
