"""The control loop's brain for N environments: Algorithm 1 state plus batched MPPI.

Used as-is by the evaluation and by the control service, so both plan the
same way. Map stacks are rebuilt only for environments whose corrections
changed (``CorrectionState.version``), not every tick. A directive's goal
channel (a Dijkstra over the map, a few ms an env) is kept per directive and
collision mask; with ``map_workers`` it is built by workers off the planning
tick (processes by default: ``goal_maps.py``), and the planner goes on with the
env's previous maps until it is ready: the correction then takes effect between
two ticks (``install_ready``).
"""

from __future__ import annotations

from concurrent.futures import Future
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import ArrayLike

from langcost.config import Algorithm1Config, PlannerConfig, WorldConfig
from langcost.planner.correction import CorrectionState, LanguageCost, goal_map
from langcost.planner.costs import CH, CostState, RunningCost, sample_maps_at
from langcost.planner.goal_maps import GoalJob, GoalMapWorkers
from langcost.planner.mppi import BatchedMPPI
from langcost.world.render import PixelMap


@dataclass
class ControlStep:
    actions: np.ndarray  # (N, 2)
    language_cost: np.ndarray  # (N,) the directive's L at each robot (1 where none)
    directive_done: np.ndarray  # (N,) bool, directive finished this step
    plans: np.ndarray  # (N, T, 2) planned positions of the best particle


def used_channels(maps: np.ndarray) -> int:
    """How many leading channels of one env's (C, H, W) stack hold anything (at least the collision map)."""
    nz = np.flatnonzero(np.abs(maps).reshape(len(maps), -1).max(axis=1) > 0)
    return int(nz[-1]) + 1 if len(nz) else 1


GoalKey = tuple[LanguageCost, int]  # a directive and the collision version its goal map is built over


def _same(a: GoalKey, b: GoalKey) -> bool:
    """The same directive object over the same collision mask (ids can repeat; the object cannot)."""
    return a[0] is b[0] and a[1] == b[1]


