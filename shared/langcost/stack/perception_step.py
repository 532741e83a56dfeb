"""Perception without the network: a camera frame becomes an observation.

The collision mask and the objects in view come from the frame alone
(:func:`mask_from_height`), never from the simulator's object list, so the
planner only avoids what the camera can see. The robot position is the
latest state perception heard (the 2-D render does not draw the robot), or
the one stamped on the frame when no newer state exists.
"""

from __future__ import annotations

import numpy as np

from langcost.config import FrankaConfig, WorldConfig
from langcost.config.stack import PerceptionConfig
from langcost.perception.objects import objects_seen
from langcost.stack import protocol
from langcost.world.render import PixelMap, mask_from_height


def observe(
    frame: protocol.CameraFrame,
    cfg: PerceptionConfig,
    robot_xy: tuple[float, float] | None = None,
    franka: FrankaConfig | None = None,
) -> protocol.Observation:
    """One frame -> the model's image, the collision mask, the known objects in view and the pixel map (size_m, px).

    ``franka``: the Panda world the simulator runs (its arm's cross-section makes the mask when ``cfg.arm`` is
    ``franka``; default: the default world).
    """
    height = np.asarray(frame.height)
    if cfg.arm == "franka":
        from langcost.franka.env import measure_footprint

        world = WorldConfig(size_m=frame.size_m)
        footprint = measure_footprint(franka or FrankaConfig(), world, frame.size_m / height.shape[0])
        mask = footprint.blocked(height).astype(np.uint8)
    else:
        mask = mask_from_height(height, cfg.height_threshold_m).astype(np.uint8)
    seen = objects_seen(np.asarray(frame.rgb), height, frame.size_m)
    return protocol.Observation(
        env=frame.env,
        tick=frame.tick,
        stamp=frame.stamp,
        scene_seed=frame.scene_seed,
        size_m=frame.size_m,
        robot_xy=robot_xy if robot_xy is not None else frame.robot_xy,
        image=frame.rgb,
        collision=mask,
        objects=tuple(seen),
        object_xy=tuple(seen.values()),
    )


def pixel_map(obs: protocol.Observation) -> PixelMap:
    """The pixel/world transform of an observation."""
    return PixelMap(obs.size_m, obs.px)


class PerceptionCore:
    """Latest observation and robot state per environment."""

    def __init__(self, cfg: PerceptionConfig, franka: FrankaConfig | None = None) -> None:
        self.cfg, self.franka = cfg, franka
        self.observations: dict[int, protocol.Observation] = {}
        self.states: dict[int, protocol.EnvState] = {}

    def on_state(self, st: protocol.EnvState) -> None:
        old = self.states.get(st.env)
        if old is None or st.tick >= old.tick or st.scene_seed != old.scene_seed:
            self.states[st.env] = st

    def on_frame(self, frame: protocol.CameraFrame) -> protocol.Observation:
        st = self.states.get(frame.env)
        xy = st.position if st is not None and st.tick >= frame.tick and st.scene_seed == frame.scene_seed else None
        obs = observe(frame, self.cfg, xy, self.franka)
        self.observations[frame.env] = obs
        return obs

    def latest(self, env: int) -> protocol.Observation | None:
        """The newest observation with the newest robot position."""
        obs = self.observations.get(env)
        if obs is None:
            return None
        st = self.states.get(env)
        if st is not None and st.tick >= obs.tick and st.scene_seed == obs.scene_seed:
            obs = obs.replace(robot_xy=st.position)
        return obs
