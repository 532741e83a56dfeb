"""The one interface both worlds implement.

The planner, the episode runner, the simulator service and the evaluations see a world only
through :class:`World`: physics for N environments at once, each one's overhead camera frame
and collision mask. ``langcost.worlds.make_world("2d" | "franka", ...)`` is the only code that knows
which classes stand behind the names.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from langcost.world.render import Frame
from langcost.world.scene import Scene


class World(Protocol):
    """N robots, each over its own scene, stepped together by dt."""

    name: str  # "2d" or "franka"
    states: np.ndarray  # (N, 4) x, y, vx, vy
    scenes: list[Scene]
    contacts: np.ndarray  # (N,) steps refused because the robot touched an object, since its last reset
    entered: np.ndarray  # (N,) True where the robot's volume was ever inside an object since its last reset

    @property
    def n(self) -> int: ...
    def step(self, accel: np.ndarray) -> np.ndarray: ...
    def set_positions(self, xy: np.ndarray, env_ids: np.ndarray | None = None) -> None: ...
    def set_scene(self, env: int, scene: Scene) -> None: ...
    def brake(self, env_ids: np.ndarray) -> None: ...
    def frame(self, env: int) -> Frame: ...
    def collision(self, env: int) -> np.ndarray: ...
    def close(self) -> None: ...
