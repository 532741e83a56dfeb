"""The instruction types a correction can be, declared once.

Every part of the system that treats types differently (goals in a scene, training targets, the
simulated user, the grammar and the intent reader, how an episode is scored, the report's rows)
reads these declarations instead of spelling type names itself. A type belongs to a *family*,
which says how its goal or map is made:

* ``edge``: the goal beside one edge of the named object, the edge facing ``direction``;
* ``robot_relative``: an edge goal of the named object chosen by where the robot is (``behind``: the
  edge facing away from it);
* ``directional``: a fixed displacement of the robot along ``direction``, no object;
* ``velocity``: a speed constraint (the velocity map), no object, no goal;
* ``stay_away``: a cost that falls away from the named object.

Adding a type to an existing family means one entry here, its phrasings (``phrasings/*.json`` and
the grammar's wording in ``language/grammar.py``) and a test; a new family also needs its goal or
map made in ``world/scene.py`` / ``data/targets.py``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class Kind(StrEnum):
    """Algorithm 1's two cases, the only place they are spelt: a constraint stays (its mask is all ones), a goal
    directive switches the task cost off until it is reached. A member is its string, on the wire and in JSON."""

    CONSTRAINT = "constraint"
    GOAL = "goal"


FAMILIES = ("edge", "robot_relative", "directional", "velocity", "stay_away")
# how an episode of the type succeeds in goal-as-language (language_eval)
SCORING = ("reach", "speed_up", "slow_down", "clearance")
# "clearance" scoring: a stay-away push fades out within about this distance of the object
# (Algorithm1Config.stay_away_length of the map's span); a route that keeps farther off without the
# correction has nothing for it to change, and is not counted (goal-as-language, composition, stack-eval)
STAY_AWAY_REACH_M = 0.07


@dataclass(frozen=True)
class InstructionType:
    """One kind of correction and everything the system needs to know to treat it."""

    name: str
    family: str
    direction: tuple[float, float] | None = None  # edge: the way the edge faces; directional: the displacement
    scoring: str = "reach"
    report_group: str = ""  # the paper's Table III row it counts under
    faces: int = 0  # robot_relative: +1 the edge facing away from the robot (behind), -1 the edge facing it

    @property
    def kind(self) -> Kind:
        """Goal directive or constraint (Algorithm 1's two cases)."""
        return Kind.CONSTRAINT if self.family in ("velocity", "stay_away") else Kind.GOAL

    @property
    def names_object(self) -> bool:
        return self.family in ("edge", "robot_relative", "stay_away")

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise ValueError(f"{self.name}: family {self.family!r} is not one of {FAMILIES}")
        if self.scoring not in SCORING:
            raise ValueError(f"{self.name}: scoring {self.scoring!r} is not one of {SCORING}")
        if (self.direction is not None) != (self.family in ("edge", "directional")):
            raise ValueError(f"{self.name}: a direction belongs to edge and directional types only")
        if (self.faces != 0) != (self.family == "robot_relative") or self.faces not in (-1, 0, 1):
            raise ValueError(f"{self.name}: robot_relative types face +1 (away) or -1 (toward); others 0")


_DECLARED = (
    InstructionType("above", "edge", (0.0, 1.0), report_group="Above"),
    InstructionType("below", "edge", (0.0, -1.0), report_group="Below"),
    InstructionType("left_of", "edge", (-1.0, 0.0), report_group="Left of"),
    InstructionType("right_of", "edge", (1.0, 0.0), report_group="Right of"),
    InstructionType("behind", "robot_relative", report_group="Behind", faces=1),
    InstructionType("in_front_of", "robot_relative", report_group="In front of", faces=-1),
    InstructionType("go_up", "directional", (0.0, 1.0), report_group="Positional"),
    InstructionType("go_down", "directional", (0.0, -1.0), report_group="Positional"),
    InstructionType("go_left", "directional", (-1.0, 0.0), report_group="Positional"),
    InstructionType("go_right", "directional", (1.0, 0.0), report_group="Positional"),
    InstructionType("faster", "velocity", scoring="speed_up", report_group="Velocity"),
    InstructionType("slower", "velocity", scoring="slow_down", report_group="Velocity"),
    InstructionType("stay_away", "stay_away", scoring="clearance", report_group="Stay Away"),
)
TYPES: dict[str, InstructionType] = {t.name: t for t in _DECLARED}


def of_family(*families: str) -> tuple[str, ...]:
    """Type names of the given families, in declaration order."""
    return tuple(t.name for t in _DECLARED if t.family in families)


def instruction_type(name: str) -> InstructionType:
    try:
        return TYPES[name]
    except KeyError:
        raise ValueError(f"unknown instruction type {name!r}: one of {', '.join(TYPES)}") from None


# views the rest of the code reads
EDGE_TYPES: dict[str, tuple[float, float]] = {t.name: t.direction for t in _DECLARED if t.family == "edge"}  # type: ignore[misc]
DIRECTIONAL_TYPES: dict[str, tuple[float, float]] = {
    t.name: t.direction
    for t in _DECLARED
    if t.family == "directional"  # type: ignore[misc]
}
ROBOT_RELATIVE_TYPES = of_family("robot_relative")
OBJECT_RELATIVE_TYPES = of_family("edge", "robot_relative")
VELOCITY_TYPES = of_family("velocity")
CONSTRAINT_TYPES = tuple(t.name for t in _DECLARED if t.kind == Kind.CONSTRAINT)
GOAL_TYPES = tuple(t.name for t in _DECLARED if t.kind == Kind.GOAL)
OBJECT_TYPES = tuple(t.name for t in _DECLARED if t.names_object)
INSTRUCTION_TYPES = tuple(TYPES)


def edge_seen_from(name: str, robot_xy: tuple[float, float], object_xy: tuple[float, float]) -> str:
    """The edge type a robot-relative type means for a robot at ``robot_xy`` and the object at ``object_xy``.

    ``behind`` is the edge whose outward direction points most nearly along robot -> object, ``in_front_of``
    the one pointing back at the robot: the choice ``Scene.robot_relative_goals`` makes for the true goal.
    """
    t = instruction_type(name)
    if t.family != "robot_relative":
        raise ValueError(f"{name!r} is not a robot-relative type")
    vx, vy = object_xy[0] - robot_xy[0], object_xy[1] - robot_xy[1]
    return max(EDGE_TYPES, key=lambda e: t.faces * (EDGE_TYPES[e][0] * vx + EDGE_TYPES[e][1] * vy))


def report_groups() -> dict[str, tuple[str, ...]]:
    """Table III's rows: group label -> the types counted under it, in declaration order."""
    out: dict[str, tuple[str, ...]] = {}
    for t in _DECLARED:
        out[t.report_group] = (*out.get(t.report_group, ()), t.name)
    return out
