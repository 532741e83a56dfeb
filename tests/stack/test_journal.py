"""Control's store without a network: what a restarted ControlCore gets back is what the old one had."""

from __future__ import annotations

import io
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from langcost.config import Algorithm1Config, PlannerConfig, WorldConfig
from langcost.config.stack import ControlConfig
from langcost.stack import protocol
from langcost.stack.control_step import ControlCore
from langcost.stack.journal import ControlJournal, JournalError, unpack_maps

WORLD = WorldConfig()


def control(px: int = 32) -> ControlCore:
    t = [1000.0]
    return ControlCore(
        [0, 1, 2],
        ControlConfig(map_px=px, map_workers=0),
        PlannerConfig(particles=32, horizon=8, knots=4),
        WORLD,
        Algorithm1Config(),
        clock=lambda: t[0],
    )


def state(env: int, seed: int = 0, xy: tuple[float, float] = (0.1, 0.1)) -> protocol.EnvState:
    return protocol.EnvState(env=env, tick=3, stamp=1.0, position=xy, velocity=(0.0, 0.0), scene_seed=seed)


def lcost(env: int, cid: str, kind: str, px: int = 32, **kw: object) -> protocol.LanguageCostMsg:
    rng = np.random.default_rng(abs(hash(cid)) % 2**32)
    mask = np.ones((px, px), np.uint8) if kind == "constraint" else (rng.random((px, px)) > 0.5).astype(np.uint8)
    return protocol.LanguageCostMsg(
        env=env,
        id=cid,
        text=f"text {cid}",
        kind=kind,
        position=rng.random((px, px)).astype(np.float32),
        velocity=rng.random((px, px)).astype(np.float32),
        mask=mask,
        said_stamp=990.0,
        received_stamp=990.1,
        published_stamp=990.2,
        inference_ms=30.0,
    ).replace(**kw)


def observation(env: int, seed: int, px: int = 32) -> protocol.Observation:
    free = np.zeros((px, px), np.uint8)
    return protocol.Observation(
        env=env,
        tick=3,
        stamp=1.0,
        scene_seed=seed,
        image=np.zeros((8, 8, 3), np.uint8),
        collision=free,
        robot_xy=(0.1, 0.1),
        size_m=WORLD.size_m,
    )


def busy_core() -> ControlCore:
    """Three envs in every state a correction can be in."""
    core = control()
    for e in (0, 1, 2):
        core.on_state(state(e, seed=10 + e))
    # env 0: a task goal, two constraints (one removed), a directive done, a waiting part released, one waiting
    core.set_goal(0, (0.4, 0.4))
    core.on_lcost(lcost(0, "c1", "constraint"))
    core.on_lcost(lcost(0, "c2", "constraint"))
    core.on_lcost(lcost(0, "d1", "goal"))
    core.on_lcost(lcost(0, "d1.1", "constraint", after="d1"))
    core.ctrl.corrections[0].update(-1.0)  # the robot reached d1: done, and the task is back
    core.release(0)
    core.remove((0,), "c2")
    core.on_lcost(lcost(0, "d2", "goal"))
    core.on_lcost(lcost(0, "d2.1", "constraint", after="d2"))
    # env 1: cleared, then a kept constraint and a constraint, then a reset to a new scene (the kept one is held)
    core.on_lcost(lcost(1, "x", "goal"))
    core.clear((1,))
    core.on_lcost(lcost(1, "k1", "constraint", keep=True))
    core.on_lcost(lcost(1, "c3", "constraint"))
    core.on_state(state(1, seed=99))
    # env 2: a language goal alone, replaced by another
    core.on_lcost(lcost(2, "g1", "goal"))
    core.on_lcost(lcost(2, "g2", "goal"))
    return core


def view(core: ControlCore, e: int) -> tuple[tuple, list]:
    """What a status says of env ``e`` (being installed in the planner counts as acting), and the maps behind it."""
    st = core.status(e, now=0.0)
    r = core.row[e]
    infos = [
        (c.id, c.text, c.kind, "active" if c.state == "pending" else c.state, c.kept, c.note, c.said_stamp)
        for c in st.corrections
    ]
    corr = core.ctrl.corrections[r]
    lcs = [*corr.constraints, *([corr.directive] if corr.directive else []), *(w for w, _ in core.waiting[r])]
    return (st.mode, st.goal, infos), [(lc.id, lc.position, lc.velocity, lc.mask, lc.assigned_kind) for lc in lcs]


def test_a_restarted_core_gets_every_env_back_as_it_was(tmp_path: Path) -> None:
    old = busy_core()
    j = ControlJournal(tmp_path)
    assert j.save(old, [0, 1, 2]) == 3
    assert j.save(old, [0, 1, 2]) == 0  # nothing changed: nothing written
    j.close()
    new = control()
    got = ControlJournal(tmp_path).restore(new)
    assert got == {0: 4, 1: 0, 2: 1}  # env 0: c1, d1.1, d2 act and d2.1 waits; env 1: k1 held; env 2: g2
    for e in (0, 1, 2):
        (s_old, m_old), (s_new, m_new) = view(old, e), view(new, e)
        assert s_new == s_old
        assert [(m[0], m[4]) for m in m_new] == [(m[0], m[4]) for m in m_old]
        for a, b in zip(m_new, m_old, strict=True):
            for x, y in zip(a[1:4], b[1:4], strict=True):
                np.testing.assert_array_equal(x, y)  # lossless maps: the planner's cost is the same
    (mode, goal, infos), _ = view(new, 0)
    assert mode == "directive" and goal == (0.4, 0.4)
    assert [(i[0], i[3]) for i in infos] == [
        ("c1", "active"),
        ("c2", "removed"),
        ("d1", "done"),
        ("d1.1", "active"),
        ("d2", "active"),
        ("d2.1", "waiting"),
    ]
    assert [(w.id, after) for w, after in new.waiting[0]] == [("d2.1", "d2")]
    k1 = new.status(1).correction("k1")
    assert k1 is not None and k1.kept and k1.state == "held"
    assert new.reground[1] == ["k1"]
    assert [(i[0], i[3]) for i in view(new, 2)[0][2]] == [("g1", "replaced"), ("g2", "active")]


