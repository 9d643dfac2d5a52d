"""What a sweep reports: measures, each a metric reduced to one number per run, then aggregated over runs.

A measure is one `[report.NAME]` table of a spec:

    [report.lambda2_min]
    metric = "lambda2"          # a swarm metric (SwarmMetrics, radio, world) or a robot.log name
    of = "swarm"                # "swarm" (default): one value per step; "robots": robot.log samples
    reduce = "min"              # per run, see REDUCERS
    stats = ["mean", "std", "min"]   # per combination, over its runs, see AGGREGATES
    line = "metrics.epsilon"    # optional: a line on the figures (a number, a config key, a REFERENCES name)

`count`, `share` and `time_to` take a condition on each sample: `equals = V`,
`at_least = X` or `at_most = X` (X a number or a config key such as
"metrics.epsilon"); `count` without one counts the samples. With `of = "robots"`
the samples of all robots are pooled (one per robot-step when the script logs
every step), so `share` is a share of robot-steps; a metric a robot never logged
in a run counts 0 and reduces to nan otherwise. `gap = REF` (a number, config key
or REFERENCES name) also reports REF per combination and the `stats` of REF minus
each run's value, and draws REF as the line. `after_reaching = X` (a number or
config key; swarm metrics) reduces only the samples from the first one >= X on
(the minimum of lambda2 once it has reached epsilon); nan if none reaches X.

NAME is the column of runs.csv; the value written there is the per-run value.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from functools import cache
from typing import Any, Callable, Literal

import numpy as np
from pydantic import BaseModel

from swarmrt.config import Config, ConfigError

Scope = Literal["swarm", "robots"]


def _time_to(values: np.ndarray, times: np.ndarray, hits: np.ndarray | None) -> float:
    assert hits is not None
    reached = np.flatnonzero(hits)
    return float(times[reached[0]] - times[0]) if reached.size else math.nan


def _count(values: np.ndarray, times: np.ndarray, hits: np.ndarray | None) -> float:
    return float(values.size if hits is None else np.count_nonzero(hits))


def _share(values: np.ndarray, times: np.ndarray, hits: np.ndarray | None) -> float:
    assert hits is not None
    return float(np.count_nonzero(hits) / hits.size) if hits.size else math.nan


def _numeric(reduce: Callable[[np.ndarray], Any]) -> Callable[[np.ndarray, np.ndarray, np.ndarray | None], float]:
    def reducer(values: np.ndarray, times: np.ndarray, hits: np.ndarray | None) -> float:
        return float(reduce(values.astype(np.float64))) if values.size else math.nan
    return reducer


@dataclass(frozen=True)
class Reducer:
    """One number from a run's samples (values and their times, in order) and, with a condition, which samples meet it."""

    describe: str  # "the minimum of {metric}": how table.md explains the column
    reduce: Callable[[np.ndarray, np.ndarray, np.ndarray | None], float]
    condition: Literal["none", "optional", "required"] = "none"
    series_only: bool = False  # needs one time series: swarm metrics only


REDUCERS: dict[str, Reducer] = {
    "min": Reducer("the minimum over time of {metric}", _numeric(np.min)),
    "max": Reducer("the maximum over time of {metric}", _numeric(np.max)),
    "mean": Reducer("the mean over time of {metric}", _numeric(np.mean)),
    "sum": Reducer("the sum of {metric}", _numeric(np.sum)),
    "first": Reducer("the first value of {metric}", _numeric(lambda v: v[0]), series_only=True),
    "final": Reducer("the final value of {metric}", _numeric(lambda v: v[-1]), series_only=True),
    "count": Reducer("the number of samples of {metric}{where}", _count, "optional"),
    "share": Reducer("the share of samples of {metric}{where}", _share, "required"),
    "time_to": Reducer("the time (s) from the start until {metric}{where} first holds (nan: never)", _time_to, "required",
                       series_only=True),
}


def _nan_safe(reduce: Callable[[np.ndarray], float], least: int = 1) -> Callable[[np.ndarray], float]:
    """`reduce` over the finite values (a run that never met a time_to condition is nan); nan below `least` of them."""
    def aggregate(values: np.ndarray) -> float:
        finite = values[np.isfinite(values)]
        return float(reduce(finite)) if finite.size >= least else math.nan
    return aggregate


# Over the runs of one combination. std is the sample standard deviation (ddof = 1).
AGGREGATES: dict[str, Callable[[np.ndarray], float]] = {
    "mean": _nan_safe(np.mean),
    "std": _nan_safe(lambda v: np.std(v, ddof=1), least=2),
    "min": _nan_safe(np.min),
    "max": _nan_safe(np.max),
    "median": _nan_safe(np.median),
    "sum": _nan_safe(np.sum),
    "finite": lambda v: float(np.count_nonzero(np.isfinite(v))),
}


