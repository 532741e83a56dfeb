"""The pybullet Franka world: camera geometry, kinematics, tracking, perception and a closed loop."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest
import torch

from langcost.config import FrankaConfig, PlannerConfig, WorldConfig
from langcost.franka.assets import SceneBuilder, clutter_positions, object_poses
from langcost.franka.camera import TopDownCamera
from langcost.franka.env import FrankaWorld
from langcost.franka.kinematics import DOWN, PANDA_URDF, PandaKinematics
from langcost.planner.controller import BatchedController
from langcost.world.objects import OBJECTS
from langcost.world.render import PixelMap, collision_mask, mask_from_height
from langcost.world.scene import generate_scene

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
def test_tracks_a_planned_circle_within_1cm(world: FrankaWorld) -> None:
    """A circle at 80 % of v_max, given as per-dt references: the measured hand stays within 1 cm of it."""
    centre, radius = np.array([0.25, 0.25]), 0.1
    speed = 0.8 * WCFG.v_max
    steps = int(np.ceil(2 * np.pi * radius / (speed * WCFG.dt)))
    angles = np.linspace(0, 2 * np.pi, steps + 1)
    path = centre + radius * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    world.set_positions(np.tile(path[0], (world.n, 1)))
    errors = []
    for point in path[1:]:
        blocked = world.track(np.tile(point, (world.n, 1)))
        assert not blocked.any()
        errors.append(np.linalg.norm(world.states[:, 0:2] - point, axis=1).max())
    assert max(errors) < 0.01, f"max tracking error {max(errors) * 1000:.1f} mm"
    assert np.linalg.norm(world.states[:, 2:4], axis=1).max() > 0.5 * speed  # it really moved


def test_step_follows_its_own_reference(world: FrankaWorld) -> None:
    """Acceleration control: after every step the hand is within 1 cm of the integrated reference."""
    world.set_positions(np.array([[0.1, 0.1], [0.1, 0.4]]))
    start = world.states[:, 0:2].copy()
    accel = np.array([[WCFG.a_max, WCFG.a_max], [WCFG.a_max, -WCFG.a_max]])
    for _ in range(30):
        blocked = world.step(accel)
        assert not blocked.any()
        assert np.linalg.norm(world.states[:, 0:2] - world.targets, axis=1).max() < 0.01
    moved = np.linalg.norm(world.states[:, 0:2] - start, axis=1)
    assert (moved > 0.15).all(), moved
    assert (np.linalg.norm(world.states[:, 2:4], axis=1) <= WCFG.v_max * 1.05).all()


def test_joint_limits_never_exceeded(world: FrankaWorld) -> None:
    """Drive the hands into every corner (two beyond the arm's reach): joints stay inside the URDF limits."""
    kin = world.kin
    corners = np.array([[0.0, 0.0], [WCFG.size_m, 0.0], [WCFG.size_m, WCFG.size_m], [0.0, WCFG.size_m]])
    world.set_positions(np.full((world.n, 2), WCFG.size_m / 2))
    worst_margin = np.inf
    for corner in corners:
        for _ in range(45):
            err = corner - world.states[:, 0:2]
            world.step(3.0 * err - 2.0 * world.states[:, 2:4])
            for env in range(world.n):
                q = world.joint_positions(env)
                assert kin.within_limits(q), f"measured joints {q} outside the URDF limits"
                assert np.all(world.q_ref[env] >= kin.q_min) and np.all(world.q_ref[env] <= kin.q_max)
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
    """The 2-D planner on camera-derived collision maps brings both hands within 2 cm of a free goal."""
    starts, goals = [], []
    for scene in world.scenes:
        start = np.array(scene.starts[0])
        cands = scene.edge_goals()
        d = [np.hypot(g.x - start[0], g.y - start[1]) for g in cands]
        g = cands[int(np.argmin(d))]
        starts.append(start)
        goals.append((g.x, g.y))
    world.set_positions(np.array(starts))
    goals_np = np.array(goals)
    assert (np.linalg.norm(goals_np - world.states[:, 0:2], axis=1) > 0.05).all()
    maps = np.stack([mask_from_height(world.frame(i).height) for i in range(world.n)])
    ctl = BatchedController(maps, PlannerConfig(), WCFG)
    for i, goal in enumerate(goals):
        ctl.set_goal(i, goal)
    reached = np.zeros(world.n, bool)
    for _ in range(150):
        world.step(ctl.step(world.states).actions)
        reached |= np.linalg.norm(world.states[:, 0:2] - goals_np, axis=1) < 0.02
        if reached.all():
            break
    assert reached.all(), f"distances {np.linalg.norm(world.states[:, 0:2] - goals_np, axis=1)}"


def test_perception_recognises_the_objects_in_the_camera_frame(world: FrankaWorld) -> None:
    """The same catalogue match that grounds 2-D corrections names the Panda world's objects from its RGB-D frame."""
    from langcost.perception.objects import objects_in_view

    for env, scene in enumerate(world.scenes):
        frame = world.frame(env)
        assert objects_in_view(frame.rgb, frame.height, frame.pixel_map.size_m) == tuple(
            sorted(o.key for o in scene.objects)
        )
