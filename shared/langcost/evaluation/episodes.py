"""Run many episodes through the batched planner, refilling finished slots.

A fixed pool of ``batch`` environments is planned in one MPPI call per step;
when an episode ends its slot takes the next episode at once, so a long
episode never holds up the rest of the batch.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from langcost.config import Algorithm1Config, FrankaConfig, PlannerConfig, WorldConfig
from langcost.planner.controller import BatchedController
from langcost.planner.correction import CorrectionState, LanguageCost
from langcost.world.render import Frame, collision_mask, mask_from_height, render_frame
from langcost.world.scene import PlacedObject, Scene
from langcost.world.sim2d import World2D

WORLDS = ("2d", "franka")


class WorldAdapter:
    """What the runner needs of a world: physics plus the camera's view of one environment.

    In 2-D the collision mask is the scene's exact footprint mask; in the
    Franka world it comes from the overhead camera's height channel, as
    perception would make it.
    """

    def __init__(self, kind: str, scenes: list[Scene], wcfg: WorldConfig, fcfg: FrankaConfig | None = None) -> None:
        if kind not in WORLDS:
            raise ValueError(f"world: {kind!r} is not one of {WORLDS}")
        self.kind = kind
        if kind == "2d":
            self.sim = World2D(scenes, wcfg)
        else:
            from langcost.franka.env import FrankaWorld

            self.sim = FrankaWorld(scenes, wcfg, fcfg or FrankaConfig())

    def frame(self, slot: int) -> Frame:
        if self.kind == "2d":
            return render_frame(self.sim.scenes[slot])
        return self.sim.render(slot)

    def collision(self, slot: int) -> np.ndarray:
        if self.kind == "2d":
            return collision_mask(self.sim.scenes[slot])
        return mask_from_height(self.frame(slot).height)

    def close(self) -> None:
        if hasattr(self.sim, "close"):
            self.sim.close()


@dataclass
class EpisodeSpec:
    """One episode: where the robot starts, what it is told, where success is."""

    scene: Scene
    start: tuple[float, float]
    target: tuple[float, float]  # success: within the success radius of this point
    task_goal: tuple[float, float] | None  # the planner's xy goal (None: language only)
    corrections: list[LanguageCost] = field(default_factory=list)  # applied at t = 0
    meta: dict = field(default_factory=dict)  # identifiers carried into the result
    stop_on_success: bool = True
    budget: int | None = None  # steps this episode may take (None: the run's budget)


@dataclass
class EpisodeResult:
    spec: EpisodeSpec
    success: bool
    steps: int  # steps to success, or the steps run
    trajectory: np.ndarray  # (steps + 1, 2) positions
    mean_speed: float
    min_object_distance: dict[str, float]  # closest approach to each object's footprint (m)
    final_distance: float
    modes: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        return {
            **self.spec.meta,
            "success": bool(self.success),
            "steps": int(self.steps),
            "mean_speed": float(self.mean_speed),
            "final_distance": float(self.final_distance),
            "min_object_distance": {k: float(v) for k, v in self.min_object_distance.items()},
        }


def footprint_distances(obj: PlacedObject, xy: np.ndarray) -> np.ndarray:
    """Distance of each point (M, 2) to one object's footprint, metres (0 inside)."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    hx, hy = obj.half_extents
    dx = np.maximum(np.abs(xy[:, 0] - obj.x) - hx, 0.0)
    dy = np.maximum(np.abs(xy[:, 1] - obj.y) - hy, 0.0)
    return np.hypot(dx, dy)


def footprint_distance(scene: Scene, xy: np.ndarray) -> dict[str, float]:
    """Closest approach of a path (M, 2) to each object's footprint, metres."""
    return {obj.key: float(footprint_distances(obj, xy).min()) for obj in scene.objects}


