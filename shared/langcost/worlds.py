"""The one place that picks a world by name: ``make_world("2d" | "franka", ...)``.

It stands above both worlds (``world/`` and ``franka/``), so neither imports the other to be made.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, TypeVar

from langcost.config import WORLDS, FrankaConfig, WorldConfig
from langcost.world.interface import World
from langcost.world.scene import Scene

if TYPE_CHECKING:
    from langcost.franka.fit import ArmFit

T = TypeVar("T")  # a task with scene, start, goal and object fields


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


def perception_arm(name: str) -> str:
    """The arm perception grows the collision mask by (``PerceptionConfig.arm``): the Panda's cross-section in the
    Franka world, the point robot's disc in 2-D."""
    return "franka" if check_world(name) == "franka" else "point"


def arm_fit(name: str, franka: FrankaConfig | None = None, world: WorldConfig | None = None) -> ArmFit | None:
    """Where the robot's body fits, in a world whose body is more than the planning point's disc: the Panda's
    :class:`~langcost.franka.fit.ArmFit` in the Franka world; None in 2-D, where the footprints grown by the
    robot's radius already are the fit."""
    if check_world(name) != "franka":
        return None
    from langcost.franka.fit import ArmFit

    return ArmFit(franka, world)


def fitted_tasks(
    name: str, tasks: list[T], franka: FrankaConfig | None = None, world: WorldConfig | None = None
) -> tuple[list[T], int]:
    """The tasks the world's robot can do, goals moved to where it fits, and how many were dropped (none in 2-D)."""
    fit = arm_fit(name, franka, world)
    return (tasks, 0) if fit is None else fit.tasks(tasks)
