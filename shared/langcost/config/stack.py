"""Typed configuration of each service, read from ``LC_*`` environment variables.

Every field maps to ``LC_<SERVICE>_<FIELD>`` (``from_env``), so compose.yaml's
``environment:`` and a shell's exports configure the same dataclasses; command
line flags override both. Each config validates itself and names the field.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, TypeVar

from langcost.config import WORLDS, _check, from_env
from langcost.config.model import PRECISIONS

T = TypeVar("T")

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

# service -> environment prefix of its config
PREFIXES = {
    "zenoh": "LC_ZENOH",
    "router": "LC_ROUTER",
    "sim": "LC_SIM",
    "perception": "LC_PERCEPTION",
    "inference": "LC_INFERENCE",
    "control": "LC_CONTROL",
    "viewer": "LC_VIEWER",
    "client": "LC_CLIENT",
    "restart": "LC_RESTART",
    "world": "LC_WORLD",
    "planner": "LC_PLANNER",
    "algo": "LC_ALGO",
    "franka": "LC_FRANKA",
}


def endpoints(text: str) -> list[str]:
    """``"tcp/a:1, tls/b:2"`` -> ``["tcp/a:1", "tls/b:2"]`` (empty entries dropped)."""
    return [e.strip() for e in text.split(",") if e.strip()]


@dataclass(frozen=True)
class ZenohConfig:
    """How a process joins the zenoh network. Default: a client of the loopback router."""

    connect: str = DEFAULT_ENDPOINT  # comma-separated endpoints to connect to (clients)
    listen: str = ""  # comma-separated endpoints to listen on (the router: tcp/127.0.0.1:7447)
    peers: str = ""  # router: other routers to connect to (one stack over hosts: each host's router and the hub)
    user: str = ""  # user/password authentication (both or neither)
    password: str = ""
    dictionary_file: str = ""  # router: "user:password" lines it accepts
    tls_root_ca: str = ""  # TLS: CA certificate that signed the router's certificate
    tls_cert: str = ""  # TLS: this side's certificate (the router's; a client's with mTLS)
    tls_key: str = ""  # TLS: this side's private key
    tls_mtls: bool = False  # require client certificates
    access_control: str = ""  # router: JSON file of zenoh's access_control section (langcost.stack.acl writes one)
    lease_ms: int = 0  # transport lease; a hung peer's liveliness ends after it (0: zenoh's 10 s)

    def __post_init__(self) -> None:
        for name in ("connect", "listen", "peers"):
            for ep in endpoints(getattr(self, name)):
                _check("/" in ep, name, f"endpoint {ep!r} must look like proto/host:port")
        _check(bool(self.user) == bool(self.password), "user", "set both user and password, or neither")
        _check(self.lease_ms == 0 or self.lease_ms >= 500, "lease_ms", "must be 0 (default) or >= 500")
        _check(not (self.tls_cert and not self.tls_key), "tls_key", "a TLS certificate needs its private key")

    def redacted(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        if d["password"]:
            d["password"] = "***"
        return d


@dataclass(frozen=True)
class RouterConfig:
    instance: str = "0"

    def __post_init__(self) -> None:
        _check_instance(self.instance)


@dataclass(frozen=True)
class SimConfig:
    """The simulator: which world, how many environments, how fast."""

    world: str = "2d"
    envs: int = 4
    first_env: int = 0  # env ids first_env .. first_env + envs - 1 (a shard of a larger stack starts past 0)
    seed: int = 0  # env i shows the scene generate_scene(seed + i)
    rate_hz: float = 0.0  # steps per second; 0: real time (1 / WorldConfig.dt)
    camera_every: int = 0  # also publish camera frames every this many steps (0: on a reset or a capture only)
    rest_state_every: int = 10  # a robot at rest has its state published every this many steps (moving: every one)
    watchdog_ticks: int = 5  # brake a robot whose commands stopped for more than this many steps
    image_px: int = 0  # camera side in pixels (0: WorldConfig.image_px)
    trajectory_max: int = 4000  # positions kept per env for snapshots
    max_ticks: int = 0  # stop after this many steps (0: run until stopped)
    # "router/hub": brake every robot while that liveliness token is gone (a robot host cut off from the hub
    # of a stack over hosts); empty: commands alone decide (the watchdog)
    brake_without: str = ""
    instance: str = "0"

    def __post_init__(self) -> None:
        _check(self.world in WORLDS, "world", f"must be one of {WORLDS}")
        _check(1 <= self.envs <= 4096, "envs", "must be in [1, 4096]")
        _check(0 <= self.first_env <= 65536 - self.envs, "first_env", "must be in [0, 65536 - envs]")
        _check(0 <= self.seed < 2**31, "seed", "must be in [0, 2^31)")
        _check(0 <= self.rate_hz <= 1000, "rate_hz", "must be in [0, 1000]")
        _check(self.camera_every >= 0, "camera_every", "must be >= 0")
        _check(1 <= self.rest_state_every <= 100, "rest_state_every", "must be in [1, 100]")
        _check(self.watchdog_ticks >= 1, "watchdog_ticks", "must be >= 1")
        _check(self.image_px == 0 or 16 <= self.image_px <= 2048, "image_px", "must be 0 or in [16, 2048]")
        _check(self.trajectory_max >= 1, "trajectory_max", "must be >= 1")
        _check(self.max_ticks >= 0, "max_ticks", "must be >= 0")
        _check(not self.brake_without or self.brake_without.count("/") == 1, "brake_without", "must be ENTITY/INSTANCE")
        _check_instance(self.instance)


@dataclass(frozen=True)
class PerceptionConfig:
    envs: str = ""  # env ids this perception serves, "0-63" (empty: every env whose camera it hears)
    height_threshold_m: float = 0.02  # "point" arm: taller than this is an obstacle (mask_from_height)
    # what the collision mask keeps the robot's point off: "point" (the 2-D robot: anything taller than
    # height_threshold_m) or "franka" (the Panda's cross-section below each object's top, franka/footprint.py)
    arm: str = "point"
    camera_queue: int = 1  # frames kept per env between steps (1: only the latest)
    instance: str = "0"

    def __post_init__(self) -> None:
        _check(0 < self.height_threshold_m < 1, "height_threshold_m", "must be in (0, 1)")
        _check(self.arm in ("point", "franka"), "arm", "must be 'point' or 'franka'")
        _check(1 <= self.camera_queue <= 64, "camera_queue", "must be in [1, 64]")
        parse_env_list(self.envs)  # raises naming the field
        _check_instance(self.instance)


@dataclass(frozen=True)
class InferenceConfig:
    checkpoint: str = ""  # model checkpoint (empty: the one shipped for ``world``'s camera)
    world: str = "2d"  # the sim's world: which shipped model an empty checkpoint means (langcost up --world sets it)
    device: str = "cpu"
    precision: str = "auto"  # "bf16" where the hardware has native bfloat16, else "fp32" (langcost.model.precision)
    threads: int = 1  # torch threads: more than the cores left beside control and sim oversubscribes OpenMP
    cost_px: int = 128  # side of the published maps (the planner's map size)
    batch_window_ms: float = 3.0  # wait this long for more requests to share a model call
    max_batch_requests: int = 64
    # a model call over more envs than this runs in parts of this many, each part's maps published when it is
    # done, so control builds goal maps while the model reads the rest (0: one call, published at its end)
    stream_envs: int = 16
    observation_queue: int = 1  # observations kept per env (1: only the latest)
    fetch_timeout_s: float = 1.0  # asking perception for observations it has not published yet
    max_preview_envs: int = 4
    max_questions: int = 256  # readings asked back about ("did you mean ...?") kept for `confirm`, latest first
    instance: str = "0"

    def __post_init__(self) -> None:
        _check(self.threads >= 1, "threads", "must be >= 1")
        _check(1 <= self.max_questions <= 100_000, "max_questions", "must be in [1, 100000]")
        _check(self.world in WORLDS, "world", f"must be one of {WORLDS}")
        _check(self.precision in PRECISIONS, "precision", f"must be one of {PRECISIONS}")
        _check(16 <= self.cost_px <= 1024, "cost_px", "must be in [16, 1024]")
        _check(0 <= self.batch_window_ms <= 1000, "batch_window_ms", "must be in [0, 1000]")
        _check(self.max_batch_requests >= 1, "max_batch_requests", "must be >= 1")
        _check(self.stream_envs >= 0, "stream_envs", "must be >= 0")
        _check(1 <= self.observation_queue <= 64, "observation_queue", "must be in [1, 64]")
        _check(self.fetch_timeout_s > 0, "fetch_timeout_s", "must be positive")
        _check(1 <= self.max_preview_envs <= 16, "max_preview_envs", "must be in [1, 16]")
        _check_instance(self.instance)


@dataclass(frozen=True)
class ControlConfig:
    envs: str = ""  # env ids to control, "0,1,2" or "0-63" (empty: every env the sim announces)
    map_px: int = 128  # planner map side; incoming masks and maps are resized to it
    status_every: int = 5  # publish each env's status every this many periods (and at once on change)
    settle_radius_m: float = 0.005  # a robot this close to its task goal, and as slow as settle_speed_mps, is
    settle_speed_mps: float = 0.005  # settled: no longer planned until its corrections or goal change
    step_timeout: float = 0.5  # plan with partial states after this fraction of dt
    discover_timeout_s: float = 60.0  # waiting for the sim's env tokens
    lcost_queue: int = 16  # corrections kept per env before control reads them (never only the latest)
    observation_queue: int = 1
    threads: int = 1
    map_workers: int = 1  # workers building goal maps off the planning tick (0: on it, as the evaluation does)
    map_processes: bool = True  # the workers are processes (no interpreter lock shared with the loop); else threads
    burst_budget: float = 0.2  # of a period: handling a burst of messages longer than this lets a due step go first
    # where corrections and task goals are kept across a restart (empty: in memory only; langcost.stack.journal)
    state_dir: str = ""
    instance: str = "0"

    def __post_init__(self) -> None:
        parse_env_list(self.envs)  # raises naming the field
        _check(16 <= self.map_px <= 1024, "map_px", "must be in [16, 1024]")
        _check(self.status_every >= 1, "status_every", "must be >= 1")
        _check(0 <= self.settle_radius_m <= 0.1, "settle_radius_m", "must be in [0, 0.1]")
        _check(0 <= self.settle_speed_mps <= 0.1, "settle_speed_mps", "must be in [0, 0.1]")
        _check(0 < self.step_timeout <= 2, "step_timeout", "must be in (0, 2]")
        _check(self.discover_timeout_s > 0, "discover_timeout_s", "must be positive")
        _check(1 <= self.lcost_queue <= 1024, "lcost_queue", "must be in [1, 1024]")
        _check(0 <= self.map_workers <= 16, "map_workers", "must be in [0, 16]")
        _check(0 < self.burst_budget <= 10, "burst_budget", "must be in (0, 10]")
        _check(1 <= self.observation_queue <= 64, "observation_queue", "must be in [1, 64]")
        _check(self.threads >= 1, "threads", "must be >= 1")
        _check_instance(self.instance)


@dataclass(frozen=True)
class RestartConfig:
    """How ``langcost up`` and a supervised LocalStack restart a service that died (compose's ``restart:``).

    The n-th restart within ``window_s`` waits ``delay_s * 2**(n-1)`` (at most ``max_delay_s``); a service
    that would need more than ``max_restarts`` restarts within ``window_s`` is a crash loop and stops the stack.
    """

    delay_s: float = 1.0
    max_delay_s: float = 8.0
    max_restarts: int = 5
    window_s: float = 60.0

    def __post_init__(self) -> None:
        _check(0 <= self.delay_s <= 300, "delay_s", "must be in [0, 300]")
        _check(self.delay_s <= self.max_delay_s <= 3600, "max_delay_s", "must be in [delay_s, 3600]")
        _check(self.max_restarts >= 1, "max_restarts", "must be >= 1")
        _check(self.window_s > 0, "window_s", "must be positive")


@dataclass(frozen=True)
class ViewerConfig:
    """The web page of every env (``langcost viewer``): where it listens and how often tiles change."""

    host: str = "127.0.0.1"  # loopback only; 0.0.0.0 inside a container whose port is published on loopback
    port: int = 8700
    fps: float = 4.0  # tile frames per second at most, per env (a frame is sent only when its picture changed)
    page_size: int = 16  # tiles on one page of the grid
    read_only: bool = False  # the page hides Send and the API refuses say, goal, clear and reset
    say_timeout_s: float = 10.0  # POST /api/say waits this long for acks and control applying it
    query_timeout_s: float = 1.0  # scene, cost map and status queries behind a tile
    instance: str = "0"

    def __post_init__(self) -> None:
        _check(bool(self.host) and " " not in self.host, "host", "must be a host name or address")
        _check(0 <= self.port <= 65535, "port", "must be in [0, 65535] (0: any free port)")
        _check(0 < self.fps <= 30, "fps", "must be in (0, 30]")
        _check(1 <= self.page_size <= 256, "page_size", "must be in [1, 256]")
        _check(0 < self.say_timeout_s <= 120, "say_timeout_s", "must be in (0, 120]")
        _check(0 < self.query_timeout_s <= 30, "query_timeout_s", "must be in (0, 30]")
        _check_instance(self.instance)


@dataclass(frozen=True)
class ClientConfig:
    """How long a client (``lc-client``, the demo, ``langcost bench``) waits for the services it needs.

    Ready means answering, not only holding a liveliness token: a service that has declared its token may
    still be importing torch or compiling its kernels, and on a busy two-core machine a cold first start
    takes minutes. ``wait_s`` bounds that wait; ``query_timeout_s`` bounds each request once ready.
    """

    wait_s: float = 300.0
    query_timeout_s: float = 10.0
    progress_every_s: float = 5.0  # a progress line on stderr this often while waiting

    def __post_init__(self) -> None:
        _check(0 <= self.wait_s <= 3600, "wait_s", "must be in [0, 3600]")
        _check(0 < self.query_timeout_s <= 120, "query_timeout_s", "must be in (0, 120]")
        _check(0 < self.progress_every_s <= 600, "progress_every_s", "must be in (0, 600]")


def _check_instance(instance: str) -> None:
    ok = 1 <= len(instance) <= 64 and all(c.isalnum() or c in "_-" for c in instance)
    _check(ok, "instance", "must be 1-64 characters of letters, digits, _ and -")


def parse_env_list(text: str) -> list[int]:
    """``"0,2,5-7"`` -> ``[0, 2, 5, 6, 7]``; ValueError naming ``envs`` otherwise."""
    out: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        try:
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                _check(0 <= a <= b <= 65535, "envs", f"bad range {part!r}")
                out.extend(range(a, b + 1))
            else:
                v = int(part)
                _check(0 <= v <= 65535, "envs", f"bad env id {part!r}")
                out.append(v)
        except ValueError as exc:
            if str(exc).startswith("envs"):
                raise
            raise ValueError(f"envs: cannot parse {part!r} (use 0,1,2 or 0-63)") from None
    return sorted(set(out))


def fmt_envs(envs: Iterable[int]) -> str:
    """``[0, 1, 2, 5]`` -> ``"0-2, 5"`` for messages."""
    xs = sorted(set(envs))
    if not xs:
        return "none"
    parts, start, prev = [], xs[0], xs[0]
    for x in xs[1:] + [None]:  # type: ignore[operator]
        if x is not None and x == prev + 1:
            prev = x
            continue
        parts.append(str(start) if start == prev else f"{start}-{prev}")
        if x is not None:
            start = prev = x
    return ", ".join(parts)


def load(cls: type[T], service: str, **overrides: Any) -> T:
    """``cls`` from its service's environment variables, then non-None overrides (command-line flags)."""
    return from_env(cls, PREFIXES[service], **overrides)


def env_var(service: str, field_name: str) -> str:
    """The environment variable of one config field, e.g. ``LC_SIM_ENVS``."""
    return f"{PREFIXES[service]}_{field_name}".upper()
