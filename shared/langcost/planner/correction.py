"""Algorithm 1 of the paper: how language costs join the planner's cost.

* A correction whose mask is all ones is a **constraint**: it is appended to
  a list that only grows (until cleared) and stays active.
* Any other mask makes it a **goal directive**: the task cost is switched off
  while it is active; once the language cost at the robot falls under eps the
  directive is done and the task cost is restored. eps is counted from the
  directive's lowest cost (``Algorithm1Config.eps_from_floor``): a predicted
  map's minimum is rarely the target's 0.
* With no task goal, a directive is the only goal and stays active (the
  robot holds the directive's minimum instead of drifting).

The masked language cost used by the planner is ``C*M + c_off*(1-M)``: where
the mask rules a state out it takes the fixed high cost of the training
targets. With ``c_off = 0`` this is the literal ``C*M``, which would make every
masked-out state a zero-cost minimum.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from langcost.config import Algorithm1Config
from langcost.instructions import Kind
from langcost.planner.grid_paths import grid_distances
from langcost.world.render import narrow_cells

# the geodesic reading's goal: a soft minimum of C over this many pixels round its lowest cell, each weighted by
# exp(-(C - C_min) / temperature); a wider, warmer window places the goal in the open rather than on one noisy cell
SOFT_GOAL_RADIUS_PX = 5
SOFT_GOAL_TEMPERATURE = 0.02
# the geodesic C at the robot stays under 1 / sqrt(this) however long the way round is (see geodesic_goal_cost)
ROBOT_HEADROOM = 1.5
MIN_CONSTRAINT_SLOPE = 0.25  # a constraint map spanning less than this is flat (a speed constraint)


@dataclass(frozen=True)
class LanguageCost:
    """One correction's predicted maps, normalised to [0, 1], shape (H, W) each.

    position: C (position cost map); velocity: the velocity map, whose value
    v encodes speed up (0), slow down (0.5) or no constraint (1), i.e. the
    paper's 0 / 1 / 2 divided by 2; mask: M.
    """

    id: str
    text: str
    position: np.ndarray
    velocity: np.ndarray
    mask: np.ndarray
    assigned_kind: str | None = None  # set by inference, which classifies at the model's resolution

    def kind(self, cfg: Algorithm1Config) -> str:
        return self.assigned_kind or classify_mask(self.mask, cfg)

    def masked_cost(self, cfg: Algorithm1Config) -> np.ndarray:
        """C where the mask holds (M > 0.5), the fixed off-mask cost where it rules a state out."""
        m = (np.asarray(self.mask) > 0.5).astype(np.float32)
        return (self.position * m + cfg.off_mask_cost * (1 - m)).astype(np.float32)

    def speed_weights(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-position (fast, slow) weights decoded from the velocity map (1 where the map says so)."""
        m = np.clip(self.velocity, 0, 1) * 2.0  # back to the paper's 0 / 1 / 2
        fast = np.clip(1 - np.abs(m - 0.0), 0, 1)
        slow = np.clip(1 - np.abs(m - 1.0), 0, 1)
        return fast.astype(np.float32), slow.astype(np.float32)


@dataclass(frozen=True)
class MaskReading:
    """How a goal mask's probabilities become the planner's cost (see ``Algorithm1Config.mask_low``)."""

    low: float = Algorithm1Config.mask_low
    high: float = Algorithm1Config.mask_high
    off_cost: float = Algorithm1Config.off_mask_cost

    @classmethod
    def of(cls, algo: Algorithm1Config, stored: list[float] | tuple[float, float] | None = None) -> MaskReading:
        """The checkpoint's calibrated (low, high) where it has one, else the config's."""
        low, high = stored if stored else (algo.mask_low, algo.mask_high)
        return cls(float(low), float(high), algo.off_mask_cost)

    def weight(self, prob: np.ndarray) -> np.ndarray:
        """0 (ruled out) .. 1 (on the path) per state."""
        if self.high <= self.low:
            return (prob > self.low).astype(np.float32)
        return np.clip((prob - self.low) / (self.high - self.low), 0.0, 1.0).astype(np.float32)

    def cost(self, position: np.ndarray, prob: np.ndarray) -> np.ndarray:
        """C as the planner reads it: C where the mask is sure, the off-mask cost where it rules a state out."""
        w = self.weight(prob)
        return (position * w + self.off_cost * (1 - w)).astype(np.float32)


