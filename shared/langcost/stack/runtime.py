"""What every service process shares: the session, its liveliness token, inboxes, bad-input counting, shutdown.

Zenoh callbacks only copy bytes into an :class:`Inbox` (bounded, per key) and
return; one worker thread per service drains it, decodes and runs the pure
step. So a slow step never blocks zenoh's network threads, and a flood on one
key can only overwrite that key's slot.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import time
from collections import defaultdict, deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from langcost.config import as_dict
from langcost.config.stack import ZenohConfig
from langcost.stack import protocol
from langcost.stack.session import open_session

CLOSE_GRACE_S = 5.0  # a session close that takes longer than this ends the process


def setup_logging(name: str, level: str | None = None) -> logging.Logger:
    level = (level or os.environ.get("LC_LOG_LEVEL", "INFO")).upper()
    logging.basicConfig(
        level=getattr(logging, level, logging.INFO),
        stream=sys.stderr,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    return logging.getLogger(f"langcost.{name}")


def log_config(log: logging.Logger, **cfgs: Any) -> None:
    """One start-up line per config, passwords hidden."""
    for name, cfg in cfgs.items():
        d = cfg.redacted() if hasattr(cfg, "redacted") else as_dict(cfg)
        log.info("config %s: %s", name, d)


class Counters:
    """Thread-safe named counters, served at ``lc/stats/{entity}/{instance}``."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._c: dict[str, int] = defaultdict(int)

    def inc(self, name: str, n: int = 1) -> int:
        with self._lock:
            self._c[name] += n
            return self._c[name]

    def get(self, name: str) -> int:
        with self._lock:
            return self._c.get(name, 0)

    def snapshot(self) -> list[protocol.Counter]:
        with self._lock:
            return [protocol.Counter(name=k[:256], value=v) for k, v in sorted(self._c.items())][:1024]


class BadInput:
    """Counts and logs rejected input per key template; logs the first few, then every 100th."""

    def __init__(self, log: logging.Logger, counters: Counters, first: int = 5, every: int = 100) -> None:
        self.log, self.counters, self.first, self.every = log, counters, first, every

    def __call__(self, where: str, key_expr: str, problem: object) -> None:
        n = self.counters.inc(f"bad_input:{where}")
        self.counters.inc("bad_input")
        if n <= self.first or n % self.every == 0:
            self.log.error("bad input on %s: %s (%d on %s so far)", str(key_expr)[:200], str(problem)[:300], n, where)


@dataclass
class Item:
    """One received sample or query, as the worker sees it."""

    tag: str
    key: str
    payload: bytes
    received: float  # time.time() at arrival
    query: Any = None  # zenoh Query for queryables; the worker replies and drops it


def _skipped(skip: Callable[[Item], bool], item: Item) -> bool:
    """``skip(item)``; a check that fails keeps the query, for the worker to answer or refuse naming why."""
    try:
        return bool(skip(item))
    except Exception:
        return False


