"""Run configuration: TOML, validated at load.

A wrong key or value raises `ConfigError`, whose message names the file and the
dotted key (`link.loss`), so the CLI can print one clear line and exit with 2.
Every section and default is documented in docs/configuration.md, generated from the descriptions here (swarmrt.config_doc).
"""

from __future__ import annotations

import re
import tomllib
import typing
from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator, model_validator


class ConfigError(Exception):
    """A configuration problem, already phrased for the user."""


# What every config section of swarmrt is (run configs, hub profiles, robots files, [mocap]):
# an unknown key is an error, no value is converted to another type (TOML's `true` is not a
# loss of 1.0, "7" is not a seed; an int where a float goes is fine), no number is inf or nan (TOML
# has both; in a setting they are a slip that would fail mid-run, as an infinite jitter fails the
# first send), and a loaded config is frozen.
SECTION = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class _Section(BaseModel):
    model_config = SECTION


class RunConfig(_Section):
    robots: int = Field(10, ge=1, description="number of robots (ids 0 .. robots-1)")
    duration: float = Field(20.0, gt=0, description="simulated (lockstep) or wall-clock (live) seconds")
    seed: int = Field(0, description="seeds every random choice of the run (layout, radio, robots' rng)")
    rate: float = Field(10.0, gt=0, description="control rate in Hz")
    clock_phase: Literal["aligned", "random"] = Field(
        "aligned",
        description='"aligned": every robot steps at k / rate; "random": robot i steps at (k + phase_i) / rate, '
        "phase_i drawn per robot from the seed in [0, 1) on a grid of the period (pymunk: its physics step; swarmrt.drivers.clocks)",
    )
    clock_drift: float = Field(
        0.0,
        ge=0,
        le=1000,
        description="ppm: each robot's clock runs fast or slow by a seeded draw uniform in [-drift, drift] ppm",
    )
    step_time_limit: float = Field(
        5.0,
        gt=0,
        description="wall-clock s one robot's step (its listeners, conflict rules and script hooks) may take; past it "
        "the robot fails as if its script had raised, so a script that never returns stops its robot, not the run",
    )


class VariableDelay(_Section):
    """`link.delay = {max = T, variable = true}`: each robot's receive delay drawn uniformly in [0, T], one robot at T."""

    max: float = Field(ge=0, description="largest receive delay (s)")
    variable: bool = Field(True, description="draw a delay per robot in [0, max]; false: every robot at max")


class LinkConfig(_Section):
    range: float = Field(1.0, gt=0, description="radio range (m, inclusive)")
    loss: float = Field(0.0, ge=0, le=1, description="probability that a delivery is dropped, per receiver")
    latency: float = Field(0.0, ge=0, description="delivery latency (s)")
    jitter: float = Field(0.0, ge=0, description="uniform extra latency in [0, jitter] (s)")
    delay: float | list[float] | VariableDelay = Field(
        0.0, description="extra latency on all a robot receives (s): one number, a per-robot list, or a table (below)")
    range_noise: float = Field(0.0, ge=0, description="Gaussian standard deviation of the measured range (m)")
    bearing_noise: float = Field(0.0, ge=0, description="Gaussian standard deviation of the measured bearing (rad)")
    packet_bytes: int = Field(1024, ge=64, description="a robot's packet budget per step (bytes)")

    @field_validator("delay")
    @classmethod
    def _non_negative(cls, delay: float | list[float] | VariableDelay) -> float | list[float] | VariableDelay:
        values = delay if isinstance(delay, list) else [delay] if isinstance(delay, float | int) else []
        if any(v < 0 for v in values):
            raise ValueError("delays must be >= 0")
        return delay


class Rectangle(_Section):
    """A static box obstacle: `{type = "rect", x, y, width, height, angle}`."""

    type: Literal["rect"] = Field(description='"rect"')
    x: float = Field(description="centre x (m)")
    y: float = Field(description="centre y (m)")
    width: float = Field(gt=0, description="m")
    height: float = Field(gt=0, description="m")
    angle: float = Field(0.0, description="rotation about the centre (rad)")


class Circle(_Section):
    """A static round obstacle: `{type = "circle", x, y, radius}`."""

    type: Literal["circle"] = Field(description='"circle"')
    x: float = Field(description="centre x (m)")
    y: float = Field(description="centre y (m)")
    radius: float = Field(gt=0, description="m")


