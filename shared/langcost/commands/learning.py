"""The model's data and training: ``datagen``, ``train``, ``train-intent``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from langcost.commands import common
from langcost.config import WORLDS


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """This group's subcommands on ``langcost``'s parser."""
    d = sub.add_parser("datagen", help="generate D_demos and D_cmap (runs the planner evaluation first)")
    d.add_argument("--envs", type=int, default=100, help="scenes (more are added until 50 hard cases exist)")
    d.add_argument("--starts", type=int, default=10, help="start positions per scene")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--px", type=int, default=64, help="side of the model's image and target maps")
    d.add_argument("--phrasings", default=None, help="phrasings JSON (default: the shipped training set)")
    d.add_argument(
        "--stuck-demos",
        type=int,
        default=3,
        help="goal directives per stalled planner episode, each a demo "
        "from where the robot stalled along the A* route to its goal (0: demos from the starts only)",
    )
    d.add_argument(
        "--world",
        default="2d",
        choices=WORLDS,
        help="franka: no planner runs; the Franka camera's images and A* routes on the arm's map, goals where the "
        "hand fits (a fine-tuning set, see `langcost train --init`)",
    )
    d.add_argument(
        "--demos-per-position", type=int, default=4, help="with --world franka: goal directives per robot position"
    )
    d.add_argument(
        "--contact-positions",
        type=int,
        default=6,
        help="with --world franka: robot positions per scene beside an object, besides the starts",
    )
    d.add_argument("--out", required=True, help="output directory")
    d.add_argument("--json", action="store_true", help="print the summary as JSON")
    d.add_argument("--quiet", action="store_true", help="no progress bars")
    d.set_defaults(func=cmd_datagen)
    t = sub.add_parser("train", help="train the language-cost model (C and M)")
    t.add_argument(
        "--data",
        required=True,
        nargs="+",
        metavar="DIR[:N]",
        help="dataset directory from `langcost datagen`; several mix, DIR:N drawing N training samples of DIR "
        "(and a tenth as many validation ones)",
    )
    t.add_argument("--out", required=True, help="checkpoint path (.pt); OUT.state is kept for --resume")
    t.add_argument(
        "--ablation", default="none", choices=["none", "no-language", "no-vision", "no-unet-encoder", "no-mask"]
    )
    t.add_argument("--encoder", default="minilm", choices=["minilm", "clip"])
    t.add_argument("--clip-model", default="", help="open_clip model name, with --encoder clip")
    t.add_argument("--clip-pretrained", default="", help="open_clip tag or local checkpoint path, with --encoder clip")
    t.add_argument("--epochs", type=int, default=8)
    t.add_argument("--batch-size", type=int, default=32)
    t.add_argument(
        "--base-channels", type=int, default=16, help="channels of the full-resolution level (doubling per level)"
    )
    t.add_argument(
        "--depth",
        type=int,
        default=4,
        help="down-sampling levels; with 128-px data, --depth 5 --base-channels 8 "
        "adds one cheap full-resolution level to the 64-px network",
    )
    t.add_argument(
        "--trunk",
        default="pair",
        choices=["pair", "shared"],
        help="pair: C and M as two U-Nets (the paper); shared: one U-Net draws both, half the work",
    )
    t.add_argument("--lr", type=float, default=2e-3)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--max-minutes", type=float, default=0.0, help="stop after this many minutes (0: no limit)")
    common.add_precision(t)
    t.add_argument("--limit", type=int, default=0, help="use only this many training samples (0: all)")
    t.add_argument("--resume", action="store_true", help="continue from OUT.state")
    t.add_argument(
        "--init",
        default=None,
        metavar="CHECKPOINT",
        help="fine-tune this checkpoint (its architecture, text whitening and mask reading are kept)",
    )
    t.add_argument("--json", action="store_true")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(func=cmd_train)
    ti = sub.add_parser(
        "train-intent", help="train the intent reader (type and referent of a text, and when to refuse)"
    )
    ti.add_argument(
        "--out", required=True, help="reader path (.pt); the shipped one is shared/langcost/weights/intent.pt"
    )
    ti.add_argument("--sentences", type=int, default=30_000, help="grammar sentences to train on")
    ti.add_argument("--epochs", type=int, default=20)
    ti.add_argument("--seed", type=int, default=0)
    ti.add_argument(
        "--parts",
        default="all",
        choices=["train", "all"],
        help="train: the grammar's train parts only (dev "
        "held out); all: a final reader on every part, with the thresholds the train-parts reader chose on dev",
    )
    ti.add_argument(
        "--probe-out", default=None, metavar="PATH", help="also keep the train-parts reader (for dev comparisons)"
    )
    ti.add_argument(
        "--report", nargs="*", default=["default"], help="phrasings files to report accuracy on (read only)"
    )
    ti.add_argument("--threads", type=int, default=2)
    ti.add_argument("--json", dest="json", action="store_true", help="print the result as JSON")
    ti.add_argument("--json-out", dest="json_out", default=None, metavar="OUT", help="write the result JSON here")
    ti.add_argument("--quiet", action="store_true")
    ti.set_defaults(func=cmd_train_intent)


def cmd_datagen(a: argparse.Namespace) -> int:
    from langcost.data.arm_datagen import generate_arm_dataset
    from langcost.data.datagen import generate_dataset
    from langcost.language.templates import load_phrasings

    common = {"px": a.px, "phrasings": load_phrasings(a.phrasings), "progress": not a.quiet}
    if a.world == "franka":
        summary = generate_arm_dataset(
            Path(a.out),
            a.envs,
            a.starts,
            a.seed,
            demos_per_position=a.demos_per_position,
            contact=a.contact_positions,
            **common,
        )
    else:
        summary = generate_dataset(Path(a.out), a.envs, a.starts, a.seed, stuck_demos=a.stuck_demos, **common)
    common.print_result(summary, a.json, ["samples", "envs", "fingerprint", "seconds"])
    print(f"wrote {a.out}/dataset.npz, samples.json, sheet.png", file=sys.stderr)
    return 0


def cmd_train(a: argparse.Namespace) -> int:
    from langcost.config.model import ModelConfig, TrainConfig
    from langcost.model.train import train

    mc = ModelConfig(
        encoder=a.encoder,
        encoder_model=a.clip_model,
        encoder_pretrained=a.clip_pretrained,
        ablation=a.ablation,
        base_channels=a.base_channels,
        depth=a.depth,
        trunk=a.trunk,
    )
    tc = TrainConfig(
        epochs=a.epochs,
        batch_size=a.batch_size,
        lr=a.lr,
        seed=a.seed,
        max_minutes=a.max_minutes,
        threads=a.threads,
        precision=a.precision,
    )
    meta = train(a.data, a.out, mc, tc, resume=a.resume, progress=not a.quiet, limit_samples=a.limit, init=a.init)
    out = {"checkpoint": a.out, "minutes": meta["minutes"], **meta["val_metrics"]}
    common.print_result(out, a.json, list(out))
    return 0


def cmd_train_intent(a: argparse.Namespace) -> int:
    import torch

    from langcost.encoders import make_encoder
    from langcost.language.intent import (
        IntentThresholds,
        accuracy,
        phrasing_utterances,
        save_intent,
        train_intent,
    )
    from langcost.language.templates import load_phrasings

    torch.set_num_threads(a.threads)
    enc = make_encoder("minilm")
    # the train parts alone first: the dev figures and the refusal thresholds come from a reader that never saw dev
    probe = train_intent(enc, n=a.sentences, seed=a.seed, epochs=a.epochs, parts="train", progress=not a.quiet)
    if a.probe_out:
        save_intent(probe, a.probe_out)
    reader = probe
    if a.parts == "all":
        reader = train_intent(
            enc,
            n=a.sentences,
            seed=a.seed,
            epochs=a.epochs,
            parts="all",
            thresholds=IntentThresholds(**probe.meta["thresholds"]),
            progress=not a.quiet,
        )
        reader.meta["dev_of_train_parts_reader"] = probe.meta["dev"]
    reports = {}
    for name in a.report:
        reports[name] = accuracy(reader, phrasing_utterances(load_phrasings(name)))
    reader.meta["reports"] = reports
    save_intent(reader, a.out)
    out = {"out": a.out, **{k: v for k, v in reader.meta.items() if k not in ("reports",)}, "reports": reports}
    common.write_json(out, a.json_out)
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"wrote {a.out}: thresholds {reader.meta['thresholds']}, {reader.meta['minutes']:.1f} min")
        for name, acc in [("dev (train-parts reader)", probe.meta["dev"]), *reports.items()]:
            print(
                f"  {name}: type {acc['type']:.3f}, referent {acc['referent']:.3f}, "
                f"applied right {acc['applied_right']:.3f}"
            )
    return 0
