"""The codec: strict field specs, the Message base and msgpack decoding with size limits.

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
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import msgpack
import numpy as np

SCHEMA_VERSION = 1

MAX_ENV_ID = 65_535
MAX_ENVS_PER_REQUEST = 4_096
MAX_TEXT_CHARS = 4_096  # the wire limit; the model's own limit (validate_text) is tighter
MAX_ARRAY_SIDE = 2_048
MAX_PAYLOAD_BYTES = 64 * 1024 * 1024
MAX_LIST = 4_096

MessageT = TypeVar("MessageT", bound="Message")


class ProtocolError(ValueError):
    """A payload or key that does not follow the protocol; ``field`` names what is wrong."""

    def __init__(self, field_name: str, problem: str) -> None:
        self.field = field_name
        self.problem = problem
        super().__init__(f"{field_name}: {problem}")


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
        self.doc = (
            "finite float"
            + (f" {'>' if lo_open else '>='} {lo}" if lo is not None else "")
            + (f" <= {hi}" if hi is not None else "")
        )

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
    def __init__(
        self, max_len: int = 256, min_len: int = 0, choices: Sequence[str] | None = None, regex: str | None = None
    ) -> None:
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
            raise ProtocolError(
                path,
                f"expected a list of {self.n} numbers, got {_tname(v)}"
                + (f" of length {len(v)}" if isinstance(v, (list, tuple)) else ""),
            )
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

    def __init__(
        self,
        dtypes: Sequence[str],
        ndim: int,
        fixed: dict[int, int] | None = None,
        square: bool = False,
        max_side: int = MAX_ARRAY_SIDE,
        min_side: int = 1,
        max_rows: int | None = None,
    ) -> None:
        self.dtypes = tuple(dtypes)
        self.ndim = ndim
        self.fixed = fixed or {}
        self.square = square
        self.max_side, self.min_side = max_side, min_side
        self.max_rows = max_rows
        dims = [
            str(self.fixed[i]) if i in self.fixed else ("M" if max_rows is not None else "H") if i == 0 else "W"
            for i in range(ndim)
        ]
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
        if not isinstance(shape, list) or not all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape
        ):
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


def fld(
    spec: Spec, default: Any = dataclasses.MISSING, default_factory: Any = dataclasses.MISSING, doc: str = ""
) -> Any:
    """A dataclass field carrying its wire spec (and a one-line description for the docs)."""
    kw: dict[str, Any] = {"metadata": {"spec": spec, "doc": doc}}
    if default is not dataclasses.MISSING:
        kw["default"] = default
    if default_factory is not dataclasses.MISSING:
        kw["default_factory"] = default_factory
    return field(**kw)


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
    def from_wire(cls: type[MessageT], d: Any, path: str | None = None) -> MessageT:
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
    def decode(cls: type[MessageT], data: bytes | bytearray | memoryview) -> MessageT:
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

    def replace(self: MessageT, **changes: Any) -> MessageT:
        return dataclasses.replace(self, **changes)


def _same_square(path: str, *arrays: tuple[str, np.ndarray]) -> None:
    shapes = {name: a.shape[:2] for name, a in arrays}
    if len(set(shapes.values())) != 1:
        raise ProtocolError(path, f"maps differ in size: {shapes}")
    first = next(iter(shapes.values()))
    if first[0] != first[1]:
        raise ProtocolError(path, f"maps must be square, got {list(first)}")
