"""The Franka Panda world: N pybullet table tops behind World2D's API.

The planner sees exactly what it sees in 2-D: ``states`` (N, 4) are the hand's
xy and velocity in workspace metres, ``step(accel)`` applies one dt of
acceleration control. Underneath, the commanded acceleration is integrated
like the 2-D double integrator into the next hand reference at the fixed hand
height and a straight-down orientation; pinocchio IK turns that into joint
targets, pybullet POSITION_CONTROL tracks them at ``physics_hz`` for dt, and
the state is read back from pybullet's measured joints through pinocchio FK.
Each environment is its own DIRECT client, so environments never interact.

"The hand" is the point between the fingertips (``panda_grasptarget``), held
``hand_height_m`` above the table. The objects are solid: after each dt the
arm's links are checked against every object and clutter body
(``getClosestPoints``), and a step that brought any link into contact is
refused, the joints put back where they were with zero velocity, as the 2-D
world refuses a step into a footprint. ``contacts`` counts the refused steps
and ``entered`` records an arm whose volume was inside an object by more than
``PENETRATION_M`` after a step (which refusing makes impossible; it is measured,
not assumed). With the default ``table_origin`` the arm
cannot reach the two far corners of the workspace with the hand pointing
down (base distance above about 0.81 m); there the
hand stops at the edge of its reach and ``step`` reports the move as blocked.
"""

from __future__ import annotations

import contextlib
import functools

import numpy as np
import pybullet as p

from langcost.config import FrankaConfig, WorldConfig
from langcost.franka.assets import SceneBodies, SceneBuilder, check_scene
from langcost.franka.camera import ObliqueCamera, TopDownCamera
from langcost.franka.footprint import ArmFootprint, probe_footprint
from langcost.franka.kinematics import DOWN, PandaKinematics
from langcost.world.render import Frame
from langcost.world.scene import Scene

GRAVITY = -9.81
FINGER_OPENING_M = 0.02  # each finger's travel, held fixed: the hand only moves, never grasps
PENETRATION_M = 1e-3  # deeper than this inside an object counts as having entered it


