"""The positions each env's robot passed through, kept for snapshots in a fixed block of memory.

A long-running simulator appends a position per env every tick. Python tuples in a bounded deque cost
about 110 bytes a position, so the process grew by tens of megabytes until every deque was full. One
(envs, capacity, 2) float32 ring, allocated and written once at start, holds the same positions in 8 bytes
each and keeps the process's memory flat from the first tick.
"""

from __future__ import annotations

import numpy as np


class TrajectoryRing:
    """The last ``capacity`` positions of each of ``n`` envs, oldest first on read."""

    def __init__(self, n: int, capacity: int) -> None:
        if n < 0 or capacity < 1:
            raise ValueError(f"n {n} / capacity {capacity}: need n >= 0 and capacity >= 1")
        self.capacity = capacity
        self._xy = np.full((n, capacity, 2), np.nan, np.float32)  # written now, so its pages are resident now
        self._next = np.zeros(n, np.int64)  # slot the next position goes to
        self._count = np.zeros(n, np.int64)

    def append_all(self, xy: np.ndarray) -> None:
        """One position for every env (an (n, 2) array), as the simulator steps them all."""
        rows = np.arange(len(self._next))
        self._xy[rows, self._next] = xy
        self._next = (self._next + 1) % self.capacity
        self._count = np.minimum(self._count + 1, self.capacity)

    def append(self, row: int, xy: tuple[float, float] | np.ndarray) -> None:
        self._xy[row, self._next[row]] = xy
        self._next[row] = (self._next[row] + 1) % self.capacity
        self._count[row] = min(self._count[row] + 1, self.capacity)

    def clear(self, row: int) -> None:
        self._next[row] = 0
        self._count[row] = 0

    def positions(self, row: int) -> np.ndarray:
        """(k, 2) float32, oldest first (a copy)."""
        k, end = int(self._count[row]), int(self._next[row])
        if k < self.capacity:
            return self._xy[row, :k].copy()
        return np.concatenate([self._xy[row, end:], self._xy[row, :end]])
