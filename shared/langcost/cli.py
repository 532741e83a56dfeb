"""``langcost``: data generation, training, evaluation, benchmarks, pictures and the services.

Examples::

    langcost datagen --envs 100 --starts 10 --seed 0 --out data/default
    langcost train --data data/default --out runs/model.pt
    langcost datagen --world franka --envs 300 --seed 0 --out data/arm0   # the Franka camera's samples
    langcost train --data data/arm0:10000 data/default:9000 --init shared/langcost/weights/default.pt
        --epochs 1 --lr 2e-4 --out runs/franka.pt     # one command: fine-tuned for that camera
    langcost train-intent --out runs/intent.pt     # the text side: intent type and referent, refusals
    langcost eval --mode planner --envs 100 --starts 10 --seed 0 --json out/planner.json
    langcost eval --mode goal-as-language --suite solvable --split test --data data/default
    langcost calibrate --model runs/model.pt --data data/default --write   # how it reads its masks (val split)
    langcost bench planner --json out/bench-planner.json
    langcost bench load --envs 16 --seconds 5 --json out/bench-load.json   # CPU cores per service, idle and driving
    langcost render --seed 3 --out scene.png
    langcost predict --seed 3 --start 0 --text "go to the left of the bleach" --out predict.png
    langcost up --envs 16            # the whole stack as local processes
    langcost report --quick --out report/

Every command exits non-zero on failure and prints one line naming what went wrong.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from langcost.bench import TARGETS
from langcost.stack import exits

# service sub-commands live in the services package; each module has main(argv) -> int
SERVICE_COMMANDS = {
    "router": "run the zenoh router",
    "sim": "run the simulator (2-D world or pybullet Franka)",
    "perception": "turn camera frames into observations",
    "inference": "answer corrections with batched language-cost inference",
    "control": "batched MPPI control with Algorithm 1",
    "viewer": "serve the web page of every env (http://127.0.0.1:8700/)",
    "up": "run the compose.yaml services as local processes",
    "stack-eval": "the acceptance check (directive within 2 cm, stay-away) through a real stack",
}


def run_service(name: str, argv: list[str]) -> int:
    """The processes and the stack checks parse their own flags (``langcost sim --help``)."""
    if name == "router":
        from services import router as mod
    elif name == "sim":
        from services import sim as mod
    elif name == "perception":
        from services import perception as mod
    elif name == "inference":
        from services import inference as mod
    elif name == "control":
        from services import control as mod
    elif name == "viewer":
        from services import viewer as mod
    elif name == "up":
        from services import up as mod
    elif name == "stack-eval":
        from langcost.checks import stack_eval as mod
    else:
        raise KeyError(name)
    return int(mod.main(argv) or 0)


def _write_json(obj: dict, path: str | None) -> None:
    text = json.dumps(obj, indent=2)
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text + "\n")


def _print_result(obj: dict, as_json: bool, keys: list[str]) -> None:
    if as_json:
        print(json.dumps(obj, indent=2))
        return
    for k in keys:
        if k in obj:
            v = obj[k]
            print(f"{k:>28}: {v:.4f}" if isinstance(v, float) else f"{k:>28}: {v}")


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
    _print_result(summary, a.json, ["samples", "envs", "fingerprint", "seconds"])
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
    _print_result(out, a.json, list(out))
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
    _write_json(out, a.json_out)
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


def _predictor(path: str | None, precision: str = "auto", text_reading: str = "intent", world: str = "2d"):
    """The checkpoint at ``path``, or the model shipped for ``world``'s camera."""
    from langcost.model.inference import CostPredictor

    return CostPredictor(path, precision=precision, text_reading=text_reading, world=world)


