"""The pure parts of ``langcost stack-eval`` (no network): scenes, env placement, goals and trajectory summaries."""

from __future__ import annotations

import numpy as np
import pytest

from langcost.checks import acceptance
from langcost.geometry import footprint_distances, segment_clearance
from langcost.world.scene import PlacedObject, Scene, generate_scene


def test_chosen_scenes_are_the_first_with_the_named_goal() -> None:
    seeds = acceptance.choose_scenes(4, 0, "left_of", "bleach")
    assert seeds == sorted(seeds) and len(set(seeds)) == 4 and seeds[0] >= 0
    for s in range(seeds[-1] + 1):
        sc = generate_scene(s)
        has = acceptance.true_goal(sc, "left_of", "bleach") is not None
        assert has == (s in seeds), s
    for s in seeds:
        sc = generate_scene(s)
        b = sc.object("bleach")
        gx, gy = acceptance.true_goal(sc, "left_of", "bleach")
        assert gx < b.x - b.half_extents[0] and gy == pytest.approx(b.y)
    assert acceptance.choose_scenes(2, seeds[1], "left_of", "bleach")[0] == seeds[1]
    with pytest.raises(ValueError, match="have a"):
        acceptance.choose_scenes(1, 0, "left_of", "no-such-object", max_span=20)


def test_true_goal_of_a_missing_object_is_none() -> None:
    sc = generate_scene(0)  # spam and mustard
    assert acceptance.true_goal(sc, "left_of", "bleach") is None
    assert acceptance.true_goal(sc, "above", "mustard") is not None


def test_scenes_go_on_envs_whose_reset_seed_is_not_negative() -> None:
    assert acceptance.reset_seed(7, 2) == 5
    with pytest.raises(ValueError, match="cannot go on env 1"):
        acceptance.reset_seed(0, 1)
    seeds = [0, 0, 1, 2, 5, 0]
    rounds = acceptance.assign_rounds(seeds, 2)
    placed = [j for r in rounds for _, j in r]
    assert sorted(placed) == list(range(len(seeds)))  # every job once
    for r in rounds:
        envs = [e for e, _ in r]
        assert len(set(envs)) == len(envs)
        assert all(seeds[j] >= e for e, j in r)
    assert rounds[0] == [(0, 0), (1, 2)]
    assert acceptance.assign_rounds([3, 4, 5, 6, 7], 2) == [[(0, 0), (1, 1)], [(0, 2), (1, 3)], [(0, 4)]]
    assert acceptance.assign_rounds([], 2) == []
    with pytest.raises(ValueError):
        acceptance.assign_rounds([1], 0)


def test_footprint_and_segment_clearance() -> None:
    m = PlacedObject("mustard", 0.25, 0.25, 0)  # 0.095 x 0.058
    hx, hy = m.half_extents
    d = footprint_distances(m, np.array([[0.25, 0.25], [0.25 + hx + 0.01, 0.25], [0.25 + hx + 0.03, 0.25 + hy + 0.04]]))
    np.testing.assert_allclose(d, [0.0, 0.01, 0.05], atol=1e-9)
    assert segment_clearance(m, (0.0, 0.25), (0.5, 0.25)) == 0.0
    assert segment_clearance(m, (0.0, 0.25 + hy + 0.02), (0.5, 0.25 + hy + 0.02)) == pytest.approx(0.02)
    assert segment_clearance(m, (0.0, 0.25), (0.5, 0.25), signed=True) == pytest.approx(
        -hy, abs=1e-9
    )  # through the middle
    assert segment_clearance(m, (0.0, 0.25 + hy - 0.01), (0.5, 0.25 + hy - 0.01), signed=True) == pytest.approx(-0.01)


def _scene() -> Scene:
    """Mustard in the middle, spam on the left, start on the right: spam's right side is straight past the mustard."""
    return Scene(
        seed=5,
        objects=[PlacedObject("mustard", 0.25, 0.25, 0), PlacedObject("spam", 0.08, 0.25, 0)],
        starts=[(0.45, 0.25)],
    )


