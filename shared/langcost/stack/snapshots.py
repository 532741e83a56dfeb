"""Pictures for ``lc-client say --preview`` and ``lc-client snapshot``, from protocol messages only."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from langcost import drawing
from langcost.instructions import Kind
from langcost.planner.correction import MaskReading
from langcost.stack import protocol
from langcost.world.render import PixelMap, render_frame
from langcost.world.scene import Scene


def _panel(img: np.ndarray, text: str) -> np.ndarray:
    return drawing.caption(drawing.upscale(img), text)


def preview_png(pv: protocol.Preview, text: str, kind: str, out: str | Path) -> Path:
    """The env's image with the robot, then C, M and C*M as the model predicts them for ``text``
    (C*M as the planner reads a goal's mask, with the model's mask reading)."""
    return drawing.save_png(preview_image(pv, text, kind), out)


def preview_image(pv: protocol.Preview, text: str, kind: str) -> np.ndarray:
    """The picture of :func:`preview_png` as an RGB array (the web viewer sends it without a file)."""
    pm = PixelMap(pv.size_m, pv.position.shape[0])
    scene = drawing.draw_point(drawing.upscale(np.asarray(pv.image)), pv.robot_xy, pm, (255, 255, 255))
    c, m = np.asarray(pv.position), np.asarray(pv.mask)
    panels = [
        drawing.caption(scene, f"env {pv.env}: {text}"[:48]),
        _panel(drawing.colorize(c), "C (position cost)"),
        _panel(drawing.colorize(m), f"M (mask), kind: {kind}"),
        _panel(
            drawing.colorize(MaskReading(low=pv.mask_low, high=pv.mask_high).cost(c, m) if kind == Kind.GOAL else c),
            "C*M",
        ),
    ]
    return drawing.grid(panels, 4)


def scene_of(info: protocol.SceneInfo) -> Scene:
    d = {
        "seed": info.scene_seed,
        "size_m": info.size_m,
        "starts": [list(info.start)],
        "objects": [{"key": o.key, "x": o.x, "y": o.y, "yaw_deg": o.yaw_deg} for o in info.objects],
    }
    return Scene.from_dict(d)


def snapshot_png(
    info: protocol.SceneInfo, status: protocol.Status | None, maps: protocol.CostMaps | None, out: str | Path
) -> Path:
    """Scene with the trajectory so far, goal and robot; the directive's cost map; constraints; collision mask."""
    panels = snapshot_panels(info, status, maps)
    return drawing.save_png(drawing.grid(panels, len(panels)), out)


def snapshot_panels(
    info: protocol.SceneInfo, status: protocol.Status | None, maps: protocol.CostMaps | None
) -> list[np.ndarray]:
    """The captioned panels of :func:`snapshot_png`, the scene first (the web viewer shows the others beside
    its live tile)."""
    frame = render_frame(scene_of(info), 128)
    pm = frame.pixel_map
    traj = np.asarray(info.trajectory, np.float64)
    img = drawing.draw_path(drawing.upscale(frame.rgb), traj, pm, (255, 255, 255))
    if status is not None and status.goal is not None:
        img = drawing.draw_point(img, status.goal, pm, (0, 200, 0))
    if len(traj):
        img = drawing.draw_point(img, traj[-1], pm, (220, 40, 40))
    mode = status.mode if status is not None else "no control status"
    active = ", ".join(c.text for c in (status.corrections if status else ()) if c.state == "active")
    panels = [drawing.caption(img, f"env {info.env} seed {info.scene_seed}: {mode}")]
    if maps is not None:
        mpm = PixelMap(maps.size_m, maps.goal.shape[0])
        panels.append(
            drawing.caption(
                drawing.draw_path(drawing.upscale(drawing.colorize(np.asarray(maps.goal))), traj, mpm),
                f"directive cost {active}"[:48],
            )
        )
        cons = np.asarray(maps.constraint)
        panels.append(
            drawing.caption(
                drawing.draw_path(drawing.upscale(drawing.colorize(cons, 0, max(1.0, float(cons.max())))), traj, mpm),
                "constraints",
            )
        )
        panels.append(_panel(drawing.colorize(np.asarray(maps.collision, np.float32)), "collision mask (perception)"))
    else:
        blank = np.full((drawing.PANEL_PX, drawing.PANEL_PX, 3), 230, np.uint8)
        panels.append(drawing.caption(blank, "no cost maps (control not running?)"))
    view = np.asarray(info.view)
    if view.size:  # the Franka world: the arm itself, from the side
        w = panels[0].shape[1]
        panels.insert(1, drawing.caption(drawing.upscale(view, w), "the arm, from the side"))
    return panels
