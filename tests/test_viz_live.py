"""The Rerun servers a run starts (the collector, the web viewer) bind 127.0.0.1 only, and run with analytics off."""

from __future__ import annotations

from pathlib import Path

import pytest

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
