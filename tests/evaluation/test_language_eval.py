"""Goal-as-language's constraint tasks: which goal a stay-away task drives to, and which tasks can measure it."""

from __future__ import annotations

import numpy as np
import pytest

from langcost.config import WorldConfig
from langcost.evaluation.language_eval import (
    STAY_AWAY_REACH_M,
    LanguageTask,
    _constraint_goal,
    route_clearance,
    unmeasurable_constraint,
)
from langcost.geometry import footprint_distances
from langcost.rollout.episodes import EpisodeResult, EpisodeSpec
from langcost.world.scene import Goal, PlacedObject, Scene, generate_scene


def _result(scene: Scene, traj: list[tuple[float, float]], success: bool = True) -> EpisodeResult:
    pts = np.asarray(traj, np.float64)
    spec = EpisodeSpec(scene, traj[0], traj[-1], traj[-1])
    return EpisodeResult(spec, success, len(traj) - 1, pts, 0.1, {}, 0.0)


def _route_gap(obj: PlacedObject, start: tuple[float, float], goal: Goal) -> float:
    ts = np.linspace(0, 1, 50)[:, None]
    pts = np.asarray(start) + ts * (np.array([goal.x, goal.y]) - np.asarray(start))
    return float(footprint_distances(obj, pts).min())


def test_stay_away_goal_is_the_one_whose_route_passes_nearest_the_footprint() -> None:
    # in these (scene, object) pairs the route nearest the object's centre keeps at least 1 mm farther from its
    # footprint than the nearest route does: the centre would pick another goal
    for seed, k in ((3, 1), (47, 1), (155, 0), (173, 0), (0, 0), (1, 0)):
        sc = generate_scene(seed, WorldConfig())
        avoid, start = sc.objects[k], sc.starts[0]
        g = _constraint_goal(sc, start, avoid.key)
        assert g is not None and g.object != avoid.key
        others = [o for o in sc.edge_goals() if o.object != avoid.key]
        assert _route_gap(avoid, start, g) == min(_route_gap(avoid, start, o) for o in others)


def test_a_stay_away_task_counts_only_where_the_route_comes_within_the_push() -> None:
    sc = Scene(seed=1, objects=[PlacedObject("mustard", 0.25, 0.25, 0)], starts=[(0.05, 0.05)], config=WorldConfig())
    hx, _ = sc.objects[0].half_extents
    task = LanguageTask(sc, (0.05, 0.05), "stay_away", "mustard", (np.nan, np.nan), None)
    past = 0.25 - hx - 0.03  # 3 cm off the mustard's left side
    grazing = [(0.05, 0.05), (past, 0.15), (past, 0.25), (past, 0.35), (0.05, 0.45)]
    far = [(0.05, 0.05), (0.05, 0.15), (0.05, 0.25), (0.05, 0.35), (0.05, 0.45)]
    assert 0.25 - hx - 0.05 > STAY_AWAY_REACH_M  # the far route keeps outside the push's reach
    assert unmeasurable_constraint(task, _result(sc, grazing)) is None
    assert unmeasurable_constraint(task, _result(sc, far)) == "out_of_reach"
    assert unmeasurable_constraint(task, _result(sc, grazing, success=False)) == "unsolvable"
    slower = LanguageTask(sc, (0.05, 0.05), "slower", None, (np.nan, np.nan), None)
    assert unmeasurable_constraint(slower, _result(sc, far)) is None  # speed needs no object nearby


def test_the_route_clearance_leaves_out_the_start_the_goal_and_the_waypoints_the_robot_was_sent_to() -> None:
    sc = Scene(seed=1, objects=[PlacedObject("mustard", 0.25, 0.25, 0)], starts=[(0.05, 0.05)], config=WorldConfig())
    hx, _ = sc.objects[0].half_extents
    beside = (0.25 - hx - 0.01, 0.25)  # a directive's goal 1 cm off the mustard
    route = [(0.05, 0.05), (0.1, 0.15), beside, (0.1, 0.35), (0.05, 0.45)]
    r = _result(sc, route)
    assert route_clearance(r, "mustard") == pytest.approx(0.01, abs=1e-6)  # the route's nearest point is the goal
    # sent there, the 1 cm is the task's; the route's own closest approach is a leg's
    legs = float(footprint_distances(sc.objects[0], np.array([route[1], route[3]])).min())
    assert route_clearance(r, "mustard", waypoints=[beside]) == pytest.approx(legs, abs=1e-6)
