"""Sweeps: the warning on an `of = "robots"` measure whose metric no robot logged comes once the runs are over,
so a metric a script logs only on some event (here only in the runs with params.event, by robot 0 on odd steps)
is not reported missing because the first run to finish lacked it; a misspelt one is, naming what was logged."""

from __future__ import annotations

import csv
import math
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest

from swarmrt.experiments.executors import LocalExecutor
from swarmrt.experiments.measures import REDUCERS, parse_measure
from swarmrt.experiments.runner import RunJob, RunResult, execute
from swarmrt.experiments.specs import load_spec
from swarmrt.experiments.sweep import run_sweep

RARE_SCRIPT = """
def step(robot):
    robot.log("heard", robot.neighbors.count())
    if robot.params["event"] and robot.id == 0 and robot.step_count % 2:
        robot.log("rare", robot.step_count)   # only robot 0, on odd steps, in the runs with params.event
"""

# Combination 0 (no event) runs first on one worker: the first run to finish never logs `rare`.
RARE_SPEC = """
[sweep]
script = "rare.py"
seeds = [0, 1]

[grid]
"params.event" = [false, true]

[run]
robots = 2
duration = 1.0

[report.rare_count]
metric = "rare"
of = "robots"
reduce = "count"
stats = ["mean"]

[report.rare_mean]
metric = "rare"
of = "robots"
reduce = "mean"
stats = ["mean"]

[report.rar_mean]
metric = "rar"
of = "robots"
reduce = "mean"
stats = ["mean"]
"""


def write_rare_spec(folder: Path) -> str:
    (folder / "rare.py").write_text(RARE_SCRIPT)
    (folder / "rare.toml").write_text(RARE_SPEC)
    return str(folder / "rare.toml")


def typo_warning(spec: str, span: str) -> str:
    return (f"swarmrt sweep rare: warning: {spec}: `report.rar_mean.metric`: no robot logged `rar` in {span}, so "
            f"`rar_mean` is nan in every row of runs.csv; their robots logged heard, rare; did you mean rare?")


def warnings_in(err: str) -> list[str]:
    return [line for line in err.splitlines() if ": warning: " in line]


