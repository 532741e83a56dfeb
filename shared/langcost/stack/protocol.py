"""The wire protocol of the service stack: every key expression and every message, in one place.

Keys are built only here (``key("state", env=3)`` -> ``lc/env/3/state``) and
parsed only here, so a typo cannot make two services talk past each other.
Messages are frozen dataclasses encoded as msgpack maps carrying the schema
version ``v`` and a type tag ``t``; numpy arrays travel as
``{"dtype", "shape", "data"}`` with the raw bytes. Decoding is strict:
unknown or missing fields, wrong types, bad dtypes or shapes and non-finite
numbers raise :class:`ProtocolError` naming the field, because a service must
be able to reject anything a peer (or an attacker) sends and keep running.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import msgpack
import numpy as np

NAMESPACE = "lc"
SCHEMA_VERSION = 1

MAX_ENV_ID = 65_535
MAX_ENVS_PER_REQUEST = 4_096
MAX_TEXT_CHARS = 4_096  # the wire limit; the model's own limit (validate_text) is tighter
MAX_ARRAY_SIDE = 2_048
MAX_PAYLOAD_BYTES = 64 * 1024 * 1024
MAX_LIST = 4_096

M = TypeVar("M", bound="Message")


class ProtocolError(ValueError):
    """A payload or key that does not follow the protocol; ``field`` names what is wrong."""

    def __init__(self, field_name: str, problem: str) -> None:
        self.field = field_name
        self.problem = problem
        super().__init__(f"{field_name}: {problem}")


# ---------------------------------------------------------------------------
# keys
# ---------------------------------------------------------------------------

SERVICES = ("router", "sim", "perception", "inference", "control")
# liveliness entity codes: the five services plus one token per simulated environment
ENTITIES = SERVICES + ("env",)

KEY_TEMPLATES: dict[str, str] = {
    "state": "lc/env/{env}/state",
    "camera": "lc/env/{env}/camera",
    "observation": "lc/env/{env}/observation",
    "cmd": "lc/env/{env}/cmd",
    "lcost": "lc/env/{env}/lcost",
    "status": "lc/env/{env}/status",
    "scene": "lc/env/{env}/scene",
    "goal": "lc/env/{env}/goal",
    "costmap": "lc/env/{env}/costmap",
    "correct": "lc/correct",
    "reset": "lc/sim/reset",
    "capture": "lc/sim/capture",
    "clear": "lc/control/clear",
    "latest": "lc/perception/latest/{env}",
    "alive": "lc/alive/{entity}/{instance}",
    "stats": "lc/stats/{entity}/{instance}",
}

_INSTANCE_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_ENV_RE = re.compile(r"^(0|[1-9][0-9]{0,4})$")
_PLACEHOLDER_RE = re.compile(r"^\{(\w+)\}$")


def _check_placeholder(name: str, value: object) -> str:
    """Validate one placeholder value and return its key segment."""
    if name == "env":
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ProtocolError("key.env", f"expected an integer, got {type(value).__name__}")
        if not 0 <= int(value) <= MAX_ENV_ID:
            raise ProtocolError("key.env", f"{value} is outside [0, {MAX_ENV_ID}]")
        return str(int(value))
    if name == "entity":
        if value not in ENTITIES:
            raise ProtocolError("key.entity", f"{value!r} is not one of {', '.join(ENTITIES)}")
        return str(value)
    if name == "instance":
        if not isinstance(value, str) or not _INSTANCE_RE.match(value):
            raise ProtocolError("key.instance", f"{value!r} must be 1-64 characters of A-Z a-z 0-9 _ -")
        return value
    raise ProtocolError("key", f"unknown placeholder {name!r}")


def key(name: str, **params: object) -> str:
    """The concrete key expression ``name`` with its placeholders filled in (validated)."""
    try:
        template = KEY_TEMPLATES[name]
    except KeyError:
        raise ProtocolError("key", f"unknown key name {name!r}") from None
    wanted = placeholders(name)
    if set(params) != set(wanted):
        raise ProtocolError("key", f"{name} needs {wanted}, got {sorted(params)}")
    return template.format(**{k: _check_placeholder(k, v) for k, v in params.items()})


def placeholders(name: str) -> list[str]:
    """Placeholder names of a key template, in order."""
    out = []
    for seg in KEY_TEMPLATES[name].split("/"):
        m = _PLACEHOLDER_RE.match(seg)
        if m:
            out.append(m.group(1))
    return out


def pattern(name: str, **fixed: object) -> str:
    """A key expression matching every instance of ``name`` (``*`` for each open placeholder)."""
    segs = []
    for seg in KEY_TEMPLATES[name].split("/"):
        m = _PLACEHOLDER_RE.match(seg)
        if m is None:
            segs.append(seg)
        elif m.group(1) in fixed:
            segs.append(_check_placeholder(m.group(1), fixed[m.group(1)]))
        else:
            segs.append("*")
    return "/".join(segs)


def parse_key(name: str, key_expr: str) -> dict[str, Any]:
    """Placeholder values of a concrete key of template ``name``; ProtocolError if it does not match."""
    got = str(key_expr).split("/")
    want = KEY_TEMPLATES[name].split("/")
    if len(got) != len(want):
        raise ProtocolError("key", f"{key_expr!r} does not match {KEY_TEMPLATES[name]}")
    out: dict[str, Any] = {}
    for g, w in zip(got, want, strict=True):
        m = _PLACEHOLDER_RE.match(w)
        if m is None:
            if g != w:
                raise ProtocolError("key", f"{key_expr!r} does not match {KEY_TEMPLATES[name]}")
            continue
        ph = m.group(1)
        if ph == "env":
            if not _ENV_RE.match(g) or int(g) > MAX_ENV_ID:
                raise ProtocolError("key.env", f"{g!r} in {key_expr!r} is not an env id in [0, {MAX_ENV_ID}]")
            out[ph] = int(g)
        else:
            out[ph] = _check_placeholder(ph, g)
    return out


def env_of(name: str, key_expr: str) -> int:
    """The env id of a concrete ``lc/env/{env}/...`` or ``.../{env}`` key."""
    return int(parse_key(name, key_expr)["env"])


def which_key(key_expr: str) -> str | None:
    """Name of the template a concrete key matches, or None."""
    for name in KEY_TEMPLATES:
        try:
            parse_key(name, key_expr)
        except ProtocolError:
            continue
        return name
    return None


# ---------------------------------------------------------------------------
# field specs
# ---------------------------------------------------------------------------


def _tname(v: object) -> str:
    return type(v).__name__


class Spec:
    """How one field is checked in Python and carried on the wire."""

    doc = ""

    def check(self, v: Any, path: str) -> Any:  # validate / normalise a Python value
        raise NotImplementedError

    def to_wire(self, v: Any) -> Any:
        return v

    def from_wire(self, v: Any, path: str) -> Any:
        return self.check(v, path)


class Int(Spec):
    def __init__(self, lo: int | None = 0, hi: int | None = 2**63 - 1) -> None:
        self.lo, self.hi = lo, hi
        self.doc = f"int in [{lo}, {hi}]"

    def check(self, v: Any, path: str) -> int:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise ProtocolError(path, f"expected an integer, got {_tname(v)}")
        v = int(v)
        if (self.lo is not None and v < self.lo) or (self.hi is not None and v > self.hi):
            raise ProtocolError(path, f"{v} is outside [{self.lo}, {self.hi}]")
        return v


class Float(Spec):
    def __init__(self, lo: float | None = None, hi: float | None = None, lo_open: bool = False) -> None:
        self.lo, self.hi, self.lo_open = lo, hi, lo_open
        self.doc = "finite float" + (f" {'>' if lo_open else '>='} {lo}" if lo is not None else "") + (
            f" <= {hi}" if hi is not None else "")

    def check(self, v: Any, path: str) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise ProtocolError(path, f"expected a number, got {_tname(v)}")
        v = float(v)
        if not math.isfinite(v):
            raise ProtocolError(path, f"{v} is not finite")
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            raise ProtocolError(path, f"{v} is below {self.lo}")
        if self.hi is not None and v > self.hi:
            raise ProtocolError(path, f"{v} is above {self.hi}")
        return v


class Bool(Spec):
    doc = "bool"

    def check(self, v: Any, path: str) -> bool:
        if not isinstance(v, (bool, np.bool_)):
            raise ProtocolError(path, f"expected a bool, got {_tname(v)}")
        return bool(v)


class Str(Spec):
    def __init__(self, max_len: int = 256, min_len: int = 0, choices: Sequence[str] | None = None,
                 regex: str | None = None) -> None:
        self.max_len, self.min_len = max_len, min_len
        self.choices = tuple(choices) if choices else None
        self.regex = re.compile(regex) if regex else None
        self.doc = f"one of {list(self.choices)}" if self.choices else f"str, {min_len}-{max_len} chars"

    def check(self, v: Any, path: str) -> str:
        if not isinstance(v, str):
            raise ProtocolError(path, f"expected a string, got {_tname(v)}")
        if not self.min_len <= len(v) <= self.max_len:
            raise ProtocolError(path, f"{len(v)} characters, expected {self.min_len}-{self.max_len}")
        if self.choices is not None and v not in self.choices:
            raise ProtocolError(path, f"{v!r} is not one of {list(self.choices)}")
        if self.regex is not None and not self.regex.match(v):
            raise ProtocolError(path, f"{v!r} does not match {self.regex.pattern}")
        return v


class Vec(Spec):
    """A fixed-length tuple of finite floats (positions, velocities)."""

    def __init__(self, n: int = 2) -> None:
        self.n = n
        self.item = Float()
        self.doc = f"[{n} finite floats]"

    def check(self, v: Any, path: str) -> tuple[float, ...]:
        if isinstance(v, np.ndarray):
            v = v.tolist()
        if not isinstance(v, (list, tuple)) or len(v) != self.n:
            raise ProtocolError(path, f"expected a list of {self.n} numbers, got {_tname(v)}"
                                      + (f" of length {len(v)}" if isinstance(v, (list, tuple)) else ""))
        return tuple(self.item.check(x, f"{path}[{i}]") for i, x in enumerate(v))

    def to_wire(self, v: Any) -> Any:
        return list(v)


class Opt(Spec):
    def __init__(self, inner: Spec) -> None:
        self.inner = inner
        self.doc = f"null or {inner.doc}"

    def check(self, v: Any, path: str) -> Any:
        return None if v is None else self.inner.check(v, path)

    def to_wire(self, v: Any) -> Any:
        return None if v is None else self.inner.to_wire(v)

    def from_wire(self, v: Any, path: str) -> Any:
        return None if v is None else self.inner.from_wire(v, path)


class List(Spec):
    def __init__(self, inner: Spec, max_len: int = MAX_LIST) -> None:
        self.inner, self.max_len = inner, max_len
        self.doc = f"list (at most {max_len}) of {inner.doc}"

    def _items(self, v: Any, path: str) -> Sequence[Any]:
        if not isinstance(v, (list, tuple)):
            raise ProtocolError(path, f"expected a list, got {_tname(v)}")
        if len(v) > self.max_len:
            raise ProtocolError(path, f"{len(v)} items, at most {self.max_len}")
        return v

    def check(self, v: Any, path: str) -> tuple[Any, ...]:
        return tuple(self.inner.check(x, f"{path}[{i}]") for i, x in enumerate(self._items(v, path)))

    def to_wire(self, v: Any) -> Any:
        return [self.inner.to_wire(x) for x in v]

    def from_wire(self, v: Any, path: str) -> tuple[Any, ...]:
        return tuple(self.inner.from_wire(x, f"{path}[{i}]") for i, x in enumerate(self._items(v, path)))


class Arr(Spec):
    """A numpy array: allowed dtypes, number of dims, optional fixed trailing dims, bounded sides."""

    def __init__(self, dtypes: Sequence[str], ndim: int, fixed: dict[int, int] | None = None,
                 square: bool = False, max_side: int = MAX_ARRAY_SIDE, min_side: int = 1,
                 max_rows: int | None = None) -> None:
        self.dtypes = tuple(dtypes)
        self.ndim = ndim
        self.fixed = fixed or {}
        self.square = square
        self.max_side, self.min_side = max_side, min_side
        self.max_rows = max_rows
        dims = [str(self.fixed[i]) if i in self.fixed else ("M" if max_rows is not None else "H") if i == 0 else "W"
                for i in range(ndim)]
        self.doc = f"ndarray {'|'.join(self.dtypes)} ({', '.join(dims)})"

    def _shape_ok(self, shape: tuple[int, ...], path: str) -> None:
        if len(shape) != self.ndim:
            raise ProtocolError(path, f"expected {self.ndim} dimensions, got shape {list(shape)}")
        for i, s in enumerate(shape):
            if i in self.fixed:
                if s != self.fixed[i]:
                    raise ProtocolError(path, f"dimension {i} must be {self.fixed[i]}, got shape {list(shape)}")
                continue
            hi = self.max_rows if (self.max_rows is not None and i == 0) else self.max_side
            lo = 0 if self.max_rows is not None and i == 0 else self.min_side
            if not lo <= s <= hi:
                raise ProtocolError(path, f"dimension {i} is {s}, expected {lo}..{hi}")
        if self.square and shape[0] != shape[1]:
            raise ProtocolError(path, f"expected a square map, got shape {list(shape)}")

    def check(self, v: Any, path: str) -> np.ndarray:
        if not isinstance(v, np.ndarray):
            raise ProtocolError(path, f"expected a numpy array, got {_tname(v)}")
        if v.dtype.name not in self.dtypes:
            raise ProtocolError(path, f"dtype {v.dtype.name}, expected {'|'.join(self.dtypes)}")
        self._shape_ok(tuple(v.shape), path)
        if v.dtype.kind == "f" and v.size and not np.isfinite(v).all():
            raise ProtocolError(path, "contains non-finite values")
        return v

    def to_wire(self, v: np.ndarray) -> dict[str, Any]:
        a = np.ascontiguousarray(v)
        return {"dtype": a.dtype.name, "shape": list(a.shape), "data": a.tobytes()}

    def from_wire(self, v: Any, path: str) -> np.ndarray:
        if not isinstance(v, dict) or set(v) != {"dtype", "shape", "data"}:
            raise ProtocolError(path, "expected an array map {dtype, shape, data}")
        dtype, shape, data = v["dtype"], v["shape"], v["data"]
        if not isinstance(dtype, str) or dtype not in self.dtypes:
            raise ProtocolError(f"{path}.dtype", f"{dtype!r}, expected {'|'.join(self.dtypes)}")
        if not isinstance(shape, list) or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape):
            raise ProtocolError(f"{path}.shape", "expected a list of non-negative integers")
        self._shape_ok(tuple(shape), path)
        if not isinstance(data, bytes):
            raise ProtocolError(f"{path}.data", f"expected bytes, got {_tname(data)}")
        dt = np.dtype(dtype).newbyteorder("<") if np.dtype(dtype).itemsize > 1 else np.dtype(dtype)
        want = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
        if len(data) != want:
            raise ProtocolError(f"{path}.data", f"{len(data)} bytes, shape {shape} of {dtype} needs {want}")
        arr = np.frombuffer(data, dtype=dt).reshape(shape)
        return self.check(arr.astype(np.dtype(dtype), copy=False), path)


class Nested(Spec):
    """A message inside a message (its fields only, no version or type tag)."""

    def __init__(self, cls: type[Message]) -> None:
        self.cls = cls
        self.doc = cls.TYPE

    def check(self, v: Any, path: str) -> Message:
        if not isinstance(v, self.cls):
            raise ProtocolError(path, f"expected {self.cls.__name__}, got {_tname(v)}")
        return v

    def to_wire(self, v: Message) -> dict[str, Any]:
        return v.to_wire()

    def from_wire(self, v: Any, path: str) -> Message:
        return self.cls.from_wire(v, path)


def fld(spec: Spec, default: Any = dataclasses.MISSING, default_factory: Any = dataclasses.MISSING,
        doc: str = "") -> Any:
    """A dataclass field carrying its wire spec (and a one-line description for the docs)."""
    kw: dict[str, Any] = {"metadata": {"spec": spec, "doc": doc}}
    if default is not dataclasses.MISSING:
        kw["default"] = default
    if default_factory is not dataclasses.MISSING:
        kw["default_factory"] = default_factory
    return field(**kw)


# ---------------------------------------------------------------------------
# message base
# ---------------------------------------------------------------------------

_UNPACK_LIMITS = {
    "max_bin_len": MAX_PAYLOAD_BYTES,
    "max_str_len": 1024 * 1024,
    "max_array_len": 1_000_000,
    "max_map_len": 256,
    "max_ext_len": 0,
}


def unpack(data: bytes | bytearray | memoryview) -> Any:
    """msgpack bytes -> Python objects, with size limits; ProtocolError on anything malformed."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError("payload", f"expected bytes, got {_tname(data)}")
    if len(data) > MAX_PAYLOAD_BYTES:
        raise ProtocolError("payload", f"{len(data)} bytes, at most {MAX_PAYLOAD_BYTES}")
    if len(data) == 0:
        raise ProtocolError("payload", "empty")
    try:
        return msgpack.unpackb(bytes(data), raw=False, strict_map_key=True, use_list=True, **_UNPACK_LIMITS)
    except UnicodeDecodeError as exc:
        raise ProtocolError("payload", f"invalid UTF-8 in a string: {exc.reason}") from None
    except (ValueError, TypeError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as exc:
        raise ProtocolError("payload", f"not a valid msgpack message ({type(exc).__name__}: {exc})"[:300]) from None


@dataclass(frozen=True, eq=False, kw_only=True)
class Message:
    """Base of every message: strict validation on construction and on decode."""

    TYPE: ClassVar[str] = ""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            spec: Spec = f.metadata["spec"]
            object.__setattr__(self, f.name, spec.check(getattr(self, f.name), f"{self.TYPE}.{f.name}"))
        self.validate()

    def validate(self) -> None:
        """Cross-field checks (matching shapes...); raise ProtocolError."""

    @classmethod
    def specs(cls) -> dict[str, Spec]:
        return {f.name: f.metadata["spec"] for f in dataclasses.fields(cls)}

    def to_wire(self) -> dict[str, Any]:
        return {f.name: f.metadata["spec"].to_wire(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_wire(cls: type[M], d: Any, path: str | None = None) -> M:
        path = path or cls.TYPE
        if not isinstance(d, dict):
            raise ProtocolError(path, f"expected a map, got {_tname(d)}")
        specs = cls.specs()
        unknown = sorted(str(k) for k in d if k not in specs)
        if unknown:
            raise ProtocolError(f"{path}.{unknown[0]}", "unknown field")
        missing = [k for k in specs if k not in d]
        if missing:
            raise ProtocolError(f"{path}.{missing[0]}", "missing field")
        vals = {k: s.from_wire(d[k], f"{path}.{k}") for k, s in specs.items()}
        try:
            return cls(**vals)
        except ProtocolError:
            raise
        except (TypeError, ValueError) as exc:
            raise ProtocolError(path, str(exc)) from None

    def encode(self) -> bytes:
        return msgpack.packb({"v": SCHEMA_VERSION, "t": self.TYPE, **self.to_wire()}, use_bin_type=True)

    @classmethod
    def decode(cls: type[M], data: bytes | bytearray | memoryview) -> M:
        obj = unpack(data)
        if not isinstance(obj, dict):
            raise ProtocolError("payload", f"expected a map, got {_tname(obj)}")
        obj = dict(obj)
        v = obj.pop("v", None)
        t = obj.pop("t", None)
        if v is None:
            raise ProtocolError("v", "missing schema version")
        if v != SCHEMA_VERSION:
            raise ProtocolError("v", f"schema version {v!r}, this build speaks {SCHEMA_VERSION}")
        if t != cls.TYPE:
            raise ProtocolError("t", f"message type {t!r}, expected {cls.TYPE!r}")
        return cls.from_wire(obj)

    def replace(self: M, **changes: Any) -> M:
        return dataclasses.replace(self, **changes)


def _same_square(path: str, *arrays: tuple[str, np.ndarray]) -> None:
    shapes = {name: a.shape[:2] for name, a in arrays}
    if len(set(shapes.values())) != 1:
        raise ProtocolError(path, f"maps differ in size: {shapes}")
    first = next(iter(shapes.values()))
    if first[0] != first[1]:
        raise ProtocolError(path, f"maps must be square, got {list(first)}")


ENV = Int(0, MAX_ENV_ID)
TICK = Int(0)
STAMP = Float(0.0)
SEED = Int(0, 2**32 - 1)
SIZE_M = Float(0.0, 100.0, lo_open=True)
CORRECTION_ID = Str(64, 1, regex=r"^[A-Za-z0-9_.:-]+$")
KINDS = ("constraint", "goal")
MODES = ("idle", "task", "directive", "language_goal")
CORRECTION_STATES = ("active", "done", "cleared", "replaced")
RGB = Arr(("uint8",), 3, fixed={2: 3}, square=True)
MAP_F32 = Arr(("float32",), 2, square=True)
MAP_U8 = Arr(("uint8",), 2, square=True)


# ---------------------------------------------------------------------------
# streams
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False, kw_only=True)
class EnvState(Message):
    """One environment's robot after a simulator step (published every step)."""

    TYPE: ClassVar[str] = "state"
    env: int = fld(ENV, doc="environment id (equals the key's)")
    tick: int = fld(TICK, doc="simulator step counter")
    stamp: float = fld(STAMP, doc="simulator wall clock, seconds since the epoch")
    position: tuple[float, float] = fld(Vec(2), doc="robot xy, metres in the [0, size_m]^2 table frame")
    velocity: tuple[float, float] = fld(Vec(2), doc="robot velocity, m/s")
    blocked: bool = fld(Bool(), default=False, doc="the last move was refused (object, wall, reach)")
    braked: bool = fld(Bool(), default=False, doc="the command watchdog is holding the robot")
    scene_seed: int = fld(SEED, default=0, doc="seed of the scene this env shows")


@dataclass(frozen=True, eq=False, kw_only=True)
class CameraFrame(Message):
    """The overhead RGB-D camera of one environment (robot not drawn)."""

    TYPE: ClassVar[str] = "camera"
    env: int = fld(ENV)
    tick: int = fld(TICK)
    stamp: float = fld(STAMP)
    scene_seed: int = fld(SEED, default=0)
    size_m: float = fld(SIZE_M, doc="side of the square table area the image shows, metres")
    robot_xy: tuple[float, float] = fld(Vec(2), doc="robot xy when the frame was taken")
    rgb: np.ndarray = fld(RGB, doc="colour image, row 0 at the table's largest y")
    height: np.ndarray = fld(MAP_F32, doc="height above the table, metres")

    def validate(self) -> None:
        _same_square("camera", ("rgb", self.rgb), ("height", self.height))


@dataclass(frozen=True, eq=False, kw_only=True)
class Observation(Message):
    """What perception makes of a frame: the model's image, robot position, collision mask, pixel map."""

    TYPE: ClassVar[str] = "observation"
    env: int = fld(ENV)
    tick: int = fld(TICK, doc="tick of the camera frame")
    stamp: float = fld(STAMP)
    scene_seed: int = fld(SEED, default=0)
    size_m: float = fld(SIZE_M, doc="pixel map: the image spans [0, size_m]^2")
    robot_xy: tuple[float, float] = fld(Vec(2), doc="robot xy (latest state perception heard)")
    image: np.ndarray = fld(RGB, doc="RGB given to the model")
    collision: np.ndarray = fld(MAP_U8, doc="1 where the height channel shows an object")
    objects: tuple[str, ...] = fld(List(Str(64, 1), 16), default=(),
                                   doc="known objects perception recognises in the frame (grounds corrections that name one)")

    def validate(self) -> None:
        if self.collision.size and int(self.collision.max()) > 1:
            raise ProtocolError("observation.collision", "values must be 0 or 1")

    @property
    def px(self) -> int:
        return int(self.collision.shape[0])


@dataclass(frozen=True, eq=False, kw_only=True)
class Command(Message):
    """Control's acceleration for one environment (one per state it answers)."""

    TYPE: ClassVar[str] = "cmd"
    env: int = fld(ENV)
    tick: int = fld(TICK, doc="the state tick this command answers")
    stamp: float = fld(STAMP)
    accel: tuple[float, float] = fld(Vec(2), doc="acceleration, m/s^2 (the simulator clips it to a_max)")


@dataclass(frozen=True, eq=False, kw_only=True)
class LanguageCostMsg(Message):
    """One correction's predicted maps for one environment, in [0, 1], planner resolution."""

    TYPE: ClassVar[str] = "lcost"
    env: int = fld(ENV)
    id: str = fld(CORRECTION_ID, doc="correction id (one per say, shared by every env it targets)")
    text: str = fld(Str(MAX_TEXT_CHARS))
    kind: str = fld(Str(choices=KINDS), doc="constraint (mask all ones) or goal")
    position: np.ndarray = fld(MAP_F32, doc="C, position cost map")
    velocity: np.ndarray = fld(MAP_F32, doc="velocity map: 0 faster, 0.5 slower, 1 none")
    mask: np.ndarray = fld(MAP_U8, doc="M, 1 where a state is on the path")
    said_stamp: float = fld(STAMP, doc="client clock when the correction was said")
    received_stamp: float = fld(STAMP, doc="inference clock when the request arrived")
    published_stamp: float = fld(STAMP, doc="inference clock when this map was published")
    inference_ms: float = fld(Float(0.0), doc="received -> published, milliseconds")

    def validate(self) -> None:
        _same_square("lcost", ("position", self.position), ("velocity", self.velocity), ("mask", self.mask))
        if self.mask.size and int(self.mask.max()) > 1:
            raise ProtocolError("lcost.mask", "values must be 0 or 1")


@dataclass(frozen=True, eq=False, kw_only=True)
class CorrectionInfo(Message):
    """One applied correction as control reports it."""

    TYPE: ClassVar[str] = "correction"
    id: str = fld(CORRECTION_ID)
    text: str = fld(Str(MAX_TEXT_CHARS))
    kind: str = fld(Str(choices=KINDS))
    state: str = fld(Str(choices=CORRECTION_STATES), doc="active, done (directive reached), replaced (by a newer directive) or cleared")
    said_stamp: float = fld(STAMP, default=0.0)
    received_stamp: float = fld(STAMP, default=0.0, doc="control clock when the lcost arrived")
    applied_stamp: float = fld(STAMP, default=0.0, doc="control clock when Algorithm 1 took it")
    inference_ms: float = fld(Float(0.0), default=0.0)
    published_stamp: float = fld(STAMP, default=0.0)


@dataclass(frozen=True, eq=False, kw_only=True)
class Status(Message):
    """Control's view of one environment: Algorithm 1 mode, corrections in order, goal progress."""

    TYPE: ClassVar[str] = "status"
    env: int = fld(ENV)
    tick: int = fld(TICK, doc="last state tick control planned for")
    stamp: float = fld(STAMP)
    mode: str = fld(Str(choices=MODES))
    goal: tuple[float, float] | None = fld(Opt(Vec(2)), default=None, doc="task goal, or null")
    position: tuple[float, float] = fld(Vec(2), default=(0.0, 0.0))
    distance_to_goal: float | None = fld(Opt(Float(0.0)), default=None, doc="metres to the task goal, or null")
    reached: bool = fld(Bool(), default=False, doc="task goal within the success radius, or directive reached")
    language_cost: float = fld(Float(), default=1.0, doc="directive's L at the robot (1 without one)")
    active: tuple[str, ...] = fld(List(CORRECTION_ID), default=(), doc="ids of active corrections, in order")
    corrections: tuple[CorrectionInfo, ...] = fld(List(Nested(CorrectionInfo), 1024), default=(),
                                                  doc="every correction since start or reset, in order")
    observed: bool = fld(Bool(), default=False, doc="control has a collision mask from perception")

    @property
    def applied_ids(self) -> set[str]:
        return {c.id for c in self.corrections}

    def correction(self, cid: str) -> CorrectionInfo | None:
        for c in self.corrections:
            if c.id == cid:
                return c
        return None


# ---------------------------------------------------------------------------
# queries
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False, kw_only=True)
class CorrectRequest(Message):
    """``lc/correct``: a correction for a list of environments (empty: every env inference knows)."""

    TYPE: ClassVar[str] = "correct"
    id: str = fld(CORRECTION_ID)
    text: str = fld(Str(MAX_TEXT_CHARS))
    envs: tuple[int, ...] = fld(List(ENV, MAX_ENVS_PER_REQUEST), default=())
    stamp: float = fld(STAMP, default=0.0, doc="client clock when said")
    preview: bool = fld(Bool(), default=False, doc="predict and return the maps, apply nothing")


@dataclass(frozen=True, eq=False, kw_only=True)
class Ack(Message):
    """Inference's answer for one targeted environment."""

    TYPE: ClassVar[str] = "ack"
    env: int = fld(ENV)
    ok: bool = fld(Bool())
    kind: str | None = fld(Opt(Str(choices=KINDS)), default=None)
    reading: str = fld(Str(128), default="", doc="how the text was read: its type and the object it names")
    error: str | None = fld(Opt(Str(1024)), default=None)
    latency_ms: float = fld(Float(0.0), default=0.0, doc="request received -> map published")


@dataclass(frozen=True, eq=False, kw_only=True)
class Preview(Message):
    """Predicted maps for ``say --preview`` (nothing is applied)."""

    TYPE: ClassVar[str] = "preview"
    env: int = fld(ENV)
    size_m: float = fld(SIZE_M)
    robot_xy: tuple[float, float] = fld(Vec(2))
    image: np.ndarray = fld(RGB)
    position: np.ndarray = fld(MAP_F32)
    velocity: np.ndarray = fld(MAP_F32)
    mask: np.ndarray = fld(MAP_F32, doc="mask probability")
    mask_low: float = fld(Float(0.0, 1.0), default=0.5, doc="the model's mask reading: ruled out at or under this")
    mask_high: float = fld(Float(0.0, 1.0), default=0.5, doc="the model's mask reading: on the path at or over this")


@dataclass(frozen=True, eq=False, kw_only=True)
class CorrectReply(Message):
    TYPE: ClassVar[str] = "correct_reply"
    id: str = fld(CORRECTION_ID)
    acks: tuple[Ack, ...] = fld(List(Nested(Ack), MAX_ENVS_PER_REQUEST))
    inference_ms: float = fld(Float(0.0), default=0.0, doc="time in the model call")
    received_stamp: float = fld(STAMP, default=0.0)
    published_stamp: float = fld(STAMP, default=0.0)
    batch: int = fld(Int(1, 4096), default=1, doc="requests answered by the same model call")
    previews: tuple[Preview, ...] = fld(List(Nested(Preview), 16), default=())


@dataclass(frozen=True, eq=False, kw_only=True)
class ErrorReply(Message):
    """Sent with ``reply_err`` when a query cannot be answered at all."""

    TYPE: ClassVar[str] = "error"
    error: str = fld(Str(2048, 1))
    field: str = fld(Str(256), default="", doc="the offending field, if any")


@dataclass(frozen=True, eq=False, kw_only=True)
class SceneObject(Message):
    TYPE: ClassVar[str] = "object"
    key: str = fld(Str(64, 1))
    x: float = fld(Float())
    y: float = fld(Float())
    yaw_deg: int = fld(Int(-360, 360))


@dataclass(frozen=True, eq=False, kw_only=True)
class SceneInfo(Message):
    """``lc/env/{env}/scene``: the scene, for pictures and tools (control never uses it for planning)."""

    TYPE: ClassVar[str] = "scene"
    env: int = fld(ENV)
    tick: int = fld(TICK)
    scene_seed: int = fld(SEED)
    size_m: float = fld(SIZE_M)
    objects: tuple[SceneObject, ...] = fld(List(Nested(SceneObject), 16))
    start: tuple[float, float] = fld(Vec(2))
    trajectory: np.ndarray = fld(Arr(("float32",), 2, fixed={1: 2}, max_rows=100_000), doc="(M, 2) positions since reset")


@dataclass(frozen=True, eq=False, kw_only=True)
class ResetRequest(Message):
    """``lc/sim/reset``: new scenes (seed + env) and robots at their first start."""

    TYPE: ClassVar[str] = "reset"
    seed: int | None = fld(Opt(SEED), default=None, doc="base seed; null keeps the current one")
    envs: tuple[int, ...] = fld(List(ENV, MAX_ENVS_PER_REQUEST), default=(), doc="empty: all")


@dataclass(frozen=True, eq=False, kw_only=True)
class ResetReply(Message):
    TYPE: ClassVar[str] = "reset_reply"
    envs: tuple[int, ...] = fld(List(ENV, MAX_ENVS_PER_REQUEST))
    seeds: tuple[int, ...] = fld(List(SEED, MAX_ENVS_PER_REQUEST))


@dataclass(frozen=True, eq=False, kw_only=True)
class CaptureRequest(Message):
    """``lc/sim/capture``: publish camera frames now."""

    TYPE: ClassVar[str] = "capture"
    envs: tuple[int, ...] = fld(List(ENV, MAX_ENVS_PER_REQUEST), default=(), doc="empty: all")


@dataclass(frozen=True, eq=False, kw_only=True)
class EnvList(Message):
    """Reply listing the environments a request touched."""

    TYPE: ClassVar[str] = "envs"
    envs: tuple[int, ...] = fld(List(ENV, MAX_ENVS_PER_REQUEST))


@dataclass(frozen=True, eq=False, kw_only=True)
class GoalRequest(Message):
    """``lc/env/{env}/goal``: set (or with null, remove) the task goal; the reply is the env's Status."""

    TYPE: ClassVar[str] = "goal"
    goal: tuple[float, float] | None = fld(Opt(Vec(2)))


@dataclass(frozen=True, eq=False, kw_only=True)
class ClearRequest(Message):
    """``lc/control/clear``: drop every correction of the listed envs (empty: all); reply EnvList."""

    TYPE: ClassVar[str] = "clear"
    envs: tuple[int, ...] = fld(List(ENV, MAX_ENVS_PER_REQUEST), default=())


@dataclass(frozen=True, eq=False, kw_only=True)
class CostMaps(Message):
    """``lc/env/{env}/costmap``: the maps control plans with now."""

    TYPE: ClassVar[str] = "costmap"
    env: int = fld(ENV)
    size_m: float = fld(SIZE_M)
    goal: np.ndarray = fld(MAP_F32, doc="the directive's masked cost (0 without one)")
    constraint: np.ndarray = fld(MAP_F32, doc="sum of the constraints' position maps")
    collision: np.ndarray = fld(MAP_U8)

    def validate(self) -> None:
        _same_square("costmap", ("goal", self.goal), ("constraint", self.constraint), ("collision", self.collision))


@dataclass(frozen=True, eq=False, kw_only=True)
class Counter(Message):
    TYPE: ClassVar[str] = "counter"
    name: str = fld(Str(256, 1))
    value: int = fld(Int(0))


@dataclass(frozen=True, eq=False, kw_only=True)
class Stats(Message):
    """``lc/stats/{entity}/{instance}``: a service's counters (bad input per key, work done)."""

    TYPE: ClassVar[str] = "stats"
    entity: str = fld(Str(choices=SERVICES))
    instance: str = fld(Str(64, 1))
    uptime_s: float = fld(Float(0.0))
    counters: tuple[Counter, ...] = fld(List(Nested(Counter), 1024))

    def counter(self, name: str) -> int:
        return sum(c.value for c in self.counters if c.name == name)


# what each key carries: (payload of a put or of a get's query, payload of the reply)
KEY_MESSAGES: dict[str, tuple[type[Message] | None, type[Message] | None]] = {
    "state": (EnvState, None),
    "camera": (CameraFrame, None),
    "observation": (Observation, None),
    "cmd": (Command, None),
    "lcost": (LanguageCostMsg, None),
    "status": (Status, Status),
    "scene": (None, SceneInfo),
    "goal": (GoalRequest, Status),
    "costmap": (None, CostMaps),
    "correct": (CorrectRequest, CorrectReply),
    "reset": (ResetRequest, ResetReply),
    "capture": (CaptureRequest, EnvList),
    "clear": (ClearRequest, EnvList),
    "latest": (None, Observation),
    "alive": (None, None),
    "stats": (None, Stats),
}

MESSAGES: dict[str, type[Message]] = {
    cls.TYPE: cls
    for cls in (EnvState, CameraFrame, Observation, Command, LanguageCostMsg, CorrectionInfo, Status, CorrectRequest, Ack,
                Preview, CorrectReply, ErrorReply, SceneObject, SceneInfo, ResetRequest, ResetReply, CaptureRequest, EnvList,
                GoalRequest, ClearRequest, CostMaps, Counter, Stats)
}


def decode_any(data: bytes) -> Message:
    """Decode a payload of any known type (by its ``t`` tag)."""
    obj = unpack(data)
    if not isinstance(obj, dict):
        raise ProtocolError("payload", f"expected a map, got {_tname(obj)}")
    t = obj.get("t")
    if not isinstance(t, str) or t not in MESSAGES:
        raise ProtocolError("t", f"unknown message type {t!r}")
    return MESSAGES[t].decode(data)


def expect_empty(payload: bytes | None, what: str) -> None:
    """Queryables that take no payload reject one, so a client bug is not silently ignored."""
    if payload:
        raise ProtocolError("payload", f"{what} takes no payload, got {len(payload)} bytes")


def to_plain(msg: Message, arrays: Callable[[np.ndarray], Any] | None = None) -> dict[str, Any]:
    """A JSON-friendly dict of a message (arrays summarised by shape and dtype unless ``arrays`` is given)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(msg):
        v = getattr(msg, f.name)
        out[f.name] = _plain(v, arrays)
    return out


def _plain(v: Any, arrays: Callable[[np.ndarray], Any] | None) -> Any:
    if isinstance(v, Message):
        return to_plain(v, arrays)
    if isinstance(v, np.ndarray):
        return arrays(v) if arrays else {"dtype": v.dtype.name, "shape": list(v.shape)}
    if isinstance(v, tuple):
        return [_plain(x, arrays) for x in v]
    return v
