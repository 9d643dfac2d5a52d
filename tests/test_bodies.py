"""The body wing: one way to name a body, world options keyed by kind, imports that point downward."""

from __future__ import annotations

import subprocess
import sys

import pytest

from swarmrt.bodies import BODY_KINDS, WORLD_BODY, BodySpec, parse_body
from swarmrt.config import WORLD_SECTIONS, ConfigError, load_config
from swarmrt.worlds import WORLD_KINDS


def test_a_body_is_the_world_or_a_registered_kind_with_an_address():
    assert parse_body("world") == BodySpec(WORLD_BODY)
    assert parse_body("khepera:127.0.0.1:4950") == BodySpec("khepera", "127.0.0.1:4950")
    assert str(parse_body("khepera:kh4-03")) == "khepera:kh4-03"
    with pytest.raises(ValueError, match="needs an address"):
        parse_body("khepera")
    with pytest.raises(ValueError, match="expected one of world, khepera:ADDRESS"):
        parse_body("roomba:1.2.3.4")
    assert "khepera" in BODY_KINDS


def test_every_world_kind_has_its_config_section():
    assert set(WORLD_KINDS) == set(WORLD_SECTIONS)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["world.obstacles=[]"], '--set: `world.obstacles` is not an option of world kind "kinematic"; it is an option of world kind pymunk'),
        (["world.physics_hz=400"], '`world.physics_hz` is not an option of world kind "kinematic"'),
        (["world.kind=pymunk", "world.bogus=1"], "unknown key `world.bogus`|`world.bogus` is not an option"),
        (["world.kind=mujoco"], f"`world.kind`: must be one of {', '.join(map(repr, WORLD_SECTIONS))}, got 'mujoco'"),
        (["world.positions=[[0, 0, 0]]"], '`world.positions`: positions are used only with layout = "explicit"'),
    ],
)
def test_an_option_that_would_be_ignored_is_an_error_naming_it(overrides, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("(", r"\(")):
        load_config(None, overrides)


def test_a_world_kind_takes_its_own_options_from_a_file(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('[world]\nkind = "pymunk"\nphysics_hz = 400\nobstacles = [{type = "circle", x = 1, y = 1, radius = 0.2}]\n')
    world = load_config(path).world
    assert world.kind == "pymunk" and world.physics_hz == 400 and len(world.obstacles) == 1
    path.write_text("[world]\narena = [2, 2]\n")
    assert load_config(path).world.kind == "kinematic"  # a [world] without kind is the default kind
    path.write_text('[world]\narena = [2, 2]\nobstacles = []\n')
    with pytest.raises(ConfigError, match=f"{path}: `world.obstacles` is not an option"):
        load_config(path)


def _imported_after(statement: str) -> set[str]:
    code = f"import sys\n{statement}\nprint(' '.join(sorted(sys.modules)))"
    return set(subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout.split())


def test_the_runtime_imports_neither_worlds_nor_pydantic():
    modules = _imported_after("import swarmrt.runtime")
    assert not {m for m in modules if m.startswith(("swarmrt.worlds", "swarmrt.bodies", "pydantic", "swarmrt.config"))}


def test_control_does_not_import_bodies_or_worlds():
    modules = _imported_after("import swarmrt.control.cbf, swarmrt.control.connectivity, swarmrt.control.coverage")
    assert not {m for m in modules if m.startswith(("swarmrt.worlds", "swarmrt.bodies"))}


def test_bodies_import_no_world_and_no_driver():
    # worlds -> bodies, never back: a body is what one robot actuates and senses, simulated or real.
    import pkgutil

    import swarmrt.bodies

    names = [f"swarmrt.bodies.{module.name}" for module in pkgutil.iter_modules(swarmrt.bodies.__path__)]
    modules = _imported_after("import " + ", ".join(names))
    assert {"swarmrt.bodies.khepera_bridge", "swarmrt.bodies.agent_protocol"} <= modules
    assert not {m for m in modules if m.startswith(("swarmrt.worlds", "swarmrt.drivers"))}

