"""The pybullet Franka world: camera geometry, kinematics, tracking, perception and a closed loop."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest
import torch

from langcost.checks.acceptance import true_goal
from langcost.config import FrankaConfig, PlannerConfig, WorldConfig
from langcost.franka.assets import ObjectPose, SceneBuilder, clutter_positions, object_poses
from langcost.franka.camera import TopDownCamera
from langcost.franka.env import FrankaWorld
from langcost.franka.kinematics import DOWN, PANDA_URDF, PandaKinematics
from langcost.planner.controller import BatchedController
from langcost.world.objects import OBJECTS
from langcost.world.render import PixelMap, collision_mask, mask_from_height
from langcost.world.scene import Scene, generate_scene

torch.set_num_threads(1)
pytestmark = pytest.mark.franka

WCFG = WorldConfig()
FCFG = FrankaConfig()


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a > 0.5, b > 0.5
    return float((a & b).sum() / max((a | b).sum(), 1))


@pytest.fixture(scope="module")
def world() -> FrankaWorld:
    w = FrankaWorld([generate_scene(0, WCFG), generate_scene(1, WCFG)], WCFG, FCFG)
    yield w
    w.close()


@pytest.fixture(scope="module")
def free_world() -> FrankaWorld:
    """Two bare tables: tracking and joint limits measured where no object can refuse a step."""
    w = FrankaWorld([Scene(seed=k, objects=[], starts=[], config=WCFG) for k in (0, 1)], WCFG, FCFG)
    yield w
    w.close()


@pytest.fixture(scope="module")
def kin() -> PandaKinematics:
    return PandaKinematics(FCFG)


# ---- camera geometry ------------------------------------------------------
def test_pixel_world_mapping_within_one_pixel() -> None:
    """Small markers at known 3-D points land where PixelMap says, at every height (orthographic)."""
    client = p.connect(p.DIRECT)
    try:
        builder = SceneBuilder(client, FCFG, WCFG.size_m)
        builder.table()
        cam = TopDownCamera(WCFG, FCFG)
        rng = np.random.default_rng(3)
        half = 1.5 * WCFG.pixel_m  # 3 px wide markers
        markers = []
        for _ in range(12):
            x, y = rng.uniform(2 * half, WCFG.size_m - 2 * half, size=2)
            top = float(rng.uniform(0.01, 0.35))
            vis = p.createVisualShape(
                p.GEOM_BOX, halfExtents=[half, half, top / 2], rgbaColor=[0, 0, 1, 1], physicsClientId=client
            )
            pos = builder.table_pos(x, y, top / 2)
            markers.append((p.createMultiBody(0, -1, vis, basePosition=pos, physicsClientId=client), x, y, top))
        _, height, seg = cam.capture_raw(client)
        pm = PixelMap(WCFG.size_m, WCFG.image_px)
        errors, height_errors = [], []
        for body, x, y, top in markers:
            rows, cols = np.nonzero(seg == body)
            assert len(rows) > 0, f"marker at ({x:.3f}, {y:.3f}) not seen"
            centroid = np.array([cols.mean() + 0.5, rows.mean() + 0.5])
            errors.append(np.linalg.norm(centroid - pm.to_pixel(np.array([x, y]))))
            height_errors.append(abs(float(np.median(height[rows, cols])) - top))
        assert max(errors) <= 1.0, f"pixel errors {np.round(errors, 2)}"
        assert max(height_errors) < 2e-3, f"height errors {np.round(height_errors, 4)}"
        # and the way back: the table top is at height zero away from the markers
        assert abs(float(np.median(height[seg != markers[0][0]]))) < 1e-3
    finally:
        p.disconnect(client)


# ---- kinematics -----------------------------------------------------------
def test_pinocchio_fk_matches_pybullet(kin: PandaKinematics) -> None:
    client = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(PANDA_URDF, useFixedBase=True, physicsClientId=client)
        names = {
            p.getJointInfo(robot, j, physicsClientId=client)[12].decode(): j
            for j in range(p.getNumJoints(robot, physicsClientId=client))
        }
        link = names[kin.frame]
        rng = np.random.default_rng(0)
        for _ in range(6):
            q = rng.uniform(kin.lower, kin.upper)
            for j, qj in enumerate(q):
                p.resetJointState(robot, j, float(qj), physicsClientId=client)
            state = p.getLinkState(robot, link, computeForwardKinematics=True, physicsClientId=client)
            pos_pb = np.array(state[4])
            rot_pb = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
            pos, rot = kin.fk(q)
            assert np.linalg.norm(pos - pos_pb) < 1e-3
            assert np.abs(rot - rot_pb).max() < 1e-3
    finally:
        p.disconnect(client)


def test_ik_reaches_targets_and_keeps_limits(kin: PandaKinematics) -> None:
    """Reachable targets are hit to the tolerance; unreachable ones leave the joints clamped inside the limits."""
    ox, oy = FCFG.table_origin
    z = FCFG.table_height_m + FCFG.hand_height_m
    for x, y in [(0.1, 0.1), (0.25, 0.25), (0.4, 0.45), (0.05, 0.48)]:
        res = kin.solve(kin.home, np.array([ox + x, oy + y, z]), DOWN, iterations=FCFG.ik_reset_iterations)
        assert res.converged and res.pos_error_m < FCFG.ik_tolerance_m
        pos, rot = kin.fk(res.q)
        assert np.linalg.norm(pos - [ox + x, oy + y, z]) < FCFG.ik_tolerance_m
        assert np.abs(rot - DOWN).max() < 1e-2
    pressed = 0
    # beyond reach, under the table, overhead, and two that fold the elbow against its limit
    for target in ([1.5, 0.0, 0.3], [0.05, 0.0, -0.2], [0.0, 0.0, 1.5], [0.1, 0.0, z], [0.0, 0.0, 0.0]):
        res = kin.solve(kin.home, np.array(target), DOWN, iterations=FCFG.ik_reset_iterations)
        assert not res.converged
        assert np.all(res.q >= kin.q_min - 1e-12) and np.all(res.q <= kin.q_max + 1e-12)
        pressed += int(np.min(np.minimum(res.q - kin.q_min, kin.q_max - res.q)) < 1e-2)
    assert pressed >= 1, "no target pushed a joint to its limit: the clamp went untested"


# ---- tracking and limits in the simulator -----------------------------------
def test_tracks_a_planned_circle_within_1cm(free_world: FrankaWorld) -> None:
    """A circle at 80 % of v_max, given as per-dt references: the measured hand stays within 1 cm of it."""
    centre, radius = np.array([0.25, 0.25]), 0.1
    speed = 0.8 * WCFG.v_max
    steps = int(np.ceil(2 * np.pi * radius / (speed * WCFG.dt)))
    angles = np.linspace(0, 2 * np.pi, steps + 1)
    path = centre + radius * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    free_world.set_positions(np.tile(path[0], (free_world.n, 1)))
    errors = []
    for point in path[1:]:
        blocked = free_world.track(np.tile(point, (free_world.n, 1)))
        assert not blocked.any()
        errors.append(np.linalg.norm(free_world.states[:, 0:2] - point, axis=1).max())
    assert max(errors) < 0.01, f"max tracking error {max(errors) * 1000:.1f} mm"
    assert np.linalg.norm(free_world.states[:, 2:4], axis=1).max() > 0.5 * speed  # it really moved


def test_step_follows_its_own_reference(free_world: FrankaWorld) -> None:
    """Acceleration control: after every step the hand is within 1 cm of the integrated reference."""
    free_world.set_positions(np.array([[0.1, 0.1], [0.1, 0.4]]))
    start = free_world.states[:, 0:2].copy()
    accel = np.array([[WCFG.a_max, WCFG.a_max], [WCFG.a_max, -WCFG.a_max]])
    for _ in range(30):
        blocked = free_world.step(accel)
        assert not blocked.any()
        assert np.linalg.norm(free_world.states[:, 0:2] - free_world.targets, axis=1).max() < 0.01
    moved = np.linalg.norm(free_world.states[:, 0:2] - start, axis=1)
    assert (moved > 0.15).all(), moved
    assert (np.linalg.norm(free_world.states[:, 2:4], axis=1) <= WCFG.v_max * 1.05).all()


def test_joint_limits_never_exceeded(free_world: FrankaWorld) -> None:
    """Drive the hands into every corner (two beyond the arm's reach): joints stay inside the URDF limits."""
    kin = free_world.kin
    corners = np.array([[0.0, 0.0], [WCFG.size_m, 0.0], [WCFG.size_m, WCFG.size_m], [0.0, WCFG.size_m]])
    free_world.set_positions(np.full((free_world.n, 2), WCFG.size_m / 2))
    worst_margin = np.inf
    for corner in corners:
        for _ in range(45):
            err = corner - free_world.states[:, 0:2]
            free_world.step(3.0 * err - 2.0 * free_world.states[:, 2:4])
            for env in range(free_world.n):
                q = free_world.joint_positions(env)
                assert kin.within_limits(q), f"measured joints {q} outside the URDF limits"
                assert np.all(free_world.q_ref[env] >= kin.q_min) and np.all(free_world.q_ref[env] <= kin.q_max)
                worst_margin = min(worst_margin, float(np.min(np.minimum(q - kin.lower, kin.upper - q))))
    assert worst_margin < 0.6  # the run did press some joint towards a limit


# ---- perception -------------------------------------------------------------
def test_height_image_shows_the_objects(world: FrankaWorld) -> None:
    """Heights above 2 cm cover each object's footprint (IoU > 0.7), with the hand right over one of them."""
    for env, scene in enumerate(world.scenes):
        obj = scene.objects[0]
        world.set_positions(np.array([[obj.x, obj.y]]), np.array([env]))
        frame = world.frame(env)
        assert frame.rgb.shape == (WCFG.image_px, WCFG.image_px, 3) and frame.rgb.dtype == np.uint8
        assert frame.pixel_map == PixelMap(WCFG.size_m, WCFG.image_px)
        mask = mask_from_height(frame.height)
        truth = collision_mask(scene)
        assert _iou(mask, truth) > 0.7
        pm = frame.pixel_map
        cols, rows = np.meshgrid(np.arange(pm.px) + 0.5, np.arange(pm.px) + 0.5)
        xy = pm.to_world(np.stack([cols, rows], axis=-1))
        for o in scene.objects:
            own = o.contains(xy[..., 0], xy[..., 1]).astype(np.float32)
            assert _iou(mask * own, own) > 0.7, o.key
            assert abs(float(frame.height[own > 0].max()) - OBJECTS[o.key].height_m) < 5e-3
        # the arm is really there and really left out of the planning image
        rgb_arm, _, seg = world.camera.capture_raw(world.clients[env])
        assert (seg == world.bodies[env].robot).sum() > 50
        rgb_hidden, _, seg_hidden = world.camera.capture_raw(world.clients[env], hide=[world.bodies[env].robot])
        assert (seg_hidden == world.bodies[env].robot).sum() == 0
        assert np.array_equal(frame.rgb, rgb_hidden) and not np.array_equal(frame.rgb, rgb_arm)
        hand_px = world.hand_pixel(env)
        assert np.linalg.norm(hand_px - pm.to_pixel(np.array([obj.x, obj.y]))) < 1.0


def test_unseen_poses_and_clutter_are_seeded_and_clear() -> None:
    cfg = FrankaConfig(unseen_poses=True, clutter=True)
    scene = generate_scene(5, WCFG)
    poses = object_poses(scene, cfg)
    assert poses == object_poses(scene, cfg)
    assert all(abs(((pz.yaw_deg + 45) % 90) - 45) >= cfg.unseen_yaw_min_deg - 1e-9 for pz in poses)
    assert [pz.yaw_deg for pz in object_poses(scene, FCFG)] == [o.yaw_deg for o in scene.objects]
    items = clutter_positions(scene, cfg, poses)
    assert items == clutter_positions(scene, cfg, poses) and len(items) == cfg.clutter_count
    ring = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    from langcost.franka.assets import CLUTTER_ITEMS

    for item_i, x, y in items:
        r = CLUTTER_ITEMS[item_i].radius_m
        disc = np.array([x, y]) + r * np.stack([np.cos(ring), np.sin(ring)], axis=-1)
        assert not any(pz.contains(disc).any() or pz.contains(np.array([x, y])) for pz in poses)
    # the rendered height image sees the turned objects where their poses say
    w = FrankaWorld([scene], WCFG, FrankaConfig(unseen_poses=True))
    try:
        mask = mask_from_height(w.frame(0).height)
        pm = PixelMap(WCFG.size_m, WCFG.image_px)
        cols, rows = np.meshgrid(np.arange(pm.px) + 0.5, np.arange(pm.px) + 0.5)
        xy = pm.to_world(np.stack([cols, rows], axis=-1))
        truth = np.zeros_like(mask, dtype=bool)
        for pz in w.bodies[0].poses:
            truth |= pz.contains(xy)
        assert _iou(mask, truth) > 0.7
        # set_scene swaps the objects in place
        other = generate_scene(6, WCFG)
        w.set_scene(0, other)
        assert w.scenes[0] is other
        truth = np.zeros_like(truth)
        for pz in w.bodies[0].poses:
            truth |= pz.contains(xy)
        assert [pz.key for pz in w.bodies[0].poses] == [o.key for o in other.objects]
        assert _iou(mask_from_height(w.frame(0).height), truth) > 0.7
    finally:
        w.close()


# ---- closed loop ------------------------------------------------------------
def test_closed_loop_reaches_a_free_goal(world: FrankaWorld) -> None:
    """The 2-D planner on the camera-derived arm maps brings both hands within 2 cm of a goal the arm fits at."""
    from langcost.franka.fit import ArmFit

    fit = ArmFit(FCFG, WCFG)
    starts, goals = [], []
    for scene in world.scenes:
        start = next(s for s in scene.starts if fit.fits(scene, s))
        cands = [fit.goal(scene, (g.x, g.y), g.object) for g in scene.edge_goals()]
        cands = [g for g in cands if g is not None and np.hypot(g[0] - start[0], g[1] - start[1]) > 0.05]
        g = min(cands, key=lambda g: np.hypot(g[0] - start[0], g[1] - start[1]))
        starts.append(start)
        goals.append(g)
    world.set_positions(np.array(starts))
    goals_np = np.array(goals)
    maps = np.stack([world.collision(i) for i in range(world.n)])
    ctl = BatchedController(maps, PlannerConfig(), WCFG)
    for i, goal in enumerate(goals):
        ctl.set_goal(i, goal)
    reached = np.zeros(world.n, bool)
    for _ in range(200):
        world.step(ctl.step(world.states).actions)
        reached |= np.linalg.norm(world.states[:, 0:2] - goals_np, axis=1) < 0.02
        if reached.all():
            break
    assert reached.all(), f"distances {np.linalg.norm(world.states[:, 0:2] - goals_np, axis=1)}"
    assert not world.entered.any()


# ---- solid objects ----------------------------------------------------------
def _tallest(scene):
    return max(scene.objects, key=lambda o: OBJECTS[o.key].height_m)


def test_the_arm_cannot_pass_through_an_object_and_the_object_stays() -> None:
    scene = generate_scene(0, WCFG)
    w = FrankaWorld([scene], WCFG, FCFG)
    try:
        obj = _tallest(scene)
        hx, _ = obj.half_extents
        before = [p.getBasePositionAndOrientation(b, physicsClientId=w.clients[0]) for b in w.bodies[0].objects]
        w.set_positions(np.array([[max(0.02, obj.x - hx - 0.12), obj.y]]))
        assert w.object_gap(0) == np.inf  # the start touches nothing
        blocked = [bool(w.step(np.array([[1.0, 0.0]]))[0]) for _ in range(80)]  # drive straight at it
        assert w.contacts[0] > 0 and any(blocked) and not w.entered[0]
        assert w.states[0, 0] < obj.x - hx - 0.01  # held short of the object by the fingers' and hand's width
        assert w.object_gap(0, 1.0) >= 0.0  # no link inside it
        after = [p.getBasePositionAndOrientation(b, physicsClientId=w.clients[0]) for b in w.bodies[0].objects]
        assert after == before
    finally:
        w.close()


def test_the_arm_footprint_is_measured_by_height() -> None:
    from langcost.franka.env import measure_footprint

    fp = measure_footprint(FCFG, WCFG)
    assert fp.half_extent(OBJECTS["spam"].height_m) == (0.0, 0.0)  # an 8 cm can passes under the fingers
    fx, fy = fp.half_extent(0.13)  # the fingers only
    bx, by = fp.half_extent(OBJECTS["bleach"].height_m)  # fingers, hand and wrist
    assert 0.005 < fx < 0.03 and 0.03 < fy < 0.07
    assert bx > fx and by > fy and by > 0.08  # the hand is wide across its fingers' axis
    scene = generate_scene(0, WCFG)
    w = FrankaWorld([scene], WCFG, FCFG)
    try:
        mask = w.collision(0)
        truth = collision_mask(scene)
        tall = [o for o in scene.objects if OBJECTS[o.key].height_m > 0.15]
        assert mask.sum() > truth.sum()  # grown by the arm round the tall objects
        pm = PixelMap(WCFG.size_m, mask.shape[0])
        for o in tall:
            c, r = pm.to_pixel(np.array([[o.x, o.y]]))[0]
            assert mask[int(r), int(c)] == 1
    finally:
        w.close()


@pytest.mark.parametrize("key", ["mustard", "cheezit"])
def test_an_object_is_solid_exactly_where_the_camera_sees_it(key: str) -> None:
    """The collision shape is the visual's primitives: 5 mm inside the corner of its footprint's box a probe is in
    the box (the Cheez-It) but clear of the stadium (the mustard), and the camera sees object or table there to
    match; inside the outline it is in both."""
    client = p.connect(p.DIRECT)
    try:
        builder = SceneBuilder(client, FCFG, WCFG.size_m)
        builder.table()
        spec = OBJECTS[key]
        x0, y0 = WCFG.size_m / 2, WCFG.size_m / 2
        body = builder.object_body(ObjectPose(key, x0, y0, 0.0))
        probe_r = 0.001
        sphere = p.createCollisionShape(p.GEOM_SPHERE, radius=probe_r, physicsClientId=client)

        def gap(dx: float, dy: float) -> float:
            probe = p.createMultiBody(
                0, sphere, -1, builder.table_pos(x0 + dx, y0 + dy, spec.height_m / 2), physicsClientId=client
            )
            pts = p.getClosestPoints(probe, body, 0.05, physicsClientId=client)
            p.removeBody(probe, physicsClientId=client)
            return min(float(pt[8]) for pt in pts) if pts else np.inf

        corner = (spec.width_m / 2 - 0.005, spec.depth_m / 2 - 0.005)
        _, height, _ = TopDownCamera(WCFG, FCFG).capture_raw(client)
        col, row = PixelMap(WCFG.size_m, WCFG.image_px).to_pixel(np.array([x0 + corner[0], y0 + corner[1]]))
        seen = float(height[int(row), int(col)]) > 0.02
        assert gap(0.0, 0.0) < 0 and gap(spec.width_m / 4, 0.0) < 0
        assert (gap(*corner) < 0) == (spec.shape == "box") == seen
    finally:
        p.disconnect(client)


def test_goals_move_out_until_the_arm_fits_and_the_radius_stays() -> None:
    from langcost.franka.fit import ArmFit

    fit = ArmFit(FCFG, WCFG)
    scene = generate_scene(0, WCFG)
    obj = _tallest(scene)
    g = next(g for g in scene.edge_goals() if g.object == obj.key)
    assert not fit.fits(scene, (g.x, g.y))  # 4.9 mm off a tall object: the hand does not fit
    moved = fit.goal(scene, (g.x, g.y), obj.key)
    if moved is not None:
        assert fit.fits(scene, moved)
        assert np.hypot(moved[0] - obj.x, moved[1] - obj.y) > np.hypot(g.x - obj.x, g.y - obj.y)


def test_a_start_the_arm_map_calls_free_but_where_the_posed_hand_is_in_an_object_is_not_a_start() -> None:
    """The cross-section map is a pixel coarse: scene 300366's sixth start is free on it, yet the hand posed
    there is inside an object. Every start the fit accepts is clear of every body with the arm really posed."""
    from langcost.franka.fit import ArmFit

    fit = ArmFit(FrankaConfig(), WorldConfig())
    scene = generate_scene(300366)
    start = scene.starts[5]
    mask = fit.blocked(scene)
    col, row = PixelMap(scene.config.size_m, mask.shape[0]).to_pixel(np.array([start]))[0]
    assert mask[int(row), int(col)] == 0  # free on the map
    assert not fit.fits(scene, start)
    w = FrankaWorld([scene])
    try:
        w.set_positions(np.array([start]))
        assert w.entered[0]  # placed there anyway, the world says so at once
        accepted = [s for s in scene.starts if fit.fits(scene, s)]
        assert accepted, "no start of the scene fits"
        for s in accepted:
            w.set_positions(np.array([s]))
            assert w.object_gap(0, 0.01) > 0 and not w.entered[0]
    finally:
        w.close()


def test_perception_recognises_the_objects_in_the_camera_frame(world: FrankaWorld) -> None:
    """The same catalogue match that grounds 2-D corrections names the Panda world's objects from its RGB-D frame."""
    from langcost.perception.objects import objects_in_view

    for env, scene in enumerate(world.scenes):
        frame = world.frame(env)
        assert objects_in_view(frame.rgb, frame.height, frame.pixel_map.size_m) == tuple(
            sorted(o.key for o in scene.objects)
        )


def test_the_simulated_user_names_goals_where_the_arm_fits() -> None:
    from langcost.franka.fit import ArmFit
    from langcost.rollout.corrector import CorrectorConfig, choose_instruction
    from langcost.rollout.routes import Grid

    fit = ArmFit(FCFG, WCFG)
    scene = generate_scene(0, WCFG)
    start = next(s for s in scene.starts if fit.fits(scene, s))
    goal = next(g for g in (fit.fit_goal(scene, g) for g in scene.edge_goals()) if g is not None)
    grid = Grid.from_blocked(fit.blocked(scene), WCFG.size_m)
    choice = choose_instruction(scene, start, (goal.x, goal.y), CorrectorConfig(), grid, fit=fit.fit_goal)
    assert choice is not None and fit.fits(scene, (choice.goal.x, choice.goal.y))


def test_the_oblique_view_shows_the_arm_and_the_predict_strip_carries_it(tmp_path) -> None:
    from langcost.figures import franka_strip_png
    from langcost.model.inference import CostPredictor

    scene = generate_scene(3, WCFG)
    w = FrankaWorld([scene], WCFG, FCFG)
    try:
        from langcost.franka.camera import hidden

        shown = w.view(0)
        with hidden(w.clients[0], [w.bodies[0].robot]):
            with_arm_hidden = w.view(0)
        assert (
            shown.shape == (320, 320, 3)
            and np.abs(shown.astype(int) - with_arm_hidden).sum(-1).astype(bool).mean() > 0.05
        )
    finally:
        w.close()
    path, info = franka_strip_png(
        CostPredictor(), 3, 0, "go to the right of the cheez-it box", tmp_path / "s.png", steps=20
    )
    assert path.stat().st_size > 10_000 and info["kind"] == "goal" and info["steps"] == 20
    # the strip's hand went toward the place named, and was not held at an object the whole way
    goal = np.asarray(true_goal(scene, "right_of", "cheezit", tuple(info["start_xy"])))
    start, final = np.asarray(info["start_xy"]), np.asarray(info["final_xy"])
    assert np.linalg.norm(final - goal) < np.linalg.norm(start - goal) - 0.01, info
    assert info["contacts"] < info["steps"], info


def test_a_scene_that_cannot_be_built_is_an_error_naming_the_object_and_the_world_keeps_its_scene() -> None:
    from langcost.world.scene import PlacedObject

    good = generate_scene(0, WCFG)
    w = FrankaWorld([good], WCFG, FCFG)
    try:
        overlapping = Scene(5, [PlacedObject("bleach", 0.2, 0.2, 0), PlacedObject("spam", 0.22, 0.2, 0)], [], WCFG)
        with pytest.raises(ValueError, match="'bleach' and 'spam' overlap"):
            w.set_scene(0, overlapping)
        off_table = Scene(6, [PlacedObject("cheezit", 0.49, 0.2, 0)], [], WCFG)
        with pytest.raises(ValueError, match="'cheezit'.*leaves the 0.5 m table"):
            w.set_scene(0, off_table)
        far = FrankaConfig(table_origin=(0.6, 0.4))
        with pytest.raises(ValueError, match="beyond the arm's"):
            FrankaWorld([Scene(7, [PlacedObject("spam", 0.45, 0.45, 0)], [], WCFG)], WCFG, far)
        assert w.scenes[0] is good and len(w.bodies[0].objects) == len(good.objects)  # nothing changed
    finally:
        w.close()


def test_the_arm_map_of_a_scene_is_its_own_even_for_scenes_made_and_dropped_in_turn() -> None:
    from langcost.checks.acceptance import true_goal
    from langcost.franka.fit import ArmFit

    fresh = {
        s: ArmFit(FCFG, WCFG).goal(
            generate_scene(s, WCFG), true_goal(generate_scene(s, WCFG), "left_of", "bleach"), "bleach"
        )
        for s in (1, 2, 6, 8, 9)
    }
    shared = ArmFit(FCFG, WCFG)
    for _ in range(2):  # temporary scenes: a cache keyed by object identity would hand one scene another's map
        for s, want in fresh.items():
            scene = generate_scene(s, WCFG)
            assert shared.goal(scene, true_goal(scene, "left_of", "bleach"), "bleach") == want, s


def test_a_goal_the_arm_regions_wall_off_from_the_start_drops_the_task() -> None:
    """Right of the mustard, between its arm region (which runs to the table's far edge) and the cracker box's
    (which runs to the right edge), is a pocket: the hand fits there, but no way leads in from the left."""
    from langcost.franka.fit import ArmFit

    fit = ArmFit(FCFG, WCFG)
    scene = Scene.from_dict(
        {
            "seed": 500029,
            "objects": [
                {"key": "mustard", "x": 0.385, "y": 0.368, "yaw_deg": 270},
                {"key": "cheezit", "x": 0.398, "y": 0.136, "yaw_deg": 180},
            ],
            "starts": [[0.0155, 0.2987], [0.48, 0.40]],
            "size_m": 0.5,
        }
    )
    goal = next(g for g in scene.edge_goals() if g.object == "mustard" and g.type == "right_of")
    moved = fit.goal(scene, (goal.x, goal.y), "mustard")
    left, inside = (0.0155, 0.2987), (0.48, 0.40)  # a start left of the mustard; one in the pocket
    assert moved is not None and fit.fits(scene, moved) and fit.fits(scene, left)
    assert not fit.connected(scene, left, moved)
    assert fit.task_goal(scene, left, (goal.x, goal.y), "mustard") is None
    assert fit.connected(scene, inside, moved)
    assert fit.task_goal(scene, inside, (goal.x, goal.y), "mustard") == moved


def test_a_goal_reached_only_through_a_slit_along_the_table_edge_drops_the_task() -> None:
    """Left of the cracker box the arm's region leaves a sliver two pixels wide along the table's left edge; the
    hand fits in it, and its free cells join the open table, but no way to it is wider than the map's error."""
    import cv2

    from langcost.franka.fit import ArmFit

    fit = ArmFit(FCFG, WCFG)
    scene = generate_scene(1700054)
    start = (0.397254442898899, 0.181903831109747)
    goal = next(g for g in scene.edge_goals() if g.object == "cheezit" and g.type == "left_of")
    moved = fit.goal(scene, (goal.x, goal.y), "cheezit")
    assert moved is not None and moved[0] < 0.01 and fit.fits(scene, moved) and fit.fits(scene, start)
    free = (fit.blocked(scene) < 0.5).astype(np.uint8)
    labels = cv2.connectedComponents(free, connectivity=8)[1]
    assert labels[fit._cell(scene, start)] == labels[fit._cell(scene, moved)]  # the free cells do join
    assert not fit.connected(scene, start, moved)
    assert fit.task_goal(scene, start, (goal.x, goal.y), "cheezit") is None


def test_the_oracle_routes_where_the_arm_can_be_in_the_franka_world() -> None:
    """Ground truth in the arm's world is the way the hand can take: the point robot's shortest path to the
    right of the bleach runs through where the arm cannot be, the arm's goes round it."""
    import cv2

    from langcost.evaluation.speakers import OracleSpeaker
    from langcost.franka.fit import ArmFit
    from langcost.language.templates import load_phrasings

    fit = ArmFit(FCFG, WCFG)
    scene = generate_scene(2, WCFG)
    start = next(tuple(s) for s in scene.starts if fit.fits(scene, tuple(s)))
    goal = fit.fit_goal(scene, next(g for g in scene.edge_goals() if (g.type, g.object) == ("right_of", "bleach")))
    assert goal is not None and fit.connected(scene, start, (goal.x, goal.y))
    ins = load_phrasings().make("right_of", "bleach", np.random.default_rng(0))
    inside = {}
    for kind in ("2d", "franka"):
        speaker = OracleSpeaker(WCFG)
        speaker.use_world(kind)
        mask = speaker(ins, (goal.x, goal.y), scene, start, "c").mask > 0.5
        blocked = cv2.resize(fit.blocked(scene).astype(np.uint8), mask.shape[::-1], interpolation=cv2.INTER_NEAREST)
        inside[kind] = float((mask & (blocked > 0)).sum() / mask.sum())
    assert inside["2d"] > 0.3 and inside["franka"] < 0.05