@dataclass(frozen=True)
class NamedReference:
    """A per-combination value computed from its config: `inputs` (cheap, checked when the spec loads) then `compute`."""

    describe: str
    inputs: Callable[[Config], tuple]
    compute: Callable[..., float]


def _coverage_inputs(config: Config) -> tuple:
    if config.metrics.sensing_radius is None or config.world.arena == "none":
        raise ConfigError("the reference max_coverage needs metrics.sensing_radius and world.arena = [w, h]")
    return (config.run.robots, config.metrics.sensing_radius, tuple(config.world.arena), config.connection_range,
            config.metrics.epsilon or 0.0)


def _coverage_optimum(robots: int, sensing_radius: float, arena: tuple[float, float], R: float, epsilon: float) -> float:
    from swarmrt.control.coverage import arena_polygon
    from swarmrt.experiments.max_coverage import max_coverage

    return max_coverage(robots, sensing_radius, arena_polygon(*arena), R, epsilon, rng=np.random.default_rng(0))[0]


# Named values a measure can draw as its line or report its gap to. One entry per reference.
REFERENCES: dict[str, NamedReference] = {
    "max_coverage": NamedReference("the largest area (m^2) the robots can cover with true lambda2 >= metrics.epsilon",
                                   _coverage_inputs, _coverage_optimum),
}


@cache
def _computed(name: str, inputs: tuple) -> float:
    return REFERENCES[name].compute(*inputs)


Reference = float | str  # a number, a dotted config key, or a REFERENCES name


def reference_value(reference: Reference, config: Config) -> float | None:
    """The value of `reference` for one combination's config (None: a config key that is unset, or a missing param).
    ConfigError for a key no config has."""
    if isinstance(reference, float):
        return reference
    if reference in REFERENCES:
        return _computed(reference, REFERENCES[reference].inputs(config))
    node: Any = config
    parts = reference.split(".")
    for depth, part in enumerate(parts):
        if isinstance(node, dict):
            node = node.get(part)
        elif isinstance(node, BaseModel) and part in type(node).model_fields:
            node = getattr(node, part)
        else:
            keys = list(type(node).model_fields) if isinstance(node, BaseModel) else []
            close = difflib.get_close_matches(part, keys, n=1)
            hint = f"; did you mean {'.'.join([*parts[:depth], close[0]])}?" if close else ""
            raise ConfigError(f"{reference} is not a config key{hint}")
    if node is None:
        return None
    if isinstance(node, bool) or not isinstance(node, int | float):
        raise ConfigError(f"{reference} is {node!r}, not a number")
    return float(node)


@dataclass(frozen=True)
class Measure:
    """One reported number per run: `reduce` of `metric`'s samples (under a condition for count, share, time_to)."""

    name: str
    metric: str
    of: Scope
    reduce: str
    stats: tuple[str, ...]
    equals: Any = None
    at_least: Reference | None = None
    at_most: Reference | None = None
    line: Reference | None = None
    gap: Reference | None = None
    after_reaching: Reference | None = None

    @property
    def condition(self) -> str:
        if self.equals is not None:
            return f" == {self.equals!r}"
        if self.at_least is not None:
            return f" >= {self.at_least}"
        if self.at_most is not None:
            return f" <= {self.at_most}"
        return ""

    def check(self, config: Config, where: str) -> None:
        """ConfigError naming `where` when a bound or gap this measure needs is missing in `config` (a combination's)."""
        for key in ("at_least", "at_most", "gap", "line", "after_reaching"):
            reference = getattr(self, key)
            try:
                if isinstance(reference, str) and reference in REFERENCES:
                    REFERENCES[reference].inputs(config)  # computed when the report is written
                elif reference is not None and reference_value(reference, config) is None and key != "line":
                    raise ConfigError(f"{reference} is not set")  # a line may be absent (no epsilon: no line)
            except ConfigError as error:
                raise ConfigError(f"{where}: `report.{self.name}.{key}`: {error}") from None

    def describe(self) -> str:
        where = self.condition and ("" if self.reduce == "time_to" else " with value") + self.condition
        text = REDUCERS[self.reduce].describe.format(metric=f"`{self.metric}`", where=where)
        if self.after_reaching is not None:
            text += f" from the first sample >= {self.after_reaching} on (nan: never reached)"
        return text + (" (robot.log samples of all robots)" if self.of == "robots" else "")

    @property
    def value_without_samples(self) -> float:
        """The per-run value of a run with no sample of `metric` (a robot metric no robot logged): 0 for count, else nan."""
        return 0.0 if self.reduce == "count" else math.nan

    def value(self, times: np.ndarray, values: np.ndarray, config: Config) -> float:
        """The per-run number from this run's samples of `metric` (in time order) under `config`."""
        reducer = REDUCERS[self.reduce]
        if self.after_reaching is not None:
            reached = np.flatnonzero(self._numbers(values) >= reference_value(self.after_reaching, config))
            if not reached.size:
                return math.nan
            times, values = times[reached[0]:], values[reached[0]:]
        hits = None
        if self.equals is not None:
            hits = np.array([value == self.equals for value in values], dtype=bool)
        elif self.at_least is not None or self.at_most is not None:
            numbers = self._numbers(values)
            bound = reference_value(self.at_least if self.at_least is not None else self.at_most, config)
            hits = numbers >= bound if self.at_least is not None else numbers <= bound
        elif self.reduce != "count":
            values = self._numbers(values)
        return reducer.reduce(values, times, hits)

    def _numbers(self, values: np.ndarray) -> np.ndarray:
        try:
            return np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError):
            raise ConfigError(f"report.{self.name}: `{self.metric}` has values that are not numbers "
                              f"(e.g. {next(v for v in values if not isinstance(v, int | float))!r}); "
                              "use count or share with equals = ...") from None


