"""``langcost bench chaos``: kill -9 random services of a running stack while corrections stream in.

A supervised LocalStack (``restart=True``: a service that dies is started again after a short back-off,
control keeps its corrections in a state directory) runs ``--envs`` environments with a task goal each.
One thread says corrections in a steady stream (texts that apply in every scene, one after another);
every ``--interval`` seconds one service drawn from ``--services`` (seeded by ``--seed``) is killed with
SIGKILL. After each kill the bench waits for recovery and then checks every correction acked so far.

* ``kills``: services killed (``kills_by_service`` per service)
* ``corrections_acked``: (correction, env) pairs that ``say`` reported applied in that env
* ``corrections_lost``: acked pairs that, after a recovery, the env's status does not list in a state
  the bench allows: a constraint ``active`` (or ``pending``, being installed), a goal ``active``,
  ``pending``, ``done`` or ``replaced`` by a later goal (the bench never clears or removes)
* ``max_recovery_s``: kill -> the killed service's liveliness token is back and every env answers a
  status query again (``recovery_s`` lists each)
* ``max_unbraked_without_cmd_s``: the longest a robot moved without a fresh command: for every state
  heard on ``lc/env/*/state`` with a non-zero velocity, its stamp minus the stamp of the latest command
  heard on ``lc/env/{id}/cmd`` before it (the sim's watchdog brakes after LC_SIM_WATCHDOG_TICKS steps).
  A silence of every state stream (the router or the sim away) starts afresh: commands from before it
  are not counted against states after it.
* ``says_failed``: says that failed, most during an outage (expected: they fail at once, naming it)

The simulator is not killed by default: it stands for the robots, whose positions a restart resets.
Back-off and crash-loop limits are the bench's own (``--restart-delay``, and at least ``--kills``
restarts per minute), since it kills services on purpose.

Example::

    langcost bench chaos --envs 8 --kills 20 --seed 0 --json out/bench-chaos.json
"""

from __future__ import annotations

import argparse
import random
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from langcost.bench.timing import run_stack_bench
from langcost.config.stack import RestartConfig, ZenohConfig
from langcost.instructions import Kind
from langcost.stack import protocol
from langcost.stack.clientlib import Client, StackError
from langcost.stack.launch import LocalStack
from langcost.stack.session import QueryFailed, alive, open_session

TEXTS = ("go slower", "go left", "move faster", "go up a little", "go down", "move to the right a bit")
KILLABLE = ("router", "perception", "inference", "control", "sim")
DEFAULT_SERVICES = "router,perception,inference,control"
SILENCE_S = 0.5  # no state from any env for this long: a new epoch (router or sim away)
SETTLE_S = 1.0  # states are judged this long after they arrive, once the commands before them are in
ALLOWED = {Kind.CONSTRAINT: {"active", "pending"}, Kind.GOAL: {"active", "pending", "done", "replaced"}}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="langcost bench chaos", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--envs", type=int, default=8, help="environments (default 8)")
    p.add_argument("--kills", type=int, default=20, help="services to kill (default 20)")
    p.add_argument("--seed", type=int, default=0, help="seeds which service is killed and the task goals")
    p.add_argument("--interval", type=float, default=6.0, help="seconds from one recovery to the next kill")
    p.add_argument(
        "--services", default=DEFAULT_SERVICES, help=f"comma-separated services to kill (default {DEFAULT_SERVICES})"
    )
    p.add_argument("--restart-delay", type=float, default=0.5, help="back-off before a first restart, seconds")
    p.add_argument("--recovery-timeout", type=float, default=60.0, help="seconds to wait for one recovery")
    p.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="write the result here")
    p.add_argument("--workdir", default=None, help="keep the services' logs here (default: a temporary directory)")
    p.add_argument("--checkpoint", default=None, help="model checkpoint for inference (default: the shipped model)")
    return p


