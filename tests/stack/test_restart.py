"""compose's restart policies and the back-off / crash-loop rule, without processes."""

from __future__ import annotations

from pathlib import Path

import pytest

from langcost.config.stack import RestartConfig
from langcost.stack.compose import load_compose
from langcost.stack.restart import RestartPolicy, RestartTracker

ROOT = Path(__file__).resolve().parents[2]


def test_policies_parse_as_compose_writes_them() -> None:
    assert RestartPolicy.parse(None) == RestartPolicy("no")
    assert RestartPolicy.parse(False) == RestartPolicy("no")  # YAML's bare `no`
    assert RestartPolicy.parse("on-failure:3") == RestartPolicy("on-failure", 3)
    assert RestartPolicy.parse("Always") == RestartPolicy("always")
    for bad in ("sometimes", "always:2", "on-failure:0", "on-failure:x"):
        with pytest.raises(ValueError, match="^restart: "):
            RestartPolicy.parse(bad)
    on_failure = RestartPolicy("on-failure")
    assert on_failure.wants_restart(1) and on_failure.wants_restart(-9) and not on_failure.wants_restart(0)
    assert RestartPolicy("always").wants_restart(0) and not RestartPolicy("no").wants_restart(-9)


def test_every_compose_service_restarts_on_failure() -> None:
    specs = load_compose(ROOT / "compose.yaml")
    assert {"router", "sim", "perception", "inference", "control"} <= {s.name for s in specs}
    assert all(s.restart == RestartPolicy("on-failure") for s in specs), [(s.name, s.restart) for s in specs]


def test_a_bad_restart_value_names_the_service(tmp_path: Path) -> None:
    f = tmp_path / "compose.yaml"
    f.write_text("services:\n  a:\n    command: [x]\n    restart: sometimes\n")
    with pytest.raises(ValueError, match=r"services\.a\.restart: 'sometimes'"):
        load_compose(f)


def test_back_off_doubles_within_the_window_and_a_crash_loop_stops() -> None:
    t = [0.0]
    tr = RestartTracker(RestartConfig(delay_s=0.5, max_delay_s=1.5, max_restarts=3, window_s=10), clock=lambda: t[0])
    p = RestartPolicy("on-failure")
    assert not tr.on_exit("sim", p, 0).restart  # a clean exit is not a failure
    delays = []
    for _ in range(3):
        d = tr.on_exit("sim", p, -9)
        assert d.restart and not d.crash_loop
        delays.append((d.delay_s, d.count))
        t[0] += 1.0
    assert delays == [(0.5, 1), (1.0, 2), (1.5, 3)]
    assert tr.on_exit("control", p, 1).delay_s == 0.5  # per service
    loop = tr.on_exit("sim", p, -9)
    assert not loop.restart and "sim died 4 times within 10 s" in loop.crash_loop
    t[0] += 20.0  # long enough up: the window forgets, the back-off starts again
    again = tr.on_exit("sim", p, -9)
    assert again.restart and again.delay_s == 0.5 and again.count == 4
    limited = RestartPolicy("on-failure", 1)
    assert tr.on_exit("perception", limited, 2).restart
    assert "more than 1 restarts" in tr.on_exit("perception", limited, 2).crash_loop


def test_restart_config_checks_its_fields() -> None:
    with pytest.raises(ValueError, match="^max_delay_s"):
        RestartConfig(delay_s=5, max_delay_s=1)
    with pytest.raises(ValueError, match="^max_restarts"):
        RestartConfig(max_restarts=0)
