"""Episodes corrected by the simulated user: the tasks, the run, and the per-episode rows.

Every planner episode of a split (``hard``: those the recorded planner evaluation failed; ``all``:
solvable and hard) is run again with its xy task goal. A :class:`~langcost.rollout.corrector.Corrector`
watches it; when the robot is stuck it says one templated instruction, a speaker turns it into C and
M from the current camera image and robot position, and the correction goes through Algorithm 1
(:class:`CorrectionState`) from the next step. The budget is the base budget (200 steps) and, after
each correction at step t, at least t + 150 steps.

``--world franka`` runs the same tasks in the pybullet Franka world (the hard set is the 2-D planner's
failures), the model fed the Franka camera's image, the planner the camera's height mask. The arm is
solid against the objects: ``entered_object_rate`` (an arm link inside an object, the world's own measure:
0 by construction) and ``contact_rate`` (episodes in which the world refused a step for touching one) say
how the run went.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from langcost.config import Algorithm1Config, FrankaConfig, PlannerConfig, WorldConfig
from langcost.evaluation.speakers import ORACLE, ModelSpeaker, Speaker, Spoken
from langcost.geometry import path_segment_distances
from langcost.language.templates import Phrasings
from langcost.planner.correction import CorrectionState
from langcost.rollout.corrector import Corrector, CorrectorConfig
from langcost.rollout.episodes import EpisodeResult, EpisodeSpec, run_episodes
from langcost.rollout.routes import Grid
from langcost.world.scene import Scene
from langcost.worlds import arm_fit


@dataclass(frozen=True)
class RunSettings:
    """What every corrections experiment runs under: which seeded episodes, the configs, the world."""

    seed: int = 0
    max_episodes: int = 0  # a seeded subset of this size (0: all)
    world: WorldConfig = field(default_factory=WorldConfig)
    planner: PlannerConfig | None = None
    corrector: CorrectorConfig = field(default_factory=CorrectorConfig)
    progress: bool = True
    world_kind: str = "2d"  # or "franka"


@dataclass
class CorrectionTask:
    """One planner episode to correct: where it starts and the task goal it must reach."""

    index: int
    scene: Scene
    scene_index: int
    start: tuple[float, float]
    goal: tuple[float, float]
    type: str
    object: str | None
    solvable: bool  # the recorded planner evaluation reached the goal
    planner_steps: int


def load_planner_tasks(
    data_dir: str | Path, split: str = "test", suite: str = "hard"
) -> tuple[list[CorrectionTask], dict]:
    """Planner episodes of a split (``hard``: the failures; ``all``: every one) and the split's counts."""
    data_dir = Path(data_dir)
    scenes = [Scene.from_dict(d) for d in json.loads((data_dir / "planner" / "scenes.json").read_text())]
    rows = json.loads((data_dir / "planner" / "episodes.json").read_text())
    rows = [e for e in rows if split == "all" or e["split"] == split]
    counts = {
        "episodes": len(rows),
        "solvable": sum(bool(e["success"]) for e in rows),
        "hard": sum(not e["success"] for e in rows),
    }
    tasks = []
    for e in rows:
        if suite == "hard" and e["success"]:
            continue
        k = e["scene_index"]
        tasks.append(
            CorrectionTask(
                len(tasks),
                scenes[k],
                k,
                tuple(e["start"]),
                tuple(e["goal"]),
                e["type"],
                e["object"],
                bool(e["success"]),
                int(e["steps"]),
            )
        )
    return tasks, counts


def subset(items: list, n: int, seed: int) -> list:
    """A seeded subset of ``n`` items in their original order (all when n is 0 or large)."""
    if not n or len(items) <= n:
        return list(items)
    idx = sorted(np.random.default_rng(seed).choice(len(items), n, replace=False))
    return [items[i] for i in idx]


@dataclass
class CorrectedEpisode:
    """An episode's result with what was said in it and the predictions it got."""

    task: CorrectionTask
    result: EpisodeResult
    user: Corrector
    spoken: list[Spoken] = field(default_factory=list)

    def first_reach(self, radius: float) -> int | None:
        """The first step that passed within ``radius`` of the task goal (None: never).

        A step is the segment from t - 1 to t, as the episode runner judges success: a robot moving
        a centimetre a step can cross the 5 mm circle between two positions.
        """
        traj = self.result.trajectory
        if len(traj) < 2:
            return 0 if len(traj) and np.linalg.norm(traj[0] - np.asarray(self.task.goal)) < radius else None
        hit = np.nonzero(path_segment_distances(traj, np.asarray(self.task.goal)) < radius)[0]
        return int(hit[0]) + 1 if len(hit) else None

    def success_with(self, n_corrections: int, radius: float) -> bool:
        """Success had the user said at most ``n_corrections`` (exact for prefixes of this run)."""
        said = self.user.said
        reach = self.first_reach(radius)
        if reach is None:
            return False
        base = self.user.base_steps
        extra = self.user.cfg.extra_steps
        budget = (
            base if n_corrections == 0 or not said else max(base, said[min(n_corrections, len(said)) - 1].t + extra)
        )
        if len(said) > n_corrections:  # the next correction was needed: success only if it came before it
            return reach <= said[n_corrections].t and reach <= budget
        return reach <= budget

    def distance_at_budget(self) -> float:
        traj = self.result.trajectory
        return float(np.linalg.norm(traj[min(self.user.budget, len(traj) - 1)] - np.asarray(self.task.goal)))


