"""``langcost train``: maximum-likelihood training of C and M (paper, Sec. III).

Likelihoods:
  * C (position and velocity maps): a Laplace likelihood per pixel, i.e. an
    L1 loss. Demo targets jump from the ramp along the path to the fixed high
    cost just off it; the Laplace's median estimate keeps the ramp sharp at
    that jump where a Gaussian (L2) would blur the high cost into the path.
    For demos the position loss covers trajectory pixels only; for D_cmap
    the whole map. The velocity map is supervised everywhere for every sample.
  * M: a Bernoulli likelihood per pixel (binary cross-entropy) everywhere,
    with trajectory pixels weighted up since they are rare.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from langcost.config.model import ModelConfig, TrainConfig
from langcost.encoders import make_encoder
from langcost.model.checkpoint import load_checkpoint, save_checkpoint
from langcost.model.data import LoadedDataset, load_mixture, make_batch, parse_source
from langcost.model.precision import autocast, resolve_precision
from langcost.model.unet import LanguageCostModel


def losses(
    model: LanguageCostModel, batch: dict[str, torch.Tensor], mask_pos_weight: float, precision: str = "fp32"
) -> dict[str, torch.Tensor]:
    """Negative log-likelihoods (up to constants) of one batch; the network runs at ``precision``, losses in float32."""
    with autocast(precision):
        cost, mask_logits = model(batch["image"], batch["state"], batch["text"], batch["vision"])
    cost, mask_logits = cost.float(), mask_logits.float()
    pos, vel = cost[:, 0], cost[:, 1]
    target_m = batch["mask"]
    sup = torch.where(batch["everywhere"][:, None, None], torch.ones_like(target_m), target_m)
    l_pos = ((pos - batch["cost"]).abs() * sup).sum() / sup.sum().clamp_min(1.0)
    l_vel = (vel - batch["velocity"][:, None, None]).abs().mean()
    pw = torch.tensor(mask_pos_weight)
    l_mask = F.binary_cross_entropy_with_logits(mask_logits[:, 0], target_m, pos_weight=pw)
    if model.cfg.ablation == "no-mask":
        l_mask = l_mask * 0.0
    return {"loss": l_pos + l_vel + l_mask, "pos": l_pos, "vel": l_vel, "mask": l_mask}


@torch.no_grad()
def validate(
    model: LanguageCostModel, ds: LoadedDataset, idx: np.ndarray, batch_size: int = 64, precision: str = "fp32"
) -> dict[str, float]:
    """Cost error on the path (demos), velocity error, and mask IoU (the network at ``precision``)."""
    model.eval()
    err_sum = err_n = 0.0
    vel_err = []
    inter = union = 0.0
    p_inter = p_union = 0.0
    for s in range(0, len(idx), batch_size):
        b = make_batch(ds, idx[s : s + batch_size])
        with autocast(precision):
            cost, logits = model(b["image"], b["state"], b["text"], b["vision"])
        cost, logits = cost.float(), logits.float()
        demo = ~b["everywhere"]
        m = b["mask"]
        on = m * demo[:, None, None]
        err_sum += float(((cost[:, 0] - b["cost"]).abs() * on).sum())
        err_n += float(on.sum())
        vel_err.append((cost[:, 1] - b["velocity"][:, None, None]).abs().mean(dim=(1, 2)))
        pred = (logits[:, 0] > 0).float()
        inter += float((pred * m).sum())
        union += float(((pred + m) > 0).float().sum())
        d = demo[:, None, None].float()
        p_inter += float((pred * m * d).sum())
        p_union += float((((pred + m) > 0).float() * d).sum())
    model.train()
    return {
        "cost_error_on_path": err_sum / max(err_n, 1.0),
        "velocity_error": float(torch.cat(vel_err).mean()) if vel_err else 0.0,
        "mask_iou": inter / max(union, 1.0),
        "path_iou": p_inter / max(p_union, 1.0),  # demos only: the masks that are paths
    }


def train(
    data_dir: str | Path | list[str | Path],
    out: str | Path,
    model_cfg: ModelConfig | None = None,
    train_cfg: TrainConfig | None = None,
    resume: bool = False,
    progress: bool = True,
    limit_samples: int = 0,
    init: str | Path | None = None,
) -> dict:
    """Train and write a checkpoint to ``out`` (and ``out.state`` for resuming); returns metrics.

    ``data_dir`` is one dataset directory or several sources to mix (``DIR:N``, :func:`load_mixture`).

    ``init`` fine-tunes a checkpoint instead of starting from scratch: its configuration, weights and text
    whitening are kept (``model_cfg``'s architecture fields are ignored), and so is its calibrated mask
    reading, which the 2-D calibration cannot choose for another world's camera.
    """
    from tqdm import tqdm

    tc = train_cfg or TrainConfig()
    torch.manual_seed(tc.seed)
    torch.set_num_threads(tc.threads)
    precision = resolve_precision(tc.precision)
    mc = model_cfg or ModelConfig()
    start_blob: dict | None = None
    if init is not None:
        start_model, start_blob = load_checkpoint(init)
        mc = start_model.cfg
    sources = list(data_dir) if isinstance(data_dir, list | tuple) else [data_dir]
    cache = parse_source(sources[0])[0] / f"embeddings-{mc.encoder}.npz"
    encoder = make_encoder(mc.encoder, mc.encoder_model, mc.encoder_pretrained, cache=cache)
    ds = load_mixture(sources, encoder, tc.seed)
    train_idx = ds.indices("train")
    if start_blob is not None:
        want = start_blob["meta"].get("encoder_id")
        if want and want != encoder.id:
            raise ValueError(f"{init}: trained with encoder {want!r}, not {encoder.id!r}")
        if (mc.px, mc.text_dim, mc.image_dim) != (ds.px, encoder.text_dim, encoder.image_dim):
            raise ValueError(
                f"{init}: a {mc.px}-px model on {mc.text_dim}/{mc.image_dim}-d embeddings cannot be fine-tuned on "
                f"{ds.px}-px data with {encoder.text_dim}/{encoder.image_dim}-d embeddings"
            )
        model = start_model.train()
    else:
        mc = ModelConfig(**{**asdict(mc), "px": ds.px, "text_dim": encoder.text_dim, "image_dim": encoder.image_dim})
        model = LanguageCostModel(mc)
        texts = sorted({ds.records[i]["text"] for i in train_idx})
        if len(texts) > 1:
            model.fit_text_whitening(torch.from_numpy(encoder.encode_text(texts)))
    opt = torch.optim.AdamW(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    val_idx = ds.indices("val")
    if limit_samples:
        train_idx = train_idx[:limit_samples]
        val_idx = val_idx[: max(limit_samples // 4, 8)]
    steps_per_epoch = max(1, len(train_idx) // tc.batch_size)
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=tc.lr, total_steps=tc.epochs * steps_per_epoch, pct_start=0.15
    )
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    state_path = out.with_suffix(out.suffix + ".state")
    start_epoch, history, elapsed = 0, [], 0.0
    if resume and state_path.exists():
        st = torch.load(state_path, map_location="cpu", weights_only=False)
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["opt"])
        sched.load_state_dict(st["sched"])
        start_epoch, history, elapsed = st["epoch"], st["history"], st["elapsed"]
    rng = np.random.default_rng(tc.seed)
    for _ in range(start_epoch):  # keep the shuffles of a resumed run identical
        rng.permutation(len(train_idx))
    t0 = time.time() - elapsed
    stopped_early = False
    for epoch in range(start_epoch, tc.epochs):
        order = train_idx[rng.permutation(len(train_idx))]
        bar = tqdm(range(steps_per_epoch), desc=f"epoch {epoch + 1}/{tc.epochs}", unit="batch", disable=not progress)
        run = {"loss": 0.0, "pos": 0.0, "vel": 0.0, "mask": 0.0}
        for step in bar:
            b = make_batch(ds, order[step * tc.batch_size : (step + 1) * tc.batch_size])
            parts = losses(model, b, tc.mask_pos_weight, precision)
            opt.zero_grad(set_to_none=True)
            parts["loss"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            sched.step()
            for k in run:
                v = float(parts[k].detach())
                run[k] = 0.95 * run[k] + 0.05 * v if step else v
            bar.set_postfix({k: f"{v:.4f}" for k, v in run.items()})
        bar.close()
        metrics = validate(model, ds, val_idx, precision=precision)
        history.append({"epoch": epoch + 1, "train": run, "val": metrics, "minutes": (time.time() - t0) / 60})
        if progress:
            print(json.dumps(history[-1]), flush=True)
        torch.save(
            {
                "model": model.state_dict(),
                "opt": opt.state_dict(),
                "sched": sched.state_dict(),
                "epoch": epoch + 1,
                "history": history,
                "elapsed": time.time() - t0,
            },
            state_path,
        )
        if tc.max_minutes and (time.time() - t0) / 60 > tc.max_minutes:
            stopped_early = True
            break
    meta = {
        "encoder_id": encoder.id,
        "data_dir": " ".join(str(s) for s in sources),
        "data_fingerprint": ds.summary.get("fingerprint"),
        "data_seed": ds.summary.get("seed"),
        "train_config": asdict(tc),
        "precision": precision,
        "train_samples": int(len(train_idx)),
        "val_samples": int(len(val_idx)),
        "history": history,
        "val_metrics": history[-1]["val"] if history else {},
        "minutes": (time.time() - t0) / 60,
        "stopped_early": stopped_early,
        "path_mask_offset_px": 0.0,  # its demo masks lie on their paths (see CostPredictor.map_offset_px)
    }
    if start_blob is not None:
        start_meta = start_blob.get("meta", {})
        meta["fine_tuned_from"] = {
            "checkpoint": str(init),
            "data_fingerprint": start_meta.get("data_fingerprint"),
            "train_samples": start_meta.get("train_samples"),
        }
        if "mask_reading" in start_meta:
            meta["mask_reading"] = start_meta["mask_reading"]
    save_checkpoint(out, model, meta)
    return meta
