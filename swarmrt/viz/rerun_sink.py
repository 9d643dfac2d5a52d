"""A Recorder sink that logs a run into one Rerun recording (entity paths: see `swarmrt.viz.blueprint`).

Rows are buffered and sent as columns (one chunk per entity, as `send_columns` sends it) once per `flush_every` seconds
of the run's clock (default 2 s) and at most once per `MIN_FLUSH_WALL` seconds of wall
time: each call costs ~0.2 ms whatever its length, and a flush makes ~2 per robot, so
logging costs a few calls per second instead of a dozen per step, also when a lockstep
run goes 100x faster than real time. Per-step work is only buffering; trails and links
are built for all buffered steps at once, when they are sent.

Lockstep runs log on the timelines `step` (sequence) and `sim_time` (duration); live
processes log on `wall_time` (timestamp, POSIX seconds). Several processes write one
recording by opening it with the same application id and recording id and logging to
one collector (`swarmrt.viz.processes.Collector`): the world process logs ground truth
(`frame`) and the scene, each robot process only what it alone knows (its metrics)::

    recording = open_recording(RECORDING_ID, grpc_urls=[collector.url], send_blueprint=False)
    sink = RerunSink(recording, config, clock="wall", scene=False)
    sink.metrics(time.time(), robot_id, {"lambda2_estimate": 0.4})
    sink.close()
"""

from __future__ import annotations

import sys
import time as wallclock
from collections import defaultdict
from itertools import chain, repeat
from pathlib import Path
from typing import Any, Collection, Iterable, Mapping, Sequence

import matplotlib
import numpy as np
import pyarrow as pa
import rerun as rr
import rerun_bindings

from swarmrt.config import Config
from swarmrt.control.connectivity import edge_weights
from swarmrt.recorder import Frame, MetricsRow
from swarmrt.viz import blueprint
from swarmrt.viz.blueprint import Clock
from swarmrt.viz.scene import EPSILON_COLOR, arena_outline, command_rows, obstacle_outline, obstacles, robot_colors, world_velocities
from swarmrt.bodies.khepera import BODY_RADIUS

APPLICATION_ID = "swarmrt"
CLOSE_TIMEOUT = 10.0  # s: the longest a closing sink waits for its data to leave
MIN_FLUSH_WALL = 1.0  # s of wall time between flushes, whatever the run's clock says
PAIR_FLAGS = 1 << 22  # at most this many (step, pair) flags to find a flush's links without sorting (bytes)
WALL_COLOR = (200, 200, 200)
_EDGE_COLORMAP = matplotlib.colormaps["viridis"]
LABEL_COLOR = (30, 30, 30)
LABEL_BELOW = 1.6 * BODY_RADIUS  # m from a robot's centre down to its label's anchor  # robot id labels: dark text, readable on the viewer's pale label box
# World frame (x right, y up) to the 2D view's screen frame (y down): logged on `world`, under the
# view's origin `/` (a view ignores its own origin's transform), so the data keep world coordinates.
WORLD_TO_SCREEN = rr.Transform3D(scale=[1.0, -1.0, 1.0])
# Swarm metrics' series in the time-series panels: (name in the legend, colour, line width).
# Series sharing a panel have distinct colours; robot series take their robot's colour (no reds).
SERIES_STYLES = {
    "metrics/lambda2": ("λ2 (true)", (0, 0, 0), 2.5),
    "metrics/epsilon": ("ε (threshold)", EPSILON_COLOR, 2.0),
    "metrics/min_distance": ("min pairwise distance", (0, 0, 0), 2.0),
    "metrics/packets/delivered_per_s": ("delivered", (44, 160, 44), 2.0),
    "metrics/packets/dropped_per_s": ("dropped (loss)", (255, 127, 14), 2.0),
    "metrics/packets/rejected_per_s": ("rejected", EPSILON_COLOR, 2.0),
}
_STRIP_TYPE = rr.components.LineStrip2DBatch([]).as_arrow_array().type
_VEC2_TYPE = _STRIP_TYPE.value_type  # a Position2D's and a Vector2D's
_SCALARS = rr.Scalars.descriptor_scalars()


