"""Who may do what on the stack's keys: each service and role, and zenoh's ``access_control`` section from it.

Every grant names templates of :data:`langcost.stack.protocol.KEY_TEMPLATES`, so the router's rules
follow the protocol: a key added there is denied to everyone until a principal is granted it here.
A principal is a certificate's common name (``langcost.stack.secure`` issues one per name below); the
router matches it with ``cert_common_names`` and denies whatever no rule allows (``default_permission``
deny). What each grant allows, as zenoh's message types (``flows`` seen from the router):

* ``publishes``: put/delete in from it, and the matching subscribers' declarations out to it;
* ``subscribes``: its subscriber declarations in, put/delete out to it;
* ``serves``: its queryable declarations and replies in, queries out to it;
* ``asks``: its queries in, replies and the matching queryables' declarations out to it;
* ``tokens``: its liveliness tokens ``lc/alive/{entity}/*`` in.

Everyone may watch and query liveliness (``lc/alive/*/*``): it is how a client finds the live envs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from langcost.stack import protocol

ALIVE = protocol.pattern("alive")  # every lc/alive/{entity}/{instance} token


def keys(*names: str) -> tuple[str, ...]:
    """Key expressions matching every instance of the templates ``names`` (``lc/env/*/state``)."""
    return tuple(protocol.pattern(n) for n in names)


def stats_of(entity: str) -> str:
    return protocol.pattern("stats", entity=entity)


@dataclass(frozen=True)
class Grants:
    """What one principal may do; each field holds key expressions (``keys(...)``), tokens hold entity codes."""

    publishes: tuple[str, ...] = ()
    subscribes: tuple[str, ...] = ()
    serves: tuple[str, ...] = ()
    asks: tuple[str, ...] = ()
    tokens: tuple[str, ...] = ()

    def __or__(self, other: Grants) -> Grants:
        def merged(a: tuple[str, ...], b: tuple[str, ...]) -> tuple[str, ...]:
            return tuple(dict.fromkeys(a + b))

        return Grants(
            *(merged(getattr(self, f), getattr(other, f)) for f in ("publishes", "subscribes", "serves", "asks")),
            tokens=merged(self.tokens, other.tokens),
        )

    def may_ask(self, key_expr: str) -> bool:
        """Whether a query on ``key_expr`` is allowed (a rule's key must include it, as zenoh checks)."""
        return any(includes(k, key_expr) for k in self.asks)


@dataclass(frozen=True)
class Principal:
    name: str  # the certificate's common name
    kind: str  # "service" or "role"
    grants: Grants
    about: str


# The requests a role may be refused, as the error names them: what the viewer role may not ask.
REQUESTS = {
    "correct": "say corrections",
    "goal": "set goals",
    "clear": "clear corrections",
    "remove": "remove corrections",
    "reset": "reset scenes",
    "stats": "read the services' counters",
}

_VIEWER = Grants(subscribes=keys("state", "status"), asks=keys("status", "scene", "costmap"))
_OPERATOR = Grants(
    subscribes=keys("state", "camera", "observation", "cmd", "lcost", "status"),
    asks=keys("status", "scene", "costmap", "latest", *REQUESTS),
)

PRINCIPALS: dict[str, Principal] = {
    p.name: p
    for p in (
        Principal("router", "service", Grants(serves=(stats_of("router"),), tokens=("router",)), "the zenoh router"),
        Principal(
            "sim",
            "service",
            Grants(
                publishes=keys("state", "camera"),
                subscribes=keys("cmd"),
                serves=keys("scene", "reset", "capture") + (stats_of("sim"),),
                tokens=("sim", "env"),
            ),
            "the simulator",
        ),
        Principal(
            "perception",
            "service",
            Grants(
                publishes=keys("observation"),
                subscribes=keys("camera", "state"),
                serves=keys("latest") + (stats_of("perception"),),
                asks=keys("capture"),
                tokens=("perception",),
            ),
            "collision masks from camera frames",
        ),
        Principal(
            "inference",
            "service",
            Grants(
                publishes=keys("lcost"),
                subscribes=keys("observation", "state"),
                serves=keys("correct") + (stats_of("inference"),),
                asks=keys("latest"),
                tokens=("inference",),
            ),
            "the model: corrections to cost maps",
        ),
        Principal(
            "control",
            "service",
            Grants(
                publishes=keys("cmd", "status"),
                subscribes=keys("state", "observation", "lcost"),
                serves=keys("goal", "clear", "remove", "status", "costmap") + (stats_of("control"),),
                asks=keys("latest", "correct"),  # a kept correction is grounded again after a reset
                tokens=("control",),
            ),
            "the planner",
        ),
        Principal("web", "service", _OPERATOR | Grants(tokens=("viewer",)), "the web viewer (says for its users)"),
        Principal(
            "web-viewer",
            "service",
            _VIEWER | Grants(subscribes=keys("camera"), asks=keys("latest"), tokens=("viewer",)),
            "the web viewer of a read-only page (`langcost up --viewer-role viewer`): it shows, it cannot say",
        ),
        Principal("operator", "role", _OPERATOR, "a person correcting the robots"),
        Principal("viewer", "role", _VIEWER, "a person watching"),
    )
}
ROLES = tuple(n for n, p in PRINCIPALS.items() if p.kind == "role")
# compose service -> its certificate's name (the web viewer's is not "viewer": that is the read-only role)
SERVICE_PRINCIPAL = {"viewer": "web"}


def principal_of(service: str) -> str:
    """The certificate a compose service (or a shard of one, ``sim-2``) connects with."""
    base = service.split("-", 1)[0]
    name = SERVICE_PRINCIPAL.get(base, base)
    if name not in PRINCIPALS:
        raise ValueError(f"no certificate for service {service!r} (known: {', '.join(PRINCIPALS)})")
    return name


def denial(role: str, request: str) -> str:
    """The error a role gets for a request it may not make (``request``: a REQUESTS key)."""
    return f"access denied: the {role} role may not {REQUESTS[request]} ({protocol.pattern(request)})"


def includes(outer: str, inner: str) -> bool:
    """Whether key expression ``outer`` matches every key ``inner`` matches (``*`` one chunk, ``**`` any)."""
    a, b = outer.split("/"), inner.split("/")

    def inc(i: int, j: int) -> bool:
        if i == len(a):
            return j == len(b)
        if a[i] == "**":
            return any(inc(i + 1, k) for k in range(j, len(b) + 1))
        if j == len(b) or b[j] == "**":
            return False
        return (a[i] == "*" or a[i] == b[j]) and inc(i + 1, j + 1)

    return inc(0, 0)


def template_of(key_expr: str) -> str:
    """The name of the key template ``key_expr`` belongs to (``lc/stats/sim/*`` -> ``stats``)."""
    return next(n for n in protocol.KEY_TEMPLATES if includes(protocol.pattern(n), key_expr))


def _rules(name: str, g: Grants) -> list[dict[str, Any]]:
    tokens = tuple(protocol.pattern("alive", entity=e) for e in g.tokens)
    # zenoh checks a query against its key expression as sent: a get on lc/stats/*/* reaches the sim only
    # if the sim may receive queries on all of lc/stats/*/* (it still answers only on its own keys)
    asked = tuple(dict.fromkeys(protocol.pattern(template_of(k)) for k in g.serves))
    spec = [
        ("publish", g.publishes, [("ingress", ["put", "delete"]), ("egress", ["declare_subscriber"])]),
        ("subscribe", g.subscribes, [("ingress", ["declare_subscriber"]), ("egress", ["put", "delete"])]),
        ("serve", g.serves, [("ingress", ["declare_queryable", "reply"])]),
        ("asked", asked, [("egress", ["query"])]),
        ("ask", g.asks, [("ingress", ["query"]), ("egress", ["reply", "declare_queryable"])]),
        ("token", tokens, [("ingress", ["liveliness_token"])]),
    ]
    out = []
    for verb, key_exprs, flows in spec:
        if not key_exprs:
            continue
        for flow, messages in flows:
            out.append(
                {
                    "id": f"{name}-{verb}-{flow}",
                    "permission": "allow",
                    "flows": [flow],
                    "messages": messages,
                    "key_exprs": list(key_exprs),
                }
            )
    return out


def access_control() -> dict[str, Any]:
    """zenoh's ``access_control`` section for the router: each principal's grants, everything else denied."""
    rules: list[dict[str, Any]] = [
        {
            "id": "everyone-liveliness",
            "permission": "allow",
            "flows": ["ingress", "egress"],
            "messages": ["liveliness_token", "declare_liveliness_subscriber", "liveliness_query"],
            "key_exprs": [ALIVE],
        }
    ]
    subjects, policies = [], []
    for name, p in PRINCIPALS.items():
        own = _rules(name, p.grants)
        rules += own
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"id": name, "subjects": [name], "rules": ["everyone-liveliness"] + [r["id"] for r in own]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def table() -> list[tuple[str, str, str, str, str, str]]:
    """(principal, publishes, subscribes, serves, asks, tokens) per principal, templates by name: docs/stack.md's."""

    def names(key_exprs: tuple[str, ...]) -> str:
        out = []
        for k in key_exprs:
            name = template_of(k)
            out.append(name if k == protocol.pattern(name) else f"{name} ({k.split('/')[2]})")
        return ", ".join(out) or "-"

    return [
        (
            f"{n} ({p.kind})",
            names(p.grants.publishes),
            names(p.grants.subscribes),
            names(p.grants.serves),
            names(p.grants.asks),
            ", ".join(p.grants.tokens) or "-",
        )
        for n, p in PRINCIPALS.items()
    ]


def markdown_table() -> str:
    """:func:`table` as the Markdown table docs/stack.md shows (a test keeps the two equal)."""
    cols = ("principal", "publishes", "subscribes", "answers", "asks", "liveliness tokens")
    rows = [cols, ("---",) * len(cols), *table()]
    return "\n".join("| " + " | ".join(r) + " |" for r in rows)