def geodesic_goal_cost(
    directive: LanguageCost,
    collision: np.ndarray,
    off_factor: float,
    cfg: Algorithm1Config | None = None,
    robot: tuple[float, float] | None = None,
    centres: np.ndarray | None = None,
    past_px: float = 0.0,
) -> np.ndarray:
    """A goal directive's C rebuilt from its corridor and goal as its training target is made.

    A training target is sqrt(r / diagonal) with r the path length still to go to the goal. A predicted
    C only approximates that, and where its band hugs an object's corner it can hold a local minimum
    short of the goal, where the planner stops. Here the goal is a soft minimum of C on the mask
    (:func:`soft_minimum`), r the shortest 8-connected distance to it through free cells, a step costing
    ``off_factor`` times more off the mask than on it (:func:`grid_distances`), and the result has no
    minimum but the goal. States with no way to it cost 1. A step through a slit narrower than three cells
    costs ``cfg.goal_geodesic_narrow_factor`` times more (:func:`narrow_cells`), so the way round keeps to
    passages the planner's samples get through. Within the distance at which Algorithm 1 hands back
    (``cfg.eps``) r is the straight line to the goal. An empty mask or a table with no free cell falls back
    to the mask reading of ``cfg``.

    ``robot`` is the robot's (row, col) in this map's pixels when known: a goal the robot has no way to
    through free cells then moves to one it has (:func:`reachable_goal`), since a goal it cannot reach
    leaves it no pull at all. ``centres`` (the perceived objects' (row, col)) and ``past_px`` place a goal
    drawn on a blocked cell (:func:`outward_goal`).
    """
    cfg = cfg or Algorithm1Config()
    cost, on = directive.position, directive.mask > 0.5
    h, w = cost.shape
    if collision.shape != cost.shape:
        collision = cv2.resize(collision.astype(np.float32), (w, h), interpolation=cv2.INTER_NEAREST)
    free = collision < 0.5
    if not on.any() or not free.any():
        return directive.masked_cost(cfg)
    rr, cc = np.mgrid[0:h, 0:w]
    drawn = np.unravel_index(int(np.argmin(np.where(on, cost, np.inf))), cost.shape)
    goal, moved = reachable_goal(free, on, (int(drawn[0]), int(drawn[1])), robot, centres, past_px)
    factor = np.where(on, 1.0, off_factor) * np.where(narrow_cells(free), cfg.goal_geodesic_narrow_factor, 1.0)
    r = grid_distances(free, factor, goal)
    # the goal between pixel centres: r corrected by the straight-line difference from the cell to the soft
    # minimum of C (or to the moved goal), so the planner settles there, not on a cell centre
    sub = moved if moved is not None else soft_minimum(cost, on & free, goal)
    straight = np.hypot(rr - sub[0], cc - sub[1])
    r = r - np.hypot(rr - goal[0], cc - goal[1]) + straight
    scale = np.hypot(h, w)
    if robot is not None:  # a way round longer than the diagonal would flatten C to 1 at the robot: no pull
        at = r[_cell_in(robot, cost.shape)]
        scale = max(scale, float(at) * ROBOT_HEADROOM) if np.isfinite(at) else scale
    # where Algorithm 1 hands back (C under eps: r under eps^2 x scale) a robot has arrived from whatever side:
    # there r is the straight line to the goal, so one beside the corridor's end is not held off by its steps;
    # only where a free way about that short exists (r within off_factor of it), never across a wall
    beside = (straight < cfg.eps**2 * scale) & (r <= off_factor * (straight + 1.0))
    r = np.where(beside, np.minimum(r, straight), r)
    out = np.sqrt(np.clip(r / scale, 0.0, 1.0))
    out[~np.isfinite(r)] = 1.0
    return out.astype(np.float32)


