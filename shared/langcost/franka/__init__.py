"""The pybullet Franka Panda world: same API as the 2-D world, same planner on top."""

from langcost.franka.camera import TopDownCamera
from langcost.franka.env import FrankaWorld
from langcost.franka.kinematics import DOWN, IKResult, PandaKinematics

__all__ = ["DOWN", "FrankaWorld", "IKResult", "PandaKinematics", "TopDownCamera"]
