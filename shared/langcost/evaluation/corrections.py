"""``langcost eval --mode single-correction|two-corrections|composition|generalisation``: the flags to a run.

The experiments live in :mod:`~langcost.evaluation.table1`, :mod:`~langcost.evaluation.composition` and
:mod:`~langcost.evaluation.generalisation`; this module only maps the command line onto them.
"""

from __future__ import annotations

import numpy as np

from langcost.config import WorldConfig
from langcost.evaluation.asking import AskBack, summarise_asking
from langcost.evaluation.composition import FORMER_RULES, CompositionRules, evaluate_composition
from langcost.evaluation.correction_runs import RunSettings
from langcost.evaluation.generalisation import evaluate_generalisation
from langcost.evaluation.speakers import ModelSpeaker, make_speaker
from langcost.evaluation.table1 import evaluate_corrections
from langcost.language.templates import load_phrasings

CORRECTION_MODES = ("single-correction", "two-corrections", "composition", "generalisation")
CORRECTION_SUITES = ("hard", "all")


def run_corrections_mode(
    mode: str,
    data: str,
    split: str,
    suite: str | None = None,
    model: str | None = None,
    phrasings: str | None = None,
    seed: int = 0,
    max_episodes: int = 0,
    world_kind: str = "2d",
    precision: str = "auto",
    rows: bool = False,
    progress: bool = True,
    former_rules: bool = False,
    ask_back: bool = False,
) -> dict:
    """One corrections experiment as ``langcost eval`` runs it.

    ``suite`` matters to single- and two-corrections only: ``hard`` (the default) or ``all``; the
    correction tables have no solvable-only column, so ``solvable`` is an error rather than a silent
    change of suite. ``former_rules`` is composition's only (:data:`~langcost.evaluation.composition.FORMER_RULES`).
    ``ask_back``: the model's unsure readings are asked back and the simulated user answers
    (``evaluation/asking.py``); the JSON adds ``asking``.
    """
    if mode not in CORRECTION_MODES:
        raise ValueError(f"--mode {mode}: not a corrections mode ({', '.join(CORRECTION_MODES)})")
    if former_rules and mode != "composition":
        raise ValueError(f"--former-rules: only composition has user rules to change, not {mode}")
    suite = suite or "hard"
    if mode in ("single-correction", "two-corrections") and suite not in CORRECTION_SUITES:
        raise ValueError(f"--suite {suite}: {mode} runs over the hard episodes or all of them (--suite hard or all)")
    wcfg = WorldConfig()
    speaker = make_speaker(model, wcfg, precision)
    phr = load_phrasings(phrasings) if phrasings else None
    if ask_back:
        if not isinstance(speaker, ModelSpeaker):
            raise ValueError("--ask-back: the oracle reads no text, so it has nothing to ask back")
        speaker.ask_back = AskBack(phr or load_phrasings(), np.random.default_rng([seed, 1]))
    run = RunSettings(seed=seed, max_episodes=max_episodes, world=wcfg, progress=progress, world_kind=world_kind)
    if mode in ("single-correction", "two-corrections"):
        res = evaluate_corrections(speaker, data, 1 if mode == "single-correction" else 2, split, suite, phr, run)
    elif mode == "composition":
        rules = FORMER_RULES if former_rules else CompositionRules()
        res = evaluate_composition(speaker, data, split, phr, run, rules=rules)
    else:
        res = evaluate_generalisation(speaker, data, split, run)
    if speaker_asks := getattr(speaker, "ask_back", None):
        res["ask_back"] = True
        res["asking"] = summarise_asking(speaker_asks.exchanges)
    if not rows:
        res.pop("rows", None)
    return res
