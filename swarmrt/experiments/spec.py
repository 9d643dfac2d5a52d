"""A sweep spec: a grid of configurations times seeds, and the measures it reports (docs/experiments.md).

A spec is a run configuration (the `run`, `link`, `world`, `control`, `metrics`,
`params` sections every run shares) plus three kinds of table:

    [sweep]
    script = "connectivity"              # a built-in example script, or a path relative to the spec file
    seeds = 20                           # seeds 0..19, or a list of seeds
    description = "one line for `swarmrt sweep --list`"
    exclude = [{ "delay.max" = 0.0, "delay.variable" = true }]   # partial assignments to skip

    [grid]                               # axes in order: the first varies slowest
    N = [5, 10]
    epsilon = [0.1, 0.3]

    [report.lambda2_min]                 # one column of runs.csv per measure (swarmrt.experiments.measures)
    metric = "lambda2"
    reduce = "min"
    stats = ["mean", "std", "min"]
    line = "metrics.epsilon"

A grid axis is a dotted config key or one of the DERIVED_AXES, which set
several keys at once so that a spec states the protocol, not its plumbing.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarmrt.bundled import SCRIPTS
from swarmrt.config import Config, ConfigError, set_dotted, validate
from swarmrt.experiments.measures import Measure, parse_measure
from swarmrt.runtime import Script, ScriptError

# Axis -> the config keys it sets. "N": run.robots and params.N (the swarm size a script is told).
# "epsilon": params.epsilon (the controller's bound) and metrics.epsilon (the line it is judged by).
# "delay.max": link.delay = the max (every robot the same delay) or, with "delay.variable" = true,
# {max, variable = true} (each robot's delay drawn in [0, max]); params.tau = the max (the
# heuristic's constant tau). "delay.variable" alone is meaningless and is refused.
DERIVED_AXES: dict[str, tuple[str, ...]] = {
    "N": ("run.robots", "params.N"),
    "epsilon": ("params.epsilon", "metrics.epsilon"),
    "delay.max": ("link.delay", "params.tau"),
    "delay.variable": ("link.delay",),
}
SWEEP_KEYS = ("script", "seeds", "description", "exclude")
# Columns of runs.csv after the axes and the seed, besides the measures.
RUN_COLUMNS = ("wall_time", "script_errors")
_MEASURE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


@dataclass(frozen=True)
class Combination:
    """One point of the grid: `values` maps each axis (in grid order) to its value."""

    index: int
    values: dict[str, Any]

    @property
    def cells(self) -> tuple[str, ...]:
        """The values as they appear in runs.csv and table.md."""
        return tuple(cell(value) for value in self.values.values())

    @property
    def label(self) -> str:
        return ", ".join(f"{axis} = {cell(value)}" for axis, value in self.values.items())


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep: base config tree, grid axes, exclusions, seeds, the script and the measures."""

    name: str
    source: str
    description: str
    script: Path
    script_as_written: str  # sweep.script of the spec: a path relative to the spec file, or a built-in's name
    script_source: str  # the script's text, read once: what every run executes
    seeds: tuple[int, ...]
    base: dict[str, Any]
    axes: dict[str, list[Any]]
    exclude: tuple[dict[str, Any], ...]
    measures: tuple[Measure, ...]
    report: dict[str, Any]  # the [report] tables as written (part of the identity)

    def combinations(self) -> list[Combination]:
        """The grid in order (first axis slowest), without the excluded points."""
        points = (dict(zip(self.axes, values)) for values in itertools.product(*self.axes.values()))
        kept = [p for p in points if not any(all(p[a] == v for a, v in rule.items()) for rule in self.exclude)]
        return [Combination(index, values) for index, values in enumerate(kept)]

    @property
    def runs(self) -> int:
        return len(self.combinations()) * len(self.seeds)

    @property
    def columns(self) -> list[str]:
        """The header of runs.csv."""
        return [*self.axes, "seed", *(m.name for m in self.measures), *RUN_COLUMNS]

    @property
    def accept_epsilon(self) -> float:
        """The lambda2 every start must reach: the largest metrics.epsilon of any combination (0 if none)."""
        return max((self.config(c).metrics.epsilon or 0.0 for c in self.combinations()), default=0.0)

    def config(self, combination: Combination, seed: int | None = None) -> Config:
        """The validated config of `combination` (with run.seed = `seed` when given)."""
        tree = copy.deepcopy(self.base)
        settings: dict[str, Any] = {} if seed is None else {"run.seed": seed}
        for axis, value in combination.values.items():
            if axis == "delay.max":
                variable = combination.values.get("delay.variable", False)
                settings |= {"link.delay": {"max": value, "variable": True} if variable else value, "params.tau": value}
            elif axis in DERIVED_AXES:
                if axis != "delay.variable":  # folded into link.delay by "delay.max"
                    settings |= dict.fromkeys(DERIVED_AXES[axis], value)
            else:
                settings[axis] = value
        for key, value in settings.items():
            set_dotted(tree, key, value, f"{self.source}: grid")
        return validate(tree, self.source)

    def identity(self) -> dict[str, Any]:
        """What makes two sweeps the same experiment (stored as spec.json, compared on resume): what the runs
        execute and report. Not the spec's file name nor the script's path: a renamed copy is the same experiment."""
        return {"script_sha256": hashlib.sha256(self.script_source.encode()).hexdigest(), "seeds": list(self.seeds),
                "base": self.base, "grid": self.axes, "exclude": list(self.exclude), "report": self.report}


