"""The recording flags of `swarmrt sim` and `swarmrt view` (no viewer is ever spawned here)."""

from __future__ import annotations

from rerun.chunk import RrdReader

from swarmrt import cli
from swarmrt.bundled import SCRIPTS

SCRIPT = str(SCRIPTS.path("random_walk"))
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _sim(*extra: str) -> int:
    return cli.main(["sim", SCRIPT, "--robots", "4", "--duration", "1", *extra])


def test_out_without_display_saves_recording_and_figures(tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert _sim("--out", str(tmp_path)) == 0
    for name in ("lambda2.png", "trajectories.png"):
        assert (tmp_path / name).read_bytes().startswith(PNG_MAGIC)
    [recording] = RrdReader(tmp_path / "recording.rrd").recordings()
    assert recording.application_id == "swarmrt"
    paths = {chunk.entity_path for chunk in RrdReader(tmp_path / "recording.rrd").stream().to_chunks()}
    assert {"/world/robots", "/metrics/lambda2"} <= paths


def test_out_on_a_desktop_saves_no_recording_unless_asked(tmp_path, monkeypatch):
    monkeypatch.setenv("DISPLAY", ":0")
    assert _sim("--out", str(tmp_path / "a")) == 0
    assert not (tmp_path / "a" / "recording.rrd").exists()
    assert (tmp_path / "a" / "trajectories.png").exists()
    assert _sim("--rrd", str(tmp_path / "b.rrd")) == 0
    assert len(RrdReader(tmp_path / "b.rrd").recordings()) == 1


def test_view_of_a_missing_file_is_a_usage_error(tmp_path, capsys):
    assert cli.main(["view", str(tmp_path / "missing.rrd")]) == 2
    assert "no such recording file" in capsys.readouterr().err


def test_viewer_without_a_display_is_one_line_naming_web(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    spawned = []
    monkeypatch.setattr("swarmrt.viz.processes.spawn_viewer", lambda *a: spawned.append(a))
    assert _sim("--viewer") == 2
    captured = capsys.readouterr()
    assert not spawned and "rerun viewer" not in captured.out
    [line] = captured.err.strip().splitlines()
    assert "no display" in line and "--web" in line


def test_a_viewer_that_dies_at_start_is_one_line(monkeypatch, capsys):
    monkeypatch.setenv("DISPLAY", ":0")

    def dies(*args):
        raise RuntimeError("rerun exited with status 1 before opening port 1234")

    monkeypatch.setattr("swarmrt.viz.processes.spawn_viewer", dies)
    assert _sim("--viewer") == 2
    [line] = capsys.readouterr().err.strip().splitlines()
    assert "did not start" in line and "status 1" in line and "Traceback" not in line


def _served(tmp_path):
    """`swarmrt view FILE --web-port PORT` in a child process: (process, port, first line of its stdout)."""
    import subprocess
    import sys

    from swarmrt.viz.processes import free_port

    rrd = tmp_path / "r.rrd"
    assert _sim("--rrd", str(rrd)) == 0
    port = free_port()
    process = subprocess.Popen([sys.executable, "-m", "swarmrt.cli", "view", str(rrd), "--web-port", str(port)],
                               stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    line = process.stdout.readline()
    return process, port, line


def _children(pid):
    from pathlib import Path

    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def test_view_web_port_prints_the_address_that_opens_the_recording_and_stops_its_child_on_sigterm(tmp_path):
    import os
    import signal
    import urllib.request
    from urllib.parse import parse_qs, urlparse

    process, port, line = _served(tmp_path)
    try:
        address = line.split("open ", 1)[1].split()[0]
        parsed = urlparse(address)
        assert (parsed.hostname, parsed.port) == ("127.0.0.1", port)
        [url] = parse_qs(parsed.query)["url"]
        assert url.startswith("rerun+http://127.0.0.1:") and url.endswith("/proxy")
        assert urllib.request.urlopen(address, timeout=5).status == 200
        [child] = _children(process.pid)
        os.kill(process.pid, signal.SIGTERM)
        assert process.wait(10) == 143
        assert not os.path.exists(f"/proc/{child}") or "Z" in open(f"/proc/{child}/stat").read().rsplit(")", 1)[1].split()[0]
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()



def test_a_second_sigterm_while_the_viewer_stops_is_no_traceback(tmp_path, monkeypatch):
    """`timeout` and a process group's kill send SIGTERM twice: the second lands while rerun is being stopped."""
    import os
    import signal
    import time

    from swarmrt.viz import processes

    class Viewer:
        pid = 0

        def wait(self, timeout=None):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)

        def poll(self):
            return None

    stopped = []

    def stop(process):
        stopped.append(process)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.2)

    monkeypatch.setattr(processes.subprocess, "Popen", lambda *a, **k: Viewer())
    monkeypatch.setattr(processes, "stop", stop)
    (tmp_path / "r.rrd").write_bytes(b"RRF2")
    previous = signal.getsignal(signal.SIGTERM)
    assert processes.open_in_viewer(tmp_path / "r.rrd") == 143
    assert len(stopped) == 1 and signal.getsignal(signal.SIGTERM) == previous
