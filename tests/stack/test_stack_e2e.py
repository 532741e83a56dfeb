"""The whole stack as real processes on loopback: corrections, bad input, and services dying."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh
from conftest import N_ENVS, collect, run_client, say_json, states_now

from langcost.stack import protocol
from langcost.stack.clientlib import Client
from langcost.stack.compose import free_port
from langcost.stack.launch import LocalStack

BLOCK = zenoh.CongestionControl.BLOCK

pytestmark = pytest.mark.stack

ALL = list(range(N_ENVS))


def fresh_scenes(stack: LocalStack, client: Client, seed: int) -> None:
    """New scenes, robots at their starts, no corrections; wait until control sees the new masks."""
    client.reset(seed, None)
    time.sleep(0.5)
    client.wait_observed(N_ENVS, 30)


def mean_accel(cmds: list[protocol.Command]) -> dict[int, np.ndarray]:
    by: dict[int, list[tuple[float, float]]] = {}
    for c in cmds:
        by.setdefault(c.env, []).append(c.accel)
    return {e: np.mean(v, axis=0) for e, v in by.items()}


def test_client_without_a_router_says_how_to_start_one() -> None:
    port = free_port()
    r = run_client(None, "envs", connect=f"tcp/127.0.0.1:{port}", timeout=30)
    assert r.returncode == 2
    assert f"no langcost router at tcp/127.0.0.1:{port}" in r.stderr and "langcost up" in r.stderr


def test_say_applies_the_directive_and_the_robots_respond(stack: LocalStack, client: Client) -> None:
    fresh_scenes(stack, client, seed=100)
    assert client.envs() == ALL
    before_cmds = mean_accel(collect(stack, "cmd", protocol.Command, 1.0))
    before = states_now(stack)
    rc, out = say_json(stack, "go left")
    assert rc == 0, out
    assert [a["env"] for a in out["acks"]] == ALL
    assert all(a["ok"] and a["kind"] in ("goal", "constraint") and a["error"] is None for a in out["acks"]), out
    for st in client.statuses():
        info = st.correction(out["id"])
        assert info is not None and info.state == "active" and info.applied_stamp > 0, st
        assert out["id"] in st.active
        kind = next(a["kind"] for a in out["acks"] if a["env"] == st.env)
        assert info.kind == kind
        if kind == "goal":
            assert st.mode == "language_goal"
            maps = client.costmaps(st.env)
            assert (
                maps is not None and float(np.asarray(maps.goal).max()) > 0
            )  # the directive's cost is what control plans with
    time.sleep(2.0)
    after_cmds = mean_accel(collect(stack, "cmd", protocol.Command, 1.0))
    after = states_now(stack)
    assert set(after_cmds) == set(ALL)
    changed = [e for e in ALL if np.abs(after_cmds[e] - before_cmds.get(e, np.zeros(2))).max() > 1e-3]
    assert changed, f"commands did not change: {before_cmds} -> {after_cmds}"
    moved = [np.hypot(*(np.array(after[e].position) - before[e].position)) for e in ALL]
    assert max(moved) > 2e-3, f"no robot moved: {moved}"


def test_an_idle_stack_sends_no_frames_parks_its_robots_and_a_goal_wakes_one_at_once(
    stack: LocalStack, client: Client
) -> None:
    fresh_scenes(stack, client, seed=101)
    for e in ALL:
        client.set_goal(e, None)
    time.sleep(1.5)  # every robot brakes, then is parked
    frames = collect(stack, "camera", protocol.CameraFrame, 1.5)
    states = collect(stack, "state", protocol.EnvState, 2.1)
    cmds = collect(stack, "cmd", protocol.Command, 1.5)
    assert frames == []  # the scenes did not change: nothing to stream
    heard = {e: [s for s in states if s.env == e] for e in ALL}
    assert all(1 <= len(h) <= 3 and all(s.parked and not s.braked for s in h) for h in heard.values()), heard
    assert cmds == []  # a parked robot is held by the simulator, not commanded every step
    start = heard[0][-1].position
    client.set_goal(0, (0.05 if start[0] > 0.25 else 0.45, start[1]))
    t0 = time.monotonic()
    woken = collect(stack, "cmd", protocol.Command, 0.6)
    mine = [c for c in woken if c.env == 0]
    assert len(mine) >= 3 and not any(c.park for c in mine), mine  # commanded at once, every step
    assert all(c.env == 0 for c in woken)  # the others stay parked
    moving = states_now(stack)
    assert not moving[0].parked and moving[0].position != start and time.monotonic() - t0 < 3
    client.set_goal(0, None)


def test_a_broadcast_about_an_object_applies_only_where_it_is_seen(stack: LocalStack, client: Client) -> None:
    """Grounding is decided from each env's camera; the scene list (used here to check) never reaches inference."""
    from langcost.language.grounding import OBJECT_NAMES

    for seed in range(200, 260):
        fresh_scenes(stack, client, seed=seed)
        held = {e: {o.key for o in client.scene(e).objects} for e in ALL}
        mixed = [k for k in OBJECT_NAMES if 0 < sum(k in h for h in held.values()) < N_ENVS]
        if mixed:
            break
    assert mixed, "no seed gives envs that differ in an object"
    obj = mixed[0]
    rc, out = say_json(stack, f"go to the left of the {OBJECT_NAMES[obj].lower()}")
    assert rc == 0, out
    acks = {a["env"]: a for a in out["acks"]}
    for e in ALL:
        if obj in held[e]:
            assert acks[e]["ok"] and acks[e]["reading"] == f"left_of {obj}", acks[e]
        else:
            assert not acks[e]["ok"] and acks[e]["error"] == f"env {e}: no {OBJECT_NAMES[obj]} in view", acks[e]
    assert out["applied"] == sum(obj in h for h in held.values())
    assert f"refused: no {OBJECT_NAMES[obj]} in view" in out["summary"]
    for st in client.statuses():  # a refused env's plan is untouched: the correction never reaches it
        assert (st.correction(out["id"]) is not None) == (obj in held[st.env]), st
    r = run_client(stack, "say", "make me a coffee", "--timeout", "10")
    assert r.returncode == 1, r.stdout + r.stderr
    refused = [line for line in r.stdout.splitlines() if line.startswith("env ") and "FAILED: not a correction" in line]
    assert len(refused) == N_ENVS, r.stdout
    assert f"0 applied, {N_ENVS} refused: not a correction this system understands" in r.stdout, r.stdout


