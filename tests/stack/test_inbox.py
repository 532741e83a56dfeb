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


class _Query:
    """What the inbox reads of a zenoh query, and whether it was finished (the ``with`` block's exit)."""

    def __init__(self, key_expr: str) -> None:
        self.key_expr, self.payload, self.finished = key_expr, None, False

    def __enter__(self) -> _Query:
        return self

    def __exit__(self, *exc: object) -> None:
        self.finished = True


def test_another_shards_query_is_finished_at_once_and_a_failing_check_keeps_the_query() -> None:
    inbox, _ = _inbox()
    mine = {protocol.key("status", env=1)}
    cb = inbox.query_callback("status", skip=lambda item: item.key not in mine)
    theirs, ours = _Query(protocol.key("status", env=7)), _Query(protocol.key("status", env=1))
    cb(theirs)
    cb(ours)
    assert theirs.finished and not ours.finished  # env 7's caller hears its own shard without waiting for this loop
    assert [item.key for item in inbox.take(0.0)] == [protocol.key("status", env=1)]

    def broken(item: object) -> bool:
        raise RuntimeError("no live envs yet")

    cb = inbox.query_callback("status", skip=broken)
    kept = _Query(protocol.key("status", env=7))
    cb(kept)
    assert not kept.finished and [item.query for item in inbox.take(0.0)] == [kept]  # the worker answers it
