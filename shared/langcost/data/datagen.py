"""``langcost datagen``: D_demos and D_cmap, as the paper's Experimental Protocol.

1. The planner evaluation runs from every start to every edge goal; its
   successful trajectories are demos for their goal's instruction (and for
   ``behind`` / ``in_front_of`` where the goal is that side of the object as
   seen from the start). Failures are the hard set.
2. The planner also runs to the robot-relative displacement goals
   (``go_up`` ...), whose successes become demos too.
3. Where the planner stalled (the last position of every failed episode),
   the robot is where a person would speak: from there, ``stuck_demos``
   goal directives each become a demo whose path is the clearance-weighted
   A* route to the instruction's goal (the first the simulated corrector's
   choice, the others drawn from what can be said there). Demos from the
   starts alone never show the model a robot pressed against an object.
4. D_cmap adds, per start, ``faster`` / ``slower`` velocity maps and a
   ``stay_away`` map for each object.

Everything is deterministic from the seed. Output directory:
  dataset.npz   scene images, per-sample targets and robot positions
  samples.json  one record per sample (text, type, object, template, expression, split, ...)
  planner/      the planner evaluation (trajectories, episodes, scenes, split)
  summary.json, sheet.png
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import cv2
import numpy as np

from langcost.config import PlannerConfig, WorldConfig
from langcost.data.targets import (
    VELOCITY_NONE,
    constant_map,
    path_targets,
    stay_away_cost,
    velocity_code,
)
from langcost.instructions import VELOCITY_TYPES, of_family
from langcost.language.templates import Phrasings, load_phrasings
from langcost.rollout.corrector import CorrectorConfig, candidate_goals, choose_instruction
from langcost.rollout.episodes import EpisodeSpec, run_episodes
from langcost.rollout.planner_sweep import evaluate_planner, length_class, save_trajectories
from langcost.rollout.routes import Grid, route
from langcost.world.render import PixelMap, render_frame
from langcost.world.scene import Goal, Scene

DATASET_VERSION = 2  # 2: demos from stalled positions, a split stable as scenes are added


class Samples:
    """The samples of a dataset as they are made: a record, C, M, velocity and robot position each."""

    def __init__(self, phrasings: Phrasings, rng: np.random.Generator) -> None:
        self.phrasings, self.rng = phrasings, rng
        self.records: list[dict] = []
        self.costs: list[np.ndarray] = []
        self.masks: list[np.ndarray] = []
        self.velocity: list[float] = []
        self.everywhere: list[bool] = []
        self.robot: list[tuple[float, float]] = []

    def add(
        self, meta: dict, type_: str, obj: str | None, c: np.ndarray, m: np.ndarray, v: float, source: str, xy
    ) -> None:
        """One sample, its text drawn from the phrasings for ``type_`` and ``obj``."""
        ins = self.phrasings.make(type_, obj, self.rng)
        self.records.append(
            {
                **meta,
                "type": type_,
                "object": obj,
                "text": ins.text,
                "template_id": ins.template_id,
                "expression_id": ins.expression_id,
                "source": source,
            }
        )
        self.costs.append(np.round(c * 255).astype(np.uint8))
        self.masks.append(m.astype(np.uint8))
        self.velocity.append(v)
        self.everywhere.append(source == "cmap")  # D_cmap costs are supervised over the whole map
        self.robot.append((float(xy[0]), float(xy[1])))

    def write(self, out: Path, images: np.ndarray) -> tuple[dict, str]:
        """dataset.npz and samples.json in ``out`` (with one image per scene); returns the arrays and fingerprint."""
        out.mkdir(parents=True, exist_ok=True)
        arrays = {
            "images": images,
            "scene_index": np.array([r["scene_index"] for r in self.records], np.int32),
            "robot_xy": np.array(self.robot, np.float32),
            "cost": np.stack(self.costs),
            "mask": np.stack(self.masks),
            "velocity": np.array(self.velocity, np.float32),
            "cost_everywhere": np.array(self.everywhere, bool),
        }
        np.savez_compressed(out / "dataset.npz", **arrays)
        (out / "samples.json").write_text(json.dumps(self.records))
        return arrays, dataset_fingerprint(out)

    def counts(self, sources: tuple[str, ...]) -> dict:
        """The summary's sample counts: all, by each of ``sources``, by type, by split."""
        by_type: dict[str, int] = {}
        for r in self.records:
            by_type[r["type"]] = by_type.get(r["type"], 0) + 1
        return {
            "samples": len(self.records),
            "by_source": {src: sum(r["source"] == src for r in self.records) for src in sources},
            "by_type": by_type,
            "by_split": {s: sum(r["split"] == s for r in self.records) for s in ("train", "val", "test")},
        }


