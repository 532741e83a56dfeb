"""Training targets sit where the trajectory is: a map biased by half a pixel teaches the model that bias."""

import numpy as np
import pytest

from langcost.data.targets import path_targets
from langcost.world.render import PixelMap


@pytest.mark.parametrize("direction", [(0.0, -0.1), (0.0, 0.1), (-0.1, 0.0), (0.1, 0.0), (0.07, 0.07)])
def test_the_path_mask_is_centred_on_the_path(direction: tuple[float, float]) -> None:
    pm = PixelMap(0.5, 64)
    rng = np.random.default_rng(0)
    offsets = []
    for _ in range(100):
        start = rng.uniform(0.12, 0.38, 2)
        traj = start + np.linspace(0.0, 1.0, 30)[:, None] * np.asarray(direction)
        _, mask = path_targets(traj, pm, goal_disc_px=0.0)
        rows, cols = np.nonzero(mask)
        cr = pm.to_pixel(traj)
        # the mask's cells against the nearest path point, in pixels
        centres = np.stack([cols + 0.5, rows + 0.5], axis=1)
        nearest = cr[((centres[:, None, :] - cr[None]) ** 2).sum(-1).argmin(1)]
        offsets.append((centres - nearest).mean(0))
    mean = np.mean(offsets, axis=0)
    assert np.all(np.abs(mean) < 0.15), mean  # drawn at cv2's integer centres it was +0.5 px in col and row


def test_the_cost_falls_to_zero_at_the_goal_along_the_mask() -> None:
    pm = PixelMap(0.5, 64)
    traj = np.array([0.1, 0.25]) + np.linspace(0.0, 1.0, 40)[:, None] * np.array([0.2, 0.0])
    cost, mask = path_targets(traj, pm)
    on = mask > 0.5
    goal_col, goal_row = pm.to_pixel(traj[-1])
    lowest = on & (cost <= cost[on].min() + 1e-6)  # the cells nearest the end tie at 0
    rows, cols = np.nonzero(lowest)
    assert abs(cols.mean() + 0.5 - goal_col) <= 0.5 and abs(rows.mean() + 0.5 - goal_row) <= 0.5
    assert cost[~on].min() == 1.0 and cost[on].max() < 1.0
