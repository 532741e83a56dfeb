"""Batched inference: one text and N observations in, N language costs out.

The text is encoded once (and cached); all N (image, robot state) pairs go
through C and M in one forward pass. This is what the inference service and
the evaluations call.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from langcost.config import Algorithm1Config
from langcost.encoders import CachedEncoder, make_encoder
from langcost.instructions import Kind
from langcost.language.grounding import resolve
from langcost.language.intent import Intent, IntentReader, load_intent
from langcost.model.checkpoint import MODEL_NAMES, load_checkpoint, resolve_checkpoint
from langcost.model.precision import autocast, resolve_precision
from langcost.planner.correction import LanguageCost, MaskReading, classify_mask
from langcost.world.render import PixelMap, robot_state_map

MAX_TEXT_CHARS = 512


@dataclass(frozen=True)
class Prediction:
    """One environment's output, maps (P, P) in [0, 1] at the model's resolution."""

    position: np.ndarray
    velocity: np.ndarray
    mask: np.ndarray  # probability that a state is on the path
    kind: Kind
    reading: MaskReading = MaskReading()

    def language_cost(self, id: str, text: str, px: int) -> LanguageCost:
        """Resize to the planner's map size and wrap as Algorithm 1's LanguageCost.

        A goal's mask is read with ``reading``: the returned mask is the states not ruled out, and its
        position cost already blends toward the off-mask cost where the mask is unsure.
        """

        def rs(m: np.ndarray) -> np.ndarray:
            return cv2.resize(m.astype(np.float32), (px, px), interpolation=cv2.INTER_LINEAR)

        position = rs(self.position)
        if self.kind == Kind.GOAL:
            prob = rs(self.mask)
            mask = (self.reading.weight(prob) > 0).astype(np.float32)
            position = self.reading.cost(position, prob)
        else:
            mask = np.ones((px, px), np.float32)
        return LanguageCost(
            id=id, text=text, position=position, velocity=rs(self.velocity), mask=mask, assigned_kind=self.kind
        )


def shift_map(m: np.ndarray, px: float) -> np.ndarray:
    """``m`` moved by ``px`` pixels along both columns and rows (bilinear; edges repeat)."""
    warp = np.float32([[1, 0, px], [0, 1, px]])
    return cv2.warpAffine(
        np.asarray(m, np.float32),
        warp,
        (m.shape[1], m.shape[0]),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )


def validate_text(text: object) -> str:
    """Reject what a user could not have meant; returns the stripped text."""
    if not isinstance(text, str):
        raise ValueError(f"text: expected a string, got {type(text).__name__}")
    t = text.strip()
    if not t:
        raise ValueError("text: empty correction")
    if len(t) > MAX_TEXT_CHARS:
        raise ValueError(f"text: {len(t)} characters, at most {MAX_TEXT_CHARS}")
    return t


class RefusedText(ValueError):
    """The text is not a correction this system understands, or names an object it does not know."""


TEXT_READINGS = ("intent", "raw")


class CostPredictor:
    """The shipped (or any) checkpoint with its encoder and intent reader, ready for batched calls.

    ``text_reading="intent"`` (the default) reads each text with the intent reader and conditions the cost
    network on the intent's canonical phrasing; ``"raw"`` gives the network the text itself, as it was
    trained, and refuses nothing (for comparisons). Without a checkpoint it loads the model shipped for
    ``world``'s camera.
    """

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        device: str = "cpu",
        encoder: CachedEncoder | None = None,
        algo: Algorithm1Config | None = None,
        precision: str = "auto",
        text_reading: str = "intent",
        intent_path: str | Path | None = None,
        world: str = "2d",
    ) -> None:
        self.model, self.blob = load_checkpoint(checkpoint, device, world)
        shipped = not checkpoint or str(checkpoint) in MODEL_NAMES
        self.loaded_from = f"shipped {resolve_checkpoint(checkpoint, world).name}" if shipped else str(checkpoint)
        self.cfg = self.model.cfg
        self.device = torch.device(device)
        self.precision = resolve_precision(precision, self.device)
        if self.precision == "bf16":  # oneDNN's bfloat16 convolutions are fastest on channels-last tensors
            self.model = self.model.to(memory_format=torch.channels_last)
        self.algo = algo or Algorithm1Config()
        self.encoder = encoder or make_encoder(self.cfg.encoder, self.cfg.encoder_model, self.cfg.encoder_pretrained)
        want = self.blob["meta"].get("encoder_id")
        if want and want != self.encoder.id:
            raise ValueError(f"checkpoint was trained with encoder {want!r}, got {self.encoder.id!r}")
        self.reading = MaskReading.of(self.algo, self.blob["meta"].get("mask_reading"))
        # A checkpoint that does not say was trained on demo masks drawn half a pixel right of and below their
        # paths (cv2's pixel centres read as the PixelMap's); its goal maps are moved back by that much.
        self.map_offset_px = float(self.blob["meta"].get("path_mask_offset_px", 0.5))
        if text_reading not in TEXT_READINGS:
            raise ValueError(f"text_reading: {text_reading!r} is not one of {TEXT_READINGS}")
        self.text_reading = text_reading
        self.intents: IntentReader | None = None
        if text_reading == "intent":
            text_encoder = self.encoder if self.encoder.id.startswith("minilm") else make_encoder("minilm")
            self.intents = load_intent(intent_path, text_encoder)
        self._lock = threading.Lock()  # torch modules are not safe to call from several threads at once

    @property
    def px(self) -> int:
        return self.cfg.px

    def prepare_image(self, image: np.ndarray) -> np.ndarray:
        """Any-size RGB uint8 (H, W, 3) -> the model's (P, P, 3)."""
        im = np.asarray(image)
        if im.ndim != 3 or im.shape[2] != 3 or im.dtype != np.uint8:
            raise ValueError(f"image: expected (H, W, 3) uint8, got {im.shape} {im.dtype}")
        if im.shape[0] != self.px or im.shape[1] != self.px:
            im = cv2.resize(im, (self.px, self.px), interpolation=cv2.INTER_AREA)
        return im

    def read(self, text: str) -> Intent | None:
        """The intent of a (validated) text; None when texts go to the network as they are."""
        text = validate_text(text)
        if self.intents is None:
            return None
        with self._lock:
            return self.intents.read(text)

    def wording(self, intent: Intent) -> str:
        """An intent in words: the training phrasing the network is conditioned on (what "did you mean" says)."""
        if self.intents is None:
            return intent.text
        return self.intents.canonical_text(intent)

    def model_text(self, text: str, intent: Intent | None = None) -> str:
        """What the cost network is conditioned on for ``text``; RefusedText when the intent is refused."""
        text = validate_text(text)
        if self.intents is None:
            return text
        intent = intent or self.read(text)
        assert intent is not None
        if not intent.ok:
            raise RefusedText(f"{text!r}: {intent.error}")
        return self.intents.canonical_text(intent)

    @torch.no_grad()
    def predict(
        self,
        text: str,
        images: np.ndarray | list[np.ndarray],
        robot_xy: np.ndarray,
        size_m: float = 0.5,
        intent: Intent | None = None,
        object_xy: Sequence[Mapping[str, Sequence[float]]] | None = None,
    ) -> list[Prediction]:
        """text, images (N, H, W, 3) uint8, robot_xy (N, 2) metres -> N predictions, one forward pass.

        Grounding per environment is the caller's (it knows what each camera sees); a text the intent reader
        refuses raises RefusedText. ``object_xy`` (per env: object -> centre as its camera sees it) resolves a
        robot-relative reading ("behind the bleach") into the edge it means from each robot, so every env is
        conditioned on its own absolute relation; without it the network reads the robot-relative phrasing.
        """
        ims = np.stack([self.prepare_image(im) for im in images])
        xy = np.asarray(robot_xy, np.float32).reshape(-1, 2)
        if len(xy) != len(ims):
            raise ValueError(f"robot_xy: {len(xy)} positions for {len(ims)} images")
        if object_xy is not None and len(object_xy) != len(ims):
            raise ValueError(f"object_xy: {len(object_xy)} entries for {len(ims)} images")
        if object_xy is not None and self.intents is not None:
            intent = intent or self.read(text)
            assert intent is not None
            env_texts = [self.model_text(text, resolve(intent, p, seen)) for p, seen in zip(xy, object_xy, strict=True)]
        else:
            env_texts = [self.model_text(text, intent)] * len(ims)
        n = len(ims)
        distinct = sorted(set(env_texts))
        rows = torch.from_numpy(self.encoder.encode_text(distinct))
        t_emb = rows[[distinct.index(t) for t in env_texts]]
        v_emb = torch.from_numpy(self.encoder.encode_image(ims)) if self.encoder.image_dim else None
        image = torch.from_numpy(ims).permute(0, 3, 1, 2).float().div_(255.0)
        state = torch.from_numpy(robot_state_map(xy, PixelMap(size_m, self.px)))[:, None]
        fmt = torch.channels_last if self.precision == "bf16" else torch.contiguous_format
        with self._lock, autocast(self.precision, self.device):
            cost, logits = self.model(
                image.to(self.device, memory_format=fmt),
                state.to(self.device, memory_format=fmt),
                t_emb.to(self.device),
                v_emb.to(self.device) if v_emb is not None else None,
            )
        cost = cost.float().cpu().numpy()
        prob = torch.sigmoid(logits.float()).cpu().numpy()[:, 0]
        out = []
        for i in range(n):
            mask = np.ones_like(prob[i]) if self.cfg.ablation == "no-mask" else prob[i]
            kind = classify_mask(mask, self.algo)
            position = cost[i, 0]
            if kind == Kind.GOAL and self.map_offset_px:
                position, mask = shift_map(position, -self.map_offset_px), shift_map(mask, -self.map_offset_px)
            out.append(Prediction(position=position, velocity=cost[i, 1], mask=mask, kind=kind, reading=self.reading))
        return out
