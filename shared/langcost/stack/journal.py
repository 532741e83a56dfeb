"""Control's durable store: every env's corrections and task goal, so a restarted control comes back with them.

One sqlite file (``control.sqlite3`` in ``LC_CONTROL_STATE_DIR``), WAL with ``synchronous=FULL``, so a commit
has reached the disk before it returns. After anything changes an env (a correction applied or released, a
goal, a clear, a removal, a directive done, a new scene, a kept constraint grounded again) control writes
that env's resulting Algorithm 1 state in one transaction, *before* the status that shows the change goes
out: a correction a client saw applied is on disk. What is written:

* ``env``: one row per env, a JSON record of its bookkeeping: the task goal, the history in order (id,
  text, kind, state: active / done / removed / cleared), which corrections act (constraint ids in order,
  the directive and whether it was reached), the waiting later parts and the goal each waits for, kept
  constraints with their notes, regrounds in flight, the stamps a status reports, and the last robot
  state (whose scene seed tells a reset that happened while control was away);
* ``cost``: the language-cost maps of every correction that acts or waits, as they arrived from inference
  (position and velocity as float32, the mask as bits, at the model's size, in one msgpack map): a restart
  resizes them to control's map size as their arrival did, so it plans exactly as before, and a 64-env
  broadcast writes a quarter of what control's own 128 px copies would be. Written once per id and deleted
  once nothing refers to it; a store written when the maps were kept at control's size as ``.npz`` reads
  the same.

Writing the state an env ends in, rather than a log of operations to replay, makes a restart exact (a
directive that was done stays done, a removal stays removed) and keeps the file bounded by what acts now.
On start :meth:`ControlJournal.restore` re-applies each env's acting corrections in their order through
the planner's own ``apply`` and puts the rest of the record back. Pure (no network); unit-tested with a
ControlCore.
"""

from __future__ import annotations

import io
import json
import sqlite3
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from langcost.planner.correction import LanguageCost
from langcost.stack import protocol
from langcost.stack.control_step import ControlCore, resize_map

SCHEMA = 1
FILE_NAME = "control.sqlite3"


class JournalError(ValueError):
    """The store cannot be opened or read; the message names the file and what is wrong."""


Maps = tuple[np.ndarray, np.ndarray, np.ndarray]
"""(position, velocity, mask) of one language cost."""


def pack_maps(maps: Maps) -> bytes:
    """The maps in one msgpack map: float32 as they are (lossless; zlib on a predicted map costs milliseconds
    for a 2.5x gain), the binary mask as bits."""
    position, velocity, mask = (np.asarray(m) for m in maps)
    return msgpack.packb(
        {
            "position": np.ascontiguousarray(position, "<f4").tobytes(),
            "velocity": np.ascontiguousarray(velocity, "<f4").tobytes(),
            "mask": np.packbits(mask > 0.5).tobytes(),
            "shapes": [list(position.shape), list(velocity.shape), list(mask.shape)],
        }
    )


def _read_maps(blob: bytes) -> Maps:
    """:func:`pack_maps`'s maps back, or those of the ``.npz`` a store kept before (it starts as a zip does)."""
    if blob[:2] == b"PK":
        with np.load(io.BytesIO(blob)) as z:
            shape = tuple(int(x) for x in z["mask_shape"])
            mask = np.unpackbits(z["mask"], count=int(np.prod(shape))).reshape(shape)
            return z["position"], z["velocity"], mask.astype(np.float32)
    d = msgpack.unpackb(blob)
    ps, vs, ms = (tuple(int(x) for x in sh) for sh in d["shapes"])
    mask = np.unpackbits(np.frombuffer(d["mask"], np.uint8), count=int(np.prod(ms))).reshape(ms)
    return (
        np.frombuffer(d["position"], "<f4").reshape(ps).astype(np.float32),
        np.frombuffer(d["velocity"], "<f4").reshape(vs).astype(np.float32),
        mask.astype(np.float32),
    )


def unpack_maps(blob: bytes, cid: str, text: str, kind: str | None, px: int) -> LanguageCost:
    """A stored correction as control builds it on arrival (:meth:`ControlCore.on_lcost`): resized to ``px``."""
    position, velocity, mask = _read_maps(blob)
    return LanguageCost(
        id=cid,
        text=text,
        position=resize_map(position, px),
        velocity=resize_map(velocity, px),
        mask=(resize_map(mask, px, nearest=True) > 0.5).astype(np.float32),
        assigned_kind=kind,
    )