class BatchedController:
    """Plans for N environments in one MPPI call per control step."""

    def __init__(
        self,
        collision_maps: np.ndarray,
        planner: PlannerConfig | None = None,
        world: WorldConfig | None = None,
        algo: Algorithm1Config | None = None,
        map_workers: int = 0,
        map_processes: bool = True,
    ) -> None:
        if collision_maps.ndim != 3 or collision_maps.shape[1] != collision_maps.shape[2]:
            raise ValueError(f"collision_maps: expected (N, H, H), got {collision_maps.shape}")
        self.planner_cfg = planner or PlannerConfig()
        self.world = world or WorldConfig()
        self.algo = algo or Algorithm1Config()
        n, px, _ = collision_maps.shape
        self.n = n
        self.device = torch.device(self.planner_cfg.device)
        self.mppi = BatchedMPPI(self.planner_cfg, self.world, n)
        self.collision = np.asarray(collision_maps, np.float32)
        self.objects: list[np.ndarray] = [np.zeros((0, 2)) for _ in range(n)]  # perceived centres, xy metres
        self.corrections = [CorrectionState(cfg=self.algo) for _ in range(n)]
        self.cost_state = CostState.empty(n, px, self.device)
        self.cost_state.maps[:, CH["collision"]] = torch.from_numpy(self.collision).to(self.device)
        self._versions = [-1] * n  # the correction version the planner's maps hold, per env
        # and of which CorrectionState: a new episode in a slot brings a new one, whose version can equal the last's
        self._synced: list[CorrectionState | None] = [None] * n
        self._channels = np.ones(n, np.int64)  # leading map channels holding anything, per env
        self._installed = [0] * n  # how many history entries the planner's maps hold, per env
        self._collision_version = [0] * n
        # per env: (the directive, the collision version) a goal map was built for, and the map / the build
        self._goal_maps: list[tuple[GoalKey, np.ndarray] | None] = [None] * n
        self._building: dict[int, tuple[GoalKey, Future, int]] = {}  # env -> (key, its batch's future, index in it)
        self._events: list[tuple[int, list[str]]] = []
        self._robot_xy: np.ndarray | None = None  # (N, 2) positions of the last step, where goal maps are built from
        self._pool = GoalMapWorkers(map_workers, map_processes) if map_workers > 0 else None
        self.cost = RunningCost(self.planner_cfg.weights, self.world, self.cost_state)
        if self.planner_cfg.fused:  # compiled (or loaded from the cache) now, not at the first tick
            from langcost.planner import fused

            fused.set_threads(self.planner_cfg.threads)
            fused.warm_up()

    @property
    def fused(self) -> bool:
        """Plans with the compiled rollout and cost, which can plan a subset of the envs (``step(rows=)``)."""
        return bool(self.planner_cfg.fused)

    # ---- corrections --------------------------------------------------
    def set_goal(self, env: int, goal: tuple[float, float] | None) -> None:
        self.corrections[env].set_goal(goal)

    def apply(self, env: int, lc: LanguageCost) -> str:
        return self.corrections[env].apply(lc)

    def clear(self, env: int) -> None:
        self.corrections[env].clear()

    def remove(self, env: int, cid: str | None = None) -> str | None:
        return self.corrections[env].remove(cid)

    def set_collision(self, env: int, collision: np.ndarray, objects: ArrayLike | None = None) -> None:
        """A new collision mask and the perceived objects' centres (xy metres, (K, 2)), which place a goal drawn
        on a blocked cell (:func:`~langcost.planner.correction.outward_goal`); the same again changes nothing
        (no goal map is rebuilt for it)."""
        collision = np.asarray(collision, np.float32)
        objects = np.zeros((0, 2)) if objects is None else np.asarray(objects, np.float64).reshape(-1, 2)
        if np.array_equal(collision, self.collision[env]) and np.array_equal(objects, self.objects[env]):
            return
        self.collision[env] = collision
        self.objects[env] = objects
        self._collision_version[env] += 1
        self._versions[env] = -1

    def reset_plan(self, env_ids: list[int] | None = None) -> None:
        self.mppi.reset(env_ids)

    def pending_ids(self, env: int) -> list[str]:
        """Corrections applied to Algorithm 1 whose maps the planner does not act on yet (being built)."""
        return [h["id"] for h in self.corrections[env].history[self._installed[env] :]]

    def install_ready(self) -> list[tuple[int, list[str]]]:
        """Bring the planner's maps up to date where they can be now.

        Returns (env, correction ids the planner acts on from now) for every env whose maps changed since the
        last call, steps included.
        """
        self._sync()
        out, self._events = self._events, []
        return out

    def _goal_for(self, env: int, corr: CorrectionState, jobs: list[tuple[int, GoalKey, GoalJob]]) -> np.ndarray | None:
        """The directive's goal channel: cached, built now (no workers), or None while a worker builds it (a new
        build is added to ``jobs``, which the caller hands to the workers together)."""
        assert corr.directive is not None
        key = (corr.directive, self._collision_version[env])
        cached = self._goal_maps[env]
        if cached is not None and _same(cached[0], key):
            return cached[1]
        job = self._building.get(env)
        if self._pool is not None and job is not None and _same(job[0], key):
            return None  # being built: asked again at every sync until it is in, so this answer must cost nothing
        px = corr.directive.position.shape[0]
        args: GoalJob = (
            corr.directive,
            self.collision[env],
            corr.cfg,
            self._robot_cell(env, px),
            self._object_cells(env, px),
            self.world.goal_offset_m / self.world.size_m * px,
        )
        if self._pool is None:
            built = goal_map(*args)
            self._goal_maps[env] = (key, built)
            return built
        jobs.append((env, key, args))  # an older build still running is left to finish and dropped
        return None

    def _submit(self, jobs: list[tuple[int, GoalKey, GoalJob]]) -> None:
        """Hand the goal maps one sync found missing to the workers, as one batch per worker."""
        assert self._pool is not None
        futures = self._pool.submit_many([job for _, _, job in jobs])
        step = -(-len(jobs) // len(futures))
        for k, (env, key, _) in enumerate(jobs):
            self._building[env] = (key, futures[k // step], k % step)

    def _robot_cell(self, env: int, px: int) -> tuple[float, float] | None:
        """The robot's (row, col) in a px-sided map, from the last step's states (None before the first)."""
        if self._robot_xy is None:
            return None
        col, row = PixelMap(self.world.size_m, px).to_pixel(self._robot_xy[env])
        return float(row), float(col)

    def _object_cells(self, env: int, px: int) -> np.ndarray:
        """The perceived objects' centres as (row, col) between the cell centres of a px-sided map."""
        colrow = PixelMap(self.world.size_m, px).to_pixel(self.objects[env]) - 0.5
        return colrow[:, ::-1]

    def _harvest(self) -> None:
        for env, (key, fut, k) in list(self._building.items()):
            if fut.done():
                del self._building[env]
                self._goal_maps[env] = (key, fut.result()[k])

    def _holds(self, env: int, corr: CorrectionState) -> bool:
        """The planner's maps of ``env`` are this state's, at its current version."""
        return corr is self._synced[env] and corr.version == self._versions[env]

    def _sync(self) -> None:
        """Copy changed Algorithm 1 states into the planner's tensors (where their goal maps are ready)."""
        self._harvest()
        cs = self.cost_state
        installed = []
        jobs: list[tuple[int, GoalKey, GoalJob]] = []
        for i, corr in enumerate(self.corrections):
            if self._holds(i, corr):
                continue
            goal = self._goal_for(i, corr, jobs) if corr.directive is not None else None
            if corr.directive is not None and goal is None:
                continue  # its goal map is being built: the planner keeps this env's previous maps meanwhile
            maps = corr.composed_maps(self.collision[i], goal)
            if cs.maps.device.type == "cpu":  # a plain copy: torch's threaded one waits on its pool beside the planner
                cs.maps[i].numpy()[...] = maps
            else:
                cs.maps[i] = torch.from_numpy(maps).to(self.device)
            self._channels[i] = used_channels(maps)
            if corr.task_goal is not None:
                cs.goal[i] = torch.tensor(corr.task_goal, device=self.device)
            cs.task_on[i] = 1.0 if corr.task_active else 0.0
            cs.goal_on[i] = 1.0 if corr.directive is not None else 0.0
            if corr is not self._synced[i]:
                self._synced[i], self._installed[i] = corr, 0
            self._versions[i] = corr.version
            new = [h["id"] for h in corr.history[self._installed[i] :]]
            self._installed[i] = len(corr.history)
            installed.append((i, new))
        if jobs:
            self._submit(jobs)
        if installed:  # one env's maps at a time, not the whole (N, C, H, W) stack per install
            cs.channels_used = int(self._channels.max())
            self._events += installed

    # ---- the loop -----------------------------------------------------
    def step(self, states: np.ndarray, rows: list[int] | None = None) -> ControlStep:
        """states (N, 4) -> one action per environment, after Algorithm 1's switch.

        ``rows``: plan only these envs (the fused cost only); every other env is braked and held, its plan
        left as it was, as is every env with nothing to go to.
        """
        self._robot_xy = np.asarray(states, np.float64)[:, :2].copy()
        self._sync()
        st = torch.as_tensor(np.asarray(states), dtype=torch.float32, device=self.device)
        lang = sample_maps_at(self.cost_state.maps[:, CH["goal"] : CH["goal"] + 1], st[:, 0:2], self.world.size_m)[:, 0]
        lang_np = np.where(self.cost_state.goal_on.cpu().numpy() > 0, lang.cpu().numpy(), 1.0)
        done = np.zeros(self.n, bool)
        for i, corr in enumerate(self.corrections):
            if corr.directive is not None and self._holds(i, corr):  # not while its map is built
                done[i] = corr.update(float(lang_np[i]))
        if done.any():
            self._sync()
        # nothing to go to in the maps the planner acts on (no task goal, no directive): brake and hold
        idle = ((self.cost_state.task_on == 0) & (self.cost_state.goal_on == 0)).cpu().numpy()
        planned = np.ones(self.n, bool)
        if rows is not None:
            planned[:] = False
            planned[np.asarray(rows, np.int64)] = True
        actions = np.zeros((self.n, 2), np.float64)
        plans = np.zeros((self.n, self.planner_cfg.horizon, 2), np.float32)
        if rows is None:
            plan = self.mppi.step(st, self.cost)
            actions[:] = plan.action.cpu().numpy()
            plans[:] = plan.best_positions.cpu().numpy()
        elif len(rows):
            idx = torch.as_tensor(np.asarray(rows, np.int64), device=self.device)
            plan = self.mppi.step(st[idx], self.cost, idx)
            actions[rows] = plan.action.cpu().numpy()
            plans[rows] = plan.best_positions.cpu().numpy()
        hold = idle | ~planned
        if hold.any():  # rather than follow the sampling noise around
            v = np.asarray(states, np.float64)[hold, 2:4]
            actions[hold] = np.clip(-v / self.world.dt, -self.world.a_max, self.world.a_max)
        return ControlStep(actions=actions, language_cost=lang_np, directive_done=done, plans=plans)
