"""Whether a correction applies in one environment, from what that environment's camera shows.

A broadcast reaches scenes that differ: "go to the left of the bleach" means
something where a bleach bottle is in view and nothing elsewhere. The reading
of the text (``intent.py``) names the object; perception names the objects in
each frame (``perception/objects.py``); a correction about an object is
applied only where the two meet, and refused with the reason everywhere else.
"""

from __future__ import annotations

from collections.abc import Sequence

from langcost.language.intent import Intent

OBJECT_NAMES = {"cheezit": "Cheez-It box", "bleach": "bleach bottle", "spam": "Spam can", "mustard": "mustard bottle"}


def describe(intent: Intent) -> str:
    """A short human reading of an intent, for acks and logs: ``left_of bleach`` or ``slower``."""
    return intent.type if intent.object is None else f"{intent.type} {intent.object}"


def ground(intent: Intent, objects_in_view: Sequence[str]) -> str | None:
    """None when the correction applies where ``objects_in_view`` are seen; otherwise why not."""
    if not intent.ok:
        return intent.error
    if intent.object is not None and intent.object not in objects_in_view:
        return f"no {OBJECT_NAMES.get(intent.object, intent.object)} in view"
    return None
