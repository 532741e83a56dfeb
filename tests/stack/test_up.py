"""``langcost up``: the compose services as local processes, stopped cleanly, a killed one restarted with nothing
lost, a crash loop and a dying service without a restart policy named."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
import yaml
from conftest import run_client

from langcost.stack.compose import free_port

pytestmark = pytest.mark.stack
ROOT = Path(__file__).resolve().parents[2]


def start_up(tmp_path: Path, *args: str, env_extra: dict[str, str] | None = None) -> tuple[subprocess.Popen, Path, int]:
    port = free_port()
    log = tmp_path / "up.log"
    env = {k: v for k, v in os.environ.items() if not k.startswith("LC_")}
    env["LC_PLANNER_PARTICLES"] = "100"
    env.update(env_extra or {})
    if os.environ.get("LANGCOST_TEST_CHECKPOINT"):
        env["LC_INFERENCE_CHECKPOINT"] = os.environ["LANGCOST_TEST_CHECKPOINT"]
    with open(log, "wb") as f:
        proc = subprocess.Popen(
            [sys.executable, "-m", "langcost.cli", "up", "--port", str(port), "--viewer-port", str(free_port()), *args],
            env=env,
            stdout=f,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    return proc, log, port


def wait_live(port: int, entities: list[str], proc: subprocess.Popen, log: Path, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, log.read_text()
        r = run_client(None, "alive", "--json", connect=f"tcp/127.0.0.1:{port}", timeout=30)
        if r.returncode == 0 and all(f'"entity": "{e}"' in r.stdout for e in entities):
            return
        time.sleep(0.5)
    raise TimeoutError(f"not live: {entities}\n{log.read_text()[-3000:]}")


def pids(log: Path) -> dict[str, int]:
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"([\w-]+) started \(pid=(\d+)\)", log.read_text())}


def viewer_envs(log: Path, proc: subprocess.Popen, timeout: float = 60) -> list[int]:
    """The env ids the viewer's ``GET /api/envs`` lists, once the viewer says where it serves."""
    deadline = time.monotonic() + timeout
    while True:
        assert proc.poll() is None, log.read_text()[-3000:]
        m = re.search(r"serving (http://127\.0\.0\.1:\d+/)", log.read_text())
        if m:
            try:
                with urllib.request.urlopen(m.group(1) + "api/envs", timeout=5) as r:
                    envs = json.loads(r.read())["envs"]
                if envs:
                    return envs
            except OSError:
                pass
        assert time.monotonic() < deadline, log.read_text()[-3000:]
        time.sleep(0.3)


