"""Plan a sweep's runs and execute one run: a lockstep simulation reduced to the spec's measures.

Every run of one seed starts from the same poses in every combination: the start
is drawn from the seed and the layout settings only, and accepted when its true
lambda2 reaches the largest `metrics.epsilon` of the whole spec.

A RunJob carries everything a worker needs (the config, the script's source text,
the measures), so a worker on another machine needs swarmrt, not the spec's files.

Before the first run, `check_swarm_measures` asks each combination's config which swarm
metrics its runs record and refuses a swarm measure of any other name: a typo found
after the first run would cost that run's time. robot.log values are known only by
running, and a script may log one only on some event: `RobotMetricsSeen` gathers what the runs' robots
logged and, once the sweep's runs are over, names each `of = "robots"` measure that none of them fed.
"""

from __future__ import annotations

import difflib
import math
import time
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

from swarmrt.config import Config, ConfigError
from swarmrt.drivers.lockstep import LockstepSim
from swarmrt.experiments.measures import Measure
from swarmrt.experiments.spec import SweepSpec
from swarmrt.recorder import Recorder
from swarmrt.runtime import Script
from swarmrt.seeding import generator
from swarmrt.layout import initial_poses


@dataclass(frozen=True)
class RunJob:
    combination: int
    seed: int
    config: Config
    script_path: Path
    script_source: str
    measures: tuple[Measure, ...]

    @property
    def key(self) -> tuple[int, int]:
        return self.combination, self.seed


@dataclass(frozen=True)
class RunResult:
    combination: int
    seed: int
    values: dict[str, float]  # measure name -> this run's value
    series: dict[str, np.ndarray]  # swarm metric -> its value at each control step, float32 (for the figures)
    wall_time: float
    script_errors: int
    robot_metrics: tuple[str, ...]  # the robot.log names any robot of the run logged, sorted


def start_poses(config: Config, epsilon: float) -> np.ndarray:
    """(N, 3) start poses of a run, from its seed and layout settings only: connected at link.range,
    spread out, and with true lambda2 (at metrics.lambda2_range, else link.range) at least `epsilon`.

    A spec that sets `world.layout_max_lambda2` chose its own band of starts (e.g. below epsilon,
    to test recovery), which is kept as it is."""
    if config.world.layout_max_lambda2 is not None:
        return initial_poses(config, generator(config.run.seed, "layout"))
    world = config.world.model_copy(update={"layout_min_lambda2": max(epsilon, config.world.layout_min_lambda2)})
    return initial_poses(config.model_copy(update={"world": world}), generator(config.run.seed, "layout"))


def _with_start(config: Config, epsilon: float, starts: dict[tuple, list[list[float]]]) -> Config:
    """`config` with world.layout explicit, the start shared through `starts` by every run with the same layout inputs."""
    if config.world.layout == "explicit":
        return config
    world = config.world
    key = (config.run.seed, config.run.robots, world.layout_side, world.layout_min_distance,
           config.link.range, config.connection_range, world.layout_min_lambda2, world.layout_max_lambda2)
    if key not in starts:
        starts[key] = start_poses(config, epsilon).tolist()
    world = world.model_copy(update={"layout": "explicit", "positions": starts[key]})
    return config.model_copy(update={"world": world})


def plan_runs(spec: SweepSpec, skip: set[tuple[int, int]] = frozenset()) -> list[RunJob]:
    """Every (combination, seed) run of `spec` in grid order, seeds inner, except those in `skip`;
    each run's config has its start poses explicit, shared by all runs of a seed (see `start_poses`)."""
    epsilon = spec.accept_epsilon
    starts: dict[tuple, list[list[float]]] = {}
    return [
        RunJob(combination.index, seed, _with_start(spec.config(combination, seed), epsilon, starts), spec.script,
               spec.script_source, spec.measures)
        for combination in spec.combinations()
        for seed in spec.seeds
        if (combination.index, seed) not in skip
    ]


@cache
def _script(path: Path, source: str) -> Script:
    """The job's script, compiled once per worker process (the spec loader already checked it)."""
    return Script(path, compile(source, str(path), "exec"))


