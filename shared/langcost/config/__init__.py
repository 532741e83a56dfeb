"""Typed configuration for every part of langcost, in one place.

Each dataclass validates itself on construction and names the offending field,
so a bad flag or environment variable fails at start-up, not mid-episode.
Pixel figures from the paper are given at its 2048-px image scale and converted
to metres through :class:`WorldConfig`.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field, fields
from typing import Any, TypeVar

T = TypeVar("T")

WORLDS = ("2d", "franka")  # the worlds a sim runs (``langcost.world.interface`` makes them)

PAPER_IMAGE_PX = 2048  # the paper's renders are 2048 x 2048


def _check(cond: bool, name: str, msg: str) -> None:
    if not cond:
        raise ValueError(f"{name}: {msg}")


@dataclass(frozen=True)
class WorldConfig:
    """The 2-D table-top world: a point robot in a square workspace (metres)."""

    size_m: float = 0.5  # side of the square workspace, STORM's simple_reacher
    image_px: int = 128  # side of the top-down render given to the model
    dt: float = 0.1  # control period, seconds
    a_max: float = 0.3  # acceleration bound per axis, m/s^2
    v_max: float = 0.15  # the robot's physical speed bound, m/s
    v_cruise: float = 0.1  # the planner's nominal speed limit (a soft cost); "faster" lifts it to v_max
    goal_offset_px: float = 20.0  # goal offset from an edge midpoint, paper px
    success_px: float = 20.0  # success radius, paper px
    starts_per_scene: int = 10
    objects_per_scene: int = 2
    step_budget: int = 200  # control steps an episode may take
    directional_step_m: float = 0.1  # displacement of go_up / go_left / ...

    def __post_init__(self) -> None:
        _check(self.size_m > 0, "size_m", "must be positive")
        _check(16 <= self.image_px <= 2048, "image_px", "must be in [16, 2048]")
        _check(self.dt > 0, "dt", "must be positive")
        _check(self.a_max > 0 and self.v_max > 0, "a_max/v_max", "must be positive")
        _check(0 < self.v_cruise <= self.v_max, "v_cruise", "must be in (0, v_max]")
        _check(self.starts_per_scene >= 1, "starts_per_scene", "must be >= 1")
        _check(self.objects_per_scene in (1, 2, 3), "objects_per_scene", "must be 1, 2 or 3")
        _check(self.step_budget >= 1, "step_budget", "must be >= 1")

    def paper_px_to_m(self, px: float) -> float:
        """Convert a pixel figure at the paper's 2048-px scale to metres."""
        return px * self.size_m / PAPER_IMAGE_PX

    @property
    def success_radius_m(self) -> float:
        return self.paper_px_to_m(self.success_px)

    @property
    def goal_offset_m(self) -> float:
        return self.paper_px_to_m(self.goal_offset_px)

    @property
    def pixel_m(self) -> float:
        return self.size_m / self.image_px


@dataclass(frozen=True)
class CostWeights:
    """Weights of the planner's cost terms (see :mod:`langcost.planner.costs`)."""

    task: float = 1.0  # Euclidean distance to the goal, per metre
    bounds: float = 100.0  # C_joint: distance outside the workspace, per metre
    collision: float = 10.0  # per step inside the binary collision mask
    speed_limit: float = 20.0  # per m/s above the cruise speed (v_max where "faster" applies)
    smooth: float = 0.0  # per (m/s^2)^2 of control
    language: float = 1.0  # goal directive map, per unit of normalised cost
    constraint: float = 1.0  # constraint maps (stay-away, read as Algorithm1Config.stay_away_length says), per unit
    # faster / slower constraints, per unit of speed ratio beyond the target; "faster" is kept
    # under the task cost's scale (metres) so the robot hurries toward its goal, not anywhere
    faster: float = 0.15
    slower: float = 1.0
    fast_ratio: float = 0.9  # "faster": speeds under this fraction of v_max cost
    slow_ratio: float = 0.4  # "slower": speeds over this fraction of v_cruise cost
    brake_m: float = 0.03  # "faster" fades out this close to the task goal
    constraint_fade_m: float = (
        0.1  # constraint maps fade out within this of the task goal, so it stays reachable (0: never)
    )
    terminal_scale: float = 5.0  # extra weight on the last horizon step

    def __post_init__(self) -> None:
        for f in fields(self):
            _check(getattr(self, f.name) >= 0, f.name, "weights must be >= 0")