class Inbox:
    """Per-(tag, key) bounded queues filled by zenoh callbacks; ``take`` returns what arrived, in order."""

    def __init__(self, counters: Counters, bad: BadInput, max_keys: int = 4096, max_queries: int = 1024) -> None:
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._slots: dict[tuple[str, str], deque[Item]] = {}
        self._ready: dict[tuple[str, str], None] = {}
        self._queries: deque[Item] = deque()
        self.counters, self.bad = counters, bad
        self.max_keys, self.max_queries = max_keys, max_queries

    def sample_callback(
        self, tag: str, depth: int, lossless: bool = False, check: type[protocol.Message] | None = None
    ) -> Any:
        """A subscriber callback keeping the last ``depth`` samples per key; ``lossless``: overflow is an error.

        ``check``: a sample pushed out unhandled by a newer one is still decoded as this type, so malformed
        input is reported even when the worker only ever sees the latest sample: a decode is cheap next to
        handling the message, and without it junk followed by a good sample would vanish uncounted.
        """

        def cb(sample: Any) -> None:
            key = str(sample.key_expr)
            item = Item(tag, key, sample.payload.to_bytes(), time.time())
            slot = (tag, key)
            lost = False
            evicted: Item | None = None
            with self._lock:
                q = self._slots.get(slot)
                if q is None:
                    if len(self._slots) >= self.max_keys:
                        lost = True
                    else:
                        q = self._slots[slot] = deque(maxlen=depth)
                if q is not None:
                    if len(q) == depth:
                        lost = lossless
                        evicted = q[0]
                    q.append(item)
                    self._ready[slot] = None
                    self._cond.notify()
            if lost:
                self.bad(tag, key, f"queue of {depth} full: an older message was dropped")
            elif evicted is not None and check is not None:
                try:
                    check.decode(evicted.payload)
                except protocol.ProtocolError as e:
                    self.bad(tag, key, f"{e} (superseded by a newer sample before it was handled)")

        return cb

    def query_callback(self, tag: str, skip: Callable[[Item], bool] | None = None) -> Any:
        """A queryable callback queueing each query for the worker. ``skip(item)`` True: the query is another
        shard's, and is finished here with no reply, so the caller hears the shard it is for without waiting
        for this worker's loop to come round (which, on a loaded host, is what a sharded query waited on)."""

        def cb(query: Any) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            item = Item(tag, str(query.key_expr), payload, time.time(), query)
            if skip is not None and _skipped(skip, item):
                with query:  # finished, unanswered: another shard answers it
                    return
            with self._lock:
                full = len(self._queries) >= self.max_queries
                if not full:
                    self._queries.append(item)
                    self._cond.notify()
            if full:  # answer at once so the caller does not wait out its timeout
                with query:
                    query.reply_err(protocol.ErrorReply(error="busy: too many pending queries").encode())
                self.bad(tag, item.key, "too many pending queries")

        return cb

    def take(self, timeout: float) -> list[Item]:
        """Everything pending (queries first), waiting up to ``timeout`` s for the first item."""
        with self._cond:
            if not self._ready and not self._queries:
                self._cond.wait(timeout)
            out = list(self._queries)
            self._queries.clear()
            for slot in self._ready:
                q = self._slots.pop(slot, None)
                if q:
                    out.extend(q)
            self._ready.clear()
            return out


