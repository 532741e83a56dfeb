"""docs/protocol.md says what the protocol module does: its keys, fields, examples and variables."""

from __future__ import annotations

import base64
import dataclasses
import json
import math
import re
from pathlib import Path

import msgpack
import pytest

from langcost.config import stack as configs
from langcost.stack import protocol

DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"
TEXT = DOC.read_text()


def sections() -> dict[str, str]:
    parts = re.split(r"^### `(\w+)`\s*$", TEXT, flags=re.M)
    return {parts[i]: parts[i + 1].split("\n## ")[0] for i in range(1, len(parts), 2)}


def test_every_key_has_a_section_with_its_template_and_a_parsing_example() -> None:
    secs = sections()
    assert set(secs) == set(protocol.KEY_TEMPLATES)
    for name, body in secs.items():
        tmpl = re.search(r"^\* template: `([^`]+)`", body, re.M)
        ex = re.search(r"^\* example key: `([^`]+)`", body, re.M)
        assert tmpl and tmpl.group(1) == protocol.KEY_TEMPLATES[name], name
        assert ex, name
        protocol.parse_key(name, ex.group(1))
        assert protocol.which_key(ex.group(1)) == name


def test_the_key_table_matches_the_templates() -> None:
    rows = re.findall(r"^\| (\w+) \| `([^`]+)` \| `([^`]+)` \|", TEXT, re.M)
    assert {r[0] for r in rows} == set(protocol.KEY_TEMPLATES)
    for name, tmpl, example in rows:
        assert tmpl == protocol.KEY_TEMPLATES[name]
        protocol.parse_key(name, example)