def test_an_unsure_reading_is_asked_back_and_confirm_applies_it_where_the_object_is_seen(
    stack: LocalStack, client: Client
) -> None:
    """ "move further from the sauce" is a text the shipped reader reads right (stay away from the mustard) but
    unsure: it is asked back, and `confirm` (or `say --yes`) applies that reading, grounded per env."""
    for seed in range(300, 360):
        fresh_scenes(stack, client, seed=seed)
        held = {e: "mustard" in {o.key for o in client.scene(e).objects} for e in ALL}
        if 0 < sum(held.values()) < N_ENVS:
            break
    assert 0 < sum(held.values()) < N_ENVS, "no seed gives envs that differ in the mustard"
    rc, asked = say_json(stack, "move further from the sauce")
    assert rc == 1 and asked["applied"] == 0, asked
    proposals = {a["proposal"] for a in asked["acks"]}
    assert len(proposals) == 1 and "mustard" in next(iter(proposals)), asked
    assert all(f"did you mean: {a['proposal']}? (lc-client confirm {asked['id']})" in a["error"] for a in asked["acks"])
    r = run_client(stack, "confirm", asked["id"], "--json", "--timeout", "20")
    done = json.loads(r.stdout)
    assert r.returncode == 0, r.stdout + r.stderr
    for a in done["acks"]:
        assert a["ok"] == held[a["env"]] and (a["ok"] or "no mustard bottle in view" in a["error"]), a
        assert not a["ok"] or a["reading"] == "stay_away mustard", a
    for st in client.statuses():
        assert (st.correction(done["id"]) is not None) == held[st.env], st
    rc, yes = say_json(stack, "move further from the sauce", "--yes")
    assert rc == 0 and yes["applied"] == sum(held.values()), yes
    r = run_client(stack, "confirm", "say-never-asked", "--timeout", "10")
    assert r.returncode == 1 and "no question 'say-never-asked' to confirm" in r.stdout, r.stdout + r.stderr


