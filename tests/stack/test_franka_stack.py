"""The stack over the pybullet Franka world as real processes: camera masks, a directive the hands follow, a constraint.

Two envs show scenes 0 (spam, mustard) and 1 (bleach, spam) of seed 0, so the
directive names the spam, the object both have.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import states_now

from langcost.checks.acceptance import true_goal
from langcost.config import WorldConfig
from langcost.franka.fit import ArmFit
from langcost.stack import protocol
from langcost.stack.clientlib import Client
from langcost.stack.launch import LocalStack
from langcost.stack.session import query
from langcost.world.objects import OBJECTS
from langcost.world.render import collision_mask
from langcost.world.scene import Scene, generate_scene

pytestmark = [pytest.mark.stack, pytest.mark.franka, pytest.mark.timeout(240)]

ENVS = [0, 1]
TEXT = "go to the left of the spam"


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a > 0.5, b > 0.5
    return float((a & b).sum() / max((a | b).sum(), 1))


def test_both_envs_are_live_and_observed_from_the_pybullet_camera(franka_stack: LocalStack) -> None:
    cl = Client(franka_stack.session())
    assert cl.envs() == ENVS
    assert "franka world, 2 envs" in franka_stack.log("sim")
    sts = cl.statuses()
    assert [s.env for s in sts] == ENVS and all(s.observed for s in sts), sts
    for e in ENVS:
        assert cl.scene(e).scene_seed == e
        obs = query(franka_stack.session(), protocol.key("latest", env=e), None, protocol.Observation, 5.0)[0]
        assert obs.scene_seed == e and obs.collision.any()
        # the mask comes from the camera's height channel, grown by the arm's cross-section below each object's top:
        # it matches the fit's arm map of the simulator's bodies and covers every footprint taller than the fingertips
        scene = generate_scene(e)
        arm = ArmFit(world=WorldConfig(image_px=obs.px)).blocked(scene)
        assert _iou(obs.collision, arm) > 0.7, (e, int(obs.collision.sum()), int(arm.sum()))
        tall = [o for o in scene.objects if OBJECTS[o.key].height_m > 0.12]
        for o in tall:
            own = collision_mask(Scene(scene.seed, [o], [], scene.config), obs.px)
            assert (obs.collision * own).sum() >= 0.9 * own.sum(), o.key
        view = np.asarray(cl.scene(e).view)
        assert view.ndim == 3 and view.shape[0] >= 64 and view.std() > 5  # the arm from the side, for snapshots


def test_a_directive_is_acked_as_a_goal_and_the_hands_move_toward_it(franka_stack: LocalStack) -> None:
    cl = Client(franka_stack.session())
    goals = {e: np.asarray(true_goal(generate_scene(e), "left_of", "spam")) for e in ENVS}
    before = states_now(franka_stack)
    res = cl.say(TEXT, timeout=30)
    assert res.ok and [a.env for a in res.acks] == ENVS, [a.as_dict() for a in res.acks]
    assert all(a.kind == "goal" for a in res.acks), [a.as_dict() for a in res.acks]
    for st in cl.statuses():
        info = st.correction(res.id)
        assert info is not None and info.state == "active" and st.mode == "language_goal", st
    # a few seconds of simulated time (the sim may lag real time on a busy machine)
    deadline = time.monotonic() + 30
    after = states_now(franka_stack)
    while time.monotonic() < deadline and min(after[e].tick - before[e].tick for e in ENVS) < 30:
        after = states_now(franka_stack)
    d0 = {e: float(np.linalg.norm(np.asarray(before[e].position) - goals[e])) for e in ENVS}
    d1 = {e: float(np.linalg.norm(np.asarray(after[e].position) - goals[e])) for e in ENVS}
    assert max(d0[e] - d1[e] for e in ENVS) > 0.02, f"no hand got 2 cm closer to its goal: {d0} -> {d1}"


def test_a_constraint_is_acked_as_a_constraint_and_stacks(franka_stack: LocalStack) -> None:
    cl = Client(franka_stack.session())
    res = cl.say("go slower", timeout=30)
    assert res.ok and all(a.kind == "constraint" for a in res.acks), [a.as_dict() for a in res.acks]
    for st in cl.statuses():
        info = st.correction(res.id)
        assert info is not None and info.kind == "constraint" and st.active[-1] == res.id, st
