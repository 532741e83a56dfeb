"""The JSON bodies of the viewer's API, checked before anything goes on the network.

Each parser takes the decoded JSON and returns a typed request, or raises :class:`BadRequest` naming the
field, so a malformed call gets a 4xx that says what to fix and the stack never sees it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from langcost.config.stack import fmt_envs
from langcost.stack import protocol


class BadRequest(ValueError):
    """A request the API refuses; ``status`` is its HTTP code and ``field`` the offending field."""

    def __init__(self, field: str, message: str, status: int = 422) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field
        self.status = status

    def as_dict(self) -> dict[str, str]:
        return {"error": str(self), "field": self.field}


def _object(body: Any, allowed: Iterable[str]) -> dict[str, Any]:
    if not isinstance(body, dict):
        raise BadRequest("", f"the body must be a JSON object, got {type(body).__name__}", 400)
    unknown = sorted(set(body) - set(allowed))
    if unknown:
        raise BadRequest(unknown[0], f"unknown field (expected {', '.join(sorted(allowed))})")
    return body


def _bool(body: dict[str, Any], name: str) -> bool:
    v = body.get(name, False)
    if not isinstance(v, bool):
        raise BadRequest(name, f"must be true or false, got {v!r}")
    return v


def _envs(body: dict[str, Any], live: list[int] | None) -> list[int]:
    """``envs``: absent, null or [] for every live env; else a list of live env ids (duplicates dropped)."""
    v = body.get("envs")
    if v is None:
        return []
    if not isinstance(v, list) or not all(isinstance(e, int) and not isinstance(e, bool) for e in v):
        raise BadRequest("envs", f"must be a list of env ids (integers), got {v!r}"[:200])
    if len(v) > protocol.MAX_ENVS_PER_REQUEST:
        raise BadRequest("envs", f"{len(v)} envs, at most {protocol.MAX_ENVS_PER_REQUEST}")
    out = list(dict.fromkeys(v))
    if live is not None:
        unknown = [e for e in out if e not in set(live)]
        if unknown:
            raise BadRequest("envs", f"no live env {fmt_envs(unknown)} (live envs: {fmt_envs(live)})")
    return out


@dataclass(frozen=True)
class SayBody:
    text: str
    envs: list[int]
    preview: bool = False
    keep: bool = False


def parse_say(body: Any, live: list[int] | None) -> SayBody:
    """``{"text", "envs", "preview", "keep"}``: the arguments of ``lc-client say``."""
    b = _object(body, ("text", "envs", "preview", "keep"))
    if "text" not in b:
        raise BadRequest("text", "missing (the correction to say, e.g. 'go to the left of the bleach')")
    text = b["text"]
    if not isinstance(text, str):
        raise BadRequest("text", f"must be a string, got {type(text).__name__}")
    text = " ".join(text.split())
    if not text:
        raise BadRequest("text", "is empty")
    if len(text) > protocol.MAX_TEXT_CHARS:
        raise BadRequest("text", f"{len(text)} characters, at most {protocol.MAX_TEXT_CHARS}")
    preview, keep = _bool(b, "preview"), _bool(b, "keep")
    if preview and keep:
        raise BadRequest("keep", "a preview applies nothing, so there is nothing to keep")
    return SayBody(text, _envs(b, live), preview, keep)


@dataclass(frozen=True)
class ConfirmBody:
    id: str
    envs: list[int]


def parse_confirm(body: Any, live: list[int] | None) -> ConfirmBody:
    """``{"id", "envs"}``: ``lc-client confirm ID`` (yes to a say's "did you mean ...?")."""
    b = _object(body, ("id", "envs"))
    cid = b.get("id")
    if not isinstance(cid, str) or not cid:
        raise BadRequest("id", "missing (the id of the correction that was asked back, as its acks give it)")
    try:
        protocol.CORRECTION_ID.check(cid, "id")
    except protocol.ProtocolError as e:
        raise BadRequest("id", str(e)) from None
    return ConfirmBody(cid, _envs(b, live))


@dataclass(frozen=True)
class GoalBody:
    envs: list[int]
    goal: tuple[float, float] | None


def parse_goal(body: Any, live: list[int] | None) -> GoalBody:
    """``{"goal": [x, y] | null, "envs"}``: ``lc-client goal X Y`` (null: ``--unset``)."""
    b = _object(body, ("goal", "envs"))
    if "goal" not in b:
        raise BadRequest("goal", "missing ([x, y] in metres, or null to remove the task goal)")
    g = b["goal"]
    if g is None:
        return GoalBody(_envs(b, live), None)
    ok = (
        isinstance(g, list)
        and len(g) == 2
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in g)
    )
    if not ok:
        raise BadRequest("goal", f"must be [x, y] (two finite numbers, metres) or null, got {g!r}"[:200])
    return GoalBody(_envs(b, live), (float(g[0]), float(g[1])))


def parse_envs_only(body: Any, live: list[int] | None) -> list[int]:
    """``{"envs"}`` (``lc-client clear``); an empty body means every env."""
    return _envs(_object({} if body is None else body, ("envs",)), live)


@dataclass(frozen=True)
class ResetBody:
    envs: list[int]
    seed: int | None


def parse_reset(body: Any, live: list[int] | None) -> ResetBody:
    """``{"seed", "envs"}``: ``lc-client reset --seed S``; a null or absent seed keeps the current one."""
    b = _object({} if body is None else body, ("seed", "envs"))
    seed = b.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32):
        raise BadRequest("seed", f"must be an integer in [0, 2^32) or null, got {seed!r}"[:200])
    return ResetBody(_envs(b, live), seed)


def parse_env_query(values: list[str], live: list[int] | None) -> list[int]:
    """``?env=0&env=3`` of ``GET /api/status``."""
    try:
        envs = [int(v) for v in values]
    except ValueError:
        raise BadRequest("env", f"must be env ids (integers), got {values!r}"[:200]) from None
    return _envs({"envs": envs}, live)
