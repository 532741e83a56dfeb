"""Compound corrections: "go left of the bleach and then slow down" as its parts, in order.

The split is rule-based and checked by the intent reader:

* a *sequence* word ("then", "and then", "after that", "afterwards", "next", ";", a full stop)
  always ends a part: the person said the parts come one after another;
* a bare "and" / "also" / "as well as" or a comma ends a part only when every piece it makes reads
  as a correction, so "the red and white can" or "up, a bit" stay one correction.

Each part is then read, grounded and applied on its own (``InferenceCore``): one that cannot be
understood is refused alone. Order matters only for goal directives: a part that comes after a
directive waits until that directive is done (control holds it meanwhile), so "go above the spam,
then to the right of the mustard" runs the two one after another; constraints before any directive
apply at once.
"""

from __future__ import annotations

import re
from collections.abc import Callable

MAX_PARTS = 8

_SEQUENCE = re.compile(
    r"\s*(?:[,;]?\s*\band\s+then\b|[,;]?\s*\bthen\b|[,;]?\s*\b(?:and\s+)?after\s+(?:that|this)\b|[,;]?\s*\bafterwards\b"
    r"|[,;]?\s*\bafter\s+which\b|[,;]\s*\bnext\b|;|\.(?=\s+\S))\s*,?\s*",
    re.I,
)
_JOIN = re.compile(r"\s*(?:,?\s*\band\s+also\b|,?\s*\bas\s+well\s+as\b|,?\s*\band\b|,?\s*\balso\b|,|\bplus\b)\s*", re.I)
_LEAD = re.compile(r"^(?:first(?:ly)?|firstly|to\s+start|next|finally|lastly|and|also|then|please)\b[\s,]*", re.I)
_TRAIL = re.compile(r"[\s,.;!]+$")
_KEEP_WORDS = (
    r"from\s+now\s+on|from\s+here\s+on|always|permanently|for\s+good|in\s+every\s+scene|whatever\s+happens"
    r"|for\s+the\s+rest\s+of\s+the\s+(?:run|session|day)"
)
_KEEP_LEAD = re.compile(rf"^\s*(?:{_KEEP_WORDS})\b\s*[,:]?\s*", re.I)
_KEEP_TAIL = re.compile(rf"\s*,?\s*\b(?:{_KEEP_WORDS})\s*[.!]*\s*$", re.I)


def standing_order(text: str) -> tuple[str, bool]:
    """``("stay away from the mustard", True)`` for "from now on, stay away from the mustard".

    A standing order is what ``say --keep`` asks for in words: its constraints survive a reset of
    the env and are grounded again in the new scene.
    """
    lead = _KEEP_LEAD.sub("", text, count=1)
    tail = _KEEP_TAIL.sub("", lead, count=1)
    return (tail, True) if tail != text and tail.strip() else (text, False)


def _clean(part: str) -> str:
    part = _TRAIL.sub("", part.strip())
    prev = None
    while prev != part:
        prev, part = part, _LEAD.sub("", part).strip()
    return part


def split_parts(text: str, reads: Callable[[str], bool]) -> list[str]:
    """The text's parts in order; ``[text]`` when it is one correction.

    ``reads(part)`` says whether a piece reads as a correction on its own; it decides the
    ambiguous joins (and, also, commas). At most ``MAX_PARTS`` parts; beyond that the text is kept
    whole, as a person rarely chains more and a run-on text is better refused as one.
    """
    pieces = [p for p in (_clean(s) for s in _SEQUENCE.split(text)) if p]
    parts: list[str] = []
    for piece in pieces:
        subs = [s for s in (_clean(x) for x in _JOIN.split(piece)) if s]
        if len(subs) > 1 and all(reads(s) for s in subs):
            parts.extend(subs)
        else:
            parts.append(piece)
    if len(parts) <= 1 or len(parts) > MAX_PARTS:
        return [text]
    return parts
