"""``eval``: the planner, goal-as-language, grounding and correction evaluations; ``calibrate``: how a
checkpoint reads its masks, chosen on the validation split."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from langcost.commands import common
from langcost.config import WORLDS


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """This group's subcommands on ``langcost``'s parser."""
    e = sub.add_parser("eval", help="evaluate the planner, goal-as-language, or corrections")
    e.add_argument(
        "--mode",
        required=True,
        choices=[
            "planner",
            "goal-as-language",
            "grounding",
            "single-correction",
            "two-corrections",
            "composition",
            "generalisation",
        ],
    )
    e.add_argument("--envs", type=int, default=100)
    e.add_argument("--starts", type=int, default=10)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--min-hard", type=int, default=50, help="planner mode: add scenes until this many hard cases exist")
    e.add_argument("--data", default="data/default", help="dataset directory (goal-as-language, corrections)")
    e.add_argument(
        "--suite",
        default=None,
        choices=["solvable", "hard", "all"],
        help="goal-as-language: solvable (default), hard or all; single- and two-corrections: hard (default) or all",
    )
    e.add_argument("--split", default="test", choices=["train", "val", "test", "all"])
    e.add_argument("--model", default=None, help="checkpoint (default: the shipped model)")
    e.add_argument("--ablation", default=None, help="label only: the ablation the --model was trained with")
    e.add_argument(
        "--phrasings",
        default=None,
        help="phrasings JSON replacing the training templates "
        "(or default, unseen, heldout, people_heldout: the shipped files)",
    )
    e.add_argument(
        "--out-of-scope",
        default=None,
        metavar="FILE",
        help="grounding: a JSON list of texts that are not corrections (default: the shipped held-out list)",
    )
    e.add_argument(
        "--text-reading",
        default="intent",
        choices=["intent", "raw"],
        help="goal-as-language: intent reads "
        "each text and refuses what it cannot ground (the service's way); raw hands the text to the network",
    )
    e.add_argument(
        "--world",
        default="2d",
        choices=WORLDS,
        help="franka: run the episodes in the pybullet Panda world, the model fed its camera; with --mode planner the "
        "Franka planner alone on the tasks the arm fits (the arm's own hard set)",
    )
    e.add_argument("--max-episodes", type=int, default=0, help="evaluate a seeded subset of this size (0: all)")
    e.add_argument("--threads", type=int, default=2)
    common.add_precision(e)
    e.add_argument(
        "--out",
        default=None,
        help="planner mode: directory for every trajectory and its episode table "
        "(D/planner makes D a dataset the corrections modes read with --data D)",
    )
    e.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="write the result JSON here")
    e.add_argument("--print-json", dest="json", action="store_true", help="print the whole result as JSON")
    e.add_argument("--rows", action="store_true", help="keep the per-episode rows in the JSON")
    e.add_argument(
        "--ask-back",
        action="store_true",
        help="goal-as-language, grounding and the corrections modes: a reading refused only as unsure is asked "
        "back ('did you mean ...?') and the simulated user confirms a right proposal or says the correction again "
        "in other words (at most 3 times)",
    )
    e.add_argument(
        "--former-rules",
        action="store_true",
        help="composition: the former user rules (directives ordered by straight-line legs, the episode ending "
        "whenever the task goal is reached), to count the causes of failure they made",
    )
    e.add_argument("--quiet", action="store_true")
    e.set_defaults(func=cmd_eval)

    c = sub.add_parser("calibrate", help="choose how a checkpoint reads its goal masks, on the validation split")
    c.add_argument("--model", default=None, help="checkpoint (default: the shipped model)")
    c.add_argument("--data", default="data/default", help="dataset directory from `langcost datagen`")
    c.add_argument("--split", default="val", choices=["train", "val", "test", "all"], help="never the split you report")
    c.add_argument("--episodes", type=int, default=800, help="seeded goal-directive episodes per candidate reading")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument(
        "--write", action="store_true", help="store the best reading in the checkpoint (mask_reading in its meta)"
    )
    c.add_argument("--threads", type=int, default=2)
    common.add_precision(c)
    c.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="write the result JSON here")
    c.add_argument("--print-json", dest="json", action="store_true", help="print the result as JSON")
    c.add_argument("--quiet", action="store_true")
    c.set_defaults(func=cmd_calibrate)


def cmd_eval(a: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(a.threads)
    if a.mode == "planner":
        from langcost.rollout.planner_sweep import evaluate_planner, save_trajectories

        ev = evaluate_planner(a.envs, a.starts, a.seed, min_hard=a.min_hard, progress=not a.quiet, world_kind=a.world)
        res = ev.summary(a.seed)
        if a.out:
            save_trajectories(ev, Path(a.out))
        keys = ["episodes", "success_rate", "hard_fraction", "hard_episodes", "lengths", "seconds"]
        if a.world == "franka":
            keys[3:3] = ["entered_object_rate", "contact_rate", "tasks_dropped_arm_does_not_fit"]
    elif a.mode == "goal-as-language":
        from langcost.evaluation.language_eval import evaluate_goal_as_language
        from langcost.language.templates import load_phrasings

        res = evaluate_goal_as_language(
            common.predictor(a.model, a.precision, a.text_reading, a.world),
            a.data,
            a.split,
            a.suite or "solvable",
            load_phrasings(a.phrasings),
            a.seed,
            a.max_episodes,
            progress=not a.quiet,
            world_kind=a.world,
            ask_back=a.ask_back,
        )
        if not a.rows:
            res.pop("rows", None)
        keys = ["episodes", "success_rate", "seconds"] + (["asking"] if a.ask_back else [])
        if not a.json:
            for t, v in res["by_type"].items():
                print(f"{t:>14}: {v['success_rate']:.2f} of {v['episodes']}")
    elif a.mode == "grounding":
        from langcost.evaluation.grounding_eval import evaluate_grounding, load_out_of_scope
        from langcost.language.templates import load_phrasings

        res = evaluate_grounding(
            common.predictor(a.model, a.precision, world=a.world),
            a.data,
            a.split,
            load_phrasings(a.phrasings),
            load_out_of_scope(a.out_of_scope),
            a.seed,
            a.max_episodes,
            world_kind=a.world,
            progress=not a.quiet,
            ask_back=a.ask_back,
        )
        if not a.rows:
            res.pop("rows", None)
        keys = [
            "episodes",
            "present_accepted",
            "present_read_right",
            "absent_refused",
            "no_object_accepted",
            "out_of_scope_refused",
            "seconds",
        ]
    else:
        from langcost.evaluation.corrections import run_corrections_mode

        res = run_corrections_mode(
            a.mode,
            a.data,
            a.split,
            a.suite,
            a.model,
            a.phrasings,
            a.seed,
            a.max_episodes,
            a.world,
            a.precision,
            a.rows,
            progress=not a.quiet,
            former_rules=a.former_rules,
            ask_back=a.ask_back,
        )
        keys = ["episodes", "success_rate", "seconds"]
        if a.mode == "generalisation" and not a.json:
            from langcost.evaluation.report_render import table4_what

            for name, v in res["table4"].items():
                got = f"{v['successes']}/{v['episodes']}" if v["episodes"] else "not run"
                print(f"{name:>18}: {got:>9}  {table4_what(v)}")
    common.write_json(res, a.json_out)
    common.print_result(res, a.json, keys)
    return 0


def cmd_calibrate(a: argparse.Namespace) -> int:
    import torch

    from langcost.evaluation.calibrate import calibrate_mask_reading, store_mask_reading
    from langcost.model.checkpoint import default_checkpoint

    torch.set_num_threads(a.threads)
    path = a.model or str(default_checkpoint())
    res = calibrate_mask_reading(
        common.predictor(path, a.precision), a.data, a.split, a.episodes, a.seed, progress=not a.quiet
    )
    res["checkpoint"] = path
    if a.write:
        store_mask_reading(path, res["best"], res)
    common.write_json(res, a.json_out)
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        for r in res["readings"]:
            print(f"  low {r['low']:.2f} high {r['high']:.2f}: {r['success_rate']:.3f}")
        print(
            f"best (low, high) = {tuple(res['best'])}{' (written to ' + path + ')' if a.write else ''}; "
            f"{res['seconds']:.0f} s"
        )
    return 0