def cell(value: Any) -> str:
    """A swept value as text: TOML spelling for booleans, JSON for lists and tables."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float | str):
        return str(value)
    return json.dumps(value, sort_keys=True)


def flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """TOML tables to dotted keys, so `delay.max = [...]` and `"delay.max" = [...]` mean the same."""
    flat: dict[str, Any] = {}
    for key, value in table.items():
        if isinstance(value, dict):
            flat |= flatten(value, f"{prefix}{key}.")
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def parse_spec(tree: dict[str, Any], name: str, source: str, base_dir: Path) -> SweepSpec:
    """Validate a spec tree (parsed TOML); raise ConfigError naming `source` and the key at fault."""
    tree = dict(tree)
    sweep = tree.pop("sweep", None)
    grid = tree.pop("grid", None)
    report = tree.pop("report", None)
    if not isinstance(sweep, dict):
        raise ConfigError(f"{source}: a spec needs a [sweep] table with script and seeds")
    for key in sweep:
        if key not in SWEEP_KEYS:
            raise ConfigError(f"{source}: unknown key `sweep.{key}` (expected one of {', '.join(SWEEP_KEYS)})")
    script_as_written = sweep.get("script")
    if not isinstance(script_as_written, str):
        raise ConfigError(f"{source}: `sweep.script`: the controller script's path (a string) is required")
    seeds = _parse_seeds(sweep.get("seeds"), source)
    description = sweep.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"{source}: `sweep.description`: expected a string")
    axes = _parse_axes(grid, source)
    exclude = _parse_exclude(sweep.get("exclude", []), axes, source)
    measures = _parse_report(report, axes, source)
    validate(tree, source)
    try:
        script = Script.load(SCRIPTS.resolve(script_as_written, base_dir))
    except (ScriptError, ConfigError) as error:
        raise ConfigError(f"{source}: `sweep.script`: {error}") from None
    spec = SweepSpec(name, source, description, script.path, script_as_written, script.path.read_text(), seeds, tree,
                     axes, exclude, measures, report)
    combinations = spec.combinations()
    if not combinations:
        raise ConfigError(f"{source}: `sweep.exclude` leaves no combination of the grid")
    for combination in combinations:
        config = spec.config(combination)
        for measure in measures:
            measure.check(config, source)
    return spec


def _parse_seeds(seeds: Any, source: str) -> tuple[int, ...]:
    if isinstance(seeds, int) and not isinstance(seeds, bool) and seeds >= 1:
        return tuple(range(seeds))
    if (isinstance(seeds, list) and seeds and all(isinstance(s, int) and not isinstance(s, bool) for s in seeds)
            and len(set(seeds)) == len(seeds)):
        return tuple(seeds)
    raise ConfigError(f"{source}: `sweep.seeds`: expected a count >= 1 or a list of distinct integers, got {seeds!r}")


def _parse_axes(grid: Any, source: str) -> dict[str, list[Any]]:
    if not isinstance(grid, dict) or not grid:
        raise ConfigError(f"{source}: a spec needs a [grid] table with at least one axis")
    axes = flatten(grid)
    sections = set(Config.model_fields)
    for axis, values in axes.items():
        if axis not in DERIVED_AXES and ("." not in axis or axis.split(".")[0] not in sections):
            raise ConfigError(
                f"{source}: unknown key `grid.{axis}`: an axis is a config key ({', '.join(f'{s}.*' for s in sorted(sections))}) "
                f"or one of {', '.join(DERIVED_AXES)}"
            )
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{source}: `grid.{axis}`: an axis is a non-empty list of values")
        cells = [cell(value) for value in values]  # a run's row in runs.csv is found by these
        repeated = [text for number, text in enumerate(cells) if text in cells[:number]]
        if repeated:
            raise ConfigError(f"{source}: `grid.{axis}`: {repeated[0]} is listed twice (each value of an axis once)")
    if "delay.variable" in axes:
        if "delay.max" not in axes:
            raise ConfigError(f"{source}: `grid.delay.variable` needs a `grid.delay.max` axis")
        if not all(isinstance(v, bool) for v in axes["delay.variable"]):
            raise ConfigError(f"{source}: `grid.delay.variable`: values must be true or false")
    derived_targets = {key for axis in axes if axis in DERIVED_AXES for key in DERIVED_AXES[axis]}
    for axis in axes:
        if axis == "run.seed":
            raise ConfigError(f"{source}: `grid.run.seed`: seeds come from `sweep.seeds`")
        if axis in derived_targets:
            raise ConfigError(f"{source}: `grid.{axis}` is already set by a derived axis ({', '.join(DERIVED_AXES)})")
    return axes


def _parse_exclude(exclude: Any, axes: dict[str, list[Any]], source: str) -> tuple[dict[str, Any], ...]:
    if not isinstance(exclude, list) or not all(isinstance(rule, dict) for rule in exclude):
        raise ConfigError(f"{source}: `sweep.exclude`: expected a list of tables like {{ \"delay.max\" = 0.0 }}")
    rules = tuple(flatten(rule) for rule in exclude)
    for number, rule in enumerate(rules):
        for axis, value in rule.items():
            if axis not in axes:
                raise ConfigError(f"{source}: `sweep.exclude[{number}].{axis}`: not an axis of [grid]")
            if not any(value == candidate for candidate in axes[axis]):
                raise ConfigError(f"{source}: `sweep.exclude[{number}].{axis}`: {cell(value)} is not a value of "
                                  f"`grid.{axis}` ({', '.join(map(cell, axes[axis]))}); an entry for a value the grid does "
                                  "not have excludes nothing: remove it (or correct the value)")
    return rules


def _parse_report(report: Any, axes: dict[str, list[Any]], source: str) -> tuple[Measure, ...]:
    if not isinstance(report, dict) or not report:
        raise ConfigError(f"{source}: a spec needs at least one [report.NAME] table: the metric it reports and its "
                          'reduction per run, e.g. metric = "lambda2", reduce = "min"')
    taken = {*axes, "seed", *RUN_COLUMNS}
    for name in report:
        if not _MEASURE_NAME.fullmatch(name):
            raise ConfigError(f"{source}: `report.{name}`: a measure's name is a word (letters, digits, _): it names a column")
        if name in taken:
            raise ConfigError(f"{source}: `report.{name}`: the name is already a column of runs.csv")
    return tuple(parse_measure(name, table, source) for name, table in report.items())