def test_a_second_correction_stacks_in_order(stack: LocalStack, client: Client) -> None:
    rc1, first = say_json(stack, "go left")
    rc2, second = say_json(stack, "go slower")
    assert rc1 == 0 and rc2 == 0, (first, second)
    for st in client.statuses():
        ids = [c.id for c in st.corrections]
        assert ids.index(first["id"]) < ids.index(second["id"])
        k1 = next(a["kind"] for a in first["acks"] if a["env"] == st.env)
        k2 = next(a["kind"] for a in second["acks"] if a["env"] == st.env)
        assert st.correction(second["id"]).kind == k2
        assert st.active[-1] == second["id"]
        if k2 == "constraint" or k1 == "constraint":  # a constraint stacks: both act
            assert st.active[-2:] == (first["id"], second["id"]) or st.active.index(first["id"]) < len(st.active) - 1
        else:  # a newer directive replaces the older one
            assert st.correction(first["id"]).state == "replaced" and first["id"] not in st.active
        if "goal" in (k1, k2):
            assert st.mode in ("language_goal", "directive")


def test_a_compound_text_applies_as_its_parts_and_the_later_part_waits_for_the_goal(
    stack: LocalStack, client: Client
) -> None:
    client.clear(None)
    rc, out = say_json(stack, "go up, then go slower, then make me a coffee", "--env", "0", "--env", "1")
    assert rc == 0, out
    parts = {(a["env"], a["part"]): a for a in out["acks"]}
    assert sorted(parts) == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)]
    for e in (0, 1):
        up, slow, coffee = parts[(e, 0)], parts[(e, 1)], parts[(e, 2)]
        assert up["ok"] and up["part_text"] == "go up" and up["id"] == f"{out['id']}.0", up
        assert slow["ok"] and slow["part_text"] == "go slower", slow
        if up["kind"] == "goal":  # the constraint runs once the robot has gone up
            assert slow["waits_for"] == up["id"], slow
        assert not coffee["ok"] and "not a correction" in coffee["error"], coffee  # refused alone
    assert "part 0 'go up': 2 applied" in out["summary"] and "part 2 'make me a coffee': 0 applied" in out["summary"]
    for st in client.statuses([0, 1]):
        states = {c.id: c.state for c in st.corrections}
        assert states[f"{out['id']}.0"] in ("active", "done") and f"{out['id']}.2" not in states, states
        assert states[f"{out['id']}.1"] in ("waiting", "active"), states


def test_a_kept_constraint_survives_a_reset_grounded_again_or_held_with_the_reason(
    stack: LocalStack, client: Client
) -> None:
    from langcost.world.scene import generate_scene

    def keys(seed: int) -> set[str]:
        return {o.key for o in generate_scene(seed).objects}

    with_bleach = next(s for s in range(300, 400) if "bleach" in keys(s))
    without = next(s for s in range(400, 500) if "bleach" not in keys(s))
    fresh_scenes(stack, client, seed=with_bleach)  # env 0 shows scene `with_bleach`
    rc, out = say_json(stack, "stay away from the bleach", "--env", "0", "--keep")
    assert rc == 0 and out["acks"][0]["ok"], out
    rc, slow = say_json(stack, "from now on, go slower", "--env", "0")  # a standing order keeps too
    assert rc == 0, slow

    def env0(pred: object, seconds: float = 20.0) -> protocol.Status:
        end = time.monotonic() + seconds
        while True:
            st = client.statuses([0])[0]
            if pred(st) or time.monotonic() > end:  # type: ignore[operator]
                return st
            time.sleep(0.3)

    client.reset(without, [0])
    st = env0(
        lambda s: (
            any(c.state == "held" and "in view" in c.note for c in s.corrections)
            and any(c.state == "active" and c.kept for c in s.corrections)
        )
    )
    held = st.correction(out["id"])
    assert held is not None and held.state == "held" and held.note == "env 0: no bleach bottle in view", st
    assert [c.text for c in st.corrections if c.state == "active" and c.kept] == ["go slower"], st
    client.reset(with_bleach, [0])  # back in a scene with a bleach: the kept constraint acts again
    st = env0(lambda s: sum(c.state == "active" and c.kept for c in s.corrections) == 2)
    assert sum(c.state == "active" and c.kept for c in st.corrections) == 2, st
    client.clear([0])


