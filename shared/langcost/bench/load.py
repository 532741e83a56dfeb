"""``langcost bench load``: how many CPU cores each service of a running stack takes, idle and driving.

It starts a real stack (router, sim, perception, inference and control as processes on a free loopback port,
``--shards`` splitting sim, perception and control), waits until control observes every env and lets it
settle, then reads each service's CPU time from /proc at the start and end of a ``--seconds`` window:

* ``idle_cores``: no goals, no corrections (the sim stepping, perception reading frames, control planning)
* ``driving_cores``: every env given a task goal (the point opposite its robot through the workspace centre,
  or the farthest corner where that lies too close), measured from a second after the goals were set

A service's CPU time is user + system time of its process and of every process under it (a wrapper and the
service it starts, children that exited and were waited for included), so ``cores`` is that time over the
window's wall time: 1.0 is one core busy throughout. ``*_per_service`` has one entry per process as the
stack names it (``control-1`` with shards), ``*_per_base`` the sum per service (sim, perception, ...), and
``*_client_cores`` this benchmark's own process (its zenoh session), counted in neither.

Example::

    langcost bench load --envs 16 --seconds 5 --json out/bench-load-16.json
    langcost bench load --envs 64 --shards 2 --seconds 10 --json out/bench-load-64.json
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

from langcost.bench.timing import run_stack_bench
from langcost.config import WORLDS, WorldConfig
from langcost.config.stack import ClientConfig, load
from langcost.stack.clientlib import Client, StackError
from langcost.stack.launch import LocalStack
from langcost.stack.ready import CORRECTION_SERVICES, wait_ready
from langcost.stack.session import QueryFailed

CLK_TCK = os.sysconf("SC_CLK_TCK")
GOAL_MARGIN_M = 0.05  # goals kept this far inside the workspace's edges
MIN_TRAVEL_M = 0.15  # a mirrored goal closer than this to the robot is swapped for the farthest corner


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="langcost bench load", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--envs", type=int, default=16, help="environments (default 16)")
    p.add_argument("--seconds", type=float, default=5.0, help="length of each measuring window (default 5)")
    p.add_argument("--shards", type=int, default=1, help="split the envs over this many sim + perception + control")
    p.add_argument("--world", default="2d", choices=WORLDS, help="the simulated world (default 2d)")
    p.add_argument("--viewer", action="store_true", help="start the web viewer too and measure it")
    p.add_argument("--goal-timeout", type=float, default=10.0, help="per task goal set, seconds (default 10)")
    p.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="write the result here")
    p.add_argument("--workdir", default=None, help="keep the services' logs here (default: a temporary directory)")
    return p


# ---- /proc ----------------------------------------------------------------------


def _stat_fields(pid: int) -> list[str] | None:
    """The fields of /proc/PID/stat after the command name (which may hold spaces and parentheses); None if gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text[text.rfind(")") + 2 :].split()


def children_map() -> dict[int, list[int]]:
    """Parent pid -> its children's pids, for every process in /proc now."""
    out: dict[int, list[int]] = {}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        f = _stat_fields(int(entry.name))
        if f is not None:
            out.setdefault(int(f[1]), []).append(int(entry.name))
    return out


def process_tree(pid: int, children: dict[int, list[int]] | None = None) -> list[int]:
    """``pid`` and every process below it (``children`` from one ``children_map()`` read, to share it)."""
    kids = children_map() if children is None else children
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(kids.get(p, []))
    return out


def own_cpu_seconds(pid: int, reaped: bool = True) -> float:
    """utime + stime of one process and (``reaped``) cutime + cstime of its waited-for children; 0 if it is gone.

    Counting the waited-for children keeps a tree's sum from dropping when a child exits: its time moves
    to its parent's cutime/cstime as it is reaped."""
    f = _stat_fields(pid)
    if f is None:
        return 0.0
    return sum(int(x) for x in f[11 : 15 if reaped else 13]) / CLK_TCK  # fields 14-17: utime, stime, cutime, cstime


def cpu_seconds(pid: int, children: dict[int, list[int]] | None = None) -> float:
    """CPU time of ``pid`` and every process below it, in seconds."""
    return sum(own_cpu_seconds(p) for p in process_tree(pid, children))


Snapshot = tuple[float, dict[str, float]]


def cpu_snapshot(pids: dict[str, int]) -> Snapshot:
    """(monotonic time, {name: CPU seconds of its tree}) from one read of the process table."""
    kids = children_map()
    return time.monotonic(), {name: cpu_seconds(pid, kids) for name, pid in pids.items()}


def cores_between(a: Snapshot, b: Snapshot) -> dict[str, float]:
    """Each name's CPU time between two snapshots over the wall time between them."""
    wall = b[0] - a[0]
    if wall <= 0:
        raise ValueError("snapshots are not in time order")
    return {name: max(0.0, b[1][name] - a[1].get(name, 0.0)) / wall for name in b[1]}


# ---- the benchmark ----------------------------------------------------------------


def base_of(name: str) -> str:
    """``control-2`` -> ``control``."""
    return name.partition("-")[0]


def far_goal(position: tuple[float, float], size: float) -> tuple[float, float]:
    """A goal across the workspace from ``position``: its mirror through the centre, or the farthest corner."""
    lo, hi = GOAL_MARGIN_M, size - GOAL_MARGIN_M
    x, y = (min(hi, max(lo, size - c)) for c in position)
    if (x - position[0]) ** 2 + (y - position[1]) ** 2 >= MIN_TRAVEL_M**2:
        return x, y
    corners = [(cx, cy) for cx in (lo, hi) for cy in (lo, hi)]
    return max(corners, key=lambda c: (c[0] - position[0]) ** 2 + (c[1] - position[1]) ** 2)