# An obstacle is told apart by its `type`: an error then names the key of that type (a circle
# without `radius` is "missing radius", not "type should be 'rect'", pydantic's first try).
Obstacle = Annotated[Union[Rectangle, Circle], Field(discriminator="type")]  # noqa: UP007


class _WorldSection(_Section):
    """What every world kind has: positioning, the speed clamp, the start layout and the arena."""

    positioning: bool = Field(True, description="bodies report their own pose to the script; without it a world-frame "
                                "set_velocity stops the robot, as on a real one without motion capture (counted: velocity_without_pose)")
    max_speed: float = Field(0.813, gt=0, description="speed clamp of set_velocity (m/s)")
    wheel_distance: float = Field(0.1054, gt=0, description="distance between the wheels (m)")
    layout: Literal["random", "explicit"] = Field("random", description='"random" (connected random starts) or "explicit" (`positions`)')
    positions: list[list[float]] | None = Field(None, description='[[x, y, theta], ...] for layout = "explicit"')
    layout_side: float | None = Field(None, gt=0, description="side of the random layout square (m); default 0.6 sqrt(N)")
    layout_min_distance: float = Field(0.3, ge=0, description="random layouts keep robots at least this far apart (m)")
    layout_min_lambda2: float = Field(0.0, ge=0, description="random layouts are redrawn until the true lambda2 reaches this")
    layout_max_lambda2: float | None = Field(
        None, gt=0, description="random layouts are redrawn until the true lambda2 is at most this (starts below a margin); default none")
    arena: list[float] | Literal["none"] = Field("none", description='[width, height] (m) of walls around [0, w] x [0, h], or "none"')

    @field_validator("positions")
    @classmethod
    def _poses(cls, positions: list[list[float]] | None, info: ValidationInfo) -> list[list[float]] | None:
        if positions is None:
            return positions
        if info.data.get("layout") != "explicit":
            raise ValueError(f'positions are used only with layout = "explicit" (layout is "{info.data.get("layout")}")')
        if any(len(p) not in (2, 3) for p in positions):
            raise ValueError("each position is [x, y] or [x, y, theta]")
        return positions

    @field_validator("arena")
    @classmethod
    def _arena(cls, arena: list[float] | str) -> list[float] | str:
        if isinstance(arena, list) and (len(arena) != 2 or min(arena) <= 0):
            raise ValueError('arena is [width, height] in m (both > 0) or "none"')
        return arena

    @model_validator(mode="after")
    def _lambda2_band(self) -> "_WorldSection":
        if self.layout_max_lambda2 is not None and self.layout_max_lambda2 <= self.layout_min_lambda2:
            raise ValueError("layout_max_lambda2 must be above layout_min_lambda2")
        return self

    @model_validator(mode="after")
    def _layout_and_positions_agree(self) -> "_WorldSection":
        if self.layout == "explicit" and self.positions is None:
            raise ValueError('layout = "explicit" needs positions = [[x, y, theta], ...]')
        return self


class KinematicWorldConfig(_WorldSection):
    """Ideal points with a heading (`swarmrt.worlds.kinematic`)."""

    kind: Literal["kinematic"] = Field("kinematic", description="the body model; each kind has its own section of keys")


class PymunkWorldConfig(_WorldSection):
    """Rigid Khepera IV bodies in pymunk (`swarmrt.worlds.pymunk_world`)."""

    kind: Literal["pymunk"] = Field(description="the body model; each kind has its own section of keys")
    obstacles: list[Obstacle] = Field([], description='static obstacles: {type = "rect", x, y, width, height, angle} or {type = "circle", x, y, radius}')
    physics_hz: float = Field(100.0, gt=0, description="fixed physics step rate (Hz)")


# One section per world kind, told apart by `kind`: an option of one kind given to another is
# an error, not silently ignored. A new world kind adds its section to this dict (the `world`
# union, the robots file's simulated bodies and the error messages all read it) and its class
# to `swarmrt.worlds.WORLD_KINDS` (tests/test_bodies.py checks the two name the same kinds).
WORLD_SECTIONS: dict[str, type[_WorldSection]] = {"kinematic": KinematicWorldConfig, "pymunk": PymunkWorldConfig}
WorldConfig = Annotated[Union[tuple(WORLD_SECTIONS.values())], Field(discriminator="kind")]  # noqa: UP007


