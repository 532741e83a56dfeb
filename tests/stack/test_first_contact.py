"""First contact: the README's first command passes on a busy machine with cold caches, and a command run against
a stack that is not there fails in one line with its exit code, never a traceback."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import run_client

from langcost.stack import exits
from langcost.stack.compose import free_port

pytestmark = pytest.mark.stack

# every lc-client command that talks to the stack, with the arguments it needs
CLIENT_COMMANDS = (
    ("say", "go slower"),
    ("status",),
    ("goal", "0.3", "0.2", "--env", "0"),
    ("clear",),
    ("undo",),
    ("remove", "say-0"),
    ("reset", "--seed", "3"),
    ("snapshot", "--env", "0", "--out", "x.png"),
    ("envs",),
    ("stats",),
    ("watch", "--seconds", "1"),
)


def _one_line_failure(r: subprocess.CompletedProcess, code: int, *words: str) -> None:
    assert "Traceback" not in r.stderr, r.stderr
    last = r.stderr.strip().splitlines()[-1] if r.stderr.strip() else ""
    assert r.returncode == code, (r.returncode, r.stdout, r.stderr)
    for w in words:
        assert w in last, r.stderr


def test_every_command_answers_a_missing_router_in_one_line(tmp_path: Path) -> None:
    nowhere = f"tcp/127.0.0.1:{free_port()}"
    for cmd in CLIENT_COMMANDS:
        r = run_client(None, *cmd, connect=nowhere, timeout=60)
        _one_line_failure(r, exits.USAGE, "router")
    env = {k: v for k, v in os.environ.items() if not k.startswith("LC_")}
    demo = subprocess.run(
        [sys.executable, "-m", "langcost.checks.demo", "--text", "go slower", "--connect", nowhere],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    _one_line_failure(demo, exits.USAGE, "demo:", "router")


def test_bad_arguments_and_files_are_one_line(tmp_path: Path) -> None:
    cases = (
        (
            ["predict", "--model", str(tmp_path / "none.pt"), "--seed", "1", "--text", "go left", "--out", "x.png"],
            "does not exist",
        ),
        (["eval", "--mode", "goal-as-language", "--data", str(tmp_path / "nothing")], "nothing"),
        (["bench", "stack", "--envs", "zero"], "--envs"),
    )
    for argv, words in cases:
        r = subprocess.run(
            [sys.executable, "-m", "langcost.cli", *argv], capture_output=True, text=True, timeout=120, cwd=tmp_path
        )
        _one_line_failure(r, exits.USAGE, words)


def _busy(seconds: float) -> list[subprocess.Popen]:
    """One spinning process per core, each ending by itself after ``seconds`` (and killed by the caller)."""
    spin = f"import time\nend = time.monotonic() + {seconds}\nwhile time.monotonic() < end: pass\n"
    return [subprocess.Popen([sys.executable, "-c", spin]) for _ in range(os.cpu_count() or 2)]


def test_the_first_command_passes_three_times_of_three_on_a_busy_machine(tmp_path: Path) -> None:
    """README command 1 (the demo watches 5 s instead of 30) while every core spins, with compiled caches that
    start cold: the first run compiles them, as a fresh checkout's does."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("LC_")}
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "numba-cache")
    env["PYTHONPYCACHEPREFIX"] = str(tmp_path / "pycache")
    results = []
    for run in range(3):
        spinners = _busy(600)
        t0 = time.monotonic()
        try:
            r = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "langcost.cli",
                    "up",
                    "--port",
                    str(free_port()),
                    "--viewer-port",
                    str(free_port()),
                    "--envs",
                    "16",
                    "--demo",
                    "go to the left of the bleach",
                    "--demo-watch",
                    "5",
                ],
                env=env,
                capture_output=True,
                text=True,
                timeout=900,
                start_new_session=True,
            )
        finally:
            for p in spinners:
                p.kill()
                p.wait()
        results.append((r.returncode, round(time.monotonic() - t0)))
        out = r.stdout + r.stderr
        assert r.returncode == 0, f"run {run + 1}: {results}\n{out[-4000:]}"
        assert "Traceback" not in out, out[-4000:]
        assert "'go to the left of the bleach':" in out and " applied" in out, out[-4000:]
    print("runs (exit code, seconds):", results)
