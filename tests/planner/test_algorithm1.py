"""Algorithm 1: constraints accumulate, goal directives switch the task cost off and back on."""

from __future__ import annotations

import numpy as np
import pytest

from langcost.config import Algorithm1Config, PlannerConfig, WorldConfig
from langcost.instructions import Kind
from langcost.planner.controller import BatchedController
from langcost.planner.correction import CorrectionState, LanguageCost, classify_mask
from langcost.planner.costs import CH
from langcost.rollout.episodes import EpisodeSpec, run_episodes
from langcost.world.scene import PlacedObject, Scene

PX = 16
ONES = np.ones((PX, PX), np.float32)
ALGO = Algorithm1Config()


def lc(
    id_: str, mask: np.ndarray | None = None, position: float | np.ndarray = 0.2, velocity: float = 1.0
) -> LanguageCost:
    pos = np.full((PX, PX), position, np.float32) if np.isscalar(position) else position
    return LanguageCost(id_, id_, pos, np.full((PX, PX), velocity, np.float32), ONES if mask is None else mask)


def path_mask() -> np.ndarray:
    m = np.zeros((PX, PX), np.float32)
    m[8, :] = 1
    return m


def test_mask_of_ones_is_a_constraint_anything_else_a_goal() -> None:
    assert classify_mask(ONES, ALGO) == Kind.CONSTRAINT
    assert classify_mask(path_mask(), ALGO) == Kind.GOAL
    almost = ONES.copy()
    almost[0, 0] = 0  # one pixel off: still "all ones" within the tolerance
    assert classify_mask(almost, ALGO) == Kind.CONSTRAINT


def test_constraints_only_accumulate_and_stay() -> None:
    st = CorrectionState(task_goal=(0.4, 0.4))
    assert st.apply(lc("slower", velocity=0.5)) == Kind.CONSTRAINT
    assert st.apply(lc("away", position=0.7)) == Kind.CONSTRAINT
    assert [c.id for c in st.constraints] == ["slower", "away"]
    assert st.task_active and st.mode == "task"
    assert not st.update(0.0)  # L under eps ends directives, never constraints
    assert len(st.constraints) == 2


def path_cost(lowest: float) -> np.ndarray:
    """A directive's C: high off the path, falling along it to ``lowest`` at its end."""
    pos = np.ones((PX, PX), np.float32)
    pos[8, :] = np.linspace(1.0, lowest, PX)
    return pos


def test_goal_directive_switches_task_off_until_reached() -> None:
    st = CorrectionState(task_goal=(0.4, 0.4))
    st.apply(lc("c1"))
    assert st.apply(lc("left", mask=path_mask(), position=path_cost(0.0))) == Kind.GOAL
    assert not st.task_active and st.mode == "directive"
    assert not st.update(ALGO.eps * 2)  # not there yet
    assert st.directive is not None
    assert st.update(ALGO.eps / 2)  # reached: task cost restored
    assert st.directive is None and st.task_active and st.mode == "task"
    assert [h["state"] for h in st.history] == ["active", "done"]
    assert [c.id for c in st.constraints] == ["c1"]  # constraints survive the directive


def test_eps_counts_from_the_directive_lowest_cost() -> None:
    """A predicted map whose minimum stays above eps still hands back to the task once the robot is at it."""
    low = 0.3
    st = CorrectionState(task_goal=(0.4, 0.4))
    st.apply(lc("left", mask=path_mask(), position=path_cost(low)))
    assert st.directive_floor == pytest.approx(low)
    assert not st.update(low + ALGO.eps * 1.5)
    assert st.update(low + ALGO.eps / 2) and st.task_active
    literal = CorrectionState(cfg=Algorithm1Config(eps_from_floor=False), task_goal=(0.4, 0.4))
    literal.apply(lc("left", mask=path_mask(), position=path_cost(low)))
    assert not literal.update(low + ALGO.eps / 2)  # the paper's literal L < eps: never, on this map
    assert literal.directive is not None


def test_without_task_the_language_cost_is_the_only_goal() -> None:
    st = CorrectionState(task_goal=None)
    st.apply(lc("left", mask=path_mask()))
    assert st.mode == "language_goal"
    assert not st.update(0.0)
    assert st.directive is not None and st.directive_reached  # keeps holding the directive's minimum