def reachable_goal(
    free: np.ndarray,
    on: np.ndarray,
    goal: tuple[int, int],
    robot: tuple[float, float] | None = None,
    centres: np.ndarray | None = None,
    past_px: float = 0.0,
) -> tuple[tuple[int, int], np.ndarray | None]:
    """Where a goal drawn at ``goal`` is planned to: the cell itself when the robot can get there.

    A goal drawn inside what the robot cannot enter (a pixel into an object, or beside a bottle the Franka
    arm's hand does not fit at) moves out on the same side of the same object (:func:`outward_goal`); the
    moved goal is returned too, between cell centres, for the cost's minimum. With ``robot`` given, the goal
    must also lie in the robot's free region (8-connected); one that does not goes to the nearest cell of that
    region, on the mask where the mask reaches it: the mask is the corridor toward the goal's side.
    """
    moved = outward_goal(free, goal, centres, past_px) if not free[goal] else None
    if moved is not None:
        goal = _cell_in(moved + 0.5, free.shape)
    allowed = robot_region(free, robot) if robot is not None else free
    if allowed[goal]:
        return goal, moved
    return _nearest(allowed & on if (allowed & on).any() else allowed, goal), None


def robot_region(free: np.ndarray, robot: tuple[float, float]) -> np.ndarray:
    """The free cells 8-connected to the robot's (or to the free cell nearest it, when it stands on a blocked one)."""
    cell = _cell_in(robot, free.shape)
    if not free[cell]:
        cell = _nearest(free, cell)
    _, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=8)
    return labels == labels[cell]


def _cell_in(rc: tuple[float, float] | np.ndarray, shape: tuple[int, ...]) -> tuple[int, int]:
    """The map cell holding a (row, col) point, clamped onto the map."""
    return min(max(int(rc[0]), 0), shape[0] - 1), min(max(int(rc[1]), 0), shape[1] - 1)


def _nearest(pool: np.ndarray, cell: tuple[int, int]) -> tuple[int, int]:
    """The cell of ``pool`` (bool, not empty) nearest ``cell`` in straight-line distance."""
    rows, cols = np.nonzero(pool)
    k = int(np.argmin(np.hypot(rows - cell[0], cols - cell[1])))
    return int(rows[k]), int(cols[k])


def outward_goal(
    free: np.ndarray, cell: tuple[int, int], centres: np.ndarray | None = None, past_px: float = 0.0
) -> np.ndarray | None:
    """(row, col) between cell centres: a goal drawn on a blocked cell, moved out as a task's goal is for the arm.

    The way out is the table axis nearest the direction from the centre of the perceived object nearest the cell
    (``centres``: (K, 2) rows and cols; without any, the centre of the blocked region holding the cell) to the
    cell: every goal the language places beside an object lies along a table axis from its centre, so a goal
    drawn off that line moves out on the line itself (a perceived object's; the blocked region's own centre is
    not an object's, and from it the goal moves out parallel to the axis). It runs to where it first enters a
    free cell, then ``past_px`` further where that is free too: a goal lies as far off the edge of where the robot
    can be as a goal beside an object lies off the object. None where the ray leaves the map first.
    """
    start = np.asarray(cell, np.float64)
    seen = centres is not None and len(centres) > 0
    if seen:
        origin = centres[int(np.argmin(np.hypot(centres[:, 0] - cell[0], centres[:, 1] - cell[1])))]
    else:
        _, labels = cv2.connectedComponents((~free).astype(np.uint8), connectivity=8)
        rows, cols = np.nonzero(labels == labels[cell])
        origin = np.array([rows.mean(), cols.mean()])
    d = start - origin
    if float(np.linalg.norm(d)) < 0.5:
        return None
    axis = int(abs(d[1]) > abs(d[0]))
    d = np.where(np.arange(2) == axis, np.sign(d), 0.0)

    def free_at(p: np.ndarray) -> bool | None:
        r, c = int(round(p[0])), int(round(p[1]))
        return bool(free[r, c]) if 0 <= r < free.shape[0] and 0 <= c < free.shape[1] else None

    on_line = np.where(np.arange(2) == axis, start, origin)
    if seen and free_at(on_line) is False:  # onto the object's own axis line, where that is inside the region too
        start = on_line

    for k in np.arange(1, 8 * sum(free.shape)) * 0.25:
        p = start + k * d
        here = free_at(p)
        if here is None:
            return None
        if here:
            past = p + past_px * d
            return past if past_px > 0 and free_at(past) else p
    return None


