"""Batched, STORM-style MPPI for N environments at once.

Shape symbols, used the same way in names and docstrings:
  N environments, K particles, T horizon steps, D = 2 action / position dims.
Particles are stored (D, N, K, T): coordinate first, time last, so the rollout
is one small matrix product along time and each coordinate is a contiguous
(N, K, T) slab (elementwise ops on strided slabs were 10x slower on CPU).

The controller is pure: it takes the current states and a cost function and
returns the next action; no I/O. Dynamics are the 2-D double integrator of the
paper's Preliminaries (q_t = q_{t-1} + qd_t dt, qd_t = qd_{t-1} + qdd_t dt),
rolled out in closed form with cumulative sums so the whole batch is a handful
of tensor operations.

What makes it STORM-like rather than textbook MPPI:
  * samples are smooth: Sobol (quasi-random) draws on a few control knots,
    interpolated over the horizon, pre-drawn once in a few banks and cycled;
  * particle 0 is the current mean, particle 1 the null (zero-acceleration)
    plan and particle 2 last step's best particle, shifted;
  * the sampling covariance (diagonal, per environment) is updated from the
    weighted particles along with the mean;
  * the cost-to-go is discounted and the plan is warm-started by shifting.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from langcost.config import PlannerConfig, WorldConfig


@dataclass
class Rollout:
    """Particles rolled out from the current states.

    positions, velocities, actions: (D, N, K, T); ``x``/``y``/``vx``/``vy``
    are the (N, K, T) coordinate slabs.
    """

    positions: torch.Tensor
    velocities: torch.Tensor
    actions: torch.Tensor

    @property
    def x(self) -> torch.Tensor:
        return self.positions[0]

    @property
    def y(self) -> torch.Tensor:
        return self.positions[1]

    @property
    def vx(self) -> torch.Tensor:
        return self.velocities[0]

    @property
    def vy(self) -> torch.Tensor:
        return self.velocities[1]


CostFn = Callable[[Rollout], torch.Tensor]  # Rollout -> (N, K, T) running cost


@dataclass
class PlanStep:
    """What one MPPI update returns."""

    action: torch.Tensor  # (N, 2) acceleration to apply now
    mean: torch.Tensor  # (N, T, 2) the updated (unshifted) plan
    best_positions: torch.Tensor  # (N, T, 2) positions of the lowest-cost particle
    best_cost: torch.Tensor  # (N,) its discounted cost


def smooth_sample_banks(cfg: PlannerConfig) -> torch.Tensor:
    """Pre-drawn standard-normal, time-smooth noise: (banks, D, 1, K, T).

    Sobol points on ``knots`` control points per dimension are mapped to
    normals by the inverse CDF and linearly interpolated over T steps.
    """
    k, t, knots = cfg.particles, cfg.horizon, cfg.knots
    engine = torch.quasirandom.SobolEngine(dimension=knots * 2, scramble=True, seed=cfg.seed)
    u = engine.draw(cfg.sample_banks * k).clamp(1e-6, 1 - 1e-6)
    z = torch.erfinv(2 * u - 1) * (2**0.5)  # (banks*K, knots*2)
    z = z.view(cfg.sample_banks * k, 2, knots)
    z = F.interpolate(z, size=t, mode="linear", align_corners=True)  # (banks*K, D, T)
    return z.reshape(cfg.sample_banks, k, 2, t).permute(0, 2, 1, 3).unsqueeze(2).contiguous()


class BatchedMPPI:
    """MPPI over N environments in one call; one update per control step."""

    def __init__(self, cfg: PlannerConfig, world: WorldConfig, n_envs: int) -> None:
        if n_envs < 1:
            raise ValueError(f"n_envs: must be >= 1, got {n_envs}")
        self.cfg, self.world, self.n_envs = cfg, world, n_envs
        self.device = torch.device(cfg.device)
        self.banks = smooth_sample_banks(cfg).to(self.device)
        t = torch.arange(cfg.horizon, device=self.device, dtype=torch.float32)
        self.discount = cfg.gamma**t  # (T,)
        dt = world.dt
        lower = torch.tril(torch.ones(cfg.horizon, cfg.horizon, device=self.device))
        # v_t = v0 + dt * sum_{s<=t} a_s ;  p_t = p0 + dt * sum_{s<=t} v_s
        self._vel_op = (dt * lower).T.contiguous()  # right-multiply (..., T) @ (T, T)
        self._pos_op = (dt * dt * (lower @ lower)).T.contiguous()
        self._t_dt = (t + 1) * dt  # (T,)
        self._bank_idx = 0
        self.reset()

    def reset(self, env_ids: torch.Tensor | list[int] | None = None) -> None:
        """Forget the plan (all environments, or the listed ones)."""
        n, t = self.n_envs, self.cfg.horizon
        if env_ids is None:
            self.mean = torch.zeros(2, n, t, device=self.device)  # (D, N, T)
            self.std = torch.full((2, n), self.cfg.init_std, device=self.device)  # (D, N)
            self.best = torch.zeros(2, n, t, device=self.device)
            return
        idx = torch.as_tensor(env_ids, device=self.device, dtype=torch.long)
        self.mean[:, idx] = 0
        self.std[:, idx] = self.cfg.init_std
        self.best[:, idx] = 0

    def rollout(self, states: torch.Tensor, actions: torch.Tensor) -> Rollout:
        """states (N, 4) [x, y, vx, vy]; actions (D, N, K, T) -> Rollout."""
        v0 = states[:, 2:4].T[:, :, None, None]  # (D, N, 1, 1)
        p0 = states[:, 0:2].T[:, :, None, None]
        flat = actions.reshape(-1, actions.shape[-1])  # one GEMM for the whole batch
        vel = (flat @ self._vel_op).view_as(actions) + v0
        pos = (flat @ self._pos_op).view_as(actions) + (p0 + v0 * self._t_dt)
        return Rollout(positions=pos, velocities=vel, actions=actions)

    def sample_actions(self, rows: torch.Tensor | None = None) -> torch.Tensor:
        """(D, R, K, T) candidate accelerations around the current plans of ``rows`` (None: all N envs)."""
        a_max = self.world.a_max
        noise = self.banks[self._bank_idx]
        self._bank_idx = (self._bank_idx + 1) % self.banks.shape[0]
        sel = slice(None) if rows is None else rows
        mean, std = self.mean[:, sel], self.std[:, sel]
        acts = torch.addcmul(mean[:, :, None], std[:, :, None, None] * a_max, noise)
        acts[:, :, 0] = mean
        acts[:, :, 1] = 0.0
        acts[:, :, 2] = self.best[:, sel]
        return acts.clamp_(-a_max, a_max)

    @torch.no_grad()
    def step(self, states: torch.Tensor, cost_fn: CostFn, rows: torch.Tensor | None = None) -> PlanStep:
        """One MPPI update for every environment, or only for ``rows`` (R,): the action to apply now.

        With ``rows``, ``states`` is (R, 4) and the result's tensors have R rows; the other envs' plans are
        left as they are (the control service plans only the robots that have something to do). Needs a cost
        with ``totals(..., rows)`` (the fused pass).
        """
        n = self.n_envs if rows is None else len(rows)
        if states.shape != (n, 4):
            raise ValueError(f"states: expected shape ({n}, 4), got {tuple(states.shape)}")
        cfg = self.cfg
        sel = slice(None) if rows is None else rows
        actions = self.sample_actions(rows)
        states = states.to(self.device, torch.float32)
        roll: Rollout | None = None
        totals = getattr(cost_fn, "totals", None)
        if rows is not None and not (cfg.fused and totals is not None):
            raise ValueError("rows: planning a subset of the envs needs the fused cost (PlannerConfig.fused)")
        if cfg.fused and totals is not None:
            # (N, K), no rolled-out states kept
            extra = () if rows is None else (rows,)
            total = totals(states, actions, self.discount, *extra)
        else:
            roll = self.rollout(states, actions)
            cost = cost_fn(roll)
            want = (n, cfg.particles, cfg.horizon)
            if cost.shape != want:
                raise ValueError(f"cost_fn: expected shape {want}, got {tuple(cost.shape)}")
            total = cost @ self.discount  # (N, K)
        best_cost, best_idx = total.min(dim=1)
        w = torch.softmax(-(total - best_cost[:, None]) / cfg.temperature, dim=1)  # (N, K)
        old_mean, old_std = self.mean[:, sel], self.std[:, sel]
        if roll is None:
            # the fused path's update from weighted moments, with no (D, N, K, T) temporary: sum_t E_w[(a - m)^2]
            # = E_w[|a|^2] - 2 m . E_w[a] + |m|^2 (the tensor path keeps the direct form, the reference)
            wk = w[:, None, :]
            new_mean = torch.stack([torch.bmm(wk, actions[d]).squeeze(1) for d in range(actions.shape[0])])
            sq = torch.linalg.vector_norm(actions, dim=-1).square_()  # (D, N, K)
            spread = (sq * w).sum(-1) - 2 * (old_mean * new_mean).sum(-1) + old_mean.square().sum(-1)
            var = spread.clamp_(min=0) / (cfg.horizon * self.world.a_max**2)
        else:
            new_mean = torch.einsum("nk,dnkt->dnt", w, actions)
            dev = actions - old_mean[:, :, None]
            var = torch.einsum("nk,dnkt->dn", w, dev.square_()) / (cfg.horizon * self.world.a_max**2)
        mean = (1 - cfg.step_size_mean) * old_mean + cfg.step_size_mean * new_mean
        std2 = (1 - cfg.step_size_cov) * old_std**2 + cfg.step_size_cov * var
        ar = torch.arange(n, device=self.device)
        best_actions = actions[:, ar, best_idx]  # (D, N, T)
        if roll is not None:
            best_positions = roll.positions[:, ar, best_idx]
        else:  # roll out the best particle alone
            best_positions = self.rollout(states, best_actions[:, :, None]).positions[:, :, 0]
        action = mean[:, :, 0].T.clone()
        # warm start: shift the plan one step, repeat the last action
        shifted_mean = torch.cat([mean[:, :, 1:], mean[:, :, -1:]], dim=2)
        shifted_best = torch.cat([best_actions[:, :, 1:], best_actions[:, :, -1:]], dim=2)
        new_std = std2.sqrt().clamp(cfg.min_std, cfg.max_std)
        if rows is None:
            self.mean, self.best, self.std = shifted_mean, shifted_best, new_std
        else:
            self.mean[:, rows], self.best[:, rows], self.std[:, rows] = shifted_mean, shifted_best, new_std
        return PlanStep(
            action=action,
            mean=mean.permute(1, 2, 0),
            best_positions=best_positions.permute(1, 2, 0),
            best_cost=best_cost,
        )
