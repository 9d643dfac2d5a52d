"""Motion-capture configuration: where the poses come from, which rigid body is which robot, the frame.

A `[mocap]` table (its own file for `swarmrt mocap --config`, or the `[mocap]` table of a
robots file for `swarmrt launch --robots-file`)::

    [mocap]
    staleness = 0.2                 # s without a fresh pose before a body is lost
    origin = [0.0, 0.0]             # the capture origin in the arena frame (m)
    yaw_offset = 0.0                # rad added to every body's yaw (and rotating the plane)

    [mocap.bodies]                  # rigid-body name -> robot id
    kh4-03 = 3

    [mocap.source]                  # one of:
    kind = "natnet"                 #   OptiTrack Motive, NatNet unicast
    server = "127.0.0.1"            #   Motive's address
    command_port = 1510
    local = "127.0.0.1"             #   this machine's address facing Motive
    up_axis = "y"                   #   required: Motive streams Y-up unless set to Z-up
    # kind = "pose_stream"          #   the UDP stream MISTLab's blabbermouth takes
    # listen = "127.0.0.1:8888"

Options of one source kind given to another are errors, as everywhere in swarmrt.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field, ValidationError, field_validator

from swarmrt.config import SECTION, ConfigError, read_toml

DEFAULT_STALENESS = 0.2
NATNET_COMMAND_PORT = 1510


class _Section(BaseModel):
    model_config = SECTION


def _host_port(text: str) -> str:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"expected HOST:PORT, e.g. 127.0.0.1:8888; got {text!r}")
    return text


class NatNetSource(_Section):
    """OptiTrack Motive's NatNet stream, unicast (this process never joins a multicast group)."""

    kind: Literal["natnet"]
    server: str = Field("127.0.0.1", description="Motive's address")
    command_port: int = Field(NATNET_COMMAND_PORT, gt=0, lt=65536, description="Motive's command port")
    local: str = Field("127.0.0.1", description="this machine's address on the network facing Motive")
    up_axis: Literal["y", "z"] = Field(description='the capture frame\'s up axis: Motive streams "y" by default')
    connect_timeout: float = Field(5.0, gt=0, description="s to wait for Motive's answer to the connect request")


class PoseStreamSource(_Section):
    """Planar poses (name, yaw, x, y) in blabbermouth's UDP datagrams (`swarmrt.bodies.pose_stream`)."""

    kind: Literal["pose_stream"]
    listen: str = Field("127.0.0.1:8888", description="HOST:PORT this process receives the datagrams on")

    @field_validator("listen")
    @classmethod
    def _address(cls, listen: str) -> str:
        return _host_port(listen)


MocapSource = Annotated[NatNetSource | PoseStreamSource, Field(discriminator="kind")]
SOURCE_KINDS = ("natnet", "pose_stream")
SOURCE_FIELDS = {"natnet": NatNetSource, "pose_stream": PoseStreamSource}


class MocapConfig(_Section):
    source: MocapSource
    bodies: dict[str, int] = Field(description="rigid-body name -> robot id")
    staleness: float = Field(DEFAULT_STALENESS, gt=0, description="s without a fresh pose before a body is lost")
    origin: tuple[float, float] = Field((0.0, 0.0), description="the capture origin in the arena frame (m)")
    yaw_offset: float = Field(0.0, description="rad: the capture plane's rotation into the arena frame")

    @field_validator("origin", mode="before")
    @classmethod
    def _origin_from_toml(cls, origin: Any) -> Any:
        return tuple(origin) if isinstance(origin, list) else origin  # TOML's [x, y]; each still a strict float

    @field_validator("bodies")
    @classmethod
    def _one_body_per_robot(cls, bodies: dict[str, int]) -> dict[str, int]:
        if not bodies:
            raise ValueError("map at least one rigid-body name to a robot id")
        if any(robot < 0 for robot in bodies.values()):
            raise ValueError("robot ids are >= 0")
        ids = list(bodies.values())
        twice = sorted({robot for robot in ids if ids.count(robot) > 1})
        if twice:
            raise ValueError(f"robot id(s) {twice} mapped from more than one rigid body")
        return bodies

    @field_validator("yaw_offset")
    @classmethod
    def _finite(cls, value: float) -> float:
        if not math.isfinite(value):
            raise ValueError("must be a finite angle in rad")
        return value


def validate_mocap(tree: Any, source: str, prefix: str = "mocap") -> MocapConfig:
    """The `[mocap]` table `tree` as a MocapConfig; ConfigError naming `source` and the dotted key."""
    try:
        return MocapConfig.model_validate(tree)
    except ValidationError as error:
        raise mocap_error(error, source, prefix) from None


def mocap_error(error: ValidationError, source: str, prefix: str, loc: tuple | None = None) -> ConfigError:
    """One line for the first problem: the file and the dotted key as written (the source kind's tag left out).

    `loc` is the problem's place inside the [mocap] table when `error` is of a larger model.
    """
    first = error.errors()[0]
    loc = [str(part) for part in (first["loc"] if loc is None else loc)]
    kind = None
    if len(loc) > 1 and loc[0] == "source" and loc[1] in SOURCE_KINDS:
        kind = loc.pop(1)
    key = ".".join([prefix, *loc])
    if first["type"] == "extra_forbidden":
        other = [name for name, model in SOURCE_FIELDS.items() if name != kind and loc[-1] in model.model_fields]
        if kind is not None and len(loc) == 2 and other:
            return ConfigError(f'{source}: unknown key `{key}`: an option of kind = "{other[0]}", not of "{kind}"')
        return ConfigError(f"{source}: unknown key `{key}`")
    if first["type"] in ("union_tag_invalid", "union_tag_not_found"):
        return ConfigError(f"{source}: `{key}.kind`: must be one of {', '.join(map(repr, SOURCE_KINDS))}")
    return ConfigError(f"{source}: `{key}`: {first['msg'].removeprefix('Value error, ')}")


def load_mocap_config(path: str | Path) -> MocapConfig:
    """The `[mocap]` table of a TOML file (raises ConfigError)."""
    tree = read_toml(path, "mocap config file")
    unknown = sorted(set(tree) - {"mocap"})
    if unknown:
        raise ConfigError(f"{path}: unknown key `{unknown[0]}` (a mocap config file holds one [mocap] table)")
    if "mocap" not in tree:
        raise ConfigError(f"{path}: no [mocap] table")
    return validate_mocap(tree["mocap"], str(path))
