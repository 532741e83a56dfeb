"""The simulated user of asking back: yes to a right proposal, other words for a wrong one, never more than three
utterances, and a text that is not a correction never confirmed."""

from __future__ import annotations

import numpy as np

from langcost.evaluation.asking import AskBack, converse, meant, summarise_asking
from langcost.language.intent import Intent
from langcost.language.templates import load_phrasings


def unsure(text: str, proposal: tuple[str, str]) -> Intent:
    return Intent(text, proposal[0], "-", 0.9, 0.3, "not sure which object it names", proposal)


def test_a_right_proposal_is_confirmed_and_applies_exactly_it() -> None:
    ex = converse(
        "go left of the jug",
        unsure("go left of the jug", ("left_of", "bleach")),
        ("left_of", "bleach"),
        read=lambda t: None,
        rephrase=lambda: "never said",
    )
    assert ex.confirmed and ex.intent is not None and ex.intent.ok
    assert (ex.intent.type, ex.intent.referent) == ("left_of", "bleach")
    assert (ex.utterances, ex.questions, ex.right_proposals) == (1, 1, 1)


def test_a_wrong_proposal_is_said_again_in_other_words_at_most_three_times() -> None:
    said: list[str] = []

    def rephrase() -> str:
        said.append(f"try {len(said) + 1}")
        return said[-1]

    def read(text: str) -> Intent:
        return unsure(text, ("left_of", "mustard"))  # always the wrong object

    ex = converse("go left of the jug", read("go left of the jug"), ("left_of", "bleach"), read, rephrase)
    assert not ex.confirmed and ex.intent is not None and not ex.intent.ok
    assert (ex.utterances, ex.questions, ex.right_proposals) == (3, 3, 0) and said == ["try 1", "try 2"]
    sure = Intent("go to the left of the bleach", "left_of", "bleach", 0.9, 0.9)
    ex = converse(
        "go left of the jug",
        read("go left of the jug"),
        ("left_of", "bleach"),
        lambda t: sure,
        lambda: "go to the left of the bleach",
    )
    assert ex.intent is sure and not ex.confirmed and (ex.utterances, ex.questions) == (2, 1)
    s = summarise_asking([ex, converse("x", sure, ("left_of", "bleach"), read, rephrase)])
    assert s["asked"] == 1 and s["utterances_per_task"] == 1.5 and s["right_proposal_share"] == 0.0


def test_a_text_that_is_not_a_correction_is_never_confirmed() -> None:
    ex = converse(
        "make tea",
        unsure("make tea", ("slower", "-")),
        ("none", ""),
        read=lambda t: None,
        rephrase=lambda: "never said",
        max_utterances=1,
    )
    assert not ex.confirmed and ex.utterances == 1 and ex.questions == 1
    assert meant("slower", None) == ("slower", "-")


def test_other_words_differ_from_what_was_said() -> None:
    ask = AskBack(load_phrasings("heldout"), np.random.default_rng(0))
    first = load_phrasings("heldout").make("left_of", "bleach", np.random.default_rng(1)).text
    again = ask.rephraser("left_of", "bleach", first)
    texts = [again() for _ in range(5)]
    assert first not in texts and len(set(texts)) == 5
