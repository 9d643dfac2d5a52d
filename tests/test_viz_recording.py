"""The lockstep recording, read back with Rerun's own reader (rerun.chunk.RrdReader)."""

from __future__ import annotations

import csv
from collections import defaultdict

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from swarmrt.config import validate
from swarmrt.drivers.lockstep import LockstepSim
from swarmrt.recorder import Frame, Recorder
from swarmrt.runtime import Script
from swarmrt.viz.rerun_sink import RerunSink, open_recording
from swarmrt.viz.scene import command_rows, world_velocities
from swarmrt.commands import Velocity, Wheels

ROBOTS, DURATION, RATE = 6, 2.0, 10.0
STEPS = int(DURATION * RATE)

SCRIPT = '''
def step(robot):
    robot.set_velocity(0.05, 0.0)
    robot.log("qp_status", "solved" if robot.step_count < 5 else "infeasible")
    robot.log("lambda2_estimate", 0.1 * robot.id)
    if robot.id == 1 and robot.step_count == 3:
        raise RuntimeError("boom")
'''


class FrameLog:
    """A sink that keeps the frames it is given, to compare with the recording."""

    def __init__(self) -> None:
        self.frames: list[Frame] = []

    def frame(self, frame: Frame) -> None:
        self.frames.append(frame)

    def metrics(self, time, robot, values) -> None: ...

    def event(self, time, robot, text) -> None: ...

    def close(self) -> None: ...