def test_unknown_env_is_named(stack: LocalStack) -> None:
    r = run_client(stack, "say", "go left", "--env", "0", "--env", "99", "--timeout", "15")
    assert r.returncode == 0, r.stdout + r.stderr  # one env applied it
    lines = r.stdout.splitlines()
    assert any(line.startswith("env 0: ok") for line in lines), r.stdout
    assert any(line.startswith("env 99: FAILED") and "unknown env 99" in line for line in lines), r.stdout
    assert "1 applied, 1 refused: unknown env 99" in r.stdout, r.stdout
    r = run_client(stack, "say", "go left", "--env", "99", "--timeout", "15")
    assert r.returncode == 1, r.stdout + r.stderr  # none did


def test_client_commands(stack: LocalStack, client: Client, tmp_path: Path) -> None:
    r = run_client(stack, "envs", "--json")
    assert r.returncode == 0 and r.stdout.strip() == str(ALL)
    r = run_client(stack, "goal", "0.25", "0.4", "--env", "1")
    assert r.returncode == 0 and "goal (0.250, 0.400)" in r.stdout, r.stdout + r.stderr
    st = client.statuses([1])[0]
    assert st.goal == (0.25, 0.4) and st.distance_to_goal is not None
    r = run_client(stack, "say", "--preview", str(tmp_path / "preview.png"), "go up a little", "--env", "2")
    assert r.returncode == 0 and (tmp_path / "preview.png").stat().st_size > 1000, r.stdout + r.stderr
    r = run_client(stack, "snapshot", "--env", "1", "--out", str(tmp_path / "snap.png"))
    assert r.returncode == 0 and (tmp_path / "snap.png").stat().st_size > 1000, r.stdout + r.stderr
    r = run_client(stack, "status", "--json")
    assert r.returncode == 0 and len(__import__("json").loads(r.stdout)) == N_ENVS
    r = run_client(stack, "clear")
    assert r.returncode == 0 and all(s.active == () for s in client.statuses())
    r = run_client(stack, "undo", "--json")  # nothing acts: a no-op, not a failure
    assert r.returncode == 0 and json.loads(r.stdout)["removed"] == 0, r.stdout + r.stderr
    said = client.say("go slower", [0, 1], timeout=15)
    assert said.applied == 2
    r = run_client(stack, "remove", "no-such-id", "--env", "0")
    assert r.returncode == 0 and f"acting: {said.id}" in r.stdout, r.stdout + r.stderr
    r = run_client(stack, "undo", "--env", "0")
    assert r.returncode == 0 and f"env 0: removed {said.id}" in r.stdout and "1 removed" in r.stdout, r.stdout
    st0, st1 = client.statuses([0, 1])
    assert st0.active == () and st0.correction(said.id).state == "removed" and st1.active == (said.id,)
    r = run_client(stack, "goal", "--unset", "--env", "1")
    assert r.returncode == 0 and client.statuses([1])[0].goal is None
    r = run_client(stack, "alive", "inference")
    assert r.returncode == 0 and "lc/alive/inference/0" in r.stdout


# ---- bad input ------------------------------------------------------------------------


