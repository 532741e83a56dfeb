"""``langcost up``: the compose.yaml services as local processes, with prefixed logs (honcho).

Reads compose.yaml (the file docker compose runs), rewrites every endpoint to
tcp/127.0.0.1:PORT, and starts each service behind a gate that waits for its
``depends_on`` services' liveliness tokens (lc/alive/<service>/*), so
dependents start only once what they need is live. Ctrl-C or SIGTERM stops
them all. A service that dies is started again as its compose ``restart:``
policy says (on-failure: after a non-zero exit or a signal), after a back-off
(LC_RESTART_DELAY_S, doubling up to LC_RESTART_MAX_DELAY_S), while the others
keep running; one that dies more than LC_RESTART_MAX_RESTARTS times within
LC_RESTART_WINDOW_S is a crash loop: the stack is stopped and ``up`` exits
non-zero naming it, as it does for a service without a restart policy.
Control keeps its corrections in --state-dir (default: a temporary directory
for this run), so a restarted control comes back with them. --shards K runs
K sim + perception + control triples (sim-0 ... control-K-1), each over a
range of the envs, beside one router, one inference and one viewer.
--secure DIR runs it over mutual TLS (tls/127.0.0.1:PORT only): DIR gets a CA
and a certificate per service and role where it has none (reused after), every
service connects with its own, and the router lets each use only its own keys
(docs/stack.md#trust); `lc-client --secure DIR [--role viewer]` talks to it.

Examples::

    langcost up                          # 4 envs of the 2-D world on tcp/127.0.0.1:7447
    langcost up --envs 16 --world franka
    langcost up --envs 256 --shards 4             # 4 shards of 64 envs, one inference for all
    langcost up --port 7450 -f compose.yaml
    langcost up --secure ~/.langcost/trust      # then: lc-client --secure ~/.langcost/trust say "go slower"
    langcost up --viewer-port 8701                # the web page of every env on http://127.0.0.1:8701/
    langcost up --envs 16 --demo "go to the left of the bleach" --demo-then "go slower"
"""

from __future__ import annotations

import argparse
import datetime
import multiprocessing
import os
import queue
import shlex
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from honcho.manager import KILL_WAIT, Manager

from langcost.config.stack import DEFAULT_PORT, WORLDS, RestartConfig, env_var, load
from langcost.stack.compose import (
    SERVICE_PROCESS_ENV,
    SHARDED,
    load_compose,
    local_argv,
    local_endpoint,
    localize,
    shard_env,
    shard_name,
    shard_ranges,
)
from langcost.stack.gate import gate_argv
from langcost.stack.restart import RestartPolicy, RestartTracker
from langcost.stack.secure import TrustError, ensure
from langcost.worlds import perception_arm

REPO_COMPOSE = Path(__file__).resolve().parents[1] / "compose.yaml"


