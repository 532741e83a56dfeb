"""``langcost bench stack``: time from ``say`` to every targeted env's control having applied the cost.

For each size in --envs it starts a real stack (router, sim, perception,
inference, control as processes on a free loopback port; control with its
store, as ``langcost up`` runs it), waits until
control has a collision mask for every env, then says --repeats corrections
to all envs and reports medians. All stamps come from one machine's clock:

* ``say_to_applied_ms``: client said -> the last env's control applied it
* ``request_ms``: said -> inference received the request
* ``inference_ms``: inference received -> replied (batching, model, publishing the maps); ``model_ms`` is the model call
* ``transport_ms``: inference published the maps -> control received them (for the env applied last)
* ``control_ms``: control received -> applied (queueing behind a planning step included)
* ``client_observed_ms``: said -> the client saw every env's status report it
* ``max_cmd_gap_ms``: the longest time between two commands to one env, over every env, while the corrections
  are said and applied (commands heard on ``lc/env/*/cmd``, timed by control's stamps; at the sim's 10 Hz a
  stall-free control sends one every 100 ms to a robot it drives; a parked robot waits for none)

Example::

    langcost bench stack --envs 1,16,64 --json out/bench-stack.json
    langcost bench stack --envs 256 --shards 4 --json out/bench-stack-256.json
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import threading
import time
from pathlib import Path
from typing import Any

from langcost.bench.timing import run_stack_bench
from langcost.config.stack import ClientConfig
from langcost.stack import protocol
from langcost.stack.clientlib import Client, SayResult
from langcost.stack.launch import LocalStack
from langcost.stack.ready import CORRECTION_SERVICES, wait_ready

# texts that apply in every scene (a text naming an object is refused where the object is not in view, and a
# broadcast counts here only when every env applied it)
TEXTS = ("go left", "go slower", "go up a little", "move to the right a bit", "move faster", "go down")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="langcost bench stack", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--envs", default="1,16,64", help="comma-separated stack sizes (default 1,16,64)")
    p.add_argument("--repeats", type=int, default=15, help="corrections per size (default 15)")
    p.add_argument("--timeout", type=float, default=30.0, help="per correction, seconds")
    p.add_argument(
        "--wait-s",
        type=float,
        default=ClientConfig.wait_s,
        help="seconds to wait for the started services to answer and observe every env",
    )
    p.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="write the result here")
    p.add_argument("--workdir", default=None, help="keep the services' logs here (default: a temporary directory)")
    p.add_argument("--checkpoint", default=None, help="model checkpoint for inference (default: the shipped model)")
    p.add_argument(
        "--shards", type=int, default=1, help="split each size's envs over this many sim + perception + control"
    )
    p.add_argument(
        "--map-workers",
        type=int,
        default=None,
        help="control's goal-map threads (LC_CONTROL_MAP_WORKERS; 0 builds them on the planning tick)",
    )
    p.add_argument(
        "--inference-threads",
        type=int,
        default=None,
        help="inference's torch threads (LC_INFERENCE_THREADS; default that of InferenceConfig)",
    )
    return p


def breakdown(res: SayResult) -> dict[str, float] | None:
    """Per-correction timings from the reply and control's stamps; None if any env failed."""
    if not res.ok or res.reply is None:
        return None
    infos = [a.info for a in res.acks if a.info is not None]
    if len(infos) != len(res.acks):
        return None
    last = max(infos, key=lambda c: c.applied_stamp)
    rep = res.reply
    return {
        "say_to_applied_ms": (last.applied_stamp - res.said) * 1e3,
        "request_ms": (rep.received_stamp - res.said) * 1e3,
        "inference_ms": (rep.published_stamp - rep.received_stamp) * 1e3,
        "model_ms": rep.inference_ms,
        "transport_ms": (last.received_stamp - last.published_stamp) * 1e3,
        "control_ms": (last.applied_stamp - last.received_stamp) * 1e3,
        "client_observed_ms": ((res.seen_all or time.time()) - res.said) * 1e3,
    }


class CommandGaps:
    """Every env's commands from a subscriber on ``lc/env/*/cmd``, timed by their own stamps (control's clock
    when it planned them), so a busy client delaying its callbacks does not show up as a gap. A park command
    ends a stream: a parked robot is held still by the simulator and waits for no command."""

    def __init__(self, session: Any) -> None:
        self.lock = threading.Lock()
        self.last: dict[int, float] = {}
        self.max_gap: dict[int, float] = {}
        self.recording = False
        self.sub = session.declare_subscriber(protocol.pattern("cmd"), self._on_cmd)

    def _on_cmd(self, sample: Any) -> None:
        try:
            cmd = protocol.Command.decode(sample.payload.to_bytes())
        except protocol.ProtocolError:
            return
        env, now = cmd.env, cmd.stamp
        with self.lock:
            if self.recording and env in self.last:
                self.max_gap[env] = max(self.max_gap.get(env, 0.0), now - self.last[env])
            if cmd.park:
                self.last.pop(env, None)
            else:
                self.last[env] = now

    def start(self) -> None:
        with self.lock:
            self.last.clear()
            self.max_gap.clear()
            self.recording = True

    def stop(self) -> float:
        """The longest gap in ms (0 when no env had two commands)."""
        with self.lock:
            self.recording = False
            self.sub.undeclare()
            return max(self.max_gap.values(), default=0.0) * 1e3


