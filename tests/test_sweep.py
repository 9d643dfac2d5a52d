"""`swarmrt sweep`: the runner's files and numbers, resume, the paper protocol of the built-in specs, bad specs."""

from __future__ import annotations

import csv
import dataclasses
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.distance import pdist

from swarmrt.bundled import SCRIPTS
from swarmrt.cli import main
from swarmrt.config import ConfigError, VariableDelay, validate
from swarmrt.control.connectivity import algebraic_connectivity
from swarmrt.experiments.measures import parse_measure
from swarmrt.experiments.runner import check_swarm_measures, execute, plan_runs
from swarmrt.experiments.specs import load_spec

REPO = Path(__file__).resolve().parent.parent
RANDOM_WALK = SCRIPTS.path("random_walk")

# The connectivity specs' measures: the per-run minimum of the true lambda2, the robots' mean speed.
LAMBDA2_REPORT = """
[report.lambda2_min]
metric = "lambda2"
reduce = "min"
stats = ["mean", "std", "min"]
line = "metrics.epsilon"

[report.mean_speed]
metric = "mean_speed"
reduce = "mean"
stats = ["mean"]
"""

# Two combinations (the exclusions drop the other two points of the 2 x 2 grid) x 2 seeds x 2 s.
TINY_SPEC = f"""
[sweep]
script = "{RANDOM_WALK}"
seeds = [3, 7]
exclude = [{{ epsilon = 0.1, "delay.max" = 0.2 }}, {{ epsilon = 0.3, "delay.max" = 0.0 }}]

[grid]
epsilon = [0.1, 0.3]
"delay.max" = [0.0, 0.2]

[run]
robots = 4
duration = 2.0
""" + LAMBDA2_REPORT


