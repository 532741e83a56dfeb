"""Write a model card (Markdown) from a checkpoint's own record and an evaluation result."""

from __future__ import annotations

import json
from pathlib import Path

from langcost.model.checkpoint import load_checkpoint


def model_card(checkpoint: str | Path, command: str, eval_json: str | Path | None = None) -> str:
    _, blob = load_checkpoint(checkpoint)
    meta = blob["meta"]
    cfg = blob["model_config"]
    size_mb = Path(checkpoint).stat().st_size / 2**20
    lines = [
        "# langcost default model",
        "",
        "The language-cost model shipped with langcost: C (position and velocity maps) and M (mask), each a",
        "U-Net over the top-down image and the robot-state map with the frozen sentence embedding joined at the",
        "bottleneck (the paper's Fig. 3).",
        "",
        "| field | value |",
        "|---|---|",
        f"| command | `{command}` |",
        f"| encoder | {meta['encoder_id']} |",
        f"| model config | {json.dumps(cfg)} |",
        f"| data | `{meta['data_dir']}`, seed {meta['data_seed']}, fingerprint {meta['data_fingerprint']} |",
        f"| training samples | {meta['train_samples']} (validation {meta['val_samples']}) |",
        f"| training config | {json.dumps(meta['train_config'])} |",
        f"| precision | {meta.get('precision', 'fp32')} (autocast; weights and losses float32) |",
        f"| time taken | {meta['minutes']:.1f} min on 2 CPU cores |",
        f"| file size | {size_mb:.1f} MB (float16 weights) |",
        "",
        "## Validation, per epoch",
        "",
        "| epoch | minutes | train loss | cost error on path | velocity error | mask IoU | path IoU (demos) |",
        "|---|---|---|---|---|---|---|",
    ]
    for h in meta["history"]:
        v = h["val"]
        lines.append(
            f"| {h['epoch']} | {h['minutes']:.1f} | {h['train']['loss']:.4f} | {v['cost_error_on_path']:.4f} | "
            f"{v['velocity_error']:.4f} | {v['mask_iou']:.3f} | {v.get('path_iou', float('nan')):.3f} |"
        )
    cal = meta.get("mask_calibration")
    if meta.get("mask_reading") and cal:
        low, high = meta["mask_reading"]
        lines += [
            "",
            f"## Mask reading (`langcost calibrate`, {cal['split']} split, {cal['episodes']} goal directives, "
            f"seed {cal['seed']})",
            "",
            f"Chosen: low {low:.2f}, high {high:.2f} (a state under low is ruled out, over high keeps C, "
            "in between C blends to the off-mask cost).",
            "",
            "| low | high | success |",
            "|---|---|---|",
        ]
        lines += [f"| {r['low']:.2f} | {r['high']:.2f} | {r['success_rate']:.1%} |" for r in cal["readings"]]
    if eval_json:
        res = json.loads(Path(eval_json).read_text())
        lines += [
            "",
            f"## Goal-as-language, {res['suite']} {res['split']} split (seed {res['seed']})",
            "",
            f"Success {res['success_rate']:.1%} over {res['episodes']} episodes.",
            "",
            "| type | episodes | success | short | medium | long |",
            "|---|---|---|---|---|---|",
        ]
        for t, v in res["by_type"].items():

            def cell(x: dict) -> str:
                return "-" if x["success_rate"] is None else f"{x['success_rate']:.0%} ({x['episodes']})"

            lines.append(
                f"| {t} | {v['episodes']} | {v['success_rate']:.0%} | {cell(v['short'])} | {cell(v['medium'])} "
                f"| {cell(v['long'])} |"
            )
    return "\n".join(lines) + "\n"
