"""Cost terms of the planner, each a function of rolled-out states.

Every per-environment map lives in one (N, C, H, W) tensor so that a single
``grid_sample`` call looks all of them up at every particle and time step.
Channels (:data:`MAP_CHANNELS`):

  collision   binary collision mask (1 inside an object)
  goal        the active goal directive's language cost, normalised to [0, 1]
  constraint  the sum of constraint position maps (stay-away), normalised
  fast, slow  per-position weights of the speed-up and slow-down constraints

Maps are indexed like images: row 0 is the top of the workspace (y = size).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F

from langcost.config import CostWeights, WorldConfig
from langcost.planner.mppi import Rollout

if TYPE_CHECKING:
    import numpy as np

    from langcost.planner.fused import PackedMaps

MAP_CHANNELS = ("collision", "goal", "constraint", "fast", "slow")
CH = {name: i for i, name in enumerate(MAP_CHANNELS)}


def sample_maps(maps: torch.Tensor, x: torch.Tensor, y: torch.Tensor, size_m: float) -> torch.Tensor:
    """Bilinear lookup of maps (N, C, H, W) at positions x, y (N, K, T) -> (N, C, K, T)."""
    grid = torch.stack([x * (2 / size_m) - 1, 1 - y * (2 / size_m)], dim=-1)
    return F.grid_sample(maps, grid, mode="bilinear", padding_mode="border", align_corners=False)


def sample_maps_at(maps: torch.Tensor, xy: torch.Tensor, size_m: float) -> torch.Tensor:
    """Lookup at one point per environment: maps (N, C, H, W), xy (N, 2) -> (N, C)."""
    return sample_maps(maps, xy[:, 0, None, None], xy[:, 1, None, None], size_m)[:, :, 0, 0]


@dataclass
class CostState:
    """Everything the running cost needs for N environments.

    goal: (N, 2) task goal; task_on / goal_on: (N,) 0/1 switches (Algorithm 1);
    maps: (N, C, H, W) with channels :data:`MAP_CHANNELS`; ``channels_used``
    is how many leading channels hold anything (kept by :meth:`refresh`), so a
    step with no language cost looks up the collision map alone.
    """

    goal: torch.Tensor
    task_on: torch.Tensor
    goal_on: torch.Tensor
    maps: torch.Tensor
    channels_used: int = 1

    @classmethod
    def empty(cls, n: int, px: int, device: str | torch.device = "cpu") -> CostState:
        return cls(
            goal=torch.zeros(n, 2, device=device),
            task_on=torch.zeros(n, device=device),
            goal_on=torch.zeros(n, device=device),
            maps=torch.zeros(n, len(MAP_CHANNELS), px, px, device=device),
        )

    def refresh(self) -> None:
        """Recompute ``channels_used`` after the maps changed."""
        used = self.maps.flatten(2).abs().amax(dim=(0, 2)) > 0  # (C,)
        nz = torch.nonzero(used).flatten()
        self.channels_used = int(nz.max().item()) + 1 if len(nz) else 1


class RunningCost:
    """The composed cost C*_R = C_T + C_B + C_L + C_LC of the paper, per step."""

    def __init__(self, weights: CostWeights, world: WorldConfig, state: CostState) -> None:
        self.w, self.world, self.state = weights, world, state
        self._fused: tuple[np.ndarray, PackedMaps] | None = None  # the kernel's weights, the maps' packed copy

    def totals(
        self, states: torch.Tensor, actions: torch.Tensor, discount: torch.Tensor, rows: torch.Tensor | None = None
    ) -> torch.Tensor:
        """(R, K) discounted totals of :meth:`__call__` for the envs ``rows`` (None: all), rolled out and costed in
        one compiled pass (fused.py)."""
        from langcost.planner import fused

        if self._fused is None:
            self._fused = fused.weight_vector(self.w, self.world), fused.PackedMaps()
        (weights, packed), s = self._fused, self.state
        return fused.discounted_totals(
            actions, states, s.maps, s.channels_used, s.goal, s.task_on, s.goal_on, weights, discount, rows, packed
        )

    def __call__(self, roll: Rollout) -> torch.Tensor:
        w, s, size = self.w, self.state, self.world.size_m
        x, y, vx, vy = roll.x, roll.y, roll.vx, roll.vy
        used = s.channels_used
        looked = sample_maps(s.maps[:, :used], x, y, size)  # (N, used, K, T)

        dist = task_cost(x, y, s.goal)
        task = dist * (w.task * s.task_on[:, None, None])
        if used > CH["goal"]:
            task = task + (w.language * s.goal_on[:, None, None]) * looked[:, CH["goal"]]
        cost = task  # a fresh tensor: safe to accumulate into
        cost[..., -1] *= 1 + w.terminal_scale
        cost += w.bounds * bounds_cost(x, y, size)
        cost += w.collision * looked[:, CH["collision"]]
        speed = torch.addcmul(vx * vx, vy, vy).sqrt_()
        wc = self.world
        if used > CH["fast"]:
            fast = looked[:, CH["fast"]].clamp(0, 1)
            # "faster" lifts the cruise limit to the physical one and asks for speed; it fades out
            # within brake_m of the task goal, where the robot must brake
            limit = wc.v_cruise + fast * (wc.v_max - wc.v_cruise)
            gate = torch.where(s.task_on[:, None, None] > 0, (dist / w.brake_m).clamp(max=1.0), torch.ones_like(dist))
            cost += w.faster * fast * torch.relu(w.fast_ratio - speed / wc.v_max) * gate
            if used > CH["slow"]:
                cost += w.slower * looked[:, CH["slow"]] * torch.relu(speed / wc.v_cruise - w.slow_ratio)
        else:
            limit = wc.v_cruise
        cost += w.speed_limit * torch.relu(speed - limit)
        if used > CH["constraint"]:
            push = w.constraint * looked[:, CH["constraint"]]
            if w.constraint_fade_m > 0:  # "stay away" on the way: the task goal itself stays reachable
                push = push * torch.where(
                    s.task_on[:, None, None] > 0, (dist / w.constraint_fade_m).clamp(max=1.0), torch.ones_like(dist)
                )
            cost += push
        if w.smooth > 0:
            cost += w.smooth * roll.actions.square().sum(0)
        return cost


def task_cost(x: torch.Tensor, y: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """Euclidean distance to the goal: x, y (N, K, T), goal (N, 2) -> (N, K, T)."""
    return _norm2(x - goal[:, 0, None, None], y - goal[:, 1, None, None])


def bounds_cost(x: torch.Tensor, y: torch.Tensor, size_m: float) -> torch.Tensor:
    """The paper's C_joint: distance outside [0, size]^2, zero inside."""
    return _norm2(x - x.clamp(0, size_m), y - y.clamp(0, size_m))


def _norm2(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """sqrt(a^2 + b^2), overwriting ``a`` and ``b`` (faster than torch.hypot on CPU)."""
    return a.square_().add_(b.square_()).sqrt_()
