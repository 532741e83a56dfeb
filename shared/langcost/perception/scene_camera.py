"""The overhead camera of a scene in either world, and what perception sees in it: the view every evaluation
and the training data read a scene through."""

from __future__ import annotations

import numpy as np

from langcost.config import FrankaConfig, WorldConfig
from langcost.perception.objects import objects_seen
from langcost.world.interface import World
from langcost.world.scene import Scene
from langcost.worlds import check_world, make_world


class SceneCamera:
    """The overhead camera image of a scene in either world, and what perception sees in it (cached per scene)."""

    def __init__(self, world_kind: str, wcfg: WorldConfig, franka: FrankaConfig | None = None) -> None:
        self.world_name, self.wcfg, self.franka = check_world(world_kind), wcfg, franka
        # by id, holding the scene so that its id cannot be reused by another while cached
        self._cache: dict[int, tuple[Scene, np.ndarray, dict[str, tuple[float, float]]]] = {}
        self._world: World | None = None

    def _view(self, scene: Scene) -> tuple[np.ndarray, dict[str, tuple[float, float]]]:
        key = id(scene)
        if key not in self._cache:
            if self._world is None:
                self._world = make_world(self.world_name, [scene], self.wcfg, self.franka, image_px=self.wcfg.image_px)
            else:
                self._world.set_scene(0, scene)
            frame = self._world.frame(0)
            self._cache[key] = (scene, frame.rgb, objects_seen(frame.rgb, frame.height, frame.pixel_map.size_m))
        return self._cache[key][1:]

    def rgb(self, scene: Scene) -> np.ndarray:
        return self._view(scene)[0]

    def objects(self, scene: Scene) -> tuple[str, ...]:
        """The known objects perception recognises in the scene's frame (not the scene's own list)."""
        return tuple(self._view(scene)[1])

    def seen(self, scene: Scene) -> dict[str, tuple[float, float]]:
        """Those objects with the centres perception puts them at."""
        return self._view(scene)[1]

    def close(self) -> None:
        if self._world is not None:
            self._world.close()
