"""Simulated users who correct the robot in words, seeing only what a person watching sees.

A :class:`Corrector` watches one episode: the scene, the robot's position and
the task goal. It never sees the model's output or the planner's internals
(this module imports nothing from ``langcost.model`` or ``langcost.planner``).
When the robot is stuck it works out where the robot should go next and says
it the way the templates say it:

1. **Stuck**: over the last ``window_steps`` steps the distance to the goal
   did not improve by more than ``progress_m`` *and* the robot moved less
   than ``still_m`` net (a robot on a purposeful detour is left alone).
2. **Where to go**: A* on the collision mask (8-connected, soft clearance
   cost near objects) gives the shortest path from the robot to the goal. The
   *waypoint* is ``overshoot_m`` along that path beyond the first path point
   from which goal-greedy descent reaches the goal, i.e. the first place from
   which a planner minimising the Euclidean distance can finish alone (at
   least ``min_ahead_m`` along the path).
3. **What to say**: among the instructions the scene offers at that moment
   (edge goals above / below / left_of / right_of, behind / in_front_of
   relative to the robot's current position, go_up / ... displacements from
   it) the one whose true goal lies nearest to the waypoint, preferring goals
   from which greedy descent reaches the task goal. Ties (``behind X`` is at
   the same place as an edge goal) go to the plainer phrase. A goal said
   before from (about) the same robot position is not said again: it did
   not help, so a person would try another.

A :class:`RouteUser` is the composition user (the paper's Fig. 7): it says a
fixed list of directives one after another, the next one when the robot got
within ``waypoint_radius_m`` of the current one's goal (or stalled on it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from langcost.language.templates import Instruction, Phrasings
from langcost.rollout.routes import Grid, astar, basin_share, goal_basin, path_to_world, point_along
from langcost.world.scene import DIRECTIONAL_TYPES, EDGE_TYPES, Goal, Scene

# plainer phrases first: absolute edges, then displacements, then robot-relative references
TYPE_PREFERENCE: tuple[str, ...] = tuple(EDGE_TYPES) + tuple(DIRECTIONAL_TYPES) + ("in_front_of", "behind")


@dataclass(frozen=True)
class CorrectorConfig:
    """When the simulated user speaks, how it plans the way home, and the budget it grants."""

    window_steps: int = 25  # stuck: judged over this many steps
    progress_m: float = 0.005  # ... no improvement of the goal distance by more than this
    still_m: float = 0.02  # ... and a net displacement under this
    max_corrections: int = 1
    grid_px: int = 128  # A* grid side (the planner's collision map resolution)
    clearance_m: float = 0.015  # A* pays extra for cells closer than this to an object
    clearance_weight: float = 4.0  # extra cost per step at zero clearance, in step lengths
    overshoot_m: float = 0.02  # waypoint: this far along the path past the first "finishable" point
    min_ahead_m: float = 0.05  # waypoint at least this far along the path from the robot
    extra_steps: int = 150  # each correction extends the episode's budget to t + extra_steps
    basin_margin_m: float = 0.02  # prefer goals whose surroundings within this are in the basin too
    waypoint_radius_m: float = 0.02  # RouteUser: a directive counts as reached within this
    types: tuple[str, ...] = TYPE_PREFERENCE  # instruction types the user may say

    def __post_init__(self) -> None:
        if self.window_steps < 2:
            raise ValueError("window_steps: must be >= 2")
        if self.progress_m < 0 or self.still_m <= 0:
            raise ValueError("progress_m / still_m: must be >= 0 / > 0")
        if self.max_corrections < 0:
            raise ValueError("max_corrections: must be >= 0")
        if not 16 <= self.grid_px <= 512:
            raise ValueError("grid_px: must be in [16, 512]")
        if self.extra_steps < 1:
            raise ValueError("extra_steps: must be >= 1")
        unknown = set(self.types) - set(TYPE_PREFERENCE)
        if unknown:
            raise ValueError(f"types: not goal directives: {sorted(unknown)}")


# ---- geometry on the grid ------------------------------------------------------------


# ---- choosing what to say ------------------------------------------------------------
@dataclass(frozen=True)
class Choice:
    """Where the user wants the robot and the instruction naming the nearest place to it."""

    goal: Goal  # the instruction's true goal
    waypoint: tuple[float, float]
    path: np.ndarray  # (M, 2) the A* path from the robot to the task goal, metres
    finishes: bool  # greedy descent reaches the task goal from the instruction's goal
    candidates: int


GoalFit = Callable[[Scene, Goal], "Goal | None"]


def candidate_goals(scene: Scene, robot: tuple[float, float], types: tuple[str, ...]) -> list[Goal]:
    """Every goal directive the templates can name from where the robot is now."""
    goals = scene.edge_goals() + scene.robot_relative_goals(robot) + scene.directional_goals(robot)
    return [g for g in goals if g.type in types]


def find_waypoint(
    grid: Grid,
    robot: tuple[float, float],
    goal: tuple[float, float],
    cfg: CorrectorConfig,
    basin: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray] | None:
    """(waypoint, path) from the robot toward the goal, or None when no free path exists."""
    g_cell = grid.nearest_free(grid.cell(goal))
    cells = astar(grid, grid.cell(robot), g_cell, cfg.clearance_m / grid.pm.size_m * grid.px, cfg.clearance_weight)
    if cells is None:
        return None
    basin = goal_basin(grid, g_cell) if basin is None else basin
    path = path_to_world(grid, cells)
    path[0] = robot
    path[-1] = goal
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    first = next((k for k, rc in enumerate(cells) if basin[rc]), len(cells) - 1)
    s = max(cum[first] + cfg.overshoot_m, cfg.min_ahead_m)
    wp, _ = point_along(path, s)
    return wp, path


def choose_instruction(
    scene: Scene,
    robot: tuple[float, float],
    goal: tuple[float, float],
    cfg: CorrectorConfig | None = None,
    grid: Grid | None = None,
    exclude: list[tuple[float, float]] | None = None,
    fit: GoalFit | None = None,
) -> Choice | None:
    """The templated instruction whose goal is nearest the waypoint home (see the module docstring).

    Goals in ``exclude`` (said before, from about here, to no effect) are not said again
    unless nothing else is left. ``fit`` maps each instruction's goal to where the robot would really
    stop for it (the Franka arm: moved out until it fits; None: it cannot be done).
    """
    cfg = cfg or CorrectorConfig()
    grid = grid or Grid.of(scene, cfg.grid_px)
    basin = goal_basin(grid, grid.nearest_free(grid.cell(goal)))
    found = find_waypoint(grid, robot, goal, cfg, basin)
    cands = candidate_goals(scene, robot, cfg.types)
    if fit is not None:
        cands = [f for f in (fit(scene, g) for g in cands) if f is not None]
    if exclude:
        fresh = [g for g in cands if all(math.hypot(g.x - e[0], g.y - e[1]) > 1e-6 for e in exclude)]
        cands = fresh or cands
    if found is None or not cands:
        return None
    wp, path = found
    finishes = [bool(basin[grid.nearest_free(grid.cell((g.x, g.y)))]) for g in cands]
    pool = [i for i, f in enumerate(finishes) if f] or list(range(len(cands)))
    if cfg.basin_margin_m > 0:
        safe = [
            i
            for i in pool
            if finishes[i] and basin_share(grid, basin, (cands[i].x, cands[i].y), cfg.basin_margin_m) >= 0.95
        ]
        pool = safe or pool

    def key(i: int) -> tuple[float, int]:
        g = cands[i]
        return round(math.hypot(g.x - wp[0], g.y - wp[1]), 4), TYPE_PREFERENCE.index(g.type)

    best = min(pool, key=key)
    return Choice(
        goal=cands[best],
        waypoint=(float(wp[0]), float(wp[1])),
        path=path,
        finishes=finishes[best],
        candidates=len(cands),
    )


# ---- the users ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Utterance:
    """One correction as said: when, the text, and the place the speaker meant."""

    t: int
    instruction: Instruction
    goal: tuple[float, float]  # the instruction's true goal
    robot: tuple[float, float]
    waypoint: tuple[float, float] | None = None

    def to_dict(self) -> dict:
        return {
            "t": self.t,
            "text": self.instruction.text,
            "type": self.instruction.type,
            "object": self.instruction.object,
            "goal": list(self.goal),
            "robot": list(self.robot),
            "waypoint": list(self.waypoint) if self.waypoint is not None else None,
        }


@dataclass
class StuckDetector:
    """No progress toward any of the watched points and (almost) no motion over a window of steps."""

    window: int
    progress_m: float
    still_m: float
    positions: list[np.ndarray] = field(default_factory=list)
    distances: list[np.ndarray] = field(default_factory=list)

    def reset(self) -> None:
        self.positions.clear()
        self.distances.clear()

    def push(self, pos: np.ndarray, *targets: tuple[float, float]) -> bool:
        """Stuck: over the window, no target came ``progress_m`` closer and the robot moved under ``still_m``.

        The window restarts when the set of targets changes length (a person watching a new point)."""
        if not targets:
            raise ValueError("push: need at least one target")
        if self.distances and len(self.distances[-1]) != len(targets):
            self.reset()
        self.positions.append(np.asarray(pos, np.float64).copy())
        self.distances.append(np.array([math.hypot(pos[0] - x, pos[1] - y) for x, y in targets]))
        if len(self.distances) <= self.window:
            return False
        then = self.distances[-self.window - 1]
        progress = float(np.max(then - np.min(self.distances[-self.window :], axis=0)))
        moved = float(np.linalg.norm(self.positions[-1] - self.positions[-self.window - 1]))
        return progress < self.progress_m and moved < self.still_m


class Corrector:
    """Watches one episode and speaks when the robot is stuck short of its goal.

    ``observe(pos, t)`` is called after every step with the robot's position;
    it returns an :class:`Utterance` when the user speaks, else None.
    """

    def __init__(
        self,
        scene: Scene,
        goal: tuple[float, float],
        phrasings: Phrasings,
        rng: np.random.Generator,
        cfg: CorrectorConfig | None = None,
        base_steps: int | None = None,
        grid: Grid | None = None,
        fit: GoalFit | None = None,
    ) -> None:
        """``grid``: where the robot can be, for planning the way home (default: the scene's footprints);
        ``fit``: where it would really stop for an instruction's goal (see :func:`choose_instruction`)."""
        self.scene = scene
        self.fit = fit
        self.goal = (float(goal[0]), float(goal[1]))
        self.phrasings = phrasings
        self.rng = rng
        cfg = cfg or CorrectorConfig()
        # the user says only what the phrasings can say
        self.cfg = replace(cfg, types=tuple(t for t in cfg.types if t in phrasings.templates))
        self.base_steps = base_steps or scene.config.step_budget
        self.radius = scene.config.success_radius_m
        self.said: list[Utterance] = []
        self.choices: list[Choice] = []
        self._stuck = StuckDetector(self.cfg.window_steps, self.cfg.progress_m, self.cfg.still_m)
        self._grid: Grid | None = grid
        self._named_reached = False  # the robot came within the success radius of the place last named

    @property
    def budget(self) -> int:
        """Steps this episode may run: the base budget, extended by each correction."""
        if not self.said:
            return self.base_steps
        return max(self.base_steps, self.said[-1].t + self.cfg.extra_steps)

    @property
    def _watched(self) -> tuple[tuple[float, float], ...]:
        """The task goal, and the place last named until the robot arrived there (within the success radius).

        A person who just told the robot where to go waits while it closes on that place, however slowly,
        even when that takes it no nearer the task goal; once it is there, a fresh window watches it go home."""
        if self.said and not self._named_reached:
            return self.goal, self.said[-1].goal
        return (self.goal,)

    def observe(self, pos: np.ndarray, t: int) -> Utterance | None:
        if self.said and math.dist(pos, self.said[-1].goal) < self.radius:
            self._named_reached = True
        stuck = self._stuck.push(np.asarray(pos), *self._watched)
        if not stuck or len(self.said) >= self.cfg.max_corrections or t >= self.budget:
            return None
        if math.hypot(pos[0] - self.goal[0], pos[1] - self.goal[1]) < self.radius:
            return None
        robot = (float(pos[0]), float(pos[1]))
        self._grid = self._grid or Grid.of(self.scene, self.cfg.grid_px)
        # what was said from about here already did not help: a person would try something else
        tried = [u.goal for u in self.said if math.dist(u.robot, robot) < self.cfg.still_m]
        choice = choose_instruction(self.scene, robot, self.goal, self.cfg, self._grid, tried, self.fit)
        self._stuck.reset()
        if choice is None:
            return None
        ins = self.phrasings.make(choice.goal.type, choice.goal.object, self.rng)
        utt = Utterance(
            t=t, instruction=ins, goal=(choice.goal.x, choice.goal.y), robot=robot, waypoint=choice.waypoint
        )
        self.said.append(utt)
        self.choices.append(choice)
        self._named_reached = False
        return utt


class RouteUser:
    """Says ``directives`` one after another (composition in time, the paper's Fig. 7).

    The first is said at the first step; each next one once the robot came
    within ``waypoint_radius_m`` of the current one's goal, or stalled short
    of it (then the current one counts as missed). ``reached`` records, per
    directive, the step it was reached at (None: missed).
    """

    def __init__(
        self, directives: list[Goal], phrasings: Phrasings, rng: np.random.Generator, cfg: CorrectorConfig | None = None
    ) -> None:
        if not directives:
            raise ValueError("directives: need at least one")
        self.directives = directives
        self.phrasings = phrasings
        self.rng = rng
        self.cfg = cfg or CorrectorConfig()
        self.said: list[Utterance] = []
        self.reached: list[int | None] = [None] * len(directives)
        self.finished = False  # the last directive was reached or missed: the task goal is the robot's again
        self._stuck = StuckDetector(self.cfg.window_steps, self.cfg.progress_m, self.cfg.still_m)

    @property
    def current(self) -> int:
        return len(self.said) - 1

    def _say(self, k: int, pos: np.ndarray, t: int) -> Utterance:
        g = self.directives[k]
        ins = self.phrasings.make(g.type, g.object, self.rng)
        utt = Utterance(t=t, instruction=ins, goal=(g.x, g.y), robot=(float(pos[0]), float(pos[1])))
        self.said.append(utt)
        self._stuck.reset()
        return utt

    def observe(self, pos: np.ndarray, t: int) -> Utterance | None:
        if not self.said:
            return self._say(0, pos, t)
        k = self.current
        if self.reached[k] is not None:
            return None  # the last directive was reached: the task goal takes over
        g = self.directives[k]
        if math.hypot(pos[0] - g.x, pos[1] - g.y) < self.cfg.waypoint_radius_m:
            self.reached[k] = t
        elif not self._stuck.push(np.asarray(pos), (g.x, g.y)):
            return None
        if k + 1 < len(self.directives):
            return self._say(k + 1, pos, t)
        self.finished = True
        return None  # the last directive reached or missed: nothing more to say

    @property
    def in_order(self) -> bool:
        """Every directive reached, each after the one before."""
        ts = self.reached
        return all(x is not None for x in ts) and all(a < b for a, b in zip(ts[:-1], ts[1:], strict=False))  # type: ignore[operator]
