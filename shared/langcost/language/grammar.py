"""A generative grammar of corrections, for teaching the text side what people say.

The four templates per type in ``phrasings/default.json`` are what the cost
network was trained on; a person says something else. This grammar composes
a correction from parts (an opening, a motion verb, a relation, a referring
expression, a degree and a closing), in several word orders, so that each
type has thousands of distinct sentences, and makes the two kinds of text a
correction interface must refuse: requests that are not corrections, and
corrections about objects the system does not know.

Every part list is split by a fixed rule into a *train* share and a *dev*
share (every fifth entry is dev); ``generate(split="dev")`` composes only
from dev parts where a part has them, so the dev sentences use verbs,
relations and expressions the train sentences never contain. Model choices
are made on dev; the held-out phrasing files in ``phrasings/`` are never
read here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from langcost.instructions import DIRECTIONAL_TYPES, INSTRUCTION_TYPES, OBJECT_RELATIVE_TYPES, OBJECT_TYPES
from langcost.language.grammar_words import load_words
from langcost.language.train_words import TRAIN_ONLY
from langcost.world.objects import OBJECT_KEYS

OUT_OF_SCOPE = "none"  # the intent type of a text that is not a correction
INTENT_TYPES: tuple[str, ...] = INSTRUCTION_TYPES + (OUT_OF_SCOPE,)
NO_OBJECT = "-"  # the referent of a correction that names no object
UNKNOWN_OBJECT = "?"  # the referent of a correction about an object outside OBJECT_KEYS
REFERENTS: tuple[str, ...] = OBJECT_KEYS + (NO_OBJECT, UNKNOWN_OBJECT)


# the word lists, kept as data in phrasings/grammar_words.json (what each list is for: its "about")
WORDS = load_words()
OPENINGS: list[str] = WORDS["openings"]
CLOSINGS: list[str] = WORDS["closings"]
VERBS: list[str] = WORDS["verbs"]
ARTICLES: list[str] = WORDS["articles"]
RELATIONS: dict[str, list[str]] = WORDS["relations"]
SIDES: dict[str, list[str]] = WORDS["sides"]
DIRECTIONS: dict[str, dict[str, list[str]]] = WORDS["directions"]
DEGREES: list[str] = WORDS["degrees"]
VELOCITY: dict[str, list[str]] = WORDS["velocity"]
SPEEDY_CLOSINGS: tuple[str, ...] = tuple(WORDS["speedy_closings"])
SPEED_VERBS: list[str] = WORDS["speed_verbs"]
SPEED_GERUNDS: list[str] = WORDS["speed_gerunds"]
SPEED_DEGREES: list[str] = WORDS["speed_degrees"]
SPEED_NOUNS: list[str] = WORDS["speed_nouns"]
SPEED_POSSESSIVES: list[str] = WORDS["speed_possessives"]
SPEED_PARTS: dict[str, dict[str, list[str]]] = WORDS["speed_parts"]
STAY_AWAY: list[str] = WORDS["stay_away"]
EXPRESSIONS: dict[str, list[str]] = WORDS["expressions"]
COMPOSED: dict[str, dict[str, list[str]]] = WORDS["composed"]
UNKNOWN_OBJECTS: list[str] = WORDS["unknown_objects"]
_CHORES: list[str] = WORDS["chores"]
_QUESTIONS: list[str] = WORDS["questions"]
_CHATTER: list[str] = WORDS["chatter"]
_GIBBERISH: list[str] = WORDS["gibberish"]
_SKILLS: list[str] = WORDS["skills"]


def composed_expressions(obj: str, split: str, rng: np.random.Generator, n: int = 60) -> list[str]:
    """Up to ``n`` seeded referring expressions for ``obj`` from its split's colour, size, material, head and
    name parts."""
    parts = {k: _split(v, split, f"composed.{obj}.{k}") for k, v in COMPOSED[obj].items()}

    def pick(k: str) -> str:
        return parts[k][int(rng.integers(len(parts[k])))]

    out: set[str] = set()
    for _ in range(20 * n):  # small dev shares have fewer combinations than n
        if len(out) >= n:
            break
        r = rng.random()
        if r < 0.25:
            out.add(f"{pick('colour')} {pick('head')}")
        elif r < 0.4:
            out.add(f"{pick('size')} {pick('colour')} {pick('head')}")
        elif r < 0.5:
            out.add(f"{pick('colour')} {pick('material')} {pick('head')}")
        elif r < 0.7:
            out.add(f"{pick('head')} {pick('of')}")
        elif r < 0.8:
            out.add(f"{pick('colour')} {pick('head')} {pick('of')}")
        else:
            out.add(f"{pick('name')} {pick('head')}")
    return sorted(out)


def _split(items: Sequence[str], split: str, key: str | None = None) -> list[str]:
    """Every fifth entry is dev; ``all`` keeps everything. ``key`` names the part in
    :data:`~langcost.language.train_words.TRAIN_ONLY`, whose entries join train and all, never dev."""
    extra = [] if key is None or split == "dev" else list(TRAIN_ONLY.get(key, ()))
    if split == "all":
        return list(items) + extra
    keep = [x for i, x in enumerate(items) if (i % 5 == 4) == (split == "dev")]
    return (keep or list(items)) + extra


@dataclass(frozen=True)
class Utterance:
    text: str
    type: str  # one of INTENT_TYPES
    referent: str  # one of REFERENTS


class Grammar:
    """Seeded sentences of every intent type from the train, dev or all parts."""

    def __init__(self, split: str = "train") -> None:
        if split not in ("train", "dev", "all"):
            raise ValueError(f"split: {split!r} is not train, dev or all")
        self.split = split
        s = lambda items, key: _split(items, split, key)  # noqa: E731
        self.openings, self.closings = s(OPENINGS, "openings"), s(CLOSINGS, "closings")
        self.verbs = s(VERBS, "verbs")
        self.relations = {t: s(v, f"relations.{t}") for t, v in RELATIONS.items()}
        self.sides = {t: s(v, f"sides.{t}") for t, v in SIDES.items()}
        self.directions = {t: {k: s(v, f"directions.{t}.{k}") for k, v in d.items()} for t, d in DIRECTIONS.items()}
        self.degrees, self.stay_away = s(DEGREES, "degrees"), s(STAY_AWAY, "stay_away")
        self.velocity = {t: s(v, f"velocity.{t}") for t, v in VELOCITY.items()}
        self.speed = {t: {k: s(v, f"speed.{t}.{k}") for k, v in d.items()} for t, d in SPEED_PARTS.items()}
        self.speed_verbs, self.speed_gerunds = s(SPEED_VERBS, "speed_verbs"), s(SPEED_GERUNDS, "speed_gerunds")
        self.speed_degrees, self.speed_nouns = s(SPEED_DEGREES, "speed_degrees"), s(SPEED_NOUNS, "speed_nouns")
        self.unhurried_closings = [c for c in self.closings if c not in SPEEDY_CLOSINGS] or [""]
        rng = np.random.default_rng({"train": 0, "dev": 1, "all": 2}[split])
        self.expressions = {
            o: s(v, f"expressions.{o}") + composed_expressions(o, split, rng) for o, v in EXPRESSIONS.items()
        }
        self.unknown = s(UNKNOWN_OBJECTS, "unknown")
        self.out_of_scope = (
            s(_CHORES, "chores") + s(_QUESTIONS, "questions") + s(_CHATTER, "chatter") + s(_GIBBERISH, "gibberish")
        )
        self.skills = s(_SKILLS, "skills")

    # ---- parts -------------------------------------------------------------
    @staticmethod
    def _pick(rng: np.random.Generator, items: Sequence[str]) -> str:
        return items[int(rng.integers(len(items)))]

    def _frame(self, rng: np.random.Generator, core: str, closings: Sequence[str] | None = None) -> str:
        text = self._pick(rng, self.openings) + core + self._pick(rng, closings or self.closings)
        text = " ".join(text.split())
        r = rng.random()
        if r < 0.15:
            text = text.lower()
        elif r < 0.3:
            text = text[:1].upper() + text[1:]
        return text

    def _object_phrase(self, rng: np.random.Generator, obj: str | None) -> str:
        name = self._pick(rng, self.unknown if obj is None else self.expressions[obj])
        article = self._pick(rng, ARTICLES)
        return article + name

    def _relation_core(self, rng: np.random.Generator, type_: str, obj_phrase: str) -> str:
        r = rng.random()
        verb = self._pick(rng, self.verbs)
        if r < 0.55:
            return f"{verb} {self._pick(rng, self.relations[type_])} {obj_phrase}"
        side = self._pick(rng, self.sides[type_])
        bare = obj_phrase.split(" ", 1)[1] if obj_phrase.startswith(("the ", "that ", "this ")) else obj_phrase
        if r < 0.8:
            return f"{verb} to the {side} of {obj_phrase}"
        if r < 0.9:
            return f"{verb} to the {bare}'s {side}"
        return f"the {side} of {obj_phrase}"  # a terse fragment

    def _directional_core(self, rng: np.random.Generator, type_: str) -> str:
        d = self.directions[type_]
        if rng.random() < 0.2:
            return self._pick(rng, d["verb"]) + " " + self._pick(rng, self.degrees).strip()
        degree = self._pick(rng, self.degrees)
        adv = self._pick(rng, d["adv"])
        r = rng.random()
        if r < 0.6:
            return f"{self._pick(rng, self.verbs)} {degree}{adv}"
        if r < 0.85:
            return f"{degree}{adv}" if degree else f"{adv} a bit"
        return f"{self._pick(rng, self.verbs)} {adv} {degree}".strip()

    def _speed_core(self, rng: np.random.Generator, type_: str) -> str:
        """A speed correction: a fixed phrase, or composed from a comparative, a change of a speed noun, a
        complaint ("you're going too fast") or a prohibition ("don't rush")."""
        parts, pick = self.speed[type_], lambda items: self._pick(rng, items)
        r = rng.random()
        if r < 0.3:
            return pick(self.velocity[type_])
        comparative = pick(parts["comparative"])
        degree = "" if comparative.startswith(("at ", "with ")) else pick(self.speed_degrees)  # not "far at a pace"
        if r < 0.55:
            return f"{pick(self.speed_verbs)} {degree}{comparative}"
        if r < 0.65:
            return f"{degree}{comparative}"
        if r < 0.8:
            noun = pick(SPEED_POSSESSIVES) + pick(self.speed_nouns)
            return f"{pick(parts['change'])} {noun}" + pick(["", "", " a bit", " a little", " a lot", " some"])
        if r < 0.9:
            too = pick(parts["too"])
            if rng.random() < 0.6:
                subject, gerund = pick(["you are", "you're"]), pick(self.speed_gerunds)
                return f"{subject} {gerund} {pick(['', 'way ', 'much ', 'a bit '])}too {too}"
            adjectives = [w for w in parts["too"] if not w.endswith("ly") or w == "leisurely"] or parts["too"]
            opener = pick(["that is", "that's", "this is", "it is", ""])
            return f"{opener} too {pick(adjectives)}".strip()
        dont = pick(parts["dont"])
        return pick(
            [
                f"don't {dont}",
                f"stop {dont.removesuffix('e')}ing" if " " not in dont else f"don't {dont}",
                f"no need to {dont}",
                f"do not {dont}",
            ]
        )

    # ---- sentences ---------------------------------------------------------
    def sample(self, rng: np.random.Generator, type_: str, obj: str | None = None) -> Utterance:
        """One sentence of ``type_``; ``obj`` None on an object type names an unknown object."""
        if type_ in OBJECT_RELATIVE_TYPES:
            core = self._relation_core(rng, type_, self._object_phrase(rng, obj))
        elif type_ == "stay_away":
            core = f"{self._pick(rng, self.stay_away)} {self._object_phrase(rng, obj)}"
        elif type_ in DIRECTIONAL_TYPES:
            core = self._directional_core(rng, type_)
        elif type_ in VELOCITY:
            core = self._speed_core(rng, type_)
        elif type_ == OUT_OF_SCOPE:
            return Utterance(self._frame(rng, self._out_of_scope_core(rng)), OUT_OF_SCOPE, NO_OBJECT)
        else:
            raise ValueError(f"unknown intent type {type_!r}")
        referent = NO_OBJECT if type_ in DIRECTIONAL_TYPES or type_ in VELOCITY else (obj or UNKNOWN_OBJECT)
        # "slow down quickly" contradicts itself
        closings = self.unhurried_closings if type_ == "slower" else None
        return Utterance(self._frame(rng, core, closings), type_, referent)

    def _out_of_scope_core(self, rng: np.random.Generator) -> str:
        if rng.random() < 0.6:
            return self._pick(rng, self.out_of_scope)
        skill = self._pick(rng, self.skills)
        objs = [o for o in OBJECT_KEYS]
        return skill.format(
            o=self._pick(rng, self.expressions[self._pick(rng, objs)]),
            p=self._pick(rng, self.expressions[self._pick(rng, objs)]),
        )

    def corpus(
        self, n: int, seed: int, unknown_share: float = 0.12, out_of_scope_share: float = 0.12
    ) -> list[Utterance]:
        """``n`` sentences: the 13 types evenly, about ``unknown_share`` naming an unknown object, and
        ``out_of_scope_share`` that are not corrections."""
        rng = np.random.default_rng(seed)
        object_types = OBJECT_TYPES
        out = []
        for _ in range(n):
            r = rng.random()
            if r < out_of_scope_share:
                out.append(self.sample(rng, OUT_OF_SCOPE))
            elif r < out_of_scope_share + unknown_share:
                out.append(self.sample(rng, self._pick(rng, object_types), None))
            else:
                t = self._pick(rng, INSTRUCTION_TYPES)
                obj = self._pick(rng, OBJECT_KEYS) if t in object_types else None
                out.append(self.sample(rng, t, obj))
        return out
