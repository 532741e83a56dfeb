"""Panda kinematics over pinocchio: FK, frame Jacobian and damped least-squares IK.

The model is pybullet_data's ``franka_panda/panda.urdf``, the same file the
simulator loads, so FK here and pybullet's link poses agree to numerical
precision. The two finger joints are locked (they do not move the hand), which
leaves the 7 arm joints as the configuration.

Poses are in the robot's base frame (metres). The controlled point is
``panda_grasptarget``, the URDF's point between the fingertips, 0.105 m below
``panda_hand``: it is what a person sees as "where the hand is".
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import pybullet_data

from langcost.config import FrankaConfig

PANDA_URDF = os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")
ARM_JOINTS: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS: tuple[str, ...] = ("panda_finger_joint1", "panda_finger_joint2")
HAND_FRAME = "panda_grasptarget"
# Franka's "ready" posture: hand straight down in front of the robot, far from every limit.
HOME_Q = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
# Hand pointing at the table with the fingers' closing direction along base y: Rx(pi).
DOWN = np.diag([1.0, -1.0, -1.0])
NULLSPACE_GAIN = 0.1  # pull towards HOME_Q inside the task's null space, per IK step
MAX_STEP_RAD = 0.2  # largest joint change of one IK step: keeps steps near singularities local
PROJECTOR_REGULARISER = 1e-9  # keeps the null-space projector's solve defined at singularities
ROT_TOLERANCE_RAD = 1e-3  # orientation error at which IK counts as converged


@dataclass(frozen=True)
class IKResult:
    """One IK solve: the joints, the residual errors and the steps it took."""

    q: np.ndarray  # (7,)
    pos_error_m: float
    rot_error_rad: float
    iterations: int
    converged: bool  # within ik_tolerance_m and ROT_TOLERANCE_RAD


class PandaKinematics:
    """FK, Jacobian and IK of the Panda's hand point, all in the base frame."""

    nq = len(ARM_JOINTS)

    def __init__(self, cfg: FrankaConfig | None = None, frame: str = HAND_FRAME) -> None:
        self.cfg = cfg or FrankaConfig()
        full = pin.buildModelFromUrdf(PANDA_URDF)
        lock = [full.getJointId(name) for name in FINGER_JOINTS]
        self.model = pin.buildReducedModel(full, lock, pin.neutral(full))
        self.data = self.model.createData()
        if tuple(self.model.names[1:]) != ARM_JOINTS:  # q[i] must mean pybullet's joint i
            raise ValueError(f"{PANDA_URDF}: arm joints {list(self.model.names[1:])}, expected {list(ARM_JOINTS)}")
        if not self.model.existFrame(frame):
            raise ValueError(f"frame: {frame!r} is not in {PANDA_URDF}")
        self.frame = frame
        self.frame_id = self.model.getFrameId(frame)
        self.lower = np.array(self.model.lowerPositionLimit, dtype=np.float64)
        self.upper = np.array(self.model.upperPositionLimit, dtype=np.float64)
        m = self.cfg.joint_margin_rad
        self.q_min = self.lower + m
        self.q_max = self.upper - m
        self.home = np.clip(HOME_Q, self.q_min, self.q_max)
        self.velocity_limit = np.array(self.model.velocityLimit, dtype=np.float64)  # rad/s, from the URDF

    # ---- forward --------------------------------------------------------
    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hand position (3,) and rotation (3, 3) for joints ``q`` (7,)."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, np.float64))
        pose = self.data.oMf[self.frame_id]
        return pose.translation.copy(), pose.rotation.copy()

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """(6, 7) Jacobian of the hand, linear rows first, in base-aligned axes."""
        q = np.asarray(q, np.float64)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        return pin.getFrameJacobian(self.model, self.data, self.frame_id, pin.LOCAL_WORLD_ALIGNED).copy()

    def hand_velocity(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """(3,) linear velocity of the hand for joint velocities ``dq``."""
        return self.jacobian(q)[:3] @ np.asarray(dq, np.float64)

    # ---- inverse --------------------------------------------------------
    def _error(self, target_pos: np.ndarray, target_rot: np.ndarray) -> np.ndarray:
        pose = self.data.oMf[self.frame_id]
        return np.concatenate([target_pos - pose.translation, pin.log3(target_rot @ pose.rotation.T)])

    def ik_step(self, q: np.ndarray, target_pos: np.ndarray, target_rot: np.ndarray = DOWN) -> np.ndarray:
        """One damped least-squares step towards the target pose, clamped inside the joint limits.

        Damping keeps the step bounded near the edge of the reach (the far
        corners of the workspace) instead of blowing up at the singularity; the
        null-space pull towards HOME_Q keeps the elbow where it started, so
        successive solves along a path stay on one branch.
        """
        q = np.asarray(q, np.float64)
        jac = self.jacobian(q)
        err = self._error(np.asarray(target_pos, np.float64), target_rot)
        return self._step(q, jac, err)

    def _step(self, q: np.ndarray, jac: np.ndarray, err: np.ndarray) -> np.ndarray:
        """One DLS step with the joints that would cross a limit locked (active set) and re-solved.

        Plain clamping after the step lets the task push a joint into its
        limit step after step while the others compensate badly (near the
        edge of the reach the elbow straightens against its limit and the
        hand drops); locking it and solving with the rest keeps the step a
        descent direction for the joints that can still move.
        """
        free = np.ones(self.nq, bool)
        eye6 = np.eye(6)
        dq = np.zeros(self.nq)
        for _ in range(self.nq):
            jf = jac * free
            jjt = jf @ jf.T
            dq = jf.T @ np.linalg.solve(jjt + self.cfg.ik_damping**2 * eye6, err)
            # the projector uses the (all but) undamped pseudo-inverse: a damped one leaks the posture
            # pull into the task and leaves the hand a fraction of a millimetre off its target
            null = np.eye(self.nq) - jf.T @ np.linalg.solve(jjt + PROJECTOR_REGULARISER * eye6, jf)
            dq += NULLSPACE_GAIN * null @ ((self.home - q) * free)
            dq *= free
            big = np.abs(dq).max()
            if big > MAX_STEP_RAD:
                dq *= MAX_STEP_RAD / big
            nxt = q + dq
            hit = free & (((nxt < self.q_min) & (dq < 0)) | ((nxt > self.q_max) & (dq > 0)))
            if not hit.any():
                break
            free &= ~hit
        return np.clip(q + dq, self.q_min, self.q_max)

    def solve(
        self,
        q: np.ndarray,
        target_pos: np.ndarray,
        target_rot: np.ndarray = DOWN,
        iterations: int | None = None,
    ) -> IKResult:
        """Iterate :meth:`ik_step` from ``q`` until within ``ik_tolerance_m`` or out of steps."""
        iters = self.cfg.ik_iterations if iterations is None else iterations
        target_pos = np.asarray(target_pos, np.float64)
        q = np.clip(np.asarray(q, np.float64), self.q_min, self.q_max)
        k = 0
        while True:
            jac = self.jacobian(q)  # also updates the frame placement of q
            err = self._error(target_pos, target_rot)
            pos_err = float(np.linalg.norm(err[:3]))
            rot_err = float(np.linalg.norm(err[3:]))
            done = pos_err < self.cfg.ik_tolerance_m and rot_err < ROT_TOLERANCE_RAD
            if done or k >= iters:
                return IKResult(q=q, pos_error_m=pos_err, rot_error_rad=rot_err, iterations=k, converged=done)
            q = self._step(q, jac, err)
            k += 1

    def within_limits(self, q: np.ndarray, tol: float = 0.0) -> bool:
        """True if every joint of ``q`` is inside the URDF limits (widened by ``tol``)."""
        q = np.asarray(q)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))
