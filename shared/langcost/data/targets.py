"""Ground-truth cost maps C and masks M, as the paper builds them.

All maps are (H, W) float32 in [0, 1] (the paper's [0, 255] divided by 255).

* Demos: C on the trajectory is the distance still to travel along it, r,
  as sqrt(r / diagonal): a monotone rescaling of the paper's distance that
  keeps a usable slope in the last centimetres, where a linear ramp is
  nearly flat and the planner wanders. Off the trajectory C is the fixed high
  cost 1. M is 1 on the trajectory, drawn at the width the robot sweeps so it
  is connected on the grid, and on a small disc around the goal (C there is
  the Euclidean distance to the goal), so the goal does not sit on the
  mask's edge, where interpolation with the off-mask cost would push the
  minimum back along the path.
* D_cmap: velocity maps are constant, speed up / slow down / no constraint
  being the paper's 0 / 1 / 2 (here 0, 0.5, 1); stay-away maps are
  ``-|s - c|`` from the object's centre, rescaled to [0, 1]; M is all ones.
"""

from __future__ import annotations

import cv2
import numpy as np

from langcost.instructions import instruction_type
from langcost.world.render import PixelMap

VELOCITY_FASTER = 0.0
VELOCITY_SLOWER = 0.5
VELOCITY_NONE = 1.0


def velocity_code(type_name: str) -> float:
    """The velocity map's constant for an instruction type: speed up, slow down, or no speed constraint."""
    scoring = instruction_type(type_name).scoring
    return {"speed_up": VELOCITY_FASTER, "slow_down": VELOCITY_SLOWER}.get(scoring, VELOCITY_NONE)


def path_targets(
    traj: np.ndarray, pm: PixelMap, width_px: int = 2, goal_disc_px: float = 1.6
) -> tuple[np.ndarray, np.ndarray]:
    """Trajectory (M, 2) metres ending at the goal -> (C, M) maps at the PixelMap's resolution."""
    px = pm.px
    cr = pm.to_pixel(traj)  # continuous (col, row)
    mask = np.zeros((px, px), np.uint8)
    # cv2 puts pixel i's centre at coordinate i, the PixelMap at i + 0.5: drawn at ``cr`` itself the line
    # would sit half a pixel right of and below the path
    pts = np.round((cr - 0.5) * 16).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(mask, [pts], False, 1, thickness=width_px, lineType=cv2.LINE_8, shift=4)
    cols, rows = np.meshgrid(np.arange(px) + 0.5, np.arange(px) + 0.5)
    to_goal_px = np.hypot(cols - cr[-1, 0], rows - cr[-1, 1])
    disc = to_goal_px <= goal_disc_px
    mask[disc] = 1
    seg = np.linalg.norm(np.diff(traj, axis=0), axis=1)
    remaining = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])  # along-path distance to the end
    scale = pm.size_m * np.sqrt(2)
    r_idx, c_idx = np.nonzero(mask)
    cost = np.ones((px, px), np.float32)
    if len(r_idx):
        centres = np.stack([c_idx + 0.5, r_idx + 0.5], axis=1)
        d2 = ((centres[:, None, :] - cr[None, :, :]) ** 2).sum(-1)  # (pixels, M)
        r = remaining[d2.argmin(axis=1)]
        euclid = to_goal_px[r_idx, c_idx] * (pm.size_m / px)
        r = np.where(disc[r_idx, c_idx], np.minimum(r, euclid), r)
        cost[r_idx, c_idx] = np.sqrt(np.clip(r / scale, 0, 1))
    return cost, mask.astype(np.float32)


def stay_away_cost(center_xy: tuple[float, float], pm: PixelMap) -> np.ndarray:
    """``-|s - c|`` over the map, rescaled so the object's centre is 1 and the farthest point 0."""
    cols, rows = np.meshgrid(np.arange(pm.px) + 0.5, np.arange(pm.px) + 0.5)
    xy = pm.to_world(np.stack([cols, rows], axis=-1))
    d = -np.linalg.norm(xy - np.asarray(center_xy)[None, None, :], axis=-1)
    return ((d - d.min()) / max(d.max() - d.min(), 1e-9)).astype(np.float32)


def constant_map(value: float, px: int) -> np.ndarray:
    return np.full((px, px), value, np.float32)
