"""The liveliness gate: ``python -m langcost.stack.gate --after sim,router --connect EP -- CMD``.

Each service of ``langcost up`` starts behind it: it waits for its dependencies' liveliness tokens and then
``exec``s the service, so honcho can start every process at once while dependents still come up in order.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from langcost.config.stack import ZenohConfig


def gate_argv(after: list[str], connect: str, timeout: float, command: list[str]) -> list[str]:
    return [
        sys.executable,
        "-m",
        "langcost.stack.gate",
        "--after",
        ",".join(after),
        "--connect",
        connect,
        "--timeout",
        str(timeout),
        "--",
        *command,
    ]


def gate_main(argv: list[str]) -> int:
    """Wait for ``lc/alive/<dep>/*`` of every dependency, then exec the command."""
    p = argparse.ArgumentParser(prog="langcost.stack.gate")
    p.add_argument("--after", default="")
    p.add_argument("--connect", required=True)
    p.add_argument("--timeout", type=float, default=120.0)
    p.add_argument("command", nargs=argparse.REMAINDER)
    a = p.parse_args(argv)
    cmd = a.command[1:] if a.command and a.command[0] == "--" else a.command
    deps = [d for d in a.after.split(",") if d]
    if deps:
        from langcost.config.stack import load
        from langcost.stack.session import NoRouterError, alive, open_session

        zc = load(ZenohConfig, "zenoh", connect=a.connect)
        deadline = time.monotonic() + a.timeout
        sess = None
        try:
            while sess is None:  # the router itself may still be starting
                try:
                    sess = open_session(zc)
                except NoRouterError:
                    if "router" not in deps or time.monotonic() > deadline:
                        raise
                    time.sleep(0.2)
            waiting = [d for d in deps if d != "router"]
            while waiting:
                waiting = [d for d in waiting if not alive(sess, d, timeout=1.0)]
                if not waiting:
                    break
                if time.monotonic() > deadline:
                    print(
                        f"gave up after {a.timeout:.0f} s waiting for {', '.join(waiting)} "
                        "(no lc/alive/<service>/* token)",
                        file=sys.stderr,
                    )
                    return 3
                time.sleep(0.2)
        except NoRouterError as e:
            print(str(e), file=sys.stderr)
            return 2
        finally:
            if sess is not None:
                sess.close()
    sys.stdout.flush()
    os.execvp(cmd[0], cmd)
    return 127  # not reached


if __name__ == "__main__":
    sys.exit(gate_main(sys.argv[1:]))
