"""How the report draws what it measured: markdown tables, percentages, line and bar plots, episode and
composition panels."""

from __future__ import annotations

import shlex
from dataclasses import dataclass, field

import cv2
import numpy as np

from langcost.config import Algorithm1Config, WorldConfig
from langcost.evaluation import correction_runs as runs
from langcost.instructions import Kind


@dataclass
class Section:
    title: str
    body: str
    commands: list[str] = field(default_factory=list)
    seconds: float = 0.0


def pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.0f}%"


def md_table(header: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]


def line_plot(
    series: dict[str, tuple[np.ndarray, np.ndarray]],
    title: str,
    xlabel: str,
    ylabel: str,
    mark_x: float | None = None,
    size: tuple[int, int] = (640, 420),
) -> np.ndarray:
    """A small line chart drawn with OpenCV (y in [0, 1])."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    x0, y0, x1, y1 = 60, 30, w - 170, h - 50
    xmax = max((float(np.max(xs)) for xs, _ in series.values() if len(xs)), default=1.0) or 1.0
    cv2.rectangle(img, (x0, y0), (x1, y1), (0, 0, 0), 1)
    for k in range(6):
        yy = int(y1 - (y1 - y0) * k / 5)
        cv2.line(img, (x0 - 4, yy), (x0, yy), (0, 0, 0), 1)
        cv2.putText(img, f"{k / 5:.1f}", (x0 - 38, yy + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        xx = int(x0 + (x1 - x0) * k / 5)
        cv2.putText(
            img, f"{xmax * k / 5:.3g}", (xx - 10, y1 + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA
        )
    if mark_x is not None:
        xx = int(x0 + (x1 - x0) * mark_x / xmax)
        cv2.line(img, (xx, y0), (xx, y1), (160, 160, 160), 1)
    for i, (name, (xs, ys)) in enumerate(series.items()):
        col = COLOURS[i % len(COLOURS)]
        pts = np.stack([x0 + (x1 - x0) * np.asarray(xs) / xmax, y1 - (y1 - y0) * np.clip(ys, 0, 1)], axis=1)
        cv2.polylines(img, [np.round(pts).astype(np.int32).reshape(-1, 1, 2)], False, col, 2, cv2.LINE_AA)
        cv2.putText(img, name[:22], (x1 + 8, y0 + 16 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.42, col, 1, cv2.LINE_AA)
    cv2.putText(img, title, (x0, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, xlabel, ((x0 + x1) // 2 - 60, h - 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, ylabel, (4, y0 - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def bar_plot(
    groups: list[str], series: dict[str, list[float | None]], title: str, size: tuple[int, int] = (640, 380)
) -> np.ndarray:
    """Grouped bars (values in [0, 1]; None is left out) drawn with OpenCV."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    x0, y0, x1, y1 = 50, 30, w - 150, h - 50
    cv2.rectangle(img, (x0, y0), (x1, y1), (0, 0, 0), 1)
    for k in range(6):
        yy = int(y1 - (y1 - y0) * k / 5)
        cv2.putText(img, f"{k / 5:.1f}", (x0 - 34, yy + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    gw = (x1 - x0) / max(len(groups), 1)
    bw = gw * 0.8 / max(len(series), 1)
    for gi, g in enumerate(groups):
        cv2.putText(
            img, g, (int(x0 + gi * gw + gw * 0.3), y1 + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA
        )
        for si, vals in enumerate(series.values()):
            v = vals[gi]
            if v is None:
                continue
            bx = int(x0 + gi * gw + gw * 0.1 + si * bw)
            cv2.rectangle(img, (bx, int(y1 - (y1 - y0) * v)), (int(bx + bw - 2), y1), COLOURS[si % len(COLOURS)], -1)
    for si, name in enumerate(series):
        cv2.putText(
            img,
            name[:20],
            (x1 + 8, y0 + 16 + 18 * si),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.42,
            COLOURS[si % len(COLOURS)],
            1,
            cv2.LINE_AA,
        )
    cv2.putText(img, title, (x0, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def causes_before_after(former: dict, now: dict) -> str:
    """The composition failures per first cause under the former user rules and today's, on the same tasks."""
    a, b = former.get("failures_by_cause") or {}, now.get("failures_by_cause") or {}
    causes = sorted(set(a) | set(b), key=lambda c: (-max(a.get(c, 0), b.get(c, 0)), c))
    rows = [[c, str(a.get(c, 0)), str(b.get(c, 0))] for c in causes]
    rows.append(["**succeeded**", pct(former["success_rate"]), pct(now["success_rate"])])
    return (
        f"Why episodes failed (the first cause along each episode), on the same {now['episodes']} tasks under the "
        f"former user rules ({former['rules']['what']}) and today's ({now['rules']['what']}):\n\n"
        + md_table(["cause", "former rules", "today"], rows)
    )


def success_curve(distances: list[float], radii: np.ndarray) -> np.ndarray:
    d = np.asarray(distances, np.float64)
    return np.array([(d <= r).mean() if len(d) else 0.0 for r in radii])


def episode_panels(eps: list[runs.CorrectedEpisode], n: int, world: WorldConfig) -> np.ndarray | None:
    """Per corrected episode: image, C, M, C*M (of its first correction) and the trajectory."""
    from langcost.drawing import caption, colorize, draw_path, draw_point, grid, upscale
    from langcost.world.render import PixelMap

    algo = Algorithm1Config()
    chosen = [e for e in eps if e.spoken and e.spoken[0].cost is not None][:n]
    if not chosen:
        return None
    panels = []
    pm = PixelMap(world.size_m, world.image_px)
    for e in chosen:
        s, u = e.spoken[0], e.user.said[0]
        img = draw_point(upscale(s.image), u.robot, pm, (255, 255, 255))
        img = draw_point(img, u.goal, pm, (255, 200, 0), 4)
        assert s.cost is not None
        cm = s.cost.masked_cost(algo) if s.kind == Kind.GOAL else s.cost.position
        traj = draw_path(upscale(s.image), e.result.trajectory, pm, (255, 255, 255))
        traj = draw_point(draw_point(traj, e.task.start, pm, (200, 200, 200), 4), e.task.goal, pm, (40, 220, 40))
        ok = e.success_with(e.user.cfg.max_corrections, world.success_radius_m)
        panels += [
            caption(img, f'"{u.instruction.text}" t={u.t}'),
            caption(upscale(colorize(s.position)), "C"),
            caption(upscale(colorize(s.mask)), f"M ({s.kind})"),
            caption(upscale(colorize(cm)), "C*M"),
            caption(traj, f"{'reached' if ok else 'missed'} in {e.result.steps} steps, {len(e.user.said)} said"),
        ]
    return grid(panels, 5)


def composition_panels(kept: list[tuple], n: int, world: WorldConfig) -> np.ndarray | None:
    """Per composed episode: the constraint's map with the trajectory, each directive's goal and the task goal."""
    from langcost.drawing import caption, colorize, draw_path, draw_point, grid, upscale
    from langcost.world.render import PixelMap, render_frame

    chosen = kept[:n]
    if not chosen:
        return None
    pm = PixelMap(world.size_m, world.image_px)
    panels = []
    for task, result, user, cmap in chosen:
        scene = draw_path(upscale(render_frame(task.scene, world.image_px).rgb), result.trajectory, pm, (255, 255, 255))
        on_map = upscale(colorize(cmap)) if cmap is not None else scene.copy()
        on_map = draw_path(on_map, result.trajectory, pm, (255, 255, 255))

        marks = [
            ((g.x, g.y), (255, 200, 0) if reached is not None else (255, 60, 60))
            for g, reached in zip(task.directives, user.reached, strict=True)
        ]
        marks += [((task.goal.x, task.goal.y), (40, 220, 40)), (task.start, (200, 200, 200))]
        for xy, colour in marks:
            scene, on_map = draw_point(scene, xy, pm, colour, 4), draw_point(on_map, xy, pm, colour, 4)
        said = " / ".join(u.instruction.text for u in user.said)
        got = sum(x is not None for x in user.reached)
        verdict = f"{got}/{len(task.directives)} directives, goal {'reached' if result.success else 'missed'}"
        panels += [caption(scene, said[:60]), caption(on_map, f"{task.constraint}: {verdict}")]
    return grid(panels, 4)


# The paper's numbers (Sharma et al., RSS 2022)
PAPER_TABLE1 = {
    "planner": (0.00, 0.94),
    "single_correction": (0.81, 0.98),
    "two_corrections": (0.93, 0.99),
    "goal_as_language": (0.29, 0.65),
}
PAPER_TABLE4 = {"new_language": (17, 20), "unseen_objects": (4, 10), "clutter": (15, 15), "unseen_poses": (14, 15)}
TABLE4_LABELS = {
    "reference": "Reference (training phrasings)",
    "new_language": "New language instructions",
    "unseen_references": "New names for known objects",
    "unseen_objects": "Reference to unseen objects",
    "clutter": "New objects in background; clutter",
    "unseen_poses": "Unseen poses for known objects",
}


def table4_what(row: dict) -> str:
    """A Table IV row's description, with what happened to the corrections that were not reached."""
    if "refused" not in row or not row["episodes"]:
        return row["what"]
    return f"{row['what']}; refused {row['refused']}, taken to another object {row['other_object']}"


def command_line(*parts: object) -> str:
    return "langcost " + " ".join(shlex.quote(str(p)) for p in parts if p is not None and p != "")
