"""PNG figures behind ``langcost render`` and ``langcost predict``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from langcost.config import Algorithm1Config, WorldConfig
from langcost.evaluation.episodes import EpisodeSpec, run_episodes
from langcost.viz import PANEL_PX, caption, colorize, draw_path, draw_point, grid, save_png, upscale
from langcost.world.render import PixelMap, collision_mask, render_frame
from langcost.world.scene import generate_scene

GOAL_RGB = (40, 220, 40)
START_RGB = (255, 255, 255)


def render_scene_png(seed: int, out: str | Path, plan: bool = True, goal_index: int = 0, start_index: int = 0) -> Path:
    """The scene with every edge goal, and the planner's trajectory to one of them."""
    cfg = WorldConfig()
    scene = generate_scene(seed, cfg)
    pm = PixelMap(cfg.size_m, cfg.image_px)
    img = upscale(render_frame(scene).rgb, 2 * PANEL_PX)
    goals = scene.edge_goals()
    for g in goals:
        img = draw_point(img, (g.x, g.y), pm, (120, 120, 120), 4)
    for s in scene.starts:
        img = draw_point(img, s, pm, (200, 200, 200), 3)
    title = f"scene {seed}: {len(goals)} goals, {len(scene.starts)} starts"
    panels = []
    if plan and goals:
        g = goals[goal_index % len(goals)]
        start = scene.starts[start_index % len(scene.starts)]
        res = run_episodes([EpisodeSpec(scene, start, (g.x, g.y), (g.x, g.y))])[0]
        img = draw_path(img, res.trajectory, pm, (255, 255, 255), 3)
        img = draw_point(img, start, pm, START_RGB, 7)
        img = draw_point(img, (g.x, g.y), pm, GOAL_RGB, 7)
        title = f"scene {seed}: to {g.type} {g.object}, {'reached' if res.success else 'stuck'} in {res.steps} steps"
    panels.append(caption(img, title))
    panels.append(caption(upscale(colorize(collision_mask(scene)), 2 * PANEL_PX), "collision mask"))
    return save_png(grid(panels, 2), out)


def predict_png(predictor, seed: int, start_index: int, text: str, out: str | Path) -> tuple[Path, str]:
    """Scene, C, M and C*M for one correction, with the trajectory the planner then takes."""
    cfg = WorldConfig()
    algo = Algorithm1Config()
    scene = generate_scene(seed, cfg)
    start = scene.starts[start_index % len(scene.starts)]
    frame = render_frame(scene)
    pred = predictor.predict(text, frame.rgb[None], np.array([start]), cfg.size_m)[0]
    lc = pred.language_cost("predict", text, cfg.image_px)
    pm = PixelMap(cfg.size_m, cfg.image_px)
    goal = scene.edge_goals()[0] if pred.kind == "constraint" and scene.edge_goals() else None
    spec = EpisodeSpec(scene, start, (goal.x, goal.y) if goal else start, (goal.x, goal.y) if goal else None, [lc], stop_on_success=False)
    traj = run_episodes([spec], budget=120)[0].trajectory
    img = draw_point(draw_path(upscale(frame.rgb), traj, pm), start, pm, START_RGB)
    cm = lc.masked_cost(algo) if pred.kind == "goal" else lc.position
    panels = [
        caption(img, text),
        caption(upscale(colorize(pred.position)), "C (position)"),
        caption(upscale(colorize(pred.mask)), f"M ({pred.kind})"),
        caption(draw_path(upscale(colorize(cm)), traj, pm, (255, 80, 80)), "C*M and the planned path"),
    ]
    return save_png(grid(panels, 4), out), pred.kind
