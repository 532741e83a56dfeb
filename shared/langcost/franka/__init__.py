"""The pybullet Franka Panda world: same API as the 2-D world, same planner on top."""
