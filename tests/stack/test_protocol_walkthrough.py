"""docs/protocol.md's *Say until applied*: its Python runs over real zenoh, and lc-client's Client.say does the same.

A router and a stand-in for inference and control run in this process (no model, no planner, so the module
takes a few seconds): the stand-in answers lc/correct and lc/env/*/status with the real protocol messages,
publishes some statuses before it replies (as control does), and records which status keys were queried.
The real five-service stack is exercised by test_stack_e2e.py.
"""

from __future__ import annotations

import inspect
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
from test_docs import CODE, TEXT, run_block

from langcost.config.stack import ZenohConfig
from langcost.stack import protocol
from langcost.stack.clientlib import Client
from langcost.stack.compose import free_port
from langcost.stack.runtime import query_envs
from langcost.stack.session import zenoh_config

pytestmark = pytest.mark.timeout(60)


class StandIn:
    """Inference and control as far as a say sees them, over a real zenoh session."""

    def __init__(self, session: Any, envs: list[int]) -> None:
        self.s, self.envs = session, envs
        self.refuse: dict[int, str] = {}  # env -> the Ack's error
        self.published: set[int] = set()  # envs whose status goes out at once (and is never answered to a get)
        self.never: set[int] = set()  # envs control never applies the correction in
        self.state = "active"
        self.applied: dict[int, protocol.CorrectionInfo] = {}
        self.status_gets: list[str] = []
        self.lock = threading.Lock()
        self.decls = [
            session.declare_queryable(protocol.key("correct"), self.on_correct),
            session.declare_queryable(protocol.pattern("status"), self.on_status),
        ]
        self.tokens = [
            session.liveliness().declare_token(protocol.key("alive", entity="env", instance=str(e))) for e in envs
        ]
        for entity in ("inference", "control"):
            self.tokens.append(session.liveliness().declare_token(protocol.key("alive", entity=entity, instance="0")))

    def status(self, env: int) -> protocol.Status:
        c = self.applied.get(env)
        return protocol.Status(
            env=env,
            tick=1,
            stamp=time.time(),
            mode="language_goal" if c else "idle",
            position=(0.2, 0.2),
            active=(c.id,) if c is not None and c.state == "active" else (),
            corrections=(c,) if c is not None else (),
            observed=True,
        )

    def on_correct(self, query: Any) -> None:
        with query:
            try:
                req = protocol.CorrectRequest.decode(query.payload.to_bytes() if query.payload is not None else b"")
            except protocol.ProtocolError as e:
                query.reply_err(protocol.ErrorReply(error=str(e)[:2048], field=e.field).encode())
                return
            acks = []
            for e in dict.fromkeys(req.envs):
                if e in self.refuse:
                    acks.append(protocol.Ack(env=e, ok=False, error=self.refuse[e], reading="left_of bleach"))
                    continue
                acks.append(protocol.Ack(env=e, ok=True, kind="goal", reading="left_of bleach", latency_ms=1.0))
                if e in self.never:
                    continue
                with self.lock:
                    self.applied[e] = protocol.CorrectionInfo(
                        id=req.id,
                        text=req.text.strip(),
                        kind="goal",
                        state=self.state,
                        said_stamp=req.stamp,
                        received_stamp=time.time(),
                        applied_stamp=time.time(),
                    )
                if e in self.published:  # control publishes the moment it applies, before inference replies
                    self.s.put(protocol.key("status", env=e), self.status(e).encode())
            reply = protocol.CorrectReply(
                id=req.id, acks=tuple(acks), received_stamp=time.time(), published_stamp=time.time()
            )
            query.reply(protocol.key("correct"), reply.encode())

    def on_status(self, query: Any) -> None:
        with query:
            key = str(query.key_expr)
            with self.lock:
                self.status_gets.append(key)
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                protocol.expect_empty(payload, protocol.KEY_TEMPLATES["status"])
            except protocol.ProtocolError as e:
                query.reply_err(protocol.ErrorReply(error=str(e), field=e.field).encode())
                return
            for e in query_envs("status", key, self.envs):
                if e not in self.published:
                    query.reply(protocol.key("status", env=e), self.status(e).encode())

    def close(self) -> None:
        for d in self.tokens + self.decls:
            d.undeclare()


@pytest.fixture(scope="module")
def endpoint() -> Iterator[str]:
    import zenoh

    ep = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(zenoh_config(ZenohConfig(listen=ep), "router"))
    try:
        yield ep
    finally:
        router.close()


@pytest.fixture(scope="module")
def doc() -> dict:
    """The doc's session, codec and say blocks in one namespace, as a reader would paste them."""
    ns = run_block("session")
    ns.update(run_block("codec"))
    exec(compile(CODE["say"], "docs/protocol.md:say", "exec"), ns)
    return ns


@pytest.fixture(scope="module")
def client_session(endpoint: str, doc: dict) -> Iterator[Any]:
    s = doc["open_session"](endpoint)  # the doc's own snippet opens it
    try:
        yield s
    finally:
        s.close()


