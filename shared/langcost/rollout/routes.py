"""Routes on the scene's grid: A* between cells, a goal's basin, and points along a route (the simulated user's map)."""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from langcost.world.render import PixelMap, collision_mask
from langcost.world.scene import Scene

_NEIGHBOURS = ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))


@dataclass
class Grid:
    """The collision mask as a planning grid, with the distance of every free cell to an object."""

    blocked: np.ndarray  # (H, W) bool
    clearance_px: np.ndarray  # (H, W) float, distance to the nearest blocked cell
    pm: PixelMap

    @classmethod
    def of(cls, scene: Scene, px: int) -> Grid:
        """The point robot's grid: the scene's footprints."""
        return cls.from_blocked(collision_mask(scene, px) > 0.5, scene.config.size_m)

    @classmethod
    def from_blocked(cls, blocked: np.ndarray, size_m: float) -> Grid:
        """A grid over any blocked-cell map (the Franka arm's, for one)."""
        blocked = np.asarray(blocked) > 0.5
        free = (~blocked).astype(np.uint8)
        clearance = (
            cv2.distanceTransform(free, cv2.DIST_L2, 5) if blocked.any() else np.full(blocked.shape, 1e3, np.float32)
        )
        return cls(blocked=blocked, clearance_px=clearance.astype(np.float64), pm=PixelMap(size_m, blocked.shape[0]))

    @property
    def px(self) -> int:
        return self.blocked.shape[0]

    def cell(self, xy: tuple[float, float] | np.ndarray) -> tuple[int, int]:
        """World xy -> (row, col), clamped to the grid."""
        c, r = self.pm.to_pixel(np.asarray(xy, np.float64))
        return int(np.clip(math.floor(r), 0, self.px - 1)), int(np.clip(math.floor(c), 0, self.px - 1))

    def centre(self, rc: tuple[int, int]) -> np.ndarray:
        return self.pm.to_world(np.array([rc[1] + 0.5, rc[0] + 0.5]))

    def nearest_free(self, rc: tuple[int, int]) -> tuple[int, int]:
        """The cell itself if free, else the closest free cell (a robot pressed to an object)."""
        if not self.blocked[rc]:
            return rc
        rows, cols = np.nonzero(~self.blocked)
        k = int(np.argmin((rows - rc[0]) ** 2 + (cols - rc[1]) ** 2))
        return int(rows[k]), int(cols[k])

    def can_step(self, r: int, c: int, dr: int, dc: int) -> bool:
        """A move is allowed onto a free cell, and diagonally only if it cuts no blocked corner."""
        nr, nc = r + dr, c + dc
        if not (0 <= nr < self.px and 0 <= nc < self.px) or self.blocked[nr, nc]:
            return False
        return not (dr and dc and (self.blocked[r + dr, c] or self.blocked[r, c + dc]))


