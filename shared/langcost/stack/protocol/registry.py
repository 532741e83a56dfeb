"""Which key carries which message, and what works on any message: decoding by type tag, plain dicts."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from langcost.stack.protocol.codec import Message, ProtocolError, _tname, unpack
from langcost.stack.protocol.messages import (
    Ack,
    CameraFrame,
    CaptureRequest,
    ClearRequest,
    Command,
    CorrectionInfo,
    CorrectReply,
    CorrectRequest,
    CostMaps,
    Counter,
    EnvList,
    EnvState,
    ErrorReply,
    GoalRequest,
    LanguageCostMsg,
    Observation,
    Preview,
    Removal,
    RemoveReply,
    RemoveRequest,
    ResetReply,
    ResetRequest,
    SceneInfo,
    SceneObject,
    Stats,
    Status,
)

# what each key carries: (payload of a put or of a get's query, payload of the reply)
KEY_MESSAGES: dict[str, tuple[type[Message] | None, type[Message] | None]] = {
    "state": (EnvState, None),
    "camera": (CameraFrame, None),
    "observation": (Observation, None),
    "cmd": (Command, None),
    "lcost": (LanguageCostMsg, None),
    "status": (Status, Status),
    "scene": (None, SceneInfo),
    "goal": (GoalRequest, Status),
    "costmap": (None, CostMaps),
    "correct": (CorrectRequest, CorrectReply),
    "reset": (ResetRequest, ResetReply),
    "capture": (CaptureRequest, EnvList),
    "clear": (ClearRequest, EnvList),
    "remove": (RemoveRequest, RemoveReply),
    "latest": (None, Observation),
    "alive": (None, None),
    "stats": (None, Stats),
}

MESSAGES: dict[str, type[Message]] = {
    cls.TYPE: cls
    for cls in (
        EnvState,
        CameraFrame,
        Observation,
        Command,
        LanguageCostMsg,
        CorrectionInfo,
        Status,
        CorrectRequest,
        Ack,
        Preview,
        CorrectReply,
        ErrorReply,
        SceneObject,
        SceneInfo,
        ResetRequest,
        ResetReply,
        CaptureRequest,
        EnvList,
        GoalRequest,
        ClearRequest,
        RemoveRequest,
        Removal,
        RemoveReply,
        CostMaps,
        Counter,
        Stats,
    )
}


def decode_any(data: bytes) -> Message:
    """Decode a payload of any known type (by its ``t`` tag)."""
    obj = unpack(data)
    if not isinstance(obj, dict):
        raise ProtocolError("payload", f"expected a map, got {_tname(obj)}")
    t = obj.get("t")
    if not isinstance(t, str) or t not in MESSAGES:
        raise ProtocolError("t", f"unknown message type {t!r}")
    return MESSAGES[t].decode(data)


def expect_empty(payload: bytes | None, what: str) -> None:
    """Queryables that take no payload reject one, so a client bug is not silently ignored."""
    if payload:
        raise ProtocolError("payload", f"{what} takes no payload, got {len(payload)} bytes")


def to_plain(msg: Message, arrays: Callable[[np.ndarray], Any] | None = None) -> dict[str, Any]:
    """A JSON-friendly dict of a message (arrays summarised by shape and dtype unless ``arrays`` is given)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(msg):
        v = getattr(msg, f.name)
        out[f.name] = _plain(v, arrays)
    return out


def _plain(v: Any, arrays: Callable[[np.ndarray], Any] | None) -> Any:
    if isinstance(v, Message):
        return to_plain(v, arrays)
    if isinstance(v, np.ndarray):
        return arrays(v) if arrays else {"dtype": v.dtype.name, "shape": list(v.shape)}
    if isinstance(v, tuple):
        return [_plain(x, arrays) for x in v]
    return v
