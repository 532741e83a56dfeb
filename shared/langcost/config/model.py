"""Configuration of the language-cost model (the paper's Fig. 3)."""

from __future__ import annotations

from dataclasses import dataclass

TRUNKS = ("pair", "shared")  # C and M as two U-Nets, or one U-Net with both heads
ABLATIONS = ("none", "no-language", "no-vision", "no-unet-encoder", "no-mask")
ENCODERS = ("minilm", "clip")
PRECISIONS = ("auto", "fp32", "bf16")  # see precision.py


@dataclass(frozen=True)
class ModelConfig:
    """Two networks (cost C and mask M), each a U-Net with a language stream.

    px: side of the model's input image and output maps.
    text_dim / image_dim: embedding sizes of the frozen encoder (image_dim 0
    when the encoder has no image tower, as with ``minilm``).
    """

    px: int = 64
    base_channels: int = 16
    depth: int = 4  # down-sampling levels: px -> px / 2**depth at the bottleneck
    text_dim: int = 384
    image_dim: int = 0
    embed_channels: int = 64  # the embeddings are projected to this many bottleneck channels
    encoder: str = "minilm"
    encoder_model: str = ""  # open_clip model name for ``clip``
    encoder_pretrained: str = ""  # open_clip tag or local checkpoint path for ``clip``
    ablation: str = "none"
    film: bool = True  # the embedding also modulates every U-Net block
    coords: bool = True  # x / y coordinate channels beside image and state
    trunk: str = "pair"  # "shared": one U-Net draws C and M (half the work of a pair at the same width)

    def __post_init__(self) -> None:
        if self.ablation not in ABLATIONS:
            raise ValueError(f"ablation: {self.ablation!r} is not one of {ABLATIONS}")
        if self.trunk not in TRUNKS:
            raise ValueError(f"trunk: {self.trunk!r} is not one of {TRUNKS}")
        if self.encoder not in ENCODERS:
            raise ValueError(f"encoder: {self.encoder!r} is not one of {ENCODERS}")
        if self.px % (2**self.depth) != 0:
            raise ValueError(f"px: {self.px} must be divisible by 2**depth = {2**self.depth}")
        if self.base_channels < 4:
            raise ValueError("base_channels: must be >= 4")
        if self.text_dim < 1:
            raise ValueError("text_dim: must be >= 1")


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 8
    batch_size: int = 32
    lr: float = 2e-3
    weight_decay: float = 1e-4
    seed: int = 0
    mask_pos_weight: float = 10.0  # trajectory pixels are rare: weight them up in the mask's BCE
    threads: int = 2
    max_minutes: float = 0.0  # stop after this many minutes (0: no limit)
    precision: str = (
        "auto"  # "bf16" where the CPU has native bfloat16 (`langcost bench train`), else "fp32"; see precision.py
    )

    def __post_init__(self) -> None:
        if self.epochs < 1:
            raise ValueError("epochs: must be >= 1")
        if self.batch_size < 1:
            raise ValueError("batch_size: must be >= 1")
        if self.lr <= 0:
            raise ValueError("lr: must be positive")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision: {self.precision!r} is not one of {PRECISIONS}")