def execute(job: RunJob) -> RunResult:
    """One run in this process, reduced to the job's measures."""
    started = time.perf_counter()
    sim = LockstepSim(_script(job.script_path, job.script_source), job.config, Recorder(events_to=None))
    summary = sim.run(progress=False)
    samples = _samples(sim.recorder, job.measures)
    values = {}
    for measure in job.measures:
        times, found = samples[measure.of, measure.metric]
        if measure.of == "swarm" and not found:  # run_sweep refused it before any run; a job run by other code is not
            recorded = sorted({name for _, robot, name, _ in sim.recorder.rows if robot is None})
            raise ConfigError(f"report.{measure.name}: this run recorded no swarm metric `{measure.metric}` "
                              f"(it recorded {', '.join(recorded)}); a robot.log value needs of = \"robots\"")
        values[measure.name] = measure.value(np.asarray(times, dtype=np.float64), np.asarray(found, dtype=object), job.config)
    series = {metric: np.asarray(found, dtype=np.float32) for (of, metric), (_, found) in samples.items() if of == "swarm"}
    logged = tuple(sorted({name for _, robot, name, _ in sim.recorder.rows if robot is not None}))
    return RunResult(job.combination, job.seed, values, series, time.perf_counter() - started, int(summary["script_errors"]),
                     logged)


def _samples(recorder: Recorder, measures: tuple[Measure, ...]) -> dict[tuple[str, str], tuple[list[float], list]]:
    """(scope, metric) -> (times, values) of every metric a measure names, in recording order (one pass over the rows)."""
    wanted: dict[tuple[str, str], tuple[list[float], list]] = {(m.of, m.metric): ([], []) for m in measures}
    for time_, robot, name, value in recorder.rows:
        picked = wanted.get(("swarm" if robot is None else "robots", name))
        if picked is not None:
            picked[0].append(time_)
            picked[1].append(value)
    return wanted


# Robots that do nothing: what a run records of itself, whatever its script.
_IDLE = Script(Path("idle.py"), compile("def step(robot):\n    pass\n", "idle.py", "exec"))


def swarm_metrics(config: Config) -> tuple[str, ...]:
    """The swarm metrics a run of `config` records (robot id empty in metrics.csv), in recording order.

    Asked of the code that records them (SwarmMetrics, the lockstep's radio counters, the world's
    metrics()), not of a list kept here: one control step of `config` with robots that do nothing.
    `config` should have its start poses explicit (a job's has), so that no layout is drawn."""
    sim = LockstepSim(_IDLE, config, Recorder(events_to=None))
    sim.step()
    return tuple(name for _, robot, name, _ in sim.recorder.rows if robot is None)


def check_swarm_measures(spec: SweepSpec, jobs: list[RunJob]) -> dict[int, tuple[str, ...]]:
    """Combination index -> the swarm metrics its runs record, for each combination among `jobs` (a few ms each).
    ConfigError naming the spec file and `report.NAME.metric` when a swarm measure's metric is not among those
    of a combination it would run on (the config decides some: covered_area, collisions, velocity_without_pose)."""
    recorded: dict[int, tuple[str, ...]] = {}
    for job in jobs:
        if job.combination not in recorded:
            recorded[job.combination] = swarm_metrics(job.config)
    for measure in spec.measures:
        lacking = [index for index, names in recorded.items() if measure.of == "swarm" and measure.metric not in names]
        if lacking:
            raise ConfigError(_not_recorded(spec, measure, lacking, recorded))
    return recorded


# What makes a run record the swarm metrics its config decides, for the message refusing one (the check itself asks
# the code, swarm_metrics; test_sweep.py holds these hints to it).
RECORDED_WITH = {
    "covered_area": ("metrics.sensing_radius and a world.arena", {"metrics": {"sensing_radius": 0.3}, "world": {"arena": [2.0, 2.0]}}),
    "collisions": ('world.kind = "pymunk"', {"world": {"kind": "pymunk"}}),
    "velocity_without_pose": ("world.positioning = false", {"world": {"positioning": False}}),
}


