"""Sweep figures: a long title is broken into lines that fit the figure (a summary of few combinations is narrow)."""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from swarmrt.experiments.figures import series_figure, summary_figure

# The title write_figures gives the summary of a time_to measure (stress-recovery's recovery_time).
LONG_TITLE = ("stress-recovery: recovery_time, per run the time (s) from the start until `lambda2` >= metrics.epsilon "
              "first holds (nan: never)")


def title_inside_the_figure(figure: Figure) -> bool:
    canvas = FigureCanvasAgg(figure)
    canvas.draw()
    title = figure.axes[0].title
    extent, page = title.get_window_extent(canvas.get_renderer()), figure.bbox
    return extent.x0 >= page.x0 and extent.x1 <= page.x1 and extent.y1 <= page.y1 and extent.width > 0


def test_a_summary_title_longer_than_the_figure_is_wrapped_inside_it() -> None:
    figure = summary_figure(["N 5", "N 10"], {"mean": [1.0, 2.0], "max": [2.0, 3.0]}, [0.3, 0.3], LONG_TITLE, "recovery_time")
    assert title_inside_the_figure(figure)
    assert figure.axes[0].get_title().replace("\n", " ") == LONG_TITLE


def test_a_series_title_of_many_axes_is_wrapped_inside_the_figure() -> None:
    label = "N = 10, epsilon = 0.3, delay.max = 0.05, delay.variable = true, params.heuristic = constant, link.loss = 0.1"
    figure = series_figure({1: np.linspace(0.0, 1.0, 10)}, 10.0, "lambda2", f"paper-delay-phases: {label}", ("metrics.epsilon", 0.3))
    assert title_inside_the_figure(figure)
    assert figure.axes[0].get_title().replace("\n", " ") == f"paper-delay-phases: {label}  (1 run)"
