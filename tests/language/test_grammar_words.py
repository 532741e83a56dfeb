"""The grammar's word lists are data: the shipped file loads, and a broken one fails naming what is wrong."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from langcost.language import grammar
from langcost.language.grammar_words import SHAPES, WORDS_FILE, load_words


def test_the_shipped_word_file_has_every_section_the_grammar_reads() -> None:
    words = load_words()
    assert set(words) == set(SHAPES)
    assert grammar.VERBS is words["verbs"] and "bleach" in grammar.EXPRESSIONS
    assert all(isinstance(w, str) for w in grammar.SPEEDY_CLOSINGS)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.pop("verbs"), r"missing sections \['verbs'\]"),
        (lambda d: d.update(adverbs=["x"]), r"unknown sections \['adverbs'\]"),
        (lambda d: d.update(verbs=[]), "verbs must be a non-empty list of strings"),
        (lambda d: d["relations"].update(left_of=[3]), "relations.left_of must be a non-empty list of strings"),
        (lambda d: d.update(composed=["bottle"]), "composed must be a non-empty map"),
    ],
)
def test_a_broken_word_file_is_refused_naming_the_section(tmp_path: Path, change, message: str) -> None:  # type: ignore[no-untyped-def]
    data = json.loads(WORDS_FILE.read_text(encoding="utf-8"))
    change(data)
    bad = tmp_path / "words.json"
    bad.write_text(json.dumps(data), encoding="utf-8")
    with pytest.raises(ValueError, match=message):
        load_words(bad)