class StackManager(Manager):
    """honcho's Manager with compose's restart policies; remembers which process stopped the stack and why."""

    def __init__(self, *a: Any, restart: RestartConfig | None = None, **kw: Any) -> None:
        super().__init__(*a, **kw)
        self.first_stop: tuple[str, int] | None = None
        self.requested = False
        self.policies: dict[str, RestartPolicy] = {}
        self.tracker = RestartTracker(restart or RestartConfig())
        self.pending: dict[str, float] = {}  # name -> monotonic time it is started again
        self.crash_loop = ""

    def add_service(self, name: str, cmd: str, env: dict[str, str], policy: RestartPolicy) -> None:
        self.add_process(name, cmd, env=env)
        self.policies[name] = policy

    def terminate(self) -> None:
        self.pending.clear()  # a stop asked for (or a service gone for good) cancels waiting restarts
        super().terminate()

    def _on_stop(self, name: str, rc: int) -> None:
        """A restart after the back-off when the policy wants one, else remember who stopped the stack."""
        if self.requested or self._terminating:
            return
        d = self.tracker.on_exit(name, self.policies.get(name, RestartPolicy()), rc)
        if d.restart:
            self.pending[name] = time.monotonic() + d.delay_s
            self._system_print(f"{name} died (rc={rc}); restart {d.count} in {d.delay_s:.1f} s\n")
            return
        self.crash_loop = d.crash_loop
        if self.first_stop is None:
            self.first_stop = (name, rc)

    def _restart_due(self) -> None:
        now = time.monotonic()
        for name in [n for n, t in self.pending.items() if t <= now]:
            del self.pending[name]
            p = self._processes[name]
            p.pop("returncode", None)  # the old pid stays until the new one reports, so a stop still finds it
            p["process"] = multiprocessing.Process(name=name, target=p["obj"].run, args=(self.events, True))
            p["process"].start()

    def _stopped_for_good(self) -> bool:
        return any(p.get("returncode") is not None and n not in self.pending for n, p in self._processes.items())

    def loop(self) -> None:  # honcho's loop, plus the bookkeeping above
        def _terminate(signum: int, _frame: Any) -> None:
            self._system_print(f"{signal.Signals(signum).name} received, stopping every service\n")
            self.requested = True
            self.terminate()

        signal.signal(signal.SIGTERM, _terminate)
        signal.signal(signal.SIGINT, _terminate)
        self._start()
        exit_now, exit_start = False, None
        while True:
            try:
                msg = self.events.get(timeout=0.1)
            except queue.Empty:
                if exit_now:
                    break
            else:
                if msg.type == "line":
                    self._printer.write(msg)
                elif msg.type == "start":
                    self._processes[msg.name]["pid"] = msg.data["pid"]
                    self._system_print(f"{msg.name} started (pid={msg.data['pid']})\n")
                    if self._terminating:  # restarted while the stack was being stopped
                        self._procmgr.terminate(msg.data["pid"])
                elif msg.type == "stop":
                    rc = msg.data["returncode"]
                    self._processes[msg.name]["returncode"] = rc
                    self._system_print(f"{msg.name} stopped (rc={rc})\n")
                    self._on_stop(msg.name, rc)
            self._restart_due()
            if self._all_started() and self._all_stopped() and not self.pending:
                exit_now = True
            if exit_start is None and self._all_started() and self._stopped_for_good():
                exit_start = self._clock.now()
                self.terminate()
            if exit_start is not None and self._clock.now() - exit_start > datetime.timedelta(seconds=KILL_WAIT):
                self.kill()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="langcost up", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("-f", "--file", default=None, help="compose file (default ./compose.yaml, else the repository's)")
    p.add_argument("--envs", type=int, default=None, help="environments in the simulator (LC_SIM_ENVS)")
    p.add_argument(
        "--shards",
        type=int,
        default=1,
        help="split the envs over this many sim + perception + control triples (sim-0, control-0, ...), "
        "with one router, one inference and one viewer for all (default 1)",
    )
    p.add_argument("--world", choices=list(WORLDS), default=None, help="2d or franka (LC_SIM_WORLD)")
    p.add_argument("--seed", type=int, default=None, help="scene seed of env 0 (LC_SIM_SEED)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"router port on 127.0.0.1 (default {DEFAULT_PORT})")
    p.add_argument("--only", default=None, help="comma-separated subset of services to run")
    p.add_argument("--gate-timeout", type=float, default=180.0, help="seconds a service waits for its dependencies")
    p.add_argument(
        "--viewer-port", type=int, default=None, help="the web viewer's port on 127.0.0.1 (LC_VIEWER_PORT, 8700)"
    )
    p.add_argument(
        "--state-dir",
        default=None,
        help="where control keeps corrections and task goals across its restarts (LC_CONTROL_STATE_DIR; "
        "default: a temporary directory removed when up exits; give one to keep them across runs of up)",
    )
    p.add_argument(
        "--demo",
        default=None,
        metavar="TEXT",
        help="once every service is live, broadcast this correction, watch the robots, then stop the stack",
    )
    p.add_argument(
        "--demo-then", default=None, metavar="TEXT", help="with --demo: a second correction (e.g. 'go slower')"
    )
    p.add_argument("--demo-watch", type=float, default=30.0, help="with --demo: seconds to watch")
    p.add_argument(
        "--viewer-role",
        choices=("operator", "viewer"),
        default="operator",
        help="operator: the web page can say, set goals, clear and reset; viewer: a read-only page with no Send "
        "(LC_VIEWER_READ_ONLY), and with --secure it connects on the read-only web-viewer certificate",
    )
    p.add_argument(
        "--secure",
        metavar="DIR",
        default=None,
        help="mutual TLS with the certificates of DIR (created there where absent) and the router's access "
        "control per service and role; clients connect with `lc-client --secure DIR [--role viewer]`",
    )
    return p


def compose_path(arg: str | None) -> Path:
    if arg:
        return Path(arg)
    here = Path("compose.yaml")
    return here if here.exists() else REPO_COMPOSE


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    path = compose_path(a.file)
    try:
        specs = load_compose(path)
    except (OSError, ValueError) as e:
        print(f"langcost up: {e}", file=sys.stderr)
        return 2
    if a.only:
        keep = {s.strip() for s in a.only.split(",") if s.strip()}
        unknown = keep - {s.name for s in specs}
        if unknown:
            print(f"langcost up: --only names unknown services {sorted(unknown)}", file=sys.stderr)
            return 2
        specs = [s for s in specs if s.name in keep]
    sim_over = {env_var("sim", "envs"): a.envs, env_var("sim", "world"): a.world, env_var("sim", "seed"): a.seed}
    sim_over = {k: str(v) for k, v in sim_over.items() if v is not None}
    try:
        trust = ensure(a.secure) if a.secure else None
    except TrustError as e:
        print(f"langcost up: --secure: {e}", file=sys.stderr)
        return 2
    endpoint = local_endpoint(a.port, trust is not None)
    names = {s.name for s in specs}
    try:
        m = StackManager(restart=load(RestartConfig, "restart"))
    except ValueError as e:
        print(f"langcost up: {e}", file=sys.stderr)
        return 2
    state_dir = a.state_dir or os.environ.get(env_var("control", "state_dir"), "")
    state_tmp = None if state_dir else tempfile.TemporaryDirectory(prefix="langcost-state-")
    state_dir = state_dir or state_tmp.name  # type: ignore[union-attr]
    n_envs = a.envs or int(next((s.environment.get("LC_SIM_ENVS", "4") for s in specs if s.name == "sim"), "4"))
    try:
        ranges = shard_ranges(n_envs, a.shards)
    except ValueError as e:
        print(f"langcost up: --shards: {e}", file=sys.stderr)
        return 2
    plan = [(spec, k) for spec in specs for k in (range(len(ranges)) if spec.name in SHARDED else [None])]
    for s, shard in plan:
        env = dict(os.environ)
        over = sim_over if s.name == "sim" else None
        if s.name == "perception" and a.world is not None:  # in the Franka world, the Panda's whole arm off objects
            over = {env_var("perception", "arm"): perception_arm(a.world)}
        if s.name == "inference" and a.world is not None:  # the model shipped for that world's camera
            over = {env_var("inference", "world"): a.world}
        if s.name == "viewer":
            over = {env_var("viewer", "port"): str(a.viewer_port)} if a.viewer_port is not None else {}
            if a.viewer_role == "viewer":
                over[env_var("viewer", "read_only")] = "1"
                if trust is not None:  # the router, not only the page, keeps it from saying
                    over |= trust.credentials("web-viewer").env()
        if s.name == "control":  # compose's path is the container's volume; here a local directory
            shard_dir = state_dir if len(ranges) == 1 else os.path.join(state_dir, f"shard-{shard}")  # one store each
            over = {env_var("control", "state_dir"): shard_dir}
        if shard is not None and len(ranges) > 1:
            over = {**(over or {}), **shard_env(s.name, shard, *ranges[shard])}
        env.update(localize(s, a.port, over, trust))
        for k, v in SERVICE_PROCESS_ENV.items():
            env.setdefault(k, v)
        env.setdefault("PYTHONUNBUFFERED", "1")
        env.setdefault("TQDM_DISABLE", "1")
        deps = [d for d in s.depends_on if d in names]
        cmd = gate_argv(deps, endpoint, a.gate_timeout, local_argv(s.command))
        name = s.name if shard is None else shard_name(s.name, shard, len(ranges))
        m.add_service(name, "exec " + shlex.join(cmd), env, s.restart)
    if a.demo:
        demo = [
            sys.executable,
            "-m",
            "langcost.checks.demo",
            "--text",
            a.demo,
            "--connect",
            endpoint,
            "--watch",
            str(a.demo_watch),
        ]
        demo += ["--then", a.demo_then] if a.demo_then else []
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "TQDM_DISABLE": "1"}
        env |= trust.credentials("operator").env() if trust is not None else {}
        m.add_process("demo", "exec " + shlex.join(gate_argv(sorted(names), endpoint, a.gate_timeout, demo)), env=env)
    print(f"langcost up: {', '.join(s.name for s in specs)} from {path} on {endpoint}", file=sys.stderr)
    if trust is not None:
        print(
            f"langcost up: mutual TLS with the certificates of {trust.path}; "
            f"connect with `lc-client --secure {trust.path} [--role viewer]`",
            file=sys.stderr,
        )
    if "viewer" in names:
        vport = a.viewer_port or next(s for s in specs if s.name == "viewer").environment.get("LC_VIEWER_PORT", "8700")
        print(f"langcost up: the viewer will serve http://127.0.0.1:{vport}/", file=sys.stderr)
    try:
        m.loop()
    finally:
        if state_tmp is not None:
            state_tmp.cleanup()
    if m.first_stop is not None:
        name, rc = m.first_stop
        if name == "demo":  # the demo ending is the planned stop
            return int(rc or 0)
        if m.crash_loop:
            print(f"langcost up: {m.crash_loop}; stopped the stack", file=sys.stderr)
        else:
            print(f"langcost up: {name} died (exit code {rc}); stopped the other services", file=sys.stderr)
        return rc if isinstance(rc, int) and rc > 0 else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
