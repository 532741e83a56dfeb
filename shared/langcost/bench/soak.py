"""``langcost bench soak``: a stack under a steady stream of corrections for a while; does anything leak or drop?

A supervised LocalStack (restart on, control's store in the work directory) runs ``--envs`` environments.
For ``--minutes`` one client says corrections one after another (texts that apply in every scene) to every
env, and clears them every ``--clear-every`` says so control's state stays bounded; before each clear it
checks that every (correction, env) pair acked since the last one is listed in that env's status.

* ``corrections``: says sent; ``acks``: (correction, env) pairs inference acked
* ``acks_lost``: acked pairs that control never showed applied within the say's timeout, plus applied pairs
  a later status no longer listed as acting (or done / replaced, for a goal)
* ``p99_say_to_applied_ms`` (and the median): said -> the last env's control acting on it (control's
  ``applied_stamp``), over the says applied in every env
* ``rss_growth_fraction``: the largest over the services of its mean resident memory in the last minute over
  the same in the first minute after ``--warmup-minutes``, minus 1 (from /proc, read every 10 s; ``rss_mb``
  per service, those two means; ``rss_growth_total`` for the five together; ``rss_series_mb`` per service,
  one mean a minute, so a plateau can be told from a leak). Runs under three minutes compare thirds.

Example::

    langcost bench soak --envs 64 --minutes 2 --json out/bench-soak.json
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from langcost.bench.chaos import ALLOWED, TEXTS
from langcost.bench.timing import run_stack_bench
from langcost.config.stack import RestartConfig
from langcost.instructions import Kind
from langcost.stack import protocol
from langcost.stack.clientlib import Client, StackError
from langcost.stack.launch import LocalStack
from langcost.stack.session import QueryFailed


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="langcost bench soak", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--envs", type=int, default=64, help="environments (default 64)")
    p.add_argument("--minutes", type=float, default=2.0, help="how long corrections stream in (default 2)")
    p.add_argument("--clear-every", type=int, default=12, help="clear every env's corrections after this many says")
    p.add_argument(
        "--warmup-minutes",
        type=float,
        default=1.0,
        help="corrections stream in this long before memory is first read (default 1; not part of --minutes)",
    )
    p.add_argument("--timeout", type=float, default=30.0, help="per say, seconds")
    p.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="write the result here")
    p.add_argument("--workdir", default=None, help="keep the services' logs here (default: a temporary directory)")
    p.add_argument("--checkpoint", default=None, help="model checkpoint for inference (default: the shipped model)")
    return p


def rss_mb(pid: int) -> float | None:
    """Resident memory of one process from /proc (None where there is no /proc or it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


def stack_rss(stack: LocalStack) -> dict[str, float | None]:
    return {n: rss_mb(stack.pid(n)) if stack.running(n) else None for n in stack.procs}


class MemoryLog:
    """Each service's resident memory read every ``every_s`` seconds, so growth compares windows, not two reads."""

    def __init__(self, stack: LocalStack, every_s: float = 10.0) -> None:
        self.stack, self.every_s = stack, every_s
        self.samples: list[tuple[float, dict[str, float | None]]] = []

    def sample(self, now: float, force: bool = False) -> None:
        if force or not self.samples or now - self.samples[-1][0] >= self.every_s:
            self.samples.append((now, stack_rss(self.stack)))

    def mean(self, name: str, t0: float, t1: float) -> float | None:
        xs = [r[name] for t, r in self.samples if t0 <= t <= t1 and r.get(name)]
        return sum(xs) / len(xs) if xs else None  # type: ignore[arg-type]

    def figures(self, t_start: float, t_end: float) -> dict[str, Any]:
        """Growth of the last window over the first (a minute each, a third of shorter runs)."""
        window = min(60.0, (t_end - t_start) / 3.0)
        names = sorted({n for _, r in self.samples for n in r})
        first = {n: self.mean(n, t_start, t_start + window) for n in names}
        last = {n: self.mean(n, t_end - window, t_end) for n in names}
        both = [n for n in names if first[n] and last[n]]
        growth = [last[n] / first[n] - 1.0 for n in both]  # type: ignore[operator]
        total0, total1 = sum(first[n] for n in both), sum(last[n] for n in both)  # type: ignore[misc]
        minutes = max(1, int(round((t_end - t_start) / 60.0)))
        return {
            "rss_growth_fraction": round(max(growth), 4) if growth else None,
            "rss_growth_total": round(total1 / total0 - 1.0, 4) if total0 else None,
            "rss_mb": {n: [round(first[n] or 0.0, 1), round(last[n] or 0.0, 1)] for n in names},
            "rss_series_mb": {
                n: [round(self.mean(n, t_start + 60.0 * m, t_start + 60.0 * (m + 1)) or 0.0, 1) for m in range(minutes)]
                for n in names
            },
            "rss_window_s": round(window, 1),
        }


def missing_from_status(client: Client, pairs: dict[tuple[int, str], str]) -> int:
    """Applied pairs a status no longer lists in a state the bench allows."""
    by_env = {st.env: st for st in client.statuses(timeout=10.0)}
    n = 0
    for (env, cid), kind in pairs.items():
        st = by_env.get(env)
        info = st.correction(cid) if st is not None else None
        n += info is None or info.state not in ALLOWED.get(kind, ALLOWED[Kind.GOAL])
    return n


def percentile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, int(round(q * (len(s) - 1)))))]