class ControlJournal:
    """The sqlite store of one control's envs; ``save`` after a change, ``restore`` once at start."""

    def __init__(self, state_dir: str | Path) -> None:
        self.dir = Path(state_dir)
        self.path = self.dir / FILE_NAME
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            self.db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=FULL")
            self.db.executescript(
                """
                CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
                CREATE TABLE IF NOT EXISTS env (env INTEGER PRIMARY KEY, record TEXT NOT NULL, state BLOB);
                CREATE TABLE IF NOT EXISTS cost (
                    env INTEGER NOT NULL, id TEXT NOT NULL, text TEXT NOT NULL, kind TEXT, maps BLOB NOT NULL,
                    PRIMARY KEY (env, id)
                );
                """
            )
            row = self.db.execute("SELECT value FROM meta WHERE key = 'schema'").fetchone()
            if row is None:
                self.db.execute("INSERT INTO meta VALUES ('schema', ?)", (str(SCHEMA),))
            elif row[0] != str(SCHEMA):
                raise JournalError(f"{self.path}: schema {row[0]}, this control reads {SCHEMA}")
        except (OSError, sqlite3.Error) as e:
            raise JournalError(f"{self.path}: cannot open the control store: {e}") from None
        self._written: dict[int, str] = {}  # env -> the record last written (a save that changes nothing skips)
        self._stored: dict[int, set[str]] = {}  # env -> cost ids whose maps are stored
        self._arrived: dict[tuple[int, str], Maps] = {}  # (env, id) -> its maps as inference sent them, to store
        self.writes = 0
        self.write_s = 0.0  # time spent in committed writes, for the stats and the bench

    def close(self) -> None:
        self.db.close()

    # ---- writing ------------------------------------------------------------------
    def arrived(self, msg: protocol.LanguageCostMsg) -> None:
        """A language cost as it came: the next :meth:`save` of its env stores these maps, not control's
        resized copies (the same correction after the resize; a quarter of the bytes at 64 -> 128 px)."""
        self._arrived[(msg.env, msg.id)] = (msg.position, msg.velocity, msg.mask)

    @staticmethod
    def record(core: ControlCore, r: int) -> dict[str, Any]:
        """The JSON-able bookkeeping of row ``r`` (maps excluded)."""
        corr = core.ctrl.corrections[r]
        return {
            "task_goal": None if corr.task_goal is None else [float(x) for x in corr.task_goal],
            "history": [dict(h) for h in corr.history],
            "constraints": [c.id for c in corr.constraints],
            "directive": corr.directive.id if corr.directive is not None else None,
            "directive_reached": bool(corr.directive_reached),
            "waiting": [[lc.id, after] for lc, after in core.waiting[r]],
            "kept": {k: dict(v) for k, v in core.kept[r].items()},
            "reground": list(core.reground[r]),
            "regrounding": dict(core.regrounding[r]),
            "meta": core.meta[r],
        }

    def save(self, core: ControlCore, envs: Iterable[int]) -> int:
        """Write the envs whose record changed, in one fsynced transaction; how many were written."""
        t0 = time.perf_counter()
        rows, costs, drop = [], [], []
        for e in envs:
            r = core.row.get(e)
            if r is None:
                continue
            rec = json.dumps(self.record(core, r), sort_keys=True)
            if self._written.get(e) == rec:
                continue
            corr = core.ctrl.corrections[r]
            acting = {c.id: c for c in corr.constraints}
            if corr.directive is not None:
                acting[corr.directive.id] = corr.directive
            acting.update({lc.id: lc for lc, _ in core.waiting[r]})
            stored = self._stored.setdefault(e, set())
            new = [(cid, lc) for cid, lc in acting.items() if cid not in stored]
            costs += [(e, cid, lc.text, lc.assigned_kind, pack_maps(self._maps_of(e, lc))) for cid, lc in new]
            drop += [(e, cid) for cid in stored - set(acting)]
            st = core.states[r]
            rows.append((e, rec, st.encode() if st is not None else None, set(acting)))
        if not rows:
            return 0
        try:
            self.db.execute("BEGIN IMMEDIATE")
            self.db.executemany("INSERT OR REPLACE INTO cost VALUES (?, ?, ?, ?, ?)", costs)
            self.db.executemany("DELETE FROM cost WHERE env = ? AND id = ?", drop)
            self.db.executemany("INSERT OR REPLACE INTO env VALUES (?, ?, ?)", [row[:3] for row in rows])
            self.db.execute("COMMIT")
        except sqlite3.Error as e:
            if self.db.in_transaction:
                self.db.execute("ROLLBACK")
            raise JournalError(f"{self.path}: write failed: {e}") from None
        for e, rec, _, acting_ids in rows:
            self._written[e] = rec
            self._stored[e] = acting_ids
        saved = {row[0] for row in rows}
        for key in [k for k in self._arrived if k[0] in saved]:  # stored, or not acting: either way done with
            del self._arrived[key]
        self.writes += 1
        self.write_s += time.perf_counter() - t0
        return len(rows)

    def _maps_of(self, env: int, lc: LanguageCost) -> Maps:
        """The maps to store for ``lc``: as they arrived where that was seen, else control's own."""
        return self._arrived.get((env, lc.id)) or (lc.position, lc.velocity, lc.mask)

    # ---- reading --------------------------------------------------------------------
    def restore(self, core: ControlCore) -> dict[int, int]:
        """Put every stored env of ``core`` back as it was; env -> corrections acting or waiting again."""
        px = core.cfg.map_px
        out: dict[int, int] = {}
        try:
            envs = self.db.execute("SELECT env, record, state FROM env").fetchall()
            maps = self.db.execute("SELECT env, id, text, kind, maps FROM cost").fetchall()
        except sqlite3.Error as e:
            raise JournalError(f"{self.path}: cannot read the control store: {e}") from None
        by_env: dict[int, dict[str, tuple[str, str | None, bytes]]] = {}
        for e, cid, text, kind, blob in maps:
            by_env.setdefault(e, {})[cid] = (text, kind, blob)
        for e, rec_text, state in envs:
            r = core.row.get(e)
            if r is None:
                continue  # an env this control does not run (now)
            try:
                rec = json.loads(rec_text)
                stored = by_env.get(e, {})
                lcs = {cid: unpack_maps(blob, cid, text, kind, px) for cid, (text, kind, blob) in stored.items()}
                out[e] = self._put_back(core, r, rec, lcs)
                if state is not None:
                    core.states[r] = protocol.EnvState.decode(state)  # its scene seed tells a reset that came since
            except (KeyError, TypeError, ValueError, protocol.ProtocolError) as err:
                raise JournalError(f"{self.path}: env {e}: unreadable record: {err}") from None
            self._written[e] = json.dumps(self.record(core, r), sort_keys=True)
            self._stored[e] = set(by_env.get(e, {}))
            core.changed.add(e)
        return out

    @staticmethod
    def _put_back(core: ControlCore, r: int, rec: dict[str, Any], lcs: dict[str, LanguageCost]) -> int:
        ctrl = core.ctrl
        goal = rec["task_goal"]
        ctrl.set_goal(r, None if goal is None else (float(goal[0]), float(goal[1])))
        acting = set(rec["constraints"]) | ({rec["directive"]} if rec["directive"] else set())
        missing = acting - set(lcs) | {cid for cid, _ in rec["waiting"]} - set(lcs)
        if missing:
            raise KeyError(f"no maps stored for {sorted(missing)}")
        for h in rec["history"]:  # re-applied in their order: constraints keep theirs, the directive is the last
            if h["id"] in acting:
                ctrl.apply(r, lcs[h["id"]])
        corr = ctrl.corrections[r]
        corr.history = [dict(h) for h in rec["history"]]  # done, removed, cleared and replaced entries as they were
        corr.directive_reached = bool(rec["directive_reached"])
        corr.version += 1
        core.waiting[r] = [(lcs[cid], after) for cid, after in rec["waiting"]]
        core.kept[r] = {k: dict(v) for k, v in rec["kept"].items()}
        core.reground[r] = list(rec["reground"])
        core.regrounding[r] = dict(rec["regrounding"])
        core.meta[r] = {k: dict(v) for k, v in rec["meta"].items()}
        return len(acting) + len(rec["waiting"])
