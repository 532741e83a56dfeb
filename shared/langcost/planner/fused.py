"""The rollout and running cost of every particle in one compiled pass (numba), for the control loop.

``RunningCost`` (costs.py) is the reference: some fifty tensor operations, each a full pass over the
N x K x T rolled-out states, so a 64-env step spends its time moving memory rather than computing. Here
each particle is rolled out and costed in registers, one time step after another, and only its discounted
total is written: the same terms, the same bilinear map lookup as ``grid_sample`` (align_corners=False,
border padding), to float32 rounding (tests/planner/test_fused_cost.py holds the two together).

numba compiles the kernel on first use and caches it beside this file; ``threads`` parallelises over
particles.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from langcost.config import CostWeights, WorldConfig

_KERNEL: Any = None


def _compile() -> Any:
    import numba as nb

    @nb.njit(parallel=True, fastmath=True, cache=True)
    def total_cost(actions, states, rows, maps, used, goal, task_on, goal_on, w, discount, out):  # type: ignore[no-untyped-def]
        _, n_rows, n_particles, horizon = actions.shape
        h, wd = maps.shape[2], maps.shape[3]
        w_task, w_lang, terminal, w_bounds, w_coll, w_fast = w[0], w[1], w[2], w[3], w[4], w[5]
        fast_ratio, w_slow, slow_ratio, w_limit, w_con, fade_m = w[6], w[7], w[8], w[9], w[10], w[11]
        brake_m, w_smooth, v_cruise, v_max, size, dt = w[12], w[13], w[14], w[15], w[16], w[17]
        sx, sy = wd / size, h / size
        for sk in nb.prange(n_rows * n_particles):
            s = sk // n_particles  # the row of actions, states and out; n, its env's row of the maps
            k = sk - s * n_particles
            n = rows[s]
            x, y, vx, vy = states[s, 0], states[s, 1], states[s, 2], states[s, 3]
            gx, gy, ton, gon = goal[n, 0], goal[n, 1], task_on[n], goal_on[n]
            total = 0.0
            for t in range(horizon):
                ax, ay = actions[0, s, k, t], actions[1, s, k, t]
                vx += ax * dt
                vy += ay * dt
                x += vx * dt
                y += vy * dt
                ix = min(max(x * sx - 0.5, 0.0), wd - 1.0)
                iy = min(max((size - y) * sy - 0.5, 0.0), h - 1.0)
                x0, y0 = int(math.floor(ix)), int(math.floor(iy))
                fx, fy = ix - x0, iy - y0
                x1, y1 = min(x0 + 1, wd - 1), min(y0 + 1, h - 1)
                w00, w01, w10, w11 = (1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy
                m = maps[n]
                coll = m[0, y0, x0] * w00 + m[0, y0, x1] * w01 + m[0, y1, x0] * w10 + m[0, y1, x1] * w11
                dx, dy = x - gx, y - gy
                dist = math.sqrt(dx * dx + dy * dy)
                cost = dist * (w_task * ton)
                if used > 1:
                    lang = m[1, y0, x0] * w00 + m[1, y0, x1] * w01 + m[1, y1, x0] * w10 + m[1, y1, x1] * w11
                    cost += w_lang * gon * lang
                if t == horizon - 1:
                    cost *= 1 + terminal
                bx, by = x - min(max(x, 0.0), size), y - min(max(y, 0.0), size)
                cost += w_bounds * math.sqrt(bx * bx + by * by) + w_coll * coll
                speed = math.sqrt(vx * vx + vy * vy)
                limit = v_cruise
                if used > 3:
                    fast = m[3, y0, x0] * w00 + m[3, y0, x1] * w01 + m[3, y1, x0] * w10 + m[3, y1, x1] * w11
                    fast = min(max(fast, 0.0), 1.0)
                    limit = v_cruise + fast * (v_max - v_cruise)
                    gate = min(dist / brake_m, 1.0) if ton > 0 else 1.0
                    cost += w_fast * fast * max(fast_ratio - speed / v_max, 0.0) * gate
                    if used > 4:
                        slow = m[4, y0, x0] * w00 + m[4, y0, x1] * w01 + m[4, y1, x0] * w10 + m[4, y1, x1] * w11
                        cost += w_slow * slow * max(speed / v_cruise - slow_ratio, 0.0)
                cost += w_limit * max(speed - limit, 0.0)
                if used > 2:
                    push = w_con * (m[2, y0, x0] * w00 + m[2, y0, x1] * w01 + m[2, y1, x0] * w10 + m[2, y1, x1] * w11)
                    if fade_m > 0 and ton > 0:
                        push *= min(dist / fade_m, 1.0)
                    cost += push
                if w_smooth > 0:
                    cost += w_smooth * (ax * ax + ay * ay)
                total += discount[t] * cost
            out[s, k] = total

    return total_cost


def kernel() -> Any:
    """The compiled kernel (compiled, or loaded from numba's cache, on first use)."""
    global _KERNEL
    if _KERNEL is None:
        _KERNEL = _compile()
    return _KERNEL


def weight_vector(w: CostWeights, world: WorldConfig) -> np.ndarray:
    """The cost weights and world constants the kernel reads, in its order."""
    return np.array(
        [
            w.task,
            w.language,
            w.terminal_scale,
            w.bounds,
            w.collision,
            w.faster,
            w.fast_ratio,
            w.slower,
            w.slow_ratio,
            w.speed_limit,
            w.constraint,
            w.constraint_fade_m,
            w.brake_m,
            w.smooth,
            world.v_cruise,
            world.v_max,
            world.size_m,
            world.dt,
        ],
        np.float32,
    )


def discounted_totals(
    actions: torch.Tensor,
    states: torch.Tensor,
    maps: torch.Tensor,
    used: int,
    goal: torch.Tensor,
    task_on: torch.Tensor,
    goal_on: torch.Tensor,
    weights: np.ndarray,
    discount: torch.Tensor,
    rows: torch.Tensor | None = None,
) -> torch.Tensor:
    """(R, K) discounted cost of every particle of R planned envs: actions (D, R, K, T), states (R, 4) [x, y, vx,
    vy]; ``rows`` (R,) are their rows of the (N, ...) maps, goals and switches (None: all N, in order)."""
    out = np.empty(actions.shape[1:3], np.float32)
    idx = np.arange(actions.shape[1]) if rows is None else np.asarray(rows.cpu().numpy(), np.int64)
    if len(idx) != actions.shape[1] or (len(idx) and not 0 <= idx.min() <= idx.max() < maps.shape[0]):
        raise ValueError(f"rows: expected {actions.shape[1]} rows of the {maps.shape[0]} envs, got {idx.tolist()}")
    kernel()(
        _f32(actions),
        _f32(states),
        np.ascontiguousarray(idx, np.int64),
        _f32(maps),
        int(used),
        _f32(goal),
        _f32(task_on),
        _f32(goal_on),
        weights,
        _f32(discount),
        out,
    )
    return torch.from_numpy(out)


def set_threads(n: int) -> None:
    """Threads the kernel runs on (at most what numba was started with)."""
    import numba as nb

    nb.set_num_threads(max(1, min(n, nb.config.NUMBA_NUM_THREADS)))


def _f32(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().cpu().numpy(), np.float32)
