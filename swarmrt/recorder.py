"""The Recorder: every metric and event of a run, the files a run leaves behind, and live sinks.

Rows are (time, robot, name, value), with robot None for swarm-level metrics.
`write(out_dir, summary)` leaves ``metrics.csv`` and ``summary.json``. Sinks
(e.g. the Rerun logger in `swarmrt.viz`) receive the same metrics and events as
they happen, plus one `Frame` of ground truth per control step. A driver that has
several robots' metrics at once (the lockstep, a grid point's robots) hands them over in
one `metrics_batch` call; a `BatchSink` takes them in one call too, any other sink one
`metrics` call each, in the same order.
"""

from __future__ import annotations

import csv
import io
import json
import sys
from dataclasses import dataclass
from itertools import islice
from operator import itemgetter
from pathlib import Path
from typing import Any, Iterator, Mapping, Protocol, Sequence, TextIO

import numpy as np

from swarmrt.commands import Command


# The event of a robot whose script raised (its traceback follows on the next lines), in every driver.
SCRIPT_ERROR = "script error, robot stopped:"


@dataclass(frozen=True)
class Packets:
    """The radio's packet counts of a run (lockstep: the driver's; live: the hub's last counters)."""

    sent: int
    delivered: int
    in_flight: int
    dropped_loss: int
    dropped_range: int


def run_summary(
    *,
    robots: int,
    seed: int,
    steps: int,
    sim_time: float,
    wall_time: float,
    robot_steps_per_s: float | None,
    packets: Packets,
    robot_counts: Mapping[str, int],
    failed_robots: list[int],
    lambda2: list[float],
) -> dict[str, Any]:
    """summary.json of any run, `swarmrt sim` and `swarmrt launch` alike (a live run appends its live_* keys).

    `robot_counts` are the robots' runtime counters summed over the swarm. lambda2_final and
    lambda2_min are 0.0 where within the eigensolver's round-off of 0: a disconnected swarm's
    lambda2 comes out 0.0 one step and 1e-16 the next. The edge weights are in [0, 1]
    (swarmrt.control.connectivity.edge_weights), so the Laplacian's norm is at most 2 (robots - 1),
    and a backward-stable eigensolver's error is of the order of robots x machine epsilon x that.
    """
    resolution = 2.0 * robots * max(robots - 1, 0) * float(np.finfo(float).eps)

    def past_round_off(value: float) -> float:
        return 0.0 if value <= resolution else value

    return {
        "robots": robots,
        "seed": seed,
        "steps": steps,
        "sim_time": sim_time,
        "wall_time": round(wall_time, 3),
        "robot_steps_per_s": None if robot_steps_per_s is None else round(robot_steps_per_s, 1),
        "packets_sent": packets.sent,
        "packets_delivered": packets.delivered,
        "packets_in_flight": packets.in_flight,
        "packets_dropped_loss": packets.dropped_loss,
        "packets_dropped_range": packets.dropped_range,
        "packets_malformed": robot_counts.get("packets_malformed", 0),
        "messages_dropped_oversize": robot_counts.get("messages_dropped_oversize", 0),
        "script_errors": robot_counts.get("script_errors", 0),
        # Queued by the robots and never sent: a backlog that grows with the run (RobotRuntime.counters).
        "messages_waiting": robot_counts.get("messages_waiting", 0),
        "failed_robots": sorted(failed_robots),
        "lambda2_final": past_round_off(lambda2[-1]) if lambda2 else None,
        "lambda2_min": past_round_off(min(lambda2)) if lambda2 else None,
    }


@dataclass(frozen=True)
class Frame:
    """Ground truth of one control step, for sinks that draw the swarm."""

    step: int
    time: float
    ids: list[int]
    poses: np.ndarray  # (N, 3) x, y, theta, rows in `ids` order
    links: np.ndarray  # (k, 2) rows of (sender id, receiver id) delivered this step
    commands: Mapping[int, Command]


class Sink(Protocol):
    def frame(self, frame: Frame) -> None: ...

    def metrics(self, time: float, robot: int | None, values: Mapping[str, Any]) -> None: ...

    def event(self, time: float, robot: int | None, text: str) -> None: ...

    def close(self) -> None: ...


# (time, robot or None, values) of one `metrics` call.
MetricsRow = tuple[float, int | None, Mapping[str, Any]]


class BatchSink(Sink, Protocol):
    """A sink that takes several `metrics` calls' rows in one call: ~1 Python call a step instead of one a robot."""

    def metrics_batch(self, batch: Sequence[MetricsRow]) -> None:
        """The same as `metrics(time, robot, values)` for each row of `batch`, in its order."""
        ...