def test_what_happened_while_control_was_away_still_happens(tmp_path: Path) -> None:
    old = busy_core()
    ControlJournal(tmp_path).save(old, [0, 1, 2])
    new = control()
    ControlJournal(tmp_path).restore(new)
    # the waiting part is released once its goal is reached, as it would have been
    new.ctrl.corrections[0].update(-1.0)
    assert new.release(0) == ["d2.1"]
    # a reset that came while control was away is seen: the old scene's corrections go, kept ones wait
    new.on_state(state(2, seed=55))
    assert new.status(2).active == ()
    new.on_state(state(1, seed=99))  # the same scene as stored: nothing is dropped
    new.on_observation(observation(1, 99))
    assert [(e, kid) for e, kid, _, _ in new.due_regrounds()] == [(1, "k1")]


def test_changes_after_a_restore_are_written_and_maps_of_what_no_longer_acts_are_dropped(tmp_path: Path) -> None:
    core = busy_core()
    j = ControlJournal(tmp_path)
    j.save(core, [0, 1, 2])
    core.clear((0,))
    core.remove((2,))
    assert j.save(core, [0, 2]) == 2
    db = sqlite3.connect(tmp_path / "control.sqlite3")
    assert db.execute("SELECT env, id FROM cost ORDER BY env, id").fetchall() == []
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    new = control()
    ControlJournal(tmp_path).restore(new)
    assert new.status(0).active == () and {c.state for c in new.status(0).corrections} == {"cleared", "done", "removed"}
    assert new.status(2).active == () and new.status(2).correction("g2").state == "removed"


def test_another_map_size_is_resized_and_unknown_envs_are_left_alone(tmp_path: Path) -> None:
    ControlJournal(tmp_path).save(busy_core(), [0, 1, 2])
    small = ControlCore([0], ControlConfig(map_px=16), PlannerConfig(particles=32, horizon=8, knots=4), WORLD)
    assert ControlJournal(tmp_path).restore(small) == {0: 4}
    assert small.ctrl.corrections[0].constraints[0].position.shape == (16, 16)


def test_a_bad_store_is_an_error_naming_the_file(tmp_path: Path) -> None:
    (tmp_path / "control.sqlite3").write_bytes(b"this is not a database" * 100)
    with pytest.raises(JournalError, match="control.sqlite3"):
        ControlJournal(tmp_path).restore(control())
    other = tmp_path / "other"
    ControlJournal(other).close()
    db = sqlite3.connect(other / "control.sqlite3")
    db.execute("UPDATE meta SET value = '7' WHERE key = 'schema'")
    db.commit()
    with pytest.raises(JournalError, match="schema 7"):
        ControlJournal(other)


def test_maps_stored_as_they_arrived_restore_to_what_control_built_and_old_npz_blobs_still_read(tmp_path: Path) -> None:
    old = control(px=64)
    old.on_state(state(0))
    j = ControlJournal(tmp_path)
    for msg in (lcost(0, "c1", "constraint", px=16), lcost(0, "d1", "goal", px=16)):  # the model's size, under 64
        old.on_lcost(msg)
        j.arrived(msg)
    j.save(old, [0])
    j.close()
    blobs = sqlite3.connect(tmp_path / "control.sqlite3").execute("SELECT maps FROM cost").fetchall()
    assert len(blobs) == 2 and max(len(b) for (b,) in blobs) < 2 * 16 * 16 * 4 + 200  # 16 px maps, not 64 px
    new = control(px=64)
    ControlJournal(tmp_path).restore(new)
    (s_new, m_new), (s_old, m_old) = view(new, 0), view(old, 0)
    assert s_new == s_old and [(m[0], m[4]) for m in m_new] == [(m[0], m[4]) for m in m_old] == [
        ("c1", "constraint"),
        ("d1", "goal"),
    ]
    for a, b in zip(m_new, m_old, strict=True):
        for x, y in zip(a[1:4], b[1:4], strict=True):
            np.testing.assert_array_equal(x, y)  # resized on restore exactly as on arrival
    # a blob in the .npz form of stores written before reads as the same maps
    lc = old.ctrl.corrections[0].constraints[0]
    buf = io.BytesIO()
    bits = np.packbits(np.asarray(lc.mask) > 0.5)
    np.savez(buf, position=lc.position, velocity=lc.velocity, mask=bits, mask_shape=np.asarray(lc.mask.shape))
    back = unpack_maps(buf.getvalue(), lc.id, lc.text, lc.assigned_kind, 64)
    for x, y in ((back.position, lc.position), (back.velocity, lc.velocity), (back.mask, lc.mask)):
        np.testing.assert_array_equal(x, y)