MEASURE_KEYS = ("metric", "of", "reduce", "stats", "equals", "at_least", "at_most", "line", "gap", "after_reaching")


def parse_measure(name: str, table: Any, source: str) -> Measure:
    """A `[report.NAME]` table; ConfigError naming `source` and the key at fault."""
    where = f"{source}: `report.{name}"
    if not isinstance(table, dict):
        raise ConfigError(f"{where}`: expected a table with metric and reduce")
    for key in table:
        if key not in MEASURE_KEYS:
            raise ConfigError(f"{where}.{key}`: unknown key (expected one of {', '.join(MEASURE_KEYS)})")
    metric, of, reduce = table.get("metric"), table.get("of", "swarm"), table.get("reduce")
    if not isinstance(metric, str) or not metric:
        raise ConfigError(f"{where}.metric`: the name of a swarm metric or of a robot.log value is required")
    if of not in ("swarm", "robots"):
        raise ConfigError(f'{where}.of`: expected "swarm" or "robots", got {of!r}')
    if reduce not in REDUCERS:
        raise ConfigError(f"{where}.reduce`: expected one of {', '.join(REDUCERS)}, got {reduce!r}")
    reducer = REDUCERS[reduce]
    if reducer.series_only and of == "robots":
        raise ConfigError(f'{where}.reduce`: {reduce} needs one time series; of = "robots" pools many (use min, max, mean, sum, count, share)')
    stats = table.get("stats", ["mean", "std", "min", "max"])
    if not isinstance(stats, list) or not stats or any(s not in AGGREGATES for s in stats) or len(set(stats)) != len(stats):
        raise ConfigError(f"{where}.stats`: expected a list of distinct names from {', '.join(AGGREGATES)}, got {stats!r}")
    conditions = [key for key in ("equals", "at_least", "at_most") if key in table]
    if len(conditions) > 1:
        raise ConfigError(f"{where}`: give one of equals, at_least, at_most, not {' and '.join(conditions)}")
    if conditions and reducer.condition == "none":
        raise ConfigError(f"{where}.{conditions[0]}`: reduce = {reduce} takes no condition (count, share and time_to do)")
    if not conditions and reducer.condition == "required":
        raise ConfigError(f"{where}`: reduce = {reduce} needs a condition: equals, at_least or at_most")
    equals = table.get("equals")
    if equals is not None and not isinstance(equals, bool | int | float | str):
        raise ConfigError(f"{where}.equals`: expected a number, true/false or a string")
    if "after_reaching" in table and of == "robots":
        raise ConfigError(f'{where}.after_reaching`: needs one time series; of = "robots" pools many')
    references = ("at_least", "at_most", "line", "gap", "after_reaching")
    bounds = {key: _parse_reference(table[key], f"{where}.{key}`") for key in references if key in table}
    return Measure(name, metric, of, reduce, tuple(stats), equals, *(bounds.get(key) for key in references))


def _parse_reference(value: Any, where: str) -> Reference:
    if isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    sections = set(Config.model_fields)
    if isinstance(value, str) and (value in REFERENCES or ("." in value and value.split(".")[0] in sections)):
        return value
    raise ConfigError(f"{where}: expected a number, a config key ({', '.join(f'{s}.*' for s in sorted(sections))}) "
                      f"or one of {', '.join(REFERENCES)}, got {value!r}")
