"""LocalStack: the compose.yaml services as plain subprocesses, for the tests and the benchmarks.

It reads compose.yaml as ``langcost up`` does (``stack/compose.py``: services, start order, loopback endpoints,
shards), starts each service once its dependencies' liveliness tokens are up, and restarts one that dies as
compose's ``restart:`` says (``stack/restart.py``). ``langcost up`` starts the same services behind the gate
(``stack/gate.py``) under honcho.
"""

from __future__ import annotations

import contextlib
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from langcost.config.stack import RestartConfig, ZenohConfig, env_var
from langcost.stack import protocol
from langcost.stack.compose import (
    LOCAL_HOST,
    SERVICE_PROCESS_ENV,
    SHARDED,
    free_port,
    local_endpoint,
    shard_env,
    shard_name,
    shard_ranges,
    trust_env,
)
from langcost.stack.restart import RestartPolicy, RestartTracker
from langcost.stack.secure import ensure
from langcost.worlds import perception_arm


@dataclass
class Proc:
    name: str
    argv: list[str]
    env: dict[str, str]
    log_path: Path
    popen: subprocess.Popen | None = None


@dataclass
class RestartEvent:
    """One supervised restart: which service, how it had exited, when it was started again (monotonic)."""

    name: str
    returncode: int | None
    count: int
    died: float
    started: float = 0.0


