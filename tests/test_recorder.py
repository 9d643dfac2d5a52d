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
         (0.1, 7, {"neighbors": 2}), (0.1, 7, {"neighbors": 2.0}), (1, None, {"count": 10**20})],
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
