"""The simulated user's side of "did you mean ...?": how a person answers a correction asked back.

When the service refuses a reading only because it is unsure, it proposes the reading it would apply. A person
who meant that says yes (the service then applies exactly the proposal); one who meant something else says the
correction again in other words. ``converse`` plays that exchange for one task, through the same reader the
service uses, and counts what it took: utterances, questions, and whether the proposals were right.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from langcost.language.grammar import NO_OBJECT
from langcost.language.intent import Intent
from langcost.language.templates import Phrasings

MAX_UTTERANCES = 3  # a person says a correction at most this many times before giving up


@dataclass(frozen=True)
class Exchange:
    """What one task's correction became after asking back: the words and reading that apply (or are refused)."""

    text: str  # the last words said
    intent: Intent | None  # the reading those words got (a confirmed proposal is ok)
    utterances: int = 1  # corrections said (a "yes" is not one)
    questions: int = 0  # times the service asked back
    right_proposals: int = 0  # of those, proposals that were what the user meant
    confirmed: bool = False  # the reading that applies is a proposal the user said yes to

    def as_row(self) -> dict:
        return {
            "utterances": self.utterances,
            "questions": self.questions,
            "right_proposals": self.right_proposals,
            "confirmed": self.confirmed,
        }


def meant(type_: str, obj: str | None) -> tuple[str, str]:
    """The reading a task's user means, in the reader's terms."""
    return (type_, obj or NO_OBJECT)


def converse(
    text: str,
    intent: Intent | None,
    wanted: tuple[str, str],
    read: Callable[[str], Intent | None],
    rephrase: Callable[[], str],
    max_utterances: int = MAX_UTTERANCES,
) -> Exchange:
    """Play the exchange for one correction: confirm a right proposal, say a wrong one again in other words."""
    utterances, questions, right = 1, 0, 0
    while intent is not None and intent.unsure:
        questions += 1
        if intent.proposal == wanted:
            right += 1
            return Exchange(text, intent.proposed(), utterances, questions, right, True)
        if utterances >= max_utterances:
            break
        text = rephrase()
        intent = read(text)
        utterances += 1
    return Exchange(text, intent, utterances, questions, right)


@dataclass
class AskBack:
    """An evaluation's simulated user: its other words come from ``phrasings``; ``exchanges`` fills per task."""

    phrasings: Phrasings
    rng: np.random.Generator
    exchanges: list[Exchange] = field(default_factory=list)

    def rephraser(self, type_: str, obj: str | None, said: str) -> Callable[[], str]:
        """Other words for the same correction: a phrasing not said yet in this exchange, where one exists."""
        used = {said}

        def again() -> str:
            for _ in range(20):
                text = self.phrasings.make(type_, obj, self.rng).text
                if text not in used:
                    break
            used.add(text)
            return text

        return again


def summarise_asking(exchanges: list[Exchange]) -> dict:
    """The figures asking back is judged by: how often it asked, how often its proposal was right, and the cost.

    One exchange is one correction a user set out to say (a task's, in goal-as-language and grounding; each
    correction of an episode in the corrections modes), so ``utterances_per_task`` is per such correction.
    """
    questions = sum(e.questions for e in exchanges)
    right = sum(e.right_proposals for e in exchanges)
    return {
        "exchanges": len(exchanges),
        "asked": sum(e.questions > 0 for e in exchanges),
        "questions": questions,
        "right_proposal_share": right / questions if questions else None,
        "confirmed": sum(e.confirmed for e in exchanges),
        "utterances_per_task": sum(e.utterances for e in exchanges) / len(exchanges) if exchanges else 0.0,
    }