def test_stay_away_goal_is_the_one_whose_route_passes_the_object() -> None:
    t = acceptance.choose_stay_away_goal(_scene(), "mustard")
    assert t is not None and t.goal_object == "spam" and t.goal_type == "right_of"
    assert t.straight_clearance == 0.0 and t.start == (0.45, 0.25) and t.scene_seed == 5
    assert acceptance.choose_stay_away_goal(_scene(), "bleach") is None  # not in the scene
    far = acceptance.choose_stay_away_goal(_scene(), "mustard", min_length=1.0)
    assert far is None  # every goal nearer than 1 m
    near = acceptance.choose_stay_away_goal(
        _scene(), "mustard", min_goal_clearance=0.1
    )  # spam's right edge is 8 cm off
    assert near is None or near.goal_type != "right_of"
    for t in acceptance.choose_stay_away_scenes(3, 0, "mustard", max_clearance=0.03):
        sc = generate_scene(t.scene_seed)
        assert t.goal_object != "mustard" and t.straight_clearance <= 0.03
        assert footprint_distances(sc.object("mustard"), np.array([t.goal]))[0] >= 0.06  # a goal away from it
        assert segment_clearance(sc.object("mustard"), t.start, t.goal) == pytest.approx(t.straight_clearance)
        assert t.start == sc.starts[0]


def _line(a: tuple[float, float], b: tuple[float, float], n: int) -> np.ndarray:
    ts = np.linspace(0, 1, n)[:, None]
    return np.asarray(a) + ts * (np.asarray(b) - np.asarray(a))


def test_directive_summary() -> None:
    goal = (0.1, 0.1)
    pre = np.array([[0.9, 0.9], [0.4, 0.1]])  # an old sample, then the start at t = 0
    path = _line((0.4, 0.1), goal, 31)[1:]
    xy = np.vstack([pre, path, [[0.105, 0.1]] * 5])
    t = np.concatenate([[-1.0, -0.05], 0.1 * np.arange(1, len(xy) - 1)])
    ticks = np.arange(len(xy)) + 100
    s = acceptance.summarise_directive(t, xy, goal, 0.02, ticks)
    assert s["success"] and s["start_distance"] == pytest.approx(0.3)
    assert s["closest_distance"] == pytest.approx(0.0) and s["final_distance"] == pytest.approx(0.005)
    # within 2 cm after 28 of 30 steps of 1 cm
    assert s["steps_to_radius"] == 28 and s["time_to_radius_s"] == pytest.approx(2.8)
    miss = acceptance.summarise_directive(t, xy + 0.1, goal, 0.02)
    assert not miss["success"] and miss["time_to_radius_s"] is None and miss["closest_distance"] > 0.1
    assert acceptance.summarise_directive([], np.zeros((0, 2)), goal, 0.02)["samples"] == 0


def test_held_within() -> None:
    goal = (0.0, 0.0)
    xy = np.array([[0.1, 0], [0.01, 0], [0.01, 0], [0.01, 0], [0.01, 0]])
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    assert acceptance.held_within(t, xy, goal, 0.02, 3.0)
    assert not acceptance.held_within(t, xy, goal, 0.02, 3.5)
    assert not acceptance.held_within(t[:4], xy[:4], goal, 0.02, 3.0)
    xy[3] = [0.05, 0]  # left the radius: the streak starts again
    assert not acceptance.held_within(t, xy, goal, 0.02, 1.5)
    assert not acceptance.held_within([], np.zeros((0, 2)), goal, 0.02, 1.0)