class ControlConfig(_Section):
    projection_distance: float = Field(0.05, gt=0, description="feedback-linearization point ahead of the axle (m)")


class MetricsConfig(_Section):
    """Ground truth the experimenter measures; never read from the script's own `[params]`."""

    lambda2_range: float | None = Field(
        None, gt=0, description="R of the docs/method.md edge weights of the true lambda2 and of the drawn links (m); default link.range")
    sensing_radius: float | None = Field(
        None, gt=0, description="records covered_area (union of the robots' sensing disks inside world.arena) and draws the disks (m); default off")
    epsilon: float | None = Field(
        None, ge=0, description="the lambda2 line drawn by the viewers and sweep figures; a sweep's starts reach its largest epsilon; default none")


class Config(_Section):
    run: RunConfig = Field(RunConfig(), description="the size, length, seed and control rate of a run")
    link: LinkConfig = Field(LinkConfig(), description="the emulated radio, the same in lockstep (`sim`) and on the live hub")
    world: WorldConfig = Field(KinematicWorldConfig(), description="the bodies and where they start; each `kind` has its own keys, and a key of another kind is an error")
    control: ControlConfig = Field(ControlConfig(), description="the controller helpers of `swarmrt.control`")
    metrics: MetricsConfig = Field(MetricsConfig(), description="ground-truth settings of the experimenter (never read from the script's params)")
    params: dict[str, Any] = Field({}, description="a free table handed to the script as `robot.params`")

    @model_validator(mode="after")
    def _clock_grid(self) -> "Config":
        # Robot steps off the k / rate grid fall on a fixed-step world's grid (swarmrt.drivers.clocks).
        physics_hz = getattr(self.world, "physics_hz", None)
        if physics_hz is not None and (self.run.clock_phase != "aligned" or self.run.clock_drift > 0):
            steps = physics_hz / self.run.rate
            if steps < 2 or abs(steps - round(steps)) > 1e-9:
                raise ValueError(
                    f"run.clock_phase = {self.run.clock_phase!r} / run.clock_drift need world.physics_hz "
                    f"({physics_hz:g}) to be a multiple (>= 2) of run.rate ({self.run.rate:g}): robot "
                    "steps fall on the world's step grid"
                )
        return self

    @model_validator(mode="before")
    @classmethod
    def _default_world_kind(cls, tree: Any) -> Any:
        # `kind` tells the world sections apart; a [world] table without it is the default kind.
        if isinstance(tree, dict) and isinstance(tree.get("world"), dict) and "kind" not in tree["world"]:
            tree = {**tree, "world": {**tree["world"], "kind": "kinematic"}}
        return tree

    @property
    def connection_range(self) -> float:
        """R of the docs/method.md edge weights (true lambda2, drawn links): `metrics.lambda2_range`, default the radio range."""
        return self.metrics.lambda2_range or self.link.range


