"""Scenes of the 2-D world: objects, start positions and goals, from a seed.

Frame: x to the right, y up, both in [0, size_m]. Image row 0 is the top
(largest y). A scene is a plain value: it serialises to a msgpack-able dict.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from langcost.config import WorldConfig
from langcost.instructions import (  # noqa: F401  (the scene's goals are made per family of type)
    CONSTRAINT_TYPES,
    DIRECTIONAL_TYPES,
    EDGE_TYPES,
    GOAL_TYPES,
    INSTRUCTION_TYPES,
    ROBOT_RELATIVE_TYPES,
)
from langcost.world.objects import OBJECT_KEYS, OBJECTS, ORIENTATIONS_DEG


@dataclass(frozen=True)
class PlacedObject:
    key: str
    x: float
    y: float
    yaw_deg: int

    @property
    def half_extents(self) -> tuple[float, float]:
        """Half sizes along world x and y (orientations are multiples of 90)."""
        spec = OBJECTS[self.key]
        if self.yaw_deg % 180 == 0:
            return spec.width_m / 2, spec.depth_m / 2
        return spec.depth_m / 2, spec.width_m / 2

    def overlaps(self, other: PlacedObject, gap_m: float = 0.0) -> bool:
        """True where the two footprints come closer than ``gap_m`` along both axes."""
        ax, ay = self.half_extents
        bx, by = other.half_extents
        return abs(self.x - other.x) < ax + bx + gap_m and abs(self.y - other.y) < ay + by + gap_m

    def contains(self, x: np.ndarray | float, y: np.ndarray | float, margin: float = 0.0) -> np.ndarray:
        hx, hy = self.half_extents
        return (np.abs(np.asarray(x) - self.x) <= hx + margin) & (np.abs(np.asarray(y) - self.y) <= hy + margin)


@dataclass(frozen=True)
class Goal:
    """A goal position with the instruction that names it."""

    x: float
    y: float
    type: str  # one of GOAL_TYPES
    object: str | None  # object key, or None for robot-relative displacements


@dataclass
class Scene:
    seed: int
    objects: list[PlacedObject]
    starts: list[tuple[float, float]]
    config: WorldConfig = field(default_factory=WorldConfig)

    # ---- geometry -------------------------------------------------------
    def in_collision(self, x: np.ndarray | float, y: np.ndarray | float, margin: float = 0.0) -> np.ndarray:
        """True where a point is inside any object's footprint."""
        hit = np.zeros(np.broadcast(np.asarray(x), np.asarray(y)).shape, dtype=bool)
        for obj in self.objects:
            hit |= obj.contains(x, y, margin)
        return hit

    def in_bounds(self, x: float, y: float, margin: float = 0.0) -> bool:
        s = self.config.size_m
        return margin <= x <= s - margin and margin <= y <= s - margin

    def object(self, key: str) -> PlacedObject:
        for obj in self.objects:
            if obj.key == key:
                return obj
        raise KeyError(f"object {key!r} is not in scene {self.seed} (has {[o.key for o in self.objects]})")

    # ---- goals ----------------------------------------------------------
    def edge_goals(self) -> list[Goal]:
        """Goals offset outward from the midpoint of each object edge.

        A goal is kept only if it is inside the workspace and off every object.
        """
        off = self.config.goal_offset_m
        margin = self.config.success_radius_m
        goals = []
        for obj in self.objects:
            hx, hy = obj.half_extents
            for gtype, (dx, dy) in EDGE_TYPES.items():
                gx = obj.x + dx * (hx + off)
                gy = obj.y + dy * (hy + off)
                if self.in_bounds(gx, gy, margin) and not self.in_collision(gx, gy):
                    goals.append(Goal(gx, gy, gtype, obj.key))
        return goals

    def robot_relative_goals(self, start: tuple[float, float]) -> list[Goal]:
        """``behind X`` is the edge goal of X facing away from the robot; ``in_front_of`` the one facing it."""
        out = []
        by_obj: dict[str, list[Goal]] = {}
        for g in self.edge_goals():
            by_obj.setdefault(g.object or "", []).append(g)
        for obj in self.objects:
            cands = by_obj.get(obj.key, [])
            if not cands:
                continue
            vx, vy = obj.x - start[0], obj.y - start[1]
            norm = math.hypot(vx, vy) or 1.0
            vx, vy = vx / norm, vy / norm

            def facing(g: Goal, vx: float = vx, vy: float = vy) -> float:
                dx, dy = EDGE_TYPES[g.type]
                return dx * vx + dy * vy

            far = max(cands, key=facing)
            near = min(cands, key=facing)
            if facing(far) > 0.5:
                out.append(Goal(far.x, far.y, "behind", obj.key))
            if facing(near) < -0.5:
                out.append(Goal(near.x, near.y, "in_front_of", obj.key))
        return out

    def directional_goals(self, start: tuple[float, float]) -> list[Goal]:
        """Fixed displacements from the robot (``go_up`` moves +y), kept if free and in bounds."""
        step = self.config.directional_step_m
        out = []
        for gtype, (dx, dy) in DIRECTIONAL_TYPES.items():
            gx, gy = start[0] + dx * step, start[1] + dy * step
            if not self.in_bounds(gx, gy, self.config.success_radius_m):
                continue
            # the straight segment must be free so the goal is reachable directly
            ts = np.linspace(0, 1, 25)
            if self.in_collision(start[0] + ts * dx * step, start[1] + ts * dy * step).any():
                continue
            out.append(Goal(gx, gy, gtype, None))
        return out

    def goals_for_start(self, start: tuple[float, float]) -> list[Goal]:
        return self.edge_goals() + self.robot_relative_goals(start) + self.directional_goals(start)

    # ---- serialisation --------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "seed": self.seed,
            "objects": [{"key": o.key, "x": o.x, "y": o.y, "yaw_deg": o.yaw_deg} for o in self.objects],
            "starts": [list(s) for s in self.starts],
            "size_m": self.config.size_m,
        }

    @classmethod
    def from_dict(cls, d: dict, config: WorldConfig | None = None) -> Scene:
        cfg = config or WorldConfig(size_m=float(d.get("size_m", 0.5)))
        objs = [PlacedObject(str(o["key"]), float(o["x"]), float(o["y"]), int(o["yaw_deg"])) for o in d["objects"]]
        for o in objs:
            if o.key not in OBJECTS:
                raise ValueError(f"unknown object key {o.key!r}")
        starts = [(float(s[0]), float(s[1])) for s in d["starts"]]
        return cls(seed=int(d["seed"]), objects=objs, starts=starts, config=cfg)


