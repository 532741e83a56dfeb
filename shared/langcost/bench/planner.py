"""One MPPI step (500 particles x horizon 30): 1 env, 64 batched, 64 one after another, and pytorch-mppi.

The 64-env step is also timed with the fused rollout and cost (planner/fused.py) against the tensor cost, both
on 1 and on 2 threads, and against pytorch-mppi (``pytorch_mppi_over_fused_2thread``: the ratio the control
loop is judged by, both figures from the same run), and taken apart (``profile_64env_ms``): sampling, rollout,
the tensor cost, the fused cost (2 threads, 1 thread) and the update, so the figure can be read against the
work (``rolled_states``: 64 x 500 x 30 states, each with its map lookups) and the fused pass's throughput
(``fused_mstates_per_s``, one thread).
"""

from __future__ import annotations

import numpy as np
import torch

from langcost.bench.timing import median_ms
from langcost.config import PlannerConfig, WorldConfig
from langcost.planner.controller import BatchedController
from langcost.planner.correction import LanguageCost
from langcost.world.render import collision_mask
from langcost.world.scene import generate_scene


def _controllers(
    n: int, with_language: bool, pcfg: PlannerConfig | None = None
) -> tuple[BatchedController, np.ndarray]:
    wcfg = WorldConfig()
    scenes = [generate_scene(1000 + i, wcfg) for i in range(n)]
    ctl = BatchedController(np.stack([collision_mask(s) for s in scenes]), pcfg or PlannerConfig(), wcfg)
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
    torch_threads = torch.get_num_threads()
    for threads in (1, 2):  # torch and the fused pass on the same number of threads
        torch.set_num_threads(threads)
        fused, sf = _controllers(64, True, PlannerConfig(fused=True, threads=threads))
        out[f"step_ms_64env_tensor_{threads}thread"] = median_ms(lambda: many.step(s64), repeats)
        out[f"step_ms_64env_fused_{threads}thread"] = median_ms(lambda: fused.step(sf), repeats)  # noqa: B023
        out[f"fused_gain_64_{threads}thread"] = (
            out[f"step_ms_64env_tensor_{threads}thread"] / out[f"step_ms_64env_fused_{threads}thread"]  # type: ignore[operator]
        )
    torch.set_num_threads(torch_threads)
    # the control loop's figure: the fused step against pytorch-mppi's on the same problem, both on 2 threads
    out["pytorch_mppi_over_fused_2thread"] = out["step_ms_64env_pytorch_mppi"] / out["step_ms_64env_fused_2thread"]  # type: ignore[operator]
    out.update(profile_step(many, s64, repeats))
    return out


def profile_step(ctl: BatchedController, states: np.ndarray, repeats: int) -> dict:
    """Where a 64-env step's time goes: each stage timed alone on the same inputs (ms, medians)."""
    mppi, st = ctl.mppi, torch.as_tensor(states, dtype=torch.float32)
    ctl.step(states)
    actions = mppi.sample_actions()
    roll = mppi.rollout(st, actions)
    cost = ctl.cost(roll)
    total = cost @ mppi.discount

    def update() -> None:
        w = torch.softmax(-(total - total.min(1, keepdim=True).values) / mppi.cfg.temperature, dim=1)
        torch.einsum("nk,dnkt->dnt", w, actions)
        torch.einsum("nk,dnkt->dn", w, (actions - mppi.mean[:, :, None]).square_())

    from langcost.planner import fused

    def fused_totals(threads: int) -> float:
        fused.set_threads(threads)
        return median_ms(lambda: ctl.cost.totals(st, actions, mppi.discount), repeats)

    prof = {
        "sample": median_ms(mppi.sample_actions, repeats),
        "rollout": median_ms(lambda: mppi.rollout(st, actions), repeats),
        "cost_tensor": median_ms(lambda: ctl.cost(roll) @ mppi.discount, repeats),
        "cost_fused_2thread": fused_totals(2),
        "cost_fused_1thread": fused_totals(1),
        "update": median_ms(update, repeats),
    }
    rolled = int(np.prod(actions.shape[1:]))
    return {
        "profile_64env_ms": {k: round(v, 3) for k, v in prof.items()},
        "rolled_states": rolled,
        "fused_mstates_per_s": round(rolled / prof["cost_fused_1thread"] / 1e3, 1),
    }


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