class MotionMonitor:
    """States and commands heard over zenoh -> the longest a robot moved without a fresh command."""

    def __init__(self, session: Any) -> None:
        self.lock = threading.Lock()
        self.epoch = 0
        self.last_state = time.monotonic()
        self.cmds: dict[int, deque[tuple[int, float]]] = {}  # env -> (epoch, stamp) of recent commands
        self.states: deque[tuple[float, int, protocol.EnvState]] = deque()  # (arrival, epoch, state)
        self.max_gap_s = 0.0
        self.judged = 0
        self.unknown = 0  # moving states with no command heard before them in their epoch
        self.subs = [
            session.declare_subscriber(protocol.pattern("state"), self._on_state),
            session.declare_subscriber(protocol.pattern("cmd"), self._on_cmd),
        ]

    def _on_state(self, sample: Any) -> None:
        try:
            st = protocol.EnvState.decode(sample.payload.to_bytes())
        except protocol.ProtocolError:
            return
        now = time.monotonic()
        with self.lock:
            if now - self.last_state > SILENCE_S:
                self.epoch += 1
            self.last_state = now
            self.states.append((now, self.epoch, st))

    def _on_cmd(self, sample: Any) -> None:
        try:
            cmd = protocol.Command.decode(sample.payload.to_bytes())
        except protocol.ProtocolError:
            return
        with self.lock:
            if time.monotonic() - self.last_state > SILENCE_S:
                self.epoch += 1
                self.last_state = time.monotonic()
            self.cmds.setdefault(cmd.env, deque(maxlen=200)).append((self.epoch, cmd.stamp))

    def judge(self, settle: float = SETTLE_S) -> None:
        """Judge every state older than ``settle``; call it now and then."""
        cutoff = time.monotonic() - settle
        with self.lock:
            while self.states and self.states[0][0] <= cutoff:
                _, epoch, st = self.states.popleft()
                if abs(st.velocity[0]) < 1e-9 and abs(st.velocity[1]) < 1e-9:
                    continue
                before = [s for e, s in self.cmds.get(st.env, ()) if e == epoch and s <= st.stamp]
                if not before:
                    self.unknown += 1
                    continue
                self.judged += 1
                self.max_gap_s = max(self.max_gap_s, st.stamp - max(before))

    def close(self) -> None:
        self.judge(0.0)
        for s in self.subs:
            s.undeclare()


@dataclass
class Acked:
    """Every (env, correction id) -> kind that a say reported applied, from the corrections thread."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    pairs: dict[tuple[int, str], str] = field(default_factory=dict)
    said: int = 0
    failed: int = 0
    failures: list[str] = field(default_factory=list)

    def snapshot(self) -> dict[tuple[int, str], str]:
        with self.lock:
            return dict(self.pairs)


def say_stream(client: Client, acked: Acked, stop: threading.Event, timeout: float = 15.0) -> None:
    """Say one text after another until ``stop``; record what was acked applied, and the failures."""
    i = 0
    while not stop.is_set():
        text = TEXTS[i % len(TEXTS)]
        i += 1
        try:
            res = client.say(text, timeout=timeout)
            ok = [(a.env, a.cid or res.id, a.kind or "") for a in res.acks if a.ok]
            why = "; ".join(sorted({a.error or "" for a in res.acks if not a.ok}))[:300]
        except (StackError, QueryFailed, protocol.ProtocolError) as e:
            ok, why = [], str(e)[:300]
        with acked.lock:
            acked.said += 1
            acked.pairs.update({(e, cid): kind for e, cid, kind in ok})
            if why:
                acked.failed += 1
                if len(acked.failures) < 10:
                    acked.failures.append(why)
        stop.wait(0.3 if ok else 0.5)


def recovered(client: Client, name: str, n_envs: int) -> bool:
    """The killed service is live again and every env answers a status query."""
    try:
        if not alive(client.s, name, timeout=1.0):
            return False
        return len(client.statuses(timeout=2.0)) == n_envs
    except (StackError, QueryFailed, protocol.ProtocolError):
        return False


def lost_pairs(client: Client, acked: dict[tuple[int, str], str]) -> list[dict[str, Any]]:
    """Acked pairs the envs' statuses no longer list in an allowed state."""
    by_env = {st.env: st for st in client.statuses(timeout=5.0)}
    out = []
    for (env, cid), kind in sorted(acked.items()):
        st = by_env.get(env)
        info = st.correction(cid) if st is not None else None
        state = info.state if info is not None else None
        if state not in ALLOWED.get(kind, ALLOWED[Kind.GOAL]):
            out.append({"env": env, "id": cid, "kind": kind, "state": state})
    return out