@pytest.fixture
def stand_in(endpoint: str, request: pytest.FixtureRequest) -> Iterator[StandIn]:
    from langcost.stack.session import open_session

    s = open_session(ZenohConfig(connect=endpoint))
    st = StandIn(s, request.param)
    time.sleep(0.2)  # declarations reach the router
    try:
        yield st
    finally:
        st.close()
        s.close()


@pytest.mark.parametrize("stand_in", [[0, 1, 2]], indirect=True)
def test_the_doc_says_until_applied(doc: dict, client_session: Any, stand_in: StandIn) -> None:
    stand_in.refuse = {1: "env 1: no bleach bottle in view"}
    stand_in.published = {0}  # only seen by a subscriber declared before the say
    t0 = time.monotonic()
    out = doc["say_until_applied"](client_session, "go to the left of the bleach", timeout=5.0)
    assert time.monotonic() - t0 < 3.0
    assert sorted(out) == [0, 1, 2]  # step 1: the live env tokens
    assert out[0]["ok"] and out[0]["applied_stamp"] > 0 and out[0]["reading"] == "left_of bleach"
    assert out[1] == {"ok": False, "error": "env 1: no bleach bottle in view", "reading": "left_of bleach"}
    assert out[2]["ok"] and out[2]["applied_stamp"] > 0  # found by the poll
    assert stand_in.status_gets and set(stand_in.status_gets) == {"lc/env/2/status"}  # at most 4 missing: per env


@pytest.mark.parametrize("stand_in", [list(range(4)), list(range(5))], indirect=True, ids=["4-envs", "5-envs"])
def test_the_doc_polls_the_wildcard_for_more_than_4_envs(doc: dict, client_session: Any, stand_in: StandIn) -> None:
    out = doc["say_until_applied"](client_session, "go slower", envs=stand_in.envs, timeout=5.0)
    assert all(r["ok"] for r in out.values()) and sorted(out) == stand_in.envs, out
    if len(stand_in.envs) > 4:
        assert set(stand_in.status_gets) == {"lc/env/*/status"}
    else:
        assert set(stand_in.status_gets) == {f"lc/env/{e}/status" for e in stand_in.envs}


@pytest.mark.parametrize("stand_in", [[0, 1]], indirect=True)
def test_the_doc_reports_a_rejected_request_and_a_timeout(doc: dict, client_session: Any, stand_in: StandIn) -> None:
    out = doc["say_until_applied"](client_session, "x" * 5000, envs=[0, 1], timeout=2.0)
    assert out == {e: {"ok": False, "error": "correct.text: 5000 characters, expected 0-4096"} for e in (0, 1)}
    stand_in.never = {1}
    out = doc["say_until_applied"](client_session, "go slower", envs=[0, 1], timeout=1.0)
    assert out[0]["ok"] and out[1] == {"ok": False, "error": "not applied by control within 1 s"}


@pytest.mark.parametrize("stand_in", [list(range(5))], indirect=True)
def test_client_say_follows_the_documented_sequence(client_session: Any, stand_in: StandIn) -> None:
    """lc-client's say: the doc's "applied" (listed in corrections, whatever its state) and its >4 wildcard rule."""
    stand_in.state = "replaced"
    cl = Client(client_session)
    res = cl.say("go slower", envs=list(range(5)), timeout=5.0)
    assert res.ok and all(a.info is not None and a.info.state == "replaced" for a in res.acks)
    assert set(stand_in.status_gets) == {"lc/env/*/status"}
    stand_in.status_gets.clear()
    stand_in.published = {0}
    res = cl.say("go faster", envs=list(range(5)), timeout=5.0)  # 4 left to poll: one get per env
    assert res.ok and set(stand_in.status_gets) == {f"lc/env/{e}/status" for e in range(1, 5)}


def test_the_suggested_timeout_is_client_says_default() -> None:
    assert inspect.signature(Client.say).parameters["timeout"].default == 10.0
    assert "10 s" in TEXT.split("### Say until applied", 1)[1].split("\n## ", 1)[0]
    assert "timeout=10.0" in CODE["say"]


def test_empty_envs_on_correct_means_every_env_with_an_observation() -> None:
    """The CorrectRequest row: not every env inference has heard of, only those it holds an observation for."""
    import numpy as np

    from langcost.config.stack import InferenceConfig
    from langcost.stack.inference_step import InferenceCore

    core = InferenceCore(None, InferenceConfig())  # type: ignore[arg-type]
    core.on_state(protocol.EnvState(env=5, tick=1, stamp=1.0, position=(0.1, 0.1), velocity=(0.0, 0.0)))
    core.on_observation(
        protocol.Observation(
            env=2,
            tick=1,
            stamp=1.0,
            size_m=0.5,
            robot_xy=(0.1, 0.1),
            image=np.zeros((4, 4, 3), np.uint8),
            collision=np.zeros((4, 4), np.uint8),
        )
    )
    assert core.targets(protocol.CorrectRequest(id="a", text="go slower")) == [2]
    assert core.known_envs() == {2, 5}
