"""Simulated worlds: they own many bodies and the simulated time.

`WORLD_KINDS` is the one registry of world kinds, keyed by `world.kind`; each
kind's options are its section class in `swarmrt.config` (`WORLD_SECTIONS`).
`fake_khepera` puts a kinematic world behind the on-robot agent's protocol: Khepera
IVs to drive the real-robot bridge against (`swarmrt fake-khepera`).
"""

from __future__ import annotations

import importlib

import numpy as np

from swarmrt.config import Config
from swarmrt.seeding import generator
from swarmrt.worlds.base import World

__all__ = ["WORLD_KINDS", "World", "make_world"]

# kind -> "module:class"; imported on use, so a kinematic run never imports pymunk.
WORLD_KINDS: dict[str, str] = {
    "kinematic": "swarmrt.worlds.kinematic:KinematicWorld",
    "pymunk": "swarmrt.worlds.pymunk_world:PymunkWorld",
}


def make_world(config: Config, initial_poses: np.ndarray, ids: list[int] | None = None) -> World:
    """Build the world named by `config.world.kind` with robots `ids` at `initial_poses` ((N, 3))."""
    ids = list(range(len(initial_poses))) if ids is None else ids
    module, _, name = WORLD_KINDS[config.world.kind].partition(":")
    world_class = getattr(importlib.import_module(module), name)
    return world_class(ids, initial_poses, config, generator(config.run.seed, "world"))
