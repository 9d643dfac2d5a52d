"""The one layout a swarmrt recording opens with: arena, time series, text log.

Entity paths (what `RerunSink` logs, and what the views below show):

| path | what |
|---|---|
| `world/arena`, `world/obstacles` | static walls and obstacles |
| `world` | the world frame (x right, y up, angles counter-clockwise) drawn y up: a static Transform3D scale (1, -1, 1) |
| `world/robots` | one point per robot (body radius); `world/robots/heading` its heading; `world/labels` the id labels |
| `world/trails` | each robot's last few seconds of positions |
| `world/links` | communication edges delivered this step, coloured by docs/method.md edge weight |
| `world/commands` | commanded world-frame velocity (arrow = 1 s of travel) |
| `world/sensing` | each robot's sensing disk (`metrics.sensing_radius`) |
| `metrics/<name>` | swarm metrics: `lambda2`, `epsilon`, `min_distance`, `packets/delivered_per_s`, ... |
| `robot_metrics/<name>/<id>` | what robot `id` logged with `robot.log(name, value)` |
| `events` | script errors, robots joining and leaving, hub warnings |
"""

from __future__ import annotations

import re
from typing import Collection, Literal

import rerun.blueprint as rrb

from swarmrt.control.cbf import REGIME_NAMES

Clock = Literal["sim", "wall"]

# Per-robot metrics the known scripts log, each shown in its own plot (name -> title). Both
# gossip.py and connectivity.py fill the stigmergy panels; the QP panels are connectivity.py's.
ROBOT_METRIC_VIEWS = {
    "known_keys": "stigmergy size (keys known)",
    "mean_age": "stigmergy mean entry age (s)",
    "qp_regime": "QP regime (" + ", ".join(f"{code} {name}" for code, name in REGIME_NAMES.items()) + ")",
}


OTHER_ROBOT_METRICS = "the script's own per-robot metrics (robot.log)"
_LOG_CALL = re.compile(r"""\.log\(\s*(?:name\s*=\s*)?["']([^"']+)["']""")


def script_metric_names(source: str) -> set[str]:
    """The metric names a script's source passes to `robot.log` as string literals (for the panels to show)."""
    return set(_LOG_CALL.findall(source))


def main_timeline(clock: Clock) -> str:
    """The timeline the time panel starts on: simulated time (lockstep) or wall time (live)."""
    return "sim_time" if clock == "sim" else "wall_time"


def build(clock: Clock = "sim", robot_metrics: Collection[str] | None = None) -> rrb.Blueprint:
    """The default blueprint of a run.

    `robot_metrics`: the names the script logs (`script_metric_names`), when known; a dedicated
    per-robot panel (ROBOT_METRIC_VIEWS) is shown only for those, all of them when unknown. One more
    panel shows every other per-robot metric, so a script's own metrics always have a place.
    """
    # Origin `/`, not `/world`: the y flip (world frame, y up -> screen, y down) is logged on `world`, and a
    # view ignores its own origin's transform (Rerun ignores ViewCoordinates in 2D views, rerun issue #1387).
    arena = rrb.Spatial2DView(origin="/", contents=["/world/**"], name="arena")
    events = rrb.TextLogView(origin="/events", name="events")
    lambda2 = rrb.TimeSeriesView(
        name="lambda2: true, epsilon, robot estimates",
        contents=["/metrics/lambda2", "/metrics/epsilon", "/robot_metrics/lambda2_estimate/**"],
    )
    distance = rrb.TimeSeriesView(origin="/metrics/min_distance", name="minimum pairwise distance (m)")
    packets = rrb.TimeSeriesView(origin="/metrics/packets", name="packets per second")
    dedicated = [name for name in ROBOT_METRIC_VIEWS if robot_metrics is None or name in robot_metrics]
    per_robot = [rrb.TimeSeriesView(origin=f"/robot_metrics/{name}", name=ROBOT_METRIC_VIEWS[name]) for name in dedicated]
    shown = ["lambda2_estimate", *dedicated]
    if robot_metrics is None or set(robot_metrics) - set(shown):
        per_robot.append(rrb.TimeSeriesView(
            origin="/robot_metrics", name=OTHER_ROBOT_METRICS,
            contents=["+ /robot_metrics/**", *(f"- /robot_metrics/{name}/**" for name in shown)]))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(arena, events, row_shares=[3, 1]),
            rrb.Vertical(lambda2, distance, packets, *per_robot),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=main_timeline(clock)),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
