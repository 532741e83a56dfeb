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
import sys

from langcost.commands import benchmarks, evaluate, learning, pictures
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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="langcost", description=__doc__, epilog=exits.HELP, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="command", required=True)
    learning.add_parsers(sub)
    evaluate.add_parsers(sub)
    benchmarks.add_parsers(sub)
    pictures.add_parsers(sub)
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