def parse_override(text: str) -> tuple[str, Any]:
    """`key.sub=value` with value read as TOML (so 0.1, true, [1, 2], "x"); bare words stay strings."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {text}: expected key=value, e.g. --set link.loss=0.1")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.strip(), value


def set_dotted(tree: dict[str, Any], dotted: str, value: Any, source: str) -> None:
    """tree["a"]["b"] = value for dotted "a.b", creating sections; ConfigError naming `source` if "a" is a value."""
    *parents, leaf = dotted.split(".")
    node = tree
    for part in parents:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{source}: `{dotted}`: {part} is a value, not a section")
    node[leaf] = value


def read_toml(path: str | Path, what: str = "config file") -> dict[str, Any]:
    """The parsed TOML file; ConfigError naming the file when it is missing or not TOML."""
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: {what} not found") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML: {error}") from None


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """Read `path` (optional), apply `--set` overrides, validate; raise ConfigError on any problem."""
    tree: dict[str, Any] = {}
    source = "defaults"
    if path is not None:
        source = str(path)
        tree = read_toml(path)
    overridden = set()
    for text in overrides:
        key, value = parse_override(text)
        set_dotted(tree, key, value, "--set")
        overridden.add(key)
    return validate(tree, source, overridden)


def validate(tree: dict[str, Any], source: str = "config", overridden: set[str] = frozenset()) -> Config:
    """Config from a parsed tree; ConfigError naming `source` (or --set) and the dotted key at fault."""
    try:
        return Config.model_validate(tree)
    except ValidationError as error:
        raise config_error(error, source, overridden) from None


def config_error(error: ValidationError, source: str, overridden: set[str] = frozenset()) -> ConfigError:
    """One line for the first problem pydantic found: the file (or --set) and the dotted key, as the user wrote it."""
    first = error.errors()[0]
    loc = first["loc"]
    # A world section's errors carry its kind after "world" (the union's tag): say it in words.
    kind = loc[1] if len(loc) > 1 and loc[0] == "world" and loc[1] in WORLD_SECTIONS else None
    key = _user_key(loc[:1] + loc[2:] if kind else loc)
    tagged = first["type"] in ("union_tag_invalid", "union_tag_not_found")
    if tagged:  # the union's tag key (`kind`, an obstacle's `type`) is the key at fault
        key = f"{key}.{first['ctx']['discriminator'].strip(chr(39))}"
    origin = "--set" if any(key == o or key.startswith(f"{o}.") for o in overridden) else source
    if first["type"] == "extra_forbidden":
        if len(loc) > 4 and loc[2] == "obstacles" and loc[4] in _OBSTACLE_TYPES:
            keys = ", ".join(name for name in (Rectangle if loc[4] == "rect" else Circle).model_fields if name != "type")
            return ConfigError(f'{origin}: `{key}` is not a key of a "{loc[4]}" obstacle (its keys: {keys})')
        if kind is not None and len(loc) == 3:
            others = [other for other, section in WORLD_SECTIONS.items() if loc[2] in section.model_fields]
            has = f"; it is an option of world kind {', '.join(others)}" if others else ""
            return ConfigError(f'{origin}: `{key}` is not an option of world kind "{kind}"{has}')
        return ConfigError(f"{origin}: unknown key `{key}`")
    if not key:  # a rule across sections: its message names the keys
        return ConfigError(f"{source}: {first['msg'].removeprefix('Value error, ')}")
    if first["type"] == "union_tag_invalid":
        return ConfigError(f"{origin}: `{key}`: must be one of {first['ctx']['expected_tags']}, got {first['ctx']['tag']!r}")
    if first["type"] == "union_tag_not_found":
        return ConfigError(f"{origin}: `{key}`: missing; one of {', '.join(map(repr, _OBSTACLE_TYPES))}")
    return ConfigError(f"{origin}: `{key}`: {first['msg'].removeprefix('Value error, ')}")


# Config keys are snake_case; pydantic also puts the union branches it tried into an error's
# location, named after their types (`float`, `list[float]`, `VariableDelay`): leave those out.
_KEY = re.compile(r"[a-z_][a-z0-9_]*")
_TYPE_NAMES = {"float", "int", "str", "bool", "none"}


# An obstacle's errors carry its type after its index (the union's tag): `world.obstacles.0.radius`.
_OBSTACLE_TYPES = tuple(typing.get_args(section.model_fields["type"].annotation)[0] for section in (Rectangle, Circle))


def _user_key(loc: tuple[Any, ...]) -> str:
    parts = [part for i, part in enumerate(loc)
             if not (part in _OBSTACLE_TYPES and i and isinstance(loc[i - 1], int))]
    return ".".join(str(part) for part in parts if isinstance(part, int) or (_KEY.fullmatch(part) and part not in _TYPE_NAMES))


def run_values(config: Config) -> dict[str, Any]:
    """Every value of `config` but run.duration, as plain data: two processes of one live run compare
    theirs (the launcher hands its own with the start, and the start the duration), so that one started
    by hand with another config is refused (`first_difference` names what differs)."""
    values = config.model_dump(mode="json")
    del values["run"]["duration"]
    return values


def first_difference(mine: Any, theirs: Any, key: str = "") -> str | None:
    """The first dotted key (sorted) whose value differs between two `run_values`, e.g. "run.seed"; None if none."""
    if isinstance(mine, dict) and isinstance(theirs, dict):
        for name in sorted(set(mine) | set(theirs)):
            found = first_difference(mine.get(name), theirs.get(name), f"{key}.{name}" if key else name)
            if found is not None:
                return found
        return None
    return None if mine == theirs and type(mine) is type(theirs) else key
