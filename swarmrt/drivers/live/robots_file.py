"""The robots file of a mixed launch (`swarmrt launch SCRIPT --robots-file lab.toml`): who is real, who is simulated.

    [[robots]]
    id = 0
    body = "khepera:kh4-03.lab:4950"   # a real Khepera IV (its agent's address)
    key_file = "keys/kh4-03.key"       # its agent's key (relative to this file)
    [[robots]]
    id = 1
    body = "pymunk"                    # simulated, in the launch's world process ("pymunk" or "kinematic")

    [mocap]                            # where the real robots' poses come from (swarmrt.mocap.config)
    source = {kind = "natnet", server = "127.0.0.1", up_axis = "y"}
    bodies = {kh4-03 = 0}

Ids are 0 .. N-1 and the file sets the run's robot count. Every real robot is mapped
from one rigid body; a simulated robot is not (the world publishes its pose).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field, ValidationError, field_validator, model_validator

from swarmrt.bodies import WORLD_BODY, BodySpec, parse_body
from swarmrt.config import SECTION, WORLD_SECTIONS, ConfigError, read_toml
from swarmrt.mocap.config import MocapConfig, mocap_error


class RobotEntry(BaseModel):
    model_config = SECTION

    id: int = Field(ge=0)
    body: str = Field(description='a simulated world kind ("pymunk", "kinematic") or a real body, e.g. "khepera:HOST:PORT"')
    # A path is a TOML string: the one conversion a strict section makes here.
    key_file: Path | None = Field(None, strict=False, description="a real robot's key file (relative paths: to the robots file)")

    @field_validator("body")
    @classmethod
    def _known_body(cls, body: str) -> str:
        if body not in WORLD_SECTIONS:
            try:
                spec = parse_body(body)
            except ValueError as error:
                raise ValueError(f"{error}, or a simulated world kind: {', '.join(WORLD_SECTIONS)}") from None
            if spec.kind == WORLD_BODY:  # `swarmrt robot --body world`; here it would count as a real robot
                raise ValueError(f"body {body!r} is swarmrt robot's; a robots file names a simulated robot by its "
                                 f"world kind: {', '.join(WORLD_SECTIONS)}")
        return body

    @model_validator(mode="after")
    def _key_for_real_only(self) -> "RobotEntry":
        if self.simulated and self.key_file is not None:
            raise ValueError(f"key_file is for a real robot; robot {self.id} is simulated ({self.body})")
        if not self.simulated and self.key_file is None:  # here, not as its robot process's missing --body-key
            raise ValueError(f"robot {self.id} is a real robot ({self.body}): give its key_file, the key of its agent")
        if self.key_file is not None and not self.key_file.is_file():  # here, not once its robot process has started
            raise ValueError(f"key_file {self.key_file}: no such file")
        return self

    @property
    def simulated(self) -> bool:
        return self.body in WORLD_SECTIONS

    @property
    def spec(self) -> BodySpec:
        """The real body's spec (`swarmrt robot --body`)."""
        return parse_body(self.body)


class RobotsFile(BaseModel):
    model_config = SECTION

    robots: list[RobotEntry]
    mocap: MocapConfig | None = None

    @model_validator(mode="after")
    def _consistent(self) -> "RobotsFile":
        ids = sorted(robot.id for robot in self.robots)
        if ids != list(range(len(ids))) or not ids:
            raise ValueError(f"robot ids must be 0 .. N-1, each once; got {ids}")
        real = {robot.id for robot in self.robots if not robot.simulated}
        kinds = {robot.body for robot in self.robots if robot.simulated}
        if len(kinds) > 1:
            raise ValueError(f"simulated robots share one world process, so one world kind; got {sorted(kinds)}")
        if real and self.mocap is None:
            raise ValueError(f"real robots {sorted(real)} need a [mocap] table: their poses come from motion capture")
        mapped = set(self.mocap.bodies.values()) if self.mocap else set()
        if real - mapped:
            raise ValueError(f"mocap.bodies maps no rigid body to real robot(s) {sorted(real - mapped)}")
        if mapped - real:
            raise ValueError(f"mocap.bodies maps rigid bodies to robot(s) {sorted(mapped - real)}, which are not real robots")
        return self

    @property
    def simulated(self) -> list[int]:
        return sorted(robot.id for robot in self.robots if robot.simulated)

    @property
    def real(self) -> dict[int, BodySpec]:
        return {robot.id: robot.spec for robot in sorted(self.robots, key=lambda r: r.id) if not robot.simulated}

    def key_file(self, robot: int) -> Path | None:
        return next(entry.key_file for entry in self.robots if entry.id == robot)

    @property
    def world_kind(self) -> str | None:
        return next((robot.body for robot in self.robots if robot.simulated), None)

    def check_world_kind(self, kind: str) -> None:
        """ValueError unless the simulated robots' world kind is `kind` (the run's `world.kind`)."""
        if self.world_kind is not None and self.world_kind != kind:
            raise ValueError(f'simulated robots are "{self.world_kind}" but the run\'s world.kind is "{kind}"; '
                             f'set world.kind = "{self.world_kind}" (--set world.kind={self.world_kind})')

    def rigid_body(self, robot: int) -> str | None:
        return next((name for name, mapped in (self.mocap.bodies.items() if self.mocap else ()) if mapped == robot), None)


def load_robots_file(path: str | Path) -> RobotsFile:
    """The robots file at `path` (raises ConfigError naming the file and the key)."""
    tree: dict[str, Any] = read_toml(path, "robots file")
    for entry in tree.get("robots", []) if isinstance(tree.get("robots"), list) else []:
        if isinstance(entry, dict) and isinstance(entry.get("key_file"), str):
            entry["key_file"] = str((Path(path).parent / entry["key_file"]).resolve())
    try:
        return RobotsFile.model_validate(tree)
    except ValidationError as error:
        first = error.errors()[0]
        if first["loc"] and first["loc"][0] == "mocap":
            raise mocap_error(error, str(path), "mocap", first["loc"][1:]) from None
        loc = ".".join(str(part) for part in first["loc"])
        where = f"`{loc}`: " if loc else ""
        if first["type"] == "extra_forbidden":
            raise ConfigError(f"{path}: unknown key `{loc}`") from None
        raise ConfigError(f"{path}: {where}{first['msg'].removeprefix('Value error, ')}") from None
