"""docs/protocol.md says what the protocol module does: its keys, fields, examples and variables."""

from __future__ import annotations

import base64
import dataclasses
import json
import re
from pathlib import Path

import msgpack
import pytest

from langcost.stack import configs as C
from langcost.stack import protocol as P

DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"
TEXT = DOC.read_text()


def sections() -> dict[str, str]:
    parts = re.split(r"^### `(\w+)`\s*$", TEXT, flags=re.M)
    return {parts[i]: parts[i + 1].split("\n## ")[0] for i in range(1, len(parts), 2)}


def test_every_key_has_a_section_with_its_template_and_a_parsing_example() -> None:
    secs = sections()
    assert set(secs) == set(P.KEY_TEMPLATES)
    for name, body in secs.items():
        tmpl = re.search(r"^\* template: `([^`]+)`", body, re.M)
        ex = re.search(r"^\* example key: `([^`]+)`", body, re.M)
        assert tmpl and tmpl.group(1) == P.KEY_TEMPLATES[name], name
        assert ex, name
        P.parse_key(name, ex.group(1))
        assert P.which_key(ex.group(1)) == name


def test_the_key_table_matches_the_templates() -> None:
    rows = re.findall(r"^\| (\w+) \| `([^`]+)` \| `([^`]+)` \|", TEXT, re.M)
    assert {r[0] for r in rows} == set(P.KEY_TEMPLATES)
    for name, tmpl, example in rows:
        assert tmpl == P.KEY_TEMPLATES[name]
        P.parse_key(name, example)


def _bytes(v: object) -> object:
    if isinstance(v, str) and v.startswith("base64:"):
        return base64.b64decode(v[len("base64:"):])
    if isinstance(v, dict):
        return {k: _bytes(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_bytes(x) for x in v]
    return v


EXAMPLES = re.findall(r"^```json (payload|reply) (\w+)\n(.*?)^```", TEXT, re.M | re.S)


def test_there_are_examples_for_the_keys_with_payloads() -> None:
    covered = {name for _, name, _ in EXAMPLES}
    want = {n for n, (req, rep) in P.KEY_MESSAGES.items() if (req or rep) and n not in ("latest",)}
    assert want <= covered | {"error"}, want - covered


@pytest.mark.parametrize("label,name,body", EXAMPLES, ids=[f"{a}-{b}" for a, b, _ in EXAMPLES])
def test_documented_examples_decode(label: str, name: str, body: str) -> None:
    obj = _bytes(json.loads(body))
    if name == "error":
        cls = P.ErrorReply
    else:
        req, rep = P.KEY_MESSAGES[name]
        cls = req if label == "payload" else rep
    assert cls is not None and obj["t"] == cls.TYPE
    data = msgpack.packb(obj, use_bin_type=True)
    msg = cls.decode(data)
    assert msgpack.unpackb(msg.encode(), raw=False) == msgpack.unpackb(data, raw=False)


def test_field_tables_list_exactly_the_fields() -> None:
    for m in re.finditer(r"\*\*(\w+)\*\*(?: \(`t` = `(\w+)`\))?[.:]?[^\n]*\n\n(\| field \|.*?)\n\n", TEXT, re.S):
        cls_name, table = m.group(1), m.group(3)
        cls = next(c for c in P.MESSAGES.values() if c.__name__ == cls_name)
        listed = re.findall(r"^\| `(\w+)` \|", table, re.M)
        assert listed == [f.name for f in dataclasses.fields(cls)], cls_name
    documented = set(re.findall(r"\*\*(\w+)\*\*", TEXT))
    assert {c.__name__ for c in P.MESSAGES.values()} <= documented


def test_variable_table_matches_the_configs() -> None:
    rows = dict(re.findall(r"^\| `(LC_[A-Z0-9_]+)` \| ([^|]+) \|", TEXT, re.M))
    want = {}
    for sec, cls in (("zenoh", C.ZenohConfig), ("router", C.RouterConfig), ("sim", C.SimConfig),
                     ("perception", C.PerceptionConfig), ("inference", C.InferenceConfig), ("control", C.ControlConfig)):
        for f in dataclasses.fields(cls):
            d = f.default
            want[C.env_var(sec, f.name)] = "(empty)" if d == "" else str(d).lower() if isinstance(d, bool) else str(d)
    assert {k: v.strip() for k, v in rows.items()} == want


def test_entity_codes_are_documented() -> None:
    for e in P.ENTITIES:
        assert f"| `{e}` |" in TEXT
