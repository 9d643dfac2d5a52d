"""The Body contract and the registry of body kinds.

A body is one robot's actuators and sensors as its robot process sees them. The
robot process calls, in this order::

    body.start(timeout)      # connect; return once the body reports, or raise BodyError
    body.set_pose(pose)      # every control step: (x, y, theta) where motion capture sees it, or None
    body.command(command)    # every control step: the script's latest command
    body.sensors()           # every control step: the latest readings (a plain dict)
    body.counters()          # link quality and faults, summed into the robot's report
    body.fault()             # every report: why the body cannot act now (a phrase), None while it can
    body.close()             # stop the robot and let go; safe to call twice, even after a failed start

A simulated body lives in the world process (which owns the simulated time for
all its bodies, see `swarmrt.worlds`); a real one is a bridge to the robot. Both
publish the same keys on the hub (`pose/<id>` from the world or motion capture,
`sense/<id>`, `alive/<id>`), so nothing downstream can tell them apart.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Protocol

from swarmrt.commands import Command, Sensors


# A real body names its link's counters with this prefix (`Body.counters`); the launcher sums the
# integer ones over robots into the summary's `live_link`.
LINK_COUNTERS = "link_"


class BodyError(Exception):
    """A body that cannot be reached or is not ready, phrased for the user (names the robot and address)."""


class Body(Protocol):
    def start(self, timeout: float) -> None: ...

    def set_pose(self, pose: tuple[float, float, float] | None) -> None: ...

    def command(self, command: Command) -> None: ...

    def sensors(self) -> Sensors: ...

    def counters(self) -> dict[str, float]: ...

    def fault(self) -> str | None: ...

    def close(self) -> None: ...


@dataclass(frozen=True, slots=True)
class BodySpec:
    """A body as named on the command line: `kind` and the kind's own address (may be empty)."""

    kind: str
    address: str = ""

    def __str__(self) -> str:
        return f"{self.kind}:{self.address}" if self.address else self.kind


# kind -> "module:factory". `swarmrt robot` calls factory(robot_id, address, key_file=, drive=,
# hold=) and gets a Body, not started: key_file is --body-key (None when not given), drive the
# run's `swarmrt.bodies.diffdrive.DiffDrive`, hold how long (s) a command stands without a newer
# one. A factory raises BodyError for what it cannot use. "world" is not here: that body is
# simulated in the world process and reached through the hub by the live driver.
BODY_KINDS: dict[str, str] = {
    "khepera": "swarmrt.bodies.khepera_bridge:KheperaBridge",
}
WORLD_BODY = "world"


def parse_body(text: str) -> BodySpec:
    """`world`, or `KIND:ADDRESS` with a registered KIND; ValueError naming the choices otherwise."""
    kind, _, address = text.strip().partition(":")
    if kind == WORLD_BODY and not address:
        return BodySpec(WORLD_BODY)
    if kind not in BODY_KINDS:
        choices = ", ".join([WORLD_BODY, *(f"{k}:ADDRESS" for k in BODY_KINDS)])
        raise ValueError(f"unknown body {text!r}; expected one of {choices}")
    if not address:
        raise ValueError(f"body {text!r} needs an address: {kind}:HOST[:PORT]")
    return BodySpec(kind, address)


def make_body(spec: BodySpec, robot_id: int, **options: Any) -> Body:
    """The body of kind `spec.kind` for robot `robot_id` (not started yet)."""
    module, _, name = BODY_KINDS[spec.kind].partition(":")
    factory = getattr(importlib.import_module(module), name)
    return factory(robot_id, spec.address, **options)