def _same(a: tuple[float, float] | list[float], b: tuple[float, float] | list[float]) -> bool:
    return abs(a[0] - b[0]) < 1e-9 and abs(a[1] - b[1]) < 1e-9


def generate_dataset(
    out: Path,
    envs: int,
    starts: int,
    seed: int,
    px: int = 64,
    phrasings: Phrasings | None = None,
    world: WorldConfig | None = None,
    planner: PlannerConfig | None = None,
    progress: bool = True,
    min_hard: int = 50,
    stuck_demos: int = 3,
) -> dict:
    from tqdm import tqdm

    t0 = time.time()
    phr = phrasings or load_phrasings()
    wcfg = world or WorldConfig(starts_per_scene=starts)
    ev = evaluate_planner(envs, starts, seed, wcfg, planner, min_hard=min_hard, progress=progress)
    save_trajectories(ev, out / "planner")
    rng = np.random.default_rng(seed + 11)
    pm = PixelMap(wcfg.size_m, px)

    # robot-relative displacement goals: planner runs to them as well
    dir_specs = []
    for k, sc in enumerate(ev.scenes):
        for si, st in enumerate(sc.starts):
            for g in sc.directional_goals(st):
                dir_specs.append(
                    EpisodeSpec(
                        sc,
                        st,
                        (g.x, g.y),
                        (g.x, g.y),
                        meta={"scene_index": k, "start_index": si, "type": g.type, "object": None},
                    )
                )
    bar = tqdm(total=len(dir_specs), desc="directional demos", unit="ep", disable=not progress)
    dir_results = run_episodes(dir_specs, wcfg, planner, progress=bar.update)
    bar.close()

    samples = Samples(phr, rng)
    add = samples.add

    demo_bar = tqdm(total=len(ev.results) + len(dir_results), desc="targets", unit="demo", disable=not progress)
    for r in list(ev.results) + dir_results:
        demo_bar.update(1)
        if not r.success:
            continue
        meta = r.spec.meta
        k = meta["scene_index"]
        sc = ev.scenes[k]
        st = r.spec.start
        # the episode ends on entering the success radius: finish the path at the goal itself
        traj = np.concatenate([r.trajectory, np.asarray(r.spec.target, np.float64)[None]], axis=0)
        c, m = path_targets(traj, pm)
        base = {
            "scene_index": k,
            "start_index": meta["start_index"],
            "split": ev.split[k],
            "goal": list(r.spec.target),
            "steps": r.steps,
            "length": length_class(r.steps),
        }
        add(base, meta["type"], meta["object"], c, m, VELOCITY_NONE, "demo", st)
        if meta["object"] is not None:
            for g in sc.robot_relative_goals(st):
                if g.object == meta["object"] and _same((g.x, g.y), r.spec.target):
                    add(base, g.type, g.object, c, m, VELOCITY_NONE, "demo", st)
    demo_bar.close()

    stalled = [r for r in list(ev.results) + dir_results if not r.success] if stuck_demos else []
    grids: dict[int, Grid] = {}  # one planning grid per scene, shared by its stalled episodes
    for r in tqdm(stalled, desc="stuck demos", unit="ep", disable=not progress or not stalled):
        k = r.spec.meta["scene_index"]
        grid = grids.setdefault(k, Grid.of(ev.scenes[k], CorrectorConfig().grid_px))
        base = {
            "scene_index": k,
            "start_index": r.spec.meta["start_index"],
            "split": ev.split[k],
            "steps": 0,
            "length": None,
        }
        for g, path in stuck_routes(ev.scenes[k], r.trajectory[-1], r.spec.target, stuck_demos, rng, grid):
            c, m = path_targets(path, pm)
            add({**base, "goal": [g.x, g.y]}, g.type, g.object, c, m, VELOCITY_NONE, "stuck", path[0])

    ones = constant_map(1.0, px)
    zeros = constant_map(0.0, px)
    for k, sc in enumerate(ev.scenes):
        for si, st in enumerate(sc.starts):
            base = {"scene_index": k, "start_index": si, "split": ev.split[k], "goal": None, "steps": 0, "length": None}
            for name in VELOCITY_TYPES:
                add(base, name, None, zeros, ones, velocity_code(name), "cmap", st)
            for name in of_family("stay_away"):
                for obj in sc.objects:
                    add(base, name, obj.key, stay_away_cost((obj.x, obj.y), pm), ones, VELOCITY_NONE, "cmap", st)

    arrays, fingerprint = samples.write(out, np.stack([render_frame(sc, px=px).rgb for sc in ev.scenes]))
    summary = {
        "version": DATASET_VERSION,
        "seed": seed,
        "envs": len(ev.scenes),
        "starts": starts,
        "px": px,
        "size_m": wcfg.size_m,
        "phrasings": phr.name,
        "stuck_demos": stuck_demos,
        **samples.counts(("demo", "stuck", "cmap")),
        "planner": ev.summary(seed),
        "fingerprint": fingerprint,
        "seconds": time.time() - t0,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    write_sheet(out, arrays, samples.records)
    return summary


def stuck_routes(
    scene: Scene,
    robot: np.ndarray,
    task_goal: tuple[float, float],
    n: int,
    rng: np.random.Generator,
    grid: Grid | None = None,
) -> list[tuple[Goal, np.ndarray]]:
    """Up to ``n`` (goal directive, A* route from the robot to its goal) said from a stalled position.

    The first is what the simulated corrector would say there (the instruction nearest its waypoint
    home); the rest are other instructions that can be said from there, drawn without replacement.
    """
    cfg = CorrectorConfig()
    grid = grid or Grid.of(scene, cfg.grid_px)
    xy = (float(robot[0]), float(robot[1]))
    cands = candidate_goals(scene, xy, cfg.types)
    if not cands:
        return []
    choice = choose_instruction(scene, xy, task_goal, cfg, grid)
    first = [choice.goal] if choice is not None else []
    rest = [g for g in cands if not first or (g.x, g.y, g.type) != (first[0].x, first[0].y, first[0].type)]
    picked = first + [rest[i] for i in rng.permutation(len(rest))[: max(0, n - len(first))]]
    return [(g, route(grid, xy, (g.x, g.y), cfg)) for g in picked[:n]]


def dataset_fingerprint(data_dir: Path) -> str:
    h = hashlib.sha256()
    for name in ("dataset.npz", "samples.json"):
        with open(data_dir / name, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()[:16]


def write_sheet(out: Path, arrays: dict, records: list[dict], n: int = 6) -> Path:
    """A PNG of a few samples: image with the robot, C, M, one row each."""
    from langcost.drawing import caption, colorize, draw_point, grid, save_png, upscale

    rng = np.random.default_rng(0)
    kinds = {}
    for i, r in enumerate(records):
        kinds.setdefault(r["type"], []).append(i)
    chosen = [int(rng.choice(v)) for v in list(kinds.values())[:n]]
    px = arrays["images"].shape[1]
    pm = PixelMap(0.5, px)
    panels = []
    for i in chosen:
        rec = records[i]
        img = upscale(arrays["images"][rec["scene_index"]])
        img = draw_point(img, arrays["robot_xy"][i], pm, (255, 255, 255))
        if rec["goal"]:
            img = draw_point(img, rec["goal"], pm, (40, 220, 40))
        panels += [
            caption(img, rec["text"]),
            caption(upscale(colorize(arrays["cost"][i] / 255.0)), f"C ({rec['source']})"),
            caption(upscale((arrays["mask"][i][..., None] * 255).repeat(3, -1).astype(np.uint8)), "M"),
        ]
    sheet = grid(panels, 3)
    return save_png(cv2.resize(sheet, (sheet.shape[1] // 2 * 2, sheet.shape[0] // 2 * 2)), out / "sheet.png")
