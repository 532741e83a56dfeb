"""What the command modules share: JSON out, a result's lines, the model to load, the precision flag."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def write_json(obj: dict, path: str | None) -> None:
    text = json.dumps(obj, indent=2)
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text + "\n")


def print_result(obj: dict, as_json: bool, keys: list[str]) -> None:
    if as_json:
        print(json.dumps(obj, indent=2))
        return
    for k in keys:
        if k in obj:
            v = obj[k]
            print(f"{k:>28}: {v:.4f}" if isinstance(v, float) else f"{k:>28}: {v}")


def predictor(path: str | None, precision: str = "auto", text_reading: str = "intent", world: str = "2d"):
    """The checkpoint at ``path``, or the model shipped for ``world``'s camera."""
    from langcost.model.inference import CostPredictor

    return CostPredictor(path, precision=precision, text_reading=text_reading, world=world)


def add_precision(p: argparse.ArgumentParser) -> None:
    from langcost.config.model import PRECISIONS

    p.add_argument(
        "--precision",
        default="auto",
        choices=PRECISIONS,
        help="auto: bfloat16 where the CPU (or GPU) has it natively, else float32",
    )