def stop_up(proc: subprocess.Popen) -> None:
    """SIGTERM to ``langcost up``'s process group as Ctrl-C would, SIGKILL if it is not gone within 60 s."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)


def gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def wait_for(log: Path, text: str, proc: subprocess.Popen, timeout: float = 60) -> None:
    deadline = time.monotonic() + timeout
    while text not in log.read_text():
        assert proc.poll() is None and time.monotonic() < deadline, f"no {text!r}\n{log.read_text()[-3000:]}"
        time.sleep(0.2)


def test_up_runs_the_stack_in_order_restarts_a_killed_service_and_stops_it_cleanly(tmp_path: Path) -> None:
    proc, log, port = start_up(tmp_path, "--envs", "2", env_extra={"LC_RESTART_DELAY_S": "0.5"})
    connect = f"tcp/127.0.0.1:{port}"
    try:
        wait_live(port, ["router", "sim", "perception", "inference", "control"], proc, log)
        r = run_client(None, "envs", "--json", connect=connect)
        assert r.stdout.strip() == "[0, 1]"
        assert viewer_envs(log, proc) == [0, 1]  # up started the web viewer too, on loopback
        r = run_client(None, "say", "go slower", "--timeout", "20", "--json", connect=connect)
        assert r.returncode == 0, r.stdout + r.stderr
        said = json.loads(r.stdout)["id"]
        # kill -9 control: up starts it again after the back-off, the others keep running, and it comes back
        # with the correction it had applied (its store is up's state directory)
        others = {n: p for n, p in pids(log).items() if n != "control"}
        os.kill(pids(log)["control"], signal.SIGKILL)
        wait_for(log, "control died (rc=-9); restart 1 in 0.5 s", proc)
        wait_for(log, "corrections back in 2 envs", proc, timeout=90)
        wait_live(port, ["control"], proc, log)
        deadline = time.monotonic() + 30
        while True:
            r = run_client(None, "status", "--json", connect=connect)
            if r.returncode == 0 and len(sts := json.loads(r.stdout)) == 2:
                break
            assert time.monotonic() < deadline, r.stdout + r.stderr
            time.sleep(0.5)
        assert all(said in st["active"] for st in sts), sts
        assert {n: p for n, p in pids(log).items() if n != "control"} == others  # nobody else was restarted
        assert all(not gone(p) for p in others.values())
        r = run_client(None, "say", "go left", "--timeout", "30", connect=connect)
        assert r.returncode == 0, r.stdout + r.stderr
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    text = log.read_text()
    assert rc == 0, text[-3000:]
    for name in ("router", "sim", "perception", "inference", "control"):
        assert re.search(rf"^\S+ {name}\s+\|", text, re.M), f"no prefixed log lines for {name}"
        assert f"{name} stopped (rc=0)" in text, text[-3000:]
    assert "viewer stopped (rc=0)" in text, text[-3000:]
    # dependents waited for their dependencies' liveliness before starting
    assert text.index("langcost.sim INFO 2d world") < text.index("langcost.control INFO controlling envs")
    assert all(gone(p) for p in pids(log).values())


def test_up_names_the_service_that_died_without_a_restart_policy(tmp_path: Path) -> None:
    doc = yaml.safe_load((ROOT / "compose.yaml").read_text())
    doc["services"]["sim"]["restart"] = "no"
    compose = tmp_path / "compose.yaml"
    compose.write_text(yaml.safe_dump(doc))
    proc, log, port = start_up(tmp_path, "-f", str(compose), "--envs", "1", "--only", "router,sim")
    try:
        wait_live(port, ["router", "sim"], proc, log)
        os.kill(pids(log)["sim"], signal.SIGKILL)
        rc = proc.wait(30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    text = log.read_text()
    assert rc != 0
    assert "langcost up: sim died (exit code -9)" in text, text[-2000:]
    assert "restart 1" not in text
    assert all(gone(p) for p in pids(log).values())


def test_a_crash_loop_stops_the_stack_with_the_reason(tmp_path: Path) -> None:
    # --envs 0 is a config the simulator refuses at start: it exits 2 every time it is started
    restart = {"LC_RESTART_DELAY_S": "0.1", "LC_RESTART_MAX_RESTARTS": "2"}
    proc, log, _ = start_up(tmp_path, "--envs", "0", "--only", "router,sim", env_extra=restart)
    try:
        rc = proc.wait(120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    text = log.read_text()
    assert rc == 2, text[-3000:]
    assert "sim died (rc=2); restart 1 in 0.1 s" in text and "sim died (rc=2); restart 2 in 0.2 s" in text
    assert "langcost up: sim died 3 times within 60 s (exit code 2); more than 2 restarts is a crash loop" in text
    assert "router stopped (rc=0)" in text
    assert all(gone(p) for p in pids(log).values())


def run_demo(tmp_path: Path, *args: str) -> tuple[str, Path]:
    """``langcost up ... --demo TEXT`` to its end: its log (it must exit 0) and the log's path."""
    proc, log, _ = start_up(tmp_path, *args)
    try:
        rc = proc.wait(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    out = log.read_text()
    assert rc == 0, out[-3000:]
    return out, log


def test_demo_broadcasts_a_correction_and_stops_the_stack(tmp_path: Path) -> None:
    demo = ("--demo", "go to the left of the bleach", "--demo-then", "go slower", "--demo-watch", "2")
    out, _ = run_demo(tmp_path, "--envs", "2", *demo)
    assert "task goals set for 2 environments" in out
    # scenes 0 (spam, mustard) and 1 (bleach, spam): the bleach is in view in env 1 only
    assert "'go to the left of the bleach': 1 applied, 1 refused: no bleach bottle in view (2 environments" in out
    assert "env   0: refused: env 0: no bleach bottle in view" in out
    assert "'go slower': 2 applied (2 environments" in out
    assert "control stopped" in out and "sim stopped" in out


def test_up_with_shards_runs_a_sim_perception_and_control_per_shard_and_broadcasts_to_all(tmp_path: Path) -> None:
    out, log = run_demo(tmp_path, "--envs", "4", "--shards", "2", "--demo", "go slower", "--demo-watch", "2")
    started = set(pids(log))
    assert {"sim-0", "sim-1", "perception-0", "perception-1", "control-0", "control-1"} <= started, started
    assert "'go slower': 4 applied (4 environments" in out, out[-3000:]