class Service:
    """Session, token, stats queryable, signals and a clean close for one service process."""

    def __init__(self, entity: str, instance: str, zc: ZenohConfig, log: logging.Logger, mode: str = "client") -> None:
        self.entity, self.instance, self.zc, self.log, self.mode = entity, instance, zc, log, mode
        self.stop = threading.Event()
        self.counters = Counters()
        self.bad = BadInput(log, self.counters)
        self.inbox = Inbox(self.counters, self.bad)
        self.session: Any = None
        self.started = time.time()
        self._decls: list[Any] = []
        self._tokens: list[Any] = []
        self._pubs: dict[str, Any] = {}
        self._signals = 0

    # ---- lifecycle ------------------------------------------------------
    def _on_signal(self, signum: int, _frame: Any) -> None:
        self._signals += 1
        if self._signals > 1:
            os._exit(128 + signum)  # a second Ctrl-C: do not wait for anything
        self.log.info("%s received, stopping", signal.Signals(signum).name)
        self.stop.set()
        with self.inbox._cond:
            self.inbox._cond.notify_all()

    def __enter__(self) -> Service:
        import zenoh

        zenoh.init_log_from_env_or("error")
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)
        self.session = open_session(self.zc, self.mode)
        self._decls.append(
            self.session.declare_queryable(
                protocol.key("stats", entity=self.entity, instance=self.instance), self._serve_stats
            )
        )
        return self

    def __exit__(self, *exc: Any) -> None:
        guard = threading.Timer(CLOSE_GRACE_S, lambda: os._exit(0))
        guard.daemon = True
        guard.start()
        try:
            for t in self._tokens:
                t.undeclare()
            for d in self._decls:
                d.undeclare()
            for p in self._pubs.values():
                p.undeclare()
            if self.session is not None:
                self.session.close()
        except Exception as e:  # closing must not turn a clean stop into a crash
            self.log.warning("while closing the session: %s", e)
        finally:
            guard.cancel()
        self.log.info("stopped")

    def announce(self, entity: str | None = None, instance: str | None = None) -> None:
        """Declare a liveliness token (call once ready, so dependents wait for a working service)."""
        k = protocol.key("alive", entity=entity or self.entity, instance=instance or self.instance)
        self._tokens.append(self.session.liveliness().declare_token(k))

    def withdraw_all(self) -> None:
        for t in self._tokens:
            t.undeclare()
        self._tokens.clear()

    # ---- wiring -----------------------------------------------------------
    def subscribe(self, name: str, depth: int = 1, lossless: bool = False, envs: list[int] | None = None) -> None:
        """Samples of ``name`` into the inbox: every env's, or (``envs``) only those of a shard's own envs.

        A shard subscribes to its envs' keys one by one, so the router never sends it another shard's data.
        A sample pushed out unhandled is checked as the key's message type (``protocol.KEY_MESSAGES``; see
        ``Inbox.sample_callback``); a lossless stream reports the overflow itself.
        """
        check = None if lossless else protocol.KEY_MESSAGES[name][0]
        cb = self.inbox.sample_callback(name, depth, lossless, check)
        keys = [protocol.pattern(name)] if envs is None else [protocol.key(name, env=e) for e in envs]
        for k in keys:
            self._decls.append(self.session.declare_subscriber(k, cb))

    def watch_tokens(self, key_expr: str, callback: Any) -> None:
        """``callback(sample)`` for each liveliness token of ``key_expr`` that comes (PUT) or goes (DELETE),
        starting with those already there."""
        self._decls.append(self.session.liveliness().declare_subscriber(key_expr, callback, history=True))

    def serve(self, name: str, key_expr: str | None = None, skip: Callable[[Item], bool] | None = None) -> None:
        """Answer ``name``'s queries from the loop; ``skip``: which are another shard's (run on zenoh's thread,
        so it must be quick and thread-safe)."""
        self._decls.append(
            self.session.declare_queryable(key_expr or protocol.pattern(name), self.inbox.query_callback(name, skip))
        )

    def publish(self, key_expr: str, msg: protocol.Message, block: bool = False) -> None:
        import zenoh

        pub = self._pubs.get(key_expr)
        if pub is None:
            cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
            pub = self._pubs[key_expr] = self.session.declare_publisher(key_expr, congestion_control=cc)
        pub.put(msg.encode())

    def reply(self, item: Item, key_expr: str, msg: protocol.Message) -> None:
        with item.query as q:
            q.reply(key_expr, msg.encode())

    def reply_many(self, item: Item, replies: list[tuple[str, protocol.Message]]) -> None:
        with item.query as q:
            for k, m in replies:
                q.reply(k, m.encode())

    def reply_error(self, item: Item, err: object) -> None:
        field = err.field if isinstance(err, protocol.ProtocolError) else ""
        with item.query as q:
            q.reply_err(protocol.ErrorReply(error=str(err)[:2048] or "error", field=field[:256]).encode())

    def reject(self, item: Item, err: object) -> None:
        """Bad input: count and log it; a query also gets an error reply."""
        self.bad(item.tag, item.key, err)
        if item.query is not None:
            self.reply_error(item, err)

    def _serve_stats(self, query: Any) -> None:
        with query:
            s = protocol.Stats(
                entity=self.entity,
                instance=self.instance,
                uptime_s=max(0.0, time.time() - self.started),
                counters=tuple(self.counters.snapshot()),
            )
            query.reply(protocol.key("stats", entity=self.entity, instance=self.instance), s.encode())

    def wait(self, seconds: float) -> bool:
        """Sleep unless stopped; True if stopped."""
        return self.stop.wait(seconds)