def open_recording(
    recording_id: str,
    *,
    rrd: str | Path | None = None,
    grpc_urls: Sequence[str] = (),
    application_id: str = APPLICATION_ID,
    name: str | None = None,
    clock: Clock = "sim",
    send_blueprint: bool = True,
    robot_metrics: Collection[str] | None = None,
) -> rr.RecordingStream:
    """A recording stream that saves to `rrd` and/or streams to the gRPC servers at `grpc_urls`.

    Processes that pass the same `application_id` and `recording_id` write into one
    recording. Only one of them (the world or the lockstep driver) should send the
    blueprint and the `name`. `robot_metrics`: the names the script logs, when known (`blueprint.build`).
    """
    if rrd is None and not grpc_urls:
        raise ValueError("open_recording needs rrd or grpc_urls (somewhere to send the recording)")
    recording = rr.RecordingStream(application_id, recording_id=recording_id, send_properties=send_blueprint)
    sinks: list[Any] = []
    if rrd is not None:
        Path(rrd).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(rrd)))
    sinks.extend(rr.GrpcSink(url) for url in grpc_urls)
    recording.set_sinks(*sinks, default_blueprint=blueprint.build(clock, robot_metrics) if send_blueprint else None)
    if name is not None:
        recording.send_recording_name(name)
    return recording


def _vec2(points: np.ndarray) -> pa.Array:
    """Rerun's Position2D (or Vector2D) array of (M, 2) points."""
    return pa.FixedSizeListArray.from_arrays(np.ascontiguousarray(points, dtype=np.float32).reshape(-1), type=_VEC2_TYPE)


def _strips(strips: np.ndarray) -> pa.Array:
    """Rerun's LineStrip2D array of (M, k, 2) strips of k points each; Rerun's own conversion
    of an array of strips finds their offsets with a Python loop over the strips."""
    count, length = strips.shape[:2]
    return pa.ListArray.from_arrays(_even_offsets(count, length), _vec2(strips.reshape(-1, 2)), type=_STRIP_TYPE)


def _rows(values: pa.Array, offsets: np.ndarray | pa.Array) -> pa.Array:
    """A component column: row i holds values[offsets[i]:offsets[i + 1]] (what ComponentColumn.partition makes)."""
    return pa.ListArray.from_arrays(offsets, values)


def _even_offsets(count: int, length: int = 1) -> np.ndarray:
    """int32 offsets of `count` rows of `length` values each, from 0."""
    return np.arange(0, (count + 1) * length, length, dtype=np.int32)


def _offsets(lengths: np.ndarray) -> np.ndarray:
    """int32 offsets of rows of these lengths, from 0."""
    return np.concatenate(([0], np.cumsum(lengths))).astype(np.int32)


def _arrays(columns: Iterable[rr.ComponentColumn]) -> dict[rr.ComponentDescriptor, pa.Array]:
    """An archetype's `columns()` as `_send` takes them."""
    return {column.component_descriptor(): column.as_arrow_array() for column in columns}


def _column(values: list) -> np.ndarray:
    """One metric's values as floats, or as objects if any is a string (a state), kept as they are."""
    array = np.array(values)  # in C; with a string among them, numpy would make every value a string
    return array.astype(float) if array.dtype.kind in "biuf" else np.array(values, dtype=object)


def _event_level(text: str) -> str:
    lowered = text.lower()
    if "error" in lowered or "traceback" in lowered:
        return rr.TextLogLevel.ERROR
    if "warn" in lowered:
        return rr.TextLogLevel.WARN
    return rr.TextLogLevel.INFO


