"""Reach measured through ROS 2 topics only: `runtime ros2 reach`.

A probe node publishes goals (`geometry_msgs/PointStamped` in `base_link` on `goal`) and reads
`sensor_msgs/JointState` on `joint_states`, matching the arm's joints by name and computing the
TCP by forward kinematics from the robot file, as the reach node itself does. It never talks to
the reach node or the driver otherwise, so it measures whatever answers on those topics: an agent
or the IK module run by `runtime ros2 node`, in front of a simulated or a real arm.

The goals are `runtime reach`'s (`reach_eval.stacking_goals`: uniform in the robot's stacking
region, the same for a seed), each held for the physics evaluation's episode length (3 s). A goal
counts as reached within 5 / 10 mm when the last joint state of its episode puts the TCP that
close (so the node must hold it); the time to reach is from publishing the goal to the first joint
state within 5 mm, on this process's clock. Unlike the physics evaluation, the arm is not reset to
its ready pose after a miss: the next episode starts wherever it is. The goal is re-published at
`GOAL_HZ` with a fresh stamp, so a node that drops old inputs keeps seeing a current one.

Before the first goal the probe waits for the reach node to be live, not only discovered: it
publishes the TCP's current position as a goal to hold and waits for a command on
`forward_velocity_controller/commands`. A node that is matched but still starting (or has not yet
matched the probe in return: discovery is per side) would otherwise spend the first episode idle.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from agentpkg.manifests.errors import ConfigError, RuntimeFailure
from agentpkg.runtime.robots.models import RobotModel
from agentpkg.runtime.robots.reach_eval import reach_summary

EPISODE_S = 3.0  # reach_eval.evaluate_reach's default: the same episode as the physics evaluation
GOAL_HZ = 10.0  # a setpoint re-sent, as a latched topic would be
FIRST_STATE_S = 10.0
STALE_S = 1.0  # joint_states silent this long during an episode: the driver is gone
GOAL_TOPIC, STATES_TOPIC, COMMANDS_TOPIC = "goal", "joint_states", "forward_velocity_controller/commands"


@dataclass
class Episode:
    """What one goal's episode saw."""

    goal: np.ndarray
    reached_at: float | None = None  # s from publishing the goal to the first state within 5 mm
    final: float = float("inf")  # m, at the episode's last joint state
    closest: float = float("inf")  # m, over the episode
    tilt_deg: float = 0.0  # of the tool axis from straight down, at the last joint state


@dataclass
class _Latest:
    """The newest joint state, as the TCP it puts the arm at."""

    model: RobotModel
    received: float = -np.inf  # monotonic
    tcp: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    tool_z: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -1.0]))
    order: tuple[tuple[str, ...], list[int]] | None = None
    problem: str = ""

    def on_state(self, msg) -> None:
        names = tuple(msg.name)
        if self.order is None or self.order[0] != names:
            missing = [n for n in self.model.arm_joints if n not in names]
            if missing:
                self.problem = (f"the JointState on {STATES_TOPIC} has no {', '.join(missing)} "
                                f"(it names {', '.join(names) or 'no joints'})")
                return
            self.order = (names, [names.index(n) for n in self.model.arm_joints])
        positions = np.asarray(msg.position, dtype=np.float64)
        if positions.size != len(names) or not np.isfinite(positions[self.order[1]]).all():
            self.problem = f"a JointState on {STATES_TOPIC} with {positions.size} positions for {len(names)} names, or NaN"
            return
        pos, rot = self.model.fk(positions[self.order[1]])
        self.tcp, self.tool_z, self.received, self.problem = pos, rot[:, 2], time.monotonic(), ""


def _import_rclpy():
    try:
        import rclpy
        from geometry_msgs.msg import PointStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray
    except ImportError as error:
        raise ConfigError(f"ROS 2's Python client is not importable ({error}).",
                          hint="Install the extra (pip install 'agentpkg[ros2]') or source your own ROS 2 "
                               "(docs/ros2.md).") from None
    return rclpy, PointStamped, JointState, Float64MultiArray


