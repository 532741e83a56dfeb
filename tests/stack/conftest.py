"""Fixtures that run the real services as processes on a free loopback port and always stop them."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from langcost.stack import protocol
from langcost.stack.clientlib import Client
from langcost.stack.launch import LocalStack

N_ENVS = 3


@contextlib.contextmanager
def running_stack(workdir: Path, envs: int, world: str = "2d", **stack: Any) -> Iterator[LocalStack]:
    """A LocalStack that is up and observing every env; stopped (and odd exit codes printed) on the way out.

    ``stack`` goes to LocalStack (``shards=2``, ``restart=True``, ...).
    """
    env = {"LC_PLANNER_PARTICLES": "200", "LC_LOG_LEVEL": "INFO"}
    if os.environ.get("LANGCOST_TEST_CHECKPOINT"):  # run against another model than the shipped one
        env["LC_INFERENCE_CHECKPOINT"] = os.environ["LANGCOST_TEST_CHECKPOINT"]
    st = LocalStack(workdir, envs=envs, world=world, env=env, **stack)
    try:
        st.up(timeout=180)
        Client(st.session()).wait_observed(envs, 90)
        yield st
    finally:
        codes = st.stop_all()
        bad = {n: c for n, c in codes.items() if c not in (0, None, -9)}
        if bad:
            print("services exited with", bad, file=sys.stderr)


@pytest.fixture(scope="module")
def stack_module(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalStack]:
    """Router, sim (2-D, 3 envs), perception, inference and control, shared by a module's tests."""
    with running_stack(tmp_path_factory.mktemp("stack"), N_ENVS) as st:
        yield st


@pytest.fixture(scope="module")
def franka_stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalStack]:
    """The same five services over the pybullet Franka world, 2 envs (scenes 0 and 1), shared by a module's tests."""
    with running_stack(tmp_path_factory.mktemp("franka-stack"), 2, world="franka") as st:
        yield st


@pytest.fixture
def stack(stack_module: LocalStack) -> LocalStack:
    """The module's stack with every service running (a test that killed one gets it back)."""
    dead = [n for n in protocol.SERVICES if not stack_module.running(n)]
    for n in dead:
        stack_module.start(n)
    if dead:
        stack_module.wait_alive(dead, timeout=120)
        if "control" in dead or "perception" in dead:
            Client(stack_module.session()).wait_observed(N_ENVS, 60)
    return stack_module


@pytest.fixture
def client(stack: LocalStack) -> Client:
    return Client(stack.session())


def run_client(
    stack: LocalStack | None, *args: str, timeout: float = 60, connect: str | None = None
) -> subprocess.CompletedProcess:
    """lc-client as a real process."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("LC_")}
    env["LC_ZENOH_CONNECT"] = connect or (stack.endpoint if stack else "tcp/127.0.0.1:1")
    return subprocess.run(
        [sys.executable, "-m", "services.client", *args], env=env, capture_output=True, text=True, timeout=timeout
    )


def say_json(stack: LocalStack, text: str, *extra: str, timeout: float = 20) -> tuple[int, dict]:
    r = run_client(stack, "say", text, "--json", "--timeout", str(timeout), *extra, timeout=timeout + 30)
    try:
        return r.returncode, json.loads(r.stdout)
    except json.JSONDecodeError:
        raise AssertionError(f"lc-client say printed no JSON (rc {r.returncode}):\n{r.stdout}\n{r.stderr}") from None


def states_now(stack: LocalStack, seconds: float = 0.5) -> dict[int, protocol.EnvState]:
    """The latest state of each env heard within ``seconds``, listening up to a rest period longer for envs not
    heard yet (a parked robot's state goes out once a second)."""
    got: dict[int, protocol.EnvState] = {}

    def on(sample: Any) -> None:
        st = protocol.EnvState.decode(sample.payload.to_bytes())
        got[st.env] = st

    live = set(Client(stack.session()).envs())
    sub = stack.session().declare_subscriber(protocol.pattern("state"), on)
    time.sleep(seconds)
    deadline = time.monotonic() + 1.5
    while not live <= set(got) and time.monotonic() < deadline:
        time.sleep(0.05)
    sub.undeclare()
    return dict(got)


def collect(stack: LocalStack, name: str, cls: type[protocol.MessageT], seconds: float) -> list[protocol.MessageT]:
    got: list[protocol.MessageT] = []

    def on(sample: Any) -> None:
        got.append(cls.decode(sample.payload.to_bytes()))

    sub = stack.session().declare_subscriber(protocol.pattern(name), on)
    time.sleep(seconds)
    sub.undeclare()
    return got


def repo_root() -> Path:
    return Path(__file__).resolve().parents[2]