class RerunSink:
    """Logs frames, metrics and events of a run into `recording` (a `swarmrt.recorder.BatchSink`).

    `clock` "sim": times are simulated seconds (step = round(time * rate));
    "wall": POSIX seconds. `scene=False` skips the static arena and obstacles (for
    processes that are not the world). The sink closes (flushes and disconnects) the
    recording in `close()`.
    """

    def __init__(
        self,
        recording: rr.RecordingStream,
        config: Config,
        *,
        clock: Clock = "sim",
        scene: bool = True,
        flush_every: float = 2.0,
        trail_seconds: float = 2.0,
    ) -> None:
        if clock not in ("sim", "wall"):
            raise ValueError(f"clock must be 'sim' or 'wall', got {clock!r}")
        if not flush_every > 0:
            raise ValueError(f"flush_every must be > 0 s, got {flush_every!r}")
        if not trail_seconds >= 0:
            raise ValueError(f"trail_seconds must be >= 0 s, got {trail_seconds!r}")
        self.recording = recording
        self._native = recording.to_native()
        self.clock = clock
        self.rate = config.run.rate
        self.connection_range = config.connection_range
        self.epsilon = config.metrics.epsilon
        self.sensing_radius = config.metrics.sensing_radius
        self.flush_every = flush_every
        self._trail_length = max(1, round(trail_seconds * self.rate))
        self._trail_history: np.ndarray | None = None  # (trail_length - 1, N, 2) float32: positions before the buffered frames
        self._ids: list[int] | None = None
        self._row_of = np.empty(0, dtype=np.int64)  # robot id -> row in the frame's poses
        self._frames: list[tuple[float, np.ndarray, list, np.ndarray]] = []  # time, poses, command rows, links
        # (robot, its metrics' names) -> their rows one after another, each its time then its values (no tuple a
        # row to build, or for the garbage collector to count): split into series when sent.
        self._metric_rows: defaultdict[tuple[int | None, tuple[str, ...]], list] = defaultdict(list)
        self._last_text: dict[str, str] = {}
        self._styled: set[str] = set()
        self._flush_due: float | None = None
        self._flushed_at = wallclock.monotonic()
        if scene:
            self._log_scene(config)

    # -- the Sink protocol -----------------------------------------------------

    def frame(self, frame: Frame) -> None:
        ids = list(frame.ids)
        if ids != self._ids:
            self._restyle(ids)
        # Only the commands' rows here: they are turned into the world frame for all buffered steps at once.
        rows = command_rows(ids, frame.commands)
        self._frames.append((frame.time, np.array(frame.poses, dtype=float), rows, np.asarray(frame.links, dtype=np.int64).reshape(-1, 2)))
        self._maybe_flush(frame.time)

    def metrics(self, time: float, robot: int | None, values: Mapping[str, Any]) -> None:
        self.metrics_batch(((time, robot, values),))

    def metrics_batch(self, batch: Sequence[MetricsRow]) -> None:
        """`metrics` of each row; whether a flush is due is checked once, at the batch's latest time (the rows
        are sent together)."""
        metric_rows = self._metric_rows
        for time, robot, values in batch:
            rows = metric_rows[robot, tuple(values)]
            rows.append(time)
            rows.extend(values.values())
        self._maybe_flush(max([time for time, _, _ in batch]))

    def _style_series(self, path: str, robot: int | None, name: str) -> None:
        """Static legend name, colour and width of a scalar series, once, when it first appears."""
        if path in self._styled:
            return
        self._styled.add(path)
        if robot is None:
            if path not in SERIES_STYLES:
                return
            label, color, width = SERIES_STYLES[path]
        else:
            if name == "lambda2_estimate":
                label = f"robot {robot} estimate"
            elif name in blueprint.ROBOT_METRIC_VIEWS:  # its own panel
                label = f"robot {robot}"
            else:  # shares the panel of the script's own metrics
                label = f"{name}, robot {robot}"
            color, width = robot_colors([robot])[0], 1.0
        self.recording.log(path, rr.SeriesLines(names=label, colors=color, widths=width), static=True)

    def event(self, time: float, robot: int | None, text: str) -> None:
        who = "swarm" if robot is None else f"robot {robot}"
        self._set_time(time)
        self.recording.log("events", rr.TextLog(f"{who}: {text}", level=_event_level(text)))

    def close(self) -> None:
        self.flush()
        # Bounded: a collector or viewer that stopped answering must not keep a robot process alive.
        try:
            self.recording.flush(timeout_sec=CLOSE_TIMEOUT)
        except Exception as error:  # rerun raises its own error type on a timeout
            print(f"swarmrt: the Rerun recording was not fully sent within {CLOSE_TIMEOUT:g} s: {error}", file=sys.stderr)
        self.recording.disconnect()

    # -- logging ---------------------------------------------------------------

    def flush(self) -> None:
        """Send every buffered row now."""
        self._flush_frames()
        # Most series share their times (every robot logs every step): their timelines and one value a row, once.
        indexes: dict[bytes, tuple[dict[str, pa.Array], pa.Array]] = {}
        for (robot, name), (times, values) in self._series().items():
            path = f"metrics/{name}" if robot is None else f"robot_metrics/{name}/{robot}"
            if values.dtype == object:  # some are strings (`_column`): a state, logged where it changes
                is_text = np.fromiter(map(isinstance, values, repeat(str)), bool, len(values))
                self._send_changes(path, times[is_text], values[is_text])
                times, values = times[~is_text], values[~is_text].astype(float)
            if len(values):
                self._style_series(path, robot, name)
                key = times.tobytes()
                if key not in indexes:
                    indexes[key] = self._indexes(times), pa.array(_even_offsets(len(times)))
                index, one_each = indexes[key]
                self._send(path, index, {_SCALARS: _rows(pa.array(values), one_each)})

    def _series(self) -> dict[tuple[int | None, str], tuple[np.ndarray, np.ndarray]]:
        """The buffered metrics by (robot, name): (times, values as `_column` makes them), in time order."""
        parts: defaultdict[tuple[int | None, str], list[tuple[np.ndarray, np.ndarray]]] = defaultdict(list)
        for (robot, names), rows in self._metric_rows.items():
            width = 1 + len(names)
            times = np.array(rows[::width], dtype=float)
            for column, name in enumerate(names, start=1):
                parts[robot, name].append((times, _column(rows[column::width])))
            if robot is None and self.epsilon is not None and "lambda2" in names:
                parts[None, "epsilon"].append((times, np.full(len(times), self.epsilon)))
        self._metric_rows.clear()
        series = {}
        for key, chunks in parts.items():
            # Several chunks: a robot that logged different names in different steps is in several groups.
            times, values = (np.concatenate(column) for column in zip(*chunks))
            order = np.argsort(times, kind="stable")
            series[key] = times[order], values[order]
        return series

    def _send_changes(self, path: str, times: np.ndarray, texts: np.ndarray) -> None:
        """A string metric is a state: only its changes are logged."""
        changes = []
        for time, text in zip(times, texts):
            if self._last_text.get(path) != text:
                self._last_text[path] = text
                changes.append((time, text))
        if changes:
            times, texts = zip(*changes)
            self._send(path, self._indexes(times), _arrays(rr.TextLog.columns(text=texts)))

    def _maybe_flush(self, time: float) -> None:
        if self._flush_due is None:
            self._flush_due = time + self.flush_every
        elif time >= self._flush_due and wallclock.monotonic() - self._flushed_at >= MIN_FLUSH_WALL:
            self.flush()
            self._flush_due = time + self.flush_every
            self._flushed_at = wallclock.monotonic()

    def _indexes(self, times: tuple[float, ...] | np.ndarray) -> dict[str, pa.Array]:
        """The timelines' columns of rows at these times, by timeline name."""
        times = np.asarray(times, dtype=float)
        if self.clock == "wall":
            columns = [rr.TimeColumn("wall_time", timestamp=times)]
        else:
            columns = [rr.TimeColumn("step", sequence=np.rint(times * self.rate).astype(np.int64)), rr.TimeColumn("sim_time", duration=times)]
        return {column.timeline_name(): column.as_arrow_array() for column in columns}

    def _send(self, path: str, index: Mapping[str, pa.Array], columns: Mapping[rr.ComponentDescriptor, pa.Array]) -> None:
        """One chunk of rows: the native call `send_columns` makes once it has these arrays, without the
        Python on its way (~75 k instructions a call, half of a metric series' cost; rerun-sdk is pinned to 0.41)."""
        rerun_bindings.send_arrow_chunk(path, index, columns, recording=self._native)

    def _set_time(self, time: float) -> None:
        if self.clock == "wall":
            self.recording.set_time("wall_time", timestamp=time)
        else:
            self.recording.set_time("step", sequence=round(time * self.rate))
            self.recording.set_time("sim_time", duration=time)

    def _log_scene(self, config: Config) -> None:
        self.recording.log("world", WORLD_TO_SCREEN, static=True)
        arena = arena_outline(config.world)
        if arena is not None:
            self.recording.log("world/arena", rr.LineStrips2D([arena], colors=[WALL_COLOR]), static=True)
        if obstacles(config.world):
            outlines = [obstacle_outline(obstacle) for obstacle in obstacles(config.world)]
            self.recording.log("world/obstacles", rr.LineStrips2D(outlines, colors=[WALL_COLOR]), static=True)

    def _restyle(self, ids: list[int]) -> None:
        """Per-robot styling, static, so the per-step rows carry positions only."""
        self._flush_frames()  # rows buffered so far belong to the previous set of robots
        self._ids = ids
        self._row_of = np.zeros(max(ids) + 1, dtype=np.int64)
        self._row_of[ids] = np.arange(len(ids))
        self._trail_history = None
        colors = robot_colors(ids)
        self.recording.log("world/robots", rr.Points2D.from_fields(radii=np.full(len(ids), BODY_RADIUS), colors=colors), static=True)
        # The id labels are their own entity, dark, just below each disc (a label takes its point's colour).
        self.recording.log(
            "world/labels",
            rr.Points2D.from_fields(radii=np.zeros(len(ids)), colors=[LABEL_COLOR], labels=[str(i) for i in ids], show_labels=True),
            static=True,
        )
        self.recording.log("world/trails", rr.LineStrips2D.from_fields(colors=colors, radii=0.01), static=True)
        self.recording.log("world/robots/heading", rr.Arrows2D.from_fields(colors=colors), static=True)
        if self.sensing_radius is not None:
            half_sizes = np.full((len(ids), 2), self.sensing_radius)
            self.recording.log("world/sensing", rr.Ellipses2D.from_fields(half_sizes=half_sizes, colors=colors), static=True)

    def _trails(self, positions: np.ndarray) -> np.ndarray:
        """Each buffered step's trails, (steps * N, k, 2), oldest point first, from positions (steps, N, 2).

        A robot's trail starts collapsed on its first position, so every step's trails are one
        full-length (N, k, 2) array, which Rerun converts ~40x faster than a list of strips.
        """
        if self._trail_history is None:
            self._trail_history = np.repeat(positions[:1], self._trail_length - 1, axis=0)
        track = np.concatenate((self._trail_history, positions))
        self._trail_history = track[len(track) - (self._trail_length - 1):]
        windows = np.lib.stride_tricks.sliding_window_view(track, self._trail_length, axis=0)  # (steps, N, 2, k)
        return windows.transpose(0, 1, 3, 2).reshape(-1, self._trail_length, 2)

    def _links(self, positions: np.ndarray, links: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The unordered pairs that exchanged a packet in each buffered step, once each, ordered by row pair:
        segments (k, 2, 2), their edge weights (k,), and how many belong to each step."""
        steps, robots = positions.shape[:2]
        step_of = np.repeat(np.arange(steps), [len(step) for step in links])
        senders, receivers = self._row_of[np.concatenate(links)].T
        keys = (step_of * robots + np.minimum(senders, receivers)) * robots + np.maximum(senders, receivers)
        if steps * robots * robots <= PAIR_FLAGS:  # a flag per step and pair, set where a key is: ~8x faster than sorting
            flags = np.zeros(steps * robots * robots, dtype=bool)
            flags[keys] = True
            unique = np.flatnonzero(flags)
        else:
            keys = np.sort(keys)
            unique = keys[np.diff(keys, prepend=-1) != 0]  # a sort's runs: ~5x faster than np.unique's hashing here
        # Row step * robots + r of the steps' positions, one after the other, for each end: one take each.
        by_row = positions.reshape(-1, 2)
        first = by_row.take(unique // robots, axis=0)
        step = unique // (robots * robots)
        second = by_row.take(step * robots + unique % robots, axis=0)
        offsets = second - first
        distances = np.sqrt(np.einsum("ij,ij->i", offsets, offsets))  # np.linalg.norm's values, without its generality
        return np.stack((first, second), axis=1), edge_weights(distances, self.connection_range), np.bincount(step, minlength=steps)

    def _flush_frames(self) -> None:
        if not self._frames:
            return
        times, poses, rows, links = zip(*self._frames)
        self._frames.clear()
        indexes = self._indexes(times)
        track = np.stack(poses)  # (steps, N, 3)
        poses = np.concatenate(poses)
        velocities = world_velocities(list(chain.from_iterable(rows)), poses[:, 2])
        positions = poses[:, :2]
        headings = BODY_RADIUS * np.column_stack((np.cos(poses[:, 2]), np.sin(poses[:, 2])))
        # The components' arrays built here from numpy, a row per step (its robots' values, or its links'): rr.Points2D.columns() and
        # the like cost more Python than the data they convert.
        steps, robots = track.shape[:2]
        step_offsets = _even_offsets(steps, robots)
        positions_rows = _rows(_vec2(positions), step_offsets)
        self._send("world/robots", indexes, {rr.Points2D.descriptor_positions(): positions_rows})
        self._send("world/labels", indexes, {rr.Points2D.descriptor_positions(): _rows(_vec2(positions - (0.0, LABEL_BELOW)), step_offsets)})
        self._send("world/robots/heading", indexes, {rr.Arrows2D.descriptor_vectors(): _rows(_vec2(headings), step_offsets), rr.Arrows2D.descriptor_origins(): positions_rows})
        self._send("world/commands", indexes, {rr.Arrows2D.descriptor_vectors(): _rows(_vec2(velocities), step_offsets), rr.Arrows2D.descriptor_origins(): positions_rows})
        # In float32 (as sent) before the trails repeat each position trail_length times: half the bytes to copy.
        trails = self._trails(track[:, :, :2].astype(np.float32))
        self._send("world/trails", indexes, {rr.LineStrips2D.descriptor_strips(): _rows(_strips(trails), step_offsets)})
        if self.sensing_radius is not None:
            self._send("world/sensing", indexes, {rr.Ellipses2D.descriptor_centers(): positions_rows})
        segments, weights, per_step = self._links(track[:, :, :2], links)
        colors = rr.components.ColorBatch(_EDGE_COLORMAP(weights, bytes=True)).as_arrow_array()
        link_offsets = _offsets(per_step)
        self._send("world/links", indexes, {rr.LineStrips2D.descriptor_strips(): _rows(_strips(segments), link_offsets), rr.LineStrips2D.descriptor_colors(): _rows(colors, link_offsets)})