def measure(stack: LocalStack, names: list[str], seconds: float) -> tuple[dict[str, float], float]:
    """Cores per process name over a ``seconds`` window, and this process's own; RuntimeError if one died."""
    pids = {n: stack.pid(n) for n in names}
    me = os.getpid()  # its own time only: the services are its children
    c0, a = own_cpu_seconds(me, reaped=False), cpu_snapshot(pids)
    time.sleep(seconds)
    c1, b = own_cpu_seconds(me, reaped=False), cpu_snapshot(pids)
    stack.check_running()
    return cores_between(a, b), (c1 - c0) / (b[0] - a[0])


def phase_result(prefix: str, cores: dict[str, float], client: float) -> dict[str, Any]:
    per_base: dict[str, float] = {}
    for n, c in cores.items():
        per_base[base_of(n)] = per_base.get(base_of(n), 0.0) + c
    return {
        f"{prefix}_cores": round(sum(cores.values()), 3),
        f"{prefix}_per_service": {n: round(c, 3) for n, c in cores.items()},
        f"{prefix}_per_base": {n: round(c, 3) for n, c in per_base.items()},
        f"{prefix}_client_cores": round(client, 3),
    }


def set_goals(cl: Client, size: float, timeout: float) -> tuple[int, list[str]]:
    """A far task goal for every env control reports; how many were set and the first few failures."""
    ok, failed = 0, []
    for st in cl.statuses(timeout=timeout):
        try:
            cl.set_goal(st.env, far_goal(st.position, size), timeout=timeout)
            ok += 1
        except (QueryFailed, StackError) as e:
            failed.append(f"env {st.env}: {e}")
    return ok, failed[:3]


def table(out: dict[str, Any]) -> str:
    names = list(out["idle_per_service"])
    rows = [f"{'service':<14}{'idle':>8}{'driving':>9}  (cores)"]
    rows += [f"{n:<14}{out['idle_per_service'][n]:>8.3f}{out['driving_per_service'][n]:>9.3f}" for n in names]
    rows.append(f"{'total':<14}{out['idle_cores']:>8.3f}{out['driving_cores']:>9.3f}")
    rows.append(f"{'(this client)':<14}{out['idle_client_cores']:>8.3f}{out['driving_client_cores']:>9.3f}")
    return "\n".join(rows)


def bench_load(
    n: int,
    seconds: float,
    workdir: Path,
    shards: int = 1,
    world: str = "2d",
    viewer: bool = False,
    goal_timeout: float = 10.0,
) -> dict[str, Any]:
    out: dict[str, Any] = {
        "envs": n,
        "seconds": seconds,
        "shards": shards,
        "world": world,
        "machine": {
            "cpu": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "python": platform.python_version(),
        },
    }
    with LocalStack(workdir / f"load-{n}", envs=n, world=world, shards=shards) as stack:
        print(f"bench load: starting a stack of {n} envs ...", file=sys.stderr, flush=True)
        t0 = time.monotonic()
        stack.up(timeout=max(120.0, 1.5 * n))
        if viewer:
            stack.start_viewer()
        cl = Client(stack.session())
        cc = load(ClientConfig, "client")
        wait_ready(
            cl, CORRECTION_SERVICES, cc.wait_s, report=lambda line: print(f"bench load: {line}", file=sys.stderr)
        )
        statuses = cl.wait_observed(n, cc.wait_s)
        out["startup_s"] = round(time.monotonic() - t0, 1)
        out["goals_before"] = sum(st.goal is not None for st in statuses)
        names = stack.names() + (["viewer"] if viewer else [])
        time.sleep(2.0)  # the first frames' work (encoders, first plans) done before anything counts

        print(f"bench load: idle, {seconds:g} s ...", file=sys.stderr, flush=True)
        out |= phase_result("idle", *measure(stack, names, seconds))

        print(f"bench load: setting {n} task goals ...", file=sys.stderr, flush=True)
        t0 = time.monotonic()
        size = WorldConfig().size_m
        out["goals_set"], out["goal_failures"] = set_goals(cl, size, goal_timeout)
        out["goals_set_s"] = round(time.monotonic() - t0, 2)
        if not out["goals_set"]:
            raise RuntimeError(f"no task goal could be set: {out['goal_failures']}")
        time.sleep(1.0)
        print(f"bench load: driving, {seconds:g} s ...", file=sys.stderr, flush=True)
        out |= phase_result("driving", *measure(stack, names, seconds))
        out["reached_at_end"] = sum(st.reached for st in cl.statuses(timeout=goal_timeout))
    return out


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    if a.envs < 1 or a.seconds <= 0 or not 1 <= a.shards <= a.envs:
        print("langcost bench load: need --envs >= 1, --seconds > 0 and 1 <= --shards <= --envs", file=sys.stderr)
        return 2

    def body(workdir: Path) -> dict[str, Any]:
        out = bench_load(a.envs, a.seconds, workdir, a.shards, a.world, a.viewer, a.goal_timeout)
        print(table(out), file=sys.stderr, flush=True)
        return out

    return run_stack_bench("load", a.workdir, a.json_out, body)


if __name__ == "__main__":
    sys.exit(main())