def soft_minimum(cost: np.ndarray, on: np.ndarray, cell: tuple[int, int]) -> np.ndarray:
    """(row, col) between pixel centres: the mean of the mask's cells near ``cell``, weighted toward low C."""
    h, w = cost.shape
    r0, c0 = max(cell[0] - SOFT_GOAL_RADIUS_PX, 0), max(cell[1] - SOFT_GOAL_RADIUS_PX, 0)
    r1, c1 = min(cell[0] + SOFT_GOAL_RADIUS_PX + 1, h), min(cell[1] + SOFT_GOAL_RADIUS_PX + 1, w)
    rr, cc = np.mgrid[r0:r1, c0:c1]  # the window the radius reaches, not the whole map
    near = on[r0:r1, c0:c1] & (np.hypot(rr - cell[0], cc - cell[1]) <= SOFT_GOAL_RADIUS_PX)
    if not near.any():  # the cell was moved off the mask onto the nearest free cell
        return np.array(cell, np.float64)
    window = cost[r0:r1, c0:c1]
    wts = np.exp(-(window[near] - window[near].min()) / SOFT_GOAL_TEMPERATURE)
    return np.array([np.sum(wts * rr[near]), np.sum(wts * cc[near])]) / wts.sum()


def constraint_cost(position: np.ndarray, length: float) -> np.ndarray:
    """A constraint's position map as the planner reads it (see ``Algorithm1Config.stay_away_length``).

    A map spanning under MIN_CONSTRAINT_SLOPE ("slower", "faster": flat, about 0.001 as predicted) stays as
    it is at any length, so stretching never turns noise into a push.
    """
    if length <= 0:
        return position
    lo, hi = float(position.min()), float(position.max())
    if hi - lo < MIN_CONSTRAINT_SLOPE:
        return position
    stretched = (position - lo) / (hi - lo)
    return np.exp(-(1.0 - stretched) / length).astype(np.float32)


def classify_mask(mask: np.ndarray, cfg: Algorithm1Config) -> Kind:
    """``constraint`` when the mask is all ones (up to a tolerance), else ``goal``."""
    frac = float((np.asarray(mask) > 0.5).mean())
    return Kind.CONSTRAINT if frac >= cfg.constraint_mask_fraction else Kind.GOAL


