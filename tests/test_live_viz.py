"""A live run's Rerun recording: one collector on 127.0.0.1, the world, every robot and the launcher (its observer) in one recording.

The slow test launches 3 gossip robots for 3 s with `rrd` and reads the file back
with Rerun's own reader; the others check the command-line wiring without a run.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from live_harness import children_of, wait_for, wall_time_series
from rerun.chunk import RrdReader

from swarmrt import cli
from swarmrt.bundled import SCRIPTS
from swarmrt.config import validate
from swarmrt.drivers.live.launcher import Launch
from swarmrt.drivers.live import wire
from swarmrt.drivers.live.session import Keys, free_loopback_port, open_client
from swarmrt.seeding import generator
from swarmrt.viz.cli import recording_file
from swarmrt.viz.processes import Collector, rerun_environment
from swarmrt.layout import initial_poses

GOSSIP = SCRIPTS.path("gossip")
ROBOTS, DURATION = 3, 3.0
LIVE_CLI = [sys.executable, "-m", "swarmrt.drivers.live.cli"]


@pytest.fixture(scope="module")
def launched(tmp_path_factory):
    """One recorded launch: (the Launch after its run, its chunks, pids of every process it started)."""
    rrd = tmp_path_factory.mktemp("live") / "run.rrd"
    config = validate({"run": {"robots": ROBOTS, "duration": DURATION, "seed": 5}})
    launch = Launch(GOSSIP, config, endpoint=f"tcp/127.0.0.1:{free_loopback_port()}", status_to=None, rrd=rrd)
    try:
        launch.run()
    finally:
        started = [child.process for child in launch.children] + ([launch.collector.process] if launch.collector else [])
        for process in started:
            if process.poll() is None:
                process.kill()
                process.wait()
    with pytest.warns(match="no footer"):  # the collector streams; it writes no footer
        reader = RrdReader(rrd)
    return launch, reader, list(reader.stream().to_chunks()), [process.pid for process in started]


@pytest.mark.slow
def test_one_recording_with_the_observers_blueprint(launched):
    launch, reader, chunks, _ = launched
    [recording] = reader.recordings()
    assert (recording.application_id, recording.recording_id) == ("swarmrt", launch.recording_id)
    assert len(reader.blueprints()) == 1  # only the launcher (the observer of the ground truth) sends it
    assert {name for chunk in chunks if not chunk.is_static for name in chunk.timeline_names} == {"wall_time"}


@pytest.mark.slow
def test_the_observer_logs_every_robots_pose_on_the_slot_clock(launched):
    launch, _, chunks, _ = launched
    config = launch.config
    rows = wall_time_series(chunks, "/world/robots", "Points2D:positions")
    steps = round(DURATION * config.run.rate)
    assert steps - 1 <= len(rows) <= steps
    # Stamped epoch + k / rate, whatever the wall clock said when the tick ran.
    ticks = (np.array([t for t, _ in rows]) - launch.epoch) * config.run.rate
    np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-4)
    layout = initial_poses(config, generator(config.run.seed, "layout"))[:, :2]
    for _, positions in rows:  # gossip robots never move: every row is the layout, all 3 robots
        np.testing.assert_allclose(positions, layout, atol=1e-5)  # float32 in Rerun


@pytest.mark.slow
def test_the_world_draws_the_links_the_hub_delivered(launched):
    launch, _, chunks, _ = launched
    config = launch.config
    layout = initial_poses(config, generator(config.run.seed, "layout"))[:, :2]
    rows = wall_time_series(chunks, "/world/links", "LineStrips2D:strips")
    drawn = [strips for t, strips in rows if t > launch.epoch + 0.5]  # every gossip robot sends every step
    # Hub and world sample on their own clocks: a tick may see no message, never most ticks.
    assert drawn and sum(1 for strips in drawn if strips) >= 0.5 * len(drawn)
    pairs = set()
    for strips in drawn:
        for strip in strips:
            ends = [int(np.argmin(np.linalg.norm(layout - np.array(point), axis=1))) for point in strip]
            pairs.add(tuple(sorted(ends)))
    # Exactly the pairs in radio range (an ideal link loses nothing): the hub's deliveries, as in lockstep.
    in_range = {(i, j) for i in range(ROBOTS) for j in range(i + 1, ROBOTS) if np.linalg.norm(layout[i] - layout[j]) <= config.link.range}
    assert pairs == in_range and in_range


@pytest.mark.slow
def test_every_robot_process_logs_its_metrics_and_none_is_lost_at_exit(launched):
    launch, _, chunks, _ = launched
    for robot in range(ROBOTS):
        rows = wall_time_series(chunks, f"/robot_metrics/known_keys/{robot}", "Scalars:scalars")
        times, known = launch.recorder.series("known_keys", robot)  # what the robot reported over Zenoh
        assert [value for _, value in rows] == [[float(k)] for k in known]
        np.testing.assert_allclose([t for t, _ in rows], launch.epoch + np.array(times), atol=1e-6)
        assert rows[-1][1] == [float(ROBOTS)]  # gossip converged: every key known


@pytest.mark.slow
def test_true_lambda2_comes_from_the_observed_poses(launched):
    launch, _, chunks, _ = launched
    recorded = [value[0] for _, value in wall_time_series(chunks, "/metrics/lambda2", "Scalars:scalars")]
    _, reported = launch.recorder.series("lambda2")
    # λ2 for every slot in which the observer knew two poses or more: on a loaded machine the
    # first poses can come a few slots late, so that is the count, not every slot of the run.
    _, observed = launch.recorder.series("robots_observed")
    assert len(recorded) == sum(count >= 2 for count in observed) >= round(DURATION * launch.config.run.rate) // 3
    np.testing.assert_allclose(recorded, reported, rtol=1e-12)
    assert recorded[-1] > 0  # the layout is connected


@pytest.mark.slow
def test_the_launcher_logs_the_hubs_packet_rates(launched):
    _, _, chunks, _ = launched
    delivered = [value[0] for _, value in wall_time_series(chunks, "/metrics/packets/delivered_per_s", "Scalars:scalars")]
    assert delivered and max(delivered) > 0


@pytest.mark.slow
def test_no_process_is_left_after_the_launch(launched):
    launch, _, _, pids = launched
    assert len(pids) == ROBOTS + 3  # hub, world, robots, collector
    assert all(not Path(f"/proc/{pid}").exists() for pid in pids)
    assert children_of(os.getpid()) == set()


@pytest.mark.slow
def test_a_robot_stopped_by_sigterm_flushes_its_recording(tmp_path):
    rrd, endpoint, processes = tmp_path / "robot.rrd", f"tcp/127.0.0.1:{free_loopback_port()}", []
    steps: list[int] = []
    with Collector(rrd) as collector:
        try:
            processes.append(subprocess.Popen(LIVE_CLI + ["hub", "--listen", endpoint, "--robots", "1"], stderr=subprocess.DEVNULL))
            with open_client(endpoint) as session:
                session.declare_subscriber(Keys("default").of("log", 0),
                                           lambda sample: steps.append(wire.decode_report(sample.payload.to_bytes()).status["steps"]))
                robot = subprocess.Popen(LIVE_CLI + ["robot", "--id", "0", str(GOSSIP), "--hub", endpoint, "--start", "now",
                                                     "--duration", "60", "--rerun", collector.url, "--recording-id", "sigterm"],
                                         env=rerun_environment())
                processes.append(robot)
                # A few steps reported (reports every 0.5 s), all still buffered (flush_every 2 s).
                assert wait_for(lambda: steps and steps[-1] >= 3, timeout=90), steps
                robot.send_signal(signal.SIGTERM)
                assert robot.wait(timeout=60) == 0
        finally:
            for process in processes:
                if process.poll() is None:
                    process.kill()
                process.wait()
    with pytest.warns(match="no footer"):
        chunks = list(RrdReader(rrd).stream().to_chunks())
    rows = wall_time_series(chunks, "/robot_metrics/known_keys/0", "Scalars:scalars")
    assert len(rows) >= steps[-1] and all(value == [1.0] for _, value in rows)
    slots = (np.array([t for t, _ in rows]) - rows[0][0]) * 10.0  # default run.rate
    np.testing.assert_allclose(slots, np.arange(len(rows)), atol=1e-4)  # every step, none lost


def test_launch_and_demo_take_the_sink_flags(tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    parser = cli.build_parser()
    assert recording_file(parser.parse_args(["launch", str(GOSSIP), "--out", str(tmp_path)])) == tmp_path / "recording.rrd"
    assert recording_file(parser.parse_args(["demo", "--rrd", str(tmp_path / "d.rrd")])) == tmp_path / "d.rrd"
    assert recording_file(parser.parse_args(["launch", str(GOSSIP), "--out", str(tmp_path), "--web"])) is None
    monkeypatch.setenv("DISPLAY", ":0")
    assert recording_file(parser.parse_args(["demo", "--out", str(tmp_path)])) is None


def test_a_process_logging_to_rerun_needs_the_recording_id():
    command = [sys.executable, "-m", "swarmrt.drivers.live.cli", "robot", "--id", "0", str(GOSSIP),
               "--rerun", "rerun+http://127.0.0.1:1/proxy"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "--rerun needs --recording-id" in result.stderr
