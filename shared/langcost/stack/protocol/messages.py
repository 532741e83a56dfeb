"""Every message of the stack (``registry`` says which key carries which)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from langcost.instructions import Kind
from langcost.language.compound import MAX_PARTS
from langcost.stack.protocol.codec import (
    MAX_ENV_ID,
    MAX_ENVS_PER_REQUEST,
    MAX_TEXT_CHARS,
    Arr,
    Bool,
    Float,
    Int,
    List,
    Message,
    Nested,
    Opt,
    ProtocolError,
    Str,
    Vec,
    _same_square,
    fld,
)
from langcost.stack.protocol.keys import SERVICES

ENV = Int(0, MAX_ENV_ID)
TICK = Int(0)
STAMP = Float(0.0)
SEED = Int(0, 2**32 - 1)
SIZE_M = Float(0.0, 100.0, lo_open=True)
CORRECTION_ID = Str(64, 1, regex=r"^[A-Za-z0-9_.:-]+$")
KINDS = tuple(Kind)
MODES = ("idle", "task", "directive", "language_goal")
CORRECTION_STATES = ("active", "done", "cleared", "replaced", "removed", "waiting", "held", "pending")
RGB = Arr(("uint8",), 3, fixed={2: 3}, square=True)
MAP_F32 = Arr(("float32",), 2, square=True)
MAP_U8 = Arr(("uint8",), 2, square=True)


@dataclass(frozen=True, eq=False, kw_only=True)
class EnvState(Message):
    """One environment's robot after a simulator step (every step while it moves; at rest, every
    ``SimConfig.rest_state_every`` steps)."""

    TYPE: ClassVar[str] = "state"
    env: int = fld(ENV, doc="environment id (equals the key's)")
    tick: int = fld(TICK, doc="simulator step counter")
    stamp: float = fld(STAMP, doc="simulator wall clock, seconds since the epoch")
    position: tuple[float, float] = fld(Vec(2), doc="robot xy, metres in the [0, size_m]^2 table frame")
    velocity: tuple[float, float] = fld(Vec(2), doc="robot velocity, m/s")
    blocked: bool = fld(Bool(), default=False, doc="the last move was refused (object, wall, reach)")
    braked: bool = fld(Bool(), default=False, doc="the command watchdog is holding the robot")
    scene_seed: int = fld(SEED, default=0, doc="seed of the scene this env shows")
    parked: bool = fld(Bool(), default=False, doc="held still at control's word (a park command): nothing to do")


@dataclass(frozen=True, eq=False, kw_only=True)
class CameraFrame(Message):
    """The overhead RGB-D camera of one environment (robot not drawn)."""

    TYPE: ClassVar[str] = "camera"
    env: int = fld(ENV)
    tick: int = fld(TICK)
    stamp: float = fld(STAMP)
    scene_seed: int = fld(SEED, default=0)
    size_m: float = fld(SIZE_M, doc="side of the square table area the image shows, metres")
    robot_xy: tuple[float, float] = fld(Vec(2), doc="robot xy when the frame was taken")
    rgb: np.ndarray = fld(RGB, doc="colour image, row 0 at the table's largest y")
    height: np.ndarray = fld(MAP_F32, doc="height above the table, metres")

    def validate(self) -> None:
        _same_square("camera", ("rgb", self.rgb), ("height", self.height))


@dataclass(frozen=True, eq=False, kw_only=True)
class Observation(Message):
    """What perception makes of a frame: the model's image, robot position, collision mask, pixel map."""

    TYPE: ClassVar[str] = "observation"
    env: int = fld(ENV)
    tick: int = fld(TICK, doc="tick of the camera frame")
    stamp: float = fld(STAMP)
    scene_seed: int = fld(SEED, default=0)
    size_m: float = fld(SIZE_M, doc="pixel map: the image spans [0, size_m]^2")
    robot_xy: tuple[float, float] = fld(Vec(2), doc="robot xy (latest state perception heard)")
    image: np.ndarray = fld(RGB, doc="RGB given to the model")
    collision: np.ndarray = fld(MAP_U8, doc="1 where the height channel shows an object")
    objects: tuple[str, ...] = fld(
        List(Str(64, 1), 16),
        default=(),
        doc="known objects perception recognises in the frame (grounds corrections that name one)",
    )
    object_xy: tuple[tuple[float, float], ...] = fld(
        List(Vec(2), 16),
        default=(),
        doc="table-frame centre of each of `objects`, in the same order (where `behind X` is measured from)",
    )

    def validate(self) -> None:
        if self.collision.size and int(self.collision.max()) > 1:
            raise ProtocolError("observation.collision", "values must be 0 or 1")
        if len(self.object_xy) != len(self.objects):
            raise ProtocolError(
                "observation.object_xy", f"{len(self.object_xy)} centres for {len(self.objects)} objects"
            )

    def seen(self) -> dict[str, tuple[float, float]]:
        """Object -> centre, as perception saw them."""
        return dict(zip(self.objects, self.object_xy, strict=True))

    @property
    def px(self) -> int:
        return int(self.collision.shape[0])


