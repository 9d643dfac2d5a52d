"""Static figures (matplotlib PNG) of runs, for READMEs and papers: no viewer needed.

`RunFigures` is a Recorder sink: it keeps the ground-truth positions and true lambda2
of a run and, when the run closes, writes ``lambda2.png`` and ``trajectories.png``
into its directory. The plotting functions work on plain arrays, so sweeps can use
them on results they load back.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import matplotlib
import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle as CirclePatch
from scipy.spatial.distance import pdist, squareform

from swarmrt.config import Config
from swarmrt.control.connectivity import edge_weights
from swarmrt.recorder import Frame
from swarmrt.viz.scene import arena_outline, obstacle_outline, obstacles, robot_colors
from swarmrt.bodies.khepera import BODY_RADIUS

_EDGE_COLORMAP = matplotlib.colormaps["viridis"]
_DPI = 150


def lambda2_figure(times: Sequence[float], lambda2: Sequence[float], epsilon: float | None = None) -> Figure:
    """True lambda2 over time, with the epsilon line when there is one."""
    figure = Figure(figsize=(6.4, 3.2), layout="constrained")
    axes = figure.add_subplot()
    axes.plot(times, lambda2, color="tab:blue", label=r"true $\lambda_2$")
    if epsilon is not None:
        axes.axhline(epsilon, color="tab:red", linestyle="--", label=rf"$\epsilon$ = {epsilon:g}")
    axes.set_xlabel("simulated time (s)")
    axes.set_ylabel(r"$\lambda_2$")
    axes.set_ylim(bottom=0.0)
    axes.grid(alpha=0.3)
    axes.legend(loc="best")
    return figure


def trajectories_figure(
    positions: np.ndarray,
    headings: np.ndarray,
    ids: Sequence[int],
    config: Config,
    title: str = "",
) -> Figure:
    """Each robot's path (positions (T, N, 2)), its final pose, and the final communication graph.

    Edges join robots within the connection range R, coloured by docs/method.md edge
    weight; sensing disks are drawn with `metrics.sensing_radius`.
    """
    if positions.ndim != 3 or positions.shape[2] != 2 or positions.shape[0] == 0:
        raise ValueError(f"positions must be a non-empty (T, N, 2) array, got shape {positions.shape}")
    figure = Figure(figsize=(6.4, 6.4), layout="constrained")
    axes = figure.add_subplot()
    axes.set_aspect("equal")
    for outline in _walls(config):
        axes.plot(outline[:, 0], outline[:, 1], color="0.3", linewidth=1.5)
    final = positions[-1]
    connection_range = config.connection_range
    weights = edge_weights(squareform(pdist(final)), connection_range) if len(final) > 1 else np.zeros((1, 1))
    first, second = np.nonzero(np.triu(weights) > 0)
    edges = LineCollection(final[np.column_stack((first, second))], cmap=_EDGE_COLORMAP, norm=matplotlib.colors.Normalize(0.0, 1.0), linewidths=1.0, zorder=1)
    edges.set_array(weights[first, second])
    axes.add_collection(edges)
    figure.colorbar(edges, ax=axes, shrink=0.6, label="edge weight")
    colors = robot_colors(ids) / 255.0
    radius = config.metrics.sensing_radius
    for column, (robot, color) in enumerate(zip(ids, colors)):
        path = positions[:, column]
        axes.plot(path[:, 0], path[:, 1], color=color, linewidth=0.8, alpha=0.7, zorder=2)
        axes.add_patch(CirclePatch(path[-1], BODY_RADIUS, facecolor=color, edgecolor="black", linewidth=0.5, zorder=3))
        if radius is not None:
            axes.add_patch(CirclePatch(path[-1], radius, fill=False, edgecolor=color, linestyle=":", linewidth=0.6))
        axes.annotate(str(robot), path[-1], xytext=(4, 4), textcoords="offset points", fontsize=6, zorder=4)
    axes.quiver(final[:, 0], final[:, 1], np.cos(headings), np.sin(headings), angles="xy", scale_units="xy",
                scale=1.0 / (1.5 * BODY_RADIUS), width=0.003, zorder=4)
    axes.autoscale_view()
    axes.set_xlabel("x (m)")
    axes.set_ylabel("y (m)")
    axes.set_title(title or f"{len(ids)} robots, {positions.shape[0]} steps: paths and final graph")
    return figure


def _walls(config: Config) -> list[np.ndarray]:
    arena = arena_outline(config.world)
    return ([] if arena is None else [arena]) + [obstacle_outline(obstacle) for obstacle in obstacles(config.world)]


def save(figure: Figure, path: str | Path) -> Path:
    """Write a figure as PNG (directories created as needed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=_DPI)
    return path


class RunFigures:
    """Recorder sink that writes ``lambda2.png`` and ``trajectories.png`` into `out_dir` when the run closes."""

    def __init__(self, config: Config, out_dir: str | Path) -> None:
        self.config = config
        self.out_dir = Path(out_dir)
        self.epsilon = config.metrics.epsilon
        self.ids: list[int] | None = None
        self.positions: list[np.ndarray] = []
        self.headings = np.empty(0)
        self.lambda2: list[tuple[float, float]] = []
        self.written: list[Path] = []

    def frame(self, frame: Frame) -> None:
        if self.ids is None:
            self.ids = list(frame.ids)
        elif list(frame.ids) != self.ids:
            raise ValueError("RunFigures draws a fixed set of robots; frame.ids changed during the run")
        self.positions.append(frame.poses[:, :2].copy())
        self.headings = frame.poses[:, 2].copy()

    def metrics(self, time: float, robot: int | None, values: Mapping[str, Any]) -> None:
        if robot is None and "lambda2" in values:
            self.lambda2.append((time, float(values["lambda2"])))

    def event(self, time: float, robot: int | None, text: str) -> None:
        """Events are not drawn."""

    def close(self) -> None:
        if self.lambda2:
            times, values = zip(*self.lambda2)
            self.written.append(save(lambda2_figure(times, values, self.epsilon), self.out_dir / "lambda2.png"))
        if self.positions:
            figure = trajectories_figure(np.stack(self.positions), self.headings, self.ids, self.config)
            self.written.append(save(figure, self.out_dir / "trajectories.png"))
