"""What ``lc-client`` and the stack benchmark do over the network, as plain functions.

``say`` is the interesting one: it resolves the live envs, sends one
CorrectRequest, and then waits until control's status shows the correction
applied in every env it was acked for, so "ok" means the robot now plans
with it. Every failure is a per-env result with a reason, never a silent gap.
"""

from __future__ import annotations

import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

from langcost.config.stack import fmt_envs
from langcost.stack import acl, protocol
from langcost.stack.session import QueryFailed, alive, error_text, live_envs, query


class StackError(RuntimeError):
    """The stack (or the part a command needs) is not there; exit code 3."""


class AccessDenied(PermissionError):
    """The role this client connects as may not make that request (the router would drop it); exit code 4."""


@dataclass
class EnvResult:
    env: int
    ok: bool
    kind: str | None = None
    error: str | None = None
    latency_ms: float = 0.0  # inference: request received -> map published
    applied_ms: float | None = None  # said -> control applied (control's clock)
    info: protocol.CorrectionInfo | None = None
    reading: str = ""  # how inference read the text: "left_of bleach", "slower"
    cid: str = ""  # the id control applies it under (ID.K for part K of a compound text)
    part: int = 0
    part_text: str = ""
    waits_for: str | None = None  # the goal part this one runs after
    proposal: str = ""  # refused as unsure: the reading asked back about (`confirm` this result's cid applies it)

    def as_dict(self) -> dict[str, Any]:
        return {
            "env": self.env,
            "id": self.cid,
            "part": self.part,
            "part_text": self.part_text,
            "waits_for": self.waits_for,
            "kind": self.kind,
            "ok": self.ok,
            "error": self.error,
            "reading": self.reading,
            "proposal": self.proposal,
            "latency_ms": round(self.latency_ms, 3),
            "applied_ms": None if self.applied_ms is None else round(self.applied_ms, 3),
        }


@dataclass
class SayResult:
    id: str
    text: str
    said: float
    acks: list[EnvResult] = field(default_factory=list)
    reply: protocol.CorrectReply | None = None
    elapsed_ms: float = 0.0
    seen_all: float | None = None  # client clock when every acked env showed the correction applied

    @property
    def ok(self) -> bool:
        """Every targeted env applied it."""
        return bool(self.acks) and all(a.ok for a in self.acks)

    @property
    def applied(self) -> int:
        return sum(a.ok for a in self.acks)

    def refusals(self) -> dict[str, list[int]]:
        """Reason -> envs, the env's own number taken out of the reason so that equal reasons group."""
        return group_refusals(self.acks)

    def summary(self) -> str:
        """``6 applied, 10 refused: no bleach bottle in view``; per part for a compound text."""
        by_part: dict[int, list[EnvResult]] = {}
        for a in self.acks:
            by_part.setdefault(a.part, []).append(a)
        if len(by_part) <= 1:
            return self._split(self.acks)
        return "; ".join(f"part {k} {acks[0].part_text!r}: {self._split(acks)}" for k, acks in sorted(by_part.items()))

    @staticmethod
    def _split(acks: list[EnvResult]) -> str:
        refused = group_refusals(acks)
        return ", ".join(
            [f"{sum(a.ok for a in acks)} applied"] + [f"{len(e)} refused: {w}" for w, e in refused.items()]
        )

    def as_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "text": self.text,
            "ok": self.ok,
            "applied": self.applied,
            "refused": len(self.acks) - self.applied,
            "summary": self.summary(),
            "elapsed_ms": round(self.elapsed_ms, 3),
            "inference_ms": round(self.reply.inference_ms, 3) if self.reply else None,
            "acks": [a.as_dict() for a in self.acks],
        }


def group_refusals(acks: list[EnvResult]) -> dict[str, list[int]]:
    """Reason -> envs, the env's own number taken out of the reason so that equal reasons group."""
    out: dict[str, list[int]] = {}
    for a in acks:
        if not a.ok:
            why = a.error or "no reason given"
            prefix = f"env {a.env}: "
            out.setdefault(why[len(prefix) :] if why.startswith(prefix) else why, []).append(a.env)
    return out


def unanswered(asked: list[int] | None, answered: list[int], service: str) -> None:
    """QueryFailed naming the envs no shard answered for (their shard's service is down, or was never started)."""
    missing = sorted(set(asked or ()) - set(answered))
    if missing:
        raise QueryFailed(
            f"the {service} of env {fmt_envs(missing)} did not answer (is that shard's {service} running?); "
            f"done in env {fmt_envs(answered) or 'none'}"
        )


