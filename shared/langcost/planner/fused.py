"""The rollout and running cost of every particle in one compiled pass (numba), for the control loop.

``RunningCost`` (costs.py) is the reference: some fifty tensor operations, each a full pass over the
N x K x T rolled-out states, so a 64-env step spends its time moving memory rather than computing. Here
the particles are rolled out and costed in registers and small per-block buffers, one time step after
another, and only their discounted totals are written: the same terms, the same bilinear map lookup as
``grid_sample`` (align_corners=False, border padding), to float32 rounding (tests/planner/test_fused_cost.py
holds the two together).

How the kernel is laid out, and why:
  * everything is float32: numba computes in float64 wherever a Python float meets a float32;
  * particles go in blocks of :data:`BLOCK`, and each time step is three loops over a block: roll out and
    find the map cell (SIMD), look the maps up (scalar loads: gathers measured slower on our CPUs), cost
    (SIMD);
  * the maps are read from a packed copy (:class:`PackedMaps`): channels-last, only the used channels, one
    replicated row and column past the far edges, so the four corners of every channel are a few adjacent
    loads with no clamping; an env's trailing all-zero channels are not looked up at all;
  * map indices are unsigned, so numba does not wrap negative ones around (a compare and a select per load);
  * a job is one env's blocks, so its map is streamed into the cache once, in order, before the lookups.

numba compiles the kernel on first use and caches it beside this file; ``threads`` parallelises over envs.
"""

from __future__ import annotations

import weakref
from typing import Any

import numpy as np
import torch

from langcost.config import CostWeights, WorldConfig

BLOCK = 64  # particles costed together: long enough SIMD loops, buffers that stay in L1
_KERNELS: tuple[Any, Any] | None = None


