"""Recorder.write: metrics.csv is what csv.writer makes of the rows, whichever way it is written."""

import csv
import io
from pathlib import Path

import numpy as np
import pytest

from swarmrt.recorder import Recorder


def csv_writer_bytes(rows: list[tuple]) -> bytes:
    """metrics.csv as the csv module writes it, times and numpy floats as repr() and no robot as ""."""
    written = io.StringIO(newline="")
    writer = csv.writer(written)
    writer.writerow(["time", "robot", "name", "value"])
    for time, robot, name, value in rows:
        writer.writerow([repr(time), "" if robot is None else robot, name, repr(value) if isinstance(value, float) else value])
    return written.getvalue().encode()


@pytest.mark.parametrize(
    "calls",
    [
        # plain rows, formatted without the csv module; -0.0 after 0.0, a time equal to the one before in another object
        [(0.0, 0, {"neighbors": 3, "speed": 0.1 + 0.2}), (-0.0, None, {"lambda2": 1e-300, "on": True, "state": "idle"}),
         (0.1, 7, {"neighbors": 2}), (0.1, 7, {"neighbors": 2.0}), (1.0, 2, {"n": 1}), (1, None, {"count": 10**20})],
        # equal times in other objects: one repr for both, not for 1.0 then 1
        [(float("0.3"), 1, {"a": 1}), (float("0.3"), None, {"b": 2.5}), (float("0.3"), 2, {"a": 3})],
        # strings csv.writer quotes: a name and a state
        [(0.0, 0, {"a,b": 1.5}), (0.1, None, {"state": 'say "hi"\nbye'})],
        # values the csv module writes differently from str(): numpy floats
        [(0.0, 1, {"x": np.float64(0.5), "y": np.float32(0.25)})],
        [],
    ],
)
def test_metrics_csv_is_what_csv_writer_writes(tmp_path: Path, calls: list) -> None:
    recorder = Recorder(events_to=None)
    for time, robot, values in calls:
        recorder.metrics(time, robot, values)
    recorder.write(tmp_path, {})
    assert (tmp_path / "metrics.csv").read_bytes() == csv_writer_bytes(recorder.rows)


class CallLog:
    """A sink that keeps its metrics calls, as (time, robot, values) rows; `batches` also takes them in one call."""

    def __init__(self, batches: bool) -> None:
        self.rows: list[tuple] = []
        if batches:
            self.metrics_batch = lambda batch: self.rows.extend((time, robot, dict(values)) for time, robot, values in batch)

    def metrics(self, time, robot, values) -> None:
        self.rows.append((time, robot, dict(values)))

    def frame(self, frame) -> None: ...

    def event(self, time, robot, text) -> None: ...

    def close(self) -> None: ...


def test_a_batch_is_its_metrics_calls_in_order() -> None:
    batch = [(0.1, 2, {"a": 1, "b": 2.5}), (0.1, 0, {"state": "idle"}), (0.2, 1, {}), (0.05, None, {"lambda2": 0.3})]
    one_by_one = Recorder(events_to=None, sinks=[CallLog(batches=False)])
    for time, robot, values in batch:
        one_by_one.metrics(time, robot, values)
    batched = Recorder(events_to=None, sinks=[CallLog(batches=True), CallLog(batches=False)])
    batched.metrics_batch(batch)
    assert batched.rows == one_by_one.rows
    assert [sink.rows for sink in batched.sinks] == [one_by_one.sinks[0].rows] * 2
