"""What the stack check reads of a running stack: each env's states and observations from its keys, robots put
where a round starts, and the acks and predicted goals of what was said."""

from __future__ import annotations

import contextlib
import threading
import time
from typing import Any

import numpy as np

from langcost.checks import acceptance
from langcost.stack import protocol
from langcost.stack.clientlib import Client, SayResult, StackError
from langcost.stack.launch import LocalStack
from langcost.stack.session import QueryFailed


class Watcher:
    """Every state and the latest observation per env from the stack's streams, kept with their stamps."""

    def __init__(self, session: Any) -> None:
        self.lock = threading.Lock()
        self.states: dict[int, list[tuple[float, int, float, float, int]]] = {}  # env -> (stamp, tick, x, y, seed)
        self.observations: dict[int, list[tuple[float, int]]] = {}  # env -> (stamp, seed)
        self.subs = [
            session.declare_subscriber(protocol.pattern("state"), self._on_state),
            session.declare_subscriber(protocol.pattern("observation"), self._on_obs),
        ]

    def _on_state(self, sample: Any) -> None:
        try:
            st = protocol.EnvState.decode(sample.payload.to_bytes())
        except protocol.ProtocolError:
            return
        with self.lock:
            self.states.setdefault(st.env, []).append(
                (st.stamp, st.tick, st.position[0], st.position[1], st.scene_seed)
            )

    def _on_obs(self, sample: Any) -> None:
        try:
            obs = protocol.Observation.decode(sample.payload.to_bytes())
        except protocol.ProtocolError:
            return
        with self.lock:
            self.observations.setdefault(obs.env, []).append((obs.stamp, obs.scene_seed))

    def forget(self, envs: list[int]) -> None:
        with self.lock:
            for e in envs:
                self.states.pop(e, None)
                self.observations.pop(e, None)

    def first_tick(self, env: int, seed: int, since: float) -> int | None:
        """Tick of the first state of scene ``seed`` stamped at or after ``since``."""
        with self.lock:
            return next((tk for s, tk, _, _, sd in self.states.get(env, []) if sd == seed and s >= since), None)

    def observed(self, env: int, seed: int, since: float) -> bool:
        with self.lock:
            return any(sd == seed and s >= since for s, sd in self.observations.get(env, []))

    def track(self, env: int, seed: int, since: float, t0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times since t0, xy (M, 2), ticks) of scene ``seed`` stamped at or after ``since``."""
        with self.lock:
            rows = [r for r in self.states.get(env, []) if r[4] == seed and r[0] >= since]
        rows.sort(key=lambda r: r[1])
        t = np.array([r[0] - t0 for r in rows], np.float64)
        xy = np.array([(r[2], r[3]) for r in rows], np.float64).reshape(-1, 2)
        return t, xy, np.array([r[1] for r in rows], np.int64)

    def close(self) -> None:
        for s in self.subs:
            with contextlib.suppress(Exception):
                s.undeclare()


def place(
    stack: LocalStack, cl: Client, watcher: Watcher, placements: list[tuple[int, int]], timeout: float
) -> dict[int, float]:
    """Put scene s on env e for each (e, s), no corrections or task goal; returns env -> time after its reset.

    Waits until control has a state of the new scene and a collision mask from an observation of it.
    """
    envs = [e for e, _ in placements]
    cl.clear(envs)
    for e in envs:
        cl.set_goal(e, None)
    watcher.forget(envs)
    before, after = {}, {}
    for e, s in placements:
        before[e] = time.time()
        rep = cl.reset(acceptance.reset_seed(s, e), [e])
        if tuple(rep.seeds) != (s,):
            raise RuntimeError(f"reset gave env {e} scene {list(rep.seeds)}, wanted {s}")
        after[e] = time.time()
    deadline = time.monotonic() + timeout
    pending = dict(placements)
    while pending:
        stack.check_running()
        for e, s in list(pending.items()):
            tick = watcher.first_tick(e, s, after[e])
            if tick is None or not watcher.observed(e, s, before[e]):
                continue
            try:
                st = cl.statuses([e], timeout=1.0)
            except (QueryFailed, StackError):
                continue
            if st and st[0].observed and st[0].tick >= tick:
                del pending[e]
        if not pending:
            break
        if time.monotonic() > deadline:
            raise TimeoutError(
                f"control did not observe the new scenes of envs {sorted(pending)} within {timeout:.0f} s"
            )
        time.sleep(0.1)
    return after


def ack_of(res: SayResult, env: int) -> dict[str, Any]:
    a = next((a for a in res.acks if a.env == env), None)
    if a is None:
        return {"ok": False, "kind": None, "error": "no ack", "latency_ms": None, "applied_ms": None}
    d = a.as_dict()
    d.pop("env", None)
    return d


def watch(stack: LocalStack, seconds: float, done: Any) -> float:
    """Sleep-poll until ``done()`` or ``seconds`` pass; returns the seconds watched."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        stack.check_running()
        if done():
            break
        time.sleep(0.2)
    return time.monotonic() - t0


def predicted_goal(cl: Client, env: int) -> tuple[float, float] | None:
    """Where the directive's cost, as control plans with it, is lowest (None without a directive)."""
    maps = cl.costmaps(env)
    if maps is None or float(np.asarray(maps.goal).max()) <= 0.0:
        return None
    return acceptance.cost_minimum_xy(maps.goal, maps.size_m)


def row_start(t: np.ndarray) -> float:
    """The time of the sample the summaries take as the start (the last one at or before 0)."""
    before = t[t <= 0.0]
    return float(before[-1]) if before.size else (float(t[0]) if t.size else 0.0)