def segment_distance(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> float:
    """Distance from p to the segment a-b: a robot moving 1 cm a step can pass a 5 mm circle between samples."""
    return float(path_segment_distances(np.stack([a, b]), p)[0])


def path_segment_distances(path: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(M - 1,) distance from p to each step of a path (M, 2): step k runs from point k to point k + 1."""
    a, b = np.asarray(path[:-1], np.float64), np.asarray(path[1:], np.float64)
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", np.asarray(p) - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18), 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * ab - np.asarray(p), axis=1)


StepHook = Callable[[int, EpisodeSpec, CorrectionState, np.ndarray, int], "bool | None"]


def run_episodes(
    specs: Iterable[EpisodeSpec],
    world: WorldConfig | None = None,
    planner: PlannerConfig | None = None,
    algo: Algorithm1Config | None = None,
    batch: int = 64,
    budget: int | None = None,
    progress: Callable[[int], None] | None = None,
    on_step: StepHook | None = None,
    world_kind: str = "2d",
    franka: FrankaConfig | None = None,
) -> list[EpisodeResult]:
    """Run every spec to success or the step budget; results in the order given.

    ``on_step(slot, spec, correction_state, position, t)`` is called after
    every step of every running episode; a simulated user can apply
    corrections through it, and end the episode by returning True. ``world_kind`` picks the 2-D world or the
    pybullet Franka world (same planner, same Algorithm 1); ``franka`` its clutter / pose options.
    """
    wcfg = world or WorldConfig()
    pcfg = planner or PlannerConfig()
    specs = list(specs)
    if not specs:
        return []
    budget = budget or wcfg.step_budget
    n = min(batch, len(specs))
    radius = wcfg.success_radius_m
    adapter = WorldAdapter(world_kind, [specs[i].scene for i in range(n)], wcfg, franka)
    sim = adapter.sim
    coll = np.stack([collision_mask(specs[i].scene) for i in range(n)])
    ctl = BatchedController(coll, pcfg, wcfg, algo)
    slot_spec: list[int | None] = [None] * n
    paths: list[list[np.ndarray]] = [[] for _ in range(n)]
    modes: list[list[str]] = [[] for _ in range(n)]
    t_in: np.ndarray = np.zeros(n, int)
    results: list[EpisodeResult | None] = [None] * len(specs)
    next_spec = 0

    def load(slot: int) -> None:
        nonlocal next_spec
        if next_spec >= len(specs):
            slot_spec[slot] = None
            return
        i = next_spec
        next_spec += 1
        sp = specs[i]
        slot_spec[slot] = i
        sim.set_scene(slot, sp.scene)
        sim.set_positions(np.array([sp.start]), np.array([slot]))
        ctl.set_collision(slot, adapter.collision(slot))
        ctl.corrections[slot] = CorrectionState(cfg=ctl.algo, task_goal=sp.task_goal)
        for lc in sp.corrections:
            ctl.apply(slot, lc)
        ctl.reset_plan([slot])
        paths[slot] = [np.array(sp.start, np.float64)]
        modes[slot] = []
        t_in[slot] = 0

    def finish(slot: int, success: bool) -> None:
        i = slot_spec[slot]
        assert i is not None
        sp = specs[i]
        traj = np.stack(paths[slot])
        steps = len(traj) - 1
        speed = np.linalg.norm(np.diff(traj, axis=0), axis=1) / wcfg.dt if steps else np.zeros(1)
        results[i] = EpisodeResult(
            spec=sp,
            success=success,
            steps=steps,
            trajectory=traj,
            mean_speed=float(speed.mean()),
            min_object_distance=footprint_distance(sp.scene, traj),
            final_distance=float(np.linalg.norm(traj[-1] - np.asarray(sp.target))),
            modes=modes[slot],
        )
        if progress:
            progress(1)
        load(slot)

    for slot in range(n):
        load(slot)
    while any(s is not None for s in slot_spec):
        out = ctl.step(sim.states)
        active = np.array([s is not None for s in slot_spec])
        sim.step(np.where(active[:, None], out.actions, 0.0))
        for slot in range(n):
            i = slot_spec[slot]
            if i is None:
                continue
            sp = specs[i]
            pos = sim.states[slot, :2].copy()
            paths[slot].append(pos)
            modes[slot].append(ctl.corrections[slot].mode)
            t_in[slot] += 1
            stop = bool(on_step(slot, sp, ctl.corrections[slot], pos, int(t_in[slot]))) if on_step is not None else False
            reached = segment_distance(paths[slot][-2], pos, np.asarray(sp.target)) < radius
            if reached and sp.stop_on_success:
                finish(slot, True)
            elif t_in[slot] >= (sp.budget or budget) or stop:
                finish(slot, bool(reached))
    adapter.close()
    return [r for r in results if r is not None]