def _compile() -> tuple[Any, Any]:
    import math

    import numba as nb

    block = BLOCK
    f32 = np.float32

    @nb.njit(parallel=True, fastmath=True, cache=True)
    def total_cost(actions, states, rows, maps, env_used, goal, task_on, goal_on, w, discount, parts, out):  # type: ignore[no-untyped-def]
        _, n_rows, n_particles, horizon = actions.shape
        h, wd, nch = maps.shape[1] - 1, maps.shape[2] - 1, maps.shape[3]
        rs = (wd + 1) * nch  # one map row of the packed copy
        one, zero, half = f32(1.0), f32(0.0), f32(0.5)
        w_task, w_lang, terminal, w_bounds, w_coll, w_fast = w[0], w[1], w[2], w[3], w[4], w[5]
        fast_ratio, w_slow, slow_ratio, w_limit, w_con, fade_m = w[6], w[7], w[8], w[9], w[10], w[11]
        brake_m, w_smooth, v_cruise, v_max, size, dt = w[12], w[13], w[14], w[15], w[16], w[17]
        sx, sy = f32(wd) / size, f32(h) / size
        xmax, ymax = f32(wd - 1), f32(h - 1)
        inv_vmax, inv_vcr, inv_brake = one / v_max, one / v_cruise, one / brake_m
        inv_fade = one / fade_m if fade_m > 0 else zero
        un, ur = np.uint64(nch), np.uint64(rs)
        u1, u2, u3, u4 = np.uint64(1), np.uint64(2), np.uint64(3), np.uint64(4)
        n_blocks = (n_particles + block - 1) // block
        parts = max(1, min(parts, n_blocks))  # a job: an env's blocks, or a part of them
        per_part = max(1, (n_blocks + parts - 1) // parts)
        parts = (n_blocks + per_part - 1) // per_part  # none of them empty
        warmed = np.zeros(n_rows * parts, f32)
        for job in nb.prange(n_rows * parts):
            s = job // parts  # the row of actions, states and out; n, its env's row of the maps
            part = job - s * parts
            n = rows[s]
            gx, gy, ton, gon = goal[n, 0], goal[n, 1], task_on[n], goal_on[n]
            wt, wl = w_task * ton, w_lang * gon
            gate_on, fade_on = ton > 0, fade_m > 0 and ton > 0
            ne = env_used[n]
            m = maps[n].ravel()
            # read the map in order first, a float a cache line: the prefetcher streams it in, where the lookups
            # alone would wait on one cache miss after another once the maps no longer fit in the cache
            acc = zero
            for q in range(0, m.size, 16):
                acc += m[q]
            warmed[job] = acc
            acts = np.zeros((2, horizon, block), f32)  # the block's actions time-major: read contiguously per step
            x, y, vx, vy = np.empty(block, f32), np.empty(block, f32), np.empty(block, f32), np.empty(block, f32)
            fxs, fys, cell = np.empty(block, f32), np.empty(block, f32), np.empty(block, np.uint32)
            look = np.zeros((5, block), f32)  # channels this env has nothing in stay zero
            tot = np.empty(block, f32)
            for b in range(part * per_part, min((part + 1) * per_part, n_blocks)):
                k0 = b * block
                nk = min(block, n_particles - k0)
                a0, a1 = actions[0, s, k0 : k0 + nk], actions[1, s, k0 : k0 + nk]  # views: indices known >= 0
                for t in range(horizon):
                    for i in range(nk):
                        acts[0, t, i] = a0[i, t]
                        acts[1, t, i] = a1[i, t]
                    for i in range(nk, block):  # the padding particles of the last block
                        acts[0, t, i] = zero
                        acts[1, t, i] = zero
                x[:] = states[s, 0]
                y[:] = states[s, 1]
                vx[:] = states[s, 2]
                vy[:] = states[s, 3]
                tot[:] = zero
                for t in range(horizon):
                    ax, ay = acts[0, t], acts[1, t]
                    for i in range(block):  # roll out, find the map cell
                        vxi = vx[i] + ax[i] * dt
                        vyi = vy[i] + ay[i] * dt
                        xi = x[i] + vxi * dt
                        yi = y[i] + vyi * dt
                        x[i], y[i], vx[i], vy[i] = xi, yi, vxi, vyi
                        ix = min(max(xi * sx - half, zero), xmax)
                        iy = min(max((size - yi) * sy - half, zero), ymax)
                        x0, y0 = np.int32(ix), np.int32(iy)
                        fxs[i], fys[i] = ix - f32(x0), iy - f32(y0)
                        cell[i] = y0 * rs + x0 * nch
                    for i in range(block):  # bilinear lookups, one channel after another
                        fx, fy, p = fxs[i], fys[i], np.uint64(cell[i])
                        q1, q2 = p + un, p + ur
                        q3 = q2 + un  # the other three corners
                        c00, c01, c10, c11 = m[p], m[q1], m[q2], m[q3]
                        top = c00 + fx * (c01 - c00)
                        look[0, i] = top + fy * (c10 + fx * (c11 - c10) - top)
                        if ne > 1:  # nested, not a loop over channels: that loop compiles to slow gathers
                            c00, c01, c10, c11 = m[p + u1], m[q1 + u1], m[q2 + u1], m[q3 + u1]
                            top = c00 + fx * (c01 - c00)
                            look[1, i] = top + fy * (c10 + fx * (c11 - c10) - top)
                            if ne > 2:
                                c00, c01, c10, c11 = m[p + u2], m[q1 + u2], m[q2 + u2], m[q3 + u2]
                                top = c00 + fx * (c01 - c00)
                                look[2, i] = top + fy * (c10 + fx * (c11 - c10) - top)
                                if ne > 3:
                                    c00, c01, c10, c11 = m[p + u3], m[q1 + u3], m[q2 + u3], m[q3 + u3]
                                    top = c00 + fx * (c01 - c00)
                                    look[3, i] = top + fy * (c10 + fx * (c11 - c10) - top)
                                    if ne > 4:
                                        c00, c01, c10, c11 = m[p + u4], m[q1 + u4], m[q2 + u4], m[q3 + u4]
                                        top = c00 + fx * (c01 - c00)
                                        look[4, i] = top + fy * (c10 + fx * (c11 - c10) - top)
                    scale = one + terminal if t == horizon - 1 else one
                    wt_t, wl_t, dsc = wt * scale, wl * scale, discount[t]
                    coll, lang, con, fast_map, slow = look[0], look[1], look[2], look[3], look[4]
                    for i in range(block):  # the cost terms
                        xi, yi, vxi, vyi = x[i], y[i], vx[i], vy[i]
                        dx, dy = xi - gx, yi - gy
                        dist = math.sqrt(dx * dx + dy * dy)
                        cost = dist * wt_t + wl_t * lang[i]
                        bx, by = xi - min(max(xi, zero), size), yi - min(max(yi, zero), size)
                        cost += w_bounds * math.sqrt(bx * bx + by * by) + w_coll * coll[i]
                        speed = math.sqrt(vxi * vxi + vyi * vyi)
                        # a "faster" channel of zeros: the cruise limit and no "faster" term, as in the reference
                        fast = min(max(fast_map[i], zero), one)
                        limit = v_cruise + fast * (v_max - v_cruise)
                        gate = min(dist * inv_brake, one) if gate_on else one
                        cost += w_fast * fast * max(fast_ratio - speed * inv_vmax, zero) * gate
                        cost += w_slow * slow[i] * max(speed * inv_vcr - slow_ratio, zero)
                        cost += w_limit * max(speed - limit, zero)
                        fade = min(dist * inv_fade, one) if fade_on else one
                        cost += w_con * con[i] * fade
                        cost += w_smooth * (ax[i] * ax[i] + ay[i] * ay[i])
                        tot[i] += dsc * cost
                for i in range(nk):
                    out[s, k0 + i] = tot[i]
        return warmed.sum()  # returned so that the compiler keeps the warming reads

    @nb.njit(parallel=True, cache=True)
    def pack(maps, used, packed, env_used):  # type: ignore[no-untyped-def]
        n_envs, _, h, wd = maps.shape
        for n in nb.prange(n_envs):
            env_used[n] = 1
            for c in range(used):
                src = maps[n, c]
                nonzero = False
                for yy in range(h + 1):
                    row = src[min(yy, h - 1)]
                    dst = packed[n, yy]
                    for xx in range(wd):
                        v = row[xx]
                        dst[xx, c] = v
                        nonzero |= v != 0
                    dst[wd, c] = row[wd - 1]
                if nonzero:
                    env_used[n] = c + 1

    return total_cost, pack


def _kernels() -> tuple[Any, Any]:
    global _KERNELS
    if _KERNELS is None:
        _KERNELS = _compile()
    return _KERNELS


def kernel() -> Any:
    """The compiled kernel (compiled, or loaded from numba's cache, on first use, with the packer of the maps)."""
    return _kernels()[0]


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


def pack_maps(maps: torch.Tensor, used: int) -> tuple[np.ndarray, np.ndarray]:
    """The kernel's copy of (N, C, H, W) maps and, per env, how many leading channels hold anything (at least 1).

    The copy is (N, H + 1, W + 1, used), channels-last: the four corners of a lookup are two pairs of adjacent
    cells, and all channels of a cell share a cache line. The last row and column are repeated once more, so an
    upper corner on the far edge (weight 0) is read without clamping: the border padding of ``grid_sample``.
    """
    src = _f32(maps)
    n, _, h, w = src.shape
    packed = np.empty((n, h + 1, w + 1, used), np.float32)
    env_used = np.empty(n, np.int64)
    _kernels()[1](src, used, packed, env_used)
    return packed, env_used


class PackedMaps:
    """:func:`pack_maps` of a CostState's maps, rebuilt only when they change.

    A change is another tensor, another ``channels_used``, or a write into the tensor through torch
    (``maps[i] = ...`` bumps its version counter, which its views share); a write through a numpy view of it
    is not seen (call :meth:`clear`). The whole stack is repacked, not only the env that changed. An inference
    tensor keeps no version counter: it is repacked at every call.
    """

    def __init__(self) -> None:
        self._key: tuple[Any, int, int] | None = None
        self._packed: tuple[np.ndarray, np.ndarray] | None = None

    def get(self, maps: torch.Tensor, used: int) -> tuple[np.ndarray, np.ndarray]:
        version = -1 if maps.is_inference() else maps._version
        key = self._key
        if self._packed is None or key is None or key[0]() is not maps or key[1:] != (version, used) or version < 0:
            packed = pack_maps(maps, used)
            self._key, self._packed = (weakref.ref(maps), version, used), packed
            return packed
        return self._packed

    def clear(self) -> None:
        self._key = self._packed = None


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
    packed: PackedMaps | None = None,
) -> torch.Tensor:
    """(R, K) discounted cost of every particle of R planned envs: actions (D, R, K, T), states (R, 4) [x, y, vx,
    vy]; ``rows`` (R,) are their rows of the (N, ...) maps, goals and switches (None: all N, in order); ``packed``
    keeps the maps' packed copy between calls (None: packed for this call alone)."""
    out = np.empty(actions.shape[1:3], np.float32)
    idx = np.arange(actions.shape[1]) if rows is None else np.asarray(rows.cpu().numpy(), np.int64)
    if len(idx) != actions.shape[1] or (len(idx) and not 0 <= idx.min() <= idx.max() < maps.shape[0]):
        raise ValueError(f"rows: expected {actions.shape[1]} rows of the {maps.shape[0]} envs, got {idx.tolist()}")
    if not 1 <= used <= maps.shape[1]:
        raise ValueError(f"used: expected 1..{maps.shape[1]} map channels, got {used}")
    packed_maps, env_used = (PackedMaps() if packed is None else packed).get(maps, int(used))
    kernel()(
        _f32(actions),
        _f32(states),
        np.ascontiguousarray(idx, np.int64),
        packed_maps,
        env_used,
        _f32(goal),
        _f32(task_on),
        _f32(goal_on),
        weights,
        _f32(discount),
        _parts(actions.shape[1]),
        out,
    )
    return torch.from_numpy(out)


def warm_up() -> None:
    """Compile the kernel and the map packer (or load them from numba's cache) on a problem of one particle, so
    a control loop does not stall on the compiler at its first tick."""
    off = torch.zeros(1)  # task and directive switches
    discounted_totals(
        torch.zeros(2, 1, 1, 1),
        torch.zeros(1, 4),
        torch.zeros(1, 1, 4, 4),
        1,
        torch.zeros(1, 2),
        off,
        off,
        weight_vector(CostWeights(), WorldConfig()),
        torch.ones(1),
    )


def _parts(n_rows: int) -> int:
    """Jobs an env's particles are split into: one (its map streamed in once), unless there are too few envs to
    keep every thread busy."""
    import numba as nb

    return max(1, -(-4 * nb.get_num_threads() // max(n_rows, 1)))


def set_threads(n: int) -> None:
    """Threads the kernel runs on (at most what numba was started with)."""
    import numba as nb

    nb.set_num_threads(max(1, min(n, nb.config.NUMBA_NUM_THREADS)))


def _f32(t: torch.Tensor) -> np.ndarray:
    """A float32 C-contiguous array of ``t``: a view, no copy, when it already is one (CPU)."""
    return np.ascontiguousarray(t.detach().cpu().numpy(), np.float32)