def generate_scene(seed: int, config: WorldConfig | None = None, max_tries: int = 10_000) -> Scene:
    """Draw a scene: distinct objects, uniform positions, one of four yaws, no overlap.

    Positions are uniform over the workspace with each footprint kept fully
    inside it; starts are uniform over free space, away from the walls by the
    success radius.
    """
    cfg = config or WorldConfig()
    rng = np.random.default_rng(seed)
    keys = rng.choice(OBJECT_KEYS, size=cfg.objects_per_scene, replace=False)
    objects: list[PlacedObject] = []
    for key in keys:
        for _ in range(max_tries):
            yaw = int(rng.choice(ORIENTATIONS_DEG))
            probe = PlacedObject(str(key), 0.0, 0.0, yaw)
            hx, hy = probe.half_extents
            x = float(rng.uniform(hx, cfg.size_m - hx))
            y = float(rng.uniform(hy, cfg.size_m - hy))
            cand = PlacedObject(str(key), x, y, yaw)
            if all(not cand.overlaps(o) for o in objects):
                objects.append(cand)
                break
        else:
            raise RuntimeError(f"could not place {key} in scene {seed}")
    scene = Scene(seed=seed, objects=objects, starts=[], config=cfg)
    margin = cfg.success_radius_m
    pixel = cfg.pixel_m
    while len(scene.starts) < cfg.starts_per_scene:
        x, y = rng.uniform(margin, cfg.size_m - margin, size=2)
        if not scene.in_collision(x, y, margin=2 * pixel).item():
            scene.starts.append((float(x), float(y)))
    return scene