def _config():
    return validate({
        "run": {"robots": ROBOTS, "duration": DURATION, "rate": RATE},
        "world": {"kind": "pymunk", "arena": [4.0, 3.0], "obstacles": [{"type": "circle", "x": 3.0, "y": 2.0, "radius": 0.2},
                                                     {"type": "rect", "x": 0.5, "y": 2.5, "width": 0.4, "height": 0.2, "angle": 0.3}]},
        "metrics": {"epsilon": 0.05, "sensing_radius": 0.4},
    })


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One recorded run: (rrd path, frames, metrics.csv rows, chunks by entity path)."""
    out = tmp_path_factory.mktemp("run")
    script_path = out / "script.py"
    script_path.write_text(SCRIPT)
    config = _config()
    frames = FrameLog()
    sink = RerunSink(open_recording("run-1", rrd=out / "recording.rrd"), config)
    sim = LockstepSim(Script.load(str(script_path)), config, Recorder(events_to=None, sinks=[frames, sink]))
    sim.run(progress=False)
    sim.recorder.write(out, sim.summary())
    with open(out / "metrics.csv") as handle:
        rows = list(csv.DictReader(handle))
    chunks = defaultdict(list)
    for chunk in RrdReader(out / "recording.rrd").stream().to_chunks():
        batch = chunk.to_record_batch()
        batch = batch.drop_columns([name for name in ("log_time",) if name in batch.schema.names])  # ns timestamps
        chunks[chunk.entity_path].append(batch.to_pydict() | {"static": chunk.is_static})
    return out / "recording.rrd", frames.frames, rows, chunks


def _column(chunks, path, name):
    """(step, value) rows of one component over every temporal chunk of an entity, sorted by step."""
    rows = [(step, value) for chunk in chunks[path] if not chunk["static"] and name in chunk
            for step, value in zip(chunk["step"], chunk[name])]
    return sorted(rows, key=lambda row: row[0])


def test_one_recording_with_the_given_ids_and_a_blueprint(run):
    reader = RrdReader(run[0])
    [recording] = reader.recordings()
    assert (recording.application_id, recording.recording_id) == ("swarmrt", "run-1")
    assert len(reader.blueprints()) == 1


def test_entity_paths(run):
    paths = set(run[3])
    expected = {"/world/arena", "/world/obstacles", "/world/robots", "/world/robots/heading", "/world/trails",
                "/world/links", "/world/commands", "/world/sensing", "/metrics/lambda2", "/metrics/epsilon",
                "/metrics/min_distance", "/metrics/packets/delivered_per_s", "/metrics/packets/dropped_per_s", "/events"}
    assert expected <= paths
    assert {f"/robot_metrics/lambda2_estimate/{i}" for i in range(ROBOTS)} <= paths
    assert all(chunk["static"] for chunk in run[3]["/world/arena"] + run[3]["/world/obstacles"])


def test_one_pose_row_per_robot_per_step(run):
    _, frames, _, chunks = run
    rows = _column(chunks, "/world/robots", "Points2D:positions")
    assert [step for step, _ in rows] == list(range(STEPS))
    for (step, positions), frame in zip(rows, frames):
        assert len(positions) == ROBOTS
        np.testing.assert_allclose(positions, frame.poses[:, :2], atol=1e-6)  # float32 in Rerun
    headings = _column(chunks, "/world/robots/heading", "Arrows2D:vectors")
    last = np.array(headings[-1][1])
    np.testing.assert_allclose(np.arctan2(last[:, 1], last[:, 0]), frames[-1].poses[:, 2], atol=1e-5)


def test_lambda2_series_equals_metrics_csv(run):
    _, _, rows, chunks = run
    from_csv = [float(row["value"]) for row in rows if row["name"] == "lambda2" and row["robot"] == ""]
    recorded = [value[0] for _, value in _column(chunks, "/metrics/lambda2", "Scalars:scalars")]
    assert len(from_csv) == STEPS
    assert recorded == from_csv
    epsilon = {value[0] for _, value in _column(chunks, "/metrics/epsilon", "Scalars:scalars")}
    assert epsilon == {0.05}


def test_links_are_the_delivered_pairs_once_each(run):
    _, frames, _, chunks = run
    rows = _column(chunks, "/world/links", "LineStrips2D:strips")
    for (_, strips), frame in zip(rows, frames):
        pairs = {tuple(sorted(pair)) for pair in frame.links.tolist()}
        assert len(strips) == len(pairs)
    assert any(len(strips) > 0 for _, strips in rows)


def test_events_and_state_changes(run):
    chunks = run[3]
    texts = [text for chunk in chunks["/events"] for row in chunk["TextLog:text"] for text in row]
    levels = [level for chunk in chunks["/events"] for row in chunk["TextLog:level"] for level in row]
    assert len(texts) == 1 and texts[0].startswith("robot 1: script error") and levels == ["ERROR"]
    # a string metric is a state: only its changes are logged
    changes = _column(chunks, "/robot_metrics/qp_status/0", "TextLog:text")
    assert changes == [(0, ["solved"]), (5, ["infeasible"])]


def test_wall_clock_logs_timestamps(tmp_path):
    sink = RerunSink(open_recording("live", rrd=tmp_path / "w.rrd", clock="wall"), _config(), clock="wall", scene=False)
    sink.metrics(1_700_000_000.5, 2, {"lambda2_estimate": 0.3})
    sink.close()
    [chunk] = [c for c in RrdReader(tmp_path / "w.rrd").stream().to_chunks()
               if c.entity_path == "/robot_metrics/lambda2_estimate/2" and not c.is_static]
    assert chunk.timeline_names == ["wall_time"]
    assert not any(c.entity_path.startswith("/world") for c in RrdReader(tmp_path / "w.rrd").stream().to_chunks())


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="rrd or grpc_urls"):
        open_recording("x")
    recording = rr.RecordingStream("swarmrt-test")
    with pytest.raises(ValueError, match="clock"):
        RerunSink(recording, _config(), clock="cpu")
    with pytest.raises(ValueError, match="flush_every"):
        RerunSink(recording, _config(), flush_every=0.0)


def test_command_velocities_in_world_frame():
    poses = np.array([[0.0, 0.0, np.pi / 2], [0.0, 0.0, np.pi / 2], [0.0, 0.0, np.pi], [0.0, 0.0, 0.0]])
    commands = {0: Velocity(1.0, 0.0, "body"), 1: Velocity(1.0, 0.0, "world"), 2: Wheels(0.2, 0.4)}
    np.testing.assert_allclose(world_velocities(command_rows([0, 1, 2, 3], commands), poses[:, 2]),
                               [[0.0, 1.0], [1.0, 0.0], [-0.3, 0.0], [0.0, 0.0]], atol=1e-12)


@pytest.mark.parametrize("pair_flags", [1 << 22, 0], ids=["flags", "sorted"])
def test_trails_and_links_hold_across_flushes(tmp_path, monkeypatch, pair_flags):
    # Small flushes (every 3 steps, no wall-clock pause) so trails and links span several sends;
    # the links found both ways (a flag per step and pair, or sorted keys).
    monkeypatch.setattr("swarmrt.viz.rerun_sink.MIN_FLUSH_WALL", 0.0)
    monkeypatch.setattr("swarmrt.viz.rerun_sink.PAIR_FLAGS", pair_flags)
    config = validate({"run": {"robots": 3, "rate": RATE}})
    sink = RerunSink(open_recording("trails", rrd=tmp_path / "t.rrd"), config, flush_every=0.3, trail_seconds=0.5)
    steps, length = 12, 5
    track = [np.array([[0.1 * k, 0.0, 0.0], [0.0, 0.2 * k, 0.0], [1.0, 1.0, 0.0]]) for k in range(steps)]
    links = [np.array([[0, 1], [1, 0], [2, 1]] if k % 2 else [[1, 2]], dtype=np.int64) for k in range(steps)]
    for k in range(steps):
        sink.frame(Frame(k, k / RATE, [0, 1, 2], track[k], links[k], {}))
    sink.close()
    chunks = defaultdict(list)
    for chunk in RrdReader(tmp_path / "t.rrd").stream().to_chunks():
        chunks[chunk.entity_path].append(chunk.to_record_batch().to_pydict() | {"static": chunk.is_static})
    trails = _column(chunks, "/world/trails", "LineStrips2D:strips")
    assert [step for step, _ in trails] == list(range(steps))
    for step, strips in trails:
        expected = [[track[max(0, k)][robot, :2] for k in range(step - length + 1, step + 1)] for robot in range(3)]
        np.testing.assert_allclose(np.array(strips), np.array(expected), atol=1e-6)
    drawn = _column(chunks, "/world/links", "LineStrips2D:strips")
    for step, strips in drawn:
        pairs = sorted({tuple(sorted(pair)) for pair in links[step].tolist()})
        expected = [[track[step][a, :2], track[step][b, :2]] for a, b in pairs]
        np.testing.assert_allclose(np.array(strips).reshape(-1, 2, 2), np.array(expected).reshape(-1, 2, 2), atol=1e-6)


def _static(chunks, path, name):
    [value] = [row for chunk in chunks[path] if chunk["static"] and name in chunk for row in chunk[name]]
    return value


def _rgb(packed):
    return (packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255


def test_the_arena_is_drawn_y_up(run):
    """The world frame (y up) is flipped onto the screen (y down) by a transform on `world`, which the view
    sees because its origin is `/` (a view ignores its own origin's transform); the data stay in world coordinates."""
    from swarmrt.viz.blueprint import build

    chunks = run[3]
    assert _static(chunks, "/world", "Transform3D:scale") == [[1.0, -1.0, 1.0]]
    [view] = [v for v in _views(build()) if v.name == "arena"]
    assert view.origin == "/" and "/world/**" in str(view.contents)


def _views(blueprint):
    """Every view of a blueprint (containers hold views and containers; a view has an origin)."""
    stack, views = [blueprint.root_container], []
    while stack:
        item = stack.pop()
        if hasattr(item, "origin"):
            views.append(item)
        else:
            stack.extend(item.contents)
    return views


def test_robot_labels_are_dark_and_below_each_disc(run):
    _, frames, _, chunks = run
    assert _static(chunks, "/world/labels", "Points2D:labels") == [str(i) for i in range(ROBOTS)]
    [color] = _static(chunks, "/world/labels", "Points2D:colors")
    assert max(_rgb(color)) < 80  # dark text, whatever the robot's colour
    assert "Points2D:labels" not in str([c.keys() for c in chunks["/world/robots"]])
    rows = _column(chunks, "/world/labels", "Points2D:positions")
    offset = np.array(rows[-1][1]) - frames[-1].poses[:, :2]
    assert np.allclose(offset[:, 0], 0.0, atol=1e-5) and np.all(offset[:, 1] < -0.07)  # below, in the world frame


def test_series_of_the_lambda2_panel_have_distinct_colours_and_names(run):
    chunks = run[3]
    paths = ["/metrics/lambda2", "/metrics/epsilon"] + [f"/robot_metrics/lambda2_estimate/{i}" for i in range(ROBOTS)]
    colors = [_rgb(_static(chunks, path, "SeriesLines:colors")[0]) for path in paths]
    names = [_static(chunks, path, "SeriesLines:names")[0] for path in paths]
    assert len(set(colors)) == len(paths)
    assert names[:2] == ["λ2 (true)", "ε (threshold)"] and names[2] == "robot 0 estimate"
    # no robot's colour is near the epsilon line's red
    epsilon = np.array(colors[1])
    assert all(np.abs(np.array(color) - epsilon).sum() > 120 for color in colors[2:])


def test_packet_series_have_distinct_colours():
    from swarmrt.viz.rerun_sink import SERIES_STYLES

    packets = [style for path, style in SERIES_STYLES.items() if path.startswith("metrics/packets/")]
    assert len(packets) == 3 and len({color for _, color, _ in packets}) == 3


def test_panels_follow_the_metrics_the_script_logs():
    from swarmrt.bundled import SCRIPTS
    from swarmrt.viz.blueprint import OTHER_ROBOT_METRICS, ROBOT_METRIC_VIEWS, build, script_metric_names

    walk = script_metric_names(SCRIPTS.path("random_walk").read_text())
    assert walk == {"neighbors", "crowd_heard"}
    names = [view.name for view in _views(build("sim", walk))]
    assert OTHER_ROBOT_METRICS in names and not set(ROBOT_METRIC_VIEWS.values()) & set(names)
    gossip = [view for view in _views(build("sim", script_metric_names(SCRIPTS.path("gossip").read_text())))]
    assert {view.name for view in gossip} >= {ROBOT_METRIC_VIEWS["known_keys"], ROBOT_METRIC_VIEWS["mean_age"]}
    assert OTHER_ROBOT_METRICS not in {view.name for view in gossip}  # gossip logs nothing else
    unknown = {view.name for view in _views(build("wall"))}  # a live launcher does not know: every panel
    assert set(ROBOT_METRIC_VIEWS.values()) | {OTHER_ROBOT_METRICS} <= unknown


def test_metrics_whose_names_vary_from_step_to_step_keep_their_order(tmp_path):
    # Rows are buffered per (robot, names): a series spread over several groups is sent in time order,
    # and a state's changes are found in that order.
    sink = RerunSink(open_recording("varying", rrd=tmp_path / "v.rrd"), _config(), scene=False)
    logged = [{"state": "a", "x": 1}, {"state": "b"}, {"state": "b", "x": 2.5}, {"state": "a", "x": True}, {"x": 4}]
    for step, values in enumerate(logged):
        sink.metrics(step / RATE, 0, values)
    sink.close()
    chunks = defaultdict(list)
    for chunk in RrdReader(tmp_path / "v.rrd").stream().to_chunks():
        chunks[chunk.entity_path].append(chunk.to_record_batch().to_pydict() | {"static": chunk.is_static})
    assert _column(chunks, "/robot_metrics/state/0", "TextLog:text") == [(0, ["a"]), (1, ["b"]), (3, ["a"])]
    assert _column(chunks, "/robot_metrics/x/0", "Scalars:scalars") == [(0, [1.0]), (2, [2.5]), (3, [1.0]), (4, [4.0])]
