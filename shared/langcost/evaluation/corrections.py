"""Corrections by a simulated user: the paper's Table I, composition in time (Fig. 7), generalisation (Table IV).

Protocol (``single-correction`` / ``two-corrections``): every planner episode
of the chosen split (``hard``: those the recorded planner evaluation failed;
``all``: solvable and hard) is run again with its xy task goal. A
:class:`~langcost.evaluation.corrector.Corrector` watches it; when the robot
is stuck it says one templated instruction, the model predicts C and M from
the current render and robot position, and the correction goes through
Algorithm 1 (:class:`CorrectionState`) from the next step. Success: within the
success radius of the task goal within the episode's budget, which is the
base budget (200 steps) and, after each correction at step t, at least
t + 150 steps. A two-corrections run also gives the single-correction row:
an episode counts for it when it succeeded before the second correction and
within the single-correction budget (its trajectory up to then is exactly
that of a single-correction run).

Solvable + Hard with ``--suite hard`` counts the solvable episodes as the
recorded planner evaluation did (success); ``--suite all`` runs them too.
``planner_rerun`` runs the same episodes once more with no one speaking: the
planner is stochastic, so a few hard episodes succeed on a second try, and
this row says how much of a correction row is that.

``--model oracle`` replaces the model with ground truth: a goal directive's C
and M are the training targets of the A* path from the robot to the
instruction's true goal. It measures the corrector and Algorithm 1 alone.

Composition: on test scenes the user guides the robot around one object with
two directives said one after another (the next once the robot is within
2 cm of the current one's goal) while a constraint (``slower`` or
``stay_away`` from the other object) is active from the start; the task goal
is a third edge of that object. Success: both directives reached in order,
the task goal reached within the budget, and the constraint's effect
measured against the same episode without it (speed at least 20% lower;
closest approach to the object larger).

Generalisation, in the 2-D world: the hard episodes with one correction,
said in (a) templates never used in training, (b) object expressions never
used in training, (c) scenes with a third object added in the background
(off the start, the goal and the shortest path; the 2-D world has only the
four objects, so the "clutter" is one of them). Unseen poses are not run: the
Scene type holds yaws that are multiples of 90 degrees only (see
``UNSEEN_POSES_NOTE``).

``--world franka`` runs every mode in the pybullet Franka world: the same
tasks (the hard set is the 2-D planner's failures; the planner rerun row says
how hard they are for the Franka planner), the model fed the Franka camera's
image, the planner the camera's height mask. The hand is checked against the
table only (as the paper's Franka setup), so it can pass through an object
where the costs let it: ``entered_object_rate`` counts those episodes.
Generalisation adds real clutter from pybullet_data and unseen object poses.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from langcost.config import Algorithm1Config, FrankaConfig, PlannerConfig, WorldConfig, as_dict
from langcost.data.targets import (
    VELOCITY_FASTER,
    VELOCITY_NONE,
    VELOCITY_SLOWER,
    constant_map,
    path_targets,
    stay_away_cost,
)
from langcost.evaluation.corrector import Corrector, CorrectorConfig, Grid, RouteUser, astar, path_to_world, route
from langcost.evaluation.episodes import (
    EpisodeResult,
    EpisodeSpec,
    footprint_distance,
    path_segment_distances,
    run_episodes,
)
from langcost.evaluation.language_eval import SPEED_MARGIN, SceneCamera
from langcost.language.grounding import ground
from langcost.language.templates import Instruction, Phrasings, load_phrasings
from langcost.model.inference import CostPredictor, Prediction
from langcost.planner.correction import KIND_CONSTRAINT, KIND_GOAL, CorrectionState, LanguageCost
from langcost.world.objects import OBJECT_KEYS, ORIENTATIONS_DEG
from langcost.world.render import PixelMap, render_frame
from langcost.world.scene import CONSTRAINT_TYPES, Goal, PlacedObject, Scene

UNSEEN_POSES_NOTE = (
    "not run in the 2-D world: PlacedObject.yaw_deg is an int whose half_extents, contains() and the renderer "
    "(_draw_object's accent lookup, axis-aligned rectangles) assume multiples of 90 degrees; unseen poses need a "
    "rotated footprint in contains()/in_collision, rotated polygons in render_frame and collision_mask, edge goals "
    "along the rotated edge normals, and oriented boxes in World2D (the Franka world has FrankaConfig.unseen_poses)"
)
ORACLE = "oracle"


# ---- episodes ------------------------------------------------------------------------------
@dataclass
class Task:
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


def load_planner_tasks(data_dir: str | Path, split: str = "test", suite: str = "hard") -> tuple[list[Task], dict]:
    """Planner episodes of a split (``hard``: the failures; ``all``: every one) and the split's counts."""
    data_dir = Path(data_dir)
    scenes = [Scene.from_dict(d) for d in json.loads((data_dir / "planner" / "scenes.json").read_text())]
    rows = json.loads((data_dir / "planner" / "episodes.json").read_text())
    rows = [e for e in rows if split == "all" or e["split"] == split]
    counts = {"episodes": len(rows), "solvable": sum(bool(e["success"]) for e in rows),
              "hard": sum(not e["success"] for e in rows)}
    tasks = []
    for e in rows:
        if suite == "hard" and e["success"]:
            continue
        k = e["scene_index"]
        tasks.append(Task(len(tasks), scenes[k], k, tuple(e["start"]), tuple(e["goal"]), e["type"], e["object"],
                          bool(e["success"]), int(e["steps"])))
    return tasks, counts


