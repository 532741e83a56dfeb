"""``langcost stack-eval``: the acceptance check, measured through the real running stack.

The check: with the stack up (``langcost up --world franka --envs 2``),
``lc-client say "go to the left of the bleach"`` brings the hand within 2 cm
of the true goal (table xy) in at least 8 of 10 seeded scenes, and
``lc-client say "stay away from the mustard"`` increases the hand's closest
approach to the mustard on its way to a task goal.

One stack (router, sim, perception, inference, control as processes on a free
loopback port) runs the whole evaluation. Scenes go onto the envs round by
round (``reset(seed=s - e, envs=[e])`` gives env e the scene s); before each
round the corrections and task goals are dropped, and the round starts only
once control plans with a collision mask of the new scene (a state and an
observation carrying the new scene seed, and control's status observed at a
tick after them).

Directive: the chosen scenes are the first --scenes seeds >= --seed whose
scene has the --type goal of the --object (the goal --text names). --text is
said to the round's envs, and the hand's xy is watched on the state stream
for --seconds (less once every env has stayed within --radius for --hold s).
Per scene: the ack (ok, kind, latency), start / closest / final distance to
the true goal, time to within --radius; success is closest < --radius.

Stay-away (--stay-away-scenes, 0 to skip): scenes with --stay-away-object
where a task goal (an edge goal of another object, at least
--min-goal-clearance from the object) has a straight route from the start
within --max-clearance of the object's footprint (the goal whose route passes
closest is taken). Each scene runs twice from the same start,
on two envs at once where it can: a task goal alone, and the same goal with
--stay-away-text said first. Per run: the hand's closest approach to the
object's footprint (``route_closest`` leaves out the first and last 2 cm of
the path, ``closest`` is all of it) and whether it came within --radius of
the goal; per scene the increase, and the count of scenes where it grew. A
scene whose route keeps farther than STAY_AWAY_REACH_M from the object without
the constraint has nothing for it to move: reported, counted neither way.

Prints a line per scene and a summary; --json writes everything. Exit codes:
0 passed, 1 fewer than --min-success directive scenes succeeded, or the clearance grew in under
--min-increased-share of the stay-away scenes that count (or in fewer than --min-increased), 2 bad flags,
3 the stack failed.

Example::

    langcost stack-eval --world franka --envs 2 --json out/stack-eval.json
    langcost stack-eval --scenes 2 --stay-away-scenes 1 --seconds 15
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from langcost.checks import acceptance
from langcost.checks.stack_watch import Watcher, ack_of, place, predicted_goal, row_start, watch
from langcost.config import WORLDS, WorldConfig
from langcost.instructions import STAY_AWAY_REACH_M
from langcost.stack.clientlib import Client, StackError
from langcost.stack.compose import workdir_or_temp
from langcost.stack.launch import LocalStack
from langcost.stack.session import QueryFailed
from langcost.world.objects import OBJECT_KEYS
from langcost.world.scene import GOAL_TYPES, generate_scene
from langcost.worlds import arm_fit


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="langcost stack-eval", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--world", choices=WORLDS, default="franka", help="simulated world (default franka)")
    p.add_argument("--envs", type=int, default=2, help="environments the stack runs (default 2)")
    p.add_argument("--scenes", type=int, default=10, help="scenes for the directive (default 10)")
    p.add_argument("--seed", type=int, default=0, help="first scene seed considered (default 0)")
    p.add_argument("--text", default="go to the left of the bleach", help="the directive said (default: %(default)r)")
    p.add_argument(
        "--type",
        dest="goal_type",
        default="left_of",
        choices=GOAL_TYPES,
        help="goal type --text names (default left_of)",
    )
    p.add_argument("--object", default="bleach", help="object --text names (default bleach; none for go_up ...)")
    p.add_argument(
        "--radius", type=float, default=0.02, help="success: closer than this to the true goal, metres (default 0.02)"
    )
    p.add_argument(
        "--seconds", type=float, default=25.0, help="wall seconds watched per round (default 25; the sim runs at 10 Hz)"
    )
    p.add_argument(
        "--hold",
        type=float,
        default=3.0,
        help="end a directive round once every env stayed within --radius this long (0: never)",
    )
    p.add_argument(
        "--stay-away-text", default="stay away from the mustard", help="the constraint said (default: %(default)r)"
    )
    p.add_argument("--stay-away-object", default="mustard", help="object it names (default mustard)")
    p.add_argument(
        "--stay-away-scenes", type=int, default=4, help="scenes for the stay-away check (default 4, 0 to skip)"
    )
    p.add_argument(
        "--max-clearance",
        type=float,
        default=0.05,
        help="stay-away scenes: the straight route passes this close to the object, metres (default 0.05)",
    )
    p.add_argument(
        "--min-goal-clearance",
        type=float,
        default=acceptance.MIN_GOAL_CLEARANCE_M,
        help="stay-away scenes: the task goal is at least this far from the object, metres (default %(default)s)",
    )
    p.add_argument("--min-success", type=int, default=8, help="exit 1 if fewer directive scenes succeed (default 8)")
    p.add_argument(
        "--min-increased-share",
        type=float,
        default=0.6,
        help="exit 1 if the clearance grows in under this share of the stay-away scenes that count (default 0.6)",
    )
    p.add_argument(
        "--min-increased",
        type=int,
        default=0,
        help="and exit 1 if it grows in fewer than this many of them (default 0)",
    )
    p.add_argument(
        "--say-timeout", type=float, default=30.0, help="seconds for a say to be acked and applied (default 30)"
    )
    p.add_argument(
        "--startup-timeout", type=float, default=180.0, help="seconds for the stack to come up (default 180)"
    )
    p.add_argument("--particles", type=int, default=None, help="MPPI particles of control (default: the service's)")
    p.add_argument("--checkpoint", default=None, help="model checkpoint for inference (default: the shipped model)")
    p.add_argument("--workdir", default=None, help="keep the services' logs here (default: a temporary directory)")
    p.add_argument("--json", dest="json_out", default=None, metavar="OUT", help="write the result JSON here")
    return p


def directive_rounds(
    stack: LocalStack, cl: Client, watcher: Watcher, a: argparse.Namespace, wcfg: WorldConfig, rows: list[dict]
) -> None:
    fit = arm_fit(a.world, world=wcfg)  # the goal where the Panda's hand fits beside the object (franka/fit.py)
    if fit is not None:
        goals: dict[int, tuple[float, float] | None] = {}
        for s in acceptance.choose_scenes(8 * a.scenes, a.seed, a.goal_type, a.object, wcfg):
            scene = generate_scene(s, wcfg)
            g = acceptance.true_goal(scene, a.goal_type, a.object)
            fitted = fit.goal(scene, g, a.object) if g is not None else None
            if fitted is not None:
                goals[s] = fitted
                if len(goals) == a.scenes:
                    break
        seeds = sorted(goals)
        print(f"  scenes whose goal the arm fits at, goals moved out to where it does: {goals}", flush=True)
    else:
        seeds = acceptance.choose_scenes(a.scenes, a.seed, a.goal_type, a.object, wcfg)
        goals = {s: acceptance.true_goal(generate_scene(s, wcfg), a.goal_type, a.object) for s in seeds}
    print(f"directive {a.text!r}: scenes {seeds} ({a.goal_type} {a.object}), within {a.radius * 100:g} cm", flush=True)
    for rnd in acceptance.assign_rounds(seeds, a.envs):
        placements = [(e, seeds[j]) for e, j in rnd]
        envs = [e for e, _ in placements]
        after = place(stack, cl, watcher, placements, 60.0)
        res = cl.say(a.text, envs=envs, timeout=a.say_timeout)
        said = res.said

        def all_held(
            placements: list[tuple[int, int]] = placements, said: float = said, after: dict[int, float] = after
        ) -> bool:
            if a.hold <= 0:
                return False
            return all(
                acceptance.held_within(*watcher.track(e, s, after[e], said)[:2], goals[s], a.radius, a.hold)
                for e, s in placements
            )

        predicted = {e: predicted_goal(cl, e) for e in envs}
        watched = watch(stack, a.seconds, all_held) if any(x.ok for x in res.acks) else 0.0
        for e, s in placements:
            t, xy, ticks = watcher.track(e, s, after[e], said)
            p = predicted[e]
            row = {
                "scene_seed": s,
                "env": e,
                "goal": [round(v, 4) for v in goals[s]],
                "ack": ack_of(res, e),
                "predicted_goal": p,
                "predicted_goal_error": None if p is None else round(float(np.hypot(*np.subtract(p, goals[s]))), 4),
                "round_s": round(watched, 1),
                **acceptance.summarise_directive(t, xy, goals[s], a.radius, ticks),
            }
            row["track"] = acceptance.compact_track(t[t >= row_start(t)], xy[t >= row_start(t)])
            if not row["ack"]["ok"]:  # not applied: whatever the hand did, the text did not do it
                row["success"] = False
            rows.append(row)
            print(directive_line(row, a.radius), flush=True)


def directive_line(r: dict, radius: float) -> str:
    ack = r["ack"]
    head = f"  scene {r['scene_seed']:>4} env {r['env']}: "
    if not ack["ok"]:
        return head + f"say FAILED: {ack['error']}"
    if r["samples"] == 0:
        return head + "no states seen"
    tt = (
        f"within {radius * 100:g} cm after {r['time_to_radius_s']:.1f} s"
        if r["success"]
        else f"never within {radius * 100:g} cm"
    )
    pe = "" if r.get("predicted_goal_error") is None else f", predicted goal off by {r['predicted_goal_error']:.3f} m"
    return (
        head + f"{ack['kind']} ({ack['applied_ms'] or 0:.0f} ms{pe}), start {r['start_distance']:.3f} m, "
        f"closest {r['closest_distance']:.3f} m, final {r['final_distance']:.3f} m, {tt} -- "
        f"{'ok' if r['success'] else 'MISS'}"
    )


def stay_away_rounds(
    stack: LocalStack, cl: Client, watcher: Watcher, a: argparse.Namespace, wcfg: WorldConfig, rows: list[dict]
) -> None:
    tasks = acceptance.choose_stay_away_scenes(
        a.stay_away_scenes, a.seed, a.stay_away_object, a.max_clearance, wcfg, min_goal_clearance=a.min_goal_clearance
    )
    print(
        f"stay-away {a.stay_away_text!r}: scenes {[t.scene_seed for t in tasks]}, "
        f"task goals whose straight route passes within {a.max_clearance * 100:g} cm of the {a.stay_away_object}",
        flush=True,
    )
    jobs = [(t, variant) for t in tasks for variant in ("without", "with")]
    runs: dict[tuple[int, str], dict] = {}
    for rnd in acceptance.assign_rounds([t.scene_seed for t, _ in jobs], a.envs):
        placements = [(e, jobs[j][0].scene_seed) for e, j in rnd]
        by_env = {e: jobs[j] for e, j in rnd}
        after = place(stack, cl, watcher, placements, 60.0)
        with_envs = [e for e, (_, v) in by_env.items() if v == "with"]
        res = cl.say(a.stay_away_text, envs=with_envs, timeout=a.say_timeout) if with_envs else None
        t0 = time.time()
        for e, (t, _) in by_env.items():
            cl.set_goal(e, t.goal)

        def all_reached(by_env: dict = by_env, t0: float = t0) -> bool:
            for e, (t, _) in by_env.items():
                _, xy, _ = watcher.track(e, t.scene_seed, t0, t0)
                if not len(xy) or float(np.hypot(*(xy[-1] - np.asarray(t.goal)))) >= a.radius:
                    return False
            return True

        watched = watch(stack, a.seconds, all_reached)
        for e, (t, variant) in by_env.items():
            tt, xy, _ = watcher.track(e, t.scene_seed, after[e], t0)
            run = {
                "env": e,
                "round_s": round(watched, 1),
                **acceptance.summarise_stay_away(tt, xy, generate_scene(t.scene_seed, wcfg), t.avoid, t.goal, a.radius),
            }
            run["track"] = acceptance.compact_track(tt[tt >= row_start(tt)], xy[tt >= row_start(tt)])
            if variant == "with" and res is not None:
                run["ack"] = ack_of(res, e)
            runs[(t.scene_seed, variant)] = run
    for t in tasks:
        wo, wi = runs[(t.scene_seed, "without")], runs[(t.scene_seed, "with")]
        row = {
            **t.as_dict(),
            "without": wo,
            "with": wi,
            "comparison": acceptance.compare_stay_away(wo, wi, reach_m=STAY_AWAY_REACH_M),
        }
        if not wi.get("ack", {}).get("ok", False):  # the constraint was not applied: nothing to compare
            row["comparison"]["increased"] = False
        rows.append(row)
        print(stay_away_line(row), flush=True)


def stay_away_line(r: dict) -> str:
    wo, wi, c = r["without"], r["with"], r["comparison"]
    ack = wi.get("ack", {})
    if not ack.get("ok", False):
        return f"  scene {r['scene_seed']:>4}: say FAILED: {ack.get('error')}"

    def fmt(x: float | None) -> str:
        return "n/a" if x is None else f"{x * 100:.1f} cm"

    return (
        f"  scene {r['scene_seed']:>4} (goal {r['goal_type']} {r['goal_object']}, "
        f"straight route {fmt(r['straight_clearance'])}): "
        f"{ack.get('kind')}; closest to the {r['avoid']} {fmt(wo['route_closest'])} -> {fmt(wi['route_closest'])} "
        f"({'+' if (c['increase'] or 0) >= 0 else ''}{fmt(c['increase'])}), reached {'yes' if wo['reached'] else 'no'}/"
        f"{'yes' if wi['reached'] else 'no'} -- "
        + (
            ("increased" if c["increased"] else "NOT increased")
            if c.get("measurable", True)
            else f"not counted: farther than {STAY_AWAY_REACH_M * 100:g} cm off without it, nothing to move"
        )
    )


def print_summary(s: dict, a: argparse.Namespace) -> None:
    print(
        f"directive: {s['successes']} of {s['scenes']} scenes within {a.radius * 100:g} cm of the true goal "
        f"(need {s['min_success']}): {'PASS' if s['directive_passed'] else 'FAIL'}",
        flush=True,
    )
    if s["stay_away_scenes"]:
        med = s["median_stay_away_increase"]
        print(
            f"stay-away: clearance increased in {s['stay_away_increased']} of {s['stay_away_measurable']} scenes "
            f"whose route passes within {STAY_AWAY_REACH_M * 100:g} cm of the object without it "
            f"(median {'n/a' if med is None else f'{med * 100:+.1f} cm'}; goal reached in both runs in "
            f"{s['stay_away_reached_both']}; {s['stay_away_scenes'] - s['stay_away_measurable']} of "
            f"{s['stay_away_scenes']} kept farther off, not counted; need {s['stay_away_needed']}): "
            f"{'PASS' if s['stay_away_passed'] else 'FAIL'}",
            flush=True,
        )


def check_args(a: argparse.Namespace) -> str | None:
    if a.envs < 1:
        return "--envs must be >= 1"
    if a.scenes < 1 or a.stay_away_scenes < 0 or a.seed < 0:
        return "--scenes must be >= 1, --stay-away-scenes and --seed >= 0"
    if a.radius <= 0 or a.seconds <= 0 or a.say_timeout <= 0:
        return "--radius, --seconds and --say-timeout must be positive"
    if not 0 <= a.min_increased_share <= 1:
        return "--min-increased-share must be in [0, 1]"
    if a.object.lower() in ("", "none"):  # directional goals (go_up ...) name no object
        a.object = None
    for flag, obj in (("--object", a.object), ("--stay-away-object", a.stay_away_object)):
        if obj is not None and obj not in OBJECT_KEYS:
            return f"{flag} {obj!r} is not one of {', '.join(OBJECT_KEYS)}"
    return None


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    bad = check_args(a)
    if bad:
        print(f"langcost stack-eval: {bad}", file=sys.stderr)
        return 2
    wcfg = WorldConfig()
    workdir, tmp = workdir_or_temp(a.workdir, "lc-stack-eval-")
    env = {}
    if a.checkpoint:
        env["LC_INFERENCE_CHECKPOINT"] = a.checkpoint
    if a.particles:
        env["LC_PLANNER_PARTICLES"] = str(a.particles)
    config = {k: v for k, v in vars(a).items() if k != "json_out"}
    out: dict[str, Any] = {
        "config": config,
        "machine": {"python": platform.python_version(), "cpu": platform.processor() or platform.machine()},
        "directive": {"text": a.text, "type": a.goal_type, "object": a.object, "rows": []},
        "stay_away": {"text": a.stay_away_text, "object": a.stay_away_object, "rows": []},
        "error": None,
    }
    if a.min_success > a.scenes:
        print(
            f"stack-eval: note: --min-success {a.min_success} > --scenes {a.scenes}, so this run cannot pass "
            f"(give --min-success to gate a smaller run)",
            flush=True,
        )
    t_start = time.monotonic()
    rc = 0
    watcher = None
    try:
        with LocalStack(workdir, envs=a.envs, world=a.world, env=env) as stack:
            print(f"stack-eval: starting a {a.world} stack with {a.envs} envs (logs in {workdir}) ...", flush=True)
            stack.up(timeout=a.startup_timeout)
            cl = Client(stack.session())
            cl.wait_observed(a.envs, 120.0)
            out["startup_s"] = round(time.monotonic() - t_start, 1)
            print(f"stack-eval: stack up and observing in {out['startup_s']:.0f} s", flush=True)
            watcher = Watcher(stack.session())
            try:
                directive_rounds(stack, cl, watcher, a, wcfg, out["directive"]["rows"])
                if a.stay_away_scenes:
                    stay_away_rounds(stack, cl, watcher, a, wcfg, out["stay_away"]["rows"])
            finally:
                watcher.close()
    except (RuntimeError, TimeoutError, StackError, QueryFailed, ConnectionError) as e:
        out["error"] = str(e)
        print(f"langcost stack-eval: the stack failed: {e}", file=sys.stderr)
        rc = 3
    except ValueError as e:  # no scenes with that goal, a scene that cannot go on an env
        out["error"] = str(e)
        print(f"langcost stack-eval: {e}", file=sys.stderr)
        rc = 2
    except KeyboardInterrupt:
        out["error"] = "interrupted"
        rc = 130
    finally:
        if tmp is not None:
            tmp.cleanup()
    out["seconds"] = round(time.monotonic() - t_start, 1)
    s = out["summary"] = acceptance.summarise_run(
        out["directive"]["rows"], out["stay_away"]["rows"], a.min_success, a.min_increased_share
    )
    s["min_increased"], s["min_increased_share"] = a.min_increased, a.min_increased_share
    if rc == 0:
        print_summary(s, a)
        if not s["passed"] or s["stay_away_increased"] < a.min_increased:
            rc = 1
    print(f"stack-eval: {out['seconds']:.0f} s", flush=True)
    if a.json_out:
        Path(a.json_out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json_out).write_text(json.dumps(out, indent=2) + "\n")
        print(f"wrote {a.json_out}", flush=True)
    return rc


if __name__ == "__main__":
    sys.exit(main())