def _not_recorded(spec: SweepSpec, measure: Measure, lacking: list[int], recorded: dict[int, tuple[str, ...]]) -> str:
    where = f"{spec.source}: `report.{measure.name}.metric`"
    having = [index for index in recorded if index not in lacking]
    if having:  # a swarm metric of some configs only: say which combination lacks it and which has it
        combinations = spec.combinations()
        first, more = combinations[lacking[0]], len(lacking) - 1
        return (f"{where}: the runs of combination {first.index} ({first.label}){f' and {more} more' if more else ''} "
                f"record no swarm metric `{measure.metric}` (they record {', '.join(recorded[first.index])}); those of "
                f"combination {having[0]} ({combinations[having[0]].label}) do: the config decides which swarm metrics "
                "a run records; exclude the first (sweep.exclude) or report another metric (docs/experiments.md)")
    names = list(dict.fromkeys(name for names in recorded.values() for name in names))
    if measure.metric in RECORDED_WITH:
        return (f"{where}: no run of this sweep records the swarm metric `{measure.metric}`: a run records it only with "
                f"{RECORDED_WITH[measure.metric][0]} (these record {', '.join(names)}; docs/experiments.md)")
    return (f"{where}: no run of this sweep records a swarm metric `{measure.metric}` (they record {', '.join(names)})"
            f"{_near_miss(measure.metric, names)}; a robot.log value needs of = \"robots\"")


class RobotMetricsSeen:
    """The robot.log names a sweep's runs logged, for the warning on `of = "robots"` measures whose metric none logged.

    A script may log a metric only on some event (a neighbour in sight, after some time), so one run without it says
    nothing; the sweep asks once its runs are over. Each RunResult names what its robots logged, whichever executor
    ran it. Runs already in runs.csv (a resume) are judged by their rows: a value other than the one a run without
    the metric gets (`Measure.value_without_samples`) shows that their robots logged it."""

    def __init__(self, spec: SweepSpec, earlier_rows: Sequence[dict[str, str]] = ()) -> None:
        self.spec = spec
        self.runs = 0  # results added: the runs of this command
        self.logged: set[str] = set()
        self.earlier = len(earlier_rows)
        self.shown = {measure.metric for measure in spec.measures if measure.of == "robots"
                      for row in earlier_rows if _shows_samples(measure, row.get(measure.name, ""))}

    def add(self, result: RunResult) -> None:
        self.runs += 1
        self.logged.update(result.robot_metrics)

    def warnings(self, swarm: Collection[str] = (), interrupted: bool = False) -> list[str]:
        """One line per `of = "robots"` measure whose metric no robot of these runs logged (none after no run): the
        runs, the measure's value in their rows, what their robots did log and a near miss among those, or that the
        name is one of `swarm`, the runs' swarm metrics."""
        if not self.runs:
            return []
        logged = sorted(self.logged | self.shown)  # what these runs logged, and what the rows of those before show
        one = self.runs == 1
        runs = "the 1 run" if one else f"any of the {self.runs} runs"
        if self.earlier:
            span = (f"{runs} this command ran, and the {self.earlier} already in runs.csv "
                    f"{'has' if self.earlier == 1 else 'have'} the value of a run without it")
        else:
            span = f"{runs} {'finished so far' if interrupted else 'of this sweep'}"
        lines = []
        for measure in self.spec.measures:
            if measure.of != "robots" or measure.metric in self.logged or measure.metric in self.shown:
                continue
            hint = (f'; `{measure.metric}` is a swarm metric (of = "swarm", the default)' if measure.metric in swarm
                    else _near_miss(measure.metric, logged))
            lines.append(f"{self.spec.source}: `report.{measure.name}.metric`: no robot logged `{measure.metric}` in "
                         f"{span}, so `{measure.name}` is {measure.value_without_samples!r} in every row of runs.csv; "
                         f"{'its' if one and not self.earlier else 'their'} robots logged {', '.join(logged) or 'nothing'}"
                         f"{hint}")
        return lines


def _shows_samples(measure: Measure, cell: str) -> bool:
    """Whether a runs.csv value of `measure` shows that its run had samples of the metric."""
    try:
        value = float(cell)
    except ValueError:
        return False
    without = measure.value_without_samples
    return not (math.isnan(value) if math.isnan(without) else value == without)


def _near_miss(name: str, names: Sequence[str]) -> str:
    close = difflib.get_close_matches(name, names, n=1)
    return f"; did you mean {close[0]}?" if close else ""