def test_stay_away_summary_and_comparison() -> None:
    sc = _scene()
    hy = sc.object("mustard").half_extents[1]
    start, goal = (0.45, 0.25), (0.08 + 0.0485 + 0.0049, 0.25)
    close = np.vstack(
        [
            _line(start, (0.3, 0.25 + hy + 0.01), 20),
            _line((0.3, 0.25 + hy + 0.01), (0.2, 0.25 + hy + 0.01), 10),
            _line((0.2, 0.25 + hy + 0.01), goal, 20),
        ]
    )
    wide = close.copy()
    wide[:, 1] = 0.25 + (wide[:, 1] - 0.25) * 3
    wide[-1] = goal
    t = 0.1 * np.arange(len(close))
    a = acceptance.summarise_stay_away(t, close, sc, "mustard", goal, 0.02)
    b = acceptance.summarise_stay_away(t, wide, sc, "mustard", goal, 0.02)
    assert a["reached"] and b["reached"]
    assert a["route_closest"] == pytest.approx(0.01, abs=1e-3) and b["route_closest"] > 0.03
    c = acceptance.compare_stay_away(a, b)
    assert c["increased"] and c["increase"] > 0.02 and c["reached_both"]
    assert not acceptance.compare_stay_away(b, a)["increased"]
    none = acceptance.summarise_stay_away([], np.zeros((0, 2)), sc, "mustard", goal, 0.02)
    assert none["closest"] is None and not acceptance.compare_stay_away(none, b)["increased"]
    # a route already farther off than the push reaches has nothing to move: counted neither way
    far = acceptance.compare_stay_away(b, {**b, "route_closest": b["route_closest"] + 0.02}, reach_m=0.02)
    assert not far["measurable"] and not far["increased"] and far["increase"] == pytest.approx(0.02)
    assert acceptance.compare_stay_away(a, b, reach_m=0.02)["measurable"]


def test_run_summary_counts() -> None:
    rows = [
        {"success": True, "closest_distance": 0.01},
        {"success": False, "closest_distance": 0.05},
        {"success": True, "closest_distance": 0.0},
    ]
    stay = [
        {"comparison": {"increase": 0.02, "increased": True, "reached_both": True}},
        {"comparison": {"increase": -0.01, "increased": False, "reached_both": False}},
        {"comparison": {"increase": 0.3, "measurable": False, "increased": False, "reached_both": True}},
    ]
    s = acceptance.summarise_run(rows, stay, 2)
    assert s["successes"] == 2 and s["scenes"] == 3 and s["passed"] and s["median_closest_distance"] == 0.01
    assert s["stay_away_scenes"] == 3 and s["stay_away_measurable"] == 2 and s["stay_away_increased"] == 1
    assert s["stay_away_reached_both"] == 2 and s["median_stay_away_increase"] == 0.005  # the far scene left out
    assert not acceptance.summarise_run(rows, [], 3)["passed"]
    assert acceptance.summarise_run([], [], 0)["success_rate"] == 0.0
    # the stay-away half counts: grown in 1 of the 2 scenes that count passes at a half, fails at 0.6
    half = acceptance.summarise_run(rows, stay, 2, 0.5)
    assert half["passed"] and half["stay_away_needed"] == 1 and half["stay_away_passed"]
    most = acceptance.summarise_run(rows, stay, 2, 0.6)
    assert not most["passed"] and most["directive_passed"] and not most["stay_away_passed"]
    assert most["stay_away_needed"] == 2
    assert acceptance.summarise_run(rows, [], 2, 0.6)["passed"]  # no stay-away scene counts: nothing to fail


def test_cost_minimum_is_where_the_map_is_lowest_in_table_xy() -> None:
    c = np.ones((128, 128), np.float32)
    c[10:14, 100:104] = 0.0  # rows 10-13 (near the top: large y), cols 100-103 (large x)
    x, y = acceptance.cost_minimum_xy(c, 0.5)
    assert x == pytest.approx(102 * 0.5 / 128, abs=1e-4) and y == pytest.approx(0.5 - 12 * 0.5 / 128, abs=1e-4)
    assert acceptance.cost_minimum_xy(np.zeros((0, 0)), 0.5) is None
    assert acceptance.compact_track(np.array([0.123]), np.array([[0.123456, 0.5]])) == [[0.12, 0.1235, 0.5]]
