"""Goal-as-language: the language cost is the planner's only goal (Algorithm 1, first case).

Episodes come from a dataset directory (``langcost datagen``): each solvable
demo of the chosen split (or each hard episode) becomes an instruction for
its goal; no xy goal reaches the planner. Success: within the success radius
of the instruction's true goal within the step budget.

Constraint types keep the xy goal and add the correction as a constraint:
``faster`` / ``slower`` succeed when the goal is still reached and the mean
speed is at least 20% above / below the same episode without the correction;
``stay_away`` when the goal is still reached and the closest approach to the
object grows. A constraint task counts only where it can be measured: its goal
is reached without the correction, and for ``stay_away`` that run passes within
``STAY_AWAY_REACH_M`` of the object (farther off, the push has nothing to move
and the approach changes by planner noise alone); the JSON counts both drops.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from langcost.config import PlannerConfig, WorldConfig
from langcost.evaluation.asking import AskBack, converse, meant, summarise_asking
from langcost.geometry import footprint_distance, footprint_distances
from langcost.instructions import STAY_AWAY_REACH_M, Kind, instruction_type
from langcost.language.grounding import ground
from langcost.language.intent import Intent
from langcost.language.templates import Phrasings, load_phrasings
from langcost.model.inference import CostPredictor, Prediction
from langcost.perception.scene_camera import SceneCamera
from langcost.rollout.episodes import EpisodeResult, EpisodeSpec, run_episodes
from langcost.world.scene import CONSTRAINT_TYPES, Goal, Scene
from langcost.worlds import arm_fit

SPEED_MARGIN = 0.2


@dataclasses.dataclass
class LanguageTask:
    scene: Scene
    start: tuple[float, float]
    type: str
    object: str | None
    goal: tuple[float, float]
    length: str | None
    text: str = ""


def load_tasks(data_dir: Path, split: str, suite: str) -> tuple[list[LanguageTask], list[Scene]]:
    """Tasks of one split: solvable demos, hard planner failures, or both."""
    scenes = [Scene.from_dict(d) for d in json.loads((data_dir / "planner" / "scenes.json").read_text())]
    tasks: list[LanguageTask] = []
    if suite in ("solvable", "all"):
        for r in json.loads((data_dir / "samples.json").read_text()):
            if r["split"] != split and split != "all":
                continue
            sc = scenes[r["scene_index"]]
            st = sc.starts[r["start_index"]]
            if r["source"] == "demo":
                tasks.append(LanguageTask(sc, st, r["type"], r["object"], tuple(r["goal"]), r["length"]))
            elif r["source"] == "cmap":
                tasks.append(LanguageTask(sc, st, r["type"], r["object"], (np.nan, np.nan), None))
            # "stuck" samples start where the planner stalled, not at a start: no goal-as-language task
    if suite in ("hard", "all"):
        for e in json.loads((data_dir / "planner" / "episodes.json").read_text()):
            if e["success"] or (e["split"] != split and split != "all"):
                continue
            sc = scenes[e["scene_index"]]
            tasks.append(LanguageTask(sc, tuple(e["start"]), e["type"], e["object"], tuple(e["goal"]), None))
    return tasks, scenes


def _constraint_goal(scene: Scene, start: tuple[float, float], avoid: str | None) -> Goal | None:
    """An xy goal for a constraint episode.

    For ``stay_away X`` it is the goal of another object whose straight route from the start passes
    closest to X's footprint (a person asks to stay away from what the robot is about to pass; the
    distance to X's centre would favour routes beside a small object over ones grazing a large one);
    otherwise the edge goal farthest from the start.
    """
    goals = scene.edge_goals()
    if not goals:
        return None
    if avoid is not None:
        others = [g for g in goals if g.object != avoid]
        if others:
            obj = scene.object(avoid)
            ts = np.linspace(0, 1, 50)[:, None]

            def route_gap(g: Goal) -> float:
                pts = np.asarray(start) + ts * (np.array([g.x, g.y]) - np.asarray(start))
                return float(footprint_distances(obj, pts).min())

            return min(others, key=route_gap)
    return max(goals, key=lambda g: np.hypot(g.x - start[0], g.y - start[1]))


def route_clearance(
    r: EpisodeResult, key: str, margin_m: float = 0.02, waypoints: Sequence[tuple[float, float]] = ()
) -> float:
    """Closest approach to an object's footprint along the route, leaving out the points within ``margin_m``
    of the start, the goal and any ``waypoints`` the robot was sent to (there the distance is fixed by the
    task, not by the route)."""
    traj = r.trajectory
    fixed = np.array([traj[0], r.spec.target, *waypoints], dtype=float)
    keep = (np.linalg.norm(traj[:, None, :] - fixed[None], axis=2) > margin_m).all(axis=1)
    pts = traj[keep] if keep.any() else traj
    return footprint_distance(r.spec.scene, pts)[key]


def unmeasurable_constraint(task: LanguageTask, base: EpisodeResult) -> str | None:
    """Why a constraint task cannot measure its correction (None: it can), judged on the run without it.

    ``unsolvable``: the planner alone misses the goal. ``out_of_reach``: a stay-away route that keeps farther
    than ``STAY_AWAY_REACH_M`` from the object anyway, where the closest approach moves by planner noise only.
    """
    if not base.success:
        return "unsolvable"
    clearance = instruction_type(task.type).scoring == "clearance" and task.object is not None
    if clearance and route_clearance(base, task.object) > STAY_AWAY_REACH_M:  # type: ignore[arg-type]
        return "out_of_reach"
    return None


def sample_tasks(
    tasks: list[LanguageTask], max_episodes: int, phrasings: Phrasings, rng: np.random.Generator
) -> list[LanguageTask]:
    """A seeded subset (all when ``max_episodes`` is 0), each task given a phrasing drawn from ``rng``."""
    if max_episodes and len(tasks) > max_episodes:
        tasks = [tasks[i] for i in sorted(rng.choice(len(tasks), max_episodes, replace=False))]
    for t in tasks:
        t.text = phrasings.make(t.type, t.object, rng).text
    return tasks


def predict_tasks(
    predictor: CostPredictor,
    tasks: list[LanguageTask],
    camera: SceneCamera,
    wcfg: WorldConfig,
    progress: bool = True,
    ask_back: AskBack | None = None,
) -> tuple[list[Prediction | None], list[str | None]]:
    """One forward pass per distinct text and reading, over every task that uses it and is grounded in its scene.

    Returns the predictions (None where refused) and the refusal reasons (None where applied), as the
    inference service would answer each env. With ``ask_back`` a reading refused only as unsure is asked
    back and the simulated user answers (``asking.converse``); each task's exchange is appended to
    ``ask_back.exchanges`` and ``task.text`` becomes the words that were read last.
    """
    from tqdm import tqdm

    readings: dict[str, Intent | None] = {}

    def read(text: str) -> Intent | None:
        if text not in readings:
            readings[text] = predictor.read(text)
        return readings[text]

    by_reading: dict[tuple[str, Intent | None], list[int]] = defaultdict(list)
    for i, t in enumerate(tasks):
        intent = read(t.text)
        if ask_back is not None:
            ex = converse(t.text, intent, meant(t.type, t.object), read, ask_back.rephraser(t.type, t.object, t.text))
            ask_back.exchanges.append(ex)
            t.text, intent = ex.text, ex.intent
        by_reading[(t.text, intent)].append(i)
    preds: list[Prediction | None] = [None] * len(tasks)
    refused: list[str | None] = [None] * len(tasks)
    for (text, intent), all_idx in tqdm(by_reading.items(), desc="inference", unit="text", disable=not progress):
        idx = []
        for i in all_idx:
            why = ground(intent, camera.objects(tasks[i].scene)) if intent is not None else None
            if why is None:
                idx.append(i)
            else:
                refused[i] = why
        if not idx:
            continue
        ims = [camera.rgb(tasks[i].scene) for i in idx]
        out = predictor.predict(
            text,
            np.stack(ims),
            np.array([tasks[i].start for i in idx]),
            wcfg.size_m,
            intent=intent,
            object_xy=[camera.seen(tasks[i].scene) for i in idx],
        )
        for i, p in zip(idx, out, strict=True):
            if predictor.cfg.ablation == "no-mask":  # no mask to read the kind from: use the instruction's
                p = dataclasses.replace(p, kind=Kind.CONSTRAINT if tasks[i].type in CONSTRAINT_TYPES else Kind.GOAL)
            preds[i] = p
    return preds, refused


def evaluate_goal_as_language(
    predictor: CostPredictor,
    data_dir: str | Path,
    split: str = "test",
    suite: str = "solvable",
    phrasings: Phrasings | None = None,
    seed: int = 0,
    max_episodes: int = 0,
    world: WorldConfig | None = None,
    planner: PlannerConfig | None = None,
    progress: bool = True,
    world_kind: str = "2d",
    ask_back: bool = False,
) -> dict:
    """Run the evaluation; ``world_kind="franka"`` renders and plans in the pybullet Franka world.

    ``ask_back``: a reading refused only as unsure is asked back and the simulated user answers it
    (``evaluation/asking.py``); the JSON adds ``asking`` and per-row ``utterances`` and ``confirmed``.
    """
    from tqdm import tqdm

    t0 = time.time()
    wcfg = world or WorldConfig()
    data_dir = Path(data_dir)
    tasks, _ = load_tasks(data_dir, split, suite)
    rng = np.random.default_rng(seed)
    phr = phrasings or load_phrasings()
    tasks = sample_tasks(tasks, max_episodes, phr, rng)

    dropped_for_arm = 0
    arm = arm_fit(world_kind, world=wcfg)  # starts and goals where the Panda's whole arm fits
    if arm is not None:
        tasks, dropped_for_arm = arm.tasks(tasks)
    camera = SceneCamera(world_kind, wcfg)
    asking = AskBack(phr, np.random.default_rng([seed, 1])) if ask_back else None
    preds, refused = predict_tasks(predictor, tasks, camera, wcfg, progress, asking)

    specs: list[EpisodeSpec] = []
    refused_rows: dict[int, dict] = {}
    for i, (t, p) in enumerate(zip(tasks, preds, strict=True)):
        if t.type in CONSTRAINT_TYPES:
            g = _constraint_goal(t.scene, t.start, t.object if instruction_type(t.type).names_object else None)
            goal = None if g is None else (g.x, g.y)
            if g is not None and arm is not None:
                goal = arm.goal(t.scene, goal, g.object)  # type: ignore[arg-type]
            if goal is None:
                continue
            if p is not None:  # a refused constraint still runs its baseline: the task counts only if it is solvable
                lc = p.language_cost(f"eval-{i}", t.text, wcfg.image_px)
                specs.append(EpisodeSpec(t.scene, t.start, goal, goal, [lc], {"task": i, "with": True}))
            specs.append(EpisodeSpec(t.scene, t.start, goal, goal, [], {"task": i, "with": False}))
        elif p is None:
            refused_rows[i] = {}
        else:
            lc = p.language_cost(f"eval-{i}", t.text, wcfg.image_px)
            specs.append(EpisodeSpec(t.scene, t.start, t.goal, None, [lc], {"task": i, "with": True, "kind": p.kind}))
    bar = tqdm(total=len(specs), desc="goal-as-language", unit="ep", disable=not progress)
    results = run_episodes(specs, wcfg, planner, progress=bar.update, world_kind=world_kind)
    bar.close()
    camera.close()

    paired: dict[int, dict[bool, EpisodeResult]] = defaultdict(dict)
    for r in results:
        paired[r.spec.meta["task"]][r.spec.meta["with"]] = r
    for i in refused_rows:
        paired[i] = {}
    rows = []
    counted: list[int] = []  # the tasks the rows are of
    dropped = {"unsolvable": 0, "out_of_reach": 0}
    for i, pair in sorted(paired.items()):
        t = tasks[i]
        why = unmeasurable_constraint(t, pair[False]) if t.type in CONSTRAINT_TYPES else None
        if why is not None:
            dropped[why] += 1
            continue
        row = {"scene_seed": t.scene.seed, "type": t.type, "object": t.object, "text": t.text, "length": t.length}
        counted.append(i)
        if asking is not None:
            row.update(asking.exchanges[i].as_row())
        if refused[i] is not None:  # a correction wrongly refused is a failed episode
            rows.append({**row, "success": False, "refused": refused[i]})
            continue
        r = pair[True]
        scoring = instruction_type(t.type).scoring
        if scoring in ("speed_up", "slow_down"):
            base = pair[False]
            ratio = r.mean_speed / max(base.mean_speed, 1e-9)
            ok = r.success and (ratio >= 1 + SPEED_MARGIN if scoring == "speed_up" else ratio <= 1 - SPEED_MARGIN)
            extra = {"speed_ratio": ratio}
        elif scoring == "clearance":
            base = pair[False]
            assert t.object is not None
            base_gap = route_clearance(base, t.object)
            grow = route_clearance(r, t.object) - base_gap
            ok = r.success and grow > 0
            extra = {"approach_growth_m": grow, "base_approach_m": base_gap}
        else:
            ok = r.success
            extra = {"predicted_kind": r.spec.meta.get("kind")}
        rows.append(
            {
                **row,
                "success": bool(ok),
                "steps": r.steps,
                "final_distance": r.final_distance,
                "entered_object": r.entered_object,
                "contact": r.contact_steps > 0,
                **extra,
            }
        )
    return {
        "mode": "goal-as-language",
        "world": world_kind,
        "suite": suite,
        "split": split,
        "seed": seed,
        "phrasings": phr.name,
        "model": str(predictor.blob.get("meta", {}).get("encoder_id")),
        "model_ablation": predictor.cfg.ablation,
        "model_path": predictor.loaded_from,
        **summarise(rows),
        "text_reading": predictor.text_reading,
        "refused": sum(1 for r in rows if r.get("refused")),
        "ask_back": ask_back,
        **({"asking": summarise_asking([asking.exchanges[i] for i in counted])} if asking is not None else {}),
        **arm_rates(rows),
        "constraint_tasks_dropped_unsolvable": dropped["unsolvable"],
        "constraint_tasks_dropped_out_of_reach": dropped["out_of_reach"],
        "tasks_dropped_arm_does_not_fit": dropped_for_arm,
        "seconds": time.time() - t0,
        "rows": rows,
    }


def arm_rates(rows: list[dict]) -> dict:
    """Of the episodes that ran: the share with the robot inside an object, and with a step refused at one."""
    ran = [r for r in rows if "contact" in r]
    return {
        "entered_object_rate": float(np.mean([r["entered_object"] for r in ran])) if ran else 0.0,
        "contact_rate": float(np.mean([r["contact"] for r in ran])) if ran else 0.0,
    }


def summarise(rows: list[dict]) -> dict:
    """episodes, success_rate, and by_type with short / medium / long splits."""
    by_type: dict[str, dict] = {}
    for typ in sorted({r["type"] for r in rows}):
        rs = [r for r in rows if r["type"] == typ]
        entry = {"episodes": len(rs), "success_rate": float(np.mean([r["success"] for r in rs]))}
        for length in ("short", "medium", "long"):
            lr = [r for r in rs if r["length"] == length]
            entry[length] = {
                "episodes": len(lr),
                "success_rate": float(np.mean([r["success"] for r in lr])) if lr else None,
            }
        by_type[typ] = entry
    return {
        "episodes": len(rows),
        "success_rate": float(np.mean([r["success"] for r in rows])) if rows else 0.0,
        "by_type": by_type,
    }