def write_spec(tmp_path: Path, text: str = TINY_SPEC, name: str = "tiny.toml") -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def read_runs(out: Path) -> list[dict[str, str]]:
    with open(out / "runs.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def table_header(out: Path) -> list[str]:
    line = next(line for line in (out / "table.md").read_text().splitlines() if line.startswith("| "))
    return [cell.strip() for cell in line.strip("|").split("|")]


def table_rows(out: Path) -> list[list[str]]:
    lines = [line for line in (out / "table.md").read_text().splitlines() if line.startswith("| ")]
    return [[cell.strip() for cell in line.strip("|").split("|")] for line in lines[1:]]  # without the header


@pytest.fixture(scope="module")
def tiny_sweep(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Path]:
    tmp_path = tmp_path_factory.mktemp("sweep")
    spec, out = write_spec(tmp_path), tmp_path / "out"
    assert main(["sweep", spec, "--out", str(out), "--workers", "2"]) == 0
    return spec, out


def test_runs_csv_has_one_row_per_run_with_the_minimum_of_the_stored_series(tiny_sweep: tuple[str, Path]) -> None:
    _, out = tiny_sweep
    rows = read_runs(out)
    assert list(rows[0]) == ["epsilon", "delay.max", "seed", "lambda2_min", "mean_speed", "wall_time", "script_errors"]
    assert sorted((r["epsilon"], r["delay.max"], r["seed"]) for r in rows) == [
        ("0.1", "0.0", "3"), ("0.1", "0.0", "7"), ("0.3", "0.2", "3"), ("0.3", "0.2", "7")]
    for row in rows:
        index = 0 if row["epsilon"] == "0.1" else 1
        series = np.load(out / "series" / f"{index:03d}_seed{row['seed']}_lambda2.npy")
        assert series.shape == (20,)  # 2 s at 10 Hz
        assert float(row["lambda2_min"]) == pytest.approx(float(series.min()), rel=1e-6)
        assert float(row["wall_time"]) > 0 and row["script_errors"] == "0"
        assert 0 < float(row["mean_speed"]) <= 0.1  # random_walk's default speed, minus its first step


def test_same_seed_same_start_in_every_combination_and_start_meets_the_largest_epsilon(tiny_sweep: tuple[str, Path]) -> None:
    _, out = tiny_sweep
    first = {(index, seed): float(np.load(out / "series" / f"{index:03d}_seed{seed}_lambda2.npy")[0]) for index in (0, 1) for seed in (3, 7)}
    assert first[0, 3] == first[1, 3] and first[0, 7] == first[1, 7]
    assert first[0, 3] != first[0, 7]
    # The epsilon = 0.1 combination starts at lambda2 >= 0.3 too: the spec's largest epsilon.
    assert min(first.values()) >= 0.3


def test_table_has_mean_std_min_of_the_per_run_minima_in_grid_order(tiny_sweep: tuple[str, Path]) -> None:
    _, out = tiny_sweep
    runs = read_runs(out)
    assert table_header(out)[2:7] == ["lambda2_min mean", "lambda2_min std", "lambda2_min min", "mean_speed mean", "runs"]
    rows = table_rows(out)
    assert [row[:2] for row in rows] == [["0.1", "0.0"], ["0.3", "0.2"]]
    for row in rows:
        picked = [r for r in runs if [r["epsilon"], r["delay.max"]] == row[:2]]
        minima = np.array([float(r["lambda2_min"]) for r in picked])
        speed = np.mean([float(r["mean_speed"]) for r in picked])
        assert row[2:7] == [f"{minima.mean():.4f}", f"{minima.std(ddof=1):.4f}", f"{minima.min():.4f}", f"{speed:.4f}", "2"]


def test_figures_are_pngs(tiny_sweep: tuple[str, Path]) -> None:
    _, out = tiny_sweep
    for name in ("lambda2_000.png", "lambda2_001.png", "mean_speed_000.png", "summary_lambda2_min.png", "summary_mean_speed.png"):
        assert (out / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_resume_runs_only_what_is_missing(tiny_sweep: tuple[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec, finished = tiny_sweep
    out = tmp_path / "resumed"
    out.mkdir()
    (out / "spec.json").write_bytes((finished / "spec.json").read_bytes())
    (out / "series").mkdir()
    lines = (finished / "runs.csv").read_text().splitlines(keepends=True)
    kept, dropped = lines[:-1], lines[-1]
    # A finished run marked with an impossible value: a resume that re-ran it would overwrite it.
    marked = kept[1].split(",")
    marked[3] = "123.0"
    kept[1] = ",".join(marked)
    (out / "runs.csv").write_text("".join(kept))
    capsys.readouterr()
    assert main(["sweep", spec, "--out", str(out), "--workers", "2"]) == 0
    assert "1 runs done, 3 already" in capsys.readouterr().out
    resumed = (out / "runs.csv").read_text().splitlines(keepends=True)
    assert resumed[:-1] == kept
    wall_time = 5  # the one column a re-run may change
    redone, original = resumed[-1].split(","), dropped.split(",")
    assert redone[:wall_time] + redone[wall_time + 1:] == original[:wall_time] + original[wall_time + 1:]


def test_a_different_spec_does_not_mix_into_an_existing_directory(tiny_sweep: tuple[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, out = tiny_sweep
    runs = (out / "runs.csv").read_text()
    other = write_spec(tmp_path, TINY_SPEC.replace("duration = 2.0", "duration = 3.0"))
    assert main(["sweep", other, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"swarmrt: error: {out / 'spec.json'}: {out} holds 4 finished runs of another spec: ")
    assert "`run.duration` (2.0 there, 3.0 here)" in err and "script" not in err and len(err.splitlines()) == 1
    assert (out / "runs.csv").read_text() == runs


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (("duration = 2.0", "duraton = 2.0"), "unknown key `run.duraton`"),
        (("seeds = [3, 7]", "seeds = [3, 7]\nrepeat = 2"), "unknown key `sweep.repeat`"),
        (("seeds = [3, 7]", "seeds = 0"), "`sweep.seeds`"),
        (('"delay.max" = [0.0, 0.2]', '"delay.mx" = [0.0, 0.2]'), "unknown key `grid.delay.mx`"),
        (("[grid]", '[grid]\n"link.loss" = [0.5, 2.0]'), "`link.loss`"),
        (('"delay.max" = [0.0, 0.2]', '"delay.max" = 0.2'), "`grid.delay.max`"),
        (("[run]", '[grid.run]\nseed = [1, 2]\n[run]'), "`grid.run.seed`"),
        (("{ epsilon = 0.1, ", '{ "params.epsilo" = 0.1, '), "`sweep.exclude[0].params.epsilo`"),
        (('reduce = "min"', 'reduce = "lowest"'), "`report.lambda2_min.reduce`: expected one of"),
        (('reduce = "min"', 'reduce = "share"'), "`report.lambda2_min`: reduce = share needs a condition"),
        (('reduce = "min"', 'reduce = "min"\nequals = 1'), "`report.lambda2_min.equals`: reduce = min takes no condition"),
        (('reduce = "min"', 'reduce = "final"\nof = "robots"'), "`report.lambda2_min.reduce`: final needs one time series"),
        (('stats = ["mean"]', 'stats = ["average"]'), "`report.mean_speed.stats`"),
        (('line = "metrics.epsilon"', 'line = "metrics.epsilom"'), "`report.lambda2_min.line`: metrics.epsilom is not a config key; did you mean metrics.epsilon?"),
        (('line = "metrics.epsilon"', 'line = "maximum"'), "`report.lambda2_min.line`: expected a number, a config key"),
        (("[report.mean_speed]", "[report.seed]"), "`report.seed`: the name is already a column"),
        (('stats = ["mean"]', 'stats = ["mean"]\nwindow = 3'), "`report.mean_speed.window`: unknown key"),
        ((str(RANDOM_WALK), "no_such_script.py"), "script not found"),
        (("epsilon = [0.1, 0.3]", "epsilon = [0.1, 0.3, 0.1]"), "`grid.epsilon`: 0.1 is listed twice"),
        (('"delay.max" = [0.0, 0.2]', '"delay.max" = [0.0, 0.2, 0.20]'), "`grid.delay.max`: 0.2 is listed twice"),
        (("{ epsilon = 0.1, ", "{ epsilon = 0.2, "), "`sweep.exclude[0].epsilon`: 0.2 is not a value of `grid.epsilon` (0.1, 0.3)"),
    ],
)
def test_bad_spec_is_one_line_naming_file_and_key_with_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], edit: tuple[str, str], expected: str
) -> None:
    spec = write_spec(tmp_path, TINY_SPEC.replace(*edit))
    assert main(["sweep", spec, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert expected in err and "tiny" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_an_exclusion_of_a_value_a_cut_grid_no_longer_has_says_to_remove_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = write_spec(tmp_path, TINY_SPEC.replace('"delay.max" = [0.0, 0.2]', '"delay.max" = [0.2]'))  # one seed's trial run
    assert main(["sweep", spec, "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err.strip().endswith(
        "`sweep.exclude[1].delay.max`: 0.0 is not a value of `grid.delay.max` (0.2); an entry for a value the grid does "
        "not have excludes nothing: remove it (or correct the value)")


def test_ctrl_c_while_the_figures_are_drawn_says_the_runs_are_kept_and_the_same_command_draws_them(
        tiny_sweep: tuple[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    import shutil

    from swarmrt.experiments import report

    spec, finished = tiny_sweep
    out = tmp_path / "out"
    shutil.copytree(finished, out)  # every run done: the command only writes the table and figures

    def interrupted(*_args: object) -> list:
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "write_figures", interrupted)  # the command imports it when it runs
    capsys.readouterr()
    assert main(["sweep", spec, "--out", str(out)]) == 130
    [said] = capsys.readouterr().err.strip().splitlines()
    assert said.startswith("swarmrt sweep ") and said.endswith(
        f": interrupted while writing the table and figures; all 4 runs are in {out / 'runs.csv'}, and the same command writes them")


def test_the_list_piped_into_head_ends_without_a_traceback() -> None:
    swarmrt = Path(sys.executable).with_name("swarmrt")  # head leaves after the first line: the next print meets a closed pipe
    done = subprocess.run(f"set -o pipefail; {swarmrt} sweep --list | head -1", shell=True, executable="/bin/bash",
                          capture_output=True, text=True, timeout=60)
    assert done.stdout.startswith("ablation-delay ") and done.stderr == ""
    assert done.returncode == 141  # 128 + SIGPIPE, as a program the signal ended (cli_common.run_handler)


def test_unknown_spec_name_lists_the_built_ins(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sweep", "paper-dealy", "--out", "unused"]) == 2
    err = capsys.readouterr().err
    assert "paper-dealy" in err and "paper-delay" in err and len(err.strip().splitlines()) == 1


def test_list_shows_the_built_in_specs(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sweep", "--list"]) == 0
    out = capsys.readouterr().out
    assert "paper-delay" in out and "20 combinations x 20 seeds = 400 runs" in out and "ablation-delay" in out
    # One column of sizes after the names, however long the longest name (paper-delay-phases).
    lines = out.splitlines()
    starts = {len(line) - len(line.split(maxsplit=1)[1]) for line in lines}
    assert len(lines) >= 5 and len(starts) == 1, out


def test_counts_are_singular_for_one() -> None:
    from swarmrt.experiments.cli import _count

    assert [_count(n, "seed") for n in (0, 1, 2)] == ["0 seeds", "1 seed", "2 seeds"]


def test_paper_delay_spec_is_the_paper_protocol() -> None:
    spec = load_spec("paper-delay")
    assert spec.seeds == tuple(range(20)) and spec.script == SCRIPTS.path("connectivity").resolve()
    points = set()
    for combination in spec.combinations():
        config = spec.config(combination)
        n, epsilon, max_delay, variable = combination.values.values()
        points.add((n, epsilon, max_delay, variable))
        assert config.run.robots == config.params["N"] == n and config.run.duration == 50.0
        assert config.world.kind == "pymunk" and config.world.arena == "none"
        assert config.link.delay == (VariableDelay(max=max_delay, variable=True) if variable else max_delay)
        assert config.params["tau"] == max_delay and config.params["epsilon"] == config.metrics.epsilon == epsilon
        assert config.metrics.lambda2_range == 1.0 and config.metrics.sensing_radius is None
        assert {k: config.params[k] for k in ("R", "d_min", "u_max", "behavior", "k", "heuristic", "kappa")} == {
            "R": 1.0, "d_min": 0.25, "u_max": 0.2, "behavior": "disconnect", "k": 0.05, "heuristic": "constant", "kappa": 0.04}
    expected = {(n, e, d, v) for n in (5, 10) for e in (0.1, 0.3) for d in (0.0, 0.05, 0.1) for v in (False, True) if d > 0 or not v}
    assert points == expected and len(expected) == 20


def test_ablation_runs_every_heuristic_on_the_paper_seeds() -> None:
    paper, ablation = load_spec("paper-delay"), load_spec("ablation-delay")
    assert ablation.seeds == paper.seeds
    assert ablation.axes["params.heuristic"] == ["off", "constant", "age"]
    assert {tuple(c.values.values())[:-1] for c in ablation.combinations()} <= {tuple(c.values.values()) for c in paper.combinations()}


def test_paper_starts_depend_on_seed_and_N_only_and_follow_the_protocol() -> None:
    starts: dict[tuple[int, int], set] = {}
    for job in plan_runs(load_spec("paper-delay")):
        starts.setdefault((job.seed, job.config.run.robots), set()).add(tuple(map(tuple, job.config.world.positions)))
    assert len(starts) == 40 and all(len(poses) == 1 for poses in starts.values())
    assert len({poses for (poses,) in starts.values()}) == 40
    for (seed, n), (poses,) in starts.items():
        positions = np.array(poses)[:, :2]
        assert positions.shape == (n, 2)
        assert pdist(positions).min() >= 0.3
        assert positions.min() >= 0 and positions.max() <= 0.6 * math.sqrt(n)
        assert algebraic_connectivity(positions, 1.0) >= 0.3


CONNECTIVITY = SCRIPTS.path("connectivity")
COVERAGE_SPEC = f"""
[sweep]
script = "{CONNECTIVITY}"
seeds = [0, 1]

[grid]
"params.heuristic" = ["off", "constant"]

[run]
robots = 3
duration = 3.0

[world]
arena = [2.3, 2.3]

[metrics]
epsilon = 0.3
sensing_radius = 0.75

[params]
N = 3
epsilon = 0.3
behavior = "coverage"
sensing_radius = 0.75
arena = [2.3, 2.3]
""" + LAMBDA2_REPORT + """
[report.covered_area_final]
metric = "covered_area"
reduce = "final"
stats = ["mean", "std"]
gap = "max_coverage"
"""


@pytest.mark.slow
def test_a_coverage_sweep_reports_the_final_area_against_the_maximum(tmp_path: Path) -> None:
    out = tmp_path / "coverage"
    assert main(["sweep", write_spec(tmp_path, COVERAGE_SPEC, "coverage.toml"), "--out", str(out), "--workers", "2"]) == 0
    runs = read_runs(out)
    assert len(runs) == 4 and all(float(run["covered_area_final"]) > 0 for run in runs)
    assert table_header(out)[5:10] == ["covered_area_final mean", "covered_area_final std", "max_coverage",
                                       "covered_area_final gap mean", "covered_area_final gap std"]
    for row in table_rows(out):
        heuristic, final, maximum, deviation = row[0], float(row[5]), float(row[7]), float(row[8])
        finals = [float(r["covered_area_final"]) for r in runs if r["params.heuristic"] == heuristic]
        assert maximum == pytest.approx(3.7372, abs=1e-3)  # the connected optimum for 3 robots (max_coverage)
        assert final == pytest.approx(np.mean(finals), abs=1e-4)
        assert deviation == pytest.approx(maximum - final, abs=2e-4)  # each cell rounded to 4 decimals
    assert (out / "figures" / "covered_area_000.png").stat().st_size > 0


def test_a_coverage_sweep_needs_an_arena_and_a_sensing_radius(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = write_spec(tmp_path, COVERAGE_SPEC.replace("epsilon = 0.3\nsensing_radius = 0.75", "epsilon = 0.3"), "bad.toml")
    assert main(["sweep", spec, "--out", str(tmp_path / "out")]) == 2
    assert "`report.covered_area_final.gap`: the reference max_coverage needs metrics.sensing_radius" in capsys.readouterr().err


# runs.csv of TINY_SPEC as the sweep code before measures wrote it (the commit before "Sweeps:"),
# with params.epsilon as the axis: per-run mean speeds to the last bit, minima of true lambda2 to
# 12 digits (LAPACK's last bit depends on the BLAS kernels the CPU selects: docs/design.md).
BEFORE_MEASURES = {
    ("0.1", "0.0", "3"): ("0.4527389213077616", "0.09499999999999975"),
    ("0.1", "0.0", "7"): ("0.04327358945353054", "0.09499999999999982"),
    ("0.3", "0.2", "3"): ("0.4527389213077616", "0.09499999999999975"),
    ("0.3", "0.2", "7"): ("0.04327358945353054", "0.09499999999999982"),
}


def test_measures_give_the_per_run_numbers_of_the_code_before_them(tiny_sweep: tuple[str, Path]) -> None:
    _, out = tiny_sweep
    found = {(r["epsilon"], r["delay.max"], r["seed"]): (r["lambda2_min"], r["mean_speed"]) for r in read_runs(out)}
    assert found.keys() == BEFORE_MEASURES.keys()
    for run, (lambda2_min, mean_speed) in found.items():
        assert float(lambda2_min) == pytest.approx(float(BEFORE_MEASURES[run][0]), rel=1e-12, abs=0.0)
        assert mean_speed == BEFORE_MEASURES[run][1]


FOO_SCRIPT = """
def step(robot):
    robot.log("foo", (robot.id + robot.step_count) % 4)   # a metric swarmrt knows nothing about
"""


def test_a_metric_the_framework_does_not_know_is_swept_and_tabled(tmp_path: Path) -> None:
    (tmp_path / "foo.py").write_text(FOO_SCRIPT)
    spec = write_spec(tmp_path, """
[sweep]
script = "foo.py"
seeds = [0, 1]

[grid]
N = [2, 3]

[run]
duration = 1.0

[report.foo_mean]
metric = "foo"
of = "robots"
reduce = "mean"
stats = ["mean", "max"]

[report.foo_threes]
metric = "foo"
of = "robots"
reduce = "count"
equals = 3
stats = ["mean"]
""", "foo.toml")
    out = tmp_path / "out"
    assert main(["sweep", spec, "--out", str(out), "--workers", "1"]) == 0
    expected = {}
    for n in (2, 3):
        samples = [(robot + step) % 4 for robot in range(n) for step in range(10)]
        expected[str(n)] = (np.mean(samples), samples.count(3))
    for run in read_runs(out):
        assert (float(run["foo_mean"]), float(run["foo_threes"])) == pytest.approx(expected[run["N"]])
    assert table_header(out)[1:4] == ["foo_mean mean", "foo_mean max", "foo_threes mean"]
    for row in table_rows(out):
        mean, threes = expected[row[0]]
        assert row[1:4] == [f"{mean:.4f}", f"{mean:.4f}", f"{threes:.4f}"]
    assert "`foo_threes`: per run, the number of samples of `foo` with value == 3" in (out / "table.md").read_text()


def test_a_robot_log_value_without_of_robots_is_refused_before_any_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "foo.py").write_text(FOO_SCRIPT)
    spec = write_spec(tmp_path, """
[sweep]
script = "foo.py"
seeds = 1
[grid]
N = [2]
[run]
duration = 0.2
[report.foo]
metric = "foo"
reduce = "mean"
""", "foo.toml")
    assert main(["sweep", spec, "--out", str(tmp_path / "out"), "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"swarmrt: error: {spec}: `report.foo.metric`: no run of this sweep records a swarm metric `foo` (they record "
                   'lambda2, min_distance, mean_speed, packets/delivered_per_s, packets/dropped_per_s); a robot.log value '
                   'needs of = "robots"')
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("typo", "meant"), [("lamda2", "lambda2"), ("Lambda2", "lambda2"),
                                              ("packets_delivered_per_s", "packets/delivered_per_s")])
def test_a_misspelt_swarm_metric_is_refused_before_any_run_naming_file_key_and_the_metrics(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], typo: str, meant: str) -> None:
    spec = write_spec(tmp_path, TINY_SPEC.replace('metric = "lambda2"', f'metric = "{typo}"'))
    assert main(["sweep", spec, "--out", str(tmp_path / "out"), "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"swarmrt: error: {spec}: `report.lambda2_min.metric`: no run of this sweep records a swarm "
                          f"metric `{typo}` (they record lambda2, min_distance, mean_speed, packets/delivered_per_s, "
                          "packets/dropped_per_s)")
    assert f"did you mean {meant}?" in err and 'a robot.log value needs of = "robots"' in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_a_misspelt_swarm_metric_is_refused_before_the_scheduler_is_asked(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import dask

    spec = write_spec(tmp_path, TINY_SPEC.replace('metric = "lambda2"', 'metric = "lamda2"'))
    # Nothing listens there: a sweep that asked the scheduler first would fail naming --scheduler within 2 s.
    with dask.config.set({"distributed.comm.timeouts.connect": "2s"}):
        assert main(["sweep", spec, "--out", str(tmp_path / "out"), "--scheduler", "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"swarmrt: error: {spec}: `report.lambda2_min.metric`: no run of this sweep records") and "--scheduler" not in err
    assert not (tmp_path / "out").exists()


COVERED_AREA_SPEC = f"""
[sweep]
script = "{RANDOM_WALK}"
seeds = [0]

[grid]
N = [3]

[run]
duration = 0.3

[world]
arena = [2.0, 2.0]

[metrics]
sensing_radius = 0.4

[report.area]
metric = "covered_area"
reduce = "final"
"""


def test_covered_area_is_a_swarm_metric_with_a_sensing_radius_only(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "with"
    assert main(["sweep", write_spec(tmp_path, COVERED_AREA_SPEC), "--out", str(out), "--workers", "1"]) == 0
    (run,) = read_runs(out)
    assert 0 < float(run["area"]) <= 3 * math.pi * 0.4 ** 2
    spec = write_spec(tmp_path, COVERED_AREA_SPEC.replace("sensing_radius = 0.4", ""), "without.toml")
    assert main(["sweep", spec, "--out", str(tmp_path / "without"), "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert (f"{spec}: `report.area.metric`: no run of this sweep records the swarm metric `covered_area`: a run records it only "
            "with metrics.sensing_radius and a world.arena (these record lambda2,") in err
    assert not (tmp_path / "without").exists()


def test_the_hint_for_a_swarm_metric_no_run_records_is_what_makes_a_run_record_it() -> None:
    from swarmrt.experiments.runner import RECORDED_WITH, swarm_metrics

    explicit = {"layout": "explicit", "positions": [[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]]}
    for metric, (_, tree) in RECORDED_WITH.items():
        assert metric not in swarm_metrics(validate({"run": {"robots": 2}, "world": explicit}))
        assert metric in swarm_metrics(validate({"run": {"robots": 2}, **tree, "world": explicit | tree.get("world", {})})), metric


@pytest.mark.parametrize(
    ("axis", "lacking", "metric", "without", "with_"),
    [
        ('"world.kind" = ["kinematic", "pymunk"]', '"world.kind" = "kinematic"', "collisions",
         "world.kind = kinematic", "world.kind = pymunk"),
        ('"world.positioning" = [true, false]', '"world.positioning" = true', "velocity_without_pose",
         "world.positioning = true", "world.positioning = false"),
        ('"world.arena" = ["none", [2.0, 2.0]]', '"world.arena" = "none"', "covered_area",
         "world.arena = none", "world.arena = [2.0, 2.0]"),
    ],
)
def test_a_swarm_metric_some_combinations_do_not_record_is_refused_naming_one(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], axis: str, lacking: str, metric: str, without: str, with_: str) -> None:
    text = COVERED_AREA_SPEC.replace("N = [3]", f"N = [3]\n{axis}").replace('"covered_area"', f'"{metric}"')
    if "arena" in axis:
        text = text.replace("arena = [2.0, 2.0]", "")
    spec = write_spec(tmp_path, text)
    assert main(["sweep", spec, "--out", str(tmp_path / "out"), "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"swarmrt: error: {spec}: `report.area.metric`: the runs of combination 0 (N = 3, {without}) "
                          f"record no swarm metric `{metric}` (they record lambda2, ")
    assert f"those of combination 1 (N = 3, {with_}) do" in err and len(err.splitlines()) == 1
    assert "exclude the first (sweep.exclude) or report another metric" in err
    assert not (tmp_path / "out").exists()
    # Without the combination that lacks it, the same measure is accepted.
    accepted = load_spec(write_spec(tmp_path, text.replace("[sweep]", f"[sweep]\nexclude = [{{ {lacking} }}]"), "accepted.toml"))
    assert [metric in names for names in check_swarm_measures(accepted, plan_runs(accepted)).values()] == [True]


ROBOT_TYPOS = """
[report.fo_mean]
metric = "fo"
of = "robots"
reduce = "mean"

[report.lambda2_of_robots]
metric = "lambda2"
of = "robots"
reduce = "min"
"""


def test_a_robot_metric_no_run_logged_is_a_warning_after_the_runs_naming_what_they_logged(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "foo.py").write_text(FOO_SCRIPT)
    spec = write_spec(tmp_path, f"""
[sweep]
script = "foo.py"
seeds = [0, 1]
[grid]
N = [2]
[run]
duration = 0.2
[report.foo_count]
metric = "foo"
of = "robots"
reduce = "count"
{ROBOT_TYPOS}""", "foo.toml")
    out = tmp_path / "out"
    assert main(["sweep", spec, "--out", str(out), "--workers", "1"]) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if ": warning: " in line]
    prefix = f"swarmrt sweep foo: warning: {spec}: "
    assert warnings == [  # once the runs are over (a later run may log what the first did not), one line per measure
        f"{prefix}`report.fo_mean.metric`: no robot logged `fo` in any of the 2 runs of this sweep, so `fo_mean` is nan "
        "in every row of runs.csv; their robots logged foo; did you mean foo?",
        f"{prefix}`report.lambda2_of_robots.metric`: no robot logged `lambda2` in any of the 2 runs of this sweep, so "
        "`lambda2_of_robots` is nan in every row of runs.csv; their robots logged foo; `lambda2` is a swarm metric "
        '(of = "swarm", the default)']
    # As before: the sweep goes on, the measures are nan, a count of what is there is a number.
    assert [(run["foo_count"], run["fo_mean"], run["lambda2_of_robots"]) for run in read_runs(out)] == [("4.0", "nan", "nan")] * 2


def test_a_job_run_outside_a_sweep_still_refuses_a_swarm_metric_its_run_did_not_record(tmp_path: Path) -> None:
    spec = load_spec(write_spec(tmp_path, COVERED_AREA_SPEC))
    job = dataclasses.replace(plan_runs(spec)[0], measures=(parse_measure("x", {"metric": "nope", "reduce": "min"}, "test"),))
    with pytest.raises(ConfigError, match=r"report.x: this run recorded no swarm metric `nope` \(it recorded covered_area, lambda2,"):
        execute(job)


def test_the_documented_example_spec_is_a_valid_spec() -> None:
    from swarmrt.experiments.spec import parse_spec

    text = (REPO / "docs" / "experiments.md").read_text()
    example = text.split("```toml\n", 1)[1].split("```", 1)[0].replace('"controller.py"', f'"{RANDOM_WALK}"')
    spec = parse_spec(tomllib.loads(example), "example", "docs/experiments.md", REPO)
    assert [m.name for m in spec.measures] == ["lambda2_min", "recovery_time", "lambda2_min_reached", "regime_2_share", "frozen_steps"]
    assert len(spec.combinations()) == 2 * 2 * 3 * 2


def test_the_documented_swarm_metrics_are_those_a_run_records() -> None:
    from swarmrt.experiments.runner import swarm_metrics

    text = (REPO / "docs" / "experiments.md").read_text().split("| swarm metric | recorded |", 1)[1].split("\n\n", 1)[0]
    rows = [line.strip("|").split("|") for line in text.splitlines()[2:]]
    documented = [tuple(name.strip(" `") for name in names.split(",")) for names, _ in rows]
    explicit = {"layout": "explicit", "positions": [[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]]}
    configs = [{}, {"metrics": {"sensing_radius": 0.3}, "world": explicit | {"arena": [2.0, 2.0]}},
               {"world": explicit | {"kind": "pymunk"}}, {"world": explicit | {"positioning": False}}]
    always, *extra = documented
    for tree, expected in zip(configs, [(), *extra]):
        config = validate({"run": {"robots": 2}, "world": explicit} | tree)
        assert sorted(swarm_metrics(config)) == sorted(always + expected), tree
