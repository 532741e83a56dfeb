"""The main job's client: one correction broadcast to every live environment, then watched.

``langcost up --demo TEXT`` runs this once the stack is live and stops the
stack when it ends. It prints one acknowledgement per environment, then every
few seconds how many robots are still following the directive, have reached
it (task cost restored) or reached their task goal.

Example::

    python -m langcost.checks.demo --text "go to the left of the bleach" --watch 30
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter

from langcost.config.stack import ClientConfig, ZenohConfig, load
from langcost.stack import exits
from langcost.stack.clientlib import Client
from langcost.stack.ready import CORRECTION_SERVICES, wait_ready
from langcost.stack.session import open_session
from langcost.world.scene import generate_scene


def summarise(statuses: list, cid: str) -> str:
    states = Counter()
    for st in statuses:
        c = st.correction(cid)
        states["directive done, task restored" if c is not None and c.state == "done" else f"mode {st.mode}"] += 1
        if st.reached:
            states["task goal reached"] += 1
    return ", ".join(f"{n} {k}" for k, n in sorted(states.items()))


def set_task_goals(client: Client, timeout: float = 10.0) -> None:
    """Give every robot a task: the edge goal of its scene farthest from where it starts."""
    for env in client.envs():
        info = client.scene(env, timeout=timeout)
        goals = generate_scene(info.scene_seed).edge_goals()
        if goals:
            g = max(goals, key=lambda g: (g.x - info.start[0]) ** 2 + (g.y - info.start[1]) ** 2)
            client.set_goal(env, (g.x, g.y), timeout=timeout)
    print(f"task goals set for {len(client.envs())} environments", flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="langcost.checks.demo",
        description=__doc__,
        epilog=exits.HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--text", required=True, help="the correction to broadcast")
    p.add_argument(
        "--then", default=None, help="a second correction, given once the first is applied (e.g. 'go slower')"
    )
    p.add_argument("--connect", default=None, help="router endpoint (LC_ZENOH_CONNECT)")
    p.add_argument("--watch", type=float, default=30.0, help="seconds to watch the robots afterwards")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for every acknowledgement")
    p.add_argument(
        "--no-task-goals", action="store_true", help="leave the robots without a task goal (language is the only goal)"
    )
    p.add_argument(
        "--wait-s",
        type=float,
        default=None,
        help=f"seconds to wait for the services to answer (LC_CLIENT_WAIT_S; default {ClientConfig.wait_s:.0f})",
    )
    a = p.parse_args(argv)
    return exits.run("demo", lambda: run(a))


def run(a: argparse.Namespace) -> int:
    cc = load(ClientConfig, "client", wait_s=a.wait_s)
    with open_session(load(ZenohConfig, "zenoh", connect=a.connect)) as sess:
        client = Client(sess)
        wait_ready(
            client,
            CORRECTION_SERVICES,
            cc.wait_s,
            cc.progress_every_s,
            report=lambda line: print(f"demo: {line}", flush=True),
        )
        if not a.no_task_goals:
            set_task_goals(client, cc.query_timeout_s)
        none_applied = False
        said = []
        for text in [a.text] + ([a.then] if a.then else []):
            res = client.say(text, timeout=a.timeout)
            said.append(res.id)
            for ack in res.acks:
                status = f"ok {ack.kind or ''}" if ack.ok else f"refused: {ack.error or ''}"
                print(f"env {ack.env:3d}: {status}".rstrip(), flush=True)
            none_applied |= res.applied == 0
            print(f"'{text}': {res.summary()} ({len(res.acks)} environments, {res.elapsed_ms:.0f} ms)", flush=True)
        end = time.monotonic() + a.watch
        while time.monotonic() < end:
            time.sleep(min(5.0, max(0.0, end - time.monotonic())))
            print(
                f"t+{a.watch - (end - time.monotonic()):4.0f} s: {summarise(client.statuses(), said[0])}",
                flush=True,
            )
        return 1 if none_applied else 0


if __name__ == "__main__":
    sys.exit(main())
