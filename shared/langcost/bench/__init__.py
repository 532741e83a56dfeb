"""``langcost bench``: medians after warm-up, ratios from the same run.

* planner: one MPPI step (500 particles x horizon 30) for 1 environment, 64
  batched in one call, and the same 64 one after another; plus pytorch-mppi's
  ``MPPI_Batched`` on the same 64-environment problem for comparison.
* inference: one correction for 1, 16 and 64 environments batched, and 64
  single calls one after another.
* franka: camera, IK and control-step timings of the pybullet world.
* train: one optimiser step of the default model on a batch of 32, in float32
  and in bfloat16 autocast (what ``--precision auto`` picks where it is native).
* stack: a real local stack per size, say -> applied in every env and its
  parts (``langcost bench stack --help``; flags of its own).
* chaos: services of a running stack killed with SIGKILL while corrections
  stream in: what was acked and lost, recovery times (``langcost bench chaos --help``).
* soak: a steady stream of corrections for minutes: acks lost, say -> applied
  p99, memory growth of the services (``langcost bench soak --help``).
* load: the cores each service of a real stack uses, idle and with every robot
  driving to a goal, read from /proc (``langcost bench load --help``).
"""

from __future__ import annotations

import argparse
import platform

TARGETS = ("planner", "inference", "franka", "train", "stack", "chaos", "soak", "load")


def run(target: str, args: argparse.Namespace) -> dict:
    import torch

    torch.set_num_threads(2)
    meta = {
        "target": target,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "machine": platform.machine(),
        "repeats": args.repeats,
    }
    if target == "planner":
        from langcost.bench.planner import bench_planner

        return {**meta, **bench_planner(args.repeats)}
    if target == "inference":
        from langcost.bench.inference import bench_inference

        return {**meta, **bench_inference(args.repeats, args.model, args.precision)}
    if target == "train":
        from langcost.bench.train import bench_train

        return {**meta, **bench_train(max(3, args.repeats // 4))}
    if target == "franka":
        from langcost.bench.franka import bench_franka

        return {**meta, **bench_franka(repeats=args.repeats)}
    raise ValueError(f"unknown bench target {target!r}")