def read_runs(out: Path) -> list[dict[str, str]]:
    with open(out / "runs.csv", newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def rare_sweep(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Path, str]:
    """(spec, out, stderr) of the whole sweep on one local worker."""
    folder = tmp_path_factory.mktemp("rare")
    spec, out = write_rare_spec(folder), folder / "out"
    capture = folder / "err.txt"
    with open(capture, "w") as err:
        outcome = run_sweep(load_spec(spec), out, progress=True, progress_to=err, executor=LocalExecutor(1))
    assert (outcome.completed, outcome.interrupted) == (4, False)
    return spec, out, capture.read_text()


def test_a_metric_logged_only_in_later_runs_is_no_warning_and_a_misspelt_one_is(rare_sweep: tuple[str, Path, str]) -> None:
    spec, out, err = rare_sweep
    rows = read_runs(out)
    assert rows[0]["params.event"] == "false"  # the first run to finish did not log `rare` (its event never came)
    assert warnings_in(err) == [typo_warning(spec, "any of the 4 runs of this sweep")]
    # The rows are what they were: a run without `rare` counts 0 and reduces to nan; a misspelt metric is nan everywhere.
    assert sorted((row["params.event"], row["seed"], row["rare_count"], row["rare_mean"], row["rar_mean"]) for row in rows) == [
        ("false", "0", "0.0", "nan", "nan"), ("false", "1", "0.0", "nan", "nan"),
        ("true", "0", "5.0", "5.0", "nan"), ("true", "1", "5.0", "5.0", "nan")]


def test_one_run_without_the_event_names_each_measure_of_it_with_its_value(tmp_path: Path) -> None:
    text = RARE_SPEC.replace("seeds = [0, 1]", "seeds = [0]").replace("[false, true]", "[false]")
    (tmp_path / "rare.py").write_text(RARE_SCRIPT)
    (tmp_path / "rare.toml").write_text(text)
    spec = str(tmp_path / "rare.toml")
    with open(tmp_path / "err.txt", "w") as err:
        run_sweep(load_spec(spec), tmp_path / "out", LocalExecutor(1), progress=False, progress_to=err)
    warnings = warnings_in((tmp_path / "err.txt").read_text())
    # One run, in which `rare`'s event never came: both measures of it are named, with the count's value (0) in its rows.
    assert warnings == [
        f"swarmrt sweep rare: warning: {spec}: `report.rare_count.metric`: no robot logged `rare` in the 1 run of this "
        "sweep, so `rare_count` is 0.0 in every row of runs.csv; its robots logged heard",
        f"swarmrt sweep rare: warning: {spec}: `report.rare_mean.metric`: no robot logged `rare` in the 1 run of this "
        "sweep, so `rare_mean` is nan in every row of runs.csv; its robots logged heard",
        f"swarmrt sweep rare: warning: {spec}: `report.rar_mean.metric`: no robot logged `rar` in the 1 run of this "
        "sweep, so `rar_mean` is nan in every row of runs.csv; its robots logged heard"]


@pytest.mark.parametrize("kept", ["true", "false"])
def test_a_resume_counts_the_runs_already_in_runs_csv(rare_sweep: tuple[str, Path, str], tmp_path: Path, kept: str) -> None:
    """Resumed with only the runs with the event already there (their rows show `rare` logged) or only those without it
    (the runs now log it): either way no warning on `rare`, and the misspelt one names both kinds of run."""
    spec, full, _ = rare_sweep
    out = tmp_path / "out"
    out.mkdir()
    (out / "spec.json").write_bytes((full / "spec.json").read_bytes())
    lines = (full / "runs.csv").read_text().splitlines(keepends=True)
    (out / "runs.csv").write_text(lines[0] + "".join(line for line in lines[1:] if line.startswith(kept + ",")))
    err = tmp_path / "err.txt"
    with open(err, "w") as handle:
        outcome = run_sweep(load_spec(spec), out, LocalExecutor(1), progress_to=handle)
    assert (outcome.completed, outcome.skipped) == (2, 2)
    expected = typo_warning(spec, "any of the 2 runs this command ran, and the 2 already in runs.csv have the value of a "
                                  "run without it")
    assert warnings_in(err.read_text()) == [expected]
    assert outcome.warnings == (expected.split(": warning: ", 1)[1],)


class _StopAfter:
    """An executor that runs its jobs in this process and is interrupted (Ctrl-C) after `runs` results."""

    description = "this process"

    def __init__(self, runs: int) -> None:
        self.runs = runs

    @contextmanager
    def session(self, jobs: list[RunJob]) -> Iterator[_StopAfter]:
        self.jobs = jobs
        yield self

    def results(self) -> Iterator[RunResult]:
        for job in self.jobs[: self.runs]:
            yield execute(job)
        if len(self.jobs) > self.runs:
            raise KeyboardInterrupt

    def drain(self) -> Iterator[RunResult]:
        return iter(())


def test_an_interrupted_sweep_warns_about_the_runs_finished_so_far(tmp_path: Path) -> None:
    spec = write_rare_spec(tmp_path)
    err = tmp_path / "err.txt"
    with open(err, "w") as handle:
        outcome = run_sweep(load_spec(spec), tmp_path / "out", _StopAfter(1), progress=False, progress_to=handle)
    assert (outcome.completed, outcome.interrupted) == (1, True)
    # The one run finished had no event: both metrics are named, for the runs so far.
    assert [line.split("`: no robot logged ")[1].split(",")[0] for line in warnings_in(err.read_text())] == [
        "`rare` in the 1 run finished so far"] * 2 + ["`rar` in the 1 run finished so far"]
    with open(err, "w") as handle:  # the same command resumes; the runs with the event log `rare`
        outcome = run_sweep(load_spec(spec), tmp_path / "out", _StopAfter(3), progress=False, progress_to=handle)
    assert (outcome.completed, outcome.skipped, outcome.interrupted) == (3, 1, False)
    assert warnings_in(err.read_text()) == [typo_warning(spec, "any of the 3 runs this command ran, and the 1 already in "
                                                               "runs.csv has the value of a run without it")]


@pytest.mark.parametrize("reduce", [name for name, reducer in REDUCERS.items() if not reducer.series_only])
def test_the_value_without_samples_is_what_a_run_without_the_metric_gets(reduce: str) -> None:
    table = {"metric": "m", "of": "robots", "reduce": reduce} | ({"equals": 1} if REDUCERS[reduce].condition == "required" else {})
    measure = parse_measure("x", table, "test")
    empty = measure.value(np.empty(0), np.empty(0, dtype=object), None)  # no bound from a config: config unused
    without = measure.value_without_samples
    assert (math.isnan(empty) and math.isnan(without)) or empty == without
