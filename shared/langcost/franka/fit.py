"""Tasks as the Panda can do them: starts and goals where the whole arm fits.

A dataset's goals sit 4.9 mm off an object's edge and its starts anywhere off the footprints: right for a
point robot, not for a hand whose fingers, palm and wrist hang round the planning point. In the Franka world
a goal beside an object moves outward from it, along the line from the object's centre through the goal,
until the arm fits there (by the measured cross-section below the object's top,
:mod:`langcost.franka.footprint`) and then the 2-D goal offset further, so it lies as far off the arm's edge
as a 2-D goal lies off the footprint; the success radius stays the paper's. A start, or a goal with no object,
where the arm does not fit, a goal that would leave the table, or one the arm's blocked regions wall off from
the start (no way to it for the hand wider than a slit, :func:`~langcost.world.render.narrow_cells`: a
way that is one or two pixels of the map wide is within the map's own error of closed, and the camera's map
often closes it), drops the task. The fit is judged on the
simulator's own bodies: their height map from the top-down camera (the bodies' shapes differ from the 2-D
render's drawing of the same objects by a pixel at their edges, and the arm meets the bodies), then the arm
posed there; the planner never sees any of it but through perception.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, TypeVar

import cv2
import numpy as np

from langcost.config import FrankaConfig, WorldConfig
from langcost.world.render import PixelMap, narrow_cells
from langcost.world.scene import Goal, Scene

if TYPE_CHECKING:
    from langcost.franka.env import FrankaWorld

T = TypeVar("T")  # a task with scene, start, goal and object fields
STEP_M = 1e-3
MAX_SHIFT_M = 0.2
CLEARANCE_M = 2e-3  # a start or goal keeps the posed arm this far from every body


class ArmFit:
    """Where the arm fits in each scene (cached per scene)."""

    def __init__(self, franka: FrankaConfig | None = None, world: WorldConfig | None = None) -> None:
        self.world = world or WorldConfig()
        self.franka = franka or FrankaConfig()
        self._blocked: dict[tuple, np.ndarray] = {}
        self._regions: dict[tuple, np.ndarray] = {}  # the free regions' labels of each cached blocked map
        self._sim: FrankaWorld | None = None  # a one-env world to measure in, made when first needed

    @staticmethod
    def _key(scene: Scene) -> tuple:
        """What the arm's map of a scene depends on: the objects where they stand."""
        return scene.seed, scene.config.size_m, tuple((o.key, o.x, o.y, o.yaw_deg) for o in scene.objects)

    def blocked(self, scene: Scene) -> np.ndarray:
        """(px, px) 1 where the hand cannot be: the simulator's collision map of its bodies (the top-down camera's
        height, arm hidden, grown by the arm's cross-section; cached by what the scene holds)."""
        key = self._key(scene)
        if key not in self._blocked:
            self._blocked[key] = self._world(scene).collision(0)
        return self._blocked[key]

    def _cell(self, scene: Scene, xy: tuple[float, float]) -> tuple[int, int]:
        """The (row, col) of the arm's map holding ``xy``, clamped onto it."""
        px = self.blocked(scene).shape[0]
        col, row = PixelMap(scene.config.size_m, px).to_pixel(np.array([xy]))[0]
        return min(max(int(row), 0), px - 1), min(max(int(col), 0), px - 1)

    def fits(self, scene: Scene, xy: tuple[float, float]) -> bool:
        """The hand may stand at ``xy``: free on the measured cross-section's map, and the arm posed there in the
        simulator clear of every body (the map is one pixel coarse: near an edge the arm can still be in it)."""
        size = scene.config.size_m
        if not (0.0 <= xy[0] <= size and 0.0 <= xy[1] <= size):
            return False
        return not bool(self.blocked(scene)[self._cell(scene, xy)]) and self.clear_in_sim(scene, xy)

    def clear_in_sim(self, scene: Scene, xy: tuple[float, float]) -> bool:
        """The arm posed with the hand at ``xy`` (as an episode starts) keeps ``CLEARANCE_M`` from every body."""
        sim = self._world(scene)
        sim.set_positions(np.array([xy], np.float64))
        return sim.object_gap(0, CLEARANCE_M) > CLEARANCE_M

    def _world(self, scene: Scene) -> FrankaWorld:
        """The one-env Franka world this fit measures in, showing ``scene``."""
        from langcost.franka.env import FrankaWorld

        if self._sim is None:
            self._sim = FrankaWorld([scene], self.world, self.franka)
        elif self._sim.scenes[0] is not scene:
            self._sim.set_scene(0, scene)
        return self._sim

    def goal(self, scene: Scene, goal: tuple[float, float], obj: str | None) -> tuple[float, float] | None:
        """The goal moved out from its object until the arm fits with the 2-D goal offset to spare (None: the table
        ends first, or no object)."""
        if self.fits(scene, goal):
            return goal
        if obj is None:
            return None
        o = scene.object(obj)
        g = np.asarray(goal, np.float64)
        d = g - np.array([o.x, o.y])
        d /= max(float(np.linalg.norm(d)), 1e-9)
        for shift in np.arange(1, int(MAX_SHIFT_M / STEP_M) + 1) * STEP_M:
            pt = (float(g[0] + shift * d[0]), float(g[1] + shift * d[1]))
            size = scene.config.size_m
            if not (0.0 <= pt[0] <= size and 0.0 <= pt[1] <= size):
                return None
            if self.fits(scene, pt):
                # as far again past the arm's edge as a 2-D goal lies off the footprint's; where that is off the
                # table or blocked again, the hand would only fit in a sliver the planner cannot get into
                extra = shift + scene.config.goal_offset_m
                out = (float(g[0] + extra * d[0]), float(g[1] + extra * d[1]))
                return out if self.fits(scene, out) else None
        return None

    def fit_goal(self, scene: Scene, goal: Goal) -> Goal | None:
        """An instruction's goal where the hand would really stop for it (see :meth:`goal`)."""
        xy = self.goal(scene, (goal.x, goal.y), goal.object)
        return None if xy is None else Goal(xy[0], xy[1], goal.type, goal.object)

    def task_goal(
        self, scene: Scene, start: tuple[float, float], goal: tuple[float, float], obj: str | None
    ) -> tuple[float, float] | None:
        """A task's goal where the arm fits, or None where the arm does not fit at its start or at any such goal,
        or the goal is walled off from the start (the arm's blocked regions join each other or the table's edge
        round it).

        A goal of NaN (a constraint task whose goal is chosen later) passes through.
        """
        if not self.fits(scene, start):
            return None
        if np.isnan(goal[0]):
            return goal
        fitted = self.goal(scene, goal, obj)
        return fitted if fitted is not None and self.connected(scene, start, fitted) else None

    def connected(self, scene: Scene, a: tuple[float, float], b: tuple[float, float]) -> bool:
        """The hand can move from ``a`` to ``b`` without entering the arm's blocked map or a slit in it.

        The regions are the 8-connected free cells that are not in a slit; ``a`` or ``b`` standing in one (a notch
        of a region's edge) belongs to the regions of its neighbours.
        """
        key = self._key(scene)
        if key not in self._regions:
            free = ~(self.blocked(scene) > 0.5)
            wide = free & ~narrow_cells(free)
            self._regions[key] = cv2.connectedComponents(wide.astype(np.uint8), connectivity=8)[1]
        labels = self._regions[key]

        def regions(xy: tuple[float, float]) -> set[int]:
            r, c = self._cell(scene, xy)
            near = labels[max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2]
            return set(near[near > 0].tolist()) if not labels[r, c] else {int(labels[r, c])}

        return bool(regions(a) & regions(b))

    def tasks(self, tasks: list[T]) -> tuple[list[T], int]:
        """The tasks the arm can do, goals moved where it fits; and how many were dropped."""
        out: list[T] = []
        for t in tasks:
            goal = self.task_goal(t.scene, t.start, t.goal, t.object)  # type: ignore[attr-defined]
            if goal is not None:
                out.append(dataclasses.replace(t, goal=goal))  # type: ignore[type-var]
        return out, len(tasks) - len(out)
