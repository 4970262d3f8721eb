"""Robot models and kinematics shared by the runtime, the training simulation and the IK module.

`get_robot(NAME_OR_FILE)` returns the `RobotModel` (URDF, joints, limits, TCP, gripper, ready pose,
base placement, workspace) of a robot description, `robot.toml` beside a URDF
(`runtime.robots.description`, docs/robots.md); `runtime.robots.sim` drives one in PyBullet;
`runtime.robots.kinematics` computes batched FK from the same URDF. numpy and pybullet only: no
torch on this path.
"""
from agentpkg.runtime.robots.lookup import get_robot, robot_names
from agentpkg.runtime.robots.models import RobotModel

__all__ = ["RobotModel", "get_robot", "robot_names"]
