"""A sweep's output directory: runs.csv (one row per finished run), series/ and spec.json.

Rows are appended as runs finish, so an interrupted sweep loses nothing and a
re-run resumes, whichever executor ran the earlier runs: a row depends on the
spec and the seed only (wall_time aside). spec.json is the identity of the spec
whose runs the directory holds; a directory holding no finished run takes any spec.
"""

from __future__ import annotations

import csv
import io
import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from swarmrt.config import ConfigError
from swarmrt.experiments.runner import RunResult
from swarmrt.experiments.spec import Combination, SweepSpec, flatten

_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]")
# Each table of a spec's identity (SweepSpec.identity) as its keys are spelled in a spec file.
_SPELLED = {"seeds": "sweep.seeds", "exclude": "sweep.exclude", "base": "", "grid": "grid.", "report": "report."}


def metric_file_name(metric: str) -> str:
    """A metric name as a file name part ("packets/delivered_per_s" -> "packets_delivered_per_s")."""
    return _UNSAFE.sub("_", metric)


class RunStore:
    """runs.csv and series/ of one output directory: appends finished runs, reads back what is there."""

    def __init__(self, out: Path, spec: SweepSpec) -> None:
        self.out = out
        self.spec = spec
        self.csv_path = out / "runs.csv"
        self.series_dir = out / "series"
        self.identity_path = out / "spec.json"
        self.identity = json.dumps(spec.identity(), indent=2, sort_keys=True) + "\n"
        self.columns = spec.columns
        self.combinations = spec.combinations()
        self._by_cells = {c.cells: c for c in self.combinations}
        self._handle = None
        self._check_identity()

    def _check_identity(self) -> None:
        """Refuse a directory holding finished runs of another spec, saying what differs (writes nothing: `open` does)."""
        if self.identity_path.exists():
            try:
                stored = json.loads(self.identity_path.read_text())
            except json.JSONDecodeError:
                stored = None
            if not isinstance(stored, dict):
                raise ConfigError(f"{self.identity_path}: not the spec.json a sweep writes (a JSON object); use a new --out")
            differences = _differences(stored, json.loads(self.identity), self.spec.script_as_written)
            held = self._held_runs()
            if differences and held:
                raise ConfigError(
                    f"{self.identity_path}: {self.out} holds {held} finished run{'' if held == 1 else 's'} of another spec: "
                    f"{_listed(differences, self.identity_path)}. Restore what differs to resume them, or use a new --out "
                    f"(or delete {self.out})")
        elif self.csv_path.exists():
            raise ConfigError(f"{self.csv_path} exists but {self.identity_path} does not: not a sweep directory of this spec")

    def _held_runs(self) -> int:
        """The finished rows of runs.csv, whichever spec wrote them."""
        return max(0, len(list(csv.reader(io.StringIO(self._complete_lines(), newline="")))) - 1)

    def _complete_lines(self) -> str:
        """runs.csv up to its last newline: a row torn by a hard kill does not count as finished."""
        text = self.csv_path.read_text() if self.csv_path.exists() else ""
        return text[: text.rfind("\n") + 1]

    def rows(self) -> list[dict[str, str]]:
        """Finished runs, in the order they finished."""
        reader = csv.DictReader(io.StringIO(self._complete_lines(), newline=""))
        rows = list(reader)
        if rows and reader.fieldnames != self.columns:
            raise ConfigError(f"{self.csv_path}: columns {reader.fieldnames} are not those of this spec {self.columns}")
        return rows

    def combination_of(self, row: dict[str, str]) -> Combination:
        return self._by_cells[tuple(row[axis] for axis in self.spec.axes)]

    def finished(self) -> set[tuple[int, int]]:
        """(combination index, seed) of every run already in runs.csv."""
        return {(self.combination_of(row).index, int(row["seed"])) for row in self.rows()}

    def series_path(self, combination: int, seed: int, metric: str) -> Path:
        return self.series_dir / f"{combination:03d}_seed{seed}_{metric_file_name(metric)}.npy"

    def open(self) -> None:
        """Create the directory and write spec.json; open runs.csv for appending (a row torn by a hard kill is cut off),
        or start it with the header of this spec when it holds no finished run."""
        self.series_dir.mkdir(parents=True, exist_ok=True)
        self.identity_path.write_text(self.identity)
        complete = self._complete_lines() if self.rows() else ""
        self.csv_path.write_text(complete)
        self._handle = open(self.csv_path, "a", newline="")
        self._writer = csv.writer(self._handle, lineterminator="\n")
        if not complete:
            self._writer.writerow(self.columns)

    def add(self, result: RunResult) -> None:
        for metric, values in result.series.items():
            np.save(self.series_path(result.combination, result.seed, metric), values)
        cells = self.combinations[result.combination].cells
        measured = [repr(result.values[measure.name]) for measure in self.spec.measures]
        self._writer.writerow([*cells, result.seed, *measured, f"{result.wall_time:.3f}", result.script_errors])
        self._handle.flush()

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None


def _differences(stored: dict[str, Any], current: dict[str, Any], script: str) -> list[str]:
    """What of the `current` identity differs from the `stored` one, as spec keys: "`run.duration` (2.0 there, 3.0 here)"."""
    found = []
    if "script_sha256" not in stored:
        found.append(f"spec.json (from a swarmrt before spec.json held the script's SHA-256) cannot tell whether the "
                     f"script `{script}` is the one those runs ran")
    elif stored["script_sha256"] != current["script_sha256"]:
        found.append(f"the script `{script}` is not the one those runs ran (its SHA-256 is not spec.json's script_sha256)")
    for part, now in current.items():
        if part == "script_sha256":
            continue
        was, spelled = stored.get(part), _SPELLED[part]
        if isinstance(now, dict):
            was_keys = flatten(was) if isinstance(was, dict) else {}
            now_keys = flatten(now)
            found += [f"`{spelled}{key}` ({_shown(was_keys.get(key))} there, {_shown(now_keys.get(key))} here)"
                      for key in sorted(was_keys.keys() | now_keys.keys()) if was_keys.get(key) != now_keys.get(key)]
        elif was != now:
            found.append(f"`{spelled}` ({_shown(was)} there, {_shown(now)} here)")
    return found


_SHOWN_DIFFERENCES = 6  # more are another experiment: the message names these and counts the rest


def _listed(differences: list[str], identity_path: Path) -> str:
    """The differences, the first few of them when there are many (a wholly different spec differs in dozens of keys)."""
    if len(differences) <= _SHOWN_DIFFERENCES + 1:
        return "; ".join(differences)
    rest = len(differences) - _SHOWN_DIFFERENCES
    return "; ".join(differences[:_SHOWN_DIFFERENCES]) + f"; and {rest} more keys (those runs' spec is {identity_path})"


def _shown(value: Any) -> str:
    return "unset" if value is None else json.dumps(value)