def subset(items: list, n: int, seed: int) -> list:
    """A seeded subset of ``n`` items in their original order (all when n is 0 or large)."""
    if not n or len(items) <= n:
        return list(items)
    idx = sorted(np.random.default_rng(seed).choice(len(items), n, replace=False))
    return [items[i] for i in idx]


# ---- who turns words into costs -------------------------------------------------------------
@dataclass
class Spoken:
    """A correction's language cost with what it came from (for figures); ``cost`` is None when it was refused."""

    cost: LanguageCost | None
    kind: str  # "constraint", "goal" or "refused"
    image: np.ndarray  # the render the model saw
    position: np.ndarray  # C at the model's resolution
    mask: np.ndarray  # M


# (instruction, its true goal or None, scene, robot xy, correction id) -> Spoken
Speaker = Callable[..., Spoken]


class ModelSpeaker:
    """The learned model: text, the current render and the robot position -> C, M (it never sees the true goal).

    The render is the 2-D world's or the Franka world's overhead camera (``use_world``), the same camera the
    episodes run under, so the model sees what perception would hand it.
    """

    def __init__(self, predictor: CostPredictor, world: WorldConfig) -> None:
        self.predictor = predictor
        self.world = world
        self.camera = SceneCamera("2d", world)
        self.name = str(getattr(predictor, "path", "") or "shipped")

    def use_world(self, kind: str, franka: FrankaConfig | None = None) -> None:
        self.camera.close()
        self.camera = SceneCamera(kind, self.world, franka)

    def render(self, scene: Scene) -> np.ndarray:
        return self.camera.rgb(scene)

    def __call__(self, ins: Instruction, goal: tuple[float, float] | None, scene: Scene, robot: tuple[float, float],
                 cid: str) -> Spoken:
        image = self.render(scene)
        intent = self.predictor.read(ins.text)
        if intent is not None and ground(intent, self.camera.objects(scene)) is not None:  # refused, as inference would
            blank = np.zeros((self.predictor.px, self.predictor.px), np.float32)
            return Spoken(None, "refused", image, blank, blank)
        p = self.predictor.predict(ins.text, image[None], np.array([robot]), self.world.size_m, intent=intent)[0]
        if self.predictor.cfg.ablation == "no-mask":  # no mask to read the kind from: use the instruction's
            p = dataclasses.replace(p, kind=KIND_CONSTRAINT if ins.type in CONSTRAINT_TYPES else KIND_GOAL)
        return Spoken(p.language_cost(cid, ins.text, self.world.image_px), p.kind, image, p.position, p.mask)


class OracleSpeaker:
    """Ground-truth maps: the training target of the A* path to the instruction's true goal (an upper bound)."""

    name = ORACLE

    def __init__(self, world: WorldConfig, px: int = 64, cfg: CorrectorConfig | None = None) -> None:
        self.world = world
        self.px = px
        self.cfg = cfg or CorrectorConfig()
        self._grids: dict[int, Grid] = {}

    def use_world(self, kind: str, franka: FrankaConfig | None = None) -> None:
        """Ground truth does not depend on the camera."""

    def __call__(self, ins: Instruction, goal: tuple[float, float] | None, scene: Scene, robot: tuple[float, float],
                 cid: str) -> Spoken:
        pm = PixelMap(self.world.size_m, self.px)
        ones = constant_map(1.0, self.px)
        if ins.type in CONSTRAINT_TYPES:
            vel = {"faster": VELOCITY_FASTER, "slower": VELOCITY_SLOWER}.get(ins.type, VELOCITY_NONE)
            c = stay_away_cost((scene.object(ins.object).x, scene.object(ins.object).y), pm) if ins.type == "stay_away" \
                and ins.object else constant_map(0.0, self.px)
            p = Prediction(position=c, velocity=constant_map(vel, self.px), mask=ones, kind=KIND_CONSTRAINT)
        else:
            if goal is None:
                raise ValueError("the oracle needs the instruction's true goal")
            grid = self._grids.setdefault(id(scene), Grid.of(scene, self.cfg.grid_px))
            c, m = path_targets(route(grid, robot, goal, self.cfg), pm)
            p = Prediction(position=c, velocity=ones, mask=m, kind=KIND_GOAL)
        image = render_frame(scene, px=self.world.image_px).rgb
        return Spoken(p.language_cost(cid, ins.text, self.world.image_px), p.kind, image, p.position, p.mask)


