"""Figures of a sweep (matplotlib, plain arrays in, Figure out; `swarmrt.viz.figures.save` writes PNGs)."""

from __future__ import annotations

import textwrap
from typing import Literal, Mapping, Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure


def _title(figure: Figure, axes: Axes, text: str, fontsize: float) -> None:
    """`text` as the title of `axes`, broken into lines that fit the figure's width."""
    width = figure.get_figwidth() * 72 - 2 * fontsize  # points, less a margin
    per_line = int(width / (0.62 * fontsize))  # DejaVu Sans averages under 0.62 em per character
    axes.set_title(textwrap.fill(text, per_line, break_long_words=False, break_on_hyphens=False), fontsize=fontsize)


def series_figure(
    runs: Mapping[int, np.ndarray],
    rate: float,
    metric: str,
    title: str,
    line: tuple[str, float] | None = None,
    mark: Literal["min", "max"] | None = None,
) -> Figure:
    """A swarm metric over time in every run of one combination (seed -> value per control step at `rate` Hz),
    with a labelled horizontal line (e.g. epsilon) and each run's lowest or highest point marked."""
    figure = Figure(figsize=(6.4, 3.6), layout="constrained")
    axes = figure.add_subplot()
    for values in runs.values():
        times = np.arange(values.size) / rate
        (drawn,) = axes.plot(times, values, linewidth=0.8, alpha=0.7)
        if mark is not None and values.size:
            at = int(np.argmin(values) if mark == "min" else np.argmax(values))
            axes.plot(times[at], values[at], "v" if mark == "min" else "^", color=drawn.get_color(), markersize=3)
    if line is not None:
        label, value = line
        axes.axhline(value, color="tab:red", linestyle="--", label=f"{label} = {value:.4g}")
        axes.legend(loc="best")
    _title(figure, axes, f"{title}  ({len(runs)} run{'' if len(runs) == 1 else 's'})", 8)
    axes.set_xlabel("simulated time (s)")
    axes.set_ylabel(f"true {metric}" if metric == "lambda2" else metric)
    axes.grid(alpha=0.3)
    return figure


def summary_figure(
    labels: Sequence[str],
    stats: Mapping[str, Sequence[float]],
    lines: Sequence[float | None],
    title: str,
    ylabel: str,
) -> Figure:
    """Per combination (one tick each, `labels`): mean +- std, min and max of a measure over the runs
    (whichever of them `stats` holds, one value per combination each) and its reference line."""
    count = len(labels)
    lengths = {name: len(values) for name, values in stats.items()} | {"lines": len(lines)}
    if any(length != count for length in lengths.values()):
        raise ValueError(f"every series needs one entry per combination ({count}); got lengths {lengths}")
    figure = Figure(figsize=(max(6.4, 0.6 * count + 1.5), 4.4), layout="constrained")
    axes = figure.add_subplot()
    positions = np.arange(count)
    if "mean" in stats:
        spread = np.nan_to_num(np.asarray(stats["std"], dtype=float)) if "std" in stats else None
        axes.errorbar(positions, stats["mean"], yerr=spread, fmt="o", color="tab:blue", capsize=3,
                      label="mean ± std" if spread is not None else "mean")
    for name, marker, color in (("min", "v", "tab:orange"), ("max", "^", "tab:green"), ("median", "s", "tab:purple")):
        if name in stats:
            axes.plot(positions, stats[name], marker, color=color, label=name)
    references = np.array([np.nan if value is None else value for value in lines], dtype=float)
    if not np.isnan(references).all():
        axes.plot(positions, references, "_", color="tab:red", markersize=18, markeredgewidth=2, label="reference")
    axes.set_xticks(positions, labels, fontsize=6)
    axes.set_ylabel(ylabel)
    _title(figure, axes, title, 9)
    axes.grid(alpha=0.3, axis="y")
    axes.legend(loc="best", fontsize=7)
    return figure
