"""The simulated corrector: A* around objects, the goal basin, the choice of words, when it speaks."""

from __future__ import annotations

import ast
import inspect
import math
from pathlib import Path

import numpy as np
import pytest

from langcost.config import WorldConfig
from langcost.language.templates import load_phrasings
from langcost.rollout import corrector as corrector_mod
from langcost.rollout import routes as routes_mod
from langcost.rollout.corrector import (
    Corrector,
    CorrectorConfig,
    RouteUser,
    StuckDetector,
    candidate_goals,
    choose_instruction,
)
from langcost.rollout.routes import Grid, astar, basin_share, goal_basin, path_to_world
from langcost.world.scene import GOAL_TYPES, PlacedObject, Scene

BOX = PlacedObject("cheezit", 0.25, 0.25, 0)  # 15.8 cm along x, 6 cm along y


def box_scene() -> Scene:
    return Scene(seed=1, objects=[BOX], starts=[], config=WorldConfig())


def behind_box() -> tuple[tuple[float, float], tuple[float, float]]:
    """A start right below the box's middle, the goal just above it (the planner's local minimum)."""
    hx, hy = BOX.half_extents
    off = WorldConfig().goal_offset_m
    return (BOX.x, BOX.y - hy - 0.015), (BOX.x, BOX.y + hy + off)


def test_astar_goes_around_the_box() -> None:
    scene = box_scene()
    grid = Grid.of(scene, 128)
    start, goal = behind_box()
    cells = astar(grid, grid.cell(start), grid.cell(goal))
    assert cells is not None
    assert cells[0] == grid.cell(start) and cells[-1] == grid.nearest_free(grid.cell(goal))
    assert not any(grid.blocked[rc] for rc in cells)
    path = path_to_world(grid, cells)
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    assert length > math.dist(start, goal) + 0.1  # it must go round an edge 7.9 cm away
    hx, _ = BOX.half_extents
    assert np.abs(path[:, 0] - BOX.x).max() > hx  # it passes beside the box, not through it
    assert not scene.in_collision(path[:, 0], path[:, 1]).any()


def test_astar_returns_none_when_walled_in() -> None:
    grid = Grid.of(box_scene(), 32)
    grid.blocked[:, 15:17] = True  # a wall across the whole table
    assert astar(grid, (5, 2), (5, 30)) is None


def test_goal_basin_marks_the_local_minimum() -> None:
    grid = Grid.of(box_scene(), 128)
    start, goal = behind_box()
    basin = goal_basin(grid, grid.nearest_free(grid.cell(goal)))
    assert basin[grid.nearest_free(grid.cell(goal))]
    assert not basin[grid.cell(start)]  # greedy descent stalls against the box
    hx, _ = BOX.half_extents
    assert basin[grid.cell((BOX.x + hx + 0.02, BOX.y))]  # beside the box it can slide up and over


def test_choice_is_the_candidate_nearest_the_waypoint() -> None:
    scene = box_scene()
    start, goal = behind_box()
    ch = choose_instruction(scene, start, goal, CorrectorConfig(basin_margin_m=0.0))
    assert ch is not None
    assert ch.goal.type in GOAL_TYPES
    assert ch.finishes
    hx, _ = BOX.half_extents
    assert abs(ch.waypoint[0] - BOX.x) > hx  # the waypoint is past the box's corner
    grid = Grid.of(scene, 128)
    basin = goal_basin(grid, grid.nearest_free(grid.cell(goal)))
    d_best = math.dist((ch.goal.x, ch.goal.y), ch.waypoint)
    for g in candidate_goals(scene, start, CorrectorConfig().types):
        if basin[grid.nearest_free(grid.cell((g.x, g.y)))]:
            assert d_best <= math.dist((g.x, g.y), ch.waypoint) + 1e-9
    assert d_best < 0.06