def run_soak(
    envs: int,
    minutes: float,
    workdir: Path,
    clear_every: int = 12,
    warmup_minutes: float = 1.0,
    timeout: float = 30.0,
    checkpoint: str | None = None,
    log: Any = None,
) -> dict[str, Any]:
    """The soak run; returns the figures described in the module docstring."""
    env = {"LC_INFERENCE_CHECKPOINT": checkpoint} if checkpoint else {}
    say = print if log is None else log
    restart = RestartConfig(delay_s=0.5, max_delay_s=2.0)
    with LocalStack(workdir, envs=envs, env=env, restart=restart, state_dir=workdir / "control-state") as stack:
        stack.up(timeout=240)
        client = Client(stack.session())
        client.wait_observed(envs, 120)
        latencies: list[float] = []
        said = acks = lost = failed = 0
        since_clear: dict[tuple[int, str], str] = {}
        memory = MemoryLog(stack, every_s=min(10.0, minutes * 6.0))
        t_start = time.monotonic() + warmup_minutes * 60.0
        t_end = t_start + minutes * 60.0
        i = 0
        while time.monotonic() < t_end:
            if time.monotonic() >= t_start:
                memory.sample(time.monotonic())
            try:
                res = client.say(TEXTS[i % len(TEXTS)], timeout=timeout)
            except (StackError, QueryFailed, protocol.ProtocolError) as e:
                failed += 1
                say(f"bench soak: say failed: {e}")
                time.sleep(1.0)
                continue
            finally:
                i += 1
            said += 1
            inferred = [a for a in res.acks if a.ok or (a.error or "").startswith("not applied by control")]
            acks += len(inferred)
            lost += sum(not a.ok for a in inferred)  # inference acked it, control never showed it applied
            applied = [a for a in res.acks if a.ok and a.info is not None]
            since_clear.update({(a.env, a.cid or res.id): a.kind or "" for a in applied})
            if res.ok and applied and all(a.info.applied_stamp > 0 for a in applied):
                latencies.append((max(a.info.applied_stamp for a in applied) - res.said) * 1e3)
            if i % clear_every == 0:
                lost += missing_from_status(client, since_clear)
                since_clear.clear()
                client.clear(None, timeout=10.0)
            stack.check_running()
        memory.sample(time.monotonic(), force=True)
        lost += missing_from_status(client, since_clear)
        restarts = len(stack.restarts)
    return {
        "envs": envs,
        "minutes": minutes,
        "corrections": said,
        "says_failed": failed,
        "acks": acks,
        "acks_lost": lost,
        "p99_say_to_applied_ms": round(percentile(latencies, 0.99), 1) if latencies else None,
        "median_say_to_applied_ms": round(statistics.median(latencies), 1) if latencies else None,
        **memory.figures(t_start, t_end),
        "restarts": restarts,
    }


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    if a.envs < 1 or a.minutes <= 0 or a.clear_every < 1 or a.warmup_minutes < 0:
        print("langcost bench soak: --envs, --clear-every >= 1, --minutes > 0, --warmup-minutes >= 0", file=sys.stderr)
        return 2

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    return run_stack_bench(
        "soak",
        a.workdir,
        a.json_out,
        lambda workdir: run_soak(
            a.envs, a.minutes, workdir, a.clear_every, a.warmup_minutes, a.timeout, a.checkpoint, log
        ),
        lambda out: out["acks_lost"] == 0,
    )


if __name__ == "__main__":
    sys.exit(main())