def run_corrections(
    tasks: list[CorrectionTask],
    speaker: Speaker,
    phrasings: Phrasings,
    max_corrections: int,
    seed: int = 0,
    world: WorldConfig | None = None,
    planner: PlannerConfig | None = None,
    algo: Algorithm1Config | None = None,
    corrector: CorrectorConfig | None = None,
    batch: int = 64,
    progress: bool = True,
    desc: str = "corrections",
    world_kind: str = "2d",
    franka: FrankaConfig | None = None,
) -> list[CorrectedEpisode]:
    """Run every task with a corrector allowed ``max_corrections`` (0: the planner alone), in either world."""
    from tqdm import tqdm

    wcfg = world or WorldConfig()
    ccfg = dataclasses.replace(corrector or CorrectorConfig(), max_corrections=max_corrections)
    grids: list[Grid | None] = [None] * len(tasks)
    fit_goal = None
    fit = arm_fit(world_kind, franka, wcfg)  # the user plans the way home, and names goals, where the arm fits
    if fit is not None:
        grids = [Grid.from_blocked(fit.blocked(t.scene), wcfg.size_m) for t in tasks]
        fit_goal = fit.fit_goal
    users = [
        Corrector(
            t.scene, t.goal, phrasings, np.random.default_rng([seed, t.index]), ccfg, wcfg.step_budget, g, fit_goal
        )
        for t, g in zip(tasks, grids, strict=True)
    ]
    spoken: list[list[Spoken]] = [[] for _ in tasks]
    specs = [EpisodeSpec(t.scene, t.start, t.goal, t.goal, meta={"k": k}) for k, t in enumerate(tasks)]

    def hook(slot: int, spec: EpisodeSpec, cs: CorrectionState, pos: np.ndarray, t: int) -> None:
        k = spec.meta["k"]
        utt = users[k].observe(pos, t)
        if utt is None:
            return
        s = speaker(utt.instruction, utt.goal, spec.scene, utt.robot, f"corr-{k}-{len(users[k].said)}")
        if s.cost is not None:
            cs.apply(s.cost)
        spoken[k].append(s)

    bar = tqdm(total=len(specs), desc=desc, unit="ep", disable=not progress)
    results = run_episodes(
        specs,
        wcfg,
        planner,
        algo,
        batch=batch,
        budget=wcfg.step_budget + max_corrections * ccfg.extra_steps,
        progress=bar.update,
        on_step=hook if max_corrections > 0 else None,
        world_kind=world_kind,
        franka=franka,
    )
    bar.close()
    return [CorrectedEpisode(tasks[k], r, users[k], spoken[k]) for k, r in enumerate(results)]


def episode_row(ep: CorrectedEpisode, radius: float, max_corrections: int) -> dict:
    t = ep.task
    row = {
        "task": t.index,
        "scene_index": t.scene_index,
        "type": t.type,
        "object": t.object,
        "solvable": t.solvable,
        "start": list(t.start),
        "goal": list(t.goal),
        "success": ep.success_with(max_corrections, radius),
        "steps": int(ep.result.steps),
        "budget": int(ep.user.budget),
        "final_distance": ep.distance_at_budget(),
        "entered_object": ep.result.entered_object,
        "contact": ep.result.contact_steps > 0,
        "corrections": [
            {**u.to_dict(), "predicted_kind": s.kind} for u, s in zip(ep.user.said, ep.spoken, strict=False)
        ],
    }
    for n in range(1, max_corrections):
        row[f"success_{n}"] = ep.success_with(n, radius)
    return row


def rate(xs: list[bool]) -> float | None:
    return float(np.mean(xs)) if xs else None


def combined_rate(hard_rate: float | None, counts: dict, solvable_rate: float = 1.0) -> float | None:
    """Solvable + Hard from a hard-set rate, weighting by the split's episode counts."""
    if hard_rate is None or not counts["episodes"]:
        return None
    return (solvable_rate * counts["solvable"] + hard_rate * counts["hard"]) / counts["episodes"]


def model_info(speaker: object) -> dict:
    if isinstance(speaker, ModelSpeaker):
        p = speaker.predictor
        return {
            "model": str(p.blob.get("meta", {}).get("encoder_id")),
            "model_ablation": p.cfg.ablation,
            "model_path": p.loaded_from,
        }
    return {"model": ORACLE, "model_ablation": None, "model_path": ""}