def test_new_directive_replaces_the_old_one_and_ids_apply_once() -> None:
    st = CorrectionState(task_goal=(0.1, 0.1))
    st.apply(lc("a", mask=path_mask()))
    st.apply(lc("b", mask=path_mask()))
    assert st.directive is not None and st.directive.id == "b"
    v = st.version
    st.apply(lc("b", mask=path_mask()))
    assert st.version == v and len(st.history) == 2


def test_clear_drops_corrections_and_keeps_the_task() -> None:
    st = CorrectionState(task_goal=(0.1, 0.1))
    st.apply(lc("c"))
    st.apply(lc("g", mask=path_mask()))
    st.clear()
    assert st.constraints == [] and st.directive is None and st.task_goal == (0.1, 0.1)
    assert {h["state"] for h in st.history} == {"cleared"}


def test_remove_takes_back_the_latest_or_a_named_correction() -> None:
    st = CorrectionState(task_goal=(0.1, 0.1))
    st.apply(lc("c1"))
    st.apply(lc("g", mask=path_mask()))
    st.apply(lc("c2"))
    v = st.version
    assert st.live_ids == ["c1", "g", "c2"]
    assert st.remove() == "c2" and st.version > v  # undo: the latest still acting
    assert st.remove("g") == "g" and st.directive is None and st.task_active  # the task is back at once
    assert st.remove("g") is None and st.remove("nope") is None  # nothing matching changes nothing
    assert st.live_ids == ["c1"] and [c.id for c in st.constraints] == ["c1"]
    assert [h["state"] for h in st.history] == ["active", "removed", "removed"]
    assert st.remove() == "c1" and st.remove() is None and st.mode == "task"


def test_composed_maps_put_each_term_in_its_channel() -> None:
    st = CorrectionState(cfg=Algorithm1Config(goal_geodesic_off_factor=0.0), task_goal=(0.1, 0.1))  # C as predicted
    st.apply(lc("away", position=0.3))
    st.apply(lc("away2", position=0.2))
    st.apply(lc("slow", position=0.0, velocity=0.5))
    g = lc("g", mask=path_mask(), position=0.1)
    st.apply(g)
    coll = np.zeros((PX, PX), np.float32)
    coll[0, 0] = 1
    maps = st.composed_maps(coll)
    assert maps[CH["collision"], 0, 0] == 1
    assert maps[CH["constraint"]] == pytest.approx(np.full((PX, PX), 0.5))
    assert maps[CH["slow"]].min() == pytest.approx(1.0)  # the "slower" map decodes to full slow weight
    assert maps[CH["goal"], 8, 3] == pytest.approx(0.1)  # on the mask: C
    assert maps[CH["goal"], 0, 3] == pytest.approx(ALGO.off_mask_cost)  # off the mask: the fixed high cost


def test_a_goal_directive_keeps_c_on_its_mask_and_the_fixed_high_cost_off_it() -> None:
    """``C*M + c_off*(1-M)``: a masked-out state is never a zero-cost minimum."""
    mask = path_mask()
    mask[2:4, 12:14] = 1  # a stray blob keeps its own C: the mask, not a guess, says where the path is
    pos = np.full((PX, PX), 0.6, np.float32)
    pos[8, :] = np.linspace(0.5, 0.0, PX)  # the path ramps down to (8, 15)
    cost = lc("g", mask=mask, position=pos).masked_cost(ALGO)
    assert cost[8, 15] == pytest.approx(0.0) and cost[8, 0] == pytest.approx(0.5)  # the path keeps C
    assert cost[2, 12] == pytest.approx(0.6) and cost[0, 0] == pytest.approx(ALGO.off_mask_cost)
    assert np.delete(cost, [2, 3, 8], axis=0).min() == pytest.approx(ALGO.off_mask_cost)
    assert lc("e", mask=np.zeros((PX, PX), np.float32)).masked_cost(ALGO) == pytest.approx(
        np.full((PX, PX), ALGO.off_mask_cost)
    )


