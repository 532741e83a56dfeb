"""Goal maps off the planning thread: worker processes, and the compiled path search they run."""

from __future__ import annotations

import numpy as np

from langcost.config import Algorithm1Config
from langcost.planner.correction import LanguageCost, goal_map
from langcost.planner.goal_maps import GoalMapWorkers
from langcost.planner.grid_paths import grid_distances, grid_distances_scipy

PX = 32


def test_goal_maps_built_in_worker_processes_are_the_ones_built_in_place() -> None:
    rng = np.random.default_rng(3)
    coll = np.zeros((PX, PX), np.float32)
    coll[10:20, 12:16] = 1.0
    mask = np.zeros((PX, PX), np.float32)
    mask[4:10, :] = 1.0
    d = LanguageCost("d", "go left", rng.random((PX, PX), dtype=np.float32), np.ones((PX, PX), np.float32), mask)
    args = (Algorithm1Config(), (25.0, 5.0), np.array([[15.0, 14.0]]), 2.0)
    workers = GoalMapWorkers(1)
    try:
        [built] = workers.submit_many([(d, coll, *args)])[0].result(timeout=60)
    finally:
        workers.close()
    np.testing.assert_array_equal(built, goal_map(d, coll, *args))


def test_the_compiled_grid_dijkstra_gives_scipys_distances_exactly() -> None:
    rng = np.random.default_rng(11)
    for px in (1, 2, 17, 64):
        free = rng.random((px, px)) > 0.3
        factor = np.where(rng.random((px, px)) > 0.5, 1.0, 5.0)
        for src in ((0, 0), (px // 2, px - 1)):
            np.testing.assert_array_equal(grid_distances(free, factor, src), grid_distances_scipy(free, factor, src))
    blocked = np.zeros((8, 8), bool)  # from a blocked cell nothing is reachable, as scipy has it
    np.testing.assert_array_equal(
        grid_distances(blocked, np.ones((8, 8)), (3, 3)), grid_distances_scipy(blocked, np.ones((8, 8)), (3, 3))
    )


def test_a_batch_of_goal_maps_goes_out_as_one_job_per_worker_and_comes_back_in_order() -> None:
    rng = np.random.default_rng(5)
    coll = np.zeros((PX, PX), np.float32)
    coll[8:14, 10:20] = 1.0
    jobs = []
    for k in range(5):
        mask = np.zeros((PX, PX), np.float32)
        mask[:, 3 * k : 3 * k + 6] = 1.0
        d = LanguageCost(f"d{k}", "go left", rng.random((PX, PX), dtype=np.float32), np.ones((PX, PX)), mask)
        jobs.append((d, coll, Algorithm1Config(), (28.0, 2.0 + k), np.array([[11.0, 15.0]]), 2.0))
    workers = GoalMapWorkers(2)
    try:
        futures = workers.submit_many(jobs)
        built = [m for f in futures for m in f.result(timeout=60)]
    finally:
        workers.close()
    assert len(futures) == 2 and len(built) == 5
    for job, m in zip(jobs, built, strict=True):
        np.testing.assert_array_equal(m, goal_map(*job))