class ReachProbe:
    """The probe node: goals out, joint states in. Use as a context manager."""

    def __init__(self, model: RobotModel, namespace: str = ""):
        rclpy, self._PointStamped, JointState, Float64MultiArray = _import_rclpy()
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        self.model, self.latest = model, _Latest(model)
        self.context = Context()
        rclpy.init(context=self.context)
        namespace = "/" + namespace if namespace and not namespace.startswith("/") else namespace
        self.node = rclpy.create_node("reach_probe", namespace=namespace, context=self.context)
        # best effort in: it matches any publisher; reliable and latched out: any subscriber matches it
        self.node.create_subscription(JointState, STATES_TOPIC, self.latest.on_state,
                                      QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.commands = 0
        self.node.create_subscription(Float64MultiArray, COMMANDS_TOPIC, self._on_command,
                                      QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.goals = self.node.create_publisher(
            self._PointStamped, GOAL_TOPIC,
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_command(self, _msg) -> None:
        self.commands += 1

    def __enter__(self) -> ReachProbe:
        return self

    def __exit__(self, *exc) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()

    def topic(self, name: str) -> str:
        return self.node.resolve_topic_name(name)

    def spin_until(self, done: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not done():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self.executor.spin_once(timeout_sec=min(left, 0.05))
        return True

    def wait_ready(self, timeout_s: float = FIRST_STATE_S) -> None:
        """Waits for a usable joint state, a subscriber to the goal and a publisher of commands, then
        for a command answering a goal at the TCP (the arm holds still)."""
        if not self.spin_until(lambda: self.latest.received > -np.inf or bool(self.latest.problem), timeout_s):
            raise RuntimeFailure(f"no sensor_msgs/JointState on {self.topic(STATES_TOPIC)} within {timeout_s:g} s: "
                                 "is the driver running, in this ROS_DOMAIN_ID?")
        if self.latest.problem:
            raise RuntimeFailure(f"{self.model.name}: {self.latest.problem}.",
                                 hint="Is the driver simulating this robot? Joints are matched by name.")
        waits = ((self.goals.get_subscription_count, GOAL_TOPIC, "subscriber to"),
                 (lambda: self.node.count_publishers(self.topic(COMMANDS_TOPIC)), COMMANDS_TOPIC, "publisher of"))
        for count, topic, what in waits:
            if not self.spin_until(lambda: count() > 0, timeout_s):
                raise RuntimeFailure(f"no {what} {self.topic(topic)} within {timeout_s:g} s: is the reach node "
                                     "(`runtime ros2 node`) running, in this ROS_DOMAIN_ID and namespace?")
        hold, seen = self.latest.tcp.copy(), self.commands
        deadline = time.monotonic() + timeout_s
        while self.commands == seen:
            self.publish_goal(hold)
            if not self.spin_until(lambda: self.commands > seen, min(1.0 / GOAL_HZ, deadline - time.monotonic())):
                if time.monotonic() >= deadline:
                    raise RuntimeFailure(f"no command on {self.topic(COMMANDS_TOPIC)} within {timeout_s:g} s of a goal "
                                         f"on {self.topic(GOAL_TOPIC)}: the reach node is there but does not answer; "
                                         "its log says why (a refused goal frame, stale joint states?)")

    def goal_subscribers(self) -> str:
        """The nodes subscribed to the goal (names travel after the endpoints: ask late)."""
        infos = self.node.get_subscriptions_info_by_topic(self.topic(GOAL_TOPIC))
        return ", ".join(sorted(f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos))

    def publish_goal(self, goal: np.ndarray) -> None:
        msg = self._PointStamped()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = "base_link"
        msg.point.x, msg.point.y, msg.point.z = (float(v) for v in goal)
        self.goals.publish(msg)

    def episode(self, goal: np.ndarray, episode_s: float = EPISODE_S) -> Episode:
        """Holds `goal` for `episode_s` and follows the TCP."""
        result = Episode(goal)
        start = time.monotonic()
        next_goal = start
        seen = self.latest.received
        while (now := time.monotonic()) < start + episode_s:
            if now >= next_goal:
                self.publish_goal(goal)
                next_goal += 1.0 / GOAL_HZ
            if now - self.latest.received > STALE_S:
                raise RuntimeFailure(f"{self.topic(STATES_TOPIC)} went silent for {STALE_S:g} s: did the driver stop?")
            self.executor.spin_once(timeout_sec=max(0.0, min(next_goal, start + episode_s) - time.monotonic()))
            if self.latest.problem:
                raise RuntimeFailure(f"{self.model.name}: {self.latest.problem}.")
            if self.latest.received != seen:
                seen = self.latest.received
                distance = float(np.linalg.norm(self.latest.tcp - goal))
                result.closest = min(result.closest, distance)
                if result.reached_at is None and seen > start and distance < 0.005:
                    result.reached_at = seen - start
        result.final = float(np.linalg.norm(self.latest.tcp - goal))
        result.tilt_deg = float(np.degrees(np.arccos(np.clip(-self.latest.tool_z[2], -1, 1))))
        return result


def summary(model: RobotModel, episodes: list[Episode]) -> dict:
    """The report, with `runtime reach`'s fields (reach_eval.reach_summary); a failure also says how
    close the TCP came, and when it first was within 5 mm if it was (then it did not hold the goal)."""
    failures = [{"episode": k, "goal": [round(float(v), 4) for v in e.goal], "final_distance_m": round(e.final, 5),
                 "closest_distance_m": round(e.closest, 5),
                 "within_5mm_at_s": None if e.reached_at is None else round(e.reached_at, 3)}
                for k, e in enumerate(episodes) if e.final >= 0.005]
    times = [e.reached_at for e in episodes if e.reached_at is not None and e.final < 0.005]
    return reach_summary(model.name, [e.final for e in episodes], times, [e.tilt_deg for e in episodes], failures)


def measure_reach(model: RobotModel, goals: np.ndarray, namespace: str = "", episode_s: float = EPISODE_S,
                  first_state_s: float = FIRST_STATE_S, log: Callable[[str], None] | None = None) -> dict:
    """Runs the goals through the topics in `namespace`; returns the report (`summary`, with
    `node`: the goal's subscriber, and `where`)."""
    episodes = []
    with ReachProbe(model, namespace) as probe:
        probe.wait_ready(first_state_s)
        if log:
            log(f"{probe.topic(STATES_TOPIC)} and {probe.topic(GOAL_TOPIC)} connected; {len(goals)} goals, {episode_s:g} s each")
        for k, goal in enumerate(goals):
            episodes.append(probe.episode(np.asarray(goal, dtype=np.float64), episode_s))
            if log and (episodes[-1].final >= 0.005 or (k + 1) % 10 == 0 or k + 1 == len(goals)):
                missed = "" if episodes[-1].final < 0.005 else f": missed by {episodes[-1].final * 1e3:.1f} mm"
                log(f"goal {k + 1}/{len(goals)}{missed}; "
                    f"{sum(e.final < 0.005 for e in episodes)}/{k + 1} within 5 mm so far")
        node = probe.goal_subscribers()
        where = f"ROS 2 topics {probe.topic(GOAL_TOPIC)}, {probe.topic(STATES_TOPIC)}; {episode_s:g} s an episode"
    return {**summary(model, episodes), "node": node, "where": where}
