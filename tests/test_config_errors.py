"""A bad setting is named by its own key: an obstacle by its type's keys, a number that is not finite."""

from __future__ import annotations

import pytest

from swarmrt.config import ConfigError, load_config


@pytest.mark.parametrize(
    ("obstacle", "message"),
    [
        ('{type = "circle", x = 1, y = 1}', "--set: `world.obstacles.0.radius`: Field required"),
        ('{type = "box", x = 1, y = 1}', "--set: `world.obstacles.0.type`: must be one of 'rect', 'circle', got 'box'"),
        ("{x = 1, y = 1, radius = 0.1}", "--set: `world.obstacles.0.type`: missing; one of 'rect', 'circle'"),
        ('{type = "rect", x = 1, y = 1, width = 1, height = 1, radius = 2}',
         '--set: `world.obstacles.0.radius` is not a key of a "rect" obstacle (its keys: x, y, width, height, angle)'),
        ('{type = "rect", x = 1, y = 1, width = 0, height = 1}', "--set: `world.obstacles.0.width`: Input should be greater than 0"),
    ],
)
def test_a_bad_obstacle_names_its_key(obstacle: str, message: str) -> None:
    with pytest.raises(ConfigError) as raised:
        load_config(None, ["world.kind=pymunk", f"world.obstacles=[{obstacle}]"])
    assert str(raised.value) == message


def test_good_obstacles_and_a_bad_world_kind_are_as_before() -> None:
    world = load_config(None, ["world.kind=pymunk", 'world.obstacles=[{type = "circle", x = 1, y = 1, radius = 0.1}, '
                               '{type = "rect", x = 2, y = 2, width = 0.2, height = 0.3}]']).world
    assert [o.type for o in world.obstacles] == ["circle", "rect"]
    with pytest.raises(ConfigError, match=r"`world.kind`: must be one of 'kinematic', 'pymunk', got 'mujoco'$"):
        load_config(None, ["world.kind=mujoco"])


@pytest.mark.parametrize("setting", ["link.jitter=inf", "run.rate=nan", "world.max_speed=-inf", "link.delay=inf"])
def test_an_infinite_or_nan_number_is_refused_by_its_key(setting: str) -> None:
    # TOML writes inf and nan; an infinite jitter used to pass and fail the run's first send.
    key = setting.partition("=")[0]
    with pytest.raises(ConfigError, match=rf"^--set: `{key}`: Input should be a finite number$"):
        load_config(None, [setting])