@dataclass(frozen=True, eq=False, kw_only=True)
class Command(Message):
    """Control's acceleration for one environment (one per state it answers)."""

    TYPE: ClassVar[str] = "cmd"
    env: int = fld(ENV)
    tick: int = fld(TICK, doc="the state tick this command answers")
    stamp: float = fld(STAMP)
    accel: tuple[float, float] = fld(Vec(2), doc="acceleration, m/s^2 (the simulator clips it to a_max)")
    park: bool = fld(
        Bool(), default=False, doc="hold the robot still until the next command (accel ignored; no watchdog)"
    )


@dataclass(frozen=True, eq=False, kw_only=True)
class LanguageCostMsg(Message):
    """One correction's predicted maps for one environment, in [0, 1], planner resolution."""

    TYPE: ClassVar[str] = "lcost"
    env: int = fld(ENV)
    id: str = fld(CORRECTION_ID, doc="correction id (one per say, shared by every env it targets)")
    text: str = fld(Str(MAX_TEXT_CHARS))
    kind: str = fld(Str(choices=KINDS), doc="constraint (mask all ones) or goal")
    position: np.ndarray = fld(MAP_F32, doc="C, position cost map")
    velocity: np.ndarray = fld(MAP_F32, doc="velocity map: 0 faster, 0.5 slower, 1 none")
    mask: np.ndarray = fld(MAP_U8, doc="M, 1 where a state is on the path")
    said_stamp: float = fld(STAMP, doc="client clock when the correction was said")
    received_stamp: float = fld(STAMP, doc="inference clock when the request arrived")
    published_stamp: float = fld(STAMP, doc="inference clock when this map was published")
    inference_ms: float = fld(Float(0.0), doc="received -> published, milliseconds")
    after: str | None = fld(Opt(CORRECTION_ID), default=None, doc="a goal correction this one waits for, or null")
    keep: bool = fld(Bool(), default=False, doc="a constraint to keep across resets of this env")

    def validate(self) -> None:
        _same_square("lcost", ("position", self.position), ("velocity", self.velocity), ("mask", self.mask))
        if self.mask.size and int(self.mask.max()) > 1:
            raise ProtocolError("lcost.mask", "values must be 0 or 1")


@dataclass(frozen=True, eq=False, kw_only=True)
class CorrectionInfo(Message):
    """One applied correction as control reports it."""

    TYPE: ClassVar[str] = "correction"
    id: str = fld(CORRECTION_ID)
    text: str = fld(Str(MAX_TEXT_CHARS))
    kind: str = fld(Str(choices=KINDS))
    state: str = fld(
        Str(choices=CORRECTION_STATES),
        doc="active, done (directive reached), replaced (by a newer one), cleared, removed, waiting, held, pending",
    )
    said_stamp: float = fld(STAMP, default=0.0)
    received_stamp: float = fld(STAMP, default=0.0, doc="control clock when the lcost arrived")
    applied_stamp: float = fld(STAMP, default=0.0, doc="control clock when the planner began acting on it (0: pending)")
    inference_ms: float = fld(Float(0.0), default=0.0)
    published_stamp: float = fld(STAMP, default=0.0)
    kept: bool = fld(Bool(), default=False, doc="said with keep: survives a reset, re-grounded in the new scene")
    note: str = fld(Str(1024), default="", doc="why a kept constraint is held (not acting) in this scene")

    def to_wire(self) -> dict[str, Any]:
        """Made once: every status of its env carries it, and it holds nothing that can change."""
        wire = self.__dict__.get("_wire")
        if wire is None:
            wire = super().to_wire()
            object.__setattr__(self, "_wire", wire)
        return wire