def make_speaker(model: str | None, world: WorldConfig, precision: str = "auto") -> ModelSpeaker | OracleSpeaker:
    """``oracle`` -> ground-truth maps; anything else -> the checkpoint at that path (None: the shipped one)."""
    if model == ORACLE:
        return OracleSpeaker(world)
    return ModelSpeaker(CostPredictor(model, precision=precision), world)


# ---- the corrections run ---------------------------------------------------------------------
@dataclass
class CorrectedEpisode:
    """An episode's result with what was said in it and the predictions it got."""

    task: Task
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
        budget = base if n_corrections == 0 or not said else max(base, said[min(n_corrections, len(said)) - 1].t + extra)
        if len(said) > n_corrections:  # the next correction was needed: success only if it came before it
            return reach <= said[n_corrections].t and reach <= budget
        return reach <= budget

    def distance_at_budget(self) -> float:
        traj = self.result.trajectory
        return float(np.linalg.norm(traj[min(self.user.budget, len(traj) - 1)] - np.asarray(self.task.goal)))


def run_corrections(
    tasks: list[Task],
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
    """Run every task with a corrector allowed ``max_corrections`` (0: the planner alone), in the 2-D or Franka world."""
    from tqdm import tqdm

    wcfg = world or WorldConfig()
    ccfg = dataclasses.replace(corrector or CorrectorConfig(), max_corrections=max_corrections)
    users = [Corrector(t.scene, t.goal, phrasings, np.random.default_rng([seed, t.index]), ccfg, wcfg.step_budget)
             for t in tasks]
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
    results = run_episodes(specs, wcfg, planner, algo, batch=batch, budget=wcfg.step_budget + max_corrections * ccfg.extra_steps,
                           progress=bar.update, on_step=hook if max_corrections > 0 else None, world_kind=world_kind,
                           franka=franka)
    bar.close()
    return [CorrectedEpisode(tasks[k], r, users[k], spoken[k]) for k, r in enumerate(results)]


def episode_row(ep: CorrectedEpisode, radius: float, max_corrections: int) -> dict:
    t = ep.task
    row = {
        "task": t.index, "scene_index": t.scene_index, "type": t.type, "object": t.object, "solvable": t.solvable,
        "start": list(t.start), "goal": list(t.goal),
        "success": ep.success_with(max_corrections, radius),
        "steps": int(ep.result.steps), "budget": int(ep.user.budget),
        "final_distance": ep.distance_at_budget(),
        "entered_object": bool(min(ep.result.min_object_distance.values(), default=1.0) <= 0.0),
        "corrections": [{**u.to_dict(), "predicted_kind": s.kind} for u, s in zip(ep.user.said, ep.spoken, strict=False)],
    }
    for n in range(1, max_corrections):
        row[f"success_{n}"] = ep.success_with(n, radius)
    return row


def _rate(xs: list[bool]) -> float | None:
    return float(np.mean(xs)) if xs else None


def _combined(hard_rate: float | None, counts: dict, solvable_rate: float = 1.0) -> float | None:
    """Solvable + Hard from a hard-set rate, weighting by the split's episode counts."""
    if hard_rate is None or not counts["episodes"]:
        return None
    return (solvable_rate * counts["solvable"] + hard_rate * counts["hard"]) / counts["episodes"]


def table1_rows(eps: list[CorrectedEpisode], counts: dict, suite: str, max_corrections: int, radius: float,
                rerun: list[CorrectedEpisode] | None = None) -> dict:
    """Table I rows measured by this run, keyed planner / planner_rerun / single_correction / two_corrections."""
    hard = [e for e in eps if not e.task.solvable]
    solv = [e for e in eps if e.task.solvable]
    table: dict[str, dict] = {"planner": {"hard": 0.0 if counts["hard"] else None,
                                          "solvable_plus_hard": counts["solvable"] / max(counts["episodes"], 1),
                                          "source": "recorded planner evaluation"}}
    if rerun is not None:
        rh = _rate([e.success_with(0, radius) for e in rerun if not e.task.solvable])
        rs = _rate([e.success_with(0, radius) for e in rerun if e.task.solvable])
        table["planner_rerun"] = {"hard": rh, "solvable_plus_hard": _combined(rh, counts, 1.0 if rs is None else rs)}
    names = {1: "single_correction", 2: "two_corrections"}
    for n in range(1, max_corrections + 1):
        h = _rate([e.success_with(n, radius) for e in hard])
        s = _rate([e.success_with(n, radius) for e in solv])
        entry = {"hard": h, "solvable_plus_hard": _combined(h, counts, 1.0 if s is None else s),
                 "solvable_counted_as": "recorded" if suite == "hard" else "measured"}
        if n < max_corrections:
            entry["derived_from"] = f"{max_corrections}-correction run (success before correction {n + 1})"
        table[names.get(n, f"corrections_{n}")] = entry
    return table


def _model_info(speaker: object) -> dict:
    if isinstance(speaker, ModelSpeaker):
        p = speaker.predictor
        return {"model": str(p.blob.get("meta", {}).get("encoder_id")), "model_ablation": p.cfg.ablation,
                "model_path": str(getattr(p, "path", ""))}
    return {"model": ORACLE, "model_ablation": None, "model_path": ""}


def evaluate_corrections(
    speaker: ModelSpeaker | OracleSpeaker,
    data_dir: str | Path,
    max_corrections: int = 1,
    split: str = "test",
    suite: str = "hard",
    phrasings: Phrasings | None = None,
    seed: int = 0,
    max_episodes: int = 0,
    world: WorldConfig | None = None,
    planner: PlannerConfig | None = None,
    corrector: CorrectorConfig | None = None,
    rerun_planner: bool = True,
    progress: bool = True,
    keep: list | None = None,
    world_kind: str = "2d",
) -> dict:
    """Table I's correction rows (see the module docstring); ``keep`` receives the CorrectedEpisodes."""
    t0 = time.time()
    wcfg = world or WorldConfig()
    ccfg = corrector or CorrectorConfig()
    phr = phrasings or load_phrasings()
    tasks, counts = load_planner_tasks(data_dir, split, suite)
    tasks = subset(tasks, max_episodes, seed)
    for i, t in enumerate(tasks):
        t.index = i
    speaker.use_world(world_kind)
    eps = run_corrections(tasks, speaker, phr, max_corrections, seed, wcfg, planner, corrector=ccfg, progress=progress,
                          desc=f"{max_corrections}-correction ({suite})", world_kind=world_kind)
    rerun = run_corrections(tasks, speaker, phr, 0, seed, wcfg, planner, corrector=ccfg, progress=progress,
                            desc="planner rerun", world_kind=world_kind) if rerun_planner else None
    radius = wcfg.success_radius_m
    rows = [episode_row(e, radius, max_corrections) for e in eps]
    said = Counter(len(e.user.said) for e in eps)
    first_types = Counter(e.user.said[0].instruction.type for e in eps if e.user.said)
    by_first_type = {
        typ: {"episodes": n, "success_rate": _rate([r["success"] for r in rows if r["corrections"] and r["corrections"][0]["type"] == typ])}
        for typ, n in sorted(first_types.items())
    }
    if keep is not None:
        keep.extend(eps)
    return {
        "mode": {1: "single-correction", 2: "two-corrections"}.get(max_corrections, f"{max_corrections}-corrections"),
        "world": world_kind, "suite": suite, "split": split, "seed": seed, "data": str(data_dir), "phrasings": phr.name,
        **_model_info(speaker),
        "budget": {"base_steps": wcfg.step_budget, "extra_steps_per_correction": ccfg.extra_steps,
                   "rule": "budget = max(base, t_last_correction + extra)", "max_corrections": max_corrections},
        "success_radius_m": radius,
        "corrector": as_dict(ccfg) | {"max_corrections": max_corrections},
        "split_counts": counts,
        "episodes": len(rows),
        "success_rate": _rate([r["success"] for r in rows]) or 0.0,
        "table1": table1_rows(eps, counts, suite, max_corrections, radius, rerun),
        "corrections_said": {str(k): v for k, v in sorted(said.items())},
        "uncorrected_successes": sum(r["success"] and not r["corrections"] for r in rows),
        "entered_object_rate": _rate([r["entered_object"] for r in rows]),
        "by_first_correction_type": by_first_type,
        "final_distances": [r["final_distance"] for r in rows],
        "seconds": time.time() - t0,
        "rows": rows,
    }


def goal_as_language_row(hard: dict, solvable: dict, data_dir: str | Path, split: str = "test") -> dict:
    """Table I's Goal-as-Language row from the hard and solvable goal-as-language results.

    Hard: the hard-suite success rate. Solvable + Hard: the solvable goal demos'
    rate (constraint types left out) and the hard rate, weighted by how many
    demos and hard episodes the split holds, so subsets give unbiased numbers.
    """
    from langcost.world.scene import GOAL_TYPES

    goal_rows = [r for r in solvable.get("rows", []) if r["type"] in GOAL_TYPES]
    _, counts = load_planner_tasks(data_dir, split, "hard")
    h = hard["success_rate"] if hard["episodes"] else None
    s = _rate([r["success"] for r in goal_rows])
    n_solv = sum(1 for r in json.loads((Path(data_dir) / "samples.json").read_text())
                 if (split == "all" or r["split"] == split) and r["source"] == "demo")
    comb = None
    if h is not None and s is not None:
        comb = (s * n_solv + h * counts["hard"]) / max(n_solv + counts["hard"], 1)
    elif s is not None:
        comb = s
    return {"hard": h, "solvable_plus_hard": comb, "solvable": s,
            "episodes": {"hard": hard["episodes"], "solvable": len(goal_rows)},
            "weights": {"solvable_demos": n_solv, "hard": counts["hard"]}}


# ---- composition in time --------------------------------------------------------------------
@dataclass
class RouteTask:
    index: int
    scene: Scene
    scene_index: int
    start: tuple[float, float]
    directives: list[Goal]
    goal: Goal  # the task goal (xy reaches the planner)
    constraint: str  # "slower" or "stay_away"
    avoid: str | None  # the object to stay away from


def route_tasks(data_dir: str | Path, split: str = "test", seed: int = 0, max_episodes: int = 0) -> list[RouteTask]:
    """Around-an-object routes on the split's scenes: two directives then the task goal, all edges of one object."""
    data_dir = Path(data_dir)
    scenes = [Scene.from_dict(d) for d in json.loads((data_dir / "planner" / "scenes.json").read_text())]
    split_of = {int(k): v for k, v in json.loads((data_dir / "planner" / "split.json").read_text()).items()}
    rng = np.random.default_rng(seed + 11)
    out: list[RouteTask] = []
    for k, sc in enumerate(scenes):
        if split != "all" and split_of.get(k) != split:
            continue
        for st in sc.starts:
            obj = sc.objects[int(rng.integers(len(sc.objects)))]
            edges = [g for g in sc.edge_goals() if g.object == obj.key]
            if len(edges) < 3:
                continue
            goal = edges[int(rng.integers(len(edges)))]
            rest = [g for g in edges if g is not goal]
            pair = [rest[i] for i in rng.choice(len(rest), 2, replace=False)]

            def length(a: Goal, b: Goal, goal: Goal = goal, st: tuple[float, float] = st) -> float:
                return math.dist(st, (a.x, a.y)) + math.dist((a.x, a.y), (b.x, b.y)) + math.dist((b.x, b.y), (goal.x, goal.y))

            a, b = pair if length(pair[0], pair[1]) <= length(pair[1], pair[0]) else pair[::-1]
            others = [o.key for o in sc.objects if o.key != obj.key]
            constraint = "stay_away" if (len(out) % 2 and others) else "slower"
            out.append(RouteTask(len(out), sc, k, st, [a, b], goal, constraint, others[0] if constraint == "stay_away" else None))
    out = subset(out, max_episodes, seed)
    for i, t in enumerate(out):
        t.index = i
    return out


def evaluate_composition(
    speaker: ModelSpeaker | OracleSpeaker,
    data_dir: str | Path,
    split: str = "test",
    phrasings: Phrasings | None = None,
    seed: int = 0,
    max_episodes: int = 0,
    world: WorldConfig | None = None,
    planner: PlannerConfig | None = None,
    corrector: CorrectorConfig | None = None,
    progress: bool = True,
    keep: list | None = None,
    world_kind: str = "2d",
) -> dict:
    """Two directives in sequence with a constraint active throughout, paired with the same run without it."""
    from tqdm import tqdm

    t0 = time.time()
    wcfg = world or WorldConfig()
    ccfg = corrector or CorrectorConfig()
    phr = phrasings or load_phrasings()
    tasks = route_tasks(data_dir, split, seed, max_episodes)
    budget = wcfg.step_budget + ccfg.extra_steps * 2
    speaker.use_world(world_kind)
    specs: list[EpisodeSpec] = []
    users: dict[tuple[int, bool], RouteUser] = {}
    constraint_text: dict[int, str] = {}
    for t in tasks:
        rng = np.random.default_rng([seed, t.index, 1])
        ins = phr.make(t.constraint, t.avoid, rng)
        constraint_text[t.index] = ins.text
        c = speaker(ins, None, t.scene, t.start, f"constraint-{t.index}")
        for with_c in (True, False):
            # the same seed for both runs: the directives are said in the same words
            users[(t.index, with_c)] = RouteUser(t.directives, phr, np.random.default_rng([seed, t.index, 2]), ccfg)
            specs.append(EpisodeSpec(t.scene, t.start, (t.goal.x, t.goal.y), (t.goal.x, t.goal.y), [c.cost] if with_c and c.cost is not None else [],
                                     meta={"k": t.index, "with": with_c, "constraint_kind": c.kind}))

    def hook(slot: int, spec: EpisodeSpec, cs: CorrectionState, pos: np.ndarray, t: int) -> None:
        key = (spec.meta["k"], spec.meta["with"])
        utt = users[key].observe(pos, t)
        if utt is not None:
            s = speaker(utt.instruction, utt.goal, spec.scene, utt.robot, f"dir-{key[0]}-{int(key[1])}-{len(users[key].said)}")
            if s.cost is not None:
                cs.apply(s.cost)

    bar = tqdm(total=len(specs), desc="composition", unit="ep", disable=not progress)
    results = run_episodes(specs, wcfg, planner, batch=64, budget=budget, progress=bar.update, on_step=hook,
                           world_kind=world_kind)
    bar.close()
    by: dict[int, dict[bool, EpisodeResult]] = {}
    for r in results:
        by.setdefault(r.spec.meta["k"], {})[r.spec.meta["with"]] = r
    rows = []
    for t in tasks:
        r, base = by[t.index][True], by[t.index][False]
        user = users[(t.index, True)]
        sequence = user.in_order and r.success and all(x is not None and x < r.steps for x in user.reached)
        base_user = users[(t.index, False)]
        base_sequence = base_user.in_order and base.success and all(x is not None and x < base.steps for x in base_user.reached)
        if t.constraint == "slower":
            ratio = r.mean_speed / max(base.mean_speed, 1e-9)
            effect, measure = ratio <= 1 - SPEED_MARGIN, {"speed_ratio": ratio}
        else:
            assert t.avoid is not None
            grow = r.min_object_distance[t.avoid] - base.min_object_distance[t.avoid]
            effect, measure = grow > 0, {"approach_growth_m": grow}
        if keep is not None:
            keep.append((t, r, user))
        rows.append({
            "task": t.index, "scene_index": t.scene_index, "start": list(t.start),
            "directives": [{"type": g.type, "object": g.object, "goal": [g.x, g.y]} for g in t.directives],
            "said": [u.to_dict() for u in user.said], "reached": user.reached,
            "goal": {"type": t.goal.type, "object": t.goal.object, "xy": [t.goal.x, t.goal.y]},
            "constraint": t.constraint, "constraint_text": constraint_text[t.index], "avoid": t.avoid,
            "constraint_predicted_kind": r.spec.meta["constraint_kind"],
            "goal_reached": bool(r.success), "sequence_success": bool(sequence), "constraint_effect": bool(effect),
            "success": bool(sequence and effect), "steps": r.steps, **measure,
            "sequence_success_without_constraint": bool(base_sequence),
        })
    n_dir = max((len(t.directives) for t in tasks), default=0)
    return {
        "mode": "composition", "world": world_kind, "split": split, "seed": seed, "data": str(data_dir), "phrasings": phr.name,
        **_model_info(speaker),
        "budget": {"steps": budget, "rule": "base + extra_steps per directive"},
        "definition": "success = every directive reached (within waypoint_radius_m) in order, then the task goal within "
                      "the success radius in the budget, and the constraint measurably on (slower: mean speed <= "
                      f"{1 - SPEED_MARGIN:.1f} x the run without it; stay_away: closest approach to the object grows)",
        "waypoint_radius_m": ccfg.waypoint_radius_m,
        "episodes": len(rows),
        "success_rate": _rate([r["success"] for r in rows]) or 0.0,
        "sequence_success_rate": _rate([r["sequence_success"] for r in rows]),
        "constraint_effect_rate": _rate([r["constraint_effect"] for r in rows]),
        "sequence_success_rate_without_constraint": _rate([r["sequence_success_without_constraint"] for r in rows]),
        "goal_reached_rate": _rate([r["goal_reached"] for r in rows]),
        "directive_reached_rate": [_rate([r["reached"][i] is not None for r in rows]) for i in range(n_dir)],
        "by_constraint": {c: {"episodes": sum(r["constraint"] == c for r in rows),
                              "success_rate": _rate([r["success"] for r in rows if r["constraint"] == c]),
                              "sequence_success_rate": _rate([r["sequence_success"] for r in rows if r["constraint"] == c]),
                              "constraint_effect_rate": _rate([r["constraint_effect"] for r in rows if r["constraint"] == c])}
                          for c in ("slower", "stay_away")},
        "seconds": time.time() - t0,
        "rows": rows,
    }


# ---- generalisation ------------------------------------------------------------------------
def mixed_phrasings(templates: Phrasings, objects: Phrasings, name: str) -> Phrasings:
    """One file's templates with another's object expressions."""
    return Phrasings(templates=templates.templates, objects=objects.objects, name=name)


def add_background_object(scene: Scene, keep_clear: list[np.ndarray], rng: np.random.Generator, clear_m: float = 0.03,
                          tries: int = 400) -> Scene | None:
    """The scene with one more (unused) object placed off ``keep_clear`` points by ``clear_m``, or None."""
    spare = [k for k in OBJECT_KEYS if k not in {o.key for o in scene.objects}]
    if not spare:
        return None
    pts = np.concatenate([np.atleast_2d(p) for p in keep_clear])
    size = scene.config.size_m
    for _ in range(tries):
        probe = PlacedObject(str(rng.choice(spare)), 0.0, 0.0, int(rng.choice(ORIENTATIONS_DEG)))
        hx, hy = probe.half_extents
        cand = PlacedObject(probe.key, float(rng.uniform(hx, size - hx)), float(rng.uniform(hy, size - hy)), probe.yaw_deg)
        grown = Scene(scene.seed, [cand], [], scene.config)
        if any(abs(cand.x - o.x) < hx + o.half_extents[0] + 0.01 and abs(cand.y - o.y) < hy + o.half_extents[1] + 0.01
               for o in scene.objects):
            continue
        if min(footprint_distance(grown, pts).values()) < clear_m:
            continue
        return Scene(scene.seed, [*scene.objects, cand], list(scene.starts), scene.config)
    return None


def cluttered_tasks(tasks: list[Task], seed: int, cfg: CorrectorConfig | None = None) -> tuple[list[Task], int]:
    """The tasks in scenes with a background object added (off start, goal and the A* path); skipped count."""
    cfg = cfg or CorrectorConfig()
    rng = np.random.default_rng(seed + 23)
    out, skipped = [], 0
    for t in tasks:
        grid = Grid.of(t.scene, cfg.grid_px)
        cells = astar(grid, grid.cell(t.start), grid.cell(t.goal))
        path = path_to_world(grid, cells) if cells else np.array([t.start, t.goal])
        sc = add_background_object(t.scene, [np.array(t.start), np.array(t.goal), path], rng)
        if sc is None:
            skipped += 1
            continue
        out.append(dataclasses.replace(t, scene=sc, index=len(out)))
    return out, skipped


def _ring(radius_m: float, n: int = 16) -> np.ndarray:
    """(n, 2) offsets on a circle: a point and its ring probe "within radius of" against a footprint test."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return radius_m * np.stack([np.cos(a), np.sin(a)], axis=1)


def _clear_of(points: list[tuple[float, float]], fcfg: FrankaConfig, scene: Scene, margin_m: float) -> bool:
    """No point within ``margin_m`` of what the Franka scene adds: a turned object's footprint or a clutter item's disc.

    Objects standing as in the 2-D scene are not checked: the task was valid there.
    """
    from langcost.franka.assets import CLUTTER_ITEMS, clutter_positions, object_poses

    poses = object_poses(scene, fcfg)
    turned = [pose for pose, obj in zip(poses, scene.objects, strict=True) if pose.yaw_deg != obj.yaw_deg]
    ring = _ring(margin_m)
    for pt in points:
        probe = np.vstack([pt, np.asarray(pt) + ring])
        if any(pose.contains(probe).any() for pose in turned):
            return False
        if any(math.dist(pt, (x, y)) < CLUTTER_ITEMS[i].radius_m + margin_m for i, x, y in clutter_positions(scene, fcfg, poses)):
            return False
    return True


def turned_goal(goal: tuple[float, float], fcfg: FrankaConfig, scene: Scene, clearance_m: float) -> tuple[float, float] | None:
    """The task goal kept beside its object when an unseen pose turns that object over it.

    An edge goal sits 4.9 mm off its object; turned, the object may cover it. The goal then moves away from
    the object's centre, along the line through the old goal, until it is ``clearance_m`` clear of the turned
    footprint: the same side of the same object. None if that leaves the workspace or hits another object.
    """
    from langcost.franka.assets import object_poses

    poses = object_poses(scene, fcfg)
    ring = _ring(clearance_m)

    def covered(pt: np.ndarray) -> list:
        probe = np.vstack([pt, pt + ring])
        return [pose for pose in poses if pose.contains(probe).any()]

    g = np.asarray(goal, np.float64)
    hit = covered(g)
    if not hit:
        return goal
    centre = np.array([hit[0].x, hit[0].y])
    d = (g - centre) / max(float(np.linalg.norm(g - centre)), 1e-9)
    size = scene.config.size_m
    for step in np.arange(1, 121) * 1e-3:
        pt = g + step * d
        if not (0 <= pt[0] <= size and 0 <= pt[1] <= size):
            return None
        if not covered(pt):
            return (float(pt[0]), float(pt[1]))
    return None


def franka_variant_tasks(tasks: list[Task], fcfg: FrankaConfig, margin_m: float = 0.01) -> tuple[list[Task], int]:
    """The tasks as the Franka scene places clutter and turned objects, with the skipped count.

    Clutter goes into free space away from the objects only, and an unseen pose turns an object about its
    centre, so either may cover a start or a goal that was free in the 2-D scene. A covered start, or a goal
    under clutter, makes the task unsolvable and it is left out; a goal a turned object covers moves to the
    same side of the turned object (:func:`turned_goal`).
    """
    out: list[Task] = []
    for t in tasks:
        if not _clear_of([t.start], fcfg, t.scene, margin_m):
            continue
        goal = turned_goal(t.goal, fcfg, t.scene, clearance_m=0.005) if fcfg.unseen_poses else t.goal
        if goal is None or not _clear_of([goal], fcfg, t.scene, 0.004):
            continue
        out.append(dataclasses.replace(t, goal=goal, index=len(out)))
    return out, len(tasks) - len(out)


def evaluate_generalisation(
    speaker: ModelSpeaker | OracleSpeaker,
    data_dir: str | Path,
    split: str = "test",
    seed: int = 0,
    max_episodes: int = 0,
    world: WorldConfig | None = None,
    planner: PlannerConfig | None = None,
    corrector: CorrectorConfig | None = None,
    progress: bool = True,
    world_kind: str = "2d",
) -> dict:
    """Table IV's rows, each the single-correction protocol on the split's hard episodes.

    In 2-D: training language, new templates, new object expressions and a fourth-object background. In the
    Franka world the same language rows, and clutter from pybullet_data (mug, blocks, tray, ...) and unseen
    object poses (yaws off the four of training), which the Franka scene builder draws from the scene seed.
    """
    t0 = time.time()
    wcfg = world or WorldConfig()
    default, unseen = load_phrasings("default"), load_phrasings("unseen")
    tasks, counts = load_planner_tasks(data_dir, split, "hard")
    tasks = subset(tasks, max_episodes, seed)
    for i, t in enumerate(tasks):
        t.index = i
    variants = {
        "reference": (tasks, default, "training templates and expressions"),
        "new_language": (tasks, mixed_phrasings(unseen, default, "unseen-templates"), "templates never used in training"),
        "unseen_references": (tasks, mixed_phrasings(default, unseen, "unseen-expressions"),
                              "object expressions never used in training"),
    }
    franka_of: dict[str, FrankaConfig | None] = {name: None for name in variants}
    if world_kind == "2d":
        clutter, skipped = cluttered_tasks(tasks, seed, corrector)
        variants["clutter"] = (clutter, default, f"a third object in the background ({skipped} episodes skipped: no room)")
    else:
        for name, fcfg, what in (("clutter", FrankaConfig(clutter=True), "pybullet_data clutter (mug, blocks, tray, ...) on the table"),
                                 ("unseen_poses", FrankaConfig(unseen_poses=True), "object yaws off the four training ones")):
            ts, skipped = franka_variant_tasks(tasks, fcfg)
            variants[name] = (ts, default, f"{what} ({skipped} episodes skipped: start or goal covered)")
            franka_of[name] = fcfg
    out: dict[str, dict] = {}
    for name, (ts, phr, what) in variants.items():
        t1 = time.time()
        speaker.use_world(world_kind, franka_of.get(name))
        eps = run_corrections(ts, speaker, phr, 1, seed, wcfg, planner, corrector=corrector, progress=progress, desc=f"gen: {name}",
                              world_kind=world_kind, franka=franka_of.get(name))
        ok = [e.success_with(1, wcfg.success_radius_m) for e in eps]
        out[name] = {"what": what, "phrasings": phr.name, "episodes": len(ok), "successes": int(sum(ok)),
                     "success_rate": _rate(ok), "seconds": time.time() - t1}
    if world_kind == "2d":
        out["unseen_poses"] = {"what": "object yaws off the four training ones", "episodes": 0, "successes": None,
                               "success_rate": None, "note": UNSEEN_POSES_NOTE}
    return {
        "mode": "generalisation", "world": world_kind, "split": split, "seed": seed, "data": str(data_dir), **_model_info(speaker),
        "protocol": "single-correction on the split's hard episodes", "split_counts": counts,
        "episodes": sum(v["episodes"] for v in out.values()),
        "success_rate": out["reference"]["success_rate"] or 0.0,
        "table4": out,
        "seconds": time.time() - t0,
    }


# ---- command line ------------------------------------------------------------------------------
def run_cli(args: argparse.Namespace) -> dict:
    """``langcost eval --mode single-correction|two-corrections|composition|generalisation [--world franka]``."""
    wcfg = WorldConfig()
    speaker = make_speaker(args.model, wcfg, getattr(args, "precision", "auto"))
    phr = load_phrasings(args.phrasings) if args.phrasings else None
    progress = not args.quiet
    common = {"seed": args.seed, "max_episodes": args.max_episodes, "progress": progress, "world_kind": getattr(args, "world", "2d")}
    if args.mode in ("single-correction", "two-corrections"):
        suite = "all" if args.suite == "all" else "hard"
        if args.suite == "solvable":
            suite = "hard"  # the correction tables are over Hard and Solvable + Hard; the default suite means hard
        res = evaluate_corrections(speaker, args.data, 1 if args.mode == "single-correction" else 2, args.split, suite, phr,
                                   **common)
    elif args.mode == "composition":
        res = evaluate_composition(speaker, args.data, args.split, phr, **common)
    elif args.mode == "generalisation":
        res = evaluate_generalisation(speaker, args.data, args.split, **common)
    else:
        raise ValueError(f"--mode {args.mode}: not a corrections mode")
    if not getattr(args, "rows", False):
        res.pop("rows", None)
    return res
