"""``langcost bench load``: CPU time read from /proc over a process tree, and the benchmark on a real stack."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from langcost.bench import load

# burns half a second of its own CPU time, so the figure does not hang on how busy the machine is
BURN = "import time\nwhile time.process_time() < 0.5:\n    pass\n"


def test_a_grandchilds_cpu_counts_in_the_tree_while_it_runs_and_after_it_exits() -> None:
    me = os.getpid()
    before, t0 = load.cpu_seconds(me), time.monotonic()
    # the shell forks the interpreter (a command before another is not exec'd): a wrapper and a service under it
    sh = subprocess.Popen(["sh", "-c", f'"{sys.executable}" -c "$0"; true', BURN])
    time.sleep(0.2)
    tree = load.process_tree(me)
    assert sh.pid in tree
    assert len(tree) >= 3, tree  # this process, the shell and the interpreter it started
    assert sh.wait(30) == 0
    spent, wall = load.cpu_seconds(me) - before, time.monotonic() - t0
    assert spent >= 0.45, spent
    assert 0.3 < spent / wall <= os.cpu_count(), (spent, wall)


def test_a_gone_process_reads_as_no_time_and_no_tree() -> None:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait(30)
    assert load.own_cpu_seconds(p.pid) == 0.0
    assert load.process_tree(p.pid, {}) == [p.pid]


def test_cores_between_snapshots_is_cpu_time_over_wall_time() -> None:
    a = (10.0, {"sim": 1.0, "control": 2.0})
    b = (12.0, {"sim": 2.0, "control": 5.0})
    assert load.cores_between(a, b) == {"sim": 0.5, "control": 1.5}
    with pytest.raises(ValueError):
        load.cores_between(b, a)


def test_a_far_goal_lies_inside_the_workspace_and_away_from_the_robot() -> None:
    size = 0.5
    for pos in [(0.1, 0.1), (0.25, 0.25), (0.49, 0.0), (0.26, 0.2)]:
        g = load.far_goal(pos, size)
        assert all(load.GOAL_MARGIN_M <= c <= size - load.GOAL_MARGIN_M for c in g)
        assert (g[0] - pos[0]) ** 2 + (g[1] - pos[1]) ** 2 >= load.MIN_TRAVEL_M**2
    assert load.far_goal((0.1, 0.15), size) == pytest.approx((0.4, 0.35))


@pytest.mark.stack
@pytest.mark.slow
def test_bench_load_reports_both_phases_per_service(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "load.json"
    rc = load.main(["--envs", "2", "--seconds", "2", "--json", str(out), "--workdir", str(tmp_path / "work")])
    err = capsys.readouterr().err
    assert rc == 0, err
    res = json.loads(out.read_text())
    assert res["envs"] == 2 and res["goals_set"] == 2
    for phase in ("idle", "driving"):
        per = res[f"{phase}_per_service"]
        assert {"router", "sim", "perception", "inference", "control"} <= set(per)
        assert all(per[s] >= 0 for s in ("sim", "perception", "inference", "control"))
        assert sum(per.values()) == pytest.approx(res[f"{phase}_cores"], abs=1e-3 * len(per))
        assert res[f"{phase}_per_base"] == per  # one shard: a process per service
    assert res["idle_cores"] > 0 and res["driving_cores"] > 0
    assert "idle" in err and "driving" in err