def junk_payloads(rng: random.Random, msg: protocol.Message | None, n: int) -> list[bytes]:
    """Random bytes, wrong types, missing fields, huge arrays, invalid UTF-8, 1 MB text, NaN, env mismatches."""
    out: list[bytes] = [
        b"",
        b"\xc1",
        b"\xa3\xff\xfe\xfd",
        msgpack.packb([1, 2, 3]),
        msgpack.packb("state"),
        msgpack.packb(
            {
                "v": 1,
                "t": "correct",
                "id": "x",
                "text": "y" * (1024 * 1024),
                "envs": [0],
                "stamp": 0.0,
                "preview": False,
            }
        ),
        msgpack.packb({"v": 1, "t": "camera", "rgb": {"dtype": "uint8", "shape": [100000, 100000, 3], "data": b""}}),
        msgpack.packb({"v": 1, "t": "lcost", "text": b"\xff" * 10}),
        msgpack.packb({"v": 9}),
        b"\x81\xa1v\x01" + bytes(2 * 1024 * 1024),
    ]
    if msg is not None:
        good = msgpack.unpackb(msg.encode(), raw=False)
        mutated: list[bytes] = []
        names = [k for k in good if k not in ("v", "t")]
        for k in names:
            mutated.append(msgpack.packb({kk: vv for kk, vv in good.items() if kk != k}, use_bin_type=True))
            for bad in ("x", -1, None, [1.5], {"a": 1}, float("nan"), 2**64 - 1):
                mutated.append(msgpack.packb({**good, k: bad}, use_bin_type=True))
        mutated.append(msgpack.packb({**good, "extra": 1}, use_bin_type=True))
        for k, v in good.items():
            if isinstance(v, dict) and "data" in v:  # arrays: wrong dtype, wrong shape, truncated, huge claims
                mutated.append(msgpack.packb({**good, k: {**v, "dtype": "float64"}}, use_bin_type=True))
                mutated.append(msgpack.packb({**good, k: {**v, "shape": [3000, 3000]}}, use_bin_type=True))
                mutated.append(msgpack.packb({**good, k: {**v, "data": v["data"][:-1]}}, use_bin_type=True))
                mutated.append(
                    msgpack.packb(
                        {**good, k: {"dtype": "uint8", "shape": [1024, 1024, 3], "data": bytes(1024 * 1024 * 3 - 1)}},
                        use_bin_type=True,
                    )
                )
        for m in mutated:  # keep only what really is malformed (a None may be a valid optional)
            try:
                type(msg).decode(m)
            except protocol.ProtocolError:
                out.append(m)
        if "env" in good:
            out.append(
                msgpack.packb({**good, "env": 2}, use_bin_type=True)
            )  # valid, but disagrees with the key's env 1
    while len(out) < n:
        out.append(bytes(rng.getrandbits(8) for _ in range(rng.choice([1, 7, 64, 300]))))
    return out[:n]


def sample_messages() -> dict[str, protocol.Message]:
    img = np.zeros((16, 16, 3), np.uint8)
    f = np.zeros((16, 16), np.float32)
    u = np.zeros((16, 16), np.uint8)
    return {
        "cmd": protocol.Command(env=1, tick=0, stamp=1, accel=(0.0, 0.0)),
        "state": protocol.EnvState(env=1, tick=0, stamp=1, position=(0.1, 0.1), velocity=(0, 0), scene_seed=100 + 1),
        "camera": protocol.CameraFrame(
            env=1, tick=0, stamp=1, size_m=0.5, robot_xy=(0, 0), rgb=img, height=f, scene_seed=101
        ),
        "observation": protocol.Observation(
            env=1, tick=0, stamp=1, size_m=0.5, robot_xy=(0, 0), image=img, collision=u
        ),
        "lcost": protocol.LanguageCostMsg(
            env=1,
            id="junk",
            text="x",
            kind="goal",
            position=f,
            velocity=f,
            mask=u,
            said_stamp=0,
            received_stamp=0,
            published_stamp=0,
            inference_ms=0,
        ),
        "correct": protocol.CorrectRequest(id="junk", text="go left", envs=(1,)),
        "reset": protocol.ResetRequest(seed=1),
        "capture": protocol.CaptureRequest(envs=(1,)),
        "goal": protocol.GoalRequest(goal=(0.1, 0.1)),
        "clear": protocol.ClearRequest(envs=(1,)),
    }


