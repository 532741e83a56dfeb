"""Which key carries which message, and what works on any message: decoding by type tag, plain dicts."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

import langcost.stack.protocol.messages as m
from langcost.stack.protocol.codec import Message, ProtocolError, _tname, unpack

# what each key carries: (payload of a put or of a get's query, payload of the reply)
KEY_MESSAGES: dict[str, tuple[type[Message] | None, type[Message] | None]] = {
    "state": (m.EnvState, None),
    "camera": (m.CameraFrame, None),
    "observation": (m.Observation, None),
    "cmd": (m.Command, None),
    "lcost": (m.LanguageCostMsg, None),
    "status": (m.Status, m.Status),
    "scene": (None, m.SceneInfo),
    "goal": (m.GoalRequest, m.Status),
    "costmap": (None, m.CostMaps),
    "correct": (m.CorrectRequest, m.CorrectReply),
    "reset": (m.ResetRequest, m.ResetReply),
    "capture": (m.CaptureRequest, m.EnvList),
    "clear": (m.ClearRequest, m.EnvList),
    "remove": (m.RemoveRequest, m.RemoveReply),
    "latest": (None, m.Observation),
    "alive": (None, None),
    "stats": (None, m.Stats),
}

MESSAGES: dict[str, type[Message]] = {
    cls.TYPE: cls
    for cls in (
        m.EnvState,
        m.CameraFrame,
        m.Observation,
        m.Command,
        m.LanguageCostMsg,
        m.CorrectionInfo,
        m.Status,
        m.CorrectRequest,
        m.Ack,
        m.Preview,
        m.CorrectReply,
        m.ErrorReply,
        m.SceneObject,
        m.SceneInfo,
        m.ResetRequest,
        m.ResetReply,
        m.CaptureRequest,
        m.EnvList,
        m.GoalRequest,
        m.ClearRequest,
        m.RemoveRequest,
        m.Removal,
        m.RemoveReply,
        m.CostMaps,
        m.Counter,
        m.Stats,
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
