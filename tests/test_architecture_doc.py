"""docs/architecture.md walks one correction through the code by name: every name it mentions must exist."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"
NAME = re.compile(r"`((?:langcost|services)(?:\.[A-Za-z_][A-Za-z0-9_]*)+)`")


def resolve(dotted: str) -> object:
    """The object a dotted name means: the longest importable module, then attributes of it."""
    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj: object = importlib.import_module(".".join(parts[:k]))
        except ModuleNotFoundError:
            continue
        for attr in parts[k:]:
            obj = getattr(obj, attr)  # AttributeError names what the page gets wrong
        return obj
    raise ModuleNotFoundError(dotted)


def test_every_name_the_walkthrough_mentions_exists() -> None:
    names = sorted(set(NAME.findall(DOC.read_text(encoding="utf-8"))))
    assert len(names) >= 30  # the walk names the code it passes, step by step
    missing = []
    for dotted in names:
        try:
            resolve(dotted)
        except (ImportError, AttributeError) as e:
            missing.append(f"{dotted}: {e}")
    assert not missing, missing


def test_a_name_that_does_not_exist_is_caught() -> None:
    try:
        resolve("langcost.stack.inference_step.InferenceCore.no_such_step")
    except AttributeError:
        return
    raise AssertionError("a missing attribute resolved")
