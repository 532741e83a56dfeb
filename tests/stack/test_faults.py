"""Killed services under a supervised LocalStack: each comes back, nothing acked is lost, an outage is named."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import states_now

from langcost.config.stack import RestartConfig
from langcost.stack.clientlib import Client, StackError
from langcost.stack.launch import LocalStack

pytestmark = pytest.mark.stack

ENVS = 2
# a long enough first back-off that the outage can be looked at before the service is started again
RESTART = RestartConfig(delay_s=2.0, max_delay_s=4.0, max_restarts=5, window_s=60.0)


@pytest.fixture(scope="module")
def supervised(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalStack]:
    work = tmp_path_factory.mktemp("faults")
    env = {"LC_PLANNER_PARTICLES": "200"}
    if os.environ.get("LANGCOST_TEST_CHECKPOINT"):
        env["LC_INFERENCE_CHECKPOINT"] = os.environ["LANGCOST_TEST_CHECKPOINT"]
    st = LocalStack(work, envs=ENVS, env=env, restart=RESTART, state_dir=work / "control-state")
    try:
        st.up(timeout=150)
        Client(st.session()).wait_observed(ENVS, 60)
        yield st
    finally:
        st.stop_all()


def restarted(st: LocalStack, name: str, n: int, timeout: float = 90) -> None:
    """Block until the supervisor has started ``name`` again ``n`` times in all and it is live."""
    deadline = time.monotonic() + timeout
    while sum(ev.name == name for ev in st.restarts) < n:
        assert time.monotonic() < deadline, f"{name} not restarted\n{st.log_tail(name)}"
        time.sleep(0.1)
    st.wait_alive([name], timeout=timeout)


def say_ok(client: Client, text: str, timeout: float = 30) -> str:
    res = client.say(text, timeout=timeout)
    assert res.ok, res.as_dict()
    return res.id


def active(client: Client) -> dict[int, tuple[str, ...]]:
    return {st.env: st.active for st in client.statuses()}


def test_a_killed_control_comes_back_with_every_correction_and_the_robots_brake_meanwhile(
    supervised: LocalStack,
) -> None:
    st = supervised
    client = Client(st.session())
    for e in range(ENVS):
        client.set_goal(e, (0.05 if e % 2 else 0.45, 0.25))
    slower = say_ok(client, "go slower")
    before = {s.env: s for s in client.statuses()}
    assert all(slower in s.active and s.goal is not None for s in before.values())
    time.sleep(1.0)
    assert any(abs(v) > 1e-4 for s in states_now(st).values() for v in s.velocity)  # the robots move
    st.kill("control")
    t0 = time.monotonic()
    with pytest.raises(StackError, match="no control service is live"):
        client.say("go faster", timeout=10)
    assert time.monotonic() - t0 < 5  # at once, not after the timeout
    time.sleep(max(0.0, 0.8 - (time.monotonic() - t0)))  # the sim's watchdog: 5 silent steps of 0.1 s
    down = states_now(st, 0.5)
    assert sum(ev.name == "control" for ev in st.restarts) == 0, "restarted before the outage was looked at"
    assert set(down) == set(range(ENVS))
    for s in down.values():
        assert s.braked and s.velocity == (0.0, 0.0), s
    restarted(st, "control", 1)
    assert "died (rc=-9); restart 1 in 2.0 s" in st.log("control")
    assert "corrections back in 2 envs" in st.log("control")
    # restored corrections are acted on from control's first tick after the restart, which may not have run yet
    deadline = time.monotonic() + 30
    after = {s.env: s for s in Client(st.session()).statuses()}
    while not all(slower in s.active for s in after.values()) and time.monotonic() < deadline:
        time.sleep(0.2)
        after = {s.env: s for s in Client(st.session()).statuses()}
    for e, s in after.items():
        assert slower in s.active and s.goal == before[e].goal, s
        assert [(c.id, c.kind) for c in s.corrections] == [(c.id, c.kind) for c in before[e].corrections]
    faster = say_ok(client, "go faster")
    assert all(slower in a and faster in a for a in active(client).values())


@pytest.mark.parametrize("name", ["router", "inference", "perception"])
def test_a_killed_service_comes_back_and_no_acked_correction_is_lost(supervised: LocalStack, name: str) -> None:
    st = supervised
    client = Client(st.session())
    said = say_ok(client, "go slower")
    n = sum(ev.name == name for ev in st.restarts)
    st.kill(name)
    if name in ("router", "inference"):  # a say needs both; it fails at once naming what is down
        t0 = time.monotonic()
        with pytest.raises(StackError, match="the router is down" if name == "router" else "no inference service"):
            client.say("go faster", timeout=10)
        assert time.monotonic() - t0 < 5
    restarted(st, name, n + 1)
    if name == "router":  # every session (this one included) reconnects by itself
        deadline = time.monotonic() + 30
        while len(client.envs()) < ENVS or len(client.alive()) < 5 + ENVS:
            assert time.monotonic() < deadline, client.alive()
            time.sleep(0.2)
    client.wait_observed(ENVS, 60)
    again = say_ok(client, "go faster")
    for e, a in active(client).items():
        assert said in a and again in a, (e, a)


def test_a_crash_loop_stops_the_supervised_stack(tmp_path: Path) -> None:
    cfg = RestartConfig(delay_s=0.1, max_delay_s=0.2, max_restarts=2, window_s=60.0)
    with LocalStack(tmp_path, envs=1, restart=cfg, service_env={"sim": {"LC_SIM_ENVS": "0"}}) as st:
        st.start("router")
        st.start("sim")  # refuses its config at every start
        deadline = time.monotonic() + 60
        while not st.crash_loop:
            assert time.monotonic() < deadline, st.log("sim")
            time.sleep(0.1)
        assert "sim died 3 times within 60 s (exit code 2)" in st.crash_loop
        with pytest.raises(RuntimeError, match="crash loop: sim died 3 times"):
            st.check_running()
        deadline = time.monotonic() + 20
        while st.running("router"):  # the rest of the stack is stopped
            assert time.monotonic() < deadline
            time.sleep(0.1)
        assert st.log("sim").count("---- start") == 3


def test_the_chaos_bench_loses_no_acked_correction(tmp_path: Path) -> None:
    from langcost.bench.chaos import run_chaos

    out = run_chaos(
        envs=2, kills=3, seed=3, workdir=tmp_path, interval=2.0, services=("router", "inference", "control")
    )
    assert out["kills"] == 3 and sum(out["kills_by_service"].values()) == 3
    assert out["corrections_acked"] > 0, out
    assert out["corrections_lost"] == 0, out["lost"]
    assert len(out["recovery_s"]) == 3 and out["max_recovery_s"] < 60
    assert out["moving_states_judged"] > 0 and 0 < out["max_unbraked_without_cmd_s"] < 5, out


def test_a_short_soak_loses_no_ack(tmp_path: Path) -> None:
    from langcost.bench.soak import run_soak

    out = run_soak(envs=2, minutes=0.1, workdir=tmp_path, clear_every=3, warmup_minutes=0.02)
    assert out["corrections"] >= 3 and out["acks"] >= 2 * out["corrections"] - 2, out
    assert out["acks_lost"] == 0 and out["says_failed"] == 0, out
    assert out["p99_say_to_applied_ms"] is not None and out["p99_say_to_applied_ms"] > 0
    assert out["rss_growth_fraction"] is not None and set(out["rss_mb"]) == {
        "router",
        "sim",
        "perception",
        "inference",
        "control",
    }
    assert all(len(series) == 1 and series[0] > 0 for series in out["rss_series_mb"].values()), out
