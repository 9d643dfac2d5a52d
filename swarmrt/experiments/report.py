"""A sweep's report from runs.csv: per combination, each measure's aggregates over the runs (table.md)
and figures (each swarm metric over time per combination, each measure's summary across combinations)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarmrt.experiments.measures import AGGREGATES, Measure, Reference, reference_value
from swarmrt.experiments.spec import Combination, SweepSpec, cell
from swarmrt.experiments.store import RunStore, metric_file_name


@dataclass(frozen=True)
class CombinationStats:
    """The per-run values of every measure for one combination, in seed order."""

    combination: Combination
    seeds: tuple[int, ...]
    values: dict[str, np.ndarray]  # measure name -> one value per run
    script_errors: int  # summed over the runs

    def aggregate(self, measure: Measure, stat: str) -> float:
        return AGGREGATES[stat](self.values[measure.name])


def summarize(spec: SweepSpec, out: Path) -> list[CombinationStats]:
    """Stats of every combination in grid order, from `out`/runs.csv."""
    store = RunStore(out, spec)
    found: dict[int, dict[int, dict[str, str]]] = {c.index: {} for c in store.combinations}
    for row in store.rows():
        found[store.combination_of(row).index][int(row["seed"])] = row
    stats = []
    for combination in store.combinations:
        rows = found[combination.index]
        seeds = tuple(sorted(rows))
        values = {m.name: np.array([float(rows[s][m.name]) for s in seeds], dtype=float) for m in spec.measures}
        stats.append(CombinationStats(combination, seeds, values, sum(int(rows[s]["script_errors"]) for s in seeds)))
    return stats


def _number(value: float | None, stat: str | None = None) -> str:
    """A table cell: 4 decimals, a count (the `finite` aggregate) as an integer, – for none."""
    if value is None or math.isnan(value):
        return "–"
    return f"{value:.0f}" if stat == "finite" else f"{value:.4f}"


def _reference(reference: Reference | None, spec: SweepSpec, combination: Combination) -> float | None:
    return None if reference is None else reference_value(reference, spec.config(combination))


def figure_paths(spec: SweepSpec, combination: Combination) -> dict[str, str]:
    """Swarm metric -> its over-time figure of `combination`, relative to the output directory."""
    metrics = dict.fromkeys(m.metric for m in spec.measures if m.of == "swarm")
    return {metric: f"figures/{metric_file_name(metric)}_{combination.index:03d}.png" for metric in metrics}


def write_table(spec: SweepSpec, out: Path, stats: list[CombinationStats]) -> Path:
    """table.md: one row per combination in grid order: swept values, each measure's aggregates over the
    runs (and, with a gap reference, the reference and the aggregates of reference minus value), runs,
    script errors (a note under the table names the combinations that have any), links to the figures
    that exist (write_figures first; an interrupted sweep has none, which a note says)."""
    header = [*spec.axes]
    for measure in spec.measures:
        header += [f"{measure.name} {stat}" for stat in measure.stats]
        if measure.gap is not None:
            header += [f"{measure.gap}", *(f"{measure.name} gap {stat}" for stat in measure.stats)]
    header += ["runs", "script errors", "figures"]
    explained = []
    for measure in spec.measures:
        gap = f"; gap = {measure.gap} minus the run's value" if measure.gap is not None else ""
        explained.append(f"- `{measure.name}`: per run, {measure.describe()}; {', '.join(measure.stats)} over the runs{gap}.")
    lines = [
        f"# {spec.name}",
        "",
        *([spec.description, ""] if spec.description else []),
        f"Script `{spec.script_as_written}`, seeds {spec.seeds[0]}..{spec.seeds[-1]} ({len(spec.seeds)} per combination). "
        "std is the sample standard deviation (ddof = 1); nan values (a time_to never reached) are left out of "
        "the aggregates, `finite` counts the others.",
        "",
        *explained,
        "",
        "| " + " | ".join(header) + " |",
        "|" + "|".join("---:" for _ in header) + "|",
    ]
    missing_figures = False
    for entry in stats:
        numbers = []
        for measure in spec.measures:
            numbers += [_number(entry.aggregate(measure, stat), stat) for stat in measure.stats]
            if measure.gap is not None:
                reference = _reference(measure.gap, spec, entry.combination)
                gaps = reference - entry.values[measure.name]
                numbers += [_number(reference), *(_number(AGGREGATES[stat](gaps), stat) for stat in measure.stats)]
        paths = figure_paths(spec, entry.combination)
        figures = " ".join(f"[{metric}]({path})" for metric, path in paths.items() if (out / path).exists())
        missing_figures |= not all((out / path).exists() for path in paths.values())
        errors = f"**{entry.script_errors}**" if entry.script_errors else "0"
        lines.append("| " + " | ".join([*entry.combination.cells, *numbers, str(len(entry.seeds)), errors, figures]) + " |")
    erring = [entry for entry in stats if entry.script_errors]
    if erring:
        lines += ["", f"**Script errors** in {len(erring)} of {len(stats)} combinations "
                      f"({'; '.join(entry.combination.label for entry in erring)}): a robot whose script raised "
                      "stopped, so these rows do not measure the controller (runs.csv, column script_errors, per run)."]
    if missing_figures:
        lines += ["", "Figures are written when every run is done; the same command resumes the sweep."]
    path = out / "table.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def _line(spec: SweepSpec, metric: str, combination: Combination) -> tuple[str, float] | None:
    """The line of a swarm metric's figure: the gap, else the line, of the first measure of it that has one."""
    for measure in spec.measures:
        reference = measure.gap if measure.gap is not None else measure.line
        if measure.metric == metric and measure.of == "swarm" and reference is not None:
            value = _reference(reference, spec, combination)
            return None if value is None else (str(reference), value)
    return None


def write_figures(spec: SweepSpec, out: Path, stats: list[CombinationStats]) -> list[Path]:
    """Each swarm metric over time in every run of each combination, and each measure's summary across combinations."""
    from swarmrt.experiments.figures import series_figure, summary_figure
    from swarmrt.viz.figures import save

    store = RunStore(out, spec)
    written = []
    for entry in stats:
        config = spec.config(entry.combination)
        for metric, path in figure_paths(spec, entry.combination).items():
            runs = {seed: np.load(p) for seed in entry.seeds if (p := store.series_path(entry.combination.index, seed, metric)).exists()}
            mark = next((m.reduce for m in spec.measures if m.metric == metric and m.reduce in ("min", "max")), None)
            figure = series_figure(runs, config.run.rate, metric, f"{spec.name}: {entry.combination.label}",
                                   _line(spec, metric, entry.combination), mark)
            written.append(save(figure, out / path))
    labels = ["\n".join(f"{axis.rsplit('.', 1)[-1]} {cell(v)}" for axis, v in e.combination.values.items()) for e in stats]
    for measure in spec.measures:
        aggregates = {stat: [e.aggregate(measure, stat) for e in stats] for stat in measure.stats if stat != "finite"}
        reference = measure.gap if measure.gap is not None else measure.line
        lines = [_reference(reference, spec, e.combination) for e in stats]
        figure = summary_figure(labels, aggregates, lines, f"{spec.name}: {measure.name}, per run {measure.describe()}", measure.name)
        written.append(save(figure, out / "figures" / f"summary_{measure.name}.png"))
    return written