def test_with_a_margin_the_choice_is_a_goal_whose_surroundings_finish_too() -> None:
    """A robot that stops a little off the said goal should still be in the basin of the task goal."""
    scene = box_scene()
    start, goal = behind_box()
    cfg = CorrectorConfig(basin_margin_m=0.02)
    grid = Grid.of(scene, 128)
    basin = goal_basin(grid, grid.nearest_free(grid.cell(goal)))
    ch = choose_instruction(scene, start, goal, cfg, grid)
    assert ch is not None and ch.finishes
    assert basin_share(grid, basin, (ch.goal.x, ch.goal.y), 0.02) >= 0.95
    safe = [g for g in candidate_goals(scene, start, cfg.types) if basin_share(grid, basin, (g.x, g.y), 0.02) >= 0.95]
    d_best = math.dist((ch.goal.x, ch.goal.y), ch.waypoint)
    assert all(d_best <= math.dist((g.x, g.y), ch.waypoint) + 1e-9 for g in safe)
    # the share itself: all of a disc in open table, none of one behind the box (greedy descent stalls there)
    assert basin_share(grid, basin, goal, 0.02) == pytest.approx(1.0)
    assert basin_share(grid, basin, start, 0.005) == pytest.approx(0.0)


def test_stuck_detector() -> None:
    det = StuckDetector(window=10, progress_m=0.005, still_m=0.02)
    assert not any(det.push(np.array([0.1, 0.1]), (0.4, 0.4)) for _ in range(10))
    assert det.push(np.array([0.1, 0.1]), (0.4, 0.4))
    det.reset()
    moving = [det.push(np.array([0.1 + 0.01 * k, 0.1]), (0.4, 0.1)) for k in range(30)]
    assert not any(moving)


def test_corrector_speaks_once_when_stuck_and_extends_the_budget() -> None:
    scene = box_scene()
    start, goal = behind_box()
    phr = load_phrasings()
    cfg = CorrectorConfig(max_corrections=1)
    user = Corrector(scene, goal, phr, np.random.default_rng(0), cfg, base_steps=200)
    said = [u for t in range(1, 120) if (u := user.observe(np.array(start), t)) is not None]
    assert len(said) == 1
    u = said[0]
    assert u.t == cfg.window_steps + 1
    texts = [
        tpl.format(object=e) if "{object}" in tpl else tpl
        for tpl in phr.templates[u.instruction.type]
        for e in (phr.objects.get(u.instruction.object or "", [""]))
    ]
    assert u.instruction.text in texts
    assert user.budget == max(200, u.t + cfg.extra_steps)


def test_second_correction_tries_something_else() -> None:
    start, goal = behind_box()
    user = Corrector(box_scene(), goal, load_phrasings(), np.random.default_rng(0), CorrectorConfig(max_corrections=2))
    said = [u for t in range(1, 200) if (u := user.observe(np.array(start), t)) is not None]
    assert len(said) == 2
    assert said[0].goal != said[1].goal


def test_after_a_directive_the_user_waits_while_the_robot_creeps_to_the_named_place() -> None:
    """Slow progress toward the place just named counts, even along a circle round the task goal (no nearer it)."""
    start, goal = behind_box()
    cfg = CorrectorConfig(max_corrections=2)
    user = Corrector(box_scene(), goal, load_phrasings(), np.random.default_rng(0), cfg)
    t, first = 0, None
    while first is None:
        t += 1
        first = user.observe(np.array(start), t)
    named = np.asarray(first.goal)
    radius = math.dist(start, goal)
    angle = math.atan2(start[1] - goal[1], start[0] - goal[0])
    arrival = math.atan2(named[1] - goal[1], named[0] - goal[0])
    step = 0.0003 / radius * np.sign(math.remainder(arrival - angle, math.tau))  # 0.3 mm a step
    pos = np.array(start, np.float64)
    creep: list[np.ndarray] = []
    while math.dist(pos, named) >= cfg.waypoint_radius_m:
        angle += step
        pos = np.array(goal) + radius * np.array([math.cos(angle), math.sin(angle)])
        creep.append(pos)
        assert len(creep) < 2000, "the circle never passes within the waypoint radius of the named place"
    assert len(creep) > 3 * cfg.window_steps
    per_window = math.dist(creep[0], named) - math.dist(creep[cfg.window_steps], named)
    assert cfg.progress_m < per_window and 0.0003 * cfg.window_steps < cfg.still_m  # creeping, not moving
    half = len(creep) // 2
    assert all(user.observe(p, t + k) is None for k, p in enumerate(creep[:half], 1))
    # it stops short of the named place: within a window without progress toward either point, the user speaks
    t += half
    assert any(user.observe(creep[half - 1], t + k) for k in range(1, cfg.window_steps + 1))


