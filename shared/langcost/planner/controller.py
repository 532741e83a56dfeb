"""The control loop's brain for N environments: Algorithm 1 state plus batched MPPI.

Used as-is by the evaluation and by the control service, so both plan the
same way. Map stacks are rebuilt only for environments whose corrections
changed (``CorrectionState.version``), not every tick.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from langcost.config import Algorithm1Config, PlannerConfig, WorldConfig
from langcost.planner.correction import CorrectionState, LanguageCost
from langcost.planner.costs import CH, CostState, RunningCost, sample_maps_at
from langcost.planner.mppi import BatchedMPPI


@dataclass
class ControlStep:
    actions: np.ndarray  # (N, 2)
    language_cost: np.ndarray  # (N,) the directive's L at each robot (1 where none)
    directive_done: np.ndarray  # (N,) bool, directive finished this step
    plans: np.ndarray  # (N, T, 2) planned positions of the best particle


class BatchedController:
    """Plans for N environments in one MPPI call per control step."""

    def __init__(
        self,
        collision_maps: np.ndarray,
        planner: PlannerConfig | None = None,
        world: WorldConfig | None = None,
        algo: Algorithm1Config | None = None,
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
        self.corrections = [CorrectionState(cfg=self.algo) for _ in range(n)]
        self.cost_state = CostState.empty(n, px, self.device)
        self.cost_state.maps[:, CH["collision"]] = torch.from_numpy(self.collision).to(self.device)
        self._versions = [-1] * n
        self.cost = RunningCost(self.planner_cfg.weights, self.world, self.cost_state)

    # ---- corrections --------------------------------------------------
    def set_goal(self, env: int, goal: tuple[float, float] | None) -> None:
        self.corrections[env].set_goal(goal)

    def apply(self, env: int, lc: LanguageCost) -> str:
        return self.corrections[env].apply(lc)

    def clear(self, env: int) -> None:
        self.corrections[env].clear()

    def remove(self, env: int, cid: str | None = None) -> str | None:
        return self.corrections[env].remove(cid)

    def set_collision(self, env: int, collision: np.ndarray) -> None:
        self.collision[env] = collision
        self._versions[env] = -1

    def reset_plan(self, env_ids: list[int] | None = None) -> None:
        self.mppi.reset(env_ids)

    def _sync(self) -> None:
        """Copy changed Algorithm 1 states into the planner's tensors."""
        cs = self.cost_state
        changed = False
        for i, corr in enumerate(self.corrections):
            if corr.version == self._versions[i]:
                continue
            cs.maps[i] = torch.from_numpy(corr.composed_maps(self.collision[i])).to(self.device)
            if corr.task_goal is not None:
                cs.goal[i] = torch.tensor(corr.task_goal, device=self.device)
            cs.task_on[i] = 1.0 if corr.task_active else 0.0
            cs.goal_on[i] = 1.0 if corr.directive is not None else 0.0
            self._versions[i] = corr.version
            changed = True
        if changed:
            cs.refresh()

    # ---- the loop -----------------------------------------------------
    def step(self, states: np.ndarray) -> ControlStep:
        """states (N, 4) -> one action per environment, after Algorithm 1's switch."""
        self._sync()
        st = torch.as_tensor(np.asarray(states), dtype=torch.float32, device=self.device)
        lang = sample_maps_at(self.cost_state.maps[:, CH["goal"] : CH["goal"] + 1], st[:, 0:2], self.world.size_m)[:, 0]
        lang_np = np.where(self.cost_state.goal_on.cpu().numpy() > 0, lang.cpu().numpy(), 1.0)
        done = np.zeros(self.n, bool)
        for i, corr in enumerate(self.corrections):
            if corr.directive is not None:
                done[i] = corr.update(float(lang_np[i]))
        if done.any():
            self._sync()
        plan = self.mppi.step(st, self.cost)
        actions = plan.action.cpu().numpy().astype(np.float64)
        idle = np.array([c.mode == "idle" for c in self.corrections])
        if idle.any():  # nothing to go to: brake and hold, rather than follow the sampling noise around
            v = np.asarray(states, np.float64)[idle, 2:4]
            actions[idle] = np.clip(-v / self.world.dt, -self.world.a_max, self.world.a_max)
        return ControlStep(
            actions=actions,
            language_cost=lang_np,
            directive_done=done,
            plans=plan.best_positions.cpu().numpy(),
        )
