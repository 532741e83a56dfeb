"""The paper's Table I: goal reaching with one or two corrections, and goal-as-language beside them.

A two-corrections run also gives the single-correction row: an episode counts for it when it
succeeded before the second correction and within the single-correction budget (its trajectory up to
then is exactly that of a single-correction run). Solvable + Hard with ``--suite hard`` counts the
solvable episodes as the recorded planner evaluation did (success); ``--suite all`` runs them too.
``planner_rerun`` runs the same episodes once more with no one speaking: the planner is stochastic, so
a few hard episodes succeed on a second try, and this row says how much of a correction row is that.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path

from langcost.config import as_dict
from langcost.evaluation.correction_runs import (
    CorrectedEpisode,
    RunSettings,
    combined_rate,
    episode_row,
    load_planner_tasks,
    model_info,
    rate,
    run_corrections,
    subset,
)
from langcost.evaluation.speakers import ModelSpeaker, OracleSpeaker
from langcost.language.templates import Phrasings, load_phrasings
from langcost.worlds import fitted_tasks


def table1_rows(
    eps: list[CorrectedEpisode],
    counts: dict,
    suite: str,
    max_corrections: int,
    radius: float,
    rerun: list[CorrectedEpisode] | None = None,
) -> dict:
    """Table I rows measured by this run, keyed planner / planner_rerun / single_correction / two_corrections."""
    hard = [e for e in eps if not e.task.solvable]
    solv = [e for e in eps if e.task.solvable]
    table: dict[str, dict] = {
        "planner": {
            "hard": 0.0 if counts["hard"] else None,
            "solvable_plus_hard": counts["solvable"] / max(counts["episodes"], 1),
            "source": "recorded planner evaluation",
        }
    }
    if rerun is not None:
        rh = rate([e.success_with(0, radius) for e in rerun if not e.task.solvable])
        rs = rate([e.success_with(0, radius) for e in rerun if e.task.solvable])
        table["planner_rerun"] = {
            "hard": rh,
            "solvable_plus_hard": combined_rate(rh, counts, 1.0 if rs is None else rs),
        }
    names = {1: "single_correction", 2: "two_corrections"}
    for n in range(1, max_corrections + 1):
        h = rate([e.success_with(n, radius) for e in hard])
        s = rate([e.success_with(n, radius) for e in solv])
        entry = {
            "hard": h,
            "solvable_plus_hard": combined_rate(h, counts, 1.0 if s is None else s),
            "solvable_counted_as": "recorded" if suite == "hard" else "measured",
        }
        if n < max_corrections:
            entry["derived_from"] = f"{max_corrections}-correction run (success before correction {n + 1})"
        table[names.get(n, f"corrections_{n}")] = entry
    return table


def evaluate_corrections(
    speaker: ModelSpeaker | OracleSpeaker,
    data_dir: str | Path,
    max_corrections: int = 1,
    split: str = "test",
    suite: str = "hard",
    phrasings: Phrasings | None = None,
    run: RunSettings | None = None,
    rerun_planner: bool = True,
    keep: list | None = None,
) -> dict:
    """Table I's correction rows (see the module docstring); ``keep`` receives the CorrectedEpisodes."""
    t0 = time.time()
    run = run or RunSettings()
    wcfg, ccfg = run.world, run.corrector
    phr = phrasings or load_phrasings()
    tasks, counts = load_planner_tasks(data_dir, split, suite)
    tasks = subset(tasks, run.max_episodes, run.seed)
    tasks, dropped_for_arm = fitted_tasks(run.world_kind, tasks, world=wcfg)  # where the Panda's whole arm fits
    for i, t in enumerate(tasks):
        t.index = i
    speaker.use_world(run.world_kind)
    eps = run_corrections(
        tasks,
        speaker,
        phr,
        max_corrections,
        run.seed,
        wcfg,
        run.planner,
        corrector=ccfg,
        progress=run.progress,
        desc=f"{max_corrections}-correction ({suite})",
        world_kind=run.world_kind,
    )
    rerun = (
        run_corrections(
            tasks,
            speaker,
            phr,
            0,
            run.seed,
            wcfg,
            run.planner,
            corrector=ccfg,
            progress=run.progress,
            desc="planner rerun",
            world_kind=run.world_kind,
        )
        if rerun_planner
        else None
    )
    radius = wcfg.success_radius_m
    rows = [episode_row(e, radius, max_corrections) for e in eps]
    said = Counter(len(e.user.said) for e in eps)
    first_types = Counter(e.user.said[0].instruction.type for e in eps if e.user.said)
    by_first_type = {
        typ: {
            "episodes": n,
            "success_rate": rate(
                [r["success"] for r in rows if r["corrections"] and r["corrections"][0]["type"] == typ]
            ),
        }
        for typ, n in sorted(first_types.items())
    }
    if keep is not None:
        keep.extend(eps)
    return {
        "mode": {1: "single-correction", 2: "two-corrections"}.get(max_corrections, f"{max_corrections}-corrections"),
        "world": run.world_kind,
        "suite": suite,
        "split": split,
        "seed": run.seed,
        "data": str(data_dir),
        "phrasings": phr.name,
        **model_info(speaker),
        "budget": {
            "base_steps": wcfg.step_budget,
            "extra_steps_per_correction": ccfg.extra_steps,
            "rule": "budget = max(base, t_last_correction + extra)",
            "max_corrections": max_corrections,
        },
        "success_radius_m": radius,
        "corrector": as_dict(ccfg) | {"max_corrections": max_corrections},
        "split_counts": counts,
        "episodes": len(rows),
        "success_rate": rate([r["success"] for r in rows]) or 0.0,
        "table1": table1_rows(eps, counts, suite, max_corrections, radius, rerun),
        "corrections_said": {str(k): v for k, v in sorted(said.items())},
        "uncorrected_successes": sum(r["success"] and not r["corrections"] for r in rows),
        "entered_object_rate": rate([r["entered_object"] for r in rows]),
        "contact_rate": rate([r["contact"] for r in rows]),
        "tasks_dropped_arm_does_not_fit": dropped_for_arm,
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
    s = rate([r["success"] for r in goal_rows])
    n_solv = sum(
        1
        for r in json.loads((Path(data_dir) / "samples.json").read_text())
        if (split == "all" or r["split"] == split) and r["source"] == "demo"
    )
    comb = None
    if h is not None and s is not None:
        comb = (s * n_solv + h * counts["hard"]) / max(n_solv + counts["hard"], 1)
    elif s is not None:
        comb = s
    return {
        "hard": h,
        "solvable_plus_hard": comb,
        "solvable": s,
        "episodes": {"hard": hard["episodes"], "solvable": len(goal_rows)},
        "weights": {"solvable_demos": n_solv, "hard": counts["hard"]},
    }