def run_main(log: logging.Logger, body: Any) -> int:
    """Run a service body, turning start-up errors into one clear line and an exit code."""
    from langcost.stack.session import NoRouterError

    try:
        return int(body() or 0)
    except NoRouterError as e:
        log.error("%s", e)
        return 2
    except (ValueError, FileNotFoundError) as e:
        log.error("%s", e)
        return 2
    except KeyboardInterrupt:
        return 130


def query_envs(name: str, key_expr: str, known: list[int]) -> list[int]:
    """Env ids a query on template ``name`` asks for: a concrete key's one, or every known env a wildcard matches."""
    try:
        return [protocol.env_of(name, key_expr)]
    except protocol.ProtocolError:
        if "*" not in key_expr and "$" not in key_expr:
            raise
    import zenoh

    try:
        q = zenoh.KeyExpr(key_expr)
    except zenoh.ZError as e:
        raise protocol.ProtocolError("key", f"{key_expr!r}: {e}") from None
    return [e for e in known if q.intersects(zenoh.KeyExpr(protocol.key(name, env=e)))]


def foreign_request(cls: type[protocol.Message], payload: bytes, mine: list[int], elsewhere: set[int]) -> bool:
    """True for a request every shard hears (``cls``: a clear, a reset ...) that names only other shards' envs. A
    payload that does not decode is this shard's too: its worker refuses it, naming the field."""
    try:
        envs = cls.decode(payload).envs  # type: ignore[attr-defined]
    except protocol.ProtocolError:
        return False
    return shard_envs(envs, mine, elsewhere) is None


def shard_envs(requested: tuple[int, ...], mine: list[int], elsewhere: set[int]) -> tuple[int, ...] | None:
    """What this shard does with a request that every shard hears (lc/control/clear, lc/sim/reset).

    ``()`` (every env of its own) for an empty request; else the requested envs minus those another shard
    runs (``elsewhere``: the live env tokens), so an env that no one runs stays in and is refused as unknown;
    None when every requested env is another shard's: it stays silent and that shard answers.
    """
    if not requested:
        return ()
    own = set(mine)
    keep = tuple(e for e in dict.fromkeys(requested) if e in own or e not in elsewhere)
    return keep or None


def foreign_env(name: str, key_expr: str, mine: list[int], elsewhere: set[int] | None) -> bool:
    """True for a query on one env's key (``lc/env/7/status``) that another shard runs: leave it to that one.

    ``elsewhere`` None: every env this shard does not run counts as another's.
    """
    try:
        env = protocol.env_of(name, key_expr)
    except protocol.ProtocolError:
        return False
    return env not in set(mine) and (elsewhere is None or env in elsewhere)


def check_env_matches(what: str, key_env: int, payload_env: int) -> None:
    if key_env != payload_env:
        raise protocol.ProtocolError(f"{what}.env", f"payload says env {payload_env}, key says env {key_env}")


def add_common_args(p: Any) -> None:
    """Flags every service takes; each overrides its LC_* variable."""
    p.add_argument(
        "--connect",
        default=None,
        help="router endpoint(s), comma-separated (LC_ZENOH_CONNECT; default tcp/127.0.0.1:7447)",
    )
    p.add_argument(
        "--instance",
        default=None,
        help="instance name in the liveliness token lc/alive/<service>/<instance> (default 0)",
    )
    p.add_argument("--log-level", default=None, help="DEBUG, INFO, WARNING, ERROR (LC_LOG_LEVEL; default INFO)")


def zenoh_from_args(args: Any, **extra: Any) -> ZenohConfig:
    from langcost.config.stack import load

    return load(ZenohConfig, "zenoh", connect=getattr(args, "connect", None), **extra)
