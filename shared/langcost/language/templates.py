"""Templated instructions: phrasings per instruction type, referring expressions per object.

A phrasings file is JSON ``{"templates": {TYPE: ["... {object} ...", ...]},
"objects": {OBJECT: ["...", ...]}}``. The default set trains the model;
``unseen.json`` and ``heldout.json`` hold phrasings and expressions never used in training or in any choice
(``heldout.json``: 156 phrasings over the 13 types and four new expressions per object, written before the
intent reader was built).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from langcost.world.objects import OBJECTS
from langcost.world.scene import INSTRUCTION_TYPES


@dataclass(frozen=True)
class Instruction:
    text: str
    type: str
    object: str | None
    template_id: int
    expression_id: int  # -1 when the template names no object


@dataclass(frozen=True)
class Phrasings:
    templates: dict[str, list[str]]
    objects: dict[str, list[str]]
    name: str = "default"

    def __post_init__(self) -> None:
        for t, lst in self.templates.items():
            if t not in INSTRUCTION_TYPES:
                raise ValueError(f"templates: unknown instruction type {t!r} (known: {', '.join(INSTRUCTION_TYPES)})")
            if not lst:
                raise ValueError(f"templates.{t}: needs at least one phrasing")
        for o, lst in self.objects.items():
            if o not in OBJECTS:
                raise ValueError(f"objects: unknown object {o!r} (known: {', '.join(OBJECTS)})")
            if not lst:
                raise ValueError(f"objects.{o}: needs at least one expression")

    def make(self, type_: str, obj: str | None, rng: np.random.Generator) -> Instruction:
        """A seeded choice of phrasing and referring expression."""
        if type_ not in self.templates:
            raise KeyError(f"no phrasings for instruction type {type_!r}")
        tid = int(rng.integers(len(self.templates[type_])))
        template = self.templates[type_][tid]
        if "{object}" in template:
            if obj is None:
                raise ValueError(f"template {template!r} needs an object")
            eid = int(rng.integers(len(self.objects[obj])))
            return Instruction(template.format(object=self.objects[obj][eid]), type_, obj, tid, eid)
        return Instruction(template, type_, obj, tid, -1)

    def all_texts(self) -> list[str]:
        out = []
        for lst in self.templates.values():
            for tpl in lst:
                if "{object}" in tpl:
                    out += [tpl.format(object=e) for exprs in self.objects.values() for e in exprs]
                else:
                    out.append(tpl)
        return sorted(set(out))


# the phrasings shipped with the package: the training set, and three never trained or chosen on
SHIPPED_PHRASINGS = ("default", "unseen", "heldout", "people_heldout")


def load_phrasings(path: str | Path | None = None) -> Phrasings:
    """Load a phrasings file; ``None`` gives the shipped training set."""
    if path is None:
        text = resources.files("langcost").joinpath("phrasings/default.json").read_text()
        name = "default"
    elif str(path) in SHIPPED_PHRASINGS:
        text = resources.files("langcost").joinpath(f"phrasings/{path}.json").read_text()
        name = str(path)
    else:
        text = Path(path).read_text()
        name = Path(path).stem
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"phrasings file {path}: not valid JSON ({exc})") from exc
    if not isinstance(raw, dict) or set(raw) - {"templates", "objects"}:
        raise ValueError(f"phrasings file {path}: expected keys 'templates' and 'objects'")
    return Phrasings(templates=dict(raw.get("templates", {})), objects=dict(raw.get("objects", {})), name=name)
