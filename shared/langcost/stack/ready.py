"""Ready means answering: what a client waits for before its first request to a starting stack.

A service declares its liveliness token once loaded, but on a busy two-core machine it may still be slow to
answer, and control refuses a correction for an env it has not observed yet; a client that asks too early sees
a timeout. These wait, bounded and saying what for, until every service a command needs answers.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from langcost.stack import acl, protocol
from langcost.stack.clientlib import Client, StackError
from langcost.stack.session import QueryFailed, alive

# the services a correction passes through, from the camera frame to the robot's command
CORRECTION_SERVICES = ("sim", "perception", "inference", "control")


def not_ready(client: Client, need: Sequence[str], timeout: float = 2.0) -> list[str]:
    """What is not ready yet, one phrase each; empty when every service in ``need`` answers.

    A service is ready when its liveliness token is up (it declares it once loaded) and it answers a
    stats query (it is not stuck importing or compiling); control also has to report every live env
    observed, since a correction said before that is refused there.
    """
    if not alive(client.s, "router"):
        return ["the router (no lc/alive/router/* token)"]
    waiting: list[str] = []
    may_ask_stats = client.role is None or acl.PRINCIPALS[client.role].grants.may_ask(protocol.pattern("stats"))
    for entity in need:
        if not alive(client.s, entity):
            waiting.append(f"{entity} (no liveliness token yet)")
            continue
        if not may_ask_stats:  # a read-only role sees the token only
            continue
        try:
            answered = bool(client.stats(entity, timeout=timeout))
        except QueryFailed:
            answered = False
        if not answered:
            waiting.append(f"{entity} (token up, no answer to lc/stats/{entity}/* yet)")
    if "control" in need and not any(w.startswith("control") for w in waiting):
        live = client.envs()
        try:
            observed = {st.env for st in client.statuses(timeout=timeout) if st.observed}
        except QueryFailed:
            observed = set()
        if not live:
            waiting.append("the simulator (no live environment)")
        elif not set(live) <= observed:
            waiting.append(f"control (observes {len(observed & set(live))} of {len(live)} envs)")
    return waiting


def wait_ready(
    client: Client,
    need: Sequence[str],
    wait_s: float,
    progress_every_s: float = 5.0,
    report: Callable[[str], None] | None = None,
) -> None:
    """Block until :func:`not_ready` is empty; StackError naming what is not ready after ``wait_s``.

    ``report`` gets a progress line every ``progress_every_s`` while it waits (nothing when all is ready
    at once). ``wait_s`` 0 checks nothing: the request goes out at once and its own timeout bounds it.
    """
    if wait_s <= 0:
        return
    start = time.monotonic()
    next_report = start + min(progress_every_s, 1.0)
    while True:
        waiting = not_ready(client, need)
        if not waiting:
            return
        now = time.monotonic()
        if now - start >= wait_s:
            raise StackError(
                f"not ready after {wait_s:.0f} s: waiting for {'; '.join(waiting)} — is `langcost up` running "
                "(its log names a service that failed)? wait longer with --wait-s"
            )
        if report is not None and now >= next_report:
            report(f"waiting for {'; '.join(waiting)} ({now - start:.0f} s of at most {wait_s:.0f} s)")
            next_report = now + progress_every_s
        time.sleep(0.5)
