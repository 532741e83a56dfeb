"""Where the hand may go: the Panda's cross-section by height, measured from its collision geometry.

The planner moves one point, the hand (``panda_grasptarget``), at the planning height. In the 2-D world
that point is the robot; here the fingers, the hand and the wrist hang round it and reach down or sideways
to different heights, so a 25 cm bleach bottle keeps the hand farther off than an 8 cm Spam can, and the
can may pass under the fingers. This module measures, once per configuration, which offsets from the hand
the arm occupies in each height band above the table (a small box probe moved over a grid round the hand,
``getClosestPoints`` against every link, at several hand positions so that the links that turn with the
posture are covered too), and turns a top-down height map into the map of hand positions that would put
some part of the arm inside something: the configuration-space obstacles the planner avoids, made from
what the camera sees.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import pybullet as p

from langcost.config import FrankaConfig, WorldConfig

BAND_M = 0.02  # height bands of the cross-section
TOP_M = 0.30  # bands are measured up to this height above the table (taller than every object)
REACH_M = 0.14  # offsets from the hand probed, in each direction
PROBE_POSITIONS = ((0.1, 0.1), (0.25, 0.25), (0.4, 0.4), (0.4, 0.1), (0.1, 0.4))  # workspace fractions x 0.5 m


@dataclass(frozen=True)
class ArmFootprint:
    """The arm's occupancy round the hand per height band, on the planning grid.

    ``kernels[i]`` is a (k, k) uint8 image (rows down = -y, centre = the hand) of the offsets the arm occupies
    somewhere in the band starting ``bottoms_m[i]`` above the table.
    """

    bottoms_m: tuple[float, ...]
    kernels: tuple[np.ndarray, ...]
    pixel_m: float

    def half_extent(self, height_m: float) -> tuple[float, float]:
        """(x, y) half-extents of the arm below ``height_m`` round the hand: how far an object that tall keeps it."""
        hx = hy = 0.0
        for bottom, k in zip(self.bottoms_m, self.kernels, strict=True):
            if bottom >= height_m or not k.any():
                continue
            rows, cols = np.nonzero(k)
            c = (k.shape[0] - 1) / 2
            hx = max(hx, float(np.abs(cols - c).max() + 0.5) * self.pixel_m)
            hy = max(hy, float(np.abs(rows - c).max() + 0.5) * self.pixel_m)
        return hx, hy

    def blocked(self, height: np.ndarray) -> np.ndarray:
        """(H, W) height above the table -> (H, W) float32 1 where a hand there would put the arm in something."""
        height = np.asarray(height, np.float32)
        out = np.zeros(height.shape, np.uint8)
        for bottom, k in zip(self.bottoms_m, self.kernels, strict=True):
            if not k.any():
                continue
            tall = (height > bottom).astype(np.uint8)
            if tall.any():
                # dilate: a hand at q is blocked when q + offset is tall for an offset the arm occupies
                out |= cv2.dilate(tall, k, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        return out.astype(np.float32)


def _probe_body(client: int, half: tuple[float, float, float]) -> int:
    shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half), physicsClientId=client)
    body = p.createMultiBody(0, shape, -1, basePosition=[0, 0, -10], physicsClientId=client)
    p.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=client)  # it touches nothing in a simulation
    return body


def probe_footprint(arm: Any, franka: FrankaConfig, world: WorldConfig, pixel_m: float | None = None) -> ArmFootprint:
    """Probe the Panda's collision geometry round the hand on a grid of ``pixel_m`` (default: the world's pixel).

    ``arm`` is a one-env Franka world over an empty table (``FrankaWorld``; it places the hand), closed here when
    done. About a second: :func:`langcost.franka.env.measure_footprint` keeps one per configuration.
    """
    px = pixel_m or world.pixel_m
    n = int(np.ceil(REACH_M / px))
    offsets = (np.arange(-n, n + 1)) * px
    bottoms = tuple(float(b) for b in np.arange(0.0, TOP_M, BAND_M))
    occupied = np.zeros((len(bottoms), 2 * n + 1, 2 * n + 1), np.uint8)
    try:
        client, robot = arm.clients[0], arm.bodies[0].robot
        probe = _probe_body(client, (px / 2, px / 2, BAND_M / 2))
        size = world.size_m
        for fx, fy in PROBE_POSITIONS:
            hand_xy = np.array([fx * size / 0.5, fy * size / 0.5])
            arm.set_positions(hand_xy[None])
            base = arm.to_base(hand_xy)
            # each link's bounding box holds its shape: a probe clear of every box touches nothing, so only the
            # probes that meet one are asked
            links = range(-1, p.getNumJoints(robot, physicsClientId=client))
            boxes = [p.getAABB(robot, link, physicsClientId=client) for link in links]
            for b, bottom in enumerate(bottoms):
                z = franka.table_height_m + bottom + BAND_M / 2
                near = np.zeros((len(offsets), len(offsets)), bool)
                for lo, hi in boxes:
                    if lo[2] > z + BAND_M / 2 or hi[2] < z - BAND_M / 2:
                        continue
                    x_in = (base[0] + offsets + px / 2 >= lo[0]) & (base[0] + offsets - px / 2 <= hi[0])
                    y_in = (base[1] + offsets + px / 2 >= lo[1]) & (base[1] + offsets - px / 2 <= hi[1])
                    near |= y_in[:, None] & x_in[None, :]
                for i, j in zip(*np.nonzero(near), strict=True):
                    p.resetBasePositionAndOrientation(
                        probe, [base[0] + offsets[j], base[1] + offsets[i], z], [0, 0, 0, 1], physicsClientId=client
                    )
                    if p.getClosestPoints(robot, probe, 0.0, physicsClientId=client):
                        occupied[b, 2 * n - i, j] = 1  # image rows grow with -y
    finally:
        arm.close()
    return ArmFootprint(bottoms, tuple(occupied), px)