class LocalStack:
    """The five services as subprocesses on a loopback port, logs in ``workdir``; always stopped on exit.

    ``restart`` (True, or a RestartConfig) supervises them as ``langcost up`` does: a service that exits
    non-zero or is killed is started again after the back-off, and a crash loop stops the stack
    (``crash_loop`` says why; ``check_running`` raises it). ``state_dir`` is control's store
    (``LC_CONTROL_STATE_DIR``), so a restarted control comes back with its corrections.
    ``shards`` splits the envs over that many sim + perception + control triples (``sim-0`` .. ``sim-K``),
    beside one router and one inference that serves them all. ``secure`` (a directory, created by
    ``langcost.stack.secure.ensure`` where absent) runs it over mutual TLS with the router's access control:
    each service connects with its own certificate, and ``session()`` with the operator's.
    """

    SERVICES = protocol.SERVICES

    def __init__(
        self,
        workdir: str | Path,
        envs: int = 3,
        port: int | None = None,
        world: str = "2d",
        env: dict[str, str] | None = None,
        service_env: dict[str, dict[str, str]] | None = None,
        restart: bool | RestartConfig = False,
        state_dir: str | Path | None = None,
        shards: int = 1,
        secure: str | Path | None = None,
    ) -> None:
        self.trust = None if secure is None else ensure(secure)
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.port = port or free_port()
        self.n_envs = envs
        self.shards = shard_ranges(envs, shards)
        self.world = world
        self.extra_env = env or {}
        self.service_env = service_env or {}
        self.state_dir = None if state_dir is None else Path(state_dir)
        self.procs: dict[str, Proc] = {}
        self._session: Any = None
        self._starts: dict[str, int] = {}
        self._lock = threading.RLock()
        self._stopping: set[str] = set()  # asked to stop: not restarted
        self.restart_cfg = restart if isinstance(restart, RestartConfig) else RestartConfig() if restart else None
        self.restarts: list[RestartEvent] = []
        self.crash_loop = ""
        self._supervisor: threading.Thread | None = None
        self._halt = threading.Event()

    @property
    def endpoint(self) -> str:
        return local_endpoint(self.port, self.trust is not None)

    def zenoh_config(self, role: str = "operator") -> ZenohConfig:
        """How a client joins this stack: plain loopback, or (secure) over TLS with ``role``'s certificate."""
        zc = ZenohConfig(connect=self.endpoint)
        return zc if self.trust is None else self.trust.client_config(zc, role)

    def names(self, services: tuple[str, ...] = protocol.SERVICES) -> list[str]:
        """Process names of ``services``: one per shard for sim, perception and control."""
        k = len(self.shards)
        return [
            shard_name(s, i, k) if s in SHARDED else s for s in services for i in (range(k) if s in SHARDED else [0])
        ]

    @staticmethod
    def _service(name: str) -> tuple[str, int]:
        """``control-2`` -> ("control", 2)."""
        base, _, shard = name.partition("-")
        return base, int(shard) if shard.isdigit() else 0

    def _env(self, proc_name: str) -> dict[str, str]:
        name, shard = self._service(proc_name)
        env = {**SERVICE_PROCESS_ENV, **{k: v for k, v in os.environ.items() if not k.startswith("LC_")}}
        env.update(
            {
                "LC_ZENOH_CONNECT": self.endpoint,
                "PYTHONUNBUFFERED": "1",
                "OMP_NUM_THREADS": "1",
                "TOKENIZERS_PARALLELISM": "false",
                "TQDM_DISABLE": "1",
            }
        )
        if name == "router":
            env["LC_ZENOH_LISTEN"] = self.endpoint
        if self.trust is not None:
            env.update(trust_env(self.trust, name))
        if name == "sim":
            env.update({"LC_SIM_ENVS": str(self.n_envs), "LC_SIM_WORLD": self.world})
        if name == "perception":
            env[env_var("perception", "arm")] = perception_arm(self.world)
        if name == "inference":  # the model shipped for the sim's camera
            env["LC_INFERENCE_WORLD"] = self.world
        if name == "control":
            env["LC_CONTROL_ENVS"] = f"0-{self.n_envs - 1}"
            env["LC_PLANNER_FUSED"] = "1"  # as compose.yaml runs it
            if self.state_dir is not None:  # one store per control shard
                shard_dir = self.state_dir if len(self.shards) == 1 else self.state_dir / f"shard-{shard}"
                env[env_var("control", "state_dir")] = str(shard_dir)
        if name in SHARDED and len(self.shards) > 1:
            env.update(shard_env(name, shard, *self.shards[shard]))
        env.update(self.extra_env)
        env.update(self.service_env.get(name, {}))
        env.update(self.service_env.get(proc_name, {}) if proc_name != name else {})
        return env

    def start(self, name: str, *args: str) -> Proc:
        """Start (or restart) one service; its log goes to workdir/NAME.log (appended)."""
        with self._lock:
            return self._start(name, *args)

    def _start(self, name: str, *args: str) -> Proc:
        if name in self.procs and self.running(name):
            raise RuntimeError(f"{name} is already running")
        self._stopping.discard(name)
        self._starts[name] = self._starts.get(name, 0) + 1
        argv = [sys.executable, "-m", f"services.{self._service(name)[0]}", *args]
        proc = Proc(name, argv, self._env(name), self.workdir / f"{name}.log")
        with open(proc.log_path, "ab") as log:
            log.write(f"---- start {self._starts[name]}: {shlex.join(argv)}\n".encode())
            log.flush()
            proc.popen = subprocess.Popen(
                argv,
                env=proc.env,
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
            )
        self.procs[name] = proc
        if self.restart_cfg is not None and self._supervisor is None:
            self._supervisor = threading.Thread(target=self._supervise, name="localstack-supervisor", daemon=True)
            self._supervisor.start()
        return proc

    def _supervise(self) -> None:
        """Restart services that died, as their compose policy (on-failure) and the back-off say."""
        assert self.restart_cfg is not None
        tracker = RestartTracker(self.restart_cfg)
        policy = RestartPolicy("on-failure")
        due: dict[str, tuple[float, RestartEvent]] = {}
        while not self._halt.wait(0.05):
            with self._lock:
                for name, p in self.procs.items():
                    rc = p.popen.poll() if p.popen is not None else None
                    if rc is None or name in self._stopping or name in due:
                        continue
                    d = tracker.on_exit(name, policy, rc)
                    if d.crash_loop:
                        self.crash_loop = d.crash_loop
                    if not d.restart:
                        self._stopping.add(name)
                        continue
                    now = time.monotonic()
                    due[name] = (now + d.delay_s, RestartEvent(name, rc, d.count, now))
                    with open(p.log_path, "ab") as log:
                        log.write(f"---- died (rc={rc}); restart {d.count} in {d.delay_s:.1f} s\n".encode())
                if self.crash_loop:
                    break
                for name, (t, ev) in list(due.items()):
                    if time.monotonic() >= t:
                        del due[name]
                        if name not in self._stopping:
                            try:
                                self._start(name, *self.procs[name].argv[3:])  # with the flags it had
                            except OSError as e:  # the interpreter or the log cannot be opened: nothing to retry
                                self.crash_loop = f"{name} could not be started again: {e}"
                                break
                            ev.started = time.monotonic()
                            self.restarts.append(ev)
        if self.crash_loop:
            for name in list(self.procs):
                self.stop(name)

    def start_viewer(self, port: int | None = None, timeout: float = 60.0, **env: str) -> str:
        """The web viewer, which ``up()`` leaves out (the tests that want it ask); its URL once it serves.

        ``env`` sets more of its variables (``LC_VIEWER_READ_ONLY="1"``)."""
        self.viewer_port = port or free_port()
        self.service_env["viewer"] = {**self.service_env.get("viewer", {}), **env}
        self.service_env["viewer"][env_var("viewer", "port")] = str(self.viewer_port)
        self.start("viewer")
        self.wait_alive(["viewer"], timeout)
        return f"http://{LOCAL_HOST}:{self.viewer_port}/"

    def running(self, name: str) -> bool:
        p = self.procs.get(name)
        return p is not None and p.popen is not None and p.popen.poll() is None

    def pid(self, name: str) -> int:
        p = self.procs[name].popen
        assert p is not None
        return p.pid

    def session(self) -> Any:
        if self._session is None:
            from langcost.stack.session import open_session

            self._session = open_session(self.zenoh_config())
        return self._session

    def wait_alive(self, names: list[str] | tuple[str, ...], timeout: float = 90.0) -> None:
        """Block until every named service shows its liveliness token; RuntimeError with its log if one died."""
        from langcost.stack.session import alive

        deadline = time.monotonic() + timeout
        waiting = list(names)
        if "router" in waiting:
            while True:
                try:
                    self.session()
                    break
                except ConnectionError:
                    self._check_died(["router"])
                    if time.monotonic() > deadline:
                        raise TimeoutError(f"router not up within {timeout:.0f} s\n{self.log_tail('router')}") from None
                    time.sleep(0.2)
        while waiting:
            self._check_died(waiting)
            tokens = set(alive(self.session(), None, timeout=1.0))
            live = {e for e, _ in tokens}
            waiting = [n for n in waiting if not self._is_live(n, tokens, live)]
            if not waiting:
                return
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"not live within {timeout:.0f} s: {waiting}\n" + "\n".join(self.log_tail(n) for n in waiting)
                )
            time.sleep(0.2)

    def _is_live(self, name: str, tokens: set[tuple[str, str]], entities: set[str]) -> bool:
        """A shard's process by its own token (``sim``/``2``), any other by its entity's."""
        base, shard = self._service(name)
        if base in SHARDED and len(self.shards) > 1:
            return (base, str(shard)) in tokens
        return name in entities

    def check_running(self, names: list[str] | tuple[str, ...] | None = None) -> None:
        """RuntimeError with the log tail if a started service has exited."""
        self._check_died(list(names) if names is not None else list(self.procs))

    def _check_died(self, names: list[str]) -> None:
        if self.crash_loop:
            raise RuntimeError(f"crash loop: {self.crash_loop}")
        for n in names:
            if self._supervisor is not None and n not in self._stopping:
                continue  # the supervisor starts it again
            p = self.procs.get(n)
            if p is not None and p.popen is not None and p.popen.poll() is not None:
                raise RuntimeError(f"{n} exited with {p.popen.returncode}\n{self.log_tail(n)}")

    def up(self, services: tuple[str, ...] = protocol.SERVICES, timeout: float = 120.0) -> LocalStack:
        """Router first, then the rest at once (each service copes with the others' absence)."""
        names = self.names(services)
        if "router" in names:
            self.start("router")
            self.wait_alive(["router"], timeout)
        for n in names:
            if n != "router":
                self.start(n)
        self.wait_alive([n for n in names if n != "router"], timeout)
        return self

    def signal(self, name: str, sig: int) -> None:
        if self.running(name):
            os.killpg(self.pid(name), sig)

    def kill(self, name: str) -> None:
        """SIGKILL, as a crash would."""
        self.signal(name, signal.SIGKILL)
        p = self.procs[name].popen
        if p is not None:
            p.wait(10)

    def stop(self, name: str, timeout: float = 10.0) -> int | None:
        """SIGTERM and wait; SIGKILL if it does not stop in time. Returns the exit code. Never restarted."""
        with self._lock:
            self._stopping.add(name)
        p = self.procs.get(name)
        if p is None or p.popen is None:
            return None
        if p.popen.poll() is None:
            self.signal(name, signal.SIGTERM)
            try:
                p.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.signal(name, signal.SIGKILL)
                p.popen.wait(5)
        return p.popen.returncode

    def stop_all(self) -> dict[str, int | None]:
        self._halt.set()
        if self._supervisor is not None and self._supervisor is not threading.current_thread():
            self._supervisor.join(15)
        if self._session is not None:
            with contextlib.suppress(Exception):
                self._session.close()
            self._session = None
        codes = {}
        for n in reversed(list(self.procs)):
            if n != "router":
                codes[n] = self.stop(n)
        if "router" in self.procs:
            codes["router"] = self.stop("router")
        return codes

    def log_tail(self, name: str, lines: int = 30) -> str:
        p = self.procs.get(name)
        if p is None or not p.log_path.exists():
            return f"[{name}: no log]"
        tail = p.log_path.read_text(errors="replace").splitlines()[-lines:]
        return f"---- {name} log tail ----\n" + "\n".join(tail)

    def log(self, name: str) -> str:
        p = self.procs.get(name)
        return p.log_path.read_text(errors="replace") if p is not None and p.log_path.exists() else ""

    def __enter__(self) -> LocalStack:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop_all()
