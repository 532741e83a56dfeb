"""The one place that picks a world by name: ``make_world("2d" | "franka", ...)``.

It stands above both worlds (``world/`` and ``franka/``), so neither imports the other to be made.
"""

from __future__ import annotations

from langcost.config import WORLDS, FrankaConfig, WorldConfig
from langcost.world.interface import World
from langcost.world.scene import Scene


def check_world(name: str) -> str:
    if name not in WORLDS:
        raise ValueError(f"world: {name!r} is not one of {WORLDS}")
    return name


def make_world(
    name: str,
    scenes: list[Scene],
    world: WorldConfig | None = None,
    franka: FrankaConfig | None = None,
    image_px: int | None = None,
) -> World:
    """The 2-D world or the pybullet Franka world over ``scenes``.

    ``franka`` carries the Franka world's clutter and pose options; ``image_px`` the 2-D camera's
    resolution (None: the scene's own), since the Franka camera has its own.
    """
    if check_world(name) == "franka":
        from langcost.franka.env import FrankaWorld

        return FrankaWorld(scenes, world, franka or FrankaConfig())
    from langcost.world.sim2d import World2D

    return World2D(scenes, world, image_px=image_px)
