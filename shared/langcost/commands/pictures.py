"""``render`` and ``predict``: pictures of a scene, its plan and a correction's maps."""

from __future__ import annotations

import argparse

from langcost.commands import common
from langcost.config import WORLDS


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """This group's subcommands on ``langcost``'s parser."""
    r = sub.add_parser("render", help="draw a scene, its goals and a planned trajectory")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--goal", type=int, default=0, help="which edge goal to plan to")
    r.add_argument("--no-plan", action="store_true")
    r.add_argument("--hard-from", default=None, metavar="DATA", help="draw hard planner episodes of a dataset instead")
    r.add_argument("--out", required=True)
    r.set_defaults(func=cmd_render)
    pr = sub.add_parser("predict", help="draw the scene with the predicted C, M and C*M for a text")
    pr.add_argument("--seed", type=int, default=0)
    pr.add_argument("--start", type=int, default=0)
    pr.add_argument("--text", required=True)
    pr.add_argument("--model", default=None)
    pr.add_argument("--world", default="2d", choices=WORLDS, help="franka: a strip of camera frames of the run")
    pr.add_argument("--steps", type=int, default=150, help="franka: control steps to run")
    pr.add_argument("--out", required=True)
    pr.set_defaults(func=cmd_predict)


def cmd_render(a: argparse.Namespace) -> int:
    from langcost.figures import hard_cases_png, render_scene_png

    if a.hard_from:
        path = hard_cases_png(a.hard_from, a.out)
    else:
        path = render_scene_png(a.seed, a.out, plan=not a.no_plan, goal_index=a.goal)
    print(f"wrote {path}")
    return 0


def cmd_predict(a: argparse.Namespace) -> int:
    from langcost.figures import franka_strip_png, predict_png

    if a.world == "franka":
        path, info = franka_strip_png(
            common.predictor(a.model, world="franka"), a.seed, a.start, a.text, a.out, steps=a.steps
        )
        kind = info["kind"]
    else:
        path, kind = predict_png(common.predictor(a.model), a.seed, a.start, a.text, a.out)
    print(f"{kind}: wrote {path}")
    return 0