# (key name, entity whose input it is, tag counted, subscriber stream or queryable)
READ_KEYS = [
    ("cmd", ["sim"], "sub"),
    ("state", ["perception", "inference", "control"], "sub"),
    ("camera", ["perception"], "sub"),
    ("observation", ["inference", "control"], "sub"),
    ("lcost", ["control"], "sub"),
    ("scene", ["sim"], "query"),
    ("reset", ["sim"], "query"),
    ("capture", ["sim"], "query"),
    ("latest", ["perception"], "query"),
    ("correct", ["inference"], "query"),
    ("goal", ["control"], "query"),
    ("clear", ["control"], "query"),
    ("status", ["control"], "query"),
    ("costmap", ["control"], "query"),
]


def test_malformed_input_on_every_key_is_rejected_counted_and_survived(stack: LocalStack, client: Client) -> None:
    rng = random.Random(7)
    sess = stack.session()
    samples = sample_messages()
    replies: dict[str, list[bool]] = {}
    lock = threading.Lock()
    for name, _, how in READ_KEYS:
        k = protocol.key(name, env=1) if "env" in protocol.placeholders(name) else protocol.key(name)
        msg = samples.get(name)
        if how == "sub":
            for payload in junk_payloads(rng, msg, 300):
                sess.put(k, payload, congestion_control=BLOCK)  # the test is of the services, not of transport drops
            # keys a service matches by wildcard but cannot parse
            for bad_key in ("lc/env/abc/" + name, "lc/env/007/" + name, "lc/env/9999999/" + name):
                sess.put(bad_key, msg.encode() if msg else b"x", congestion_control=BLOCK)
        else:
            replies[name] = []
            for payload in junk_payloads(rng, msg, 40 if name != "reset" else 15):
                if name in ("scene", "latest", "status", "costmap") and not payload:
                    payload = b"\x00"  # these take no payload: anything non-empty is bad input

                def on_reply(reply: Any, name: str = name) -> None:
                    with lock:
                        replies[name].append(reply.ok is None)

                sess.get(k, on_reply, payload=payload, timeout=10)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        with lock:
            if all(len(v) >= (15 if n == "reset" else 40) for n, v in replies.items()):
                break
        time.sleep(0.2)
    with lock:
        for name, got in replies.items():
            assert len(got) >= (15 if name == "reset" else 40), (
                f"{name}: {len(got)} replies, every bad query must be answered"
            )
            assert all(got), f"{name}: a malformed query got an ok reply"
    time.sleep(1.0)
    for n in protocol.SERVICES:
        assert stack.running(n), f"{n} died on bad input\n{stack.log_tail(n)}"
    live = {e for e, _ in client.alive()}
    assert set(protocol.SERVICES) <= live
    stats = {s.entity: s for s in client.stats()}
    for name, entities, _ in READ_KEYS:
        for ent in entities:
            assert stats[ent].counter(f"bad_input:{name}") > 0, f"{ent} did not count bad input on {name}"
    assert "bad input on" in stack.log("control") and "bad input on" in stack.log("inference")
    deadline = time.monotonic() + 30  # a loaded machine may still be working through control's queue
    while stats["control"].counter("bad_input:lcost") < 100 and time.monotonic() < deadline:
        time.sleep(0.5)
        stats = {s.entity: s for s in client.stats()}
    assert stats["control"].counter("bad_input:lcost") >= 100
    rc, out = say_json(stack, "go left")
    assert rc == 0 and all(a["ok"] for a in out["acks"]), out


# ---- services dying ---------------------------------------------------------------------