@dataclass(frozen=True, eq=False, kw_only=True)
class Status(Message):
    """Control's view of one environment: Algorithm 1 mode, corrections in order, goal progress."""

    TYPE: ClassVar[str] = "status"
    env: int = fld(ENV)
    tick: int = fld(TICK, doc="tick of the latest state control received")
    stamp: float = fld(STAMP)
    mode: str = fld(Str(choices=MODES))
    goal: tuple[float, float] | None = fld(Opt(Vec(2)), default=None, doc="task goal, or null")
    position: tuple[float, float] = fld(Vec(2), default=(0.0, 0.0))
    distance_to_goal: float | None = fld(Opt(Float(0.0)), default=None, doc="metres to the task goal, or null")
    reached: bool = fld(Bool(), default=False, doc="task goal within the success radius, or directive reached")
    language_cost: float = fld(Float(), default=1.0, doc="directive's L at the robot (1 without one)")
    active: tuple[str, ...] = fld(List(CORRECTION_ID), default=(), doc="ids of active corrections, in order")
    corrections: tuple[CorrectionInfo, ...] = fld(
        List(Nested(CorrectionInfo), 1024), default=(), doc="every correction applied here, in order"
    )
    observed: bool = fld(Bool(), default=False, doc="control has a collision mask from perception")

    @property
    def applied_ids(self) -> set[str]:
        return {c.id for c in self.corrections}

    def correction(self, cid: str) -> CorrectionInfo | None:
        for c in self.corrections:
            if c.id == cid:
                return c
        return None


# ---------------------------------------------------------------------------
# queries
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False, kw_only=True)
class CorrectRequest(Message):
    """``lc/correct``: a correction for a list of environments (empty: every env inference holds an observation for)."""

    TYPE: ClassVar[str] = "correct"
    id: str = fld(CORRECTION_ID)
    text: str = fld(Str(MAX_TEXT_CHARS))
    envs: tuple[int, ...] = fld(List(ENV, MAX_ENVS_PER_REQUEST), default=())
    stamp: float = fld(STAMP, default=0.0, doc="client clock when said")
    preview: bool = fld(Bool(), default=False, doc="predict and return the maps, apply nothing")
    keep: bool = fld(Bool(), default=False, doc="constraints survive a reset of the env, re-grounded in the new scene")
    yes: bool = fld(Bool(), default=False, doc="apply a reading refused only as unsure without asking back")
    confirm: str | None = fld(
        Opt(CORRECTION_ID),
        default=None,
        doc="answer yes to the question an earlier correction of this id was asked back with: apply exactly the "
        "reading it proposed (text is then only a label)",
    )


@dataclass(frozen=True, eq=False, kw_only=True)
class Ack(Message):
    """Inference's answer for one targeted environment."""

    TYPE: ClassVar[str] = "ack"
    env: int = fld(ENV)
    ok: bool = fld(Bool())
    kind: str | None = fld(Opt(Str(choices=KINDS)), default=None)
    reading: str = fld(Str(128), default="", doc="how the text was read: its type and the object it names")
    error: str | None = fld(Opt(Str(1024)), default=None)
    latency_ms: float = fld(Float(0.0), default=0.0, doc="request received -> map published")
    id: str | None = fld(Opt(CORRECTION_ID), default=None, doc="the id control applies this part under")
    part: int = fld(Int(0, MAX_PARTS - 1), default=0, doc="which part of a compound text, 0-based")
    part_text: str = fld(Str(MAX_TEXT_CHARS), default="", doc="the words of that part")
    waits_for: str | None = fld(Opt(CORRECTION_ID), default=None, doc="the goal part it runs after, or null")
    proposal: str = fld(
        Str(MAX_TEXT_CHARS),
        default="",
        doc="refused only as unsure: the reading asked back about, in words ('go to the left of the bleach "
        "bottle'); `confirm` with this ack's id applies it",
    )