def test_controller_switches_the_task_cost_per_environment() -> None:
    # C as predicted, so a directive's cost at the robot is exactly what the test sets
    ctl = BatchedController(
        np.zeros((2, PX, PX), np.float32), world=WorldConfig(), algo=Algorithm1Config(goal_geodesic_off_factor=0.0)
    )
    ctl.set_goal(0, (0.4, 0.4))
    ctl.set_goal(1, (0.4, 0.4))
    ctl.apply(1, lc("g", mask=path_mask(), position=0.5))
    states = np.array([[0.1, 0.1, 0, 0], [0.1, 0.1, 0, 0]], float)
    ctl.step(states)
    assert ctl.cost_state.task_on.tolist() == [1.0, 0.0]
    assert ctl.cost_state.goal_on.tolist() == [0.0, 1.0]
    # make the directive's cost at the robot zero: Algorithm 1 restores the task on the next step
    ctl.corrections[1].directive = lc("g", mask=ONES * 1, position=0.0)
    ctl.corrections[1].version += 1
    out = ctl.step(states)
    assert out.directive_done.tolist() == [False, True]
    assert ctl.cost_state.task_on.tolist() == [1.0, 1.0]


def test_directive_detour_then_task_goal_reached() -> None:
    """A goal directive leads the robot to a waypoint; then the task cost takes it home."""
    w = WorldConfig()
    scene = Scene(seed=0, objects=[PlacedObject("spam", 0.45, 0.05, 0)], starts=[(0.1, 0.1)], config=w)
    px = w.image_px
    cols, rows = np.meshgrid(np.arange(px) + 0.5, np.arange(px) + 0.5)
    wx, wy = cols * w.pixel_m, w.size_m - rows * w.pixel_m
    waypoint = np.array([0.1, 0.4])
    dist = np.hypot(wx - waypoint[0], wy - waypoint[1])
    directive = LanguageCost(
        "up",
        "go up",
        np.sqrt(np.clip(dist / 0.7, 0, 1)).astype(np.float32),
        np.ones((px, px), np.float32),
        ((dist < 0.2) | ((np.abs(wx - 0.1) < 0.02) & (wy < 0.4))).astype(np.float32),
    )
    modes: list[str] = []
    res = run_episodes(
        [EpisodeSpec(scene, (0.1, 0.1), (0.4, 0.4), (0.4, 0.4), [directive])],
        budget=200,
        on_step=lambda slot, spec, st, pos, t: modes.append(st.mode),
    )[0]
    assert res.success
    assert modes[0] == "directive" and modes[-1] == "task"
    # the robot went up first (the detour), not straight to the task goal: the task took over at the waypoint
    handover = res.trajectory[modes.index("task") + 1]
    assert np.linalg.norm(handover - waypoint) < 0.02


def test_idle_robot_brakes_and_holds_even_with_constraints() -> None:
    """No task goal and no directive: the robot stops where it is instead of following the sampling noise."""
    from langcost.world.sim2d import World2D

    w = WorldConfig()
    scene = Scene(seed=0, objects=[PlacedObject("spam", 0.45, 0.05, 0)], starts=[(0.25, 0.25)], config=w)
    sim = World2D([scene, scene], w)
    sim.set_positions(np.array([[0.25, 0.25], [0.25, 0.25]]))
    sim.states[:, 2:4] = [[0.1, 0.0], [0.0, -0.08]]  # moving when it goes idle
    ctl = BatchedController(np.zeros((2, PX, PX), np.float32), world=w)
    ctl.apply(1, lc("slow", velocity=2.0))  # a constraint alone gives nothing to go to either
    for _ in range(40):
        out = ctl.step(sim.states)
        sim.step(out.actions)
    assert [c.mode for c in ctl.corrections] == ["idle", "idle"]
    assert np.abs(sim.states[:, 2:4]).max() < 1e-6
    held = sim.states[:, :2].copy()
    for _ in range(20):
        sim.step(ctl.step(sim.states).actions)
    assert np.abs(sim.states[:, :2] - held).max() < 1e-9


