"""``lc-client``: talk to a running langcost stack.

Examples::

    lc-client say "go to the left of the bleach"          # every live env
    lc-client say "go slower" --env 0 --env 3 --json
    lc-client say --keep "stay away from the mustard"   # survives reset, grounded again in each new scene
    lc-client say --preview out.png "stay away from the mug" --env 0
    lc-client confirm say-1a2b                # yes to "did you mean: go to the left of the bleach bottle?"
    lc-client say --yes "go left of the clorox"   # apply an unsure reading without asking back
    lc-client envs --json
    lc-client status --env 0
    lc-client goal 0.4 0.1 --env 0        (lc-client goal --unset --env 0)
    lc-client undo --env 0                # take back the latest correction of env 0
    lc-client remove say-1a2b --json      # take one correction away by id, in every env that has it
    lc-client clear                       # drop every correction
    lc-client reset --seed 7
    lc-client watch --seconds 10
    lc-client snapshot --env 0 --out env0.png
    lc-client alive control               # exit 0 if a control service is live

``say`` waits for inference's per-env acks and then for control to report the
correction applied; it prints one line per env and the split ("6 applied,
10 refused: no bleach bottle in view"). A correction that names an object is
applied only in the envs whose camera shows it; a text that is not a
correction is refused everywhere. ``say`` exits 0 when at least one env
applied it and 1 when none did. A command first waits (at most --wait-s,
LC_CLIENT_WAIT_S) until the services it needs answer, printing what it waits
for, so it can be run while `langcost up` is still starting. Exit codes: 0 ok,
1 a command failed or no env applied the correction, 2 no router (or bad
usage), 3 a service the command needs is down or not ready within --wait-s,
4 access denied (the --role may not do that), 130 interrupted.
Connects to LC_ZENOH_CONNECT (default tcp/127.0.0.1:7447) or --connect.
With --secure DIR (a stack started by `langcost up --secure DIR`) it connects
over mutual TLS with the certificate of --role: the operator may do
everything, a viewer only read states, statuses, scenes and cost maps.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from langcost.config.stack import ClientConfig, ZenohConfig, load
from langcost.stack import acl, exits, protocol, secure
from langcost.stack.clientlib import Client, SayResult, StackError
from langcost.stack.ready import wait_ready
from langcost.stack.session import QueryFailed, open_session


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="lc-client", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--connect", default=None, help="router endpoint (LC_ZENOH_CONNECT; default tcp/127.0.0.1:7447)")
    p.add_argument("--user", default=None, help="user name for user/password auth (LC_ZENOH_USER)")
    p.add_argument("--password", default=None, help="password (LC_ZENOH_PASSWORD)")
    p.add_argument(
        "--secure",
        metavar="DIR",
        default=None,
        help="connect over mutual TLS with the certificate of --role from DIR (made by `langcost up --secure DIR`); "
        "tcp/ endpoints become tls/",
    )
    p.add_argument(
        "--role",
        choices=list(acl.ROLES),
        default=None,
        help="with --secure: operator (default; say, goal, clear, remove, reset, read everything) or "
        "viewer (read states, statuses, scenes and cost maps only)",
    )
    p.add_argument(
        "--wait-s",
        type=float,
        default=None,
        help="seconds to wait for the services a command needs to answer (LC_CLIENT_WAIT_S; default "
        f"{ClientConfig.wait_s:.0f}: a cold first start on a busy machine); 0 sends at once",
    )
    sub = p.add_subparsers(dest="cmd", required=True)

    s = sub.add_parser("say", help="send a correction to live envs and wait until control applies it")
    s.add_argument(
        "text",
        nargs="+",
        help="the correction, e.g. 'go to the left of the bleach'; a compound text "
        "('go above the spam, then slow down') applies as its parts, in order, one ack per part per env",
    )
    s.add_argument("--env", type=int, action="append", help="target env (repeatable; default every live env)")
    s.add_argument(
        "--keep",
        action="store_true",
        help="keep its constraints across resets, grounded again in each new scene (as 'from now on, ...')",
    )
    s.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for acks and application (default 10)")
    s.add_argument("--json", action="store_true", help='print {"id", "acks": [{"env", "kind", "ok", "error"}, ...]}')
    s.add_argument("--preview", metavar="OUT.png", default=None, help="draw the predicted C, M and C*M; apply nothing")
    s.add_argument("--no-wait", action="store_true", help="return after inference's acks, without waiting for control")
    s.add_argument(
        "--yes",
        action="store_true",
        help="apply a reading the model is unsure of without asking back (by default such a correction is refused "
        "with 'did you mean: ...?' and an id for `confirm`)",
    )

    cf = sub.add_parser("confirm", help="yes to 'did you mean ...?': apply the reading a refused correction proposed")
    cf.add_argument("id", help="the refused correction's id (its ack says `lc-client confirm ID`)")
    cf.add_argument("--env", type=int, action="append", help="env (repeatable; default where it was said)")
    cf.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for acks and application")
    cf.add_argument("--json", action="store_true")

    e = sub.add_parser("envs", help="live env ids (from lc/alive/env/*)")
    e.add_argument("--json", action="store_true")

    a = sub.add_parser("alive", help="live services and envs; with ENTITY, exit 0 only if one is live")
    a.add_argument("entity", nargs="?", choices=list(protocol.ENTITIES))
    a.add_argument("--json", action="store_true")

    st = sub.add_parser("status", help="control's status of each env: mode, corrections, goal distance")
    st.add_argument("--env", type=int, action="append")
    st.add_argument("--json", action="store_true")

    g = sub.add_parser("goal", help="set the task goal X Y (metres) of envs, or remove it with --unset")
    g.add_argument("xy", nargs="*", type=float, metavar="X Y")
    g.add_argument("--env", type=int, action="append", help="env (repeatable; default every live env)")
    g.add_argument("--unset", action="store_true", help="remove the task goal")

    c = sub.add_parser("clear", help="drop every correction (of --env, default all)")
    c.add_argument("--env", type=int, action="append")

    u = sub.add_parser("undo", help="take back the latest acting correction of each env (--env, default all)")
    u.add_argument("--env", type=int, action="append")
    u.add_argument("--json", action="store_true")

    rm = sub.add_parser("remove", help="take one correction away by its id (see `status`) in each env that has it")
    rm.add_argument("id", help="the correction's id, as `status` and `say --json` show it")
    rm.add_argument("--env", type=int, action="append", help="env (repeatable; default every env control runs)")
    rm.add_argument("--json", action="store_true")

    r = sub.add_parser("reset", help="new scenes (seed + env) and robots back at their start")
    r.add_argument("--seed", type=int, default=None)
    r.add_argument("--env", type=int, action="append")

    w = sub.add_parser("watch", help="print status changes as they happen (Ctrl-C to stop)")
    w.add_argument("--env", type=int, action="append")
    w.add_argument("--seconds", type=float, default=0.0, help="stop after this long (0: until Ctrl-C)")

    sn = sub.add_parser("snapshot", help="PNG of an env: scene, trajectory so far, cost maps")
    sn.add_argument("--env", type=int, required=True)
    sn.add_argument("--out", required=True)

    sa = sub.add_parser("stats", help="services' counters (bad input per key, work done)")
    sa.add_argument("entity", nargs="?", choices=list(protocol.SERVICES))
    sa.add_argument("--json", action="store_true")
    return p


def cmd_remove(cl: Client, a: argparse.Namespace) -> int:
    """``undo`` / ``remove ID``: one line per env; nothing to remove is a no-op (exit 0, ``removed: 0``)."""
    cid = a.id if a.cmd == "remove" else None
    rep = cl.remove(a.env, cid)
    if a.json:
        print(json.dumps({"removed": rep.removed, "envs": [protocol.to_plain(r) for r in rep.envs]}, indent=2))
        return 0
    for r in rep.envs:
        left = ", ".join(r.active) or "none"
        if r.removed is not None:
            print(f"env {r.env}: removed {r.removed} (still acting: {left})")
        elif cid is None:
            print(f"env {r.env}: nothing to undo")
        else:
            print(f"env {r.env}: no acting correction {cid} (acting: {left})")
    print(f"{rep.removed} removed")
    return 0


def fmt_status(st: protocol.Status) -> str:
    goal = "-" if st.goal is None else f"({st.goal[0]:.3f}, {st.goal[1]:.3f})"
    dist = "-" if st.distance_to_goal is None else f"{st.distance_to_goal:.3f} m"
    active = [c for c in st.corrections if c.state == "active"]
    act = "; ".join(f"{c.kind} {c.text!r}{' (kept)' if c.kept else ''}" for c in active) or "none"
    held = "".join(f"; held {c.text!r}: {c.note}" for c in st.corrections if c.state == "held")
    waiting = "".join(f"; waiting {c.text!r}" for c in st.corrections if c.state == "waiting")
    return (
        f"env {st.env}: {st.mode:<13} pos ({st.position[0]:.3f}, {st.position[1]:.3f}) goal {goal} dist {dist} "
        f"reached {'yes' if st.reached else 'no'} L {st.language_cost:.3f} active: {act}{waiting}{held}"
    )


def print_say(res: SayResult, as_json: bool) -> None:
    if as_json:
        print(json.dumps(res.as_dict(), indent=2))
        return
    compound = len({a.part for a in res.acks}) > 1
    for a in res.acks:
        head = f"env {a.env} part {a.part} {a.part_text!r}" if compound else f"env {a.env}"
        if a.ok:
            applied = "" if a.applied_ms is None else f", applied after {a.applied_ms:.0f} ms"
            waits = f", after {a.waits_for} is done" if a.waits_for else ""
            print(f"{head}: ok {a.kind} (inference {a.latency_ms:.0f} ms{applied}{waits})")
        else:
            print(f"{head}: FAILED: {a.error}")
    if not res.acks:
        print(f"correction {res.id}: no environment to correct")
    elif len(res.acks) > 1 or compound:
        print(res.summary())


def cmd_say(cl: Client, a: argparse.Namespace) -> int:
    text = " ".join(a.text)
    if a.preview:
        envs = a.env or cl.target_envs(None)[:1]
        res = cl.say(text, envs[:1], timeout=a.timeout, preview=True)
        if res.reply is None or not res.reply.previews:
            print_say(res, a.json)
            return 1
        from langcost.stack.snapshots import preview_png

        pv = res.reply.previews[0]
        path = preview_png(pv, text, res.acks[0].kind or "?", a.preview)
        print(
            json.dumps({"id": res.id, "preview": str(path), "env": pv.env, "kind": res.acks[0].kind})
            if a.json
            else f"env {pv.env}: {res.acks[0].kind}: wrote {path}"
        )
        return 0
    res = cl.say(text, a.env, timeout=a.timeout, wait_applied=not a.no_wait, keep=a.keep, yes=a.yes)
    print_say(res, a.json)
    return 0 if res.applied else 1


def cmd_confirm(cl: Client, a: argparse.Namespace) -> int:
    res = cl.confirm(a.id, a.env, timeout=a.timeout)
    print_say(res, a.json)
    return 0 if res.applied else 1


def cmd_watch(cl: Client, a: argparse.Namespace) -> int:
    last: dict[int, tuple[Any, ...]] = {}
    want = set(a.env or [])

    def on(sample: Any) -> None:
        try:
            st = protocol.Status.decode(sample.payload.to_bytes())
        except protocol.ProtocolError as e:
            print(f"{sample.key_expr}: bad status: {e}", file=sys.stderr)
            return
        if want and st.env not in want:
            return
        sig = (st.mode, st.active, st.reached)
        now = time.monotonic()
        prev = last.get(st.env)
        if prev is None or prev[0] != sig or now - prev[1] >= 2.0:  # on a change, else every 2 s
            last[st.env] = (sig, now)
            print(time.strftime("%H:%M:%S"), fmt_status(st), flush=True)

    sub = cl.s.declare_subscriber(protocol.pattern("status"), on)
    try:
        end = time.monotonic() + a.seconds if a.seconds else None
        while end is None or time.monotonic() < end:
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        sub.undeclare()
    return 0


# command -> the services it needs answering before it runs (the rest need only the router)
NEEDS: dict[str, tuple[str, ...]] = {
    "say": ("inference", "control"),
    "confirm": ("inference", "control"),
    "status": ("control",),
    "goal": ("control",),
    "clear": ("control",),
    "undo": ("control",),
    "remove": ("control",),
    "reset": ("sim",),
    "snapshot": ("sim",),
}


def run(cl: Client, a: argparse.Namespace) -> int:
    if a.cmd in NEEDS:
        cc = load(ClientConfig, "client", wait_s=a.wait_s)
        wait_ready(
            cl,
            NEEDS[a.cmd],
            cc.wait_s,
            cc.progress_every_s,
            report=lambda line: print(f"lc-client {a.cmd}: {line}", file=sys.stderr, flush=True),
        )
    if a.cmd == "say":
        return cmd_say(cl, a)
    if a.cmd == "confirm":
        return cmd_confirm(cl, a)
    if a.cmd == "envs":
        envs = cl.envs()
        print(json.dumps(envs) if a.json else "\n".join(map(str, envs)))
        return 0
    if a.cmd == "alive":
        live = cl.alive(a.entity)
        if a.json:
            print(json.dumps([{"entity": e, "instance": i} for e, i in live]))
        else:
            for e, i in live:
                print(protocol.key("alive", entity=e, instance=i))
        return 0 if live or a.entity is None else 1
    if a.cmd == "status":
        sts = cl.statuses(a.env)
        if a.json:
            print(json.dumps([protocol.to_plain(s) for s in sts], indent=2))
        else:
            for s in sts:
                print(fmt_status(s))
        missing = sorted(set(a.env or []) - {s.env for s in sts})
        for e in missing:
            print(f"env {e}: no status (control does not run it)", file=sys.stderr)
        return 1 if missing or not sts else 0
    if a.cmd == "goal":
        if a.unset == bool(a.xy) or (a.xy and len(a.xy) != 2):
            print("lc-client goal: give X Y (metres), or --unset", file=sys.stderr)
            return 2
        goal = None if a.unset else (a.xy[0], a.xy[1])
        for e in cl.target_envs(a.env):
            print(fmt_status(cl.set_goal(e, goal)))
        return 0
    if a.cmd == "clear":
        envs = cl.clear(a.env)
        print(f"cleared envs {envs}")
        return 0
    if a.cmd in ("undo", "remove"):
        return cmd_remove(cl, a)
    if a.cmd == "reset":
        rep = cl.reset(a.seed, a.env)
        print(f"reset envs {list(rep.envs)} to scene seeds {list(rep.seeds)}")
        return 0
    if a.cmd == "watch":
        return cmd_watch(cl, a)
    if a.cmd == "snapshot":
        from langcost.stack.snapshots import snapshot_png

        info = cl.scene(a.env)
        maps = cl.costmaps(a.env)
        try:
            st = cl.statuses([a.env])
        except (StackError, QueryFailed):
            st = []
        path = snapshot_png(info, st[0] if st else None, maps, a.out)
        print(f"wrote {path}")
        return 0
    if a.cmd == "stats":
        stats = cl.stats(a.entity)
        if a.json:
            print(json.dumps([protocol.to_plain(s) for s in stats], indent=2))
        else:
            for s in stats:
                print(
                    f"{s.entity}/{s.instance} up {s.uptime_s:.0f} s: "
                    + ", ".join(f"{c.name}={c.value}" for c in s.counters)
                )
        return 0
    raise AssertionError(a.cmd)


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    if a.role and not a.secure:
        print("lc-client: --role needs --secure DIR (a role is a certificate of a secure stack)", file=sys.stderr)
        return 2
    role = (a.role or "operator") if a.secure else None

    def connect_and_run() -> int:
        zc = load(ZenohConfig, "zenoh", connect=a.connect, user=a.user, password=a.password)
        if role is not None:
            try:
                zc = secure.load(a.secure, (role,)).client_config(zc, role)
            except secure.TrustError as e:
                raise secure.TrustError(f"--secure: {e}") from None
        with open_session(zc) as sess:
            return run(Client(sess, role), a)

    return exits.run(f"lc-client {a.cmd}", connect_and_run)


if __name__ == "__main__":
    sys.exit(main())
