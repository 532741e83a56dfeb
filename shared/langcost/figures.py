"""PNG figures behind ``langcost render`` and ``langcost predict`` (drawn with :mod:`langcost.drawing`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from langcost.config import Algorithm1Config, WorldConfig
from langcost.drawing import PANEL_PX, caption, colorize, draw_path, draw_point, grid, save_png, upscale
from langcost.instructions import Kind
from langcost.perception.objects import objects_seen
from langcost.rollout.episodes import EpisodeSpec, run_episodes
from langcost.world.render import PixelMap, collision_mask, render_frame
from langcost.world.scene import generate_scene
from langcost.worlds import make_world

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
    seen = [objects_seen(frame.rgb, frame.height, cfg.size_m)]
    pred = predictor.predict(text, frame.rgb[None], np.array([start]), cfg.size_m, object_xy=seen)[0]
    lc = pred.language_cost("predict", text, cfg.image_px)
    pm = PixelMap(cfg.size_m, cfg.image_px)
    goal = scene.edge_goals()[0] if pred.kind == Kind.CONSTRAINT and scene.edge_goals() else None
    spec = EpisodeSpec(
        scene,
        start,
        (goal.x, goal.y) if goal else start,
        (goal.x, goal.y) if goal else None,
        [lc],
        stop_on_success=False,
    )
    traj = run_episodes([spec], budget=120)[0].trajectory
    img = draw_point(draw_path(upscale(frame.rgb), traj, pm), start, pm, START_RGB)
    cm = lc.masked_cost(algo) if pred.kind == Kind.GOAL else lc.position
    panels = [
        caption(img, text),
        caption(upscale(colorize(pred.position)), "C (position)"),
        caption(upscale(colorize(pred.mask)), f"M ({pred.kind})"),
        caption(draw_path(upscale(colorize(cm)), traj, pm, (255, 80, 80)), "C*M and the planned path"),
    ]
    return save_png(grid(panels, 4), out), pred.kind


def hard_cases_png(data_dir: str | Path, out: str | Path, n: int = 6) -> Path:
    """A few of the planner's hard episodes: start (white), goal (green), where it stalled."""
    import json

    from langcost.world.scene import Scene

    d = Path(data_dir) / "planner"
    scenes = [Scene.from_dict(s) for s in json.loads((d / "scenes.json").read_text())]
    eps = [e for e in json.loads((d / "episodes.json").read_text()) if not e["success"]]
    if not eps:
        raise ValueError(f"{d}: no hard episodes")
    step = max(1, len(eps) // n)
    chosen = eps[::step][:n]
    trajs = np.load(d / "trajectories.npz")
    panels = []
    for e in chosen:
        sc = scenes[e["scene_index"]]
        pm = PixelMap(sc.config.size_m, sc.config.image_px)
        img = upscale(render_frame(sc).rgb)
        img = draw_path(img, trajs[f"ep{e['episode']:05d}"], pm, (255, 255, 255), 2)
        img = draw_point(img, e["start"], pm, START_RGB)
        img = draw_point(img, e["goal"], pm, GOAL_RGB)
        panels.append(
            caption(
                img, f"scene {e['scene_index']}: {e['type']} {e['object']}, {e['final_distance'] * 100:.1f} cm short"
            )
        )
    return save_png(grid(panels, 3), out)


def franka_strip_png(
    predictor, seed: int, start_index: int, text: str, out: str | Path, steps: int = 150, frames: int = 5
) -> tuple[Path, dict]:
    """Camera frames of one Franka episode with the hand's path so far, and the cost map the planner used."""
    from langcost.franka.fit import ArmFit
    from langcost.planner.controller import BatchedController

    cfg = WorldConfig()
    scene = generate_scene(seed, cfg)
    fit = ArmFit(world=cfg)
    starts = [st for st in scene.starts if fit.fits(scene, st)] or scene.starts  # where the arm touches nothing
    start = starts[start_index % len(starts)]
    world = make_world("franka", [scene], cfg)
    try:
        world.set_positions(np.array([start]))
        frame = world.frame(0)
        seen = [objects_seen(frame.rgb, frame.height, cfg.size_m)]
        pred = predictor.predict(text, frame.rgb[None], np.array([start]), cfg.size_m, object_xy=seen)[0]
        lc = pred.language_cost("strip", text, cfg.image_px)
        ctl = BatchedController(world.collision(0)[None], world=cfg)
        goals = [g for g in (fit.fit_goal(scene, g) for g in scene.edge_goals()) if g is not None]
        if pred.kind == Kind.CONSTRAINT and goals:
            ctl.set_goal(0, (goals[0].x, goals[0].y))
        ctl.apply(0, lc)
        pm = frame.pixel_map
        path = [world.states[0, :2].copy()]
        shots, views = [], []
        every = max(1, steps // (frames - 1))
        for t in range(steps + 1):
            if t % every == 0 and len(shots) < frames:
                img = upscale(world.camera.capture(world.clients[0]).rgb)  # arm visible: what a person sees
                shots.append(caption(draw_path(img, np.array(path), pm, (255, 255, 255), 2), f"t = {t * cfg.dt:.1f} s"))
                views.append(caption(upscale(world.view(0), shots[-1].shape[1]), "the arm, from the side"))
            if t == steps:
                break
            world.step(ctl.step(world.states).actions)
            path.append(world.states[0, :2].copy())
        cm = lc.masked_cost(Algorithm1Config()) if pred.kind == Kind.GOAL else lc.position
        shots.append(
            caption(draw_path(upscale(colorize(cm)), np.array(path), pm, (255, 80, 80)), f"{pred.kind}: {text}")
        )
        views.append(caption(upscale(world.view(0), shots[-1].shape[1]), f"contacts refused: {world.contacts[0]}"))
        info = {
            "kind": pred.kind,
            "start_xy": list(map(float, start)),
            "final_xy": path[-1].tolist(),
            "steps": steps,
            "contacts": int(world.contacts[0]),
        }
    finally:
        world.close()
    return save_png(grid(shots + views, len(shots)), out), info
