"""The fused rollout + cost (planner/fused.py) against the tensor reference (RunningCost), term by term."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from langcost.config import CostWeights, PlannerConfig, WorldConfig
from langcost.planner.controller import BatchedController
from langcost.planner.costs import CH, CostState, RunningCost
from langcost.planner.mppi import BatchedMPPI

pytest.importorskip("numba")

N, PX = 3, 32


def cost_state(rng: np.random.Generator, used: int) -> CostState:
    cs = CostState.empty(N, PX)
    maps = rng.random((N, 5, PX, PX), dtype=np.float32)
    maps[:, CH["collision"]] = (maps[:, CH["collision"]] > 0.8).astype(np.float32)
    maps[:, used:] = 0.0
    cs.maps = torch.from_numpy(maps)
    cs.goal = torch.tensor([[0.3, 0.4], [0.1, 0.45], [0.25, 0.05]])
    cs.task_on = torch.tensor([1.0, 0.0, 1.0])
    cs.goal_on = torch.tensor([0.0, 1.0, 1.0])
    cs.refresh()
    assert cs.channels_used == used
    return cs


@pytest.mark.parametrize("used", [1, 2, 3, 5])
@pytest.mark.parametrize("smooth", [0.0, 0.05])
def test_fused_totals_match_the_tensor_cost_for_every_map_channel(used: int, smooth: float) -> None:
    rng = np.random.default_rng(used)
    world = WorldConfig()
    weights = dataclasses.replace(CostWeights(), smooth=smooth)
    pcfg = PlannerConfig(particles=64, horizon=12, knots=4)
    mppi = BatchedMPPI(pcfg, world, N)
    mppi.mean = torch.from_numpy(rng.normal(0, 0.5, (2, N, pcfg.horizon)).astype(np.float32))
    cost = RunningCost(weights, world, cost_state(rng, used))
    states = torch.tensor([[0.1, 0.1, 0.05, 0.0], [0.48, 0.3, 0.2, -0.1], [0.02, 0.49, -0.1, 0.1]])
    actions = mppi.sample_actions()
    reference = cost(mppi.rollout(states, actions)) @ mppi.discount
    fused = cost.totals(states, actions, mppi.discount)
    assert fused.shape == reference.shape == (N, pcfg.particles)
    np.testing.assert_allclose(fused.numpy(), reference.numpy(), rtol=2e-4, atol=2e-4)
    # the ranking MPPI weights by is the reference's
    assert (fused.argmin(1) == reference.argmin(1)).all()


def test_a_fused_controller_plans_like_the_tensor_one() -> None:
    world = WorldConfig()
    coll = np.zeros((2, PX, PX), np.float32)
    coll[:, 12:20, 14:18] = 1.0
    plans = {}
    for fused in (False, True):
        ctl = BatchedController(coll.copy(), PlannerConfig(particles=128, horizon=15, knots=4, fused=fused), world)
        ctl.set_goal(0, (0.4, 0.4))
        ctl.set_goal(1, (0.05, 0.45))
        states = np.array([[0.05, 0.05, 0, 0], [0.45, 0.05, 0, 0]], float)
        for _ in range(5):
            out = ctl.step(states)
        plans[fused] = out
    np.testing.assert_allclose(plans[True].actions, plans[False].actions, atol=1e-3)
    np.testing.assert_allclose(plans[True].plans, plans[False].plans, atol=1e-3)


def test_planning_a_subset_of_the_envs_costs_and_updates_only_their_rows() -> None:
    rng = np.random.default_rng(7)
    world = WorldConfig()
    pcfg = PlannerConfig(particles=64, horizon=12, knots=4, fused=True)
    cost = RunningCost(CostWeights(), world, cost_state(rng, 5))
    states = torch.tensor([[0.1, 0.1, 0.05, 0.0], [0.48, 0.3, 0.2, -0.1], [0.02, 0.49, -0.1, 0.1]])
    mppi = BatchedMPPI(pcfg, world, N)
    actions = mppi.sample_actions()
    full = cost.totals(states, actions, mppi.discount)
    rows = torch.tensor([2, 0])
    part = cost.totals(states[rows], actions[:, rows], mppi.discount, rows)
    np.testing.assert_array_equal(part.numpy(), full[rows].numpy())  # each row costed against its own env's maps
    everyone, some = BatchedMPPI(pcfg, world, N), BatchedMPPI(pcfg, world, N)
    before = some.mean.clone()
    a = everyone.step(states, cost)
    b = some.step(states[rows], cost, rows)
    np.testing.assert_allclose(b.action.numpy(), a.action[rows].numpy(), atol=1e-6)
    torch.testing.assert_close(some.mean[:, 1], before[:, 1])  # the env not planned keeps its plan
    with pytest.raises(ValueError, match="rows"):
        BatchedMPPI(dataclasses.replace(pcfg, fused=False), world, N).step(states[rows], cost, rows)


def _mixed_cost_state(rng: np.random.Generator) -> CostState:
    """Envs with different channels in use: collision only; all five; all but an empty constraint channel."""
    cs = cost_state(rng, 5)
    cs.maps[0, 1:] = 0.0
    cs.maps[2, CH["constraint"]] = 0.0
    cs.refresh()
    return cs


@pytest.mark.parametrize("particles", [37, 200])
def test_fused_totals_match_when_the_envs_use_different_channels_and_the_robots_leave_the_map(particles: int) -> None:
    # particle counts that fill no whole block, and (200, three envs) that split an env's particles over jobs
    rng = np.random.default_rng(11)
    world = WorldConfig()
    pcfg = PlannerConfig(particles=particles, horizon=20, knots=4)
    mppi = BatchedMPPI(pcfg, world, N)
    mppi.mean = torch.from_numpy(rng.normal(0, 0.8, (2, N, pcfg.horizon)).astype(np.float32))
    cost = RunningCost(dataclasses.replace(CostWeights(), smooth=0.05), world, _mixed_cost_state(rng))
    # on the far edges, and heading off them: lookups beyond the last row and column read the border
    states = torch.tensor([[0.49, 0.49, 0.3, 0.3], [0.5, 0.0, 0.3, -0.3], [0.0, 0.5, -0.3, 0.3]])
    actions = mppi.sample_actions()
    reference = cost(mppi.rollout(states, actions)) @ mppi.discount
    fused = cost.totals(states, actions, mppi.discount)
    np.testing.assert_allclose(fused.numpy(), reference.numpy(), rtol=2e-4, atol=2e-4)
    assert (fused.argmin(1) == reference.argmin(1)).all()


def test_the_fused_cost_sees_maps_written_in_place_and_replaced() -> None:
    # the packed copy of the maps is kept between calls: every way the controller changes them must reach it
    rng = np.random.default_rng(5)
    world = WorldConfig()
    pcfg = PlannerConfig(particles=64, horizon=12, knots=4)
    mppi = BatchedMPPI(pcfg, world, N)
    cs = cost_state(rng, 2)
    cost = RunningCost(CostWeights(), world, cs)
    states = torch.tensor([[0.1, 0.1, 0.05, 0.0], [0.48, 0.3, 0.2, -0.1], [0.02, 0.49, -0.1, 0.1]])
    actions = mppi.sample_actions()

    def check() -> None:
        reference = cost(mppi.rollout(states, actions)) @ mppi.discount
        np.testing.assert_allclose(cost.totals(states, actions, mppi.discount).numpy(), reference.numpy(), 2e-4, 2e-4)

    check()
    cs.maps = torch.from_numpy(cost_state(rng, 2).maps.numpy().copy())  # another tensor, as yet unwritten too
    check()
    cs.maps[1] = torch.from_numpy(rng.random((5, PX, PX), dtype=np.float32))  # one env, as BatchedController does
    cs.refresh()
    check()
    cs.maps[:, CH["collision"], :8] = 1.0  # a part of one channel of every env
    check()
