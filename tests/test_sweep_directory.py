"""A sweep's output directory: which spec it belongs to (spec.json: the script's text, not the file names),
a directory holding no finished run, what table.md says after Ctrl-C and about runs whose script raised."""

from __future__ import annotations

import csv
import json
import re
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import pytest

from swarmrt.bundled import SCRIPTS
from swarmrt.cli import main
from swarmrt.experiments.runner import RunJob, RunResult, execute

# Two combinations x one seed x 1 s, the script a copy of random_walk next to the spec.
SPEC = """
[sweep]
script = "walk.py"
seeds = [1]

[grid]
epsilon = [0.1, 0.3]

[run]
robots = 3
duration = 1.0

[report.speed]
metric = "mean_speed"
reduce = "mean"
stats = ["mean", "finite"]
"""
WALK = SCRIPTS.path("random_walk").read_text()


def write_sweep(folder: Path, spec: str = SPEC, script: str = WALK, name: str = "small.toml",
                script_name: str = "walk.py") -> str:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / script_name).write_text(script)
    (folder / name).write_text(spec.replace('"walk.py"', f'"{script_name}"'))
    return str(folder / name)


def read_runs(out: Path) -> list[dict[str, str]]:
    with open(out / "runs.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def table_rows(out: Path) -> list[list[str]]:
    lines = [line for line in (out / "table.md").read_text().splitlines() if line.startswith("| ")]
    return [[cell.strip() for cell in line.strip("|").split("|")] for line in lines]  # the header first


def linked_figures(out: Path) -> list[str]:
    return re.findall(r"\]\((figures/[^)]+)\)", (out / "table.md").read_text())


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("finished")
    out = folder / "out"
    assert main(["sweep", write_sweep(folder), "--out", str(out), "--workers", "1"]) == 0
    return out


def copy_of(finished: Path, tmp_path: Path) -> Path:
    out = tmp_path / "out"
    shutil.copytree(finished, out)
    return out


def test_a_renamed_spec_with_a_renamed_copy_of_its_script_resumes_the_directory(
        finished: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = copy_of(finished, tmp_path)
    spec = write_sweep(tmp_path / "elsewhere", name="renamed.toml", script_name="walk_copy.py")
    capsys.readouterr()
    assert main(["sweep", spec, "--out", str(out), "--workers", "1"]) == 0
    assert "0 runs done, 2 already" in capsys.readouterr().out
    assert (out / "runs.csv").read_text() == (finished / "runs.csv").read_text()


def test_an_edited_script_is_refused_naming_the_script_and_the_file(
        finished: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = copy_of(finished, tmp_path)
    edited = WALK.replace('robot.params.get("speed", 0.1)', 'robot.params.get("speed", 0.2)')
    assert edited != WALK
    spec = write_sweep(tmp_path / "edited", script=edited)
    assert main(["sweep", spec, "--out", str(out), "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"swarmrt: error: {out / 'spec.json'}: {out} holds 2 finished runs of another spec: "
                          "the script `walk.py` is not the one those runs ran")
    assert "Restore what differs to resume them, or use a new --out" in err and len(err.splitlines()) == 1
    assert (out / "runs.csv").read_text() == (finished / "runs.csv").read_text()


def test_a_directory_of_a_swarmrt_that_did_not_record_the_script_is_refused_saying_so(
        finished: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = copy_of(finished, tmp_path)
    identity = json.loads((out / "spec.json").read_text())
    del identity["script_sha256"]
    (out / "spec.json").write_text(json.dumps(identity | {"name": "small", "script": "walk.py"}))  # as swarmrt wrote it before
    assert main(["sweep", write_sweep(tmp_path / "spec"), "--out", str(out), "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot tell whether the script `walk.py` is the one those runs ran" in err and len(err.splitlines()) == 1
    (out / "spec.json").write_text("[]")
    assert main(["sweep", write_sweep(tmp_path / "spec"), "--out", str(out), "--workers", "1"]) == 2
    assert f"{out / 'spec.json'}: not the spec.json a sweep writes" in capsys.readouterr().err


# Its first run stops the sweep: a text value has no mean (found only once robots have logged it).
TEXT_MEAN = SPEC + """
[report.mode]
metric = "mode"
of = "robots"
reduce = "mean"
"""
LOGS_TEXT = """
def step(robot):
    robot.log("mode", "walk")
"""


def test_a_directory_holding_no_finished_run_takes_the_corrected_spec(
        finished: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    broken = write_sweep(tmp_path / "broken", TEXT_MEAN, LOGS_TEXT)
    assert main(["sweep", broken, "--out", str(out), "--workers", "1"]) == 2
    assert "report.mode: `mode` has values that are not numbers" in capsys.readouterr().err
    assert (out / "spec.json").exists() and read_runs(out) == []
    # A misspelt swarm metric is refused before the directory is touched.
    held = (out / "spec.json").read_text()
    typo = write_sweep(tmp_path / "typo", SPEC.replace('"mean_speed"', '"mean_sped"'))
    assert main(["sweep", typo, "--out", str(out), "--workers", "1"]) == 2
    assert "`report.speed.metric`: no run of this sweep records a swarm metric `mean_sped`" in capsys.readouterr().err
    assert (out / "spec.json").read_text() == held
    corrected = write_sweep(tmp_path / "corrected", SPEC.replace('"mean_speed"', '"min_distance"'))
    assert main(["sweep", corrected, "--out", str(out), "--workers", "1"]) == 0
    assert [row["epsilon"] for row in read_runs(out)] == ["0.1", "0.3"]
    assert (out / "spec.json").read_text() != (finished / "spec.json").read_text()  # the corrected spec's
    # Once it holds a run, the directory is that spec's.
    assert main(["sweep", typo, "--out", str(out), "--workers", "1"]) == 2
    assert "`report.speed.metric` (\"min_distance\" there, \"mean_sped\" here)" in capsys.readouterr().err


class _OneRunThenCtrlC:
    def __init__(self, jobs: list[RunJob]) -> None:
        self.jobs = jobs

    def results(self) -> Iterator[RunResult]:
        yield execute(self.jobs[0])
        raise KeyboardInterrupt

    def drain(self) -> Iterator[RunResult]:
        return iter(())


class InterruptedAfterOneRun:
    """In place of LocalExecutor: the first run finishes in this process, then Ctrl-C."""

    description = "this process, then Ctrl-C"

    def __init__(self, workers: int | None = None) -> None:
        pass

    @contextmanager
    def session(self, jobs: list[RunJob]) -> Iterator[_OneRunThenCtrlC]:
        yield _OneRunThenCtrlC(jobs)


def test_after_ctrl_c_the_table_links_no_figure_that_is_not_there(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    spec, out = write_sweep(tmp_path), tmp_path / "out"
    with monkeypatch.context() as patched:
        patched.setattr("swarmrt.experiments.executors.LocalExecutor", InterruptedAfterOneRun)
        assert main(["sweep", spec, "--out", str(out)]) == 130
    assert len(read_runs(out)) == 1
    assert [row[-3:] for row in table_rows(out)[1:]] == [["1", "0", ""], ["0", "0", ""]]  # runs, script errors, figures
    assert linked_figures(out) == [] and not (out / "figures").exists()
    assert "Figures are written when every run is done" in (out / "table.md").read_text()
    assert main(["sweep", spec, "--out", str(out), "--workers", "1"]) == 0
    assert linked_figures(out) == ["figures/mean_speed_000.png", "figures/mean_speed_001.png"]
    assert all((out / path).exists() for path in linked_figures(out))
    assert "Figures are written" not in (out / "table.md").read_text()


FAILING = """
def init(robot):
    if robot.params["fail"]:
        raise ValueError("bogus heuristic")

def step(robot):
    robot.set_velocity(0.05, 0.0)
"""


def test_runs_whose_script_raised_are_marked_in_the_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = write_sweep(tmp_path, SPEC.replace("epsilon = [0.1, 0.3]", '"params.fail" = [false, true]'), FAILING)
    out = tmp_path / "out"
    assert main(["sweep", spec, "--out", str(out), "--workers", "1"]) == 0
    errors = {row["params.fail"]: int(row["script_errors"]) for row in read_runs(out)}
    assert errors["false"] == 0 and errors["true"] > 0
    header, *rows = table_rows(out)
    assert header == ["params.fail", "speed mean", "speed finite", "runs", "script errors", "figures"]
    assert [row[2:5] for row in rows] == [["1", "1", "0"], ["1", "1", f"**{errors['true']}**"]]  # finite: a count
    assert "**Script errors** in 1 of 2 combinations (params.fail = true)" in (out / "table.md").read_text()
    assert f"marked in {out / 'table.md'}" in capsys.readouterr().err


def test_a_wholly_different_spec_is_refused_naming_a_few_differences_and_counting_the_rest(
        finished: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = copy_of(finished, tmp_path)
    other = SPEC.replace("epsilon = [0.1, 0.3]", '"link.loss" = [0.0, 0.2]').replace("robots = 3", "robots = 4\nrate = 5.0")
    other = other.replace("duration = 1.0", "duration = 2.0").replace('stats = ["mean", "finite"]', 'stats = ["max"]')
    other += '\n[params]\na = 1\nb = 2\nc = 3\n'
    assert main(["sweep", write_sweep(tmp_path / "other", other), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.count("here)") == 6
    assert f"; and 3 more keys (those runs' spec is {out / 'spec.json'}). Restore what differs" in err
