"""compose.yaml as local processes: its services, their start order, their endpoints on loopback, the shards.

``langcost up`` and :class:`~langcost.stack.launch.LocalStack` read the same compose.yaml docker compose uses and
rewrite its endpoints to loopback on the chosen port; a sharded stack runs one sim, perception and control per
range of envs.
"""

from __future__ import annotations

import os
import shlex
import socket
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from langcost.config.stack import env_var
from langcost.stack.acl import principal_of
from langcost.stack.restart import RestartPolicy
from langcost.stack.secure import TrustDir

LOCAL_HOST = "127.0.0.1"
# what every service process gets unless its environment says otherwise: glibc gives each thread that allocates
# a malloc arena of its own, and a service whose zenoh callbacks, planner and encoder threads allocate in turn
# keeps growing by the arenas' fragments; two arenas keep a long-running service's memory flat
SERVICE_PROCESS_ENV = {"MALLOC_ARENA_MAX": "2"}


@dataclass
class ServiceSpec:
    """One compose service as a local process."""

    name: str
    command: list[str]
    environment: dict[str, str] = field(default_factory=dict)
    depends_on: list[str] = field(default_factory=list)
    restart: RestartPolicy = field(default_factory=RestartPolicy)  # compose's ``restart:`` (default "no")


def load_compose(path: str | Path) -> list[ServiceSpec]:
    """compose.yaml -> service specs in start order (dependencies first); ValueError naming the problem."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML: {e}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("services"), dict):
        raise ValueError(f"{path}: expected a top-level 'services:' mapping")
    specs = {}
    for name, svc in doc["services"].items():
        if not isinstance(svc, dict):
            raise ValueError(f"{path}: services.{name} must be a mapping")
        cmd = svc.get("command")
        if isinstance(cmd, str):
            cmd = shlex.split(cmd)
        if not isinstance(cmd, list) or not cmd or not all(isinstance(c, (str, int, float)) for c in cmd):
            raise ValueError(f"{path}: services.{name}.command must be a non-empty list or string")
        env = svc.get("environment") or {}
        if isinstance(env, list):
            env = dict(e.split("=", 1) if "=" in e else (e, os.environ.get(e, "")) for e in env)
        if not isinstance(env, dict):
            raise ValueError(f"{path}: services.{name}.environment must be a mapping or a list of K=V")
        deps = svc.get("depends_on") or []
        deps = list(deps) if isinstance(deps, (list, dict)) else None
        if deps is None:
            raise ValueError(f"{path}: services.{name}.depends_on must be a list or a mapping")
        try:
            restart = RestartPolicy.parse(svc.get("restart"))
        except ValueError as e:
            raise ValueError(f"{path}: services.{name}.{e}") from None
        specs[name] = ServiceSpec(
            str(name),
            [str(c) for c in cmd],
            {str(k): "" if v is None else str(v) for k, v in env.items()},
            [str(d) for d in deps],
            restart,
        )
    for s in specs.values():
        for d in s.depends_on:
            if d not in specs:
                raise ValueError(f"{path}: services.{s.name}.depends_on names {d!r}, which is not a service")
    return start_order(list(specs.values()))


def start_order(specs: list[ServiceSpec]) -> list[ServiceSpec]:
    by_name = {s.name: s for s in specs}
    out: list[ServiceSpec] = []
    state: dict[str, int] = {}

    def visit(n: str, trail: list[str]) -> None:
        if state.get(n) == 2:
            return
        if state.get(n) == 1:
            raise ValueError(f"depends_on cycle: {' -> '.join(trail + [n])}")
        state[n] = 1
        for d in by_name[n].depends_on:
            visit(d, trail + [n])
        state[n] = 2
        out.append(by_name[n])

    for s in specs:
        visit(s.name, [])
    return out


def local_argv(command: list[str]) -> list[str]:
    """Compose's ``langcost ...`` / ``lc-client ...`` -> this interpreter's module invocation."""
    head, rest = command[0], command[1:]
    if head == "langcost":
        return [sys.executable, "-m", "langcost.cli", *rest]
    if head == "lc-client":
        return [sys.executable, "-m", "services.client", *rest]
    return list(command)


def local_endpoint(port: int, secure: bool = False) -> str:
    return f"{'tls' if secure else 'tcp'}/{LOCAL_HOST}:{port}"


def trust_env(trust: TrustDir, service: str) -> dict[str, str]:
    """The TLS variables of ``service`` (a compose name, or a shard's ``sim-2``) in a secure stack."""
    return trust.router_env() if service == "router" else trust.credentials(principal_of(service)).env()


def localize(
    spec: ServiceSpec, port: int, overrides: dict[str, str] | None = None, trust: TrustDir | None = None
) -> dict[str, str]:
    """The spec's environment with endpoints on loopback ``port`` (compose's ``router`` host means nothing here).

    With ``trust`` the endpoints are TLS and the service connects with its own certificate (the router
    also gets the access control)."""
    env = dict(spec.environment)
    ep = local_endpoint(port, trust is not None)
    if "LC_ZENOH_LISTEN" in env or spec.name == "router":
        env["LC_ZENOH_LISTEN"] = ep
    env["LC_ZENOH_CONNECT"] = ep
    if trust is not None:
        env.update(trust_env(trust, spec.name))
    if "LC_VIEWER_HOST" in env:  # compose's 0.0.0.0 is for a container; a local process stays on loopback
        env["LC_VIEWER_HOST"] = LOCAL_HOST
    env.update(overrides or {})
    return env


SHARDED = ("sim", "perception", "control")  # one of each per shard; router, inference and viewer serve every env


def shard_ranges(envs: int, shards: int) -> list[tuple[int, int]]:
    """(first env, count) of each shard: ``envs`` split into ``shards`` contiguous ranges, sizes within one."""
    if not 1 <= shards <= envs:
        raise ValueError(f"shards: must be in [1, envs={envs}], got {shards}")
    base, extra = divmod(envs, shards)
    out, first = [], 0
    for k in range(shards):
        n = base + (k < extra)
        out.append((first, n))
        first += n
    return out


def shard_env(service: str, shard: int, first: int, count: int) -> dict[str, str]:
    """The variables that make ``service`` the one of shard ``shard`` (envs ``first`` .. ``first + count - 1``)."""
    ids = f"{first}-{first + count - 1}"
    over = {env_var(service, "instance"): str(shard)}
    if service == "sim":
        over |= {env_var("sim", "first_env"): str(first), env_var("sim", "envs"): str(count)}
    elif service == "perception":
        over[env_var("perception", "envs")] = ids
    elif service == "control":
        over[env_var("control", "envs")] = ids
    return over


def shard_name(service: str, shard: int, shards: int) -> str:
    """``control`` with one shard, ``control-2`` for shard 2 of several."""
    return service if shards == 1 else f"{service}-{shard}"


def workdir_or_temp(path: str | None, prefix: str) -> tuple[Path, tempfile.TemporaryDirectory | None]:
    """The given log directory, or a temporary one (returned so the caller can clean it up)."""
    if path:
        return Path(path), None
    tmp = tempfile.TemporaryDirectory(prefix=prefix)
    return Path(tmp.name), tmp


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOCAL_HOST, 0))
        return int(s.getsockname()[1])
