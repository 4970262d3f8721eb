"""The IK logic node: a drop-in replacement for a low-level reach agent.

Same ports as `low_reach_<robot>` (the reach observation and a position3d goal in base_link in;
joint velocity targets in rad/s out), so a stack can swap one for the other with no other
change. Each tick it solves gripper-down IK for the goal by damped least squares on the URDF's
batched kinematics (warm-started from the previous solution, so the arm stays on one branch)
and commands a bounded joint velocity towards the solution: a proportional law whose vector is
scaled down as a whole when any joint would exceed its velocity limit, which keeps the direction
of motion.
"""
from __future__ import annotations

import numpy as np

from runtime.robots.ik_solver import solve_ik
from runtime.robots.models import RobotModel, get_robot
from runtime.robots.reach_policy import INPUT_PORTS, RATE_HZ, action_port, goal_port, reach_ports


def ik_ports(robot: str | RobotModel) -> list[dict]:
    """The IK node's ports, identical to the reach agents' (inputs, then the action)."""
    return reach_ports(get_robot(robot) if isinstance(robot, str) else robot)


def ik_goal_and_action_ports(robot: str | RobotModel) -> tuple[dict, dict]:
    model = get_robot(robot) if isinstance(robot, str) else robot
    return goal_port(model), action_port(model)


class IKController:
    """`act(observation) -> joint velocity targets (rad/s)` for a goal in base_link, gripper down."""

    inputs = INPUT_PORTS
    rate_hz = RATE_HZ

    def __init__(self, robot: str | RobotModel, gain: float = 8.0, speed_fraction: float = 0.8,
                 iterations: int = 60, tolerance: float = 2e-5):
        self.model = get_robot(robot) if isinstance(robot, str) else robot
        self.gain = gain
        self.speed_fraction = speed_fraction
        self.iterations = iterations
        self.tolerance = tolerance
        self.reset()

    @property
    def ports(self) -> list[dict]:
        return ik_ports(self.model)

    def reset(self) -> None:
        self._goal = None
        self._solution = None

    def solve(self, goal: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The IK solution for `goal`, reusing the last one while the goal stays put."""
        if self._goal is None or np.linalg.norm(goal - self._goal) > 1e-6:
            seed = q if self._solution is None else self._solution
            solution, err, axis_err = solve_ik(self.model, goal[None], seed[None], self.iterations, self.tolerance)
            if err[0] > 1e-3 or axis_err[0] > 1e-3:
                # A far goal from an awkward seed: retry from the ready pose, keep the better one.
                retry, err2, _ = solve_ik(self.model, goal[None], None, self.iterations * 2, self.tolerance)
                if err2[0] < err[0]:
                    solution = retry
            self._goal, self._solution = goal.copy(), solution[0]
        return self._solution

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        q = np.asarray(observation["joint_positions"], dtype=np.float64)
        goal = np.asarray(observation["goal"], dtype=np.float64)
        target = self.solve(goal, q)
        v = self.gain * (target - q)
        limit = self.speed_fraction * self.model.velocity_limits
        v *= min(1.0, float(np.min(limit / (np.abs(v) + 1e-12))))
        return v.astype(np.float32)
