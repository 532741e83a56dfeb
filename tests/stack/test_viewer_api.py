"""The viewer's JSON API and tile stream against a real stack (Starlette's TestClient, no browser).

The API has the CLI's semantics: ``POST /api/say`` answers what ``lc-client say --json`` prints; bad input
gets a 4xx naming the field and never reaches the stack; no router gets 503 while the server keeps serving.
"""

from __future__ import annotations

import base64
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from typing import Any

import pytest
from conftest import N_ENVS, say_json
from starlette.testclient import TestClient

from langcost.config.stack import ViewerConfig, ZenohConfig
from langcost.stack import protocol
from langcost.stack.compose import free_port
from langcost.stack.launch import LocalStack
from langcost.viewer.app import make_app
from langcost.viewer.feed import Feed

pytestmark = pytest.mark.stack


def viewer(endpoint: str, **cfg: Any) -> TestClient:
    c = ViewerConfig(**cfg)
    return TestClient(make_app(Feed(c, ZenohConfig(connect=endpoint)), c))


def wait_envs(api: TestClient, n: int, timeout: float = 20.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        r = api.get("/api/envs")
        if r.status_code == 200 and len(r.json()["envs"]) == n:
            return r.json()
        assert time.monotonic() < deadline, r.text
        time.sleep(0.2)


@pytest.fixture(scope="module")
def api(stack_module: LocalStack) -> Iterator[TestClient]:
    with viewer(stack_module.endpoint) as c:
        wait_envs(c, N_ENVS)
        yield c


def test_envs_and_status_are_the_clis(api: TestClient, stack: LocalStack) -> None:
    body = api.get("/api/envs").json()
    assert body["envs"] == list(range(N_ENVS)) and body["read_only"] is False and body["connected"] is True
    sts = api.get("/api/status").json()
    assert [s["env"] for s in sts] == list(range(N_ENVS))
    assert all(s["observed"] and s["mode"] in protocol.MODES for s in sts)
    one = api.get("/api/status", params={"env": 1}).json()
    assert [s["env"] for s in one] == [1]


def test_say_answers_what_lc_client_say_json_prints(api: TestClient, stack: LocalStack) -> None:
    r = api.post("/api/say", json={"text": "go slower", "envs": [0, 2]})
    assert r.status_code == 200, r.text
    got = r.json()
    assert got["ok"] and got["applied"] == 2 and got["summary"] == "2 applied"
    assert [a["env"] for a in got["acks"]] == [0, 2] and all(a["applied_ms"] is not None for a in got["acks"])
    rc, cli = say_json(stack, "go slower", "--env", "1")
    assert rc == 0
    assert set(got) == set(cli) and set(got["acks"][0]) == set(cli["acks"][0])
    applied = {s["env"]: [c["id"] for c in s["corrections"]] for s in api.get("/api/status").json()}
    assert got["id"] in applied[0] and got["id"] in applied[2] and got["id"] not in applied[1]
    # no envs: every live env, as lc-client say without --env
    every = api.post("/api/say", json={"text": "go faster"}).json()
    assert sorted(a["env"] for a in every["acks"]) == list(range(N_ENVS)) and every["applied"] == N_ENVS


def test_a_refusal_is_an_ack_with_its_reason(api: TestClient, stack: LocalStack) -> None:
    got = api.post("/api/say", json={"text": "what a lovely day"}).json()
    assert got["applied"] == 0 and not got["ok"]
    assert all(not a["ok"] and a["error"] for a in got["acks"])


def test_an_unsure_reading_is_asked_back_and_confirm_applies_it(api: TestClient, stack: LocalStack) -> None:
    asked = api.post("/api/say", json={"text": "move further from the sauce"}).json()
    assert asked["applied"] == 0 and all("mustard" in a["proposal"] for a in asked["acks"]), asked
    done = api.post("/api/confirm", json={"id": asked["id"]}).json()
    assert {a["env"] for a in done["acks"]} == {a["env"] for a in asked["acks"]}, done
    assert all(a["ok"] or "no mustard bottle in view" in a["error"] for a in done["acks"]), done
    assert all(a["reading"] == "stay_away mustard" for a in done["acks"] if a["ok"]), done
    gone = api.post("/api/confirm", json={"id": "say-never-asked"}).json()
    assert gone["applied"] == 0 and all("no question" in a["error"] for a in gone["acks"]), gone


@pytest.mark.parametrize(
    ("body", "status", "field"),
    [
        ({}, 422, "text"),
        ({"text": ""}, 422, "text"),
        ({"text": "   "}, 422, "text"),
        ({"text": 7}, 422, "text"),
        ({"text": "go slower " * 500}, 422, "text"),
        ({"text": "go slower", "envs": "0"}, 422, "envs"),
        ({"text": "go slower", "envs": [0, "1"]}, 422, "envs"),
        ({"text": "go slower", "envs": [True]}, 422, "envs"),
        ({"text": "go slower", "envs": [0.5]}, 422, "envs"),
        ({"text": "go slower", "envs": [99]}, 422, "envs"),
        ({"text": "go slower", "preview": "yes"}, 422, "preview"),
        ({"text": "go slower", "volume": 11}, 422, "volume"),
        ([1, 2], 400, ""),
    ],
)
def test_bad_say_gets_a_4xx_naming_the_field(
    api: TestClient, stack: LocalStack, body: Any, status: int, field: str
) -> None:
    r = api.post("/api/say", json=body)
    assert r.status_code == status, r.text
    assert r.json()["field"] == field and r.json()["error"]
    if field:
        assert r.json()["error"].startswith(field)


def test_bad_bodies_of_the_other_calls(api: TestClient, stack: LocalStack) -> None:
    cases = [
        ("/api/say", b"{not json", 400, ""),
        ("/api/goal", {"envs": [0]}, 422, "goal"),
        ("/api/goal", {"goal": [0.1]}, 422, "goal"),
        ("/api/goal", {"goal": ["a", 0.1]}, 422, "goal"),
        ("/api/goal", {"goal": [0.1, 0.1], "envs": [42]}, 422, "envs"),
        ("/api/clear", {"envs": "all"}, 422, "envs"),
        ("/api/reset", {"seed": -1}, 422, "seed"),
        ("/api/reset", {"seed": "7"}, 422, "seed"),
        ("/api/confirm", {}, 422, "id"),
        ("/api/confirm", {"id": "no spaces allowed"}, 422, "id"),
        ("/api/confirm", {"id": "say-1", "envs": [42]}, 422, "envs"),
    ]
    for path, body, status, field in cases:
        r = api.post(path, content=body) if isinstance(body, bytes) else api.post(path, json=body)
        assert (r.status_code, r.json()["field"]) == (status, field), (path, body, r.text)
    assert api.get("/api/status", params={"env": "x"}).json()["field"] == "env"
    r = api.get("/api/status", params={"env": 42})
    assert r.status_code == 422 and "no live env 42" in r.json()["error"]
    # a value only control can judge: a goal off the table is refused by it, and said so
    r = api.post("/api/goal", json={"goal": [5.0, 5.0], "envs": [0]})
    assert r.status_code == 422 and "outside the workspace" in r.json()["error"], r.text
    assert api.get("/api/envs").status_code == 200  # still serving


def test_preview_draws_the_maps_and_applies_nothing(api: TestClient, stack: LocalStack) -> None:
    before = {s["env"]: len(s["corrections"]) for s in api.get("/api/status").json()}
    got = api.post("/api/say", json={"text": "stay away from the spam", "envs": [1], "preview": True}).json()
    assert [a["env"] for a in got["acks"]] == [1] and got["acks"][0]["kind"] == "constraint"
    (pv,) = got["previews"]
    assert pv["env"] == 1 and pv["kind"] == "constraint"
    png = base64.b64decode(pv["image"].split(",", 1)[1])
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000  # the scene and C, M, C*M side by side
    time.sleep(0.5)
    after = {s["env"]: len(s["corrections"]) for s in api.get("/api/status").json()}
    assert after == before


def test_goal_clear_and_reset(api: TestClient, stack: LocalStack) -> None:
    sts = api.post("/api/goal", json={"goal": [0.1, 0.1], "envs": [0]}).json()
    assert [s["env"] for s in sts] == [0] and sts[0]["goal"] == [0.1, 0.1] and sts[0]["mode"] == "task"
    assert api.post("/api/goal", json={"goal": None, "envs": [0]}).json()[0]["goal"] is None
    assert api.post("/api/clear", json={"envs": [0, 1]}).json() == {"cleared": [0, 1]}
    assert sorted(api.post("/api/clear").json()["cleared"]) == list(range(N_ENVS))
    rep = api.post("/api/reset", json={"envs": [2], "seed": 40}).json()
    assert rep["envs"] == [2] and len(rep["seeds"]) == 1


def test_the_stream_sends_each_tile_then_only_what_changed(api: TestClient, stack: LocalStack) -> None:
    with api.websocket_connect("/ws") as ws:
        first = ws.receive_json()
        assert first["t"] == "envs" and first["envs"] == list(range(N_ENVS))
        ws.send_text("[not an object")
        ws.send_json({"watch": "all"})
        ws.send_json({"watch": [0, 1]})
        seen: dict[int, list[dict]] = {0: [], 1: []}
        errors, keepalives = [], 0
        deadline = time.monotonic() + 6
        while time.monotonic() < deadline:  # a keepalive comes at least every 2 s, so this never waits for ever
            m = ws.receive_json()
            if m["t"] == "error":
                errors.append(m)
            elif m["t"] == "keepalive":
                keepalives += 1
            elif m["t"] == "tile":
                assert m["env"] in seen, m["env"]  # only the watched tiles
                seen[m["env"]].append(m)
    assert [e["field"] for e in errors] == ["", "watch"]
    assert keepalives >= 1  # the robots stand still (no goal, no correction): nothing new to send
    for env, msgs in seen.items():
        assert msgs and {"frame", "status", "overlays"} <= set(msgs[0]), env
        assert sum("frame" in m for m in msgs) <= 3, env  # a robot standing still: its picture went once (or so)
        jpg = base64.b64decode(msgs[0]["frame"].split(",", 1)[1])
        assert jpg[:2] == b"\xff\xd8", env
        assert sum("overlays" in m for m in msgs) == 1  # no correction changed: the overlays went once
        statuses = [m["status"] for m in msgs if "status" in m]
        assert all(a != b for a, b in zip(statuses, statuses[1:], strict=False))  # never the same one twice
        assert all(len(m) > 2 for m in msgs)  # no empty updates


def test_read_only_refuses_what_changes_the_stack(stack: LocalStack) -> None:
    with viewer(stack.endpoint, read_only=True) as ro:
        assert wait_envs(ro, N_ENVS)["read_only"] is True
        for path, body in [
            ("/api/say", {"text": "go slower"}),
            ("/api/goal", {"goal": [0.1, 0.1]}),
            ("/api/clear", {}),
            ("/api/reset", {}),
            ("/api/confirm", {"id": "say-1"}),
        ]:
            r = ro.post(path, json=body)
            assert r.status_code == 403 and "read-only" in r.json()["error"], (path, r.text)
        pv = ro.post("/api/say", json={"text": "go slower", "preview": True, "envs": [0]})
        assert pv.status_code == 200 and pv.json()["acks"][0]["ok"]  # a preview applies nothing


def test_no_router_is_a_503_and_the_server_keeps_serving() -> None:
    with viewer(f"tcp/127.0.0.1:{free_port()}") as c:
        r = c.get("/api/envs")
        assert r.status_code == 503 and r.json()["connected"] is False and "no langcost router" in r.json()["error"]
        r = c.post("/api/say", json={"text": "go slower"})
        assert r.status_code == 503 and "no langcost router" in r.json()["error"]
        assert c.post("/api/say", content=b"nope").status_code == 400  # bad input is still named first
        assert c.get("/api/status").status_code == 503


def test_the_page_and_its_script_are_served(api: TestClient) -> None:
    page = api.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert 'id="say-form"' in page.text and "/static/viewer.js" in page.text
    js = api.get("/static/viewer.js")
    assert js.status_code == 200 and "new WebSocket" in js.text and "/api/say" in js.text
    assert api.get("/static/viewer.css").status_code == 200
    assert api.get("/static/nothing.js").status_code == 404


def test_a_bad_setting_or_a_taken_port_exits_2_saying_which() -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("LC_")}
    argv = [sys.executable, "-m", "services.viewer", "--connect", f"tcp/127.0.0.1:{free_port()}"]
    r = subprocess.run([*argv, "--fps", "0"], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "fps: must be in (0, 30]" in r.stderr, r.stderr
    r = subprocess.run(argv, env={**env, "LC_VIEWER_PAGE_SIZE": "many"}, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "LC_VIEWER_PAGE_SIZE" in r.stderr, r.stderr
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        r = subprocess.run([*argv, "--port", str(port)], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and f"127.0.0.1:{port} is taken" in r.stderr, r.stderr


def test_the_viewer_rides_out_a_router_restart(api: TestClient, stack: LocalStack) -> None:
    """Run last in this module: the router goes away and comes back; the viewer keeps answering throughout."""

    def notes_until(ws: Any, done: Any, timeout: float) -> list[str]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:  # keepalives every 2 s bound each wait
            m = ws.receive_json()
            if m["t"] == "tile" and "status" in m and done(m["status"]["notes"]):
                return m["status"]["notes"]
        raise AssertionError(f"no tile status as wanted within {timeout:.0f} s")

    with api.websocket_connect("/ws") as ws:
        ws.send_json({"watch": [0]})
        assert notes_until(ws, lambda n: not n, 10) == []
        stack.kill("router")
        r = api.post("/api/say", json={"text": "go slower"})
        assert r.status_code == 503 and "router" in r.json()["error"], r.text  # the client library's reason
        # both streams named, each once it has been silent for STALE_S (a status can come a moment after a state)
        gone = ("no state from the simulator for", "no status from control for")
        notes_until(ws, lambda n: all(any(g in x for x in n) for g in gone), 15)  # raises when they are not
        assert "router" in api.get("/api/envs").json()["error"]  # it names what is missing
        stack.start("router")
        stack.wait_alive(list(protocol.SERVICES), 60)
        wait_envs(api, N_ENVS, 60)
        assert notes_until(ws, lambda n: not n, 30) == []  # the streams came back without a restart of the viewer
    assert api.post("/api/say", json={"text": "go slower", "envs": [0]}).json()["applied"] == 1
