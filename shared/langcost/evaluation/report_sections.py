"""The report's grounding, composition, generalisation and Franka sections: each runs its evaluation, saves
its JSON and renders its part of REPORT.md through the report it is given."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from langcost.evaluation import composition, generalisation, speakers, table1
from langcost.evaluation.correction_runs import RunSettings
from langcost.evaluation.report_render import (
    PAPER_TABLE1,
    PAPER_TABLE4,
    TABLE4_LABELS,
    Section,
    causes_before_after,
    command_line,
    composition_panels,
    md_table,
    pct,
    table4_what,
)
from langcost.language.templates import load_phrasings

if TYPE_CHECKING:  # the report that runs these sections; it imports this module
    from langcost.evaluation.report import Report


def composition_section(rep: Report, speaker: object) -> Section:
    t0 = time.time()
    n = rep.cfg.composition_episodes
    kept: list[tuple] = []
    res = composition.evaluate_composition(  # type: ignore[arg-type]
        speaker, rep.data, rep.cfg.split, run=RunSettings(seed=rep.cfg.seed, max_episodes=n), keep=kept
    )
    rep.save_json("composition", res)
    rep.figure(
        "composed_episodes.png",
        composition_panels(kept, rep.cfg.panels, rep.world),
        "Composed episodes: the scene and the constraint's predicted map (slower: flat; stay_away: the push away "
        "from the object), the trajectory (white), each directive's goal (yellow where reached, red where not), "
        "the start (grey) and the task goal (green).",
    )
    rows = [
        [
            "all",
            str(res["episodes"]),
            pct(res["success_rate"]),
            pct(res["sequence_success_rate"]),
            pct(res["constraint_effect_rate"]),
            pct(res["sequence_success_rate_without_constraint"]),
        ]
    ]
    for c, v in res["by_constraint"].items():
        rows.append(
            [
                c,
                str(v["episodes"]),
                pct(v["success_rate"]),
                pct(v["sequence_success_rate"]),
                pct(v["constraint_effect_rate"]),
                "",
            ]
        )
    body = (
        res["definition"]
        + ". The paper shows this qualitatively (Fig. 7, Discussion); it reports no number.\n\n"
        + md_table(
            [
                "constraint",
                "episodes",
                "success",
                "directives in order + goal",
                "constraint effect",
                "in order without the constraint",
            ],
            rows,
        )
    )
    former = composition.evaluate_composition(  # type: ignore[arg-type]
        speaker,
        rep.data,
        rep.cfg.split,
        run=RunSettings(seed=rep.cfg.seed, max_episodes=n),
        rules=composition.FORMER_RULES,
    )
    rep.save_json("composition-former-rules", former)
    body += "\n\n" + causes_before_after(former, res)
    flags = rep.eval_flags(n)
    return Section(
        "Composition in time with a constraint (Fig. 7)",
        body,
        [
            command_line("eval", "--mode", "composition", *flags, *extra, "--json", f"{name}.json")
            for name, extra in (("composition", []), ("composition-former-rules", ["--former-rules"]))
        ],
        time.time() - t0,
    )


def grounding_section(rep: Report, predictor: object) -> Section:
    from langcost.evaluation.grounding_eval import evaluate_grounding

    t0 = time.time()
    n = rep.cfg.grounding_pairs
    rows, cmds = [], []
    flags = rep.eval_flags(n)
    for label, name in (("training", None), ("held-out", "heldout")):
        res = evaluate_grounding(
            predictor,  # type: ignore[arg-type]
            rep.data,
            rep.cfg.split,
            phrasings=load_phrasings(name) if name else None,
            seed=rep.cfg.seed,
            max_episodes=n,
        )
        rep.save_json(f"grounding-{name or 'training'}", res)
        cases = res["by_case"]
        rows.append(
            [
                label,
                str(res["episodes"]),
                f"{pct(res['present_accepted'])} of {cases.get('present', 0)}",
                f"{pct(res['absent_refused'])} of {cases.get('absent', 0)}",
                f"{pct(res['out_of_scope_refused'])} of {cases.get('out_of_scope', 0)}",
                f"{pct(res['no_object_accepted'])} of {cases.get('no_object', 0)}",
            ]
        )
        cmds.append(command_line("eval", "--mode", "grounding", *flags, *(["--phrasings", name] if name else [])))
    body = (
        "Each (scene, text) pair is read as a broadcast would read it in one env: a text naming an object the "
        "scene holds must be applied, one naming an object it does not hold must be refused, and so must a "
        "text that is no correction (the shipped out-of-scope list). Decided from the rendered image and the "
        "text, never from the scene's object list.\n\n"
        + md_table(
            [
                "phrasings",
                "pairs",
                "named object present: applied",
                "named object absent: refused",
                "out of scope: refused",
                "no object named: applied",
            ],
            rows,
        )
    )
    return Section("Grounding: which envs a correction applies in", body, cmds, time.time() - t0)


def generalisation_section(rep: Report, speaker: object) -> Section:
    t0 = time.time()
    res = generalisation.evaluate_generalisation(
        speaker,  # type: ignore[arg-type]
        rep.data,
        rep.cfg.split,
        RunSettings(seed=rep.cfg.seed, max_episodes=rep.cfg.generalisation_episodes),
    )
    rep.save_json("generalisation", res)
    rows = []
    for key, v in res["table4"].items():
        paper = PAPER_TABLE4.get(key)
        ours = "not run" if not v["episodes"] else f"{v['successes']}/{v['episodes']} ({pct(v['success_rate'])})"
        rows.append([TABLE4_LABELS[key], ours, f"{paper[0]}/{paper[1]}" if paper else "–", table4_what(v)])
        held = rep.gal_heldout
        if key == "new_language" and held is not None and held["episodes"]:
            wins = sum(r["success"] for r in held["rows"])
            rows.append(
                [
                    "New language, goal-as-language",
                    f"{wins}/{held['episodes']} ({pct(held['success_rate'])})",
                    f"{paper[0]}/{paper[1]}" if paper else "–",
                    "held-out phrasings said from the start, no corrector's waypoint (the Table III section)",
                ]
            )
    body = (
        f"Protocol: {res['protocol']} (the paper's Table IV is on the real robot). Unseen poses: "
        f"{res['table4']['unseen_poses']['note']}; the Franka section below has them.\n\n"
        + md_table(["generalisation", "ours", "paper", "what"], rows)
    )
    flags = rep.eval_flags(rep.cfg.generalisation_episodes)
    return Section(
        "Generalisation (Table IV, 2-D)",
        body,
        [command_line("eval", "--mode", "generalisation", *flags)],
        time.time() - t0,
    )


def franka_section(rep: Report, speaker: object) -> Section:
    """The same protocols in the pybullet Panda world: the model sees its camera, the planner its height mask."""
    from langcost.evaluation.language_eval import evaluate_goal_as_language

    t0 = time.time()
    n = rep.cfg.franka_episodes
    base = [
        "--split",
        rep.cfg.split,
        "--data",
        rep.data,
        "--seed",
        rep.cfg.seed,
        "--world",
        "franka",
        *rep.model_flag(),
    ]
    flags = [*base, "--max-episodes", n] if n else base
    cmds, parts = [], []
    # the model for this camera: a shipped speaker's franka.pt, else the speaker's own checkpoint
    predictor = speaker.predictor_for("franka") if isinstance(speaker, speakers.ModelSpeaker) else None
    if predictor is not None:
        gal = evaluate_goal_as_language(
            predictor,
            rep.data,
            rep.cfg.split,
            "solvable",
            seed=rep.cfg.seed,  # type: ignore[arg-type]
            max_episodes=n or 60,
            world_kind="franka",
        )
        rep.save_json("franka-goal-as-language", gal)
        two_d = rep.json.get("goal-as-language-solvable")
        parts.append(
            f"Goal-as-language on the Franka camera, {gal['episodes']} seeded solvable episodes: "
            f"**{pct(gal['success_rate'])}** (2-D, this report: {pct(two_d['success_rate']) if two_d else '–'})."
        )
        cmds.append(
            command_line("eval", "--mode", "goal-as-language", "--suite", "solvable", *base, "--max-episodes", n or 60)
        )
    franka = RunSettings(seed=rep.cfg.seed, max_episodes=n, world_kind="franka")
    t1 = table1.evaluate_corrections(speaker, rep.data, 2, rep.cfg.split, "hard", run=franka)  # type: ignore[arg-type]
    rep.save_json("franka-table1-hard", t1)
    cmds.append(command_line("eval", "--mode", "two-corrections", "--suite", "hard", *flags))
    tab = t1["table1"]
    rows = [
        [label, pct(tab.get(key, {}).get("hard")), pct(PAPER_TABLE1.get(key, (None,))[0])]
        for key, label in (
            ("planner_rerun", "Planner (Franka, no correction)"),
            ("single_correction", "Single-correction"),
            ("two_corrections", "Two-corrections"),
        )
    ]
    parts.append(
        f"Table I on {t1['episodes']} hard episodes (the 2-D planner's failures, so the planner row is the Franka "
        "planner's own rate on them); the arm is solid against the objects: episodes with a link inside an object "
        f"{pct(t1['entered_object_rate'])}, episodes in which a step was refused for touching one "
        f"{pct(t1['contact_rate'])}.\n\n" + md_table(["", "Hard (Franka)", "paper Hard"], rows)
    )
    gen = generalisation.evaluate_generalisation(speaker, rep.data, rep.cfg.split, franka)  # type: ignore[arg-type]
    rep.save_json("franka-generalisation", gen)
    cmds.append(command_line("eval", "--mode", "generalisation", *flags))
    grows = []
    for key, v in gen["table4"].items():
        paper = PAPER_TABLE4.get(key)
        grows.append(
            [
                TABLE4_LABELS[key],
                f"{v['successes']}/{v['episodes']} ({pct(v['success_rate'])})" if v["episodes"] else "none",
                f"{paper[0]}/{paper[1]}" if paper else "–",
                table4_what(v),
            ]
        )
    parts.append(
        "Table IV in the Franka world (single correction on the hard episodes):\n\n"
        + md_table(["generalisation", "ours", "paper", "what"], grows)
    )
    return Section("The Franka world (goal-as-language, Table I, Table IV)", "\n\n".join(parts), cmds, time.time() - t0)
