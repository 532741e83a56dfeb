"""Compound corrections: the split into parts, with a stand-in reader and with the shipped one on held-out texts."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from langcost.language.compound import MAX_PARTS, split_parts, standing_order
from langcost.model.inference import CostPredictor

HELDOUT = Path(__file__).resolve().parents[2] / "shared" / "langcost" / "phrasings" / "compound_heldout.json"
KNOWN = {"go left", "go right", "slow down", "stay away from the spam", "go up"}


def reads(text: str) -> bool:
    return text in KNOWN


@pytest.mark.parametrize(
    "text,parts",
    [
        ("go left", ["go left"]),
        ("go left and then slow down", ["go left", "slow down"]),
        ("go left, then go right, then go up", ["go left", "go right", "go up"]),
        ("first go left; next slow down.", ["go left", "slow down"]),
        ("slow down and stay away from the spam", ["slow down", "stay away from the spam"]),  # both read
        ("go left of the red and white can", ["go left of the red and white can"]),  # "white can" does not
        ("go up. After that go right", ["go up", "go right"]),
        ("go left, then make me a coffee", ["go left", "make me a coffee"]),  # a sequence always splits
        ("", [""]),
    ],
)
def test_sequence_words_always_split_and_bare_joins_only_when_every_piece_reads(text: str, parts: list[str]) -> None:
    assert split_parts(text, reads) == parts


def test_a_run_on_text_stays_whole() -> None:
    text = ", then ".join(["go left"] * (MAX_PARTS + 1))
    assert split_parts(text, reads) == [text]


@pytest.fixture(scope="module")
def predictor() -> CostPredictor:
    return CostPredictor()


def test_held_out_compound_texts_split_and_read_part_by_part(predictor: CostPredictor) -> None:
    """Texts written apart from the splitter; every part's (type, object) must come out in order."""

    def reading(s: str) -> list | None:
        it = predictor.read(s)
        return [it.type, it.object] if it is not None and it.ok else None

    cases = json.loads(HELDOUT.read_text())["cases"]
    right = 0
    for c in cases:
        got = [reading(p) for p in split_parts(c["text"], lambda s: reading(s) is not None)]
        right += [g for g in got if g is not None] == c["parts"]
    print(f"compound held-out: {right} of {len(cases)} read part by part")
    assert right >= 0.85 * len(cases)


@pytest.mark.parametrize(
    "text,stripped,keep",
    [
        ("from now on, stay away from the mustard", "stay away from the mustard", True),
        ("always go slower", "go slower", True),
        ("keep clear of the spam for good.", "keep clear of the spam", True),
        ("go slower", "go slower", False),
        ("always", "always", False),  # nothing left to keep
    ],
)
def test_a_standing_order_is_read_as_keep(text: str, stripped: str, keep: bool) -> None:
    assert standing_order(text) == (stripped, keep)
