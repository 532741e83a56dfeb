"""One stack over two shards: each sim + perception + control runs half the envs; one inference serves all.

Real processes on loopback: a broadcast reaches both shards in one inference pass, the fan-out requests
(clear, remove, reset) are answered per shard and merged, and a shard whose control is down fails only its
own envs, naming them.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import running_stack

from langcost.stack.clientlib import Client
from langcost.stack.compose import shard_env, shard_name, shard_ranges
from langcost.stack.launch import LocalStack
from langcost.stack.runtime import foreign_env, shard_envs
from langcost.stack.session import QueryFailed

pytestmark = [pytest.mark.stack, pytest.mark.slow]

ENVS = 4


def test_shard_ranges_split_the_envs_contiguously_and_name_each_shard() -> None:
    assert shard_ranges(256, 4) == [(0, 64), (64, 64), (128, 64), (192, 64)]
    assert shard_ranges(10, 3) == [(0, 4), (4, 3), (7, 3)]
    with pytest.raises(ValueError, match="shards"):
        shard_ranges(2, 3)
    assert shard_env("control", 1, 64, 64) == {"LC_CONTROL_INSTANCE": "1", "LC_CONTROL_ENVS": "64-127"}
    assert shard_env("sim", 2, 128, 64)["LC_SIM_FIRST_ENV"] == "128"
    assert [shard_name("sim", k, 2) for k in (0, 1)] == ["sim-0", "sim-1"] and shard_name("sim", 0, 1) == "sim"


def test_a_shard_takes_its_own_envs_leaves_the_others_and_keeps_unknown_ones_to_refuse() -> None:
    mine, live = [0, 1], {0, 1, 2, 3}
    assert shard_envs((), mine, live) == ()  # every env of its own
    assert shard_envs((1, 2, 1), mine, live) == (1,)
    assert shard_envs((2, 3), mine, live) is None  # the other shard answers
    assert shard_envs((2, 99), mine, live) == (99,)  # no one runs 99: refused here as unknown
    assert foreign_env("status", "lc/env/3/status", mine, live)
    assert not foreign_env("status", "lc/env/1/status", mine, live)
    assert not foreign_env("status", "lc/env/99/status", mine, live)  # unknown: answered with an error
    assert not foreign_env("status", "lc/env/*/status", mine, live)


@pytest.fixture(scope="module")
def sharded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalStack]:
    with running_stack(Path(tmp_path_factory.mktemp("shards")), ENVS, shards=2) as st:
        yield st


def test_two_shards_serve_every_env_as_one_stack(sharded: LocalStack) -> None:
    assert sorted(sharded.procs) == sorted(
        ["router", "inference", "sim-0", "sim-1", "perception-0", "perception-1", "control-0", "control-1"]
    )
    cl = Client(sharded.session())
    assert cl.envs() == [0, 1, 2, 3]
    scenes = {e: cl.scene(e).scene_seed for e in range(ENVS)}
    assert scenes == {0: 0, 1: 1, 2: 2, 3: 3}  # env ids and their scenes unique across shards
    res = cl.say("go slower", timeout=30)
    assert res.ok and res.applied == ENVS, res.summary()
    assert res.reply is not None and len(res.reply.acks) == ENVS  # one inference pass answered every shard
    assert [st.env for st in cl.statuses()] == [0, 1, 2, 3]
    assert all(len(st.active) == 1 for st in cl.statuses())
    assert sorted(r.env for r in cl.remove([1, 2]).envs) == [1, 2]  # one answer per shard, merged
    assert [len(st.active) for st in cl.statuses()] == [1, 0, 0, 1]
    assert sorted(cl.clear(None)) == [0, 1, 2, 3]
    assert sorted(cl.clear([3, 0])) == [0, 3]
    with pytest.raises(QueryFailed, match="unknown env 99"):
        cl.clear([1, 99])  # refused by every shard: nothing cleared anywhere
    rep = cl.reset(7, [2])
    assert rep.envs == (2,) and rep.seeds == (9,)  # env e shows seed + e, whichever shard runs it


def test_a_shard_down_fails_only_its_own_envs_naming_them(sharded: LocalStack) -> None:
    cl = Client(sharded.session())
    sharded.kill("control-1")
    try:
        res = cl.say("go slower", timeout=8)
        applied = sorted(a.env for a in res.acks if a.ok)
        failed = {a.env: a.error for a in res.acks if not a.ok}
        assert applied == [0, 1], res.summary()
        assert sorted(failed) == [2, 3] and all("not applied by control" in (e or "") for e in failed.values())
        with pytest.raises(QueryFailed, match="the control of env 2-3 did not answer"):
            cl.clear(None)  # every live env: the down shard's are named
    finally:
        sharded.start("control-1")
        sharded.wait_alive(["control-1"], 120)
        cl.wait_observed(ENVS, 90)
