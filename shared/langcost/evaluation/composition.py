"""Composition in time (the paper's Fig. 7): two directives in order while a constraint holds.

On test scenes the user guides the robot around one object with two directives said one after another
(the next once the robot is within 2 cm of the current one's goal) while a constraint (``slower``, or
``stay_away`` from another object that the route passes within reach of) is active from the start; the
task goal is a third edge of that object. The two directives are said in the order a person guiding the
robot round would use: the second leaves the robot where the planner's own task cost reaches the task
goal (in its basin, as the simulated corrector judges a hand-back), and of such orders the one whose route
round the object is shorter, its legs measured through free space (:class:`RouteLengths`).
Success: both directives reached in order, the task goal reached within the budget, and the constraint's
effect measured against the same episode without it (speed at least 20 % lower; closest approach to the
object along the route larger, leaving out the start, the directives' goals and the task goal as
goal-as-language does).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from langcost.evaluation.correction_runs import RunSettings, model_info, rate, subset
from langcost.evaluation.language_eval import SPEED_MARGIN, route_clearance
from langcost.evaluation.speakers import ModelSpeaker, OracleSpeaker
from langcost.geometry import footprint_distances
from langcost.instructions import STAY_AWAY_REACH_M
from langcost.language.templates import Phrasings, load_phrasings
from langcost.planner.correction import CorrectionState
from langcost.planner.grid_paths import grid_distances
from langcost.rollout.corrector import CorrectorConfig, RouteUser
from langcost.rollout.episodes import EpisodeResult, EpisodeSpec, run_episodes
from langcost.rollout.routes import Grid, basin_share, goal_basin
from langcost.world.scene import Goal, Scene


@dataclass(frozen=True)
class CompositionRules:
    """How the simulated user orders the directives and when an episode ends.

    The defaults are the protocol. ``FORMER_RULES`` are the ones the evaluation used before two causes of
    failure were found in them (see :meth:`RouteLengths.guided_order` and the hook in
    :func:`evaluate_composition`); the report runs both, so each cause's count can be read before and after.
    """

    order: Literal["guided", "straight"] = "guided"  # straight: the shortest sum of straight-line legs
    end: Literal["after-directives", "at-goal"] = "after-directives"  # at-goal: whenever the robot gets there

    def describe(self) -> str:
        order = (
            "directives in the guided order: the hand-back into the task goal's basin first, then the shorter route"
            if self.order == "guided"
            else "directives ordered by the shortest straight-line legs"
        )
        end = (
            "the episode ends at the task goal once every directive was said"
            if self.end == "after-directives"
            else "the episode ends whenever the robot reaches the task goal"
        )
        return f"{order}; {end}"


FORMER_RULES = CompositionRules(order="straight", end="at-goal")


@dataclass
class RouteTask:
    index: int
    scene: Scene
    scene_index: int
    start: tuple[float, float]
    directives: list[Goal]
    goal: Goal  # the task goal (xy reaches the planner)
    constraint: str  # "slower" or "stay_away"
    avoid: str | None  # the object to stay away from


class RouteLengths:
    """Shortest free-space distances in one scene from its edge goals (one Dijkstra per goal, kept).

    A straight line between two edges of an object passes through it: ordered by straight legs, a route
    could end on the edge opposite the task goal, from where the planner's straight-line task cost leads
    into the object (its hard case) and no person would have left the robot there.
    """

    def __init__(self, scene: Scene, px: int | None = None) -> None:
        self.grid = Grid.of(scene, px or CorrectorConfig().grid_px)
        self._from: dict[tuple[float, float], np.ndarray] = {}

    def guided_order(self, start: tuple[float, float], pair: list[Goal], goal: Goal) -> list[Goal]:
        """The two directives in the order a person guiding the robot round would say them.

        First the orders whose second directive hands the robot back where the planner's own task cost
        reaches ``goal`` (its goal's basin, as the simulated corrector judges it), then the shorter route.
        """
        basin = goal_basin(self.grid, self.grid.cell((goal.x, goal.y)))
        radius = CorrectorConfig().waypoint_radius_m

        def cost(ab: list[Goal]) -> tuple[bool, float]:
            hands_back = basin_share(self.grid, basin, (ab[1].x, ab[1].y), radius) >= 0.5
            return not hands_back, self.route(start, ab, goal)

        return min((list(pair), list(pair[::-1])), key=cost)

    @staticmethod
    def straight_order(start: tuple[float, float], pair: list[Goal], goal: Goal) -> list[Goal]:
        """The order with the shorter sum of straight-line legs (they cross the object: the former rule)."""

        def length(ab: list[Goal]) -> float:
            stops = [start, (ab[0].x, ab[0].y), (ab[1].x, ab[1].y), (goal.x, goal.y)]
            return sum(math.dist(p, q) for p, q in zip(stops[:-1], stops[1:], strict=True))

        return min((list(pair), list(pair[::-1])), key=length)

    def route(self, start: tuple[float, float], directives: list[Goal], goal: Goal) -> float:
        """Metres from ``start`` through each directive's goal in turn to ``goal``."""
        stops = [*directives, goal]
        legs = [self.between(stops[0], start)]
        legs += [self.between(q, (p.x, p.y)) for p, q in zip(stops[:-1], stops[1:], strict=True)]
        return sum(legs)

    def between(self, goal: Goal, xy: tuple[float, float]) -> float:
        """Metres from ``goal`` to ``xy`` around the objects (the straight line where no free path exists)."""
        key = (goal.x, goal.y)
        if key not in self._from:
            free = ~self.grid.blocked
            src = self.grid.nearest_free(self.grid.cell(key))
            self._from[key] = grid_distances(free, np.ones(free.shape), src) * (self.grid.pm.size_m / self.grid.px)
        d = float(self._from[key][self.grid.nearest_free(self.grid.cell(xy))])
        return d if math.isfinite(d) else math.dist(key, xy)


def route_tasks(
    data_dir: str | Path,
    split: str = "test",
    seed: int = 0,
    max_episodes: int = 0,
    rules: CompositionRules = CompositionRules(),
) -> list[RouteTask]:
    """Around-an-object routes on the split's scenes: two directives then the task goal, all edges of one object.

    The same seed draws the same objects, edges and constraints under any ``rules``; only the order differs.
    """
    data_dir = Path(data_dir)
    scenes = [Scene.from_dict(d) for d in json.loads((data_dir / "planner" / "scenes.json").read_text())]
    split_of = {int(k): v for k, v in json.loads((data_dir / "planner" / "split.json").read_text()).items()}
    rng = np.random.default_rng(seed + 11)
    out: list[RouteTask] = []
    for k, sc in enumerate(scenes):
        if split != "all" and split_of.get(k) != split:
            continue
        around = RouteLengths(sc)
        for st in sc.starts:
            obj = sc.objects[int(rng.integers(len(sc.objects)))]
            edges = [g for g in sc.edge_goals() if g.object == obj.key]
            if len(edges) < 3:
                continue
            goal = edges[int(rng.integers(len(edges)))]
            rest = [g for g in edges if g is not goal]
            pair = [rest[i] for i in rng.choice(len(rest), 2, replace=False)]

            a, b = (around.guided_order if rules.order == "guided" else RouteLengths.straight_order)(st, pair, goal)
            avoid = object_on_the_way(sc, [st, (a.x, a.y), (b.x, b.y), (goal.x, goal.y)], obj.key)
            constraint = "stay_away" if (len(out) % 2 and avoid is not None) else "slower"
            out.append(
                RouteTask(len(out), sc, k, st, [a, b], goal, constraint, avoid if constraint == "stay_away" else None)
            )
    out = subset(out, max_episodes, seed)
    for i, t in enumerate(out):
        t.index = i
    return out


def object_on_the_way(scene: Scene, legs: list[tuple[float, float]], around: str) -> str | None:
    """The other object that the straight legs through ``legs`` pass nearest, if within STAY_AWAY_REACH_M.

    A person says "stay away from X" about something the robot is about to pass; an object the route keeps
    far from gives the constraint nothing to change, and its effect could not be measured.
    """
    ts = np.linspace(0.0, 1.0, 40)[:, None]
    ends = np.asarray(legs, np.float64)
    pts = np.concatenate([p + ts * (q - p) for p, q in zip(ends[:-1], ends[1:], strict=True)])
    gaps = {o.key: float(footprint_distances(o, pts).min()) for o in scene.objects if o.key != around}
    nearest = min(gaps, key=gaps.__getitem__, default=None)
    return nearest if nearest is not None and gaps[nearest] <= STAY_AWAY_REACH_M else None


def evaluate_composition(
    speaker: ModelSpeaker | OracleSpeaker,
    data_dir: str | Path,
    split: str = "test",
    phrasings: Phrasings | None = None,
    run: RunSettings | None = None,
    keep: list | None = None,
    rules: CompositionRules = CompositionRules(),
) -> dict:
    """Two directives in sequence with a constraint active throughout, paired with the same run without it."""
    from tqdm import tqdm

    t0 = time.time()
    run = run or RunSettings()
    wcfg, ccfg = run.world, run.corrector
    phr = phrasings or load_phrasings()
    tasks = route_tasks(data_dir, split, run.seed, run.max_episodes, rules)
    budget = wcfg.step_budget + ccfg.extra_steps * 2
    speaker.use_world(run.world_kind)
    specs: list[EpisodeSpec] = []
    users: dict[tuple[int, bool], RouteUser] = {}
    constraint_text: dict[int, str] = {}
    constraint_map: dict[int, np.ndarray | None] = {}
    for t in tasks:
        rng = np.random.default_rng([run.seed, t.index, 1])
        ins = phr.make(t.constraint, t.avoid, rng)
        constraint_text[t.index] = ins.text
        c = speaker(ins, None, t.scene, t.start, f"constraint-{t.index}")
        constraint_map[t.index] = None if c.cost is None else c.cost.position
        for with_c in (True, False):
            # the same seed for both runs: the directives are said in the same words
            users[(t.index, with_c)] = RouteUser(t.directives, phr, np.random.default_rng([run.seed, t.index, 2]), ccfg)
            specs.append(
                EpisodeSpec(
                    t.scene,
                    t.start,
                    (t.goal.x, t.goal.y),
                    (t.goal.x, t.goal.y),
                    [c.cost] if with_c and c.cost is not None else [],
                    meta={"k": t.index, "with": with_c, "constraint_kind": c.kind},
                    # at-goal: the runner ends it at the goal; else the hook, once every directive was said
                    stop_on_success=rules.end == "at-goal",
                )
            )

    def hook(slot: int, spec: EpisodeSpec, cs: CorrectionState, pos: np.ndarray, t: int) -> bool:
        """Say the next directive when due; end the episode at the task goal only once the user is done.

        Passing through the task goal on the way to a directive does not end it: the user has not handed
        the robot back yet.
        """
        key = (spec.meta["k"], spec.meta["with"])
        utt = users[key].observe(pos, t)
        if utt is not None:
            s = speaker(
                utt.instruction, utt.goal, spec.scene, utt.robot, f"dir-{key[0]}-{int(key[1])}-{len(users[key].said)}"
            )
            if s.cost is not None:
                cs.apply(s.cost)
        return users[key].finished and math.dist(pos, spec.target) < wcfg.success_radius_m

    bar = tqdm(total=len(specs), desc="composition", unit="ep", disable=not run.progress)
    results = run_episodes(
        specs, wcfg, run.planner, batch=64, budget=budget, progress=bar.update, on_step=hook, world_kind=run.world_kind
    )
    bar.close()
    by: dict[int, dict[bool, EpisodeResult]] = {}
    for r in results:
        by.setdefault(r.spec.meta["k"], {})[r.spec.meta["with"]] = r
    rows = []
    for t in tasks:
        r, base = by[t.index][True], by[t.index][False]
        user = users[(t.index, True)]
        sequence = user.in_order and r.success and all(x is not None and x < r.steps for x in user.reached)
        base_user = users[(t.index, False)]
        base_sequence = (
            base_user.in_order and base.success and all(x is not None and x < base.steps for x in base_user.reached)
        )
        if t.constraint == "slower":
            ratio = r.mean_speed / max(base.mean_speed, 1e-9)
            effect, measure = ratio <= 1 - SPEED_MARGIN, {"speed_ratio": ratio}
        else:
            assert t.avoid is not None
            # as goal-as-language measures it: near the start, a directive's goal or the task goal the gap is
            # the task's, not the route's
            waypoints = [(g.x, g.y) for g in t.directives]
            without = route_clearance(base, t.avoid, waypoints=waypoints)
            grow = route_clearance(r, t.avoid, waypoints=waypoints) - without
            effect = grow > 0
            measure = {"approach_growth_m": grow, "approach_without_m": without}
        if keep is not None:
            keep.append((t, r, user, constraint_map[t.index]))
        rows.append(
            {
                "task": t.index,
                "scene_index": t.scene_index,
                "start": list(t.start),
                "directives": [{"type": g.type, "object": g.object, "goal": [g.x, g.y]} for g in t.directives],
                "said": [u.to_dict() for u in user.said],
                "reached": user.reached,
                "goal": {"type": t.goal.type, "object": t.goal.object, "xy": [t.goal.x, t.goal.y]},
                "constraint": t.constraint,
                "constraint_text": constraint_text[t.index],
                "avoid": t.avoid,
                "constraint_predicted_kind": r.spec.meta["constraint_kind"],
                "goal_reached": bool(r.success),
                "sequence_success": bool(sequence),
                "constraint_effect": bool(effect),
                "success": bool(sequence and effect),
                "steps": r.steps,
                **measure,
                "sequence_success_without_constraint": bool(base_sequence),
            }
        )
        rows[-1]["cause"] = failure_cause(rows[-1])
    n_dir = max((len(t.directives) for t in tasks), default=0)
    return {
        "mode": "composition",
        "world": run.world_kind,
        "split": split,
        "seed": run.seed,
        "data": str(data_dir),
        "phrasings": phr.name,
        **model_info(speaker),
        "budget": {"steps": budget, "rule": "base + extra_steps per directive"},
        "rules": {"order": rules.order, "end": rules.end, "what": rules.describe()},
        "definition": "success = every directive reached (within waypoint_radius_m) in order, then the task goal "
        "within the success radius in the budget, and the constraint measurably on (slower: mean speed <= "
        f"{1 - SPEED_MARGIN:.1f} x the run without it; stay_away: closest approach to the object along the route, "
        "away from the start and the goals the robot is sent to, grows)",
        "waypoint_radius_m": ccfg.waypoint_radius_m,
        "episodes": len(rows),
        "success_rate": rate([r["success"] for r in rows]) or 0.0,
        "sequence_success_rate": rate([r["sequence_success"] for r in rows]),
        "constraint_effect_rate": rate([r["constraint_effect"] for r in rows]),
        "sequence_success_rate_without_constraint": rate([r["sequence_success_without_constraint"] for r in rows]),
        "goal_reached_rate": rate([r["goal_reached"] for r in rows]),
        "directive_reached_rate": [rate([r["reached"][i] is not None for r in rows]) for i in range(n_dir)],
        "by_constraint": {
            c: {
                "episodes": sum(r["constraint"] == c for r in rows),
                "success_rate": rate([r["success"] for r in rows if r["constraint"] == c]),
                "sequence_success_rate": rate([r["sequence_success"] for r in rows if r["constraint"] == c]),
                "constraint_effect_rate": rate([r["constraint_effect"] for r in rows if r["constraint"] == c]),
            }
            for c in ("slower", "stay_away")
        },
        "failures_by_cause": failures_by_cause(rows),
        "seconds": time.time() - t0,
        "rows": rows,
    }


def failure_cause(row: dict) -> str | None:
    """Why one composed episode failed (None: it succeeded), the first cause along the episode.

    Directive causes say whether the same sequence also failed with no constraint on: if it did, the
    directive itself is the problem; if not, the constraint got in its way.
    """
    if row["success"]:
        return None
    if not row["sequence_success"]:
        base = (
            "fails without the constraint too"
            if not row["sequence_success_without_constraint"]
            else "constraint in the way"
        )
        reached = row["reached"]
        missing = [i for i, x in enumerate(reached) if x is None]
        if missing:
            return f"directive {missing[0] + 1} never reached ({base})"
        if any(a >= b for a, b in zip(reached, reached[1:], strict=False)):
            return f"directives out of order ({base})"
        return f"task goal not reached after the directives ({base})"
    if row["constraint"] == "stay_away" and row.get("approach_without_m", 0.0) > STAY_AWAY_REACH_M:
        return "stay_away: the route never came near the object"
    return f"{row['constraint']}: no measurable effect"


def failures_by_cause(rows: list[dict]) -> dict[str, int]:
    """Cause -> failed episodes, most common first."""
    counts: dict[str, int] = {}
    for r in rows:
        if r["cause"] is not None:
            counts[r["cause"]] = counts.get(r["cause"], 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: -kv[1]))
