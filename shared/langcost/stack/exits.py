"""Exit codes every command shares, and the one line an expected failure prints instead of a traceback.

A user who starts a command against a stack that is down, not ready yet, or refuses them should read what
failed and what to do, and a script should read the exit code; a traceback is for a bug, not for these.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

OK = 0
FAILED = 1  # the command ran and failed: a query answered with an error, no env applied a correction
USAGE = 2  # no router, bad arguments, a bad or missing file
NOT_RUNNING = 3  # a service the command needs is down, or not ready within --wait-s
DENIED = 4  # the role it connects as may not do that
INTERRUPTED = 130

HELP = (
    "exit codes: 0 ok; 1 the command failed (an error answer, a timeout, no env applied the correction); "
    "2 no router, bad arguments or a bad file; 3 a service it needs is down or not ready within --wait-s; "
    "4 access denied; 130 interrupted"
)


def code_for(exc: BaseException) -> int | None:
    """The exit code of an expected failure, or None for a bug (which keeps its traceback)."""
    from langcost.stack import protocol, secure
    from langcost.stack.clientlib import AccessDenied, StackError
    from langcost.stack.session import NoRouterError, QueryFailed

    if isinstance(exc, KeyboardInterrupt):
        return INTERRUPTED
    if isinstance(exc, NoRouterError | secure.TrustError):
        return USAGE
    if isinstance(exc, StackError):
        return NOT_RUNNING
    if isinstance(exc, AccessDenied):
        return DENIED
    if isinstance(exc, FileNotFoundError | IsADirectoryError | NotADirectoryError | ValueError | KeyError):
        return USAGE
    if isinstance(exc, QueryFailed | protocol.ProtocolError | TimeoutError | OSError):
        return FAILED
    return None


def run(prog: str, fn: Callable[[], int]) -> int:
    """``fn()``'s code; an expected failure becomes ``prog: what failed`` on stderr and its exit code."""
    try:
        return int(fn() or 0)
    except (Exception, KeyboardInterrupt) as exc:
        code = code_for(exc)
        if code is None:
            raise
        if code != INTERRUPTED:
            text = str(exc) or type(exc).__name__
            if isinstance(exc, KeyError):
                text = f"unknown {exc}"
            print(f"{prog}: {text}", file=sys.stderr)
        return code
