"""Service configs from LC_* variables, zenoh configuration, compose.yaml and its start order."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from langcost.config import Algorithm1Config, FrankaConfig, PlannerConfig, WorldConfig
from langcost.config.stack import (
    PREFIXES,
    ControlConfig,
    InferenceConfig,
    PerceptionConfig,
    RouterConfig,
    SimConfig,
    ViewerConfig,
    ZenohConfig,
    load,
    parse_env_list,
)
from langcost.stack.compose import ServiceSpec, load_compose, local_argv, localize, start_order
from langcost.stack.session import config_dict, zenoh_config

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = {
    "zenoh": ZenohConfig,
    "router": RouterConfig,
    "sim": SimConfig,
    "perception": PerceptionConfig,
    "inference": InferenceConfig,
    "control": ControlConfig,
    "viewer": ViewerConfig,
    "world": WorldConfig,
    "planner": PlannerConfig,
    "algo": Algorithm1Config,
    "franka": FrankaConfig,
}


def test_configs_from_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("LC_SIM_ENVS", "16")
    monkeypatch.setenv("LC_SIM_WORLD", "franka")
    monkeypatch.setenv("LC_ZENOH_CONNECT", "tcp/10.0.0.2:7447, tls/router:7448")
    cfg = load(SimConfig, "sim", seed=3)
    assert (cfg.envs, cfg.world, cfg.seed) == (16, "franka", 3)
    assert load(SimConfig, "sim", envs=2).envs == 2  # flags win over the environment
    assert config_dict(load(ZenohConfig, "zenoh"), "client")["connect/endpoints"] == [
        "tcp/10.0.0.2:7447",
        "tls/router:7448",
    ]


@pytest.mark.parametrize(
    "cls,kw,field",
    [
        (SimConfig, {"world": "3d"}, "world"),
        (SimConfig, {"envs": 0}, "envs"),
        (SimConfig, {"watchdog_ticks": 0}, "watchdog_ticks"),
        (SimConfig, {"instance": "a b"}, "instance"),
        (InferenceConfig, {"cost_px": 4}, "cost_px"),
        (InferenceConfig, {"world": "mars"}, "world"),
        (ControlConfig, {"envs": "0-x"}, "envs"),
        (ControlConfig, {"lcost_queue": 0}, "lcost_queue"),
        (PerceptionConfig, {"height_threshold_m": 0.0}, "height_threshold_m"),
        (ZenohConfig, {"connect": "localhost"}, "connect"),
        (ZenohConfig, {"user": "alice"}, "user"),
        (ZenohConfig, {"tls_cert": "c.pem"}, "tls_key"),
    ],
)
def test_bad_config_names_the_field(cls: type, kw: dict, field: str) -> None:
    with pytest.raises(ValueError, match=f"^{field}"):
        cls(**kw)


def test_bad_environment_value_names_the_variable(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("LC_SIM_ENVS", "many")
    with pytest.raises(ValueError, match="LC_SIM_ENVS"):
        load(SimConfig, "sim")


def test_env_lists() -> None:
    assert parse_env_list("0-2, 5,7-7") == [0, 1, 2, 5, 7]
    assert parse_env_list("") == []
    with pytest.raises(ValueError, match="envs"):
        parse_env_list("3-1")


def test_zenoh_defaults_are_loopback_with_scouting_off() -> None:
    zc = ZenohConfig()
    r = config_dict(zc, "router")
    c = config_dict(zc, "client")
    assert r["mode"] == "router" and r["listen/endpoints"] == ["tcp/127.0.0.1:7447"]
    assert c["mode"] == "client" and c["connect/endpoints"] == ["tcp/127.0.0.1:7447"] and c["listen/endpoints"] == []
    for d in (r, c):
        assert d["scouting/multicast/enabled"] is False and d["scouting/gossip/enabled"] is False
        assert not any(k.startswith("transport/auth") for k in d)
    zenoh_config(zc, "client")  # zenoh accepts every path


def test_zenoh_auth_and_tls() -> None:
    zc = ZenohConfig(
        user="alice",
        password="secret",
        tls_root_ca="ca.pem",
        tls_cert="c.pem",
        tls_key="k.pem",
        tls_mtls=True,
        lease_ms=2000,
        connect="tls/robot-lab:7447",
    )
    c = config_dict(zc, "client")
    assert c["transport/auth/usrpwd/user"] == "alice" and c["transport/auth/usrpwd/password"] == "secret"
    assert c["transport/link/tls/connect_certificate"] == "c.pem" and c["transport/link/tls/enable_mtls"] is True
    assert c["transport/link/tx/lease"] == 2000
    r = config_dict(ZenohConfig(dictionary_file="users.txt", tls_cert="s.pem", tls_key="s.key"), "router")
    assert (
        r["transport/auth/usrpwd/dictionary_file"] == "users.txt"
        and r["transport/link/tls/listen_private_key"] == "s.key"
    )
    zenoh_config(zc, "client")
    assert zc.redacted()["password"] == "***"
    with pytest.raises(ValueError, match="mode"):
        config_dict(zc, "satellite")


def test_compose_file_maps_onto_the_typed_configs() -> None:
    specs = load_compose(ROOT / "compose.yaml")
    assert [s.name for s in specs][0] == "router"
    assert {s.name for s in specs} == {"router", "sim", "perception", "inference", "control", "viewer"}
    fields = {f"{PREFIXES[svc]}_{f.name}".upper() for svc, cls in CONFIGS.items() for f in dataclasses.fields(cls)}
    for s in specs:
        assert s.command[:2] == ["langcost", s.name]
        for var in s.environment:
            assert var in fields, f"compose.yaml: {s.name} sets {var}, which no config reads"
        for svc, cls in CONFIGS.items():  # every value parses into its config
            pre = PREFIXES[svc] + "_"
            kw = {k[len(pre) :].lower(): v for k, v in s.environment.items() if k.startswith(pre)}
            if kw:
                types = {f.name: f.type for f in dataclasses.fields(cls)}
                conv = {"int": int, "float": float, "str": str, "bool": lambda x: x.lower() in ("1", "true")}
                cls(**{k: conv[str(types[k])](v) for k, v in kw.items()})
    order = [s.name for s in specs]
    for s in specs:
        assert all(order.index(d) < order.index(s.name) for d in s.depends_on)


def test_start_order_and_cycles(tmp_path: Path) -> None:
    a, b, c = (
        ServiceSpec("a", ["x"], {}, ["b"]),
        ServiceSpec("b", ["x"], {}, []),
        ServiceSpec("c", ["x"], {}, ["a", "b"]),
    )
    assert [s.name for s in start_order([c, a, b])] == ["b", "a", "c"]
    with pytest.raises(ValueError, match="cycle"):
        start_order([ServiceSpec("a", ["x"], {}, ["b"]), ServiceSpec("b", ["x"], {}, ["a"])])
    bad = tmp_path / "compose.yaml"
    bad.write_text("services:\n  sim:\n    command: [langcost, sim]\n    depends_on: [nowhere]\n")
    with pytest.raises(ValueError, match="nowhere"):
        load_compose(bad)
    bad.write_text("services: [1, 2]\n")
    with pytest.raises(ValueError, match="services"):
        load_compose(bad)


def test_localize_rewrites_endpoints_to_loopback() -> None:
    router = ServiceSpec("router", ["langcost", "router"], {"LC_ZENOH_LISTEN": "tcp/0.0.0.0:7447"})
    sim = ServiceSpec("sim", ["langcost", "sim"], {"LC_ZENOH_CONNECT": "tcp/router:7447", "LC_SIM_ENVS": "4"})
    assert localize(router, 7500)["LC_ZENOH_LISTEN"] == "tcp/127.0.0.1:7500"
    env = localize(sim, 7500, {"LC_SIM_ENVS": "16"})
    assert (
        env["LC_ZENOH_CONNECT"] == "tcp/127.0.0.1:7500" and env["LC_SIM_ENVS"] == "16" and "LC_ZENOH_LISTEN" not in env
    )
    viewer = ServiceSpec("viewer", ["langcost", "viewer"], {"LC_VIEWER_HOST": "0.0.0.0", "LC_VIEWER_PORT": "8700"})
    env = localize(viewer, 7500, {"LC_VIEWER_PORT": "8701"})
    assert env["LC_VIEWER_HOST"] == "127.0.0.1" and env["LC_VIEWER_PORT"] == "8701"  # a local page stays on loopback
    assert local_argv(["langcost", "sim"])[1:] == ["-m", "langcost.cli", "sim"]
    assert local_argv(["lc-client", "alive"])[1:] == ["-m", "services.client", "alive"]
