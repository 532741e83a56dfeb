"""The service inbox: what a worker that only sees the latest sample still reports."""

from __future__ import annotations

import logging
from dataclasses import dataclass

from langcost.stack import protocol
from langcost.stack.runtime import BadInput, Counters, Inbox


@dataclass
class _Payload:
    data: bytes

    def to_bytes(self) -> bytes:
        return self.data


@dataclass
class _Sample:
    key_expr: str
    payload: _Payload


def _inbox() -> tuple[Inbox, Counters]:
    counters = Counters()
    return Inbox(counters, BadInput(logging.getLogger("test-inbox"), counters)), counters


def _state(env: int, tick: int) -> bytes:
    return protocol.EnvState(env=env, tick=tick, stamp=1.0, position=(0.1, 0.2), velocity=(0.0, 0.0)).encode()


def test_a_malformed_sample_pushed_out_unhandled_is_still_counted() -> None:
    inbox, counters = _inbox()
    cb = inbox.sample_callback("state", depth=1, check=protocol.EnvState)
    key = protocol.key("state", env=1)
    cb(_Sample(key, _Payload(b"\x93not a state")))
    cb(_Sample(key, _Payload(_state(1, 5))))  # the junk is superseded before the worker takes anything
    items = inbox.take(0.1)
    assert [protocol.EnvState.decode(i.payload).tick for i in items] == [5]
    assert counters.get("bad_input:state") == 1


def test_a_valid_superseded_sample_is_not_bad_input_and_unchecked_slots_decode_nothing() -> None:
    inbox, counters = _inbox()
    checked = inbox.sample_callback("state", depth=1, check=protocol.EnvState)
    unchecked = inbox.sample_callback("camera", depth=1)
    for tick in range(3):
        checked(_Sample(protocol.key("state", env=2), _Payload(_state(2, tick))))
        unchecked(_Sample(protocol.key("camera", env=2), _Payload(b"junk")))
    assert len(inbox.take(0.1)) == 2
    assert counters.get("bad_input:state") == 0
    assert counters.get("bad_input:camera") == 0  # left to the worker, which sees only the latest