class Recorder:
    def __init__(self, events_to: TextIO | None = sys.stderr, sinks: list[Sink] | None = None) -> None:
        self.rows: list[tuple[float, int | None, str, Any]] = []
        self.events: list[tuple[float, int | None, str]] = []
        self.sinks: list[Sink] = list(sinks or [])
        self._events_to = events_to
        self._printed: dict[str, str] = {}  # a multi-line event's text (a traceback) -> who it was printed for first

    def metrics(self, time: float, robot: int | None, values: Mapping[str, Any]) -> None:
        append = self.rows.append
        for name, value in values.items():  # for a few values, faster than extend(zip(repeat(time), ...))
            append((time, robot, name, value))
        for sink in self.sinks:
            sink.metrics(time, robot, values)

    def metrics_batch(self, batch: Sequence[MetricsRow]) -> None:
        """`metrics(time, robot, values)` for each row of `batch`, in its order, in one call; the same rows."""
        self.rows.extend([(time, robot, name, value) for time, robot, values in batch for name, value in values.items()])
        for sink in self.sinks:
            take_batch = getattr(sink, "metrics_batch", None)  # a BatchSink; any other takes a call a row
            if take_batch is not None:
                take_batch(batch)
            else:
                for time, robot, values in batch:
                    sink.metrics(time, robot, values)

    def frame(self, frame: Frame) -> None:
        for sink in self.sinks:
            sink.frame(frame)

    def event(self, time: float, robot: int | None, text: str, printed: bool = False) -> None:
        """Something a person should read (a script error, a robot joining); printed once as it happens
        (`printed`: it was, by the process it happened in). A multi-line text printed before (the same
        traceback in every robot of a swarm) is printed as its first line and whose it is; events keep it whole."""
        self.events.append((time, robot, text))
        if self._events_to is not None and not printed:
            who = "swarm" if robot is None else f"robot {robot}"
            first_line, multiline, _ = text.partition("\n")
            earlier = self._printed.setdefault(text, who) if multiline else who
            said = text if earlier == who else f"{first_line} the same as {earlier}'s above"
            print(f"[t={time:.2f} s] {who}: {said}", file=self._events_to, flush=True)
        for sink in self.sinks:
            sink.event(time, robot, text)

    def close(self) -> None:
        for sink in self.sinks:
            sink.close()

    def series(self, name: str, robot: int | None = None) -> tuple[list[float], list[Any]]:
        """(times, values) of one metric."""
        picked = [(t, v) for t, r, n, v in self.rows if n == name and r == robot]
        return [t for t, _ in picked], [v for _, v in picked]

    def _strings(self, values_too: bool) -> set[str]:
        """The distinct metric names, and string values if `values_too`."""
        names = set(map(itemgetter(2), self.rows))
        return names | {value for _, _, _, value in self.rows if type(value) is str} if values_too else names

    def write(self, out_dir: str | Path, summary: dict[str, Any]) -> None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "metrics.csv", "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(["time", "robot", "name", "value"])
            # The csv module writes a float as repr() and None as "": rows of these types need no converting,
            # and those whose strings need no quoting either are formatted without it (`_csv_lines`).
            times, robots, values = (set(map(type, map(itemgetter(field), self.rows))) for field in (0, 1, 3))
            if not (times <= {float, int} and values <= {float, int, bool, str}):
                writer.writerows(map(_csv_row, self.rows))
            elif robots <= {int, type(None)} and _unquoted(self._strings(str in values)):
                lines = _csv_lines(self.rows)
                while chunk := "".join(islice(lines, _CSV_LINES_A_WRITE)):  # a write per line costs a third as much again
                    handle.write(chunk)
            else:
                writer.writerows(self.rows)
        (out / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")


def _unquoted(strings: set[str]) -> bool:
    """Whether csv.writer writes each of these strings as it is (none holds a delimiter, quote or line break)."""
    written = io.StringIO()
    csv.writer(written).writerow(strings)
    return written.getvalue() == ",".join(strings) + "\r\n"


def _csv_lines(rows: list[tuple[float, int | None, str, Any]]) -> Iterator[str]:
    """Rows of plain types whose strings need no quoting, as csv.writer writes them (str() of each field, None
    as ""), formatted in C without csv.writer's look at every character of every field: ~10 -> ~7 k instructions
    a row, most of the rest float repr(). An f-string's field is format(value, ""), which is str(value) for these
    types, without the argument tuple and format parsing of `%`."""
    written, text = None, ""
    for time, robot, name, value in rows:
        if time is not written:  # a metrics() call's rows share their time object (a lockstep point's robots too)
            # An equal time of the same type has the same repr() (~10 k instructions), but for 0.0 and -0.0:
            # the lockstep's swarm rows follow its robots' at an equal time in another object.
            if not (time == written and type(time) is type(written) and time):
                text = repr(time)
            written = time
        yield f"{text},,{name},{value}\r\n" if robot is None else f"{text},{robot},{name},{value}\r\n"


_CSV_LINES_A_WRITE = 1 << 16  # metrics.csv lines joined into one write (a few MB at most)


def _csv_row(row: tuple[float, int | None, str, Any]) -> tuple[str, int | str, str, Any]:
    """A row as metrics.csv has it: times and float values as repr() (a numpy float64 as "np.float64(0.5)"), no robot as ""."""
    time, robot, name, value = row
    return repr(time), "" if robot is None else robot, name, repr(value) if isinstance(value, float) else value