@dataclass
class CorrectionState:
    """Algorithm 1's bookkeeping for one environment."""

    cfg: Algorithm1Config = field(default_factory=Algorithm1Config)
    task_goal: tuple[float, float] | None = None
    constraints: list[LanguageCost] = field(default_factory=list)
    directive: LanguageCost | None = None
    directive_reached: bool = False
    directive_floor: float = 0.0  # the directive's lowest masked cost, where eps is counted from
    history: list[dict] = field(default_factory=list)  # applied corrections, in order
    version: int = 0  # bumped whenever the composed cost changes

    @property
    def applied_ids(self) -> set[str]:
        return {h["id"] for h in self.history}

    def apply(self, lc: LanguageCost) -> str:
        """Add a correction; returns its kind. A correction id seen before is ignored."""
        kind = lc.kind(self.cfg)
        if lc.id in self.applied_ids:
            return kind
        if kind == Kind.CONSTRAINT:
            self.constraints.append(lc)
        else:
            self.directive = lc
            self.directive_reached = False
            self.directive_floor = float(lc.masked_cost(self.cfg).min()) if self.cfg.eps_from_floor else 0.0
        self.history.append({"id": lc.id, "text": lc.text, "kind": kind, "state": "active"})
        self.version += 1
        return kind

    def set_goal(self, goal: tuple[float, float] | None) -> None:
        self.task_goal = goal
        self.version += 1

    def clear(self) -> None:
        """Drop every correction (constraints and directive); the task goal stays."""
        self.constraints.clear()
        self.directive = None
        self.directive_reached = False
        for h in self.history:
            if h["state"] == "active":
                h["state"] = "cleared"
        self.version += 1

    @property
    def live_ids(self) -> list[str]:
        """Ids of the corrections acting now, oldest first (constraints, then the directive)."""
        live = {c.id for c in self.constraints} | ({self.directive.id} if self.directive is not None else set())
        return [h["id"] for h in self.history if h["id"] in live]

    def remove(self, cid: str | None = None) -> str | None:
        """Take one acting correction away (``None``: the latest); returns its id, or None if none acts.

        Removing the directive hands the robot back to its task at once, as reaching it would; removing a
        constraint drops its map. The history keeps the entry as ``removed``.
        """
        live = self.live_ids
        if not live or (cid is not None and cid not in live):
            return None
        cid = live[-1] if cid is None else cid
        if self.directive is not None and self.directive.id == cid:
            self.directive = None
            self.directive_reached = False
        else:
            self.constraints = [c for c in self.constraints if c.id != cid]
        for h in self.history:
            if h["id"] == cid:
                h["state"] = "removed"
        self.version += 1
        return cid

    def update(self, language_cost_at_robot: float) -> bool:
        """Called every control step with L(s_t); returns True if the directive just finished."""
        if self.directive is None or language_cost_at_robot - self.directive_floor >= self.cfg.eps:
            return False
        self.directive_reached = True
        if self.task_goal is None:
            return False  # language is the only goal: keep holding it
        for h in self.history:
            if self.directive is not None and h["id"] == self.directive.id:
                h["state"] = "done"
        self.directive = None
        self.version += 1
        return True

    @property
    def task_active(self) -> bool:
        return self.task_goal is not None and self.directive is None

    @property
    def mode(self) -> str:
        if self.directive is not None:
            return "directive" if self.task_goal is not None else "language_goal"
        return "task" if self.task_goal is not None else "idle"

    def inputs(self) -> MapInputs:
        """What the planner's maps are built from now (frozen: safe to build on another thread)."""
        return MapInputs(self.directive, tuple(self.constraints), self.cfg)

    def composed_maps(self, collision: np.ndarray, goal: np.ndarray | None = None) -> np.ndarray:
        """The planner's (C, H, W) map stack for this environment (see costs.MAP_CHANNELS).

        ``goal`` is the directive's goal map when it was built already (:func:`goal_map`); eps is then
        counted from that map's floor.
        """
        out = compose_maps(self.inputs(), collision, goal)
        if self.directive is not None and self.cfg.eps_from_floor:  # the map the planner gets is the one eps counts on
            self.directive_floor = float(out[1].min())
        return out


@dataclass(frozen=True)
class MapInputs:
    """An environment's corrections as the planner's maps are built from them."""

    directive: LanguageCost | None
    constraints: tuple[LanguageCost, ...]
    cfg: Algorithm1Config


def goal_map(
    directive: LanguageCost,
    collision: np.ndarray,
    cfg: Algorithm1Config,
    robot: tuple[float, float] | None = None,
    centres: np.ndarray | None = None,
    past_px: float = 0.0,
) -> np.ndarray:
    """A directive's goal channel: the geodesic reading (the costly part of a map stack), or the mask reading.

    ``robot``: the robot's (row, col) in the directive map's pixels, where known; ``centres``, ``past_px``:
    the perceived objects' (row, col) and the goal offset in those pixels (see :func:`reachable_goal`).
    """
    if cfg.goal_geodesic_off_factor > 0:
        return geodesic_goal_cost(directive, collision, cfg.goal_geodesic_off_factor, cfg, robot, centres, past_px)
    return directive.masked_cost(cfg)


def compose_maps(inputs: MapInputs, collision: np.ndarray, goal: np.ndarray | None = None) -> np.ndarray:
    """The (C, H, W) map stack of ``inputs`` over ``collision``; ``goal`` reuses a goal channel built before."""
    h, w = collision.shape
    out = np.zeros((5, h, w), np.float32)
    out[0] = collision
    if inputs.directive is not None:
        out[1] = goal if goal is not None else goal_map(inputs.directive, collision, inputs.cfg)
        fast, slow = inputs.directive.speed_weights()
        out[3] += fast
        out[4] += slow
    for c in inputs.constraints:
        out[2] += constraint_cost(c.position, inputs.cfg.stay_away_length) * (c.mask > 0.5)
        fast, slow = c.speed_weights()
        out[3] += fast
        out[4] += slow
    return out