def run_chaos(
    envs: int,
    kills: int,
    seed: int,
    workdir: Path,
    interval: float = 6.0,
    services: tuple[str, ...] = tuple(DEFAULT_SERVICES.split(",")),
    restart_delay: float = 0.5,
    recovery_timeout: float = 60.0,
    checkpoint: str | None = None,
    log: Any = None,
) -> dict[str, Any]:
    """The chaos run; returns the figures described in the module docstring."""
    rng = random.Random(seed)
    restart = RestartConfig(
        delay_s=restart_delay, max_delay_s=max(restart_delay, 2.0), max_restarts=max(5, kills), window_s=60.0
    )
    env = {"LC_INFERENCE_CHECKPOINT": checkpoint} if checkpoint else {}
    say = print if log is None else log
    with LocalStack(workdir, envs=envs, env=env, restart=restart, state_dir=workdir / "control-state") as stack:
        stack.up(timeout=180)
        watcher = Client(open_session(ZenohConfig(connect=stack.endpoint)))
        sayer = Client(open_session(ZenohConfig(connect=stack.endpoint)))
        try:
            watcher.wait_observed(envs, 90)
            for e in range(envs):  # a task goal each, so the robots move
                watcher.set_goal(e, (rng.uniform(0.05, 0.45), rng.uniform(0.05, 0.45)))
            monitor = MotionMonitor(watcher.s)
            acked, stop = Acked(), threading.Event()
            talker = threading.Thread(target=say_stream, args=(sayer, acked, stop), daemon=True)
            talker.start()
            recovery, by_service, lost, kill_log = [], {s: 0 for s in services}, {}, []
            for k in range(kills):
                deadline = time.monotonic() + interval
                while time.monotonic() < deadline:
                    monitor.judge()
                    time.sleep(0.2)
                if stack.crash_loop:
                    raise RuntimeError(f"crash loop: {stack.crash_loop}")
                name = rng.choice(services)
                t0 = time.monotonic()
                stack.kill(name)
                by_service[name] += 1
                while not recovered(watcher, name, envs):
                    monitor.judge()
                    if time.monotonic() - t0 > recovery_timeout or stack.crash_loop:
                        raise RuntimeError(
                            f"no recovery {recovery_timeout:.0f} s after killing {name} {stack.crash_loop}\n"
                            + stack.log_tail(name)
                        )
                    time.sleep(0.1)
                took = time.monotonic() - t0
                recovery.append(round(took, 2))
                for row in lost_pairs(watcher, acked.snapshot()):
                    lost.setdefault((row["env"], row["id"]), row)
                kill_log.append({"service": name, "recovery_s": round(took, 2)})
                say(f"bench chaos: kill {k + 1}/{kills}: {name}, back in {took:.1f} s; {len(lost)} lost so far")
            stop.set()
            talker.join(30)
            for row in lost_pairs(watcher, acked.snapshot()):
                lost.setdefault((row["env"], row["id"]), row)
            monitor.close()
        finally:
            watcher.s.close()
            sayer.s.close()
    pairs = acked.snapshot()
    return {
        "envs": envs,
        "seed": seed,
        "interval_s": interval,
        "services": list(services),
        "restart": {"delay_s": restart.delay_s, "max_delay_s": restart.max_delay_s},
        "kills": kills,
        "kills_by_service": by_service,
        "corrections_said": acked.said,
        "corrections_acked": len(pairs),
        "corrections_lost": len(lost),
        "lost": list(lost.values())[:20],
        "says_failed": acked.failed,
        "say_failures": acked.failures,
        "max_recovery_s": max(recovery, default=0.0),
        "recovery_s": recovery,
        "max_unbraked_without_cmd_s": round(monitor.max_gap_s, 3),
        "moving_states_judged": monitor.judged,
        "moving_states_without_a_command_heard": monitor.unknown,
        "kill_log": kill_log,
    }


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    services = tuple(s.strip() for s in a.services.split(",") if s.strip())
    bad = [s for s in services if s not in KILLABLE]
    if not services or bad:
        print(f"langcost bench chaos: --services: {bad or 'none'}; choose from {', '.join(KILLABLE)}", file=sys.stderr)
        return 2
    if a.envs < 1 or a.kills < 1 or a.interval < 0:
        print("langcost bench chaos: --envs and --kills must be >= 1, --interval >= 0", file=sys.stderr)
        return 2

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    def body(workdir: Path) -> dict[str, Any]:
        return run_chaos(
            a.envs,
            a.kills,
            a.seed,
            workdir,
            a.interval,
            services,
            a.restart_delay,
            a.recovery_timeout,
            a.checkpoint,
            log,
        )

    return run_stack_bench("chaos", a.workdir, a.json_out, body, lambda out: out["corrections_lost"] == 0)


if __name__ == "__main__":
    sys.exit(main())
