"""``langcost datagen --world franka``: samples seen through the Franka world's camera, with the arm's targets.

The 2-D dataset teaches the model the point robot's geometry: goals 4.9 mm off a footprint, paths that graze
it. In the Franka world a goal beside an object lies where the hand fits (:class:`~langcost.franka.fit.ArmFit`)
and a path keeps the arm's cross-section off every body, and the image is the pybullet camera's. These
samples show the model that world:

* the scenes are the planner evaluation's for the seed (so ``--seed 0`` gives the 2-D dataset's scenes and
  split), the image each scene's top-down pybullet frame as perception receives it;
* the robot stands at each start the arm fits at and at ``--contact-positions`` places beside an object's
  arm-blocked region (where a stalled arm is, and a person speaks);
* from each, ``--demos-per-position`` goal directives that can be said there, each goal moved to where the arm
  fits, the target the clearance-weighted A* route on the arm's map (what ``--model oracle`` draws);
* D_cmap as in 2-D: ``faster`` / ``slower`` and a ``stay_away`` map per object, per start.

No planner runs: the demos are routes, as the 2-D dataset's demos from stalled positions are. The output
has the 2-D dataset's layout, so ``langcost train`` reads it unchanged.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from langcost.config import FrankaConfig, WorldConfig
from langcost.data.datagen import DATASET_VERSION, Samples, write_sheet
from langcost.data.targets import VELOCITY_NONE, constant_map, path_targets, stay_away_cost, velocity_code
from langcost.instructions import VELOCITY_TYPES, of_family
from langcost.language.templates import Phrasings, load_phrasings
from langcost.rollout.corrector import CorrectorConfig, candidate_goals
from langcost.rollout.planner_sweep import scene_seed, split_of_scenes
from langcost.rollout.routes import Grid, route
from langcost.world.render import PixelMap
from langcost.world.scene import Goal, Scene, generate_scene

if TYPE_CHECKING:
    from langcost.franka.fit import ArmFit


def contact_positions(
    fit: ArmFit, scene: Scene, n: int, rng: np.random.Generator, tries: int = 200
) -> list[tuple[float, float]]:
    """Up to ``n`` places the hand fits at within two cells of the arm's blocked map (beside an object)."""
    blocked = fit.blocked(scene) > 0.5
    near = cv2.dilate(blocked.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & ~blocked
    rows, cols = np.nonzero(near)
    if not len(rows):
        return []
    pm = PixelMap(scene.config.size_m, blocked.shape[0])
    out: list[tuple[float, float]] = []
    for i in rng.permutation(len(rows))[:tries]:
        xy = pm.to_world(np.array([[cols[i] + rng.uniform(0.2, 0.8), rows[i] + rng.uniform(0.2, 0.8)]]))[0]
        xy = (float(xy[0]), float(xy[1]))
        if fit.fits(scene, xy):
            out.append(xy)
            if len(out) == n:
                break
    return out


def far_enough(xy: tuple[float, float], goal: Goal, min_m: float = 0.02) -> bool:
    """A goal worth a demo from ``xy``: not one the robot already stands at."""
    return float(np.hypot(goal.x - xy[0], goal.y - xy[1])) >= min_m


def generate_arm_dataset(
    out: Path,
    envs: int,
    starts: int,
    seed: int,
    px: int = 64,
    phrasings: Phrasings | None = None,
    world: WorldConfig | None = None,
    franka: FrankaConfig | None = None,
    demos_per_position: int = 4,
    contact: int = 6,
    progress: bool = True,
) -> dict:
    """Write the arm's dataset for ``envs`` scenes of ``seed`` to ``out``; returns its summary."""
    from tqdm import tqdm

    from langcost.franka.fit import ArmFit
    from langcost.perception.scene_camera import SceneCamera

    t0 = time.time()
    phr = phrasings or load_phrasings()
    wcfg = world or WorldConfig(starts_per_scene=starts)
    if wcfg.starts_per_scene != starts:
        wcfg = WorldConfig(**{**wcfg.__dict__, "starts_per_scene": starts})
    fcfg = franka or FrankaConfig()
    ccfg = CorrectorConfig()
    fit = ArmFit(fcfg, wcfg)
    camera = SceneCamera("franka", wcfg, fcfg)
    rng = np.random.default_rng(seed + 13)
    pm = PixelMap(wcfg.size_m, px)
    scenes = [generate_scene(scene_seed(seed, i), wcfg) for i in range(envs)]
    split = split_of_scenes(envs, seed)

    samples = Samples(phr, rng)
    add = samples.add
    images: list[np.ndarray] = []

    ones, zeros = constant_map(1.0, px), constant_map(0.0, px)
    unfit = 0
    for k, sc in enumerate(tqdm(scenes, desc="arm scenes", unit="scene", disable=not progress)):
        images.append(cv2.resize(camera.rgb(sc), (px, px), interpolation=cv2.INTER_AREA))
        grid = Grid.from_blocked(fit.blocked(sc), wcfg.size_m)
        fitting = [(si, st) for si, st in enumerate(sc.starts) if fit.fits(sc, st)]
        unfit += len(sc.starts) - len(fitting)
        positions = [(si, st, "route") for si, st in fitting]
        positions += [(None, xy, "stuck") for xy in contact_positions(fit, sc, contact, rng)]
        for si, xy, source in positions:
            goals = [g for g in (fit.fit_goal(sc, g) for g in candidate_goals(sc, xy, ccfg.types)) if g is not None]
            goals = [g for g in goals if far_enough(xy, g) and fit.connected(sc, xy, (g.x, g.y))]
            for j in rng.permutation(len(goals))[:demos_per_position]:
                g = goals[j]
                c, m = path_targets(route(grid, xy, (g.x, g.y), ccfg), pm)
                meta = {"scene_index": k, "start_index": si, "split": split[k], "goal": [g.x, g.y]}
                add({**meta, "steps": 0, "length": None}, g.type, g.object, c, m, VELOCITY_NONE, source, xy)
        for si, st in fitting:
            base = {"scene_index": k, "start_index": si, "split": split[k], "goal": None, "steps": 0, "length": None}
            for name in VELOCITY_TYPES:
                add(base, name, None, zeros, ones, velocity_code(name), "cmap", st)
            for name in of_family("stay_away"):
                obj = sc.objects[int(rng.integers(len(sc.objects)))]
                add(base, name, obj.key, stay_away_cost((obj.x, obj.y), pm), ones, VELOCITY_NONE, "cmap", st)
    camera.close()

    arrays, fingerprint = samples.write(out, np.stack(images))
    (out / "planner").mkdir(exist_ok=True)
    (out / "planner" / "scenes.json").write_text(json.dumps([s.to_dict() for s in scenes]))
    (out / "planner" / "split.json").write_text(json.dumps({str(k): v for k, v in split.items()}))
    summary = {
        "version": DATASET_VERSION,
        "world": "franka",
        "seed": seed,
        "envs": envs,
        "starts": starts,
        "starts_unfit": unfit,
        "px": px,
        "size_m": wcfg.size_m,
        "phrasings": phr.name,
        "demos_per_position": demos_per_position,
        "contact_positions": contact,
        **samples.counts(("route", "stuck", "cmap")),
        "fingerprint": fingerprint,
        "seconds": time.time() - t0,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    write_sheet(out, arrays, samples.records)
    return summary