def test_inference_killed_while_say_waits(stack: LocalStack, client: Client) -> None:
    rc, applied = say_json(stack, "go left")
    assert rc == 0, applied
    env = {k: v for k, v in os.environ.items() if not k.startswith("LC_")}
    env["LC_ZENOH_CONNECT"] = stack.endpoint
    stack.signal("inference", signal.SIGSTOP)  # hung: the request waits
    try:
        t0 = time.monotonic()
        proc = subprocess.Popen(
            [sys.executable, "-m", "services.client", "--wait-s", "0", "say", "go slower", "--timeout", "8"],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        time.sleep(2.0)
        assert proc.poll() is None, "say returned before inference answered"
        stack.kill("inference")
        out, err = proc.communicate(timeout=20)
        elapsed = time.monotonic() - t0
    finally:
        stack.signal("inference", signal.SIGCONT)
    assert proc.returncode == 1, out + err
    assert elapsed < 8 + 5
    assert "FAILED" in out and "inference" in out, out
    # control keeps the costs it had
    for st in client.statuses():
        assert applied["id"] in st.active
    r = run_client(stack, "--wait-s", "3", "say", "go slower", "--timeout", "5")
    last = r.stderr.strip().splitlines()[-1]
    assert r.returncode == 3 and "not ready after 3 s: waiting for inference" in last, r.stderr
    assert "Traceback" not in r.stderr, r.stderr
    stack.start("inference")
    stack.wait_alive(["inference"], timeout=90)
    rc, again = say_json(stack, "go left")
    assert rc == 0 and all(a["ok"] for a in again["acks"]), again


def test_control_killed_the_simulator_brakes(stack: LocalStack, client: Client) -> None:
    for e in ALL:
        client.set_goal(e, (0.05 if e % 2 else 0.45, 0.25))
    time.sleep(1.5)
    moving = states_now(stack)
    assert not any(s.braked for s in moving.values())
    stack.kill("control")
    time.sleep(1.5)  # watchdog: 5 steps of 0.1 s
    braked = states_now(stack)
    assert set(braked) == set(ALL)
    for s in braked.values():
        assert s.braked and s.velocity == (0.0, 0.0), s
    later = states_now(stack, 0.6)
    for e in ALL:
        assert later[e].position == braked[e].position  # held, not coasting
    sim_stats = client.stats("sim")[0]
    assert sim_stats.counter("watchdog_brakes") >= 1
    assert "watchdog: braking" in stack.log("sim")
    # a command that needs control now names it in one line and exits 3; the demo does too
    for cmd in (("status",), ("goal", "0.3", "0.2", "--env", "0"), ("say", "go slower")):
        r = run_client(stack, "--wait-s", "2", *cmd)
        assert r.returncode == 3 and "Traceback" not in r.stderr, (cmd, r.stderr)
        assert "waiting for control" in r.stderr.strip().splitlines()[-1], (cmd, r.stderr)
    demo = run_demo_briefly(stack)
    assert demo.returncode == 3 and "Traceback" not in demo.stderr, demo.stderr
    assert demo.stderr.strip().splitlines()[-1].startswith("demo: not ready after 2 s: waiting for control")


def run_demo_briefly(stack: LocalStack) -> subprocess.CompletedProcess:
    """The demo as a process that waits at most 2 s for the stack to be ready."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("LC_")}
    argv = [sys.executable, "-m", "langcost.checks.demo", "--text", "go slower", "--connect", stack.endpoint]
    return subprocess.run(argv + ["--wait-s", "2"], env=env, capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("service", ["sim", "perception"])
def test_a_command_names_the_service_that_is_down(stack: LocalStack, service: str) -> None:
    stack.kill(service)
    demo = run_demo_briefly(stack)
    assert demo.returncode == 3 and "Traceback" not in demo.stderr, demo.stderr
    assert f"waiting for {service}" in demo.stderr.strip().splitlines()[-1], demo.stderr
    if service == "sim":
        r = run_client(stack, "--wait-s", "2", "reset", "--seed", "4")
        assert r.returncode == 3 and "waiting for sim" in r.stderr.strip().splitlines()[-1], r.stderr