def test_stay_away_map_is_read_as_a_push_near_the_object_and_speed_maps_stay_flat() -> None:
    from langcost.planner.correction import constraint_cost

    slope = np.tile(np.linspace(0.05, 0.95, PX, dtype=np.float32), (PX, 1))  # 0.95 at the object's side
    read = constraint_cost(slope, 0.1)
    assert read.max() == pytest.approx(1.0) and read.min() == pytest.approx(np.exp(-10.0), abs=1e-6)
    assert np.all(np.diff(read[0]) > 0)  # still rises toward the object
    assert read[0, PX // 2] < 0.02  # half way across the table it has faded away
    flat = np.full((PX, PX), 0.001, np.float32)
    flat[0, 0] = 0.0
    assert np.array_equal(constraint_cost(flat, 0.1), flat)  # a speed constraint's C: never stretched into a push
    assert np.array_equal(constraint_cost(slope, 0.0), slope)  # 0: the map as predicted


def test_stay_away_keeps_a_passing_route_off_the_object_and_still_reaches_the_goal() -> None:
    from langcost.data.targets import stay_away_cost
    from langcost.geometry import footprint_distance
    from langcost.world.render import PixelMap

    w = WorldConfig()
    can = PlacedObject("spam", 0.25, 0.25, 0)
    scene = Scene(seed=0, objects=[can], starts=[(0.25, 0.08)], config=w)
    hx, _ = can.half_extents
    start, goal = (0.25 + hx + 0.01, 0.08), (0.25 + hx + 0.01, 0.42)  # the straight route grazes the can's side
    px = w.image_px
    away = LanguageCost(
        "away",
        "stay away from the spam",
        stay_away_cost((can.x, can.y), PixelMap(w.size_m, px)),
        np.ones((px, px), np.float32),
        np.ones((px, px), np.float32),
    )
    plain, pushed = run_episodes(
        [EpisodeSpec(scene, start, goal, goal), EpisodeSpec(scene, start, goal, goal, [away])], budget=200
    )
    assert plain.success and pushed.success
    assert (
        footprint_distance(scene, pushed.trajectory)["spam"]
        > footprint_distance(scene, plain.trajectory)["spam"] + 0.01
    )


def box_behind() -> tuple[Scene, tuple[float, float], tuple[float, float]]:
    """A long box between a start pressed to its lower side and a goal just above it."""
    w = WorldConfig()
    box = PlacedObject("cheezit", 0.25, 0.25, 0)
    _, hy = box.half_extents
    return Scene(seed=0, objects=[box], starts=[], config=w), (0.25, 0.25 - hy - 0.012), (0.25, 0.25 + hy + 0.012)


def euclidean_directive(goal: tuple[float, float], px: int, size_m: float) -> LanguageCost:
    """A goal directive whose C falls straight toward the goal, through the box: a minimum pressed against it."""
    cols, rows = np.meshgrid(np.arange(px) + 0.5, np.arange(px) + 0.5)
    d = np.hypot(cols * size_m / px - goal[0], size_m - rows * size_m / px - goal[1])
    mask = np.ones((px, px), np.float32)
    mask[:, : px // 8] = 0  # not all ones: a goal directive
    return LanguageCost(
        "up",
        "go above the box",
        np.sqrt(d / (size_m * np.sqrt(2))).astype(np.float32),
        np.ones((px, px), np.float32),
        mask,
    )


def test_geodesic_reading_has_no_minimum_but_the_goal() -> None:
    from langcost.planner.correction import geodesic_goal_cost
    from langcost.world.render import PixelMap, collision_mask

    scene, start, goal = box_behind()
    w = scene.config
    coll = collision_mask(scene)
    directive = euclidean_directive(goal, w.image_px, w.size_m)
    geo = geodesic_goal_cost(directive, coll, 5.0)
    pm = PixelMap(w.size_m, w.image_px)
    (sc, sr), (gc, gr) = (np.floor(pm.to_pixel(np.array(p))).astype(int) for p in (start, goal))
    assert geo[gr, gc] < 0.08 and geo.min() == pytest.approx(geo[gr, gc], abs=0.06)  # the soft goal is within a pixel
    # below the box C as predicted is lowest right under it; the rebuilt cost falls toward a corner instead
    pred = directive.masked_cost(Algorithm1Config())
    free = coll < 0.5
    row_pred = np.where(free[sr], pred[sr], np.inf)
    row_geo = np.where(free[sr], geo[sr], np.inf)
    assert abs(int(np.argmin(row_pred)) - sc) <= 1
    assert abs(int(np.argmin(row_geo)) - sc) > 10
    assert geo[coll > 0.5].size and np.isfinite(geo).all() and geo.max() <= 1.0


def test_geodesic_reading_takes_the_robot_round_the_box_where_c_as_predicted_stalls() -> None:
    scene, start, goal = box_behind()
    w = scene.config
    directive = euclidean_directive(goal, w.image_px, w.size_m)
    specs = [EpisodeSpec(scene, start, goal, None, [directive])]
    stalled = run_episodes(specs, algo=Algorithm1Config(goal_geodesic_off_factor=0.0), budget=250)[0]
    around = run_episodes(specs, algo=Algorithm1Config(goal_geodesic_off_factor=5.0), budget=250)[0]
    assert not stalled.success and stalled.final_distance > 0.05
    assert around.success


def test_grid_distances_go_round_walls_and_charge_off_mask_steps() -> None:
    from langcost.planner.grid_paths import grid_distances

    free = np.ones((9, 9), bool)
    free[0:8, 4] = False  # a wall with a gap at the bottom row
    ones = np.ones((9, 9))
    d = grid_distances(free, ones, (0, 0))
    assert d[0, 0] == 0 and d[0, 3] == pytest.approx(3.0)
    assert d[0, 8] > 16  # down to the gap and back up, not 8 across the wall
    assert np.isinf(d[0, 4])  # a wall cell is never reached
    d5 = grid_distances(free, np.where(np.arange(9)[None, :] < 4, 1.0, 5.0) * ones, (0, 0))
    assert d5[0, 3] == pytest.approx(3.0) and d5[0, 8] > d[0, 8]  # steps on the costly side cost more
    walled = free.copy()
    walled[8, 4] = False
    assert np.isinf(grid_distances(walled, ones, (0, 0))[0, 8])


def test_a_goal_drawn_inside_a_blocked_region_moves_out_on_the_same_side() -> None:
    from langcost.planner.correction import geodesic_goal_cost, outward_goal

    def cell(p: np.ndarray | None) -> tuple[int, int] | None:
        return None if p is None else (int(round(p[0])), int(round(p[1])))

    free = np.ones((32, 32), bool)
    free[8:24, 10:22] = False  # a wide blocked region, as the Franka arm makes round a tall bottle
    assert cell(outward_goal(free, (16, 19))) == (16, 22)  # right of its centre: out through the right side
    assert cell(outward_goal(free, (9, 16))) == (7, 16)  # above it: out through the top, not the nearer side
    position = np.ones((32, 32), np.float32)
    position[9, 16] = 0.0  # the network's goal, inside the region
    directive = LanguageCost("g", "go above it", position, np.ones_like(position), np.ones_like(position))
    geo = geodesic_goal_cost(directive, (~free).astype(np.float32), 5.0)
    assert np.unravel_index(int(np.argmin(geo)), geo.shape) == (7, 16)


def test_a_goal_drawn_where_the_arm_cannot_be_moves_out_from_the_object_and_past_the_edge() -> None:
    """The arm's blocked region round an object is lopsided (here it runs to the map's top edge, as the links
    reaching over a box do); the way out is the one from the object's own centre, as a task's goal moves, and
    on the object's own axis line, where the language places every goal beside an object."""
    from langcost.planner.correction import geodesic_goal_cost, outward_goal

    free = np.ones((48, 48), bool)
    free[0:30, 14:34] = False  # the arm's region: from the top edge down past the box at rows 18-24
    centre = np.array([[21.0, 23.5]])  # the box's centre as perception sees it
    drawn = (26, 24)  # the network's goal just under the box, inside the arm's region
    blind = outward_goal(free, drawn)  # from the region's centre (row 14.5): down too, but only by chance
    seen = outward_goal(free, drawn, centre)
    assert seen is not None and blind is not None
    assert blind[1] == pytest.approx(24.0)  # no object seen: straight out, parallel to the axis
    assert int(round(seen[0])) == 30 and seen[1] == pytest.approx(23.5)  # out of the region's bottom, on the box's axis
    past = outward_goal(free, drawn, centre, past_px=1.25)
    assert past is not None and past[0] == pytest.approx(seen[0] + 1.25, abs=0.05)
    # a goal drawn below and left of the box, nearer its left side: the region's centre (far above) sends it out
    # through the bottom, the box's own centre out through the left side, level with the box
    blind_left, left = outward_goal(free, (26, 17)), outward_goal(free, (26, 17), centre)
    assert blind_left is not None and left is not None
    assert int(round(blind_left[0])) == 30 and int(round(blind_left[1])) == 17
    assert left[0] == pytest.approx(21.0) and int(round(left[1])) == 13
    # a pixel and a half off the box's centre line: out on the line, not parallel to it a pixel and more aside
    off_line = outward_goal(free, (26, 25), centre)
    assert off_line is not None and off_line[1] == pytest.approx(23.5) and int(round(off_line[0])) == 30
    position = np.ones((48, 48), np.float32)
    position[drawn] = 0.0
    directive = LanguageCost("g", "go below it", position, np.ones_like(position), np.ones_like(position))
    geo = geodesic_goal_cost(directive, (~free).astype(np.float32), 5.0, None, (40.0, 24.0), centre, 1.25)
    assert np.unravel_index(int(np.argmin(geo)), geo.shape) in {(31, 23), (31, 24), (32, 23), (32, 24)}


def test_a_goal_the_robot_cannot_reach_moves_into_its_free_region_on_the_mask() -> None:
    from langcost.planner.correction import geodesic_goal_cost, reachable_goal

    free = np.ones((32, 32), bool)
    free[4:12, 4] = free[4:12, 11] = free[4, 4:12] = free[11, 4:12] = False  # a closed ring: its inside is a pocket
    on = np.zeros((32, 32), bool)
    on[5:14, :] = True  # the mask: a band over the pocket and just under the ring (row 3, above it, is off it)
    assert reachable_goal(free, on, (6, 7)) == ((6, 7), None)  # the robot's place unknown: the drawn cell stays
    # into the robot's region: the nearest cell on the mask (left of the ring), not the nearer one above it
    assert reachable_goal(free, on, (6, 7), robot=(25.0, 25.0)) == ((6, 3), None)
    assert reachable_goal(free, on, (20, 20), robot=(25.0, 25.0)) == ((20, 20), None)  # reachable: unchanged
    position = np.ones((32, 32), np.float32)
    position[6, 7] = 0.0
    directive = LanguageCost("g", "go into the ring", position, np.ones_like(position), on.astype(np.float32))
    geo = geodesic_goal_cost(directive, (~free).astype(np.float32), 4.0, robot=(25.0, 25.0))
    assert geo[25, 25] < 1.0  # a way to the goal: the robot is pulled
    assert np.unravel_index(int(np.argmin(geo)), geo.shape) == (6, 3)


def test_a_long_way_round_still_pulls_the_robot() -> None:
    """A goal behind a wide blocked region, reached only round it and off the mask, costs under 1 at the robot."""
    from langcost.planner.correction import ROBOT_HEADROOM, geodesic_goal_cost

    free = np.ones((64, 64), bool)
    free[2:64, 20:24] = False  # a wall open only at the top
    position = np.ones((64, 64), np.float32)
    position[60, 2] = 0.0  # the goal: at the bottom, on the wall's far side
    mask = np.zeros((64, 64), np.float32)
    mask[50:64, :] = 1.0  # the mask: the bottom band, straight through the wall
    directive = LanguageCost("g", "go left of it", position, np.ones_like(position), mask)
    robot = (60.0, 60.0)
    blind = geodesic_goal_cost(directive, (~free).astype(np.float32), 4.0)
    seen = geodesic_goal_cost(directive, (~free).astype(np.float32), 4.0, robot=robot)
    assert blind[60, 60] == 1.0 and blind[60, 50] == 1.0  # flat at the robot: nothing to follow
    assert seen[60, 60] == pytest.approx(1 / np.sqrt(ROBOT_HEADROOM), abs=1e-3)
    assert seen[40, 60] < seen[60, 60]  # lower toward the way round (up, off the mask), not toward the wall
    assert np.unravel_index(int(np.argmin(seen)), seen.shape) == (60, 2)
    # the controller builds the goal channel from where the robot stands at its step
    from langcost.world.render import PixelMap

    w = WorldConfig()
    ctl = BatchedController((~free).astype(np.float32)[None], planner=PlannerConfig(particles=16), world=w)
    ctl.apply(0, directive)
    x, y = PixelMap(w.size_m, 64).to_world(np.array([60.5, 60.5]))
    ctl.step(np.array([[x, y, 0.0, 0.0]]))
    assert ctl.cost_state.maps[0, 1, 60, 60].item() == pytest.approx(seen[60, 60], abs=1e-3)


def test_goal_maps_built_off_the_tick_take_effect_when_ready_and_match_the_inline_build() -> None:
    """With workers the planner keeps an env's previous maps until its directive's goal map is built; the maps it
    then acts on are the ones the inline build makes. (A thread worker, so the test can hold the build.)"""
    import threading
    import time

    from langcost.planner import goal_maps as goal_maps_mod

    w = WorldConfig()
    coll = np.zeros((2, 32, 32), np.float32)  # the directive's maps below are 32 px too
    coll[:, 10:20, 14:18] = 1.0
    gate = threading.Event()
    real = goal_maps_mod.goal_map

    def slow_goal_map(*a: object) -> np.ndarray:
        gate.wait(5.0)  # the build cannot finish before the test lets it
        return real(*a)

    px = 32
    directive = LanguageCost(
        "d", "d", np.full((px, px), 0.3, np.float32), np.ones((px, px), np.float32), np.eye(px, dtype=np.float32)
    )
    inline = BatchedController(coll.copy(), world=w)
    ctl = BatchedController(coll.copy(), world=w, map_workers=1, map_processes=False)
    states = np.array([[0.1, 0.1, 0, 0], [0.2, 0.1, 0, 0]], float)
    for c in (inline, ctl):
        c.set_goal(0, (0.4, 0.4))
        c.set_goal(1, (0.4, 0.4))
        c.step(states)
    assert ctl.install_ready() == [(0, []), (1, [])]  # the task goals, taken at the first step
    goal_maps_mod.goal_map = slow_goal_map  # type: ignore[assignment]
    try:
        ctl.apply(1, directive)
        inline.apply(1, directive)
        for _ in range(3):  # ticks go on while the map is built: env 1 keeps its task, env 0 is untouched
            out = ctl.step(states)
            assert out.actions.shape == (2, 2)
            assert ctl.cost_state.task_on.tolist() == [1.0, 1.0] and ctl.cost_state.goal_on.tolist() == [0.0, 0.0]
            assert ctl.pending_ids(1) == ["d"] and ctl.pending_ids(0) == []
        gate.set()
        deadline = time.monotonic() + 10
        events: list = []
        while not events and time.monotonic() < deadline:
            events = ctl.install_ready()
            time.sleep(0.01)
    finally:
        goal_maps_mod.goal_map = real  # type: ignore[assignment]
    assert events == [(1, ["d"])] and ctl.pending_ids(1) == []
    assert ctl.cost_state.task_on.tolist() == [1.0, 0.0] and ctl.cost_state.goal_on.tolist() == [0.0, 1.0]
    inline.step(states)
    np.testing.assert_array_equal(ctl.cost_state.maps.numpy(), inline.cost_state.maps.numpy())
    # the same mask again rebuilds nothing; a new mask rebuilds the goal map
    ctl.set_collision(1, coll[1])
    assert ctl.install_ready() == []
    moved = coll[1].copy()
    moved[2:6, 2:6] = 1.0
    ctl.set_collision(1, moved)
    deadline = time.monotonic() + 10
    events = []
    while not events and time.monotonic() < deadline:
        events = ctl.install_ready()
        time.sleep(0.01)
    assert events == [(1, [])] and ctl.cost_state.maps[1, CH["collision"], 3, 3] == 1.0


def test_a_robot_beside_the_end_of_the_corridor_has_arrived() -> None:
    """The geodesic reading charges steps off the mask; at the goal that must not keep a robot a few mm off it
    from handing back: within the hand-back distance the cost is the straight line to the goal."""
    import torch

    from langcost.planner.correction import goal_map
    from langcost.planner.costs import sample_maps_at
    from langcost.world.render import PixelMap

    w = WorldConfig()
    px = w.image_px
    pm = PixelMap(w.size_m, px)
    goal = (0.3, 0.2)
    gc, gr = (int(v) for v in pm.to_pixel(np.array(goal)))
    mask = np.zeros((px, px), np.float32)
    mask[gr - 1 : gr + 2, : gc + 1] = 1  # a corridor coming in from the left and ending at the goal
    cols = np.arange(px, dtype=np.float32)[None, :].repeat(px, 0)
    position = np.sqrt(np.abs(cols - gc) / px).astype(np.float32)
    directive = LanguageCost("g", "go right of it", position, np.ones((px, px), np.float32), mask)
    collision = np.zeros((px, px), np.float32)  # an empty table
    st = CorrectionState(task_goal=(0.45, 0.45))
    st.apply(directive)
    maps = st.composed_maps(collision, goal_map(directive, collision, ALGO, robot=(gr + 0.5, 20.5)))
    centre = pm.to_world(np.array([[gc + 0.5, gr + 0.5]]))[0]
    grid = torch.from_numpy(maps[None])

    def cost_at(dx: float, dy: float) -> float:
        at = torch.from_numpy(np.array([centre + (dx, dy)], np.float32))
        return float(sample_maps_at(grid, at, w.size_m)[0, CH["goal"]])

    for dx, dy in ((0.0, -0.004), (0.004, 0.0), (0.0, 0.004)):  # below, past and above the corridor's end, 4 mm
        assert cost_at(dx, dy) - st.directive_floor < ALGO.eps, (dx, dy)
    assert cost_at(0.0, -0.012) - st.directive_floor > ALGO.eps  # 12 mm below: not there yet
    assert st.update(cost_at(0.0, -0.004)) and st.task_active


def test_narrow_cells_are_slits_not_the_edges_of_open_space() -> None:
    from langcost.world.render import narrow_cells

    free = np.ones((12, 12), bool)
    free[1:6, 3:9] = False  # a block one cell below the table's top edge: row 0 above it is a one-cell slit
    free[9:12, 5] = False  # a wall from the bottom edge, three cells short of the block
    narrow = narrow_cells(free)
    assert narrow[0, 3:9].all()  # the slit between the block and the edge
    assert not narrow[6:9, :].any()  # open space beside the block and over the wall
    assert not narrow[10, 0:5].any() and not narrow[10, 6:].any()  # both sides of the wall: open
    assert not narrow[~free].any()
    free[8, 5] = False  # the wall a cell taller: the gap over it is two cells, a slit too
    assert narrow_cells(free)[6:8, 5].all()


def test_the_way_round_keeps_off_a_slit_the_planner_cannot_thread() -> None:
    """A block whose short way round is a one-cell slit along the table's edge and whose long one is open."""
    from langcost.planner.correction import geodesic_goal_cost

    free = np.ones((40, 40), bool)
    free[1:30, 10:30] = False  # a block reaching to one cell under the top edge, open below
    position = np.ones((40, 40), np.float32)
    position[5, 34] = 0.0  # the goal: right of the block, near the top
    directive = LanguageCost("g", "go right of it", position, np.ones_like(position), np.ones_like(position))
    coll = (~free).astype(np.float32)
    robot = (5.0, 5.0)  # left of the block, near the top: the slit is the short way
    alike = geodesic_goal_cost(directive, coll, 5.0, Algorithm1Config(goal_geodesic_narrow_factor=1.0), robot)
    slit = geodesic_goal_cost(directive, coll, 5.0, Algorithm1Config(), robot)
    # counted alike, the cost falls up toward the slit; with the slit charged, it falls down toward the open side
    assert alike[1, 5] < alike[10, 5]
    assert slit[10, 5] < slit[1, 5]
    assert np.unravel_index(int(np.argmin(slit)), slit.shape) == (5, 34)
