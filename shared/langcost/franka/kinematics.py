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
        lam2 = self.cfg.ik_damping**2
        # one solve gives both the step and the damped pseudo-inverse used for the null-space projector
        sol = np.linalg.solve(jac @ jac.T + lam2 * np.eye(6), np.column_stack([err, jac]))
        dq = jac.T @ sol[:, 0]
        null = np.eye(self.nq) - jac.T @ sol[:, 1:]
        dq += NULLSPACE_GAIN * null @ (self.home - q)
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
