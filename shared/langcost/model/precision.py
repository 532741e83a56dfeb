"""Numeric precision of the model's convolutions: float32, or bfloat16 where the hardware has it.

On CPUs with bfloat16 matrix units (AMX, or AVX-512 BF16) oneDNN runs the U-Net's
convolutions several times faster in bfloat16 than in float32, for training and for
batched inference alike; elsewhere bfloat16 is emulated and slower, so ``auto`` picks
it only where it is native. Weights, losses and outputs stay float32 (autocast).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

from langcost.config.model import PRECISIONS


def native_bf16(device: torch.device | str = "cpu") -> bool:
    """True where bfloat16 convolutions run on native hardware."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type != "cpu" or not torch.backends.mkldnn.is_available():
        return False
    return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())


def resolve_precision(precision: str, device: torch.device | str = "cpu") -> str:
    """``auto`` -> ``bf16`` where native, else ``fp32``; the others are returned as given."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision: {precision!r} is not one of {PRECISIONS}")
    if precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    return precision


@contextlib.contextmanager
def autocast(precision: str, device: torch.device | str = "cpu") -> Iterator[None]:
    """Run the enclosed model calls at ``precision`` (already resolved: ``fp32`` or ``bf16``)."""
    device = torch.device(device)
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16"):
        yield