def new_id() -> str:
    return uuid.uuid4().hex[:16]


class Client:
    """A thin layer over a zenoh session speaking the stack's protocol.

    ``role`` (a secure stack's ``operator`` or ``viewer``) is the certificate the session connects with: a
    request its grants in langcost.stack.acl leave out raises AccessDenied before anything is sent, since
    the router's access control would drop it without an answer.
    """

    def __init__(self, session: Any, role: str | None = None) -> None:
        self.s = session
        self.role = role
        if role is not None and role not in acl.PRINCIPALS:
            raise ValueError(f"role: {role!r} is not one of {', '.join(acl.ROLES)}")

    def check_may(self, request: str) -> None:
        """AccessDenied when this client's role may not ask ``request`` (a key of acl.REQUESTS)."""
        if self.role is not None and not acl.PRINCIPALS[self.role].grants.may_ask(protocol.pattern(request)):
            raise AccessDenied(acl.denial(self.role, request))

    # ---- discovery ----------------------------------------------------------
    def envs(self) -> list[int]:
        return live_envs(self.s)

    def alive(self, entity: str | None = None) -> list[tuple[str, str]]:
        return alive(self.s, entity)

    def require(self, entity: str, hint: str) -> None:
        """StackError naming what is down: the service, or the router when nothing answers at all."""
        if alive(self.s, entity):
            return
        self.require_router(f"no {entity} service answers")
        raise StackError(f"no {entity} service is live (lc/alive/{entity}/*) — {hint}")

    def require_router(self, what: str) -> None:
        if not alive(self.s, "router"):
            raise StackError(
                f"the router is down or unreachable (no lc/alive/router/* token), so {what} "
                "— start it with `langcost router`, or the whole stack with `langcost up`"
            )

    def target_envs(self, envs: list[int] | None) -> list[int]:
        if envs:
            return list(dict.fromkeys(envs))
        live = self.envs()
        if not live:
            self.require_router("no environment answers")
            raise StackError(
                "no live environments (lc/alive/env/*): is the simulator running? start the stack with `langcost up`"
            )
        return live

    # ---- corrections ----------------------------------------------------------
    def say(
        self,
        text: str,
        envs: list[int] | None = None,
        timeout: float = 10.0,
        wait_applied: bool = True,
        preview: bool = False,
        cid: str | None = None,
        keep: bool = False,
        yes: bool = False,
        confirm: str | None = None,
    ) -> SayResult:
        """Send a correction and wait for its acks (and, unless ``wait_applied`` is False, for control to apply it).

        ``yes`` applies a reading the reader is unsure of without asking back; ``confirm`` answers yes to the
        question an earlier correction of that id was asked back with (``text`` is then only a label).
        """
        self.check_may("correct")
        t0 = time.monotonic()
        deadline = t0 + timeout
        targets = self.target_envs(envs)
        self.require("inference", "start it with `langcost inference`, or the whole stack with `langcost up`")
        if wait_applied and not preview:  # inference would ground it, but nothing would apply it
            self.require("control", "start it with `langcost control`, or the whole stack with `langcost up`")
        req = protocol.CorrectRequest(
            id=cid or new_id(),
            text=text,
            envs=() if confirm and not envs else tuple(targets),  # a confirm goes where its question was asked
            stamp=time.time(),
            preview=preview,
            keep=keep,
            yes=yes,
            confirm=confirm,
        )
        res = SayResult(id=req.id, text=text, said=req.stamp)
        seen: dict[tuple[int, str], protocol.CorrectionInfo] = {}
        lock = threading.Lock()
        done = threading.Event()
        want: set[tuple[int, str]] = set()  # (env, correction id): known once inference has acked
        prefix = req.id[:60] + "."

        def on_status(sample: Any) -> None:
            try:
                st = protocol.Status.decode(sample.payload.to_bytes())
            except protocol.ProtocolError:
                return
            with lock:
                for c in st.corrections:
                    if (c.id == req.id or c.id.startswith(prefix)) and c.state != "pending":
                        seen.setdefault((st.env, c.id), c)
                if want and want <= set(seen):
                    res.seen_all = res.seen_all or time.time()
                    done.set()

        sub = self.s.declare_subscriber(protocol.pattern("status"), on_status) if wait_applied and not preview else None
        try:
            replies = list(
                self.s.get(
                    protocol.key("correct"), payload=req.encode(), timeout=max(0.05, deadline - time.monotonic())
                )
            )
            waited = time.monotonic() - t0
            if not replies:
                why = (
                    f"inference stopped before answering (after {waited:.1f} s)"
                    if waited < 0.95 * timeout
                    else f"inference did not answer within {timeout:g} s"
                )
                if self.role is not None and waited < 0.95 * timeout:  # a dropped query ends at once, unanswered
                    why += f", or the router's access control dropped it (connected as {self.role})"
                res.acks = [EnvResult(e, False, error=why) for e in targets]
                return res
            r = replies[0]
            if r.ok is None:
                why = f"inference rejected the correction: {error_text(r.err.payload.to_bytes())}"
                res.acks = [EnvResult(e, False, error=why) for e in targets]
                return res
            res.reply = rep = protocol.CorrectReply.decode(r.ok.payload.to_bytes())
            if not req.envs:
                targets = list(dict.fromkeys(a.env for a in rep.acks))
            for a in rep.acks:
                if a.env in targets:
                    res.acks.append(
                        EnvResult(
                            a.env,
                            a.ok,
                            a.kind,
                            a.error,
                            a.latency_ms,
                            reading=a.reading,
                            cid=a.id or req.id,
                            part=a.part,
                            part_text=a.part_text or text,
                            waits_for=a.waits_for,
                            proposal=a.proposal,
                        )
                    )
            acked = {a.env for a in res.acks}
            res.acks += [
                EnvResult(e, False, error=f"inference sent no ack for env {e}", cid=req.id, part_text=text)
                for e in targets
                if e not in acked
            ]
            if not wait_applied or preview:
                return res
            with lock:
                want = {(a.env, a.cid) for a in res.acks if a.ok}
                if want <= set(seen):
                    done.set()
            while not done.is_set() and time.monotonic() < deadline:
                if done.wait(min(0.5, max(0.0, deadline - time.monotonic()))):
                    break
                self._poll_applied(want, seen, lock, done, res)
            for a in res.acks:
                if not a.ok:
                    continue
                c = seen.get((a.env, a.cid))
                if c is None:
                    a.ok = False
                    a.error = f"not applied by control within {timeout:g} s (is control running? lc/alive/control/*)"
                else:
                    a.info = c
                    a.applied_ms = (c.applied_stamp - req.stamp) * 1e3 if c.applied_stamp > 0 else None
            return res
        finally:
            if sub is not None:
                sub.undeclare()
            res.elapsed_ms = (time.monotonic() - t0) * 1e3

    def confirm(self, cid: str, envs: list[int] | None = None, timeout: float = 10.0) -> SayResult:
        """Yes to "did you mean ...?": apply the reading correction ``cid`` was asked back with, where it was said
        (or in ``envs``), grounded per env like any correction."""
        return self.say(f"confirm {cid}", envs, timeout=timeout, confirm=cid)

    def _poll_applied(
        self,
        want: set[tuple[int, str]],
        seen: dict[tuple[int, str], protocol.CorrectionInfo],
        lock: threading.Lock,
        done: threading.Event,
        res: SayResult,
    ) -> None:
        """Ask control directly, in case a status publication was missed."""
        with lock:
            missing = sorted({e for e, _ in want - set(seen)})
        if not missing:
            return
        sel = protocol.pattern("status") if len(missing) > 4 else None
        sels = [sel] if sel else [protocol.key("status", env=e) for e in missing]
        for s in sels:
            try:
                for st in query(self.s, s, None, protocol.Status, timeout=0.5):
                    for env, cid in want:
                        c = st.correction(cid) if env == st.env else None
                        if c is not None and c.state != "pending":
                            with lock:
                                seen.setdefault((env, cid), c)
            except (QueryFailed, protocol.ProtocolError):
                pass
        with lock:
            if want <= set(seen):
                res.seen_all = res.seen_all or time.time()
                done.set()

    # ---- plain queries ----------------------------------------------------------
    def statuses(self, envs: list[int] | None = None, timeout: float = 2.0) -> list[protocol.Status]:
        self.require("control", "start it with `langcost control`")
        sels = [protocol.key("status", env=e) for e in envs] if envs else [protocol.pattern("status")]
        out: list[protocol.Status] = []
        for s in sels:
            out.extend(query(self.s, s, None, protocol.Status, timeout))
        return sorted(out, key=lambda st: st.env)

    def wait_observed(self, n: int, timeout: float = 60.0) -> list[protocol.Status]:
        """Block until control reports n envs, each with a collision mask from perception.

        A correction said before an env is observed is refused there; tools and tests wait on this
        after starting a stack.
        """
        deadline = time.monotonic() + timeout
        last: Any = None
        while time.monotonic() < deadline:
            try:
                last = self.statuses()
                if len(last) == n and all(s.observed for s in last):
                    return last
            except Exception as e:  # control may still be starting
                last = e
            time.sleep(0.3)
        raise TimeoutError(f"control not observing all {n} envs after {timeout:.0f} s: {last}")

    def set_goal(self, env: int, goal: tuple[float, float] | None, timeout: float = 2.0) -> protocol.Status:
        self.check_may("goal")
        self.require("control", "start it with `langcost control`")
        got = query(self.s, protocol.key("goal", env=env), protocol.GoalRequest(goal=goal), protocol.Status, timeout)
        if not got:
            raise QueryFailed(f"control did not answer for env {env}")
        return got[0]

    def clear(self, envs: list[int] | None, timeout: float = 2.0) -> list[int]:
        self.check_may("clear")
        self.require("control", "start it with `langcost control`")
        got = query(
            self.s, protocol.key("clear"), protocol.ClearRequest(envs=tuple(envs or ())), protocol.EnvList, timeout
        )
        if not got:
            raise QueryFailed("control did not answer lc/control/clear")
        cleared = [e for rep in got for e in rep.envs]  # one reply per control shard
        unanswered(envs or self.envs(), cleared, "control")
        return cleared

    def remove(self, envs: list[int] | None, cid: str | None = None, timeout: float = 2.0) -> protocol.RemoveReply:
        """Take one acting correction away per env: ``cid``, or the latest (undo). Nothing to remove is no error."""
        self.check_may("remove")
        self.require("control", "start it with `langcost control`")
        req = protocol.RemoveRequest(envs=tuple(envs or ()), id=cid)
        got = query(self.s, protocol.key("remove"), req, protocol.RemoveReply, timeout)
        if not got:
            raise QueryFailed("control did not answer lc/control/remove")
        out = protocol.RemoveReply(envs=tuple(r for rep in got for r in rep.envs))
        unanswered(envs or self.envs(), [r.env for r in out.envs], "control")
        return out

    def reset(self, seed: int | None, envs: list[int] | None, timeout: float = 5.0) -> protocol.ResetReply:
        self.check_may("reset")
        self.require("sim", "start it with `langcost sim`")
        got = query(
            self.s,
            protocol.key("reset"),
            protocol.ResetRequest(seed=seed, envs=tuple(envs or ())),
            protocol.ResetReply,
            timeout,
        )
        if not got:
            raise QueryFailed("the simulator did not answer lc/sim/reset")
        out = protocol.ResetReply(  # one reply per simulator shard
            envs=tuple(e for rep in got for e in rep.envs), seeds=tuple(s for rep in got for s in rep.seeds)
        )
        unanswered(envs or self.envs(), list(out.envs), "simulator")
        return out

    def scene(self, env: int, timeout: float = 2.0) -> protocol.SceneInfo:
        self.require("sim", "start it with `langcost sim`")
        got = query(self.s, protocol.key("scene", env=env), None, protocol.SceneInfo, timeout)
        if not got:
            raise StackError(f"the simulator has no env {env} (live envs: {fmt_envs(self.envs())})")
        return got[0]

    def costmaps(self, env: int, timeout: float = 2.0) -> protocol.CostMaps | None:
        try:
            got = query(self.s, protocol.key("costmap", env=env), None, protocol.CostMaps, timeout)
        except QueryFailed:
            return None
        return got[0] if got else None

    def stats(self, entity: str | None = None, timeout: float = 2.0) -> list[protocol.Stats]:
        self.check_may("stats")
        sel = protocol.pattern("stats", entity=entity) if entity else protocol.pattern("stats")
        return sorted(query(self.s, sel, None, protocol.Stats, timeout), key=lambda s: (s.entity, s.instance))
