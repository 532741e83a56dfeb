"""Goal maps built off the planning thread: in worker processes, so a broadcast's maps never hold the planner's
interpreter lock.

A directive's goal channel (``correction.goal_map``: path distances over the map) is the one costly part of a map
stack. Built on threads it still runs under the lock the control loop needs to send commands (scipy's Dijkstra
keeps it), so 64 of them at once stall every robot; a worker process shares nothing with the loop but the
arguments and the map it sends back. Workers are started with ``spawn`` (a process that has opened a zenoh
session must not fork) and warmed up at once, so the first correction does not wait for their imports. A worker
ends with its parent, however that ends (``kill -9`` included): left running, it would hold the service's
output open and a supervisor would never see the service die.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import signal
import threading
import time
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor

import numpy as np

from langcost.config import Algorithm1Config
from langcost.planner.correction import LanguageCost, goal_map
from langcost.planner.grid_paths import grid_distances

PR_SET_PDEATHSIG = 1  # prctl(2): the signal a process gets when its parent ends


def _die_with_parent(parent: int) -> None:
    """A worker's initializer: SIGKILL when the parent ends (Linux), and a watch on the parent id elsewhere."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(0)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()
    if os.getppid() != parent:  # the parent ended before the death signal was asked for
        os._exit(0)


def _ready() -> bool:
    """A worker's first job, its warm-up: the imports, and the compiled path search loaded (or compiled)."""
    grid_distances(np.ones((4, 4), bool), np.ones((4, 4)), (0, 0))
    return True


GoalJob = tuple[LanguageCost, np.ndarray, Algorithm1Config, tuple[float, float] | None, np.ndarray, float]
"""The arguments of one :func:`~langcost.planner.correction.goal_map` call."""


def goal_maps(jobs: list[GoalJob]) -> list[np.ndarray]:
    """:func:`~langcost.planner.correction.goal_map` of each job, in order (a worker's batch)."""
    return [goal_map(*job) for job in jobs]


def copied(jobs: list[GoalJob]) -> list[GoalJob]:
    """The jobs with their collision and centre arrays copied: a thread worker must not see them change."""
    return [(d, np.array(c), cfg, robot, np.array(centres), past) for d, c, cfg, robot, centres, past in jobs]


class GoalMapWorkers:
    """A pool building goal maps: ``processes`` (default) or threads, ``workers`` of them."""

    def __init__(self, workers: int, processes: bool = True) -> None:
        if workers < 1:
            raise ValueError(f"workers: must be >= 1, got {workers}")
        self.workers = workers
        self.processes = processes
        self._pool: Executor
        if processes:
            self._pool = ProcessPoolExecutor(
                workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_die_with_parent,
                initargs=(os.getpid(),),
            )
            for f in [self._pool.submit(_ready) for _ in range(workers)]:
                f.result(timeout=120)
        else:
            self._pool = ThreadPoolExecutor(workers, thread_name_prefix="goal-map")

    def submit_many(self, jobs: list[GoalJob]) -> list[Future[list[np.ndarray]]]:
        """Futures of the goal maps of ``jobs``, split into one batch per worker: a broadcast's maps cost one
        round trip per worker, not one per env."""
        if not jobs:
            return []
        n = min(self.workers, len(jobs))
        step = -(-len(jobs) // n)
        return [self._pool.submit(goal_maps, copied(jobs[i : i + step])) for i in range(0, len(jobs), step)]

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
