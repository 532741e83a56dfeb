"""The planner evaluation: Euclidean-cost MPPI from every start to every edge goal.

This is where the paper's *hard* set comes from: episodes the planner fails
are stored apart; the scenes are split into train / val / test so that one
object configuration lives in one split only.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from langcost.config import PlannerConfig, WorldConfig
from langcost.geometry import footprint_distance
from langcost.rollout.episodes import EpisodeResult, EpisodeSpec, run_episodes
from langcost.world.scene import Scene, generate_scene
from langcost.worlds import arm_fit

if TYPE_CHECKING:  # the Franka world is imported only when it is used
    from langcost.franka.fit import ArmFit

SPLITS = ("train", "val", "test")


def length_class(steps: int) -> str:
    """The paper's path-length classes: short < 40 steps, medium 40-60, long > 60."""
    if steps < 40:
        return "short"
    return "medium" if steps <= 60 else "long"


def scene_seed(dataset_seed: int, index: int) -> int:
    return dataset_seed * 100_003 + index


def split_of_scenes(
    n: int, seed: int, fractions: tuple[float, float, float] = (0.8, 0.1, 0.1), block: int = 10
) -> dict[int, str]:
    """Scene index -> split: each block of ``block`` consecutive scenes is a seeded permutation cut by ``fractions``.

    Per block, so a scene keeps its split when more scenes are generated: a model trained on a smaller
    dataset of the same seed has seen none of a larger one's test scenes.
    """
    out = {}
    for b0 in range(0, n, block):
        size = min(block, n - b0)
        perm = np.random.default_rng([seed + 7, b0 // block]).permutation(size)
        n_train = int(round(fractions[0] * size))
        n_val = int(round(fractions[1] * size))
        for rank, idx in enumerate(perm):
            out[b0 + int(idx)] = "train" if rank < n_train else ("val" if rank < n_train + n_val else "test")
    return out


def planner_specs(scene: Scene, scene_index: int) -> list[EpisodeSpec]:
    specs = []
    for si, start in enumerate(scene.starts):
        for goal in scene.edge_goals():
            specs.append(
                EpisodeSpec(
                    scene=scene,
                    start=start,
                    target=(goal.x, goal.y),
                    task_goal=(goal.x, goal.y),
                    meta={
                        "scene_index": scene_index,
                        "scene_seed": scene.seed,
                        "start_index": si,
                        "type": goal.type,
                        "object": goal.object,
                        "goal": [goal.x, goal.y],
                        "start": list(start),
                    },
                )
            )
    return specs


@dataclass
class PlannerEvaluation:
    results: list[EpisodeResult]
    scenes: list[Scene]
    split: dict[int, str]
    seconds: float
    world_kind: str = "2d"
    dropped_arm_does_not_fit: int = 0

    def summary(self, seed: int) -> dict:
        res = self.results
        ok = [r for r in res if r.success]
        lengths = {"short": 0, "medium": 0, "long": 0}
        for r in ok:
            lengths[length_class(r.steps)] += 1
        hard = [r for r in res if not r.success]
        by_split = {}
        for sp in SPLITS:
            rs = [r for r in res if self.split[r.spec.meta["scene_index"]] == sp]
            by_split[sp] = {
                "episodes": len(rs),
                "solvable": sum(r.success for r in rs),
                "hard": sum(not r.success for r in rs),
            }
        stalled = [r for r in hard if stalled_behind_object(r)]
        return {
            "mode": "planner",
            "world": self.world_kind,
            "seed": seed,
            "scenes": len(self.scenes),
            "episodes": len(res),
            "success_rate": len(ok) / max(len(res), 1),
            "hard_fraction": len(hard) / max(len(res), 1),
            "hard_episodes": len(hard),
            "hard_stalled_by_object": len(stalled),
            "lengths": lengths,
            "median_steps_success": float(np.median([r.steps for r in ok])) if ok else None,
            "by_split": by_split,
            "entered_object_rate": float(np.mean([r.entered_object for r in res])) if res else 0.0,
            "contact_rate": float(np.mean([r.contact_steps > 0 for r in res])) if res else 0.0,
            "tasks_dropped_arm_does_not_fit": self.dropped_arm_does_not_fit,
            "seconds": self.seconds,
        }


def stalled_behind_object(r: EpisodeResult, window: int = 30, near_m: float = 0.02) -> bool:
    """A genuine local minimum: the robot ended still, next to an object, short of the goal."""
    traj = r.trajectory
    if len(traj) <= window:
        return False
    moved = np.linalg.norm(traj[-1] - traj[-window])
    near = min(footprint_distance(r.spec.scene, traj[-1:]).values())
    return bool(moved < 0.01 and near < near_m)


def evaluate_planner(
    envs: int,
    starts: int,
    seed: int,
    world: WorldConfig | None = None,
    planner: PlannerConfig | None = None,
    batch: int = 64,
    min_hard: int = 50,
    progress: bool = True,
    world_kind: str = "2d",
) -> PlannerEvaluation:
    """Run the protocol on ``envs`` scenes; add scenes until ``min_hard`` hard cases exist.

    ``world_kind="franka"`` runs the Franka planner in the pybullet world on the tasks the arm can do
    (:class:`~langcost.franka.fit.ArmFit`: goals moved out to where the hand fits, starts it does not fit at
    left out), so the hard set is the arm's own.
    """
    from tqdm import tqdm

    fit = arm_fit(world_kind, world=world or WorldConfig(starts_per_scene=starts))

    wcfg = world or WorldConfig(starts_per_scene=starts)
    if wcfg.starts_per_scene != starts:
        wcfg = WorldConfig(**{**wcfg.__dict__, "starts_per_scene": starts})
    t0 = time.time()
    scenes: list[Scene] = []
    results: list[EpisodeResult] = []
    dropped = 0
    n_target = envs
    while True:
        new = [generate_scene(scene_seed(seed, i), wcfg) for i in range(len(scenes), n_target)]
        specs = [sp for k, sc in enumerate(new) for sp in planner_specs(sc, len(scenes) + k)]
        if fit is not None:
            fitted = [arm_fitted(fit, sp) for sp in specs]
            dropped += sum(sp is None for sp in fitted)
            specs = [sp for sp in fitted if sp is not None]
        scenes.extend(new)
        bar = tqdm(total=len(specs), desc=f"planner eval ({len(scenes)} scenes)", unit="ep", disable=not progress)
        results.extend(run_episodes(specs, wcfg, planner, batch=batch, progress=bar.update, world_kind=world_kind))
        bar.close()
        hard = sum(not r.success for r in results)
        if hard >= min_hard or len(scenes) >= 20 * envs:
            break
        n_target = len(scenes) + max(10, envs // 2)
    return PlannerEvaluation(results, scenes, split_of_scenes(len(scenes), seed), time.time() - t0, world_kind, dropped)


def arm_fitted(fit: ArmFit, spec: EpisodeSpec) -> EpisodeSpec | None:
    """The spec with its goal where the Panda's arm fits, or None where the start or the goal cannot be made so."""
    goal = fit.task_goal(spec.scene, spec.start, spec.target, spec.meta["object"])
    if goal is None:
        return None
    return dataclasses.replace(spec, target=goal, task_goal=goal, meta={**spec.meta, "goal": list(goal)})


def save_trajectories(ev: PlannerEvaluation, out_dir: Path) -> None:
    """Every trajectory (npz) with its episode table, the scenes and the split."""
    out_dir.mkdir(parents=True, exist_ok=True)
    arrays = {f"ep{i:05d}": r.trajectory.astype(np.float32) for i, r in enumerate(ev.results)}
    np.savez_compressed(out_dir / "trajectories.npz", **arrays)
    rows = [
        {"episode": i, **r.summary(), "split": ev.split[r.spec.meta["scene_index"]]} for i, r in enumerate(ev.results)
    ]
    (out_dir / "episodes.json").write_text(json.dumps(rows))
    (out_dir / "scenes.json").write_text(json.dumps([s.to_dict() for s in ev.scenes]))
    (out_dir / "split.json").write_text(json.dumps({str(k): v for k, v in ev.split.items()}))