class FrankaWorld:
    """N Panda arms, each over its own scene; ``step`` advances all of them by dt.

    Its camera is the orthographic top-down RGB-D camera with the arm hidden, and its collision
    mask comes from the height channel, as perception would make it.
    """

    name = "franka"

    def __init__(
        self,
        scenes: list[Scene],
        world_cfg: WorldConfig | None = None,
        franka_cfg: FrankaConfig | None = None,
    ) -> None:
        if not scenes:
            raise ValueError("scenes: need at least one scene")
        self.config = world_cfg or scenes[0].config
        self.franka_cfg = franka_cfg or FrankaConfig()
        self.scenes = list(scenes)
        self.kin = PandaKinematics(self.franka_cfg)
        self.camera = TopDownCamera(self.config, self.franka_cfg)
        self.oblique = ObliqueCamera(self.config, self.franka_cfg)
        self.substeps = max(1, round(self.config.dt * self.franka_cfg.physics_hz))
        self.origin = np.array(
            [*self.franka_cfg.table_origin, self.franka_cfg.table_height_m + self.franka_cfg.hand_height_m]
        )
        self.clients: list[int] = []
        self.bodies: list[SceneBodies] = []
        self._builders: list[SceneBuilder] = []
        for scene in self.scenes:
            client = p.connect(p.DIRECT)
            p.setGravity(0, 0, GRAVITY, physicsClientId=client)
            p.setTimeStep(1.0 / self.franka_cfg.physics_hz, physicsClientId=client)
            builder = SceneBuilder(client, self.franka_cfg, self.config.size_m)
            self.clients.append(client)
            self._builders.append(builder)
            self.bodies.append(builder.build(scene))
        self.arm_joints = list(range(self.kin.nq))  # pybullet joint indices 0..6 are panda_joint1..7
        self.finger_joints = self._finger_indices(self.bodies[0].robot, self.clients[0])
        info = [p.getJointInfo(self.bodies[0].robot, j, physicsClientId=self.clients[0]) for j in self.arm_joints]
        self.max_forces = [float(i[10]) for i in info]  # URDF effort limits
        self.q_ref = np.tile(self.kin.home, (self.n, 1))
        self.targets = np.zeros((self.n, 2), np.float64)  # last hand reference (workspace xy) per environment
        self.states = np.zeros((self.n, 4), np.float64)
        self.contacts = np.zeros(self.n, np.int64)  # steps refused for touching an object, since the last reset
        self.entered = np.zeros(self.n, bool)  # the arm was inside an object after a step
        self.set_positions(np.tile([self.config.size_m / 2] * 2, (self.n, 1)))

    # ---- bookkeeping ----------------------------------------------------
    @property
    def n(self) -> int:
        return len(self.scenes)

    @staticmethod
    def _finger_indices(robot: int, client: int) -> list[int]:
        return [
            j
            for j in range(p.getNumJoints(robot, physicsClientId=client))
            if p.getJointInfo(robot, j, physicsClientId=client)[1].decode().startswith("panda_finger_joint")
        ]

    def to_base(self, xy: np.ndarray) -> np.ndarray:
        """Workspace xy (2,) -> hand target (3,) in the base frame at the planning height."""
        return self.origin + np.array([xy[0], xy[1], 0.0])

    def close(self) -> None:
        """Disconnect every pybullet client."""
        for client in self.clients:
            if p.isConnected(client):
                p.disconnect(client)
        self.clients = []

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # interpreter shutdown: pybullet may be gone already
            self.close()

    # ---- World2D API ----------------------------------------------------
    def check_scene(self, scene: Scene) -> None:
        """ValueError naming the object and the reason when ``scene`` cannot be built here."""
        check_scene(scene, self.franka_cfg)

    def set_scene(self, env: int, scene: Scene) -> None:
        """Replace one environment's objects (the arm is left where it is); a scene that cannot be built raises
        ValueError and leaves the environment as it was."""
        check_scene(scene, self.franka_cfg)
        builder = self._builders[env]
        bodies = self.bodies[env]
        builder.remove(bodies)
        bodies.objects, bodies.clutter, bodies.poses, bodies.clutter_xy = builder.populate(scene)
        self.scenes[env] = scene
        self.contacts[env], self.entered[env] = 0, False

    def set_positions(self, xy: np.ndarray, env_ids: np.ndarray | None = None) -> None:
        """Put the hands at ``xy`` (M, 2) at once: IK from the home posture, joints reset, velocity zero.

        A posture that puts the arm inside an object is taken but recorded in ``entered`` at once.
        """
        idx = np.arange(self.n) if env_ids is None else np.asarray(env_ids)
        xy = np.asarray(xy, np.float64).reshape(len(idx), 2)
        for i, target in zip(idx, xy, strict=True):
            res = self.kin.solve(
                self.kin.home, self.to_base(target), DOWN, iterations=self.franka_cfg.ik_reset_iterations
            )
            self._reset_joints(int(i), res.q)
            self.q_ref[i] = res.q
            self.targets[i] = target
            self._read_state(int(i))
            self.states[i, 2:4] = 0.0
            self.contacts[i] = 0
            self.entered[i] = self.object_gap(int(i)) < -PENETRATION_M

    def _reset_joints(self, env: int, q: np.ndarray) -> None:
        client, robot = self.clients[env], self.bodies[env].robot
        for j, qj in zip(self.arm_joints, q, strict=True):
            p.resetJointState(robot, j, float(qj), 0.0, physicsClientId=client)
        for j in self.finger_joints:
            p.resetJointState(robot, j, FINGER_OPENING_M, 0.0, physicsClientId=client)
        # motor targets persist in pybullet: the fingers' is set here once, the arm's every substep
        p.setJointMotorControlArray(
            robot,
            self.finger_joints,
            p.POSITION_CONTROL,
            targetPositions=[FINGER_OPENING_M] * len(self.finger_joints),
            physicsClientId=client,
        )
        self._command(env, q, np.zeros(self.kin.nq))

    def _command(self, env: int, q: np.ndarray, dq: np.ndarray) -> None:
        client, robot = self.clients[env], self.bodies[env].robot
        cfg = self.franka_cfg
        p.setJointMotorControlArray(
            robot,
            self.arm_joints,
            p.POSITION_CONTROL,
            targetPositions=q.tolist(),
            targetVelocities=dq.tolist(),
            forces=self.max_forces,
            positionGains=[cfg.position_gain] * self.kin.nq,
            velocityGains=[cfg.velocity_gain] * self.kin.nq,
            physicsClientId=client,
        )

    def joint_positions(self, env: int) -> np.ndarray:
        """(7,) measured arm joints of one environment."""
        states = p.getJointStates(self.bodies[env].robot, self.arm_joints, physicsClientId=self.clients[env])
        return np.array([s[0] for s in states])

    def joint_velocities(self, env: int) -> np.ndarray:
        states = p.getJointStates(self.bodies[env].robot, self.arm_joints, physicsClientId=self.clients[env])
        return np.array([s[1] for s in states])

    def _read_state(self, env: int) -> None:
        """states[env] <- hand xy (FK of the measured joints) and its xy velocity (Jacobian times joint rates)."""
        q, dq = self.joint_positions(env), self.joint_velocities(env)
        pos, _ = self.kin.fk(q)
        vel = self.kin.hand_velocity(q, dq)
        self.states[env, 0:2] = pos[:2] - self.origin[:2]
        self.states[env, 2:4] = vel[:2]

    def step(self, accel: np.ndarray) -> np.ndarray:
        """Apply accelerations (N, 2) for one dt, integrated like World2D from the measured state.

        Returns (N,) True where the reference left the workspace (it is
        clamped to it), was out of the arm's reach, or the arm touched the table.
        """
        cfg = self.config
        a = np.clip(np.asarray(accel, np.float64).reshape(self.n, 2), -cfg.a_max, cfg.a_max)
        v = self.states[:, 2:4] + a * cfg.dt
        speed = np.linalg.norm(v, axis=1, keepdims=True)
        v = np.where(speed > cfg.v_max, v * (cfg.v_max / np.maximum(speed, 1e-12)), v)
        target = self.states[:, 0:2] + v * cfg.dt
        out = (target < 0).any(axis=1) | (target > cfg.size_m).any(axis=1)
        return out | self.track(target)

    def track(self, targets: np.ndarray) -> np.ndarray:
        """Drive every hand to a given reference (N, 2) over one dt, bypassing the integrator.

        For replaying recorded or planned paths. References are clamped to the
        workspace; returns (N,) True where the arm touched the table or could
        not reach its reference.
        """
        targets = np.clip(np.asarray(targets, np.float64).reshape(self.n, 2), 0.0, self.config.size_m)
        return np.array([self._track(i, targets[i]) for i in range(self.n)], dtype=bool)

    def _track(self, env: int, target_xy: np.ndarray) -> bool:
        """Run one dt of physics towards the hand target; True if the arm touched the table or could not reach it."""
        self.targets[env] = target_xy
        res = self.kin.solve(self.q_ref[env], self.to_base(target_xy), DOWN)
        q0 = self.q_ref[env]
        q_before = self.joint_positions(env)
        # joint targets never ask for more than the URDF's joint speed over one dt
        step_max = self.kin.velocity_limit * self.config.dt
        q1 = q0 + np.clip(res.q - q0, -step_max, step_max)
        dq = (q1 - q0) / self.config.dt
        client = self.clients[env]
        for k in range(1, self.substeps + 1):
            self._command(env, q0 + (q1 - q0) * (k / self.substeps), dq)
            p.stepSimulation(physicsClientId=client)
        if self.object_gap(env) <= 0.0:  # the step touched an object: refuse it, hold the arm where it was
            self.contacts[env] += 1
            self._reset_joints(env, q_before)
            self.q_ref[env] = q_before
            self._read_state(env)
            self.states[env, 2:4] = 0.0
            # where the arm is left: clear before the step, so inside nothing; measured, not assumed
            self.entered[env] |= self.object_gap(env) < -PENETRATION_M
            return True
        # committed: no link came within 0 of an object (the check above), so none is inside one
        self.q_ref[env] = q1
        self._read_state(env)
        contacts = p.getContactPoints(self.bodies[env].robot, self.bodies[env].table, physicsClientId=client)
        # the base stands on the table: only the moving links' contacts count as hitting it
        touched = any(c[3] >= 0 for c in contacts)
        # a target the IK cannot reach (past the arm's reach) holds the hand back like an obstacle would
        return touched or res.pos_error_m > self.franka_cfg.reach_tolerance_m

    def object_gap(self, env: int, within_m: float = 0.0) -> float:
        """The smallest distance between any arm link and any object or clutter body (negative: inside one).

        Only pairs closer than ``within_m`` are looked at; ``inf`` when none is.
        """
        client, bodies = self.clients[env], self.bodies[env]
        gap = np.inf
        for body in bodies.objects + bodies.clutter:
            for pt in p.getClosestPoints(bodies.robot, body, within_m, physicsClientId=client):
                gap = min(gap, float(pt[8]))
        return gap

    def brake(self, env_ids: np.ndarray) -> None:
        """Stop the listed hands at once: hold the measured joints, velocity zero."""
        for i in np.atleast_1d(np.asarray(env_ids)):
            q = self.joint_positions(int(i))
            self._reset_joints(int(i), q)
            self.q_ref[i] = q
            self._read_state(int(i))
            self.states[i, 2:4] = 0.0

    # ---- perception -----------------------------------------------------
    def hand_xy(self, env: int) -> np.ndarray:
        """(2,) hand position in workspace metres (FK of the measured joints)."""
        pos, _ = self.kin.fk(self.joint_positions(env))
        return pos[:2] - self.origin[:2]

    def hand_pixel(self, env: int) -> np.ndarray:
        """(2,) continuous (col, row) of the hand in this world's camera image."""
        return self.camera.to_pixel(self.hand_xy(env))

    def frame(self, env: int) -> Frame:
        """The top-down planning frame of one environment, arm left out."""
        return self.camera.capture(self.clients[env], hide=[self.bodies[env].robot])

    def view(self, env: int) -> np.ndarray:
        """A perspective picture of the arm over the table (:class:`ObliqueCamera`), for people to look at."""
        return self.oblique.capture(self.clients[env])

    def collision(self, env: int) -> np.ndarray:
        """Hand positions that would put some part of the arm in something the camera's height channel shows.

        Each object blocks the hand by the arm's cross-section below the object's top
        (:mod:`langcost.franka.footprint`): a tall bottle keeps it off by the hand's half-width, a low can only
        by the fingers', or not at all if it passes under them.
        """
        frame = self.frame(env)
        pixel_m = frame.pixel_map.size_m / frame.pixel_map.px
        return measure_footprint(self.franka_cfg, self.config, pixel_m).blocked(frame.height)


@functools.lru_cache(maxsize=8)
def measure_footprint(franka: FrankaConfig, world: WorldConfig, pixel_m: float | None = None) -> ArmFootprint:
    """The Panda's cross-section round the hand (:func:`~langcost.franka.footprint.probe_footprint`), measured
    once per configuration in an arm over an empty table."""
    arm = FrankaWorld([Scene(seed=0, objects=[], starts=[], config=world)], world, franka)
    return probe_footprint(arm, franka, world, pixel_m)