def test_corrector_is_silent_when_the_robot_progresses() -> None:
    start, goal = behind_box()
    user = Corrector(box_scene(), goal, load_phrasings(), np.random.default_rng(0))
    path = np.linspace(start, (start[0] + 0.2, start[1]), 100)
    assert all(user.observe(p, t) is None for t, p in enumerate(path, 1))


def test_corrector_never_reads_the_model() -> None:
    """Only the scene, the robot position and the goal reach the user: no model or planner imports."""
    imported: list[str] = []
    for mod in (corrector_mod, routes_mod):
        tree = ast.parse(Path(inspect.getfile(mod)).read_text())
        imported += [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module]
        imported += [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    assert not [m for m in imported if m.startswith(("langcost.model", "langcost.planner"))]
    assert list(inspect.signature(Corrector.observe).parameters) == ["self", "pos", "t"]


def test_route_user_says_the_next_directive_on_arrival() -> None:
    scene = box_scene()
    goals = [g for g in scene.edge_goals()][:2]
    user = RouteUser(goals, load_phrasings(), np.random.default_rng(0))
    first = user.observe(np.array([0.05, 0.05]), 1)
    assert first is not None and first.goal == (goals[0].x, goals[0].y)
    assert user.observe(np.array([0.06, 0.05]), 2) is None
    second = user.observe(np.array([goals[0].x, goals[0].y]), 3)
    assert second is not None and second.goal == (goals[1].x, goals[1].y)
    assert not user.finished  # the second directive is said, not yet reached: the user still guides
    user.observe(np.array([goals[1].x, goals[1].y]), 4)
    assert user.reached == [3, 4] and user.in_order and user.finished


def test_config_validates() -> None:
    with pytest.raises(ValueError, match="types"):
        CorrectorConfig(types=("faster",))
    with pytest.raises(ValueError, match="window_steps"):
        CorrectorConfig(window_steps=1)


def test_stuck_demos_start_at_the_stalled_robot_and_route_around_objects() -> None:
    from langcost.data.datagen import stuck_routes

    scene = box_scene()
    start, goal = behind_box()
    routes = stuck_routes(scene, np.array(start), goal, 3, np.random.default_rng(0))
    assert len(routes) == 3
    first = choose_instruction(scene, start, goal)
    assert first is not None and (routes[0][0].x, routes[0][0].y, routes[0][0].type) == (
        first.goal.x,
        first.goal.y,
        first.goal.type,
    )  # the corrector's choice comes first
    assert len({(g.x, g.y, g.type) for g, _ in routes}) == 3
    for g, path in routes:
        assert tuple(path[0]) == start and tuple(path[-1]) == (g.x, g.y)
        assert not scene.in_collision(path[1:-1, 0], path[1:-1, 1]).any()


def test_scene_split_is_stable_as_scenes_are_added() -> None:
    from collections import Counter

    from langcost.rollout.planner_sweep import split_of_scenes

    small, large = split_of_scenes(200, 0), split_of_scenes(400, 0)
    assert all(large[k] == v for k, v in small.items())
    assert Counter(large.values()) == {"train": 320, "val": 40, "test": 40}
    assert split_of_scenes(400, 1) != large  # seeded
