"""The grammar's word lists, read once from ``phrasings/grammar_words.json`` and checked on the way in.

Words are data: a new verb or a new way of naming the bleach is a line in the JSON file, not a code change. Each
section has a fixed shape (a list of strings, a map of lists, or a map of maps of lists) and the file's
``about`` says what each is for; a file that breaks a shape fails at import, naming the section.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Any

WORDS_FILE = Path(__file__).resolve().parent.parent / "phrasings" / "grammar_words.json"

# section -> nesting depth of maps above its lists (0: a list of strings)
SHAPES: dict[str, int] = {
    "openings": 0,
    "closings": 0,
    "verbs": 0,
    "articles": 0,
    "relations": 1,
    "sides": 1,
    "directions": 2,
    "degrees": 0,
    "velocity": 1,
    "speedy_closings": 0,
    "speed_verbs": 0,
    "speed_gerunds": 0,
    "speed_degrees": 0,
    "speed_nouns": 0,
    "speed_possessives": 0,
    "speed_parts": 2,
    "stay_away": 0,
    "expressions": 1,
    "composed": 2,
    "unknown_objects": 0,
    "chores": 0,
    "questions": 0,
    "chatter": 0,
    "gibberish": 0,
    "skills": 0,
}


def _check(value: Any, depth: int, path: str) -> None:
    if depth == 0:
        if not isinstance(value, list) or not value or not all(isinstance(w, str) for w in value):
            raise ValueError(f"{WORDS_FILE.name}: {path} must be a non-empty list of strings")
        return
    if not isinstance(value, dict) or not value:
        raise ValueError(f"{WORDS_FILE.name}: {path} must be a non-empty map")
    for k, v in value.items():
        _check(v, depth - 1, f"{path}.{k}")


@functools.cache
def load_words(path: Path = WORDS_FILE) -> dict[str, Any]:
    """Every section of the word file, checked against :data:`SHAPES` (a missing or extra section is an error)."""
    data = json.loads(path.read_text(encoding="utf-8"))
    if not isinstance(data, dict):
        raise ValueError(f"{path.name}: expected a JSON object")
    sections = {k: v for k, v in data.items() if k != "about"}
    missing, extra = sorted(set(SHAPES) - set(sections)), sorted(set(sections) - set(SHAPES))
    if missing or extra:
        raise ValueError(f"{path.name}: missing sections {missing}, unknown sections {extra}")
    for name, depth in SHAPES.items():
        _check(sections[name], depth, name)
    return sections