def bench_size(
    n: int,
    repeats: int,
    timeout: float,
    workdir: Path,
    checkpoint: str | None = None,
    map_workers: int | None = None,
    shards: int = 1,
    inference_threads: int | None = None,
    wait_s: float = ClientConfig.wait_s,
) -> dict[str, Any]:
    env = {"LC_INFERENCE_CHECKPOINT": checkpoint} if checkpoint else {}
    if map_workers is not None:
        env["LC_CONTROL_MAP_WORKERS"] = str(map_workers)
    if inference_threads is not None:
        env["LC_INFERENCE_THREADS"] = str(inference_threads)
    # a size smaller than the shard count (the 1-env reference of a sharded run) runs on as many shards as envs
    # control keeps its store, as `langcost up` runs it: what a correction costs includes writing it down
    store = workdir / f"envs-{n}" / "control-state"
    with LocalStack(workdir / f"envs-{n}", envs=n, env=env, shards=min(shards, n), state_dir=store) as stack:
        t0 = time.monotonic()
        stack.up(timeout=max(120.0, 1.5 * n))  # 256 envs over 4 shards take minutes on 2 cores
        startup_s = time.monotonic() - t0
        cl = Client(stack.session())
        wait_ready(cl, CORRECTION_SERVICES, wait_s, report=lambda line: print(f"bench stack: {line}", file=sys.stderr))
        cl.wait_observed(n, wait_s)
        for text in TEXTS[:2]:  # warm-up: text encoder cache, first model call
            stack.check_running()
            cl.say(text, timeout=timeout)
        rows, failures = [], []
        gaps = CommandGaps(cl.s)
        time.sleep(1.0)  # every env's command stream heard once before gaps count
        gaps.start()
        for i in range(repeats):
            stack.check_running()
            res = cl.say(TEXTS[i % len(TEXTS)], timeout=timeout)
            b = breakdown(res)
            if b is None:
                failures.append([a.as_dict() for a in res.acks if not a.ok][:3])
            else:
                rows.append(b)
            time.sleep(0.1)
        max_gap = gaps.stop()
    if not rows:
        raise RuntimeError(f"{n} envs: every correction failed: {failures[:2]}")
    med = {k: round(statistics.median(r[k] for r in rows), 2) for k in rows[0]}
    p90 = sorted(r["say_to_applied_ms"] for r in rows)[max(0, int(0.9 * len(rows)) - 1)]
    return {
        "median": med,
        "p90_say_to_applied_ms": round(p90, 2),
        "max_cmd_gap_ms": round(max_gap, 1),
        "ok": len(rows),
        "failed": len(failures),
        "failures": failures[:3],
        "startup_s": round(startup_s, 1),
    }


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    try:
        sizes = [int(x) for x in a.envs.split(",") if x.strip()]
        if not sizes or min(sizes) < 1:
            raise ValueError
    except ValueError:
        print(f"langcost bench stack: --envs {a.envs!r}: expected sizes like 1,16,64", file=sys.stderr)
        return 2
    out: dict[str, Any] = {
        "say_to_applied_ms": {},
        "max_cmd_gap_ms": {},
        "breakdown": {},
        "repeats": a.repeats,
        "map_workers": a.map_workers,
        "inference_threads": a.inference_threads,
        "shards": a.shards,
        "machine": {"python": platform.python_version(), "cpu": platform.processor() or platform.machine()},
    }

    def body(workdir: Path) -> dict[str, Any]:
        for n in sizes:
            print(f"bench stack: {n} envs ...", file=sys.stderr, flush=True)
            r = bench_size(
                n, a.repeats, a.timeout, workdir, a.checkpoint, a.map_workers, a.shards, a.inference_threads, a.wait_s
            )
            out["say_to_applied_ms"][str(n)] = r["median"]["say_to_applied_ms"]
            out["max_cmd_gap_ms"][str(n)] = r["max_cmd_gap_ms"]
            out["breakdown"][str(n)] = r
            print(
                f"bench stack: {n} envs: say -> applied {r['median']['say_to_applied_ms']:.1f} ms median "
                f"({r['ok']} ok, {r['failed']} failed), longest command gap {r['max_cmd_gap_ms']:.0f} ms",
                file=sys.stderr,
                flush=True,
            )
        return out

    return run_stack_bench("stack", a.workdir, a.json_out, body)


if __name__ == "__main__":
    sys.exit(main())
