"""An agent (or the IK module) as an rclpy node: `runtime ros2 node`.

The node subscribes the plan's inputs (`plan.py`), computes the ones the robot file determines,
and publishes the action from a timer at the agent's declared rate (or, `event_driven`, on every
valid message of the JointState topic, for the lowest round trip; the timer then only watches for
stale inputs), through `step.Stepper`, which knows nothing of ROS 2. Only rclpy's public API is
used, so any ROS 2 Jazzy works the same.

QoS, by kind:
- joint states and other observations: BEST_EFFORT, keep last 1, volatile. Drivers publish sensor
  data RELIABLE (joint_state_broadcaster) or BEST_EFFORT (rclpy's sensor-data profile); a best-effort
  subscription matches both, and only the newest sample matters: an old one is stale anyway.
- goals: RELIABLE, keep last 1, volatile. A goal is sent rarely and must not be lost; volatile,
  because a transient-local subscription would not match the volatile publishers most tools use.
- the command: RELIABLE, keep last 1, volatile, what ros2_control's forward_command_controller
  (system-default QoS: reliable) subscribes with; a reliable publisher matches best-effort
  subscribers too, and the safe stop's zero command is waited for until acknowledged.
- /diagnostics: the default (RELIABLE, keep last 10), as diagnostic_updater publishes.

Stopping: SIGINT or SIGTERM ends the loop (as does an error escaping a step); the node then
publishes a zero command (for a joint velocity action: `SAFE_STOPS`), waits until its subscribers
acknowledge it (at most a second), and exits 0. The same zero command is sent once whenever the node stops commanding (a stale or
missing input, a non-finite command): a ros2_control velocity controller holds its last command
forever, so silence alone would leave the arm moving.
"""
from __future__ import annotations

import signal
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import rclpy
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from agentpkg.manifests.ports import Port
from agentpkg.runtime.ros2.controllers import Controller
from agentpkg.runtime.ros2.diagnostics import log_line, status_fields
from agentpkg.runtime.ros2.messages import message_class, to_ros
from agentpkg.runtime.ros2.plan import Subscribed, TopicPlan, startup_line
from agentpkg.runtime.ros2.step import Stepper

SENSOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
GOAL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
COMMAND_QOS = GOAL_QOS
DIAGNOSTICS_TOPIC = "/diagnostics"  # absolute: what diagnostic aggregators read, whatever the namespace
LOG_EVERY_S = 5.0
ACKED_S = 1.0
# The command that holds an arm still, by action port type; an action without one sends nothing on stop
SAFE_STOPS: dict[str, Callable[[Port], np.ndarray]] = {
    "joint_velocities": lambda port: np.zeros(port.shape, dtype=port.dtype),
}


@dataclass(frozen=True)
class NodeOptions:
    name: str
    namespace: str = ""
    event_driven: bool = False
    use_sim_time: bool = False


class AgentRosNode:
    def __init__(self, plan: TopicPlan, controller: Controller, options: NodeOptions):
        overrides = [Parameter("use_sim_time", value=True)] if options.use_sim_time else []
        self.node = node = Node(options.name, namespace=options.namespace, parameter_overrides=overrides)
        self.plan = plan
        topics = [sub.topic for sub in plan.subscribed] + [plan.published.topic]
        resolved = {topic: node.resolve_topic_name(topic) for topic in topics}
        self.stepper = Stepper(plan, controller, resolved)
        self.clock = node.get_clock()
        self.commanding = False
        self.published = plan.published
        self.trigger = next((sub.topic for sub in self.stepper.sensors if sub.message == "sensor_msgs/msg/JointState"),
                            None) if options.event_driven else None
        for sub in plan.subscribed:
            node.create_subscription(message_class(sub.message), sub.topic, self._receiver(sub),
                                     SENSOR_QOS if sub.sensor else GOAL_QOS)
        self.publisher = node.create_publisher(message_class(self.published.message), self.published.topic,
                                               COMMAND_QOS)
        self.diagnostics = node.create_publisher(message_class("diagnostic_msgs/msg/DiagnosticArray"),
                                                 DIAGNOSTICS_TOPIC, 10)
        # event-driven, the timer still watches for stale inputs: no steps come when the driver goes quiet
        node.create_timer(1.0 / plan.spec.rate_hz, self._watch if self.trigger else self._tick)
        node.create_timer(1.0, self._report)
        self._last_second = self._last_log = self.stepper.counts.snapshot()
        self._reports = 0
        self.line = startup_line(plan, node.get_fully_qualified_name(), resolved, self.trigger)

    def _now(self) -> int:
        return self.clock.now().nanoseconds

    def _receiver(self, sub: Subscribed) -> Callable:
        receive = self.stepper.receive
        if sub.topic == self.trigger:
            def on_trigger(message) -> None:
                if receive(sub, message, self._now()):
                    self._tick()
            return on_trigger

        def on_message(message) -> None:
            receive(sub, message, self._now())
        return on_message

    def _tick(self) -> None:
        command = self.stepper.step(self._now())
        if command is None:
            self._halt()
            return
        self._publish(command)
        self.commanding = True

    def _watch(self) -> None:
        if self.stepper.halted(self._now()):
            self._halt()

    def _halt(self) -> None:
        if self.commanding:
            self.commanding = False
            self.safe_stop(wait=False)

    def _publish(self, value: np.ndarray) -> None:
        out = self.published
        self.publisher.publish(to_ros(out.message, out.mapping.encode(out.port, value, self._now())))
        self.stepper.counts.commands_out += 1

    def safe_stop(self, wait: bool = True) -> None:
        """The zero command, if the action has one; with `wait`, until subscribers acknowledge it."""
        stop = SAFE_STOPS.get(self.published.port.type)
        if stop is None:
            return
        self._publish(stop(self.published.port))
        if wait:
            self.publisher.wait_for_all_acked(Duration(seconds=ACKED_S))

    def _report(self) -> None:
        counts = self.stepper.counts.snapshot()
        spec = self.plan.spec
        fields = status_fields(self.node.get_fully_qualified_name(), spec.robot or spec.label, self.stepper.state,
                               counts, self._last_second, self._now())
        self.diagnostics.publish(to_ros("diagnostic_msgs/msg/DiagnosticArray", fields))
        self._last_second = counts
        self._reports += 1
        if self._reports % int(LOG_EVERY_S) == 0:
            line = log_line(counts, self._last_log, LOG_EVERY_S)
            if line is not None:
                self.node.get_logger().warning(line)
            self._last_log = counts


def run(plan: TopicPlan, controller: Controller, options: NodeOptions, ready: Callable[[str], None]) -> None:
    """Runs the node until SIGINT or SIGTERM, then stops the arm; `ready` gets the start-up line."""
    stopped: list[int] = []
    previous = {sig: signal.signal(sig, lambda number, _frame: stopped.append(number))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    # rclpy's own handlers would shut the context down before the node could send its safe stop
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    agent, executor = None, None
    try:
        agent = AgentRosNode(plan, controller, options)
        executor = SingleThreadedExecutor()
        executor.add_node(agent.node)
        ready(agent.line)
        while not stopped:
            executor.spin_once(timeout_sec=0.1)  # signal handlers run between waits
    finally:
        if agent is not None:
            agent.safe_stop()  # on a signal, and on an error escaping a step alike
            agent.node.destroy_node()
        if executor is not None:
            executor.shutdown()  # before the context: its __del__ after rclpy's shutdown prints a traceback
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