def astar(
    grid: Grid, start: tuple[int, int], goal: tuple[int, int], clearance_px: float = 0.0, clearance_weight: float = 0.0
) -> list[tuple[int, int]] | None:
    """Shortest 8-connected path of free cells from start to goal (inclusive), or None.

    A step costs its length times ``1 + w * max(0, 1 - clearance / clearance_px)``,
    so paths keep off objects where they can; the Euclidean heuristic stays admissible.
    """
    start, goal = grid.nearest_free(start), grid.nearest_free(goal)
    open_: list[tuple[float, float, tuple[int, int]]] = [(0.0, 0.0, start)]
    g_cost = {start: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    closed: set[tuple[int, int]] = set()
    while open_:
        _, g, cur = heapq.heappop(open_)
        if cur in closed:
            continue
        if cur == goal:
            path = [cur]
            while path[-1] in parent:
                path.append(parent[path[-1]])
            return path[::-1]
        closed.add(cur)
        r, c = cur
        for dr, dc in _NEIGHBOURS:
            if not grid.can_step(r, c, dr, dc):
                continue
            nxt = (r + dr, c + dc)
            step = math.sqrt(2.0) if dr and dc else 1.0
            if clearance_px > 0 and clearance_weight > 0:
                step *= 1.0 + clearance_weight * max(0.0, 1.0 - grid.clearance_px[nxt] / clearance_px)
            ng = g + step
            if ng < g_cost.get(nxt, math.inf):
                g_cost[nxt] = ng
                parent[nxt] = cur
                h = math.hypot(nxt[0] - goal[0], nxt[1] - goal[1])
                heapq.heappush(open_, (ng + h, ng, nxt))
    return None


def goal_basin(grid: Grid, goal: tuple[int, int], reach_px: float = 1.5) -> np.ndarray:
    """(H, W) bool: cells from which greedy descent of the distance to ``goal`` reaches it.

    Greedy descent moves to the free neighbour nearest the goal while that is
    nearer than the current cell; this is the planner's Euclidean task cost
    without look-ahead, so cells outside the basin are where it gets stuck.
    """
    h, w = grid.blocked.shape
    rows, cols = np.mgrid[0:h, 0:w]
    dist = np.hypot(rows - goal[0], cols - goal[1])
    best = dist.copy()
    succ = (rows * w + cols).astype(np.int64)
    pad_b = np.pad(grid.blocked, 1, constant_values=True)
    pad_d = np.pad(dist, 1, constant_values=np.inf)
    for dr, dc in _NEIGHBOURS:
        nb_blocked = pad_b[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w]
        ok = ~nb_blocked
        if dr and dc:  # no corner cutting
            ok &= ~pad_b[1 + dr : 1 + dr + h, 1 : 1 + w] & ~pad_b[1 : 1 + h, 1 + dc : 1 + dc + w]
        nd = pad_d[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w]
        better = ok & (nd < best - 1e-9)
        best = np.where(better, nd, best)
        succ = np.where(better, (rows + dr) * w + (cols + dc), succ)
    succ = succ.ravel()
    for _ in range(int(math.ceil(math.log2(h * w))) + 2):  # pointer doubling to each chain's end
        succ = succ[succ]
    end_d = dist.ravel()[succ].reshape(h, w)
    return (end_d <= reach_px) & ~grid.blocked


def basin_share(grid: Grid, basin: np.ndarray, xy: tuple[float, float], radius_m: float) -> float:
    """The share of free cells within ``radius_m`` of a point that lie in the basin (1: a goal with margin)."""
    r0, c0 = grid.cell(xy)
    rad = radius_m / grid.pm.size_m * grid.px
    k = int(math.ceil(rad))
    rows, cols = np.mgrid[max(r0 - k, 0) : min(r0 + k + 1, grid.px), max(c0 - k, 0) : min(c0 + k + 1, grid.px)]
    near = np.hypot(rows - r0, cols - c0) <= rad
    free = near & ~grid.blocked[rows, cols]
    return float(basin[rows, cols][free].mean()) if free.any() else 0.0


def path_to_world(grid: Grid, path: list[tuple[int, int]]) -> np.ndarray:
    return np.stack([grid.centre(rc) for rc in path])


class Clearance(Protocol):
    """How far a route keeps off objects (the corrector's config has both)."""

    clearance_m: float
    clearance_weight: float


def route(grid: Grid, robot: tuple[float, float], goal: tuple[float, float], cfg: Clearance) -> np.ndarray:
    """(M, 2) metres: the clearance-weighted A* path from the robot to a goal, ending exactly on both.

    The straight segment when no free path exists. This is the ground truth of a goal directive said from
    anywhere (the oracle's maps, and the demos datagen adds from where the planner stalled).
    """
    cells = astar(
        grid, grid.cell(robot), grid.cell(goal), cfg.clearance_m / grid.pm.size_m * grid.px, cfg.clearance_weight
    )
    path = np.array([robot, goal], np.float64) if cells is None else path_to_world(grid, cells)
    path[0], path[-1] = robot, goal
    return path


def point_along(path_xy: np.ndarray, s: float) -> tuple[np.ndarray, int]:
    """The point at arc length ``s`` along a polyline (clamped to its end), with its segment index."""
    seg = np.linalg.norm(np.diff(path_xy, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if s >= cum[-1]:
        return path_xy[-1].copy(), len(path_xy) - 1
    k = int(np.searchsorted(cum, s, side="right") - 1)
    frac = (s - cum[k]) / max(seg[k], 1e-12)
    return path_xy[k] + frac * (path_xy[k + 1] - path_xy[k]), k
