"""Shortest 8-connected path lengths on a grid map, the search under a goal directive's cost.

A compiled Dijkstra (numba, ``nogil``) walks the grid itself; scipy's Dijkstra on the same graph is the
reference it is tested against, and the two agree exactly: both sum each path in the same order.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra


@functools.lru_cache(maxsize=4)
def _grid_graph(h: int, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The 8-connected grid as a fixed CSR structure: (indptr, neighbour, half step length, source) per edge.

    Both directions of every pair are stored, sorted by source, so each call only fills in the weights.
    """
    idx = np.arange(h * w).reshape(h, w)
    src, dst, half = [], [], []
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr == 0 and dc == 0:
                continue
            a = idx[max(0, -dr) : h - max(0, dr), max(0, -dc) : w - max(0, dc)].ravel()
            src.append(a)
            dst.append(a + dr * w + dc)
            half.append(np.full(a.size, 0.5 * np.hypot(dr, dc)))
    s, d, step = np.concatenate(src), np.concatenate(dst), np.concatenate(half)
    order = np.lexsort((d, s))
    s, d, step = s[order], d[order], step[order]
    indptr = np.concatenate([[0], np.cumsum(np.bincount(s, minlength=h * w))]).astype(np.int32)
    return indptr, d.astype(np.int32), step, s


def grid_distances(free: np.ndarray, factor: np.ndarray, source: tuple[int, int]) -> np.ndarray:
    """(H, W) shortest 8-connected distance in pixels from ``source`` through free cells (inf: unreachable).

    A step between two cells costs its length times the mean of their ``factor``. A compiled Dijkstra on the
    grid itself (no graph to build, and it releases the interpreter lock, so map workers on threads run side
    by side); it sums each path as scipy's Dijkstra on the same graph does, so the two agree exactly
    (:func:`grid_distances_scipy`, the reference it is tested against).
    """
    h, w = free.shape
    out = np.empty(h * w, np.float64)
    _dijkstra8()(
        np.ascontiguousarray(free, np.bool_).ravel(),
        np.ascontiguousarray(factor, np.float64).ravel(),
        h,
        w,
        int(source[0]) * w + int(source[1]),
        out,
    )
    return out.reshape(h, w)


def grid_distances_scipy(free: np.ndarray, factor: np.ndarray, source: tuple[int, int]) -> np.ndarray:
    """:func:`grid_distances` by scipy's Dijkstra on a grid graph whose structure is built once per map size (a
    step into or out of a blocked cell costs inf)."""
    h, w = free.shape
    indptr, dst, half, src = _grid_graph(h, w)
    flat_free, flat_factor = free.ravel(), np.asarray(factor, np.float64).ravel()
    weights = half * (flat_factor[src] + flat_factor[dst])
    weights[~(flat_free[src] & flat_free[dst])] = np.inf
    graph = csr_matrix((weights, dst, indptr), shape=(h * w, h * w))
    return dijkstra(graph, directed=True, indices=source[0] * w + source[1]).reshape(h, w)


@functools.cache
def _dijkstra8() -> Any:
    """The compiled 8-connected grid Dijkstra (numba; compiled, or loaded from its cache, on first use)."""
    import numba as nb

    @nb.njit(nogil=True, cache=True)
    def dijkstra8(free, factor, h, w, source, out):  # type: ignore[no-untyped-def]
        n = h * w
        out[:] = np.inf
        out[source] = 0.0
        done = np.zeros(n, np.bool_)
        keys = np.empty(8 * n + 1, np.float64)  # a binary heap of (distance, cell), stale entries skipped
        cells = np.empty(8 * n + 1, np.int64)
        keys[0], cells[0], size = 0.0, source, 1
        diagonal = 0.5 * math.sqrt(2.0)
        while size > 0:
            d, u = keys[0], cells[0]
            size -= 1
            k, x = 0, keys[size]  # sift the last entry down from the root
            while True:
                child = 2 * k + 1
                if child >= size:
                    break
                if child + 1 < size and keys[child + 1] < keys[child]:
                    child += 1
                if keys[child] >= x:
                    break
                keys[k], cells[k] = keys[child], cells[child]
                k = child
            keys[k], cells[k] = x, cells[size]
            if done[u]:
                continue
            done[u] = True
            if not free[u]:
                continue
            r, c = u // w, u % w
            for dr in range(-1, 2):
                for dc in range(-1, 2):
                    rr, cc = r + dr, c + dc
                    if (dr == 0 and dc == 0) or rr < 0 or rr >= h or cc < 0 or cc >= w:
                        continue
                    v = rr * w + cc
                    if done[v] or not free[v]:
                        continue
                    step = 0.5 if dr == 0 or dc == 0 else diagonal
                    nd = d + step * (factor[u] + factor[v])
                    if nd < out[v]:
                        out[v] = nd
                        k = size  # sift the new entry up
                        size += 1
                        while k > 0:
                            parent = (k - 1) // 2
                            if keys[parent] <= nd:
                                break
                            keys[k], cells[k] = keys[parent], cells[parent]
                            k = parent
                        keys[k], cells[k] = nd, v

    return dijkstra8
