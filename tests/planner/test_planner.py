"""The batched MPPI planner and its cost terms."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from langcost.config import PlannerConfig, WorldConfig
from langcost.planner.costs import CostState, RunningCost, bounds_cost, sample_maps, sample_maps_at
from langcost.planner.mppi import BatchedMPPI, smooth_sample_banks
from langcost.rollout.episodes import EpisodeSpec, run_episodes
from langcost.world.scene import PlacedObject, Scene, generate_scene

W = WorldConfig()


def _scene_with_box(x: float, y: float) -> Scene:
    return Scene(seed=0, objects=[PlacedObject("cheezit", x, y, 90)], starts=[(0.05, 0.05)], config=W)


def test_sample_banks_are_standard_normal_and_smooth() -> None:
    b = smooth_sample_banks(PlannerConfig())
    assert b.shape == (8, 2, 1, 500, 30)
    assert abs(float(b.mean())) < 0.05
    # neighbouring time steps are strongly correlated (knot interpolation)
    a = b[..., :-1].flatten()
    c = b[..., 1:].flatten()
    assert float(torch.corrcoef(torch.stack([a, c]))[0, 1]) > 0.8


def test_rollout_matches_stepwise_double_integrator() -> None:
    m = BatchedMPPI(PlannerConfig(particles=4, horizon=10), W, 2)
    states = torch.tensor([[0.1, 0.2, 0.01, -0.02], [0.3, 0.3, 0.0, 0.05]])
    acts = torch.randn(2, 2, 4, 10) * 0.1
    roll = m.rollout(states, acts)
    for n in range(2):
        for k in range(4):
            p, v = states[n, :2].clone(), states[n, 2:].clone()
            for t in range(10):
                v = v + acts[:, n, k, t] * W.dt
                p = p + v * W.dt
                assert torch.allclose(roll.positions[:, n, k, t], p, atol=1e-6)
                assert torch.allclose(roll.velocities[:, n, k, t], v, atol=1e-6)


def test_map_lookup_is_bilinear_on_pixel_centres() -> None:
    maps = torch.zeros(1, 1, 4, 4)
    maps[0, 0, 1, 2] = 1.0  # row 1 (from the top), col 2
    size = 0.4  # 0.1 m pixels: centre of (row 1, col 2) is x = 0.25, y = 0.25
    xy = torch.tensor([[0.25, 0.25]])
    assert float(sample_maps_at(maps, xy, size)[0, 0]) == pytest.approx(1.0)
    xy = torch.tensor([[0.30, 0.25]])
    assert float(sample_maps_at(maps, xy, size)[0, 0]) == pytest.approx(0.5)
    out = sample_maps(maps, torch.full((1, 3, 5), 0.25), torch.full((1, 3, 5), 0.25), size)
    assert out.shape == (1, 1, 3, 5)


def test_bounds_cost_is_zero_inside_and_distance_outside() -> None:
    x = torch.tensor([0.25, -0.1, 0.6])
    y = torch.tensor([0.25, 0.25, 0.7])
    c = bounds_cost(x.clone(), y.clone(), 0.5)
    assert c.tolist() == pytest.approx([0.0, 0.1, float(np.hypot(0.1, 0.2))])


def test_step_rejects_wrong_shapes() -> None:
    m = BatchedMPPI(PlannerConfig(), W, 3)
    cs = CostState.empty(3, 16)
    with pytest.raises(ValueError, match="states"):
        m.step(torch.zeros(2, 4), RunningCost(PlannerConfig().weights, W, cs))
    with pytest.raises(ValueError, match="cost_fn"):
        m.step(torch.zeros(3, 4), lambda roll: torch.zeros(3, 10))


def test_same_seed_same_plan() -> None:
    def run() -> torch.Tensor:
        m = BatchedMPPI(PlannerConfig(seed=3), W, 2)
        cs = CostState.empty(2, 16)
        cs.task_on[:] = 1
        cs.goal[:] = torch.tensor([0.4, 0.4])
        cost = RunningCost(PlannerConfig().weights, W, cs)
        st = torch.tensor([[0.1, 0.1, 0.0, 0.0], [0.2, 0.1, 0.0, 0.0]])
        return torch.stack([m.step(st, cost).action for _ in range(3)])

    assert torch.equal(run(), run())


def test_reaches_a_free_goal_within_bounds() -> None:
    s = Scene(seed=0, objects=[PlacedObject("spam", 0.45, 0.45, 0)], starts=[(0.08, 0.1)], config=W)
    res = run_episodes([EpisodeSpec(s, (0.08, 0.1), (0.3, 0.25), (0.3, 0.25))])[0]
    assert res.success
    assert res.steps < 80
    assert (res.trajectory >= 0).all() and (res.trajectory <= W.size_m).all()
    speeds = np.linalg.norm(np.diff(res.trajectory, axis=0), axis=1) / W.dt
    assert speeds.max() <= W.v_max + 1e-6


def test_goes_around_an_object_without_touching_it() -> None:
    s = _scene_with_box(0.25, 0.25)  # a box standing between start and goal
    res = run_episodes([EpisodeSpec(s, (0.25, 0.12), (0.12, 0.25), (0.12, 0.25))])[0]
    assert res.success
    assert not s.in_collision(res.trajectory[:, 0], res.trajectory[:, 1]).any()
    assert res.min_object_distance["cheezit"] > 0


def test_batched_episodes_report_each_environment() -> None:
    scenes = [generate_scene(i) for i in range(3)]
    specs = [
        EpisodeSpec(s, s.starts[0], (g.x, g.y), (g.x, g.y), meta={"i": i})
        for i, s in enumerate(scenes)
        for g in s.edge_goals()[:2]
    ]
    res = run_episodes(specs, batch=4)
    assert [r.spec.meta for r in res] == [sp.meta for sp in specs]
    assert sum(r.success for r in res) >= len(res) - 1


def test_a_slot_refilled_in_the_same_scene_plans_for_its_own_goal() -> None:
    """Each episode of a batch heads for its own goal, whatever ran in its slot before.

    One slot runs three episodes in one free scene one after another: the same collision mask each time and a
    fresh, unchanged Algorithm 1 state (version 0 like the last one's), so nothing but the state object itself
    tells the planner that its goal changed.
    """
    s = Scene(seed=0, objects=[PlacedObject("spam", 0.45, 0.45, 0)], starts=[(0.25, 0.25)], config=W)
    goals = [(0.1, 0.1), (0.4, 0.1), (0.1, 0.4)]
    specs = [EpisodeSpec(s, (0.25, 0.25), g, g, meta={"goal": g}) for g in goals]
    res = run_episodes(specs, batch=1)
    for r in res:
        assert r.success, r.spec.meta
        assert np.linalg.norm(r.trajectory[-1] - np.asarray(r.spec.meta["goal"])) < 0.02


def test_slower_and_faster_change_speed_and_still_reach_the_goal() -> None:
    from langcost.planner.correction import LanguageCost

    px = W.image_px
    s = Scene(seed=0, objects=[PlacedObject("spam", 0.45, 0.45, 0)], starts=[(0.05, 0.1)], config=W)

    def speed_map(value: float) -> LanguageCost:
        return LanguageCost(
            str(value),
            "",
            np.zeros((px, px), np.float32),
            np.full((px, px), value, np.float32),
            np.ones((px, px), np.float32),
        )

    goal = (0.35, 0.3)
    specs = [EpisodeSpec(s, (0.05, 0.1), goal, goal, c) for c in ([], [speed_map(0.5)], [speed_map(0.0)])]
    base, slow, fast = run_episodes(specs)
    assert base.success and slow.success and fast.success
    assert slow.mean_speed <= 0.8 * base.mean_speed
    assert fast.mean_speed > base.mean_speed
    fast_peak = (np.linalg.norm(np.diff(fast.trajectory, axis=0), axis=1) / W.dt).max()
    assert fast_peak > W.v_cruise * 1.05  # "faster" lifted the cruise limit
