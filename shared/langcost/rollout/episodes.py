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
from langcost.geometry import footprint_distance, segment_distance
from langcost.perception.objects import objects_seen
from langcost.planner.controller import BatchedController
from langcost.planner.correction import CorrectionState, LanguageCost
from langcost.world.render import Frame, collision_mask
from langcost.world.scene import Scene
from langcost.worlds import make_world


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
    contact_steps: int = 0  # steps the world refused because the robot touched an object
    entered_object: bool = False  # the robot's volume was inside an object (the world's own measure)

    def summary(self) -> dict:
        return {
            **self.spec.meta,
            "success": bool(self.success),
            "steps": int(self.steps),
            "mean_speed": float(self.mean_speed),
            "final_distance": float(self.final_distance),
            "min_object_distance": {k: float(v) for k, v in self.min_object_distance.items()},
            "contact_steps": int(self.contact_steps),
            "entered_object": bool(self.entered_object),
        }


def seen_centres(frame: Frame) -> np.ndarray:
    """(K, 2) xy of the known objects the camera shows, as perception hands them to control."""
    seen = objects_seen(frame.rgb, frame.height, frame.pixel_map.size_m)
    return np.array(list(seen.values()), np.float64).reshape(-1, 2)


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
    sim = make_world(world_kind, [specs[i].scene for i in range(n)], wcfg, franka)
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
        ctl.set_collision(slot, sim.collision(slot), seen_centres(sim.frame(slot)))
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
            contact_steps=int(sim.contacts[slot]),
            entered_object=bool(sim.entered[slot]),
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
            stop = (
                bool(on_step(slot, sp, ctl.corrections[slot], pos, int(t_in[slot]))) if on_step is not None else False
            )
            reached = segment_distance(paths[slot][-2], pos, np.asarray(sp.target)) < radius
            if reached and sp.stop_on_success:
                finish(slot, True)
            elif t_in[slot] >= (sp.budget or budget) or stop:
                finish(slot, bool(reached))
    sim.close()
    return [r for r in results if r is not None]
