"""The pure parts of ``langcost stack-eval``: which scenes, which goals, and what a watched trajectory says.

Nothing here touches the network, so it is unit-tested on its own
(tests/stack/test_acceptance.py); services/stack_eval.py does the wiring.

* :func:`choose_scenes` / :func:`true_goal`: the scene seeds whose scene has
  the goal a text names (``left_of`` the ``bleach``) and where that goal is.
* :func:`assign_rounds` / :func:`reset_seed`: placing scenes on envs. The
  simulator gives env ``e`` the scene ``seed + e`` on ``reset(seed, [e])``, so
  scene ``s`` goes on env ``e`` with ``seed = s - e``, which must be >= 0.
* :func:`choose_stay_away_goal`: a task goal whose straight route from the
  start passes close to the object to stay away from.
* :func:`summarise_directive` / :func:`summarise_stay_away` /
  :func:`compare_stay_away`: per-scene numbers from the hand's xy over time.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import TypeVar

import numpy as np

from langcost.config import WorldConfig
from langcost.geometry import footprint_distances, segment_clearance
from langcost.world.render import PixelMap
from langcost.world.scene import Scene, generate_scene

T = TypeVar("T")
MAX_SEED_SPAN = 100_000  # scene seeds searched past --seed before giving up
MIN_GOAL_CLEARANCE_M = 0.06  # a stay-away task's goal keeps this far from the object ("on the way", not beside it)


# ---- scenes and their goals ------------------------------------------------------


def true_goal(
    scene: Scene, goal_type: str, obj: str | None, start: tuple[float, float] | None = None
) -> tuple[float, float] | None:
    """xy of the goal of ``goal_type`` (``left_of``, ``behind``, ``go_up`` ...) at ``obj`` in ``scene``, or None.

    Edge goals come from :meth:`Scene.edge_goals` (kept only inside the
    workspace and off every object); robot-relative and directional goals
    depend on the start (default: ``scene.starts[0]``, where a reset puts the robot).
    """
    start = start if start is not None else scene.starts[0]
    for g in scene.goals_for_start(start):
        if g.type == goal_type and g.object == obj:
            return (float(g.x), float(g.y))
    return None


def choose_scenes(
    n: int, seed: int, goal_type: str, obj: str | None, config: WorldConfig | None = None, max_span: int = MAX_SEED_SPAN
) -> list[int]:
    """The first ``n`` scene seeds >= ``seed`` whose scene has the object and that goal of it."""
    return _scan_seeds(
        n,
        seed,
        lambda sc: int(sc.seed) if true_goal(sc, goal_type, obj) is not None else None,
        f"have a {goal_type} goal of {obj!r}",
        config,
        max_span,
    )


def _scan_seeds(
    n: int, seed: int, pick: Callable[[Scene], T | None], what: str, config: WorldConfig | None, max_span: int
) -> list[T]:
    """What ``pick`` finds in the scenes of seeds ``seed``, ``seed + 1``, ... until it has ``n`` of them."""
    if n < 0 or seed < 0:
        raise ValueError(f"need n >= 0 and seed >= 0, got n={n}, seed={seed}")
    out: list[T] = []
    s = seed
    while len(out) < n:
        if s - seed > max_span:
            raise ValueError(f"only {len(out)} of {n} scenes in seeds {seed}-{s - 1} {what}")
        found = pick(generate_scene(s, config))
        if found is not None:
            out.append(found)
        s += 1
    return out


def reset_seed(scene_seed: int, env: int) -> int:
    """The ``reset(seed=...)`` that gives env ``env`` the scene ``scene_seed``; ValueError if it would be negative."""
    if scene_seed - env < 0:
        raise ValueError(f"scene {scene_seed} cannot go on env {env}: the simulator shows scene seed + env there")
    return scene_seed - env


def assign_rounds(scene_seeds: Sequence[int], n_envs: int) -> list[list[tuple[int, int]]]:
    """Pack jobs (one scene seed each) onto envs, round by round: ``[[(env, job index), ...], ...]``.

    Every round fills as many envs as it can, taking jobs in order; env ``e``
    only takes a scene ``s >= e`` (see :func:`reset_seed`), so a low seed
    waits for a low env rather than being dropped. Every job is placed once.
    """
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    todo = list(range(len(scene_seeds)))
    rounds: list[list[tuple[int, int]]] = []
    while todo:
        placed: list[tuple[int, int]] = []
        for env in range(n_envs):
            job = next((j for j in todo if scene_seeds[j] >= env), None)
            if job is not None:
                placed.append((env, job))
                todo.remove(job)
        if not placed:  # cannot happen: env 0 takes any seed >= 0
            raise ValueError(f"scene seeds must be >= 0, got {[scene_seeds[j] for j in todo]}")
        rounds.append(placed)
    return rounds


def route_points(xy: np.ndarray, start: Sequence[float], goal: Sequence[float], margin_m: float) -> np.ndarray:
    """The points of a path farther than ``margin_m`` from both its start and its goal (all of it if none are).

    Near the start and the goal the distance to an object is set by the task,
    not by the route (as ``language_eval.route_clearance``).
    """
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    keep = (np.linalg.norm(xy - np.asarray(start), axis=1) > margin_m) & (
        np.linalg.norm(xy - np.asarray(goal), axis=1) > margin_m
    )
    return xy[keep] if keep.any() else xy


# ---- the stay-away task ------------------------------------------------------------


@dataclass(frozen=True)
class StayAwayTask:
    """A scene, its start, and a task goal whose straight route passes close to ``avoid``."""

    scene_seed: int
    avoid: str
    start: tuple[float, float]
    goal: tuple[float, float]
    goal_type: str
    goal_object: str | None
    straight_clearance: float  # closest approach of the straight start -> goal segment to avoid's footprint, m

    def as_dict(self) -> dict:
        return asdict(self)


def choose_stay_away_goal(
    scene: Scene,
    avoid: str,
    start: tuple[float, float] | None = None,
    min_length: float = 0.1,
    min_goal_clearance: float = MIN_GOAL_CLEARANCE_M,
) -> StayAwayTask | None:
    """The edge goal (not one of ``avoid``'s own) whose straight route from the start passes closest to ``avoid``.

    Routes through the footprint rank by how deep they go (signed clearance), ties by length. Goals nearer the
    start than ``min_length`` are left out (no route to speak of), and so are goals within ``min_goal_clearance``
    of ``avoid``'s footprint: "stay away" is about the way there, and a goal beside the object cannot be reached
    from far from it. None if the scene has no ``avoid`` or no such goal.
    """
    try:
        obj = scene.object(avoid)
    except KeyError:
        return None
    start = start if start is not None else scene.starts[0]
    best: StayAwayTask | None = None
    best_key = (np.inf, np.inf)
    for g in scene.edge_goals():
        length = float(np.hypot(g.x - start[0], g.y - start[1]))
        if g.object == avoid or length < min_length:
            continue
        if float(footprint_distances(obj, np.array([[g.x, g.y]]))[0]) < min_goal_clearance:
            continue
        c = segment_clearance(obj, start, (g.x, g.y), signed=True)  # through the object: the deeper the better
        key = (round(c, 4), length)  # ties (to 0.1 mm): the shorter route
        if key < best_key:
            best_key = key
            best = StayAwayTask(
                int(scene.seed),
                avoid,
                (float(start[0]), float(start[1])),
                (float(g.x), float(g.y)),
                g.type,
                g.object,
                max(0.0, c),
            )
    return best


def choose_stay_away_scenes(
    n: int,
    seed: int,
    avoid: str,
    max_clearance: float = 0.05,
    config: WorldConfig | None = None,
    max_span: int = MAX_SEED_SPAN,
    min_goal_clearance: float = MIN_GOAL_CLEARANCE_M,
) -> list[StayAwayTask]:
    """The first ``n`` scenes >= ``seed`` holding ``avoid`` and a goal whose straight route passes within
    ``max_clearance`` of it."""

    def pick(sc: Scene) -> StayAwayTask | None:
        t = choose_stay_away_goal(sc, avoid, min_goal_clearance=min_goal_clearance)
        return t if t is not None and t.straight_clearance <= max_clearance else None

    return _scan_seeds(n, seed, pick, f"have a route passing {avoid!r}", config, max_span)


# ---- watched trajectories ------------------------------------------------------------


def _start_index(times: np.ndarray) -> int:
    """The last sample at or before t = 0 (the moment of the say / goal), else the first."""
    before = np.flatnonzero(times <= 0.0)
    return int(before[-1]) if before.size else 0


def _rnd(v: float | None, nd: int = 4) -> float | None:
    return None if v is None else round(float(v), nd)


def summarise_directive(
    times: Sequence[float], xy: np.ndarray, goal: Sequence[float], radius: float, ticks: Sequence[int] | None = None
) -> dict:
    """Per-scene numbers for a goal directive, from the hand's xy (M, 2) at ``times`` (seconds since it was said).

    Samples before t = 0 other than the last one are ignored (that one is the
    start). ``success``: the closest approach to the true goal is below
    ``radius``; ``time_to_radius_s`` (and ``steps_to_radius`` with ``ticks``)
    is when it first got there, None if it never did.
    """
    t = np.asarray(times, np.float64).reshape(-1)
    p = np.asarray(xy, np.float64).reshape(-1, 2)
    if t.size == 0 or t.size != len(p):
        return {
            "samples": 0,
            "success": False,
            "start_distance": None,
            "closest_distance": None,
            "final_distance": None,
            "time_to_radius_s": None,
            "steps_to_radius": None,
            "start_xy": None,
            "final_xy": None,
        }
    i0 = _start_index(t)
    t, p = t[i0:], p[i0:]
    d = np.linalg.norm(p - np.asarray(goal, np.float64), axis=1)
    inside = np.flatnonzero(d < radius)
    first = int(inside[0]) if inside.size else None
    steps = None
    if first is not None and ticks is not None:
        tk = np.asarray(ticks, np.int64).reshape(-1)[i0:]
        steps = int(tk[first] - tk[0])
    return {
        "samples": int(t.size),
        "success": bool(inside.size > 0),
        "start_distance": _rnd(d[0]),
        "closest_distance": _rnd(d.min()),
        "final_distance": _rnd(d[-1]),
        "time_to_radius_s": None if first is None else _rnd(max(0.0, t[first]), 2),
        "steps_to_radius": steps,
        "start_xy": [_rnd(v) for v in p[0]],
        "final_xy": [_rnd(v) for v in p[-1]],
        "watched_s": _rnd(t[-1], 2),
    }


def summarise_stay_away(
    times: Sequence[float],
    xy: np.ndarray,
    scene: Scene,
    avoid: str,
    goal: Sequence[float],
    radius: float,
    margin_m: float = 0.02,
) -> dict:
    """The hand's closest approach to ``avoid``'s footprint on its way to the task ``goal``.

    ``closest``: over the whole watched path from t = 0; ``route_closest``:
    leaving out the first and last ``margin_m`` of it (:func:`route_points`);
    ``reached``: it came within ``radius`` of the goal (the path is cut there).
    """
    t = np.asarray(times, np.float64).reshape(-1)
    p = np.asarray(xy, np.float64).reshape(-1, 2)
    if t.size == 0 or t.size != len(p):
        return {
            "samples": 0,
            "reached": False,
            "closest": None,
            "route_closest": None,
            "final_distance": None,
            "time_to_goal_s": None,
        }
    i0 = _start_index(t)
    t, p = t[i0:], p[i0:]
    d_goal = np.linalg.norm(p - np.asarray(goal, np.float64), axis=1)
    inside = np.flatnonzero(d_goal < radius)
    end = int(inside[0]) + 1 if inside.size else len(p)
    path = p[:end]
    obj = scene.object(avoid)
    return {
        "samples": int(t.size),
        "reached": bool(inside.size > 0),
        "closest": _rnd(footprint_distances(obj, path).min()),
        "route_closest": _rnd(footprint_distances(obj, route_points(path, p[0], goal, margin_m)).min()),
        "final_distance": _rnd(d_goal[-1]),
        "time_to_goal_s": None if not inside.size else _rnd(max(0.0, t[inside[0]]), 2),
    }


def compare_stay_away(without: dict, with_: dict, min_increase: float = 1e-3, reach_m: float | None = None) -> dict:
    """Increase of the route's closest approach with the correction; ``increased``: by more than ``min_increase``.

    ``reach_m``: a route that keeps farther than this from the object without the correction gives the push nothing
    to move (the rule goal-as-language and composition drop such tasks by); it is ``measurable`` False and counts
    neither way.
    """
    a, b = without.get("route_closest"), with_.get("route_closest")
    ca, cb = without.get("closest"), with_.get("closest")
    inc = None if a is None or b is None else round(b - a, 4)
    measurable = reach_m is None or a is None or a <= reach_m
    return {
        "increase": inc,
        "closest_increase": None if ca is None or cb is None else round(cb - ca, 4),
        "measurable": measurable,
        "increased": measurable and inc is not None and inc > min_increase,
        "reached_both": bool(without.get("reached")) and bool(with_.get("reached")),
    }


def summarise_run(
    directive_rows: Sequence[dict], stay_rows: Sequence[dict], min_success: int, min_increased_share: float = 0.0
) -> dict:
    """The run's totals: successes of the directive, and scenes where the stay-away increased the clearance.

    ``passed`` needs both halves: at least ``min_success`` directive scenes, and the clearance grown in at least
    ``min_increased_share`` of the stay-away scenes that count (rounded up; none counting passes that half).
    """
    ok = sum(1 for r in directive_rows if r.get("success"))
    closest = [r["closest_distance"] for r in directive_rows if r.get("closest_distance") is not None]
    measured = [r for r in stay_rows if r.get("comparison", {}).get("measurable", True)]
    inc = [r["comparison"]["increase"] for r in measured if r["comparison"].get("increase") is not None]
    increased = sum(1 for r in stay_rows if r.get("comparison", {}).get("increased"))
    needed = math.ceil(min_increased_share * len(measured) - 1e-9)
    return {
        "scenes": len(directive_rows),
        "successes": ok,
        "success_rate": round(ok / len(directive_rows), 3) if directive_rows else 0.0,
        "min_success": min_success,
        "directive_passed": ok >= min_success,
        "stay_away_needed": needed,
        "stay_away_passed": increased >= needed,
        "passed": ok >= min_success and increased >= needed,
        "median_closest_distance": round(float(np.median(closest)), 4) if closest else None,
        "stay_away_scenes": len(stay_rows),
        "stay_away_measurable": len(measured),
        "stay_away_increased": increased,
        "stay_away_reached_both": sum(1 for r in stay_rows if r.get("comparison", {}).get("reached_both")),
        "median_stay_away_increase": round(float(np.median(inc)), 4) if inc else None,
    }


def held_within(times: Sequence[float], xy: np.ndarray, goal: Sequence[float], radius: float, hold: float) -> bool:
    """True once the path (from t = 0 on) has stayed within ``radius`` of ``goal`` for at least ``hold`` seconds."""
    t = np.asarray(times, np.float64).reshape(-1)
    p = np.asarray(xy, np.float64).reshape(-1, 2)
    if t.size == 0 or t.size != len(p):
        return False
    i0 = _start_index(t)
    t, p = t[i0:], p[i0:]
    d = np.linalg.norm(p - np.asarray(goal, np.float64), axis=1)
    if d[-1] >= radius:
        return False
    out = np.flatnonzero(d >= radius)
    first_in = int(out[-1]) + 1 if out.size else 0
    return bool(t[-1] - max(t[first_in], 0.0) >= hold)


def cost_minimum_xy(cost: np.ndarray, size_m: float, tolerance: float = 0.01) -> tuple[float, float] | None:
    """Where a square cost map (row 0 at the largest y) is lowest: the centroid of the pixels within
    ``tolerance`` of its minimum, in table xy. For a directive's masked cost this is the goal the model
    predicted, so a miss can be told apart as the model's or the controller's. None for an empty map."""
    c = np.asarray(cost, np.float64)
    if c.ndim != 2 or c.size == 0 or c.shape[0] != c.shape[1]:
        return None
    rows, cols = np.nonzero(c <= c.min() + tolerance)
    xy = PixelMap(size_m, c.shape[0]).to_world(np.stack([cols + 0.5, rows + 0.5], axis=-1)).mean(axis=0)
    return (round(float(xy[0]), 4), round(float(xy[1]), 4))


def compact_track(times: np.ndarray, xy: np.ndarray) -> list[list[float]]:
    """[[t, x, y], ...] rounded to 10 ms and 0.1 mm, for the JSON."""
    return [[round(float(t), 2), round(float(p[0]), 4), round(float(p[1]), 4)] for t, p in zip(times, xy, strict=True)]
