"""Timings of the Franka world's parts, so its budget can be checked against the control rate."""

from __future__ import annotations

import numpy as np

from langcost.bench.timing import median_ms
from langcost.config import FrankaConfig, WorldConfig
from langcost.franka.env import FrankaWorld
from langcost.franka.kinematics import DOWN
from langcost.world.scene import generate_scene

WARMUP = 2  # untimed calls before each measurement (first renders and solves allocate)


def bench_franka(
    envs: int = 2,
    repeats: int = 20,
    world_cfg: WorldConfig | None = None,
    franka_cfg: FrankaConfig | None = None,
) -> dict:
    """Median timings after warm-up, in milliseconds unless the key says otherwise.

    ``camera_ms`` / ``camera_fps``: one planning frame at ``image_px``;
    ``ik_ms``: one IK solve for a control step's move (from the current
    joints to a target ``v_max * dt`` away, as ``step`` does it);
    ``ik_reset_ms``: one solve from the home posture to the workspace centre
    (what ``set_positions`` does); ``control_step_ms`` / ``control_hz``: one
    ``FrankaWorld.step`` for all ``envs`` environments, contacts checked (the
    hands start where the arm touches nothing); ``contact_check_ms``: that
    check alone for one env; ``arm_map_ms``: one planning frame's height turned
    into the arm's collision map; ``footprint_measure_s``: measuring the arm's
    cross-section (once per configuration).
    """
    import time

    from langcost.franka.env import measure_footprint
    from langcost.franka.fit import ArmFit

    wcfg = world_cfg or WorldConfig()
    fcfg = franka_cfg or FrankaConfig()
    t0 = time.perf_counter()
    measure_footprint.cache_clear()
    footprint = measure_footprint(fcfg, wcfg)
    footprint_s = time.perf_counter() - t0
    scenes = [generate_scene(seed, wcfg) for seed in range(envs)]
    fit = ArmFit(fcfg, wcfg)
    world = FrankaWorld(scenes, wcfg, fcfg)
    try:
        centre = np.full(2, wcfg.size_m / 2)
        world.set_positions(np.tile(centre, (envs, 1)))
        camera_ms = median_ms(lambda: world.frame(0), repeats, warmup=WARMUP)
        height = world.frame(0).height
        arm_map_ms = median_ms(lambda: footprint.blocked(height), repeats, warmup=WARMUP)

        kin = world.kin
        q = world.q_ref[0].copy()
        near = world.to_base(centre + np.array([wcfg.v_max * wcfg.dt, 0.0]))
        ik_ms = median_ms(lambda: kin.solve(q, near, DOWN), repeats, warmup=WARMUP)
        ik_iters = kin.solve(q, near, DOWN).iterations
        far = world.to_base(centre)
        ik_reset_ms = median_ms(
            lambda: kin.solve(kin.home, far, DOWN, iterations=fcfg.ik_reset_iterations), repeats, warmup=WARMUP
        )

        # a slow circle from a start the arm fits at: every step is a real move, checked against the objects
        world.set_positions(np.array([next(st for st in sc.starts if fit.fits(sc, st)) for sc in scenes]))
        contact_ms = median_ms(lambda: world.object_gap(0), repeats, warmup=WARMUP)
        k = [0]

        def control() -> None:
            angle = 2 * np.pi * k[0] / max(repeats, 1)
            k[0] += 1
            accel = wcfg.a_max * np.tile([np.cos(angle), np.sin(angle)], (envs, 1))
            world.step(accel)

        control_ms = median_ms(control, repeats, warmup=WARMUP)
    finally:
        world.close()
    return {
        "envs": envs,
        "repeats": repeats,
        "image_px": wcfg.image_px,
        "camera_ms": camera_ms,
        "camera_fps": 1000.0 / camera_ms,
        "ik_ms": ik_ms,
        "ik_iterations": int(ik_iters),
        "ik_reset_ms": ik_reset_ms,
        "control_step_ms": control_ms,
        "control_hz": 1000.0 / control_ms,
        "contact_check_ms": contact_ms,
        "contacts_refused": int(world.contacts.sum()),
        "arm_map_ms": arm_map_ms,
        "footprint_measure_s": footprint_s,
        "physics_substeps": world.substeps,
    }
