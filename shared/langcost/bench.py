"""``langcost bench``: medians after warm-up, ratios from the same run.

* planner: one MPPI step (500 particles x horizon 30) for 1 environment, 64
  batched in one call, and the same 64 one after another; plus pytorch-mppi's
  ``MPPI_Batched`` on the same 64-environment problem for comparison.
* inference: one correction for 1, 16 and 64 environments batched, and 64
  single calls one after another.
* franka: camera, IK and control-step timings of the pybullet world.
* train: one optimiser step of the default model on a batch of 32, in float32
  and in bfloat16 autocast (what ``--precision auto`` picks where it is native).
"""

from __future__ import annotations

import argparse
import platform
import time
from collections.abc import Callable

import numpy as np
import torch

from langcost.config import PlannerConfig, WorldConfig
from langcost.planner.controller import BatchedController
from langcost.planner.correction import LanguageCost
from langcost.world.render import collision_mask, render_frame
from langcost.world.scene import generate_scene


def median_ms(fn: Callable[[], object], repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts) * 1e3)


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
            lc = LanguageCost(f"bench-{i}", "bench", rng.random((px, px), dtype=np.float32), np.ones((px, px), np.float32),
                              (rng.random((px, px)) > 0.7).astype(np.float32))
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

    ctl = MPPI_Batched(dynamics, cost, 4, torch.eye(2) * (0.3 * wcfg.a_max) ** 2, num_envs=n, num_samples=k,
                       horizon=pcfg.horizon, lambda_=pcfg.temperature, u_min=torch.full((2,), -wcfg.a_max),
                       u_max=torch.full((2,), wcfg.a_max))
    states = torch.zeros(n, 4)
    states[:, :2] = torch.tensor([s.starts[0] for s in scenes])
    return median_ms(lambda: ctl.command(states), repeats, warmup=2)


def bench_inference(repeats: int, model: str | None, precision: str = "auto") -> dict:
    from langcost.model.inference import CostPredictor

    pred = CostPredictor(model, precision=precision)
    wcfg = WorldConfig()
    scenes = [generate_scene(2000 + i, wcfg) for i in range(64)]
    ims = np.stack([render_frame(s).rgb for s in scenes])
    xy = np.array([s.starts[0] for s in scenes])
    text = "go to the left of the bleach"
    out: dict[str, object] = {"model_px": pred.px, "precision": pred.precision}
    for n in (1, 16, 64):
        out[f"latency_ms_{n}env" if n < 64 else "latency_ms_64env_batched"] = median_ms(lambda n=n: pred.predict(text, ims[:n], xy[:n]), repeats)
    out["latency_ms_64env_sequential"] = median_ms(lambda: [pred.predict(text, ims[i : i + 1], xy[i : i + 1]) for i in range(64)],
                                                   max(3, repeats // 4), warmup=1)
    out["batching_gain_64"] = out["latency_ms_64env_sequential"] / out["latency_ms_64env_batched"]  # type: ignore[operator]
    return out


def bench_train(repeats: int, batch_size: int = 32) -> dict:
    from langcost.model.config import ModelConfig, TrainConfig
    from langcost.model.precision import native_bf16
    from langcost.model.train import losses
    from langcost.model.unet import LanguageCostModel

    cfg, tc = ModelConfig(), TrainConfig()
    g = torch.Generator().manual_seed(0)
    p, b = cfg.px, batch_size
    batch = {"image": torch.rand(b, 3, p, p, generator=g), "state": torch.rand(b, 1, p, p, generator=g),
             "text": torch.randn(b, cfg.text_dim, generator=g), "vision": None, "cost": torch.rand(b, p, p, generator=g),
             "mask": (torch.rand(b, p, p, generator=g) > 0.9).float(), "velocity": torch.rand(b, generator=g),
             "everywhere": torch.rand(b, generator=g) > 0.8}
    out: dict[str, object] = {"batch_size": b, "model_px": p, "native_bf16": native_bf16()}
    for precision in ("fp32", "bf16"):
        torch.manual_seed(0)
        model = LanguageCostModel(cfg).train()
        opt = torch.optim.AdamW(model.parameters(), lr=tc.lr)

        def step(model: LanguageCostModel = model, opt: torch.optim.Optimizer = opt, precision: str = precision) -> None:
            loss = losses(model, batch, tc.mask_pos_weight, precision)["loss"]
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        out[f"train_step_ms_{precision}"] = median_ms(step, repeats, warmup=2)
    out["bf16_speedup"] = out["train_step_ms_fp32"] / out["train_step_ms_bf16"]  # type: ignore[operator]
    return out


def run(target: str, args: argparse.Namespace) -> dict:
    torch.set_num_threads(2)
    meta = {"target": target, "torch": torch.__version__, "threads": torch.get_num_threads(), "machine": platform.machine(),
            "repeats": args.repeats}
    if target == "planner":
        return {**meta, **bench_planner(args.repeats)}
    if target == "inference":
        return {**meta, **bench_inference(args.repeats, args.model, args.precision)}
    if target == "train":
        return {**meta, **bench_train(max(3, args.repeats // 4))}
    if target == "franka":
        from langcost.franka.bench import bench_franka

        return {**meta, **bench_franka(repeats=args.repeats)}
    raise ValueError(f"unknown bench target {target!r}")