@dataclass(frozen=True, eq=False, kw_only=True)
class Preview(Message):
    """Predicted maps for ``say --preview`` (nothing is applied)."""

    TYPE: ClassVar[str] = "preview"
    env: int = fld(ENV)
    size_m: float = fld(SIZE_M)
    robot_xy: tuple[float, float] = fld(Vec(2))
    image: np.ndarray = fld(RGB)
    position: np.ndarray = fld(MAP_F32)
    velocity: np.ndarray = fld(MAP_F32)
    mask: np.ndarray = fld(MAP_F32, doc="mask probability")
    mask_low: float = fld(Float(0.0, 1.0), default=0.5, doc="the model's mask reading: ruled out at or under this")
    mask_high: float = fld(Float(0.0, 1.0), default=0.5, doc="the model's mask reading: on the path at or over this")


@dataclass(frozen=True, eq=False, kw_only=True)
class CorrectReply(Message):
    TYPE: ClassVar[str] = "correct_reply"
    id: str = fld(CORRECTION_ID)
    acks: tuple[Ack, ...] = fld(
        List(Nested(Ack), MAX_ENVS_PER_REQUEST * MAX_PARTS), doc="one per targeted env and part, part by part"
    )
    inference_ms: float = fld(Float(0.0), default=0.0, doc="time in the model call")
    received_stamp: float = fld(STAMP, default=0.0)
    published_stamp: float = fld(STAMP, default=0.0)
    batch: int = fld(Int(1, 4096), default=1, doc="requests answered by the same model call")
    previews: tuple[Preview, ...] = fld(List(Nested(Preview), 16), default=())


@dataclass(frozen=True, eq=False, kw_only=True)
class ErrorReply(Message):
    """Sent with ``reply_err`` when a query cannot be answered at all."""

    TYPE: ClassVar[str] = "error"
    error: str = fld(Str(2048, 1))
    field: str = fld(Str(256), default="", doc="the offending field, if any")


@dataclass(frozen=True, eq=False, kw_only=True)
class SceneObject(Message):
    TYPE: ClassVar[str] = "object"
    key: str = fld(Str(64, 1))
    x: float = fld(Float())
    y: float = fld(Float())
    yaw_deg: int = fld(Int(-360, 360))


@dataclass(frozen=True, eq=False, kw_only=True)
class SceneInfo(Message):
    """``lc/env/{env}/scene``: the scene, for pictures and tools (control never uses it for planning)."""

    TYPE: ClassVar[str] = "scene"
    env: int = fld(ENV)
    tick: int = fld(TICK)
    scene_seed: int = fld(SEED)
    size_m: float = fld(SIZE_M)
    objects: tuple[SceneObject, ...] = fld(List(Nested(SceneObject), 16))
    start: tuple[float, float] = fld(Vec(2))
    trajectory: np.ndarray = fld(
        Arr(("float32",), 2, fixed={1: 2}, max_rows=100_000), doc="(M, 2) positions since reset"
    )
    view: np.ndarray = fld(
        Arr(("uint8",), 3, fixed={2: 3}, square=True, min_side=0, max_side=1024),
        default_factory=lambda: np.zeros((0, 0, 3), np.uint8),
        doc="a perspective RGB picture of the arm over the table (Franka world; (0, 0, 3) in 2-D)",
    )


@dataclass(frozen=True, eq=False, kw_only=True)
class ResetRequest(Message):
    """``lc/sim/reset``: new scenes (seed + env) and robots at their first start."""

    TYPE: ClassVar[str] = "reset"
    seed: int | None = fld(Opt(SEED), default=None, doc="base seed; null keeps the current one")
    envs: tuple[int, ...] = fld(List(ENV, MAX_ENVS_PER_REQUEST), default=(), doc="empty: all")


@dataclass(frozen=True, eq=False, kw_only=True)
class ResetReply(Message):
    TYPE: ClassVar[str] = "reset_reply"
    envs: tuple[int, ...] = fld(List(ENV, MAX_ENVS_PER_REQUEST))
    seeds: tuple[int, ...] = fld(List(SEED, MAX_ENVS_PER_REQUEST))


