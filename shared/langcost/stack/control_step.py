"""Control without the network: one BatchedController for every env this service owns.

States, observations (collision masks from perception) and language costs come
in; commands and statuses go out. A language cost is applied once per
correction id (Algorithm 1's no-op on repeats), the moment it arrives, and its
timestamps are kept so a status can say when each correction took effect.
An env without a collision mask yet is held still rather than planned blind.
A language cost that comes ``after`` a goal correction (a later part of a
compound text) waits, listed as ``waiting``, until that goal is done (or
reached, or taken away), and is applied then. A constraint said with ``keep``
survives a reset: when the env shows a new scene, control asks inference to
ground its text again there (``due_regrounds``); until that succeeds it is
listed ``held``, with the reason (``no mustard bottle in view``).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import cv2
import numpy as np

from langcost.config import Algorithm1Config, PlannerConfig, WorldConfig
from langcost.config.stack import ControlConfig, fmt_envs
from langcost.instructions import Kind
from langcost.planner.controller import BatchedController
from langcost.planner.correction import LanguageCost
from langcost.stack import protocol
from langcost.stack.sim_step import StepError

PARK_SPEED_MPS = 1e-4  # a robot slower than this is at rest: parked rather than braked again


def resize_map(m: np.ndarray, px: int, nearest: bool = False) -> np.ndarray:
    """A square map at ``px`` (float32), nearest-neighbour for binary masks."""
    m = np.asarray(m, np.float32)
    if m.shape == (px, px):
        return m.copy()
    return cv2.resize(m, (px, px), interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR)


class ControlCore:
    """Algorithm 1 plus batched MPPI for a fixed list of env ids."""

    def __init__(
        self,
        env_ids: list[int],
        cfg: ControlConfig,
        planner: PlannerConfig | None = None,
        world: WorldConfig | None = None,
        algo: Algorithm1Config | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        if not env_ids:
            raise ValueError("envs: control needs at least one env")
        self.envs = list(env_ids)
        self.row = {e: i for i, e in enumerate(self.envs)}
        self.cfg = cfg
        self.world = world or WorldConfig()
        self.clock = clock
        n, px = len(self.envs), cfg.map_px
        self.ctrl = BatchedController(
            np.zeros((n, px, px), np.float32),
            planner or PlannerConfig(),
            self.world,
            algo,
            map_workers=cfg.map_workers,
            map_processes=cfg.map_processes,
        )
        self.states: list[protocol.EnvState | None] = [None] * n
        self.fresh = np.zeros(n, bool)
        self.fresh_at = np.zeros(n, np.float64)  # clock of each env's first state not yet answered
        self.observed = np.zeros(n, bool)
        self.language_cost = np.ones(n)
        self.meta: list[dict[str, dict[str, float]]] = [{} for _ in range(n)]
        self._infos: list[dict[str, tuple[tuple, protocol.CorrectionInfo]]] = [{} for _ in range(n)]
        self.changed: set[int] = set()
        self.steps = 0
        self.waiting: list[list[tuple[LanguageCost, str]]] = [[] for _ in range(n)]  # (cost, the id it waits for)
        self.kept: list[dict[str, dict[str, str]]] = [{} for _ in range(n)]  # id -> {"text", "note"}
        self.reground: list[list[str]] = [[] for _ in range(n)]  # kept ids to ground again once the scene is seen
        self.regrounding: list[dict[str, str]] = [{} for _ in range(n)]  # new id -> the kept id it replaces
        self.regrounds = 0
        # per env: (the CorrectionState, its version) under which the robot settled at its task goal
        self.settled: list[tuple[object, int] | None] = [None] * n
        self.planned = np.zeros(n, bool)  # the envs the last step planned for
        self.status_at = -float("inf")  # clock of the last status of every env

    # ---- inputs -------------------------------------------------------------
    def _row(self, env: int) -> int:
        try:
            return self.row[env]
        except KeyError:
            raise StepError(f"unknown env {env}: this control runs envs {fmt_envs(self.envs)}") from None

    def on_state(self, st: protocol.EnvState, now: float | None = None) -> None:
        r = self._row(st.env)
        old = self.states[r]
        if old is not None and old.scene_seed != st.scene_seed:
            # a new scene: its old corrections and mask mean nothing here
            self.ctrl.clear(r)
            self.waiting[r].clear()
            self.reground[r] = list(self.kept[r])
            for k in self.kept[r].values():
                k["note"] = "waiting for the new scene's camera"
            self.ctrl.set_collision(r, np.zeros((self.cfg.map_px,) * 2, np.float32))
            self.ctrl.reset_plan([r])
            self.observed[r] = False
            self.changed.add(st.env)
        self.states[r] = st
        if not self.fresh[r]:
            self.fresh_at[r] = self.clock() if now is None else now
        self.fresh[r] = True

    def on_observation(self, obs: protocol.Observation) -> bool:
        """Take the collision mask; False when it shows a scene the env no longer has."""
        r = self._row(obs.env)
        st = self.states[r]
        if st is not None and st.scene_seed != obs.scene_seed:
            return False
        mask = (resize_map(obs.collision, self.cfg.map_px, nearest=True) > 0.5).astype(np.float32)
        self.ctrl.set_collision(r, mask, obs.object_xy)
        if not self.observed[r]:
            self.changed.add(obs.env)
        self.observed[r] = True
        return True

    def on_lcost(
        self, msg: protocol.LanguageCostMsg, received: float | None = None, install: bool = True
    ) -> tuple[str, bool]:
        """Apply a language cost; returns (kind, newly applied). A repeated id changes nothing.

        ``install=False`` leaves its maps to the next :meth:`install_ready`, so a burst of them (a broadcast)
        goes to the goal-map workers as one batch instead of one job per env.
        """
        r = self._row(msg.env)
        corr = self.ctrl.corrections[r]
        px = self.cfg.map_px
        lc = LanguageCost(
            id=msg.id,
            text=msg.text,
            position=resize_map(msg.position, px),
            velocity=resize_map(msg.velocity, px),
            mask=(resize_map(msg.mask, px, nearest=True) > 0.5).astype(np.float32),
            assigned_kind=msg.kind,
        )  # inference classified at the model's resolution; do not redo it here
        if msg.id in corr.applied_ids or any(w.id == msg.id for w, _ in self.waiting[r]):
            return lc.kind(corr.cfg), False
        received = self.clock() if received is None else received
        self.meta[r][msg.id] = {
            "said": msg.said_stamp,
            "received": received,
            "inference_ms": msg.inference_ms,
            "published": msg.published_stamp,
        }
        self.changed.add(msg.env)
        if msg.keep and lc.kind(corr.cfg) == Kind.CONSTRAINT:
            self.kept[r][msg.id] = {"text": msg.text, "note": ""}
            old = self.regrounding[r].pop(msg.id, None)
            if old is not None:
                self.kept[r].pop(old, None)
        if msg.after is not None and self._holds(r, msg.after):
            self.waiting[r].append((lc, msg.after))
            return lc.kind(corr.cfg), True
        kind = self.ctrl.apply(r, lc)
        if install:
            self.install_ready()  # builds its maps now (or starts building them, with workers)
        return kind, True

    def _holds(self, r: int, goal_id: str) -> bool:
        """True while the goal correction ``goal_id`` still stands in the way: acting and not reached, or waiting."""
        corr = self.ctrl.corrections[r]
        if corr.directive is not None and corr.directive.id == goal_id and not corr.directive_reached:
            return True
        return any(w.id == goal_id for w, _ in self.waiting[r])

    def release(self, r: int) -> list[str]:
        """Apply, in order, the waiting costs whose goal no longer stands in the way; their ids."""
        out = []
        while self.waiting[r] and not self._holds(r, self.waiting[r][0][1]):
            lc, _ = self.waiting[r].pop(0)
            self.meta[r].setdefault(lc.id, {}).pop("applied", None)  # stamped again when the planner acts on it
            self.ctrl.apply(r, lc)
            out.append(lc.id)
        if out:
            self.changed.add(self.envs[r])
            self.install_ready()
        return out

    def set_goal(self, env: int, goal: tuple[float, float] | None) -> None:
        r = self._row(env)
        s = self.world.size_m
        if goal is not None and not (0 <= goal[0] <= s and 0 <= goal[1] <= s):
            raise StepError(f"goal ({goal[0]:.3f}, {goal[1]:.3f}) is outside the workspace [0, {s}]^2")
        self.ctrl.set_goal(r, goal)
        self.changed.add(env)
        self.install_ready()

    def _targets(self, envs: tuple[int, ...]) -> list[tuple[int, int]]:
        """(env, row) for a request's envs in order without repeats (empty: all); unknown envs fail first."""
        targets = list(dict.fromkeys(envs)) if envs else list(self.envs)
        return [(e, self._row(e)) for e in targets]

    def clear(self, envs: tuple[int, ...]) -> list[int]:
        targets = self._targets(envs)
        for _, r in targets:
            self.ctrl.clear(r)
            self.waiting[r].clear()
            self.kept[r].clear()  # an explicit clear drops kept constraints too; a reset does not
            self.reground[r].clear()
        envs_cleared = [e for e, _ in targets]
        self.changed.update(envs_cleared)
        self.install_ready()
        return envs_cleared

    def due_regrounds(self) -> list[tuple[int, str, str, str]]:
        """(env, kept id, new id, text) for kept constraints whose env now shows its new scene."""
        out = []
        for r, ids in enumerate(self.reground):
            if not ids or not self.observed[r]:
                continue
            st = self.states[r]
            for kid in ids:
                if kid not in self.kept[r]:
                    continue
                self.regrounds += 1
                new = f"{kid.split(':')[0][:40]}:{st.scene_seed if st else 0}.{self.regrounds}"
                self.regrounding[r][new] = kid
                self.kept[r][kid]["note"] = "grounding in the new scene"
                out.append((self.envs[r], kid, new, self.kept[r][kid]["text"]))
            self.reground[r] = []
        return out

    def on_reground(self, env: int, kept_id: str, new_id: str, ok: bool, error: str | None) -> None:
        """Inference's answer for a kept constraint in a new scene: refused means held (with why) until the next."""
        r = self._row(env)
        if kept_id in self.kept[r] and not ok:
            self.regrounding[r].pop(new_id, None)
            self.kept[r][kept_id]["note"] = error or "refused in this scene"
            self.changed.add(env)

    def remove(self, envs: tuple[int, ...], cid: str | None = None) -> list[protocol.Removal]:
        """Take one acting correction away per env (``cid``, or the latest); the plan changes at the next tick."""
        out = []
        for e, r in self._targets(envs):
            got = self.ctrl.remove(r, cid)
            if got is None and cid is not None and cid in self.kept[r]:
                got = cid  # a held kept constraint: nothing acts, but it would come back after a reset
            if got is not None:
                self.kept[r].pop(got, None)
                self.changed.add(e)
                self.release(r)
            out.append(protocol.Removal(env=e, removed=got, active=tuple(self.ctrl.corrections[r].live_ids)))
        self.install_ready()
        return out

    # ---- the loop -----------------------------------------------------------
    def install_ready(self) -> list[int]:
        """Let the planner act on every correction whose maps are ready; the envs that changed.

        Called between ticks as well as at each one, so a correction takes effect as soon as its maps are built
        (on the controller's worker threads) and its ``applied_stamp`` says when that was.
        """
        now = self.clock()
        envs = []
        for r, ids in self.ctrl.install_ready():
            for cid in ids:
                m = self.meta[r].setdefault(cid, {})
                if not m.get("applied"):  # the first time the planner acts on it (a restored stamp stays)
                    m["applied"] = now
            if ids:
                envs.append(self.envs[r])
        self.changed.update(envs)
        return envs

    def to_plan(self) -> np.ndarray:
        """(N,) the envs the planner works for: observed, and with somewhere to go in the maps it acts on (a
        directive, or a task goal the robot has not settled at). The others are held still and, at rest,
        parked: planning them would only follow the sampling noise."""
        cs = self.ctrl.cost_state
        todo = ((cs.task_on > 0) | (cs.goal_on > 0)).cpu().numpy() & self.observed
        for r in np.flatnonzero(todo):
            corr = self.ctrl.corrections[r]
            got = self.settled[r]
            if got is not None and got[0] is corr and got[1] == corr.version and corr.directive is None:
                todo[r] = False
        return todo

    def _held(self) -> np.ndarray:
        """(N,) robots the simulator holds still (parked, or braked by its watchdog): their last state is exact."""
        return np.array([st is not None and (st.parked or st.braked) for st in self.states], bool)

    def _woken(self, plan: np.ndarray) -> np.ndarray:
        """(N,) envs with something to go to since the last step whose robot is held: their last state is exact
        and no other comes until they are commanded, so they are answered without waiting for one."""
        return plan & ~self.planned & self._held()

    def due(self, now: float | None = None) -> bool:
        """Plan once every env the planner works for has a new state, or once the step timeout passed since the
        first of them; with nothing to plan, answer an idle robot's state at once. An idle robot's state never
        starts a planning step of the others: parked robots' states come at their own times."""
        plan = self.to_plan()
        if not plan.any():
            return bool(self.fresh.any())
        ready = (self.fresh | self._woken(plan))[plan]
        if not ready.any():
            return False
        if ready.all():
            return True
        now = self.clock() if now is None else now
        waiting = plan & self.fresh
        first = float(self.fresh_at[waiting].min()) if waiting.any() else now
        return now - first >= self.cfg.step_timeout * self.world.dt

    def step(self, now: float | None = None) -> list[protocol.Command]:
        """One MPPI call for the envs with somewhere to go that sent a new state (and those just given somewhere
        to go); commands for them: planned, braking, or parked once at rest."""
        now = self.clock() if now is None else now
        states = np.zeros((len(self.envs), 4), np.float64)
        for r, st in enumerate(self.states):
            if st is not None:
                states[r] = (*st.position, *st.velocity)
        plan = self.to_plan()
        answer = self.fresh | self._woken(plan)
        # only the robots answered now are planned: one whose state has not come yet keeps its plan and is planned
        # when it comes, so a step taken on the timeout costs what it answers, not every env's planning again
        out = self.ctrl.step(states, [int(r) for r in np.flatnonzero(plan & answer)] if self.ctrl.fused else None)
        self.install_ready()
        self.language_cost = np.asarray(out.language_cost, np.float64)
        for r in np.flatnonzero(out.directive_done):
            self.changed.add(self.envs[r])
        for r in range(len(self.envs)):
            if self.waiting[r]:
                self.release(r)
        a_max, dt = self.world.a_max, self.world.dt
        cmds = []
        for r in np.flatnonzero(answer):
            st = self.states[r]
            if st is None:
                continue
            speed = float(np.hypot(*st.velocity))
            if plan[r]:
                accel = out.actions[r]
                self._settle(r, st, speed)
            elif self.observed[r] and speed <= PARK_SPEED_MPS:
                if not st.parked:  # nothing to do and at rest: held by the simulator, no command every step
                    park = protocol.Command(env=self.envs[r], tick=st.tick, stamp=now, accel=(0.0, 0.0), park=True)
                    cmds.append(park)
                continue
            else:  # no collision mask yet (stop rather than plan blind), or nothing to do: brake
                accel = np.clip(-np.asarray(st.velocity) / dt, -a_max, a_max)
            cmds.append(
                protocol.Command(env=self.envs[r], tick=st.tick, stamp=now, accel=(float(accel[0]), float(accel[1])))
            )
        self.planned = plan
        self.fresh[:] = False
        self.steps += 1
        return cmds

    def _settle(self, r: int, st: protocol.EnvState, speed: float) -> None:
        """Mark env ``r`` settled when its robot rests at its task goal with no directive: it is not planned
        again until its corrections or goal change."""
        corr = self.ctrl.corrections[r]
        goal = corr.task_goal
        if goal is None or corr.directive is not None or speed > self.cfg.settle_speed_mps:
            return
        if np.hypot(st.position[0] - goal[0], st.position[1] - goal[1]) <= self.cfg.settle_radius_m:
            self.settled[r] = (corr, corr.version)

    def status_due(self, now: float | None = None) -> list[int]:
        """Envs whose status should go out now: all every ``status_every`` periods, else the changed ones."""
        now = self.clock() if now is None else now
        if now - self.status_at >= self.cfg.status_every * self.world.dt:
            self.status_at = now
            envs = list(self.envs)
        else:
            envs = sorted(self.changed)
        self.changed.clear()
        return envs

    def status(self, env: int, now: float | None = None) -> protocol.Status:
        r = self._row(env)
        corr = self.ctrl.corrections[r]
        st = self.states[r]
        pos = st.position if st is not None else (0.0, 0.0)
        goal = corr.task_goal
        dist = float(np.hypot(pos[0] - goal[0], pos[1] - goal[1])) if goal is not None and st is not None else None
        if corr.directive is not None:
            reached = bool(corr.directive_reached)
        else:
            reached = dist is not None and dist <= self.world.success_radius_m
        # a directive replaced by a newer one stays "active" in Algorithm 1's history; report what really acts
        live = [c.id for c in corr.constraints] + ([corr.directive.id] if corr.directive is not None else [])
        infos = []
        pending = set(self.ctrl.pending_ids(r))
        for h in corr.history:
            state = "replaced" if h["state"] == "active" and h["id"] not in live else h["state"]
            if state == "active" and h["id"] in pending:
                state = "pending"  # its maps are being built: the planner does not act on it yet
            if h["id"] in self.kept[r] and h["id"] not in live:
                state = "held"  # kept across a reset, not (yet) grounded in this scene
            infos.append(self._info(r, h["id"], h["text"], h["kind"], state))
        infos += [self._info(r, lc.id, lc.text, lc.kind(corr.cfg), "waiting") for lc, _ in self.waiting[r]]
        lang = float(self.language_cost[r]) if corr.directive is not None else 1.0
        return protocol.Status(
            env=env,
            tick=st.tick if st is not None else 0,
            stamp=self.clock() if now is None else now,
            mode=corr.mode,
            goal=None if goal is None else (float(goal[0]), float(goal[1])),
            position=pos,
            distance_to_goal=dist,
            reached=reached,
            language_cost=lang,
            active=tuple(i.id for i in infos if i.state == "active"),
            corrections=tuple(infos[-1024:]),
            observed=bool(self.observed[r]),
        )

    def _info(self, r: int, cid: str, text: str, kind: str, state: str) -> protocol.CorrectionInfo:
        """One correction's entry in a status, made once per change: a status lists every correction of its env,
        and building and checking each entry again at every status would cost more than planning."""
        m = self.meta[r].get(cid, {})
        kept = self.kept[r].get(cid)
        note = kept["note"] if kept is not None and state == "held" else ""
        stamps = tuple(m.get(k, 0.0) for k in ("said", "received", "applied", "inference_ms", "published"))
        key = (text, kind, state, kept is not None, note, stamps)
        cached = self._infos[r].get(cid)
        if cached is not None and cached[0] == key:
            return cached[1]
        info = protocol.CorrectionInfo(
            kept=kept is not None,
            note=note,
            id=cid,
            text=text,
            kind=kind,
            state=state,
            said_stamp=stamps[0],
            received_stamp=stamps[1],
            applied_stamp=stamps[2],
            inference_ms=stamps[3],
            published_stamp=stamps[4],
        )
        self._infos[r][cid] = (key, info)
        return info

    def costmaps(self, env: int) -> protocol.CostMaps:
        r = self._row(env)
        maps = self.ctrl.cost_state.maps[r].cpu().numpy()  # what the planner acts on now
        directive = bool(self.ctrl.cost_state.goal_on[r] > 0)
        return protocol.CostMaps(
            env=env,
            size_m=self.world.size_m,
            goal=maps[1] if directive else np.zeros_like(maps[1]),
            constraint=maps[2],
            collision=(self.ctrl.collision[r] > 0.5).astype(np.uint8),
        )