def cmd_eval(a: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(a.threads)
    if a.mode == "planner":
        from langcost.rollout.planner_sweep import evaluate_planner, save_trajectories

        ev = evaluate_planner(a.envs, a.starts, a.seed, min_hard=a.min_hard, progress=not a.quiet, world_kind=a.world)
        res = ev.summary(a.seed)
        if a.out:
            save_trajectories(ev, Path(a.out))
        keys = ["episodes", "success_rate", "hard_fraction", "hard_episodes", "lengths", "seconds"]
        if a.world == "franka":
            keys[3:3] = ["entered_object_rate", "contact_rate", "tasks_dropped_arm_does_not_fit"]
    elif a.mode == "goal-as-language":
        from langcost.evaluation.language_eval import evaluate_goal_as_language
        from langcost.language.templates import load_phrasings

        res = evaluate_goal_as_language(
            _predictor(a.model, a.precision, a.text_reading, a.world),
            a.data,
            a.split,
            a.suite or "solvable",
            load_phrasings(a.phrasings),
            a.seed,
            a.max_episodes,
            progress=not a.quiet,
            world_kind=a.world,
            ask_back=a.ask_back,
        )
        if not a.rows:
            res.pop("rows", None)
        keys = ["episodes", "success_rate", "seconds"] + (["asking"] if a.ask_back else [])
        if not a.json:
            for t, v in res["by_type"].items():
                print(f"{t:>14}: {v['success_rate']:.2f} of {v['episodes']}")
    elif a.mode == "grounding":
        from langcost.evaluation.grounding_eval import evaluate_grounding, load_out_of_scope
        from langcost.language.templates import load_phrasings

        res = evaluate_grounding(
            _predictor(a.model, a.precision, world=a.world),
            a.data,
            a.split,
            load_phrasings(a.phrasings),
            load_out_of_scope(a.out_of_scope),
            a.seed,
            a.max_episodes,
            world_kind=a.world,
            progress=not a.quiet,
            ask_back=a.ask_back,
        )
        if not a.rows:
            res.pop("rows", None)
        keys = [
            "episodes",
            "present_accepted",
            "present_read_right",
            "absent_refused",
            "no_object_accepted",
            "out_of_scope_refused",
            "seconds",
        ]
    else:
        from langcost.evaluation.corrections import run_corrections_mode

        res = run_corrections_mode(
            a.mode,
            a.data,
            a.split,
            a.suite,
            a.model,
            a.phrasings,
            a.seed,
            a.max_episodes,
            a.world,
            a.precision,
            a.rows,
            progress=not a.quiet,
            former_rules=a.former_rules,
            ask_back=a.ask_back,
        )
        keys = ["episodes", "success_rate", "seconds"]
        if a.mode == "generalisation" and not a.json:
            from langcost.evaluation.report import table4_what

            for name, v in res["table4"].items():
                got = f"{v['successes']}/{v['episodes']}" if v["episodes"] else "not run"
                print(f"{name:>18}: {got:>9}  {table4_what(v)}")
    _write_json(res, a.json_out)
    _print_result(res, a.json, keys)
    return 0


def cmd_calibrate(a: argparse.Namespace) -> int:
    import torch

    from langcost.evaluation.calibrate import calibrate_mask_reading, store_mask_reading
    from langcost.model.checkpoint import default_checkpoint

    torch.set_num_threads(a.threads)
    path = a.model or str(default_checkpoint())
    res = calibrate_mask_reading(
        _predictor(path, a.precision), a.data, a.split, a.episodes, a.seed, progress=not a.quiet
    )
    res["checkpoint"] = path
    if a.write:
        store_mask_reading(path, res["best"], res)
    _write_json(res, a.json_out)
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        for r in res["readings"]:
            print(f"  low {r['low']:.2f} high {r['high']:.2f}: {r['success_rate']:.3f}")
        print(
            f"best (low, high) = {tuple(res['best'])}{' (written to ' + path + ')' if a.write else ''}; "
            f"{res['seconds']:.0f} s"
        )
    return 0


def cmd_bench(a: argparse.Namespace) -> int:
    import langcost.bench as bench

    res = bench.run(a.target, a)
    _write_json(res, a.json_out)
    print(json.dumps(res, indent=2))
    return 0


def cmd_render(a: argparse.Namespace) -> int:
    from langcost.figures import hard_cases_png, render_scene_png

    if a.hard_from:
        path = hard_cases_png(a.hard_from, a.out)
    else:
        path = render_scene_png(a.seed, a.out, plan=not a.no_plan, goal_index=a.goal)
    print(f"wrote {path}")
    return 0


def cmd_predict(a: argparse.Namespace) -> int:
    from langcost.figures import franka_strip_png, predict_png

    if a.world == "franka":
        path, info = franka_strip_png(
            _predictor(a.model, world="franka"), a.seed, a.start, a.text, a.out, steps=a.steps
        )
        kind = info["kind"]
    else:
        path, kind = predict_png(_predictor(a.model), a.seed, a.start, a.text, a.out)
    print(f"{kind}: wrote {path}")
    return 0


def _add_precision(p: argparse.ArgumentParser) -> None:
    from langcost.config.model import PRECISIONS

    p.add_argument(
        "--precision",
        default="auto",
        choices=PRECISIONS,
        help="auto: bfloat16 where the CPU (or GPU) has it natively, else float32",
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="langcost", description=__doc__, epilog=exits.HELP, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="command", required=True)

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
        choices=["2d", "franka"],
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
    _add_precision(t)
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

    e = sub.add_parser("eval", help="evaluate the planner, goal-as-language, or corrections")
    e.add_argument(
        "--mode",
        required=True,
        choices=[
            "planner",
            "goal-as-language",
            "grounding",
            "single-correction",
            "two-corrections",
            "composition",
            "generalisation",
        ],
    )
    e.add_argument("--envs", type=int, default=100)
    e.add_argument("--starts", type=int, default=10)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--min-hard", type=int, default=50, help="planner mode: add scenes until this many hard cases exist")
    e.add_argument("--data", default="data/default", help="dataset directory (goal-as-language, corrections)")
    e.add_argument(
        "--suite",
        default=None,
        choices=["solvable", "hard", "all"],
        help="goal-as-language: solvable (default), hard or all; single- and two-corrections: hard (default) or all",
    )
    e.add_argument("--split", default="test", choices=["train", "val", "test", "all"])
    e.add_argument("--model", default=None, help="checkpoint (default: the shipped model)")
    e.add_argument("--ablation", default=None, help="label only: the ablation the --model was trained with")
    e.add_argument(
        "--phrasings",
        default=None,
        help="phrasings JSON replacing the training templates "
        "(or default, unseen, heldout, people_heldout: the shipped files)",
    )
    e.add_argument(
        "--out-of-scope",
        default=None,
        metavar="FILE",
        help="grounding: a JSON list of texts that are not corrections (default: the shipped held-out list)",
    )
    e.add_argument(
        "--text-reading",
        default="intent",
        choices=["intent", "raw"],
        help="goal-as-language: intent reads "
        "each text and refuses what it cannot ground (the service's way); raw hands the text to the network",
    )
    e.add_argument(
        "--world",
        default="2d",
        choices=["2d", "franka"],
        help="franka: run the episodes in the pybullet Panda world, the model fed its camera; with --mode planner the "
        "Franka planner alone on the tasks the arm fits (the arm's own hard set)",
    )
    e.add_argument("--max-episodes", type=int, default=0, help="evaluate a seeded subset of this size (0: all)")
    e.add_argument("--threads", type=int, default=2)
    _add_precision(e)
    e.add_argument(
        "--out",
        default=None,
        help="planner mode: directory for every trajectory and its episode table "
        "(D/planner makes D a dataset the corrections modes read with --data D)",
    )
    e.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="write the result JSON here")
    e.add_argument("--print-json", dest="json", action="store_true", help="print the whole result as JSON")
    e.add_argument("--rows", action="store_true", help="keep the per-episode rows in the JSON")
    e.add_argument(
        "--ask-back",
        action="store_true",
        help="goal-as-language, grounding and the corrections modes: a reading refused only as unsure is asked "
        "back ('did you mean ...?') and the simulated user confirms a right proposal or says the correction again "
        "in other words (at most 3 times)",
    )
    e.add_argument(
        "--former-rules",
        action="store_true",
        help="composition: the former user rules (directives ordered by straight-line legs, the episode ending "
        "whenever the task goal is reached), to count the causes of failure they made",
    )
    e.add_argument("--quiet", action="store_true")
    e.set_defaults(func=cmd_eval)

    c = sub.add_parser("calibrate", help="choose how a checkpoint reads its goal masks, on the validation split")
    c.add_argument("--model", default=None, help="checkpoint (default: the shipped model)")
    c.add_argument("--data", default="data/default", help="dataset directory from `langcost datagen`")
    c.add_argument("--split", default="val", choices=["train", "val", "test", "all"], help="never the split you report")
    c.add_argument("--episodes", type=int, default=800, help="seeded goal-directive episodes per candidate reading")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument(
        "--write", action="store_true", help="store the best reading in the checkpoint (mask_reading in its meta)"
    )
    c.add_argument("--threads", type=int, default=2)
    _add_precision(c)
    c.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="write the result JSON here")
    c.add_argument("--print-json", dest="json", action="store_true", help="print the result as JSON")
    c.add_argument("--quiet", action="store_true")
    c.set_defaults(func=cmd_calibrate)

    b = sub.add_parser(
        "bench",
        help="benchmarks: planner, inference, franka, train; `bench stack --help` for the stack, "
        "`bench chaos --help` for services killed under load, `bench soak --help` for a long steady stream, "
        "`bench load --help` for the CPU each service takes",
    )
    b.add_argument("target", choices=list(TARGETS))
    b.add_argument("--json", dest="json_out", default=None, metavar="OUT")
    b.add_argument("--repeats", type=int, default=20)
    b.add_argument("--model", default=None)
    _add_precision(b)
    b.set_defaults(func=cmd_bench)

    r = sub.add_parser("render", help="draw a scene, its goals and a planned trajectory")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--goal", type=int, default=0, help="which edge goal to plan to")
    r.add_argument("--no-plan", action="store_true")
    r.add_argument("--hard-from", default=None, metavar="DATA", help="draw hard planner episodes of a dataset instead")
    r.add_argument("--out", required=True)
    r.set_defaults(func=cmd_render)

    pr = sub.add_parser("predict", help="draw the scene with the predicted C, M and C*M for a text")
    pr.add_argument("--seed", type=int, default=0)
    pr.add_argument("--start", type=int, default=0)
    pr.add_argument("--text", required=True)
    pr.add_argument("--model", default=None)
    pr.add_argument(
        "--world", default="2d", choices=["2d", "franka"], help="franka: a strip of camera frames of the run"
    )
    pr.add_argument("--steps", type=int, default=150, help="franka: control steps to run")
    pr.add_argument("--out", required=True)
    pr.set_defaults(func=cmd_predict)

    rep = sub.add_parser("report", help="run the whole evaluation suite and write REPORT.md", add_help=False)
    rep.add_argument("rest", nargs=argparse.REMAINDER)

    for name, help_text in SERVICE_COMMANDS.items():
        s = sub.add_parser(name, help=help_text, add_help=False)
        s.add_argument("rest", nargs=argparse.REMAINDER)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in SERVICE_COMMANDS:
        return run_service(argv[0], argv[1:])
    prog = "langcost " + " ".join(argv[:2] if argv[:1] == ["bench"] else argv[:1])
    return exits.run(prog.strip(), lambda: _dispatch(argv))


def _dispatch(argv: list[str]) -> int:
    """The command's own main: the stack benchmarks and the report parse flags of their own."""
    own = {
        ("bench", "stack"): "langcost.bench.stack",
        ("bench", "chaos"): "langcost.bench.chaos",
        ("bench", "soak"): "langcost.bench.soak",
        ("bench", "load"): "langcost.bench.load",
    }
    if tuple(argv[:2]) in own:
        import importlib

        return int(importlib.import_module(own[tuple(argv[:2])]).main(argv[2:]) or 0)
    if argv and argv[0] == "report":
        from langcost.evaluation import report

        return int(report.main(argv[1:]) or 0)
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