@dataclass(frozen=True, eq=False, kw_only=True)
class CaptureRequest(Message):
    """``lc/sim/capture``: publish camera frames now."""

    TYPE: ClassVar[str] = "capture"
    envs: tuple[int, ...] = fld(List(ENV, MAX_ENVS_PER_REQUEST), default=(), doc="empty: all")


@dataclass(frozen=True, eq=False, kw_only=True)
class EnvList(Message):
    """Reply listing the environments a request touched."""

    TYPE: ClassVar[str] = "envs"
    envs: tuple[int, ...] = fld(List(ENV, MAX_ENVS_PER_REQUEST))


@dataclass(frozen=True, eq=False, kw_only=True)
class GoalRequest(Message):
    """``lc/env/{env}/goal``: set (or with null, remove) the task goal; the reply is the env's Status."""

    TYPE: ClassVar[str] = "goal"
    goal: tuple[float, float] | None = fld(Opt(Vec(2)))


@dataclass(frozen=True, eq=False, kw_only=True)
class ClearRequest(Message):
    """``lc/control/clear``: drop every correction of the listed envs (empty: all); reply EnvList."""

    TYPE: ClassVar[str] = "clear"
    envs: tuple[int, ...] = fld(List(ENV, MAX_ENVS_PER_REQUEST), default=())


@dataclass(frozen=True, eq=False, kw_only=True)
class RemoveRequest(Message):
    """``lc/control/remove``: take one acting correction away in each listed env (empty: all); reply RemoveReply."""

    TYPE: ClassVar[str] = "remove"
    envs: tuple[int, ...] = fld(List(ENV, MAX_ENVS_PER_REQUEST), default=(), doc="empty: every env this control runs")
    id: str | None = fld(Opt(CORRECTION_ID), default=None, doc="the correction to remove; null: the latest acting one")


@dataclass(frozen=True, eq=False, kw_only=True)
class Removal(Message):
    """What a remove did in one env."""

    TYPE: ClassVar[str] = "removal"
    env: int = fld(ENV)
    removed: str | None = fld(Opt(CORRECTION_ID), doc="id taken away, or null when nothing matched")
    active: tuple[str, ...] = fld(List(CORRECTION_ID), doc="ids still acting in this env, oldest first")


@dataclass(frozen=True, eq=False, kw_only=True)
class RemoveReply(Message):
    TYPE: ClassVar[str] = "remove_reply"
    envs: tuple[Removal, ...] = fld(List(Nested(Removal), MAX_ENVS_PER_REQUEST), doc="one per targeted env")

    @property
    def removed(self) -> int:
        return sum(r.removed is not None for r in self.envs)


@dataclass(frozen=True, eq=False, kw_only=True)
class CostMaps(Message):
    """``lc/env/{env}/costmap``: the maps control plans with now."""

    TYPE: ClassVar[str] = "costmap"
    env: int = fld(ENV)
    size_m: float = fld(SIZE_M)
    goal: np.ndarray = fld(MAP_F32, doc="the directive's masked cost (0 without one)")
    constraint: np.ndarray = fld(MAP_F32, doc="sum of the constraints' position maps")
    collision: np.ndarray = fld(MAP_U8)

    def validate(self) -> None:
        _same_square("costmap", ("goal", self.goal), ("constraint", self.constraint), ("collision", self.collision))


@dataclass(frozen=True, eq=False, kw_only=True)
class Counter(Message):
    TYPE: ClassVar[str] = "counter"
    name: str = fld(Str(256, 1))
    value: int = fld(Int(0))


@dataclass(frozen=True, eq=False, kw_only=True)
class Stats(Message):
    """``lc/stats/{entity}/{instance}``: a service's counters (bad input per key, work done)."""

    TYPE: ClassVar[str] = "stats"
    entity: str = fld(Str(choices=SERVICES))
    instance: str = fld(Str(64, 1))
    uptime_s: float = fld(Float(0.0))
    counters: tuple[Counter, ...] = fld(List(Nested(Counter), 1024))

    def counter(self, name: str) -> int:
        return sum(c.value for c in self.counters if c.name == name)