def _bytes(v: object) -> object:
    if isinstance(v, str) and v.startswith("base64:"):
        return base64.b64decode(v[len("base64:") :])
    if isinstance(v, dict):
        return {k: _bytes(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_bytes(x) for x in v]
    return v


EXAMPLES = re.findall(r"^```json (payload|reply) (\w+)\n(.*?)^```", TEXT, re.M | re.S)


def test_there_are_examples_for_the_keys_with_payloads() -> None:
    covered = {name for _, name, _ in EXAMPLES}
    want = {n for n, (req, rep) in protocol.KEY_MESSAGES.items() if (req or rep) and n not in ("latest",)}
    assert want <= covered | {"error"}, want - covered


@pytest.mark.parametrize("label,name,body", EXAMPLES, ids=[f"{a}-{b}" for a, b, _ in EXAMPLES])
def test_documented_examples_decode(label: str, name: str, body: str) -> None:
    obj = _bytes(json.loads(body))
    if name == "error":
        cls = protocol.ErrorReply
    else:
        req, rep = protocol.KEY_MESSAGES[name]
        cls = req if label == "payload" else rep
    assert cls is not None and obj["t"] == cls.TYPE
    data = msgpack.packb(obj, use_bin_type=True)
    msg = cls.decode(data)
    assert msgpack.unpackb(msg.encode(), raw=False) == msgpack.unpackb(data, raw=False)


def test_field_tables_list_exactly_the_fields() -> None:
    for m in re.finditer(r"\*\*(\w+)\*\*(?: \(`t` = `(\w+)`\))?[.:]?[^\n]*\n\n(\| field \|.*?)\n\n", TEXT, re.S):
        cls_name, table = m.group(1), m.group(3)
        cls = next(c for c in protocol.MESSAGES.values() if c.__name__ == cls_name)
        listed = re.findall(r"^\| `(\w+)` \|", table, re.M)
        assert listed == [f.name for f in dataclasses.fields(cls)], cls_name
    documented = set(re.findall(r"\*\*(\w+)\*\*", TEXT))
    assert {c.__name__ for c in protocol.MESSAGES.values()} <= documented


def test_variable_table_matches_the_configs() -> None:
    rows = dict(re.findall(r"^\| `(LC_[A-Z0-9_]+)` \| ([^|]+) \|", TEXT, re.M))
    want = {}
    for sec, cls in (
        ("zenoh", configs.ZenohConfig),
        ("router", configs.RouterConfig),
        ("sim", configs.SimConfig),
        ("perception", configs.PerceptionConfig),
        ("inference", configs.InferenceConfig),
        ("control", configs.ControlConfig),
        ("viewer", configs.ViewerConfig),
        ("restart", configs.RestartConfig),
        ("client", configs.ClientConfig),
    ):
        for f in dataclasses.fields(cls):
            d = f.default
            want[configs.env_var(sec, f.name)] = (
                "(empty)" if d == "" else str(d).lower() if isinstance(d, bool) else str(d)
            )
    assert {k: v.strip() for k, v in rows.items()} == want


def test_entity_codes_are_documented() -> None:
    for e in protocol.ENTITIES:
        assert f"| `{e}` |" in TEXT


# ---- field tables: every row means something, and its type is what the codec accepts --------------------------

FIELD_TABLES = re.findall(r"^\| field \| type \| meaning \|\n\| --- \| --- \| --- \|\n((?:\|.*\|\n)+)", TEXT, re.M)


def test_every_field_row_has_a_meaning() -> None:
    rows = [r for table in FIELD_TABLES for r in table.splitlines()]
    assert len(rows) >= sum(len(dataclasses.fields(c)) for c in protocol.MESSAGES.values())
    for row in rows:
        cells = [c.strip() for c in row.strip().strip("|").split(" | ")]
        assert len(cells) == 3 and re.fullmatch(r"`\w+`", cells[0]), row
        assert cells[1] and cells[2], f"a field row without a type or a meaning: {row}"


def doc_type(spec: protocol.Spec) -> str:
    """The type column as the doc's *Types* section writes it for a spec."""
    if isinstance(spec, protocol.Opt):
        return f"null or {doc_type(spec.inner)}"
    if isinstance(spec, protocol.List):
        return f"list (at most {spec.max_len}) of {doc_type(spec.inner)}"
    if isinstance(spec, protocol.Nested):
        return spec.cls.__name__
    if isinstance(spec, protocol.Vec):
        return f"[{spec.n} numbers (int or float), finite]"
    if isinstance(spec, protocol.Bool):
        return "bool"
    if isinstance(spec, protocol.Int):
        return f"int in [{spec.lo}, {spec.hi}]"
    if isinstance(spec, protocol.Float):
        out = "number (int or float), finite"
        if spec.lo is not None and spec.hi is not None:
            return out + f", in {'(' if spec.lo_open else '['}{spec.lo}, {spec.hi}]"
        if spec.lo is not None:
            return out + f", {'>' if spec.lo_open else '>='} {spec.lo}"
        return out + (f", <= {spec.hi}" if spec.hi is not None else "")
    if isinstance(spec, protocol.Str):
        if spec.choices:
            return "one of " + ", ".join(f'"{c}"' for c in spec.choices)
        out = f"str, {spec.min_len}-{spec.max_len} chars"
        if spec.regex is not None:
            m = re.fullmatch(r"\^(\[[^\]]+\])\+\$", spec.regex.pattern)
            out += f" of `{m.group(1)}`" if m else f" matching `{spec.regex.pattern}`"
        return out
    if isinstance(spec, protocol.Arr):
        first = "M" if spec.max_rows is not None else "H"
        dims = [str(spec.fixed[i]) if i in spec.fixed else first if i == 0 else "W" for i in range(spec.ndim)]
        return f"array {'|'.join(spec.dtypes)} ({', '.join(dims)})"
    raise AssertionError(f"no doc type for {type(spec).__name__}")


def test_field_types_are_what_the_codec_checks() -> None:
    for m in re.finditer(r"\*\*(\w+)\*\*(?: \(`t` = `(\w+)`\))?[.:]?[^\n]*\n\n(\| field \|.*?)\n\n", TEXT, re.S):
        cls = next(c for c in protocol.MESSAGES.values() if c.__name__ == m.group(1))
        specs = cls.specs()
        for name, typ in re.findall(r"^\| `(\w+)` \| ([^|]+) \|", m.group(3), re.M):
            assert typ.strip() == doc_type(specs[name]), f"{cls.__name__}.{name}"


def _example_cases() -> list[tuple[type[protocol.Message], dict, str, protocol.Spec]]:
    out = []
    for label, name, body in EXAMPLES:
        cls = protocol.ErrorReply if name == "error" else protocol.KEY_MESSAGES[name][0 if label == "payload" else 1]
        assert cls is not None
        obj = _bytes(json.loads(body))
        for f, spec in cls.specs().items():
            out.append((cls, obj, f, spec))
    return out


def _decode(cls: type[protocol.Message], obj: dict, **changes: object) -> protocol.Message:
    return cls.decode(msgpack.packb({**obj, **changes}, use_bin_type=True))


SCALAR_CASES = [c for c in _example_cases() if isinstance(c[3], (protocol.Int, protocol.Float, protocol.Bool))]


def _an_int_in(spec: protocol.Float, v: float) -> int:
    for i in (int(v), math.ceil(v), math.floor(v)):
        if (spec.lo is None or (i > spec.lo if spec.lo_open else i >= spec.lo)) and (spec.hi is None or i <= spec.hi):
            return i
    raise AssertionError(f"no int within the bounds near {v}")


@pytest.mark.parametrize(
    "cls,obj,name,spec", SCALAR_CASES, ids=[f"{c[1]['t']}.{c[2]}-{i}" for i, c in enumerate(SCALAR_CASES)]
)
def test_numbers_take_ints_ints_refuse_floats_and_nothing_takes_bools(
    cls: type[protocol.Message], obj: dict, name: str, spec: protocol.Spec
) -> None:
    """The *Types* rows: a number may be sent as an int, an int never as a float, and a bool is neither."""
    v = obj[name]
    if isinstance(spec, protocol.Float):
        i = _an_int_in(spec, v)
        got = getattr(_decode(cls, obj, **{name: i}), name)
        assert isinstance(got, float) and got == i
        with pytest.raises(protocol.ProtocolError) as e:
            _decode(cls, obj, **{name: float("inf")})
        assert e.value.field == f"{cls.TYPE}.{name}"
    if isinstance(spec, protocol.Int):
        with pytest.raises(protocol.ProtocolError) as e:
            _decode(cls, obj, **{name: float(v)})
        assert e.value.field == f"{cls.TYPE}.{name}"
    if isinstance(spec, protocol.Bool):
        with pytest.raises(protocol.ProtocolError) as e:
            _decode(cls, obj, **{name: int(v)})
    else:
        with pytest.raises(protocol.ProtocolError) as e:
            _decode(cls, obj, **{name: True})
    assert e.value.field == f"{cls.TYPE}.{name}"


def test_the_examples_use_the_documented_env_lists() -> None:
    """The correct example's reply acks exactly its request's envs, in order (one ack per targeted env)."""
    ex = {(label, name): json.loads(body) for label, name, body in EXAMPLES}
    assert [a["env"] for a in ex[("reply", "correct")]["acks"]] == ex[("payload", "correct")]["envs"]
    assert ex[("reply", "correct")]["id"] == ex[("payload", "correct")]["id"]


# ---- code blocks: the session and codec snippets run, the walkthrough compiles ------------------------------

CODE = dict(re.findall(r"^```python (\w+)\n(.*?)^```", TEXT, re.M | re.S))


def run_block(name: str) -> dict:
    ns: dict = {"__name__": f"protocol_md_{name}"}
    exec(compile(CODE[name], f"docs/protocol.md:{name}", "exec"), ns)
    return ns


def test_code_blocks_compile() -> None:
    assert {"session", "codec", "say"} <= set(CODE)
    for name, body in CODE.items():
        compile(body, f"docs/protocol.md:{name}", "exec")


def test_the_session_snippet_is_what_the_project_uses() -> None:
    import zenoh

    from langcost.stack.session import config_dict

    ns = run_block("session")
    assert ns["client_config"]() == config_dict(configs.ZenohConfig(), "client")
    assert ns["client_config"]("tcp/10.0.0.2:7447") == config_dict(
        configs.ZenohConfig(connect="tcp/10.0.0.2:7447"), "client"
    )
    conf = zenoh.Config()  # every path and value is one zenoh 1.x takes
    for path, value in ns["client_config"]().items():
        conf.insert_json5(path, json.dumps(value))


def test_the_documented_msgpack_options_decode_the_documented_examples() -> None:
    assert "use_bin_type=True" in CODE["codec"] and "raw=False" in CODE["codec"]
    ns = run_block("codec")
    for label, name, body in EXAMPLES:
        cls = protocol.ErrorReply if name == "error" else protocol.KEY_MESSAGES[name][0 if label == "payload" else 1]
        assert cls is not None
        fields = _bytes(json.loads(body))
        t = fields.pop("v") and fields.pop("t")
        msg = cls.decode(ns["encode"](t, **fields))  # what the snippet sends, the real codec takes
        assert ns["decode"](msg.encode(), t) == {"v": 1, "t": t, **fields}  # and it reads what a service sends
        with pytest.raises(ValueError):
            ns["decode"](msg.encode(), "not-" + t)


def test_the_array_helpers_match_the_codec() -> None:
    import numpy as np

    ns = run_block("codec")
    cam = next(_bytes(json.loads(b)) for label, n, b in EXAMPLES if n == "camera")
    real = protocol.CameraFrame.decode(msgpack.packb(cam, use_bin_type=True))
    assert np.array_equal(ns["from_array"](cam["rgb"]), real.rgb)
    assert np.array_equal(ns["from_array"](cam["height"]), real.height)
    big = real.height.astype(">f4")  # any byte order goes out little-endian
    cam2 = {**cam, "height": ns["to_array"](big)}
    assert cam2["height"]["data"] == real.height.tobytes()
    assert np.array_equal(protocol.CameraFrame.decode(msgpack.packb(cam2, use_bin_type=True)).height, real.height)


def test_without_the_msgpack_options_messages_do_not_get_through() -> None:
    cam = next(_bytes(json.loads(b)) for label, n, b in EXAMPLES if n == "camera")
    with pytest.raises(protocol.ProtocolError) as e:
        protocol.CameraFrame.decode(msgpack.packb(cam, use_bin_type=False))
    assert e.value.field in ("payload", "camera.rgb.data")
    raw = msgpack.unpackb(protocol.CameraFrame.decode(msgpack.packb(cam, use_bin_type=True)).encode(), raw=True)
    assert b"t" in raw and "t" not in raw


# ---- errors: the documented replies are what a service sends -----------------------------------------------


def _example(label: str, name: str) -> dict:
    return next(_bytes(json.loads(b)) for lb, n, b in EXAMPLES if (lb, n) == (label, name))


class _Query:
    """Enough of a zenoh Query for Service.reply_error."""

    def __init__(self) -> None:
        self.err: bytes | None = None

    def __enter__(self) -> _Query:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def reply_err(self, payload: bytes) -> None:
        self.err = payload


def _error_reply_bytes(err: protocol.ProtocolError) -> bytes:
    from langcost.stack.runtime import Item, Service

    q = _Query()
    Service.reply_error(None, Item("correct", "lc/correct", b"", 0.0, q), err)  # type: ignore[arg-type]
    assert q.err is not None
    return q.err


def test_the_error_example_is_what_inference_sends_for_that_text() -> None:
    req = _example("payload", "correct")
    with pytest.raises(protocol.ProtocolError) as e:
        _decode(protocol.CorrectRequest, req, text="x" * 1048576)
    sent = protocol.ErrorReply.decode(_error_reply_bytes(e.value))
    documented = protocol.ErrorReply.decode(msgpack.packb(_example("reply", "error"), use_bin_type=True))
    assert (sent.error, sent.field) == (documented.error, documented.field)
    assert msgpack.unpackb(_error_reply_bytes(e.value), raw=False) == _example("reply", "error")


def _without(obj: dict, *names: str) -> dict:
    return {k: v for k, v in obj.items() if k not in names}


ERROR_CHANGES = {
    "an empty payload": lambda req: b"",
    '`"v": 2`': lambda req: {**req, "v": 2},
    "no `v`": lambda req: _without(req, "v"),
    '`"t": "goal"`': lambda req: {**req, "t": "goal"},
    'an extra `"extra": 1`, and `"envs": [70000]`': lambda req: {**req, "extra": 1, "envs": [70000]},
    "no `stamp` and no `preview`": lambda req: _without(req, "stamp", "preview"),
    '`"envs": [0, 70000]`': lambda req: {**req, "envs": [0, 70000]},
    '`"envs": [0, 3.0]`': lambda req: {**req, "envs": [0, 3.0]},
    '`"stamp": NaN`': lambda req: {**req, "stamp": float("nan")},
    '`"preview": 0`': lambda req: {**req, "preview": 0},
    '`"id": "a b"`': lambda req: {**req, "id": "a b"},
    "a `text` of 1048576 characters": lambda req: {**req, "text": "x" * 1048576},
}


def test_the_error_examples_are_what_the_codec_reports() -> None:
    table = TEXT.split("| change | field | error |\n| --- | --- | --- |\n", 1)[1].split("\n\n", 1)[0]
    rows = re.findall(r"^\| (.+?) \| `([^`]*)` \| `(.+)` \|$", table, re.M)
    assert {r[0] for r in rows} == set(ERROR_CHANGES)
    req = _example("payload", "correct")
    for change, field, error in rows:
        bad = ERROR_CHANGES[change](req)
        with pytest.raises(protocol.ProtocolError) as e:
            protocol.CorrectRequest.decode(bad if isinstance(bad, bytes) else msgpack.packb(bad, use_bin_type=True))
        sent = protocol.ErrorReply.decode(_error_reply_bytes(e.value))
        assert (sent.field, sent.error) == (field, error), change


def test_the_no_payload_error_is_documented_as_sent() -> None:
    with pytest.raises(protocol.ProtocolError) as e:
        protocol.expect_empty(b"abc", protocol.KEY_TEMPLATES["status"])
    assert e.value.field == "payload"
    assert f"`{str(e.value).replace('3 bytes', 'N bytes')}`" in sections()["status"]


def test_the_error_pseudo_fields_are_documented() -> None:
    errors = TEXT.split("\n## Errors\n", 1)[1].split("\n## ", 1)[0]
    table = errors.split("| path | names |\n| --- | --- |\n", 1)[1].split("\n\n", 1)[0]
    paths = {p for row in table.splitlines() for p in re.findall(r"`([^`]+)`", row.split(" | ")[0])}
    assert {
        "payload",
        "v",
        "t",
        "T.name",
        "T.name[i]",
        "T.name[i].sub",
        "T.name.dtype",
        "T.name.shape",
        "T.name.data",
        "T",
        "key",
        "key.env",
        "key.entity",
        "key.instance",
    } <= paths
    assert "(empty)" in table


# ---- stats: every counter a service increments is documented -----------------------------------------------


def test_every_counter_is_documented() -> None:
    root = DOC.parents[1]
    used = set()
    for base in (root / "services", root / "shared" / "langcost" / "stack"):
        for path in base.rglob("*.py"):
            used |= set(re.findall(r"""counters\.inc\(\s*f?["']([^"'{]+)""", path.read_text()))
    head = "| counter | served by | counts |\n| --- | --- | --- |\n"
    table = sections()["stats"].split(head, 1)[1].split("\n\n", 1)[0]
    documented = set(re.findall(r"^\| `([^`]+)` \|", table, re.M))
    assert {"bad_input", "bad_input:"} <= used
    assert used - {"bad_input:"} | {"bad_input:<key name>"} == documented


def test_the_stats_example_counts_as_a_service_does() -> None:
    names = [c["name"] for c in _example("reply", "stats")["counters"]]
    values = {c["name"]: c["value"] for c in _example("reply", "stats")["counters"]}
    assert names == sorted(names)
    assert values["bad_input"] == sum(v for k, v in values.items() if k.startswith("bad_input:"))


def test_the_key_table_says_what_each_get_sends() -> None:
    rows = re.findall(r"^\| (\w+) \| `[^`]+` \| `[^`]+` \| ([^|]+) \| ([^|]+) \| ([^|]+) \|", TEXT, re.M)
    assert {r[0] for r in rows} == set(protocol.KEY_TEMPLATES)
    for name, kind, payload, reply in rows:
        req, rep = protocol.KEY_MESSAGES[name]
        if "get" in kind or "queryable" in kind:
            want = "none" if req is None else req.__name__
            assert want in payload, f"{name}: a get sends {want}"
        if rep is not None:
            assert reply.strip().startswith(rep.__name__), name


def test_empty_envs_says_which_envs_for_each_key() -> None:
    """One meaning per key, never a bare "all": what the serving service actually takes for an empty list."""
    want = {
        "CorrectRequest": "every env inference holds an observation for",
        "ResetRequest": "every env of the simulator",
        "CaptureRequest": "every env of the simulator",
        "ClearRequest": "every env this control runs",
    }
    for m in re.finditer(r"\*\*(\w+)\*\*(?: \(`t` = `(\w+)`\))?[.:]?[^\n]*\n\n(\| field \|.*?)\n\n", TEXT, re.S):
        if m.group(1) in want:
            row = re.search(r"^\| `envs` \|.*\| (.*) \|$", m.group(3), re.M)
            assert row and f"empty: {want[m.group(1)]}" in row.group(1), m.group(1)
    assert "empty: all" not in TEXT and "every env inference knows" not in TEXT