@dataclass(frozen=True)
class PlannerConfig:
    """STORM-style MPPI: K particles, horizon T, acceleration control."""

    particles: int = 500
    horizon: int = 30
    temperature: float = 0.02  # lambda of the exponential weights (cost units)
    gamma: float = 0.98  # discount of the cost-to-go
    step_size_mean: float = 0.9  # mean update rate
    step_size_cov: float = 0.3  # covariance update rate
    init_std: float = 0.3  # initial sampling std, fraction of a_max
    min_std: float = 0.1
    max_std: float = 1.0
    knots: int = 6  # control knots per horizon for smooth samples
    sample_banks: int = 8  # pre-drawn Halton sample banks, cycled per step
    seed: int = 0
    device: str = "cpu"
    # rollout and cost in one compiled pass per particle (planner/fused.py) instead of tensor operations;
    # the same cost to float32 rounding, used by the control service
    fused: bool = False
    threads: int = 1  # threads of the fused pass
    weights: CostWeights = field(default_factory=CostWeights)

    def __post_init__(self) -> None:
        _check(self.particles >= 4, "particles", "must be >= 4")
        _check(self.horizon >= 2, "horizon", "must be >= 2")
        _check(self.temperature > 0, "temperature", "must be positive")
        _check(0 < self.gamma <= 1, "gamma", "must be in (0, 1]")
        _check(0 < self.step_size_mean <= 1, "step_size_mean", "must be in (0, 1]")
        _check(0 <= self.step_size_cov <= 1, "step_size_cov", "must be in [0, 1]")
        _check(0 < self.min_std <= self.max_std, "min_std", "must be in (0, max_std]")
        _check(2 <= self.knots <= self.horizon, "knots", "must be in [2, horizon]")
        _check(self.sample_banks >= 1, "sample_banks", "must be >= 1")
        _check(1 <= self.threads <= 64, "threads", "must be in [1, 64]")


@dataclass(frozen=True)
class Algorithm1Config:
    """Switching between goal directives and the task cost (paper, Algorithm 1)."""

    # language cost (normalised to [0, 1]) under which a directive is done; with demo costs
    # sqrt(r / diagonal), r = eps^2 x diagonal of path still to go: 0.10 on the 0.5 m table is about 0.7 cm,
    # so a robot handed back to its task has been within the 2 cm a person judges a waypoint reached by even
    # when the map's goal sits a pixel off the meant one (0.15 would hand back at 1.6 cm)
    eps: float = 0.10
    # eps is counted from the directive's own lowest cost: a training target is 0 at its goal, but a
    # predicted map's minimum sits above 0 (often above eps itself), and with the
    # literal L(s) < eps a robot parked on the directive's goal never handed back to the task. False: the
    # paper's literal test.
    eps_from_floor: bool = True
    constraint_mask_fraction: float = 0.98  # mask "all ones" if this fraction is > 0.5
    # How a predicted goal mask (a probability per state) is read: states at or under mask_low are ruled
    # out (the off-mask cost), states at or over mask_high are on the path (C), and in between the cost
    # blends linearly from the off-mask cost to C. Training weights path pixels up (mask_pos_weight 10), so
    # the network's 0.5 stands for a true probability near 1 / 11 and the literal 0.5 cut keeps a wide band
    # whose cost was never supervised. These defaults (the literal cut) apply to checkpoints that carry no
    # reading of their own; `langcost calibrate` chooses one on the validation split and stores it.
    mask_low: float = 0.5
    mask_high: float = 0.5
    off_mask_cost: float = 1.0  # cost of states the mask rules out (normalised)
    # How a constraint's position map (stay-away: the paper's -|s - c| rescaled to [0, 1], 1 on the object)
    # is read. 0: as predicted, a linear slope over the whole table, whose pull is a third of the task
    # cost's and moves a route only a little wherever it passes. > 0: the map is stretched to [0, 1] and
    # read as exp(-(1 - C) / stay_away_length), a push that is strong near the object and fades within
    # about this fraction of the map's span from it (0.1 of a 0.5-0.7 m span: 5-7 cm). The linear slope
    # moves a route that grazes the object hardly at all; a stronger slope pulls the robot off its goal.
    stay_away_length: float = 0.1
    # > 0: a goal directive's C is rebuilt as its training target is made, sqrt(path length to go /
    # diagonal), the path running through free cells to a soft minimum of C on the mask and a step off the
    # mask costing this many times one on it (planner/correction.py, geodesic_goal_cost). A predicted C
    # can hold a local minimum where its band hugs an object's corner; this one cannot. 0: C as predicted.
    goal_geodesic_off_factor: float = 5.0
    # A step through a passage narrower than three cells (free cells no fully free 3 x 3 window covers, the
    # table's edge counting as a wall) costs this many times more in that path: the planner's bilinear
    # collision lookup charges almost every state in such a slit, so its samples do not thread one, and a
    # path through it holds the robot at the slit's mouth. 1: passages all cost alike.
    goal_geodesic_narrow_factor: float = 5.0

    def __post_init__(self) -> None:
        _check(0 < self.eps < 1, "eps", "must be in (0, 1)")
        _check(self.stay_away_length >= 0, "stay_away_length", "must be >= 0")
        _check(
            self.goal_geodesic_off_factor == 0 or self.goal_geodesic_off_factor >= 1,
            "goal_geodesic_off_factor",
            "must be 0 (off) or >= 1",
        )
        _check(self.goal_geodesic_narrow_factor >= 1, "goal_geodesic_narrow_factor", "must be >= 1")
        _check(0 < self.mask_low <= self.mask_high < 1, "mask_low", "need 0 < mask_low <= mask_high < 1")
        _check(0.5 < self.constraint_mask_fraction <= 1, "constraint_mask_fraction", "must be in (0.5, 1]")


