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

from agentpkg.runtime.robots.ik_solver import solve_ik
from agentpkg.runtime.robots.lookup import get_robot
from agentpkg.runtime.robots.models import RobotModel
from agentpkg.runtime.robots.reach_policy import INPUT_PORTS, RATE_HZ, action_port, goal_port, reach_ports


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
        self._goal_key: list[float] | None = None  # the last goal `act` was given, as floats
        self._target: list[float] = []  # `_solution` as floats, while `_solution is _target_of`
        self._target_of = None
        self._limit = (self.speed_fraction * self.model.velocity_limits).tolist()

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
        # Plain floats at 40 Hz (numpy's per-call cost on 7 numbers was most of a tick's work): the
        # same IEEE operations in the same order as the array formula, so the same float32 result.
        goal = np.asarray(observation["goal"], dtype=np.float64).tolist()
        if goal != self._goal_key or self._solution is not self._target_of:
            # (an unchanged goal has distance 0 from the last: `solve` would return the same solution)
            q = np.asarray(observation["joint_positions"], dtype=np.float64)
            self._target_of = self.solve(np.array(goal), q)
            self._target, self._goal_key = self._target_of.tolist(), goal
        q = np.asarray(observation["joint_positions"], dtype=np.float64).tolist()
        gain = self.gain
        v = [gain * (target - x) for target, x in zip(self._target, q)]
        if sum(v) != sum(v):  # a NaN (or infinities): np.min's NaN rules, as before
            v = np.array(v)
            v *= min(1.0, float(np.min(np.array(self._limit) / (np.abs(v) + 1e-12))))
            return v.astype(np.float32)
        scale = min(1.0, min([limit / (abs(x) + 1e-12) for x, limit in zip(v, self._limit)]))
        return np.array([x * scale for x in v], dtype=np.float32)
