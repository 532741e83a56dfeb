"""``bench``: the benchmarks run in-process (the stack's own run as their own commands)."""

from __future__ import annotations

import argparse
import json

from langcost.bench import TARGETS
from langcost.commands import common


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """This group's subcommands on ``langcost``'s parser."""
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
    common.add_precision(b)
    b.set_defaults(func=cmd_bench)


def cmd_bench(a: argparse.Namespace) -> int:
    import langcost.bench as bench

    res = bench.run(a.target, a)
    common.write_json(res, a.json_out)
    print(json.dumps(res, indent=2))
    return 0