def from_env(cls: type[T], prefix: str, **overrides: Any) -> T:
    """Build a config dataclass from ``PREFIX_FIELD`` environment variables.

    Only scalar fields are read; values are parsed with the field's type so
    compose.yaml's ``environment:`` maps straight onto the typed config.
    """
    kwargs: dict[str, Any] = {}
    for f in fields(cls):  # type: ignore[arg-type]
        key = f"{prefix}_{f.name}".upper()
        if key in os.environ:
            raw = os.environ[key]
            typ = (
                f.type
                if isinstance(f.type, type)
                else {"int": int, "float": float, "str": str, "bool": bool}.get(str(f.type), str)
            )
            try:
                kwargs[f.name] = (raw.lower() in ("1", "true", "yes")) if typ is bool else typ(raw)
            except ValueError as exc:
                raise ValueError(f"{key}: cannot parse {raw!r} as {typ.__name__}") from exc
    kwargs.update({k: v for k, v in overrides.items() if v is not None})
    return cls(**kwargs)


def as_dict(cfg: Any) -> dict[str, Any]:
    """A plain dict of a config, for logs and checkpoints."""
    return dataclasses.asdict(cfg)


@dataclass(frozen=True)
class FrankaConfig:
    """The pybullet Franka Panda world.

    The planner works in the same [0, size_m]^2 workspace frame as the 2-D
    world; ``table_origin`` is where that frame's (0, 0) lies in the robot's
    base frame (metres), axes aligned with the base's x and y.
    """

    table_origin: tuple[float, float] = (0.25, -0.25)  # the whole square is reachable hand-down
    hand_height_m: float = 0.12  # height of the hand above the table while planning
    table_height_m: float = 0.0  # table top in the base frame's z
    physics_hz: int = 240
    ik_damping: float = 1e-2
    ik_iterations: int = 5
    camera_height_m: float = 1.0
    clutter: bool = False  # add pybullet_data clutter (mug, tray, blocks)
    unseen_poses: bool = False  # object yaws outside the four used in training
    joint_margin_rad: float = 0.02  # IK keeps joints this far inside the URDF limits
    ik_tolerance_m: float = 1e-4  # IK stops once the hand is this close to its target
    ik_reset_iterations: int = 100  # IK steps allowed for a jump (set_positions), not a tracking step
    reach_tolerance_m: float = 2e-3  # IK residual above which a hand target counts as out of reach
    position_gain: float = 0.3  # pybullet POSITION_CONTROL gains of the arm joints
    velocity_gain: float = 1.0
    table_margin_m: float = 0.2  # the table extends this far beyond the workspace and the base
    clutter_count: int = 3  # pybullet_data items added when clutter is on
    clutter_margin_m: float = 0.03  # clearance of clutter from objects and from each other
    unseen_yaw_min_deg: float = 15.0  # |yaw offset| range of unseen poses, degrees
    unseen_yaw_max_deg: float = 75.0

    def __post_init__(self) -> None:
        _check(self.physics_hz >= 100, "physics_hz", "must be >= 100")
        _check(self.hand_height_m > 0, "hand_height_m", "must be positive")
        _check(self.ik_damping > 0, "ik_damping", "must be positive")
        _check(self.ik_iterations >= 1, "ik_iterations", "must be >= 1")
        _check(0 <= self.joint_margin_rad < 0.2, "joint_margin_rad", "must be in [0, 0.2)")
        _check(self.ik_tolerance_m > 0, "ik_tolerance_m", "must be positive")
        _check(self.reach_tolerance_m >= self.ik_tolerance_m, "reach_tolerance_m", "must be >= ik_tolerance_m")
        _check(self.ik_reset_iterations >= self.ik_iterations, "ik_reset_iterations", "must be >= ik_iterations")
        _check(0 < self.position_gain <= 1, "position_gain", "must be in (0, 1]")
        _check(0 <= self.velocity_gain <= 1, "velocity_gain", "must be in [0, 1]")
        _check(self.camera_height_m > 0, "camera_height_m", "must be positive")
        _check(self.table_margin_m >= 0, "table_margin_m", "must be >= 0")
        _check(0 <= self.clutter_count <= 8, "clutter_count", "must be in [0, 8]")
        _check(self.clutter_margin_m >= 0, "clutter_margin_m", "must be >= 0")
        _check(
            0 < self.unseen_yaw_min_deg <= self.unseen_yaw_max_deg < 90,
            "unseen_yaw_min_deg",
            "need 0 < unseen_yaw_min_deg <= unseen_yaw_max_deg < 90",
        )
