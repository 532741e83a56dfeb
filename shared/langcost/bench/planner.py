"""One MPPI step (500 particles x horizon 30): 1 env, 64 batched, 64 one after another, and pytorch-mppi."""

from __future__ import annotations

import numpy as np
import torch

from langcost.bench.timing import median_ms
from langcost.config import PlannerConfig, WorldConfig
from langcost.planner.controller import BatchedController
from langcost.planner.correction import LanguageCost
from langcost.world.render import collision_mask
from langcost.world.scene import generate_scene


def _controllers(n: int, with_language: bool) -> tuple[BatchedController, np.ndarray]:
    wcfg = WorldConfig()
    scenes = [generate_scene(1000 + i, wcfg) for i in range(n)]
    ctl = BatchedController(np.stack([collision_mask(s) for s in scenes]), PlannerConfig(), wcfg)
    states = np.zeros((n, 4))
    rng = np.random.default_rng(0)
    for i, s in enumerate(scenes):
        states[i, :2] = s.starts[0]
        g = s.edge_goals()[0]
        ctl.set_goal(i, (g.x, g.y))
        if with_language:
            px = wcfg.image_px
            lc = LanguageCost(
                f"bench-{i}",
                "bench",
                rng.random((px, px), dtype=np.float32),
                np.ones((px, px), np.float32),
                (rng.random((px, px)) > 0.7).astype(np.float32),
            )
            ctl.apply(i, lc)
    return ctl, states


def bench_planner(repeats: int) -> dict:
    out: dict[str, object] = {"particles": PlannerConfig().particles, "horizon": PlannerConfig().horizon}
    one, s1 = _controllers(1, True)
    out["step_ms_1env"] = median_ms(lambda: one.step(s1), repeats)
    many, s64 = _controllers(64, True)
    out["step_ms_64env_batched"] = median_ms(lambda: many.step(s64), repeats)
    singles = [_controllers(1, True) for _ in range(64)]
    out["step_ms_64env_sequential"] = median_ms(lambda: [c.step(s) for c, s in singles], max(3, repeats // 4), warmup=1)
    task_only, st = _controllers(64, False)
    out["step_ms_64env_batched_task_only"] = median_ms(lambda: task_only.step(st), repeats)
    out["batching_gain_64"] = out["step_ms_64env_sequential"] / out["step_ms_64env_batched"]  # type: ignore[operator]
    out["step_ms_64env_pytorch_mppi"] = bench_pytorch_mppi(64, max(3, repeats // 4))
    return out


def bench_pytorch_mppi(n: int, repeats: int) -> float:
    """pytorch-mppi's MPPI_Batched on the same double integrator and map-lookup cost, 64 envs."""
    from pytorch_mppi.mppi import MPPI_Batched

    from langcost.planner.costs import sample_maps

    wcfg, pcfg = WorldConfig(), PlannerConfig()
    scenes = [generate_scene(1000 + i, wcfg) for i in range(n)]
    maps = torch.from_numpy(np.stack([collision_mask(s) for s in scenes]))[:, None]
    goals = torch.tensor([[s.edge_goals()[0].x, s.edge_goals()[0].y] for s in scenes], dtype=torch.float32)
    k = pcfg.particles
    dt = wcfg.dt

    def dynamics(state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        v = state[:, 2:] + u * dt
        return torch.cat([state[:, :2] + v * dt, v], 1)

    def cost(state: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        s = state.view(n, k, 4)
        d = (s[..., :2] - goals[:, None]).norm(dim=-1)
        coll = sample_maps(maps, s[..., 0:1], s[..., 1:2], wcfg.size_m)[:, 0, :, 0]
        return (d + 10 * coll).reshape(-1)

    ctl = MPPI_Batched(
        dynamics,
        cost,
        4,
        torch.eye(2) * (0.3 * wcfg.a_max) ** 2,
        num_envs=n,
        num_samples=k,
        horizon=pcfg.horizon,
        lambda_=pcfg.temperature,
        u_min=torch.full((2,), -wcfg.a_max),
        u_max=torch.full((2,), wcfg.a_max),
    )
    states = torch.zeros(n, 4)
    states[:, :2] = torch.tensor([s.starts[0] for s in scenes])
    return median_ms(lambda: ctl.command(states), repeats, warmup=2)
