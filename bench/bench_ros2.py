"""ROS 2 agent node: JointState in to command out vs a bare rclpy echo node; start-up to the first command.

Both nodes are processes of their own, alive together, in namespaces of their own, in a
ROS_DOMAIN_ID of this run's own with localhost discovery. The echo is the floor: a plain rclpy node
that answers every JointState with a Float64MultiArray of its positions, with the agent node's
QoS. The agent node is `runtime ros2 node agents/low_reach_ur5e --event-driven`, which computes a
command on every valid JointState: name matching, forward kinematics, the ONNX policy, encoding.
(Without `--event-driven` the command comes from the 40 Hz timer, and the round trip is mostly
the wait for the timer's next tick: 12.5 ms on average, whatever the node computes.) Each round
sends one JointState to each, in ABBA order, and times until that node's command arrives here.

Start-up is from starting the process to its first command, with joint states and a goal already
being published to it, against the echo's process start to its first answer (the floor of an
rclpy process: Python, rclpy, DDS discovery).
"""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

from bench.common import Result, compare, in_rounds, percentile

ROOT = Path(__file__).resolve().parent.parent
RUNTIME = str(Path(sys.executable).parent / "runtime")
AGENT, ROBOT = ROOT / "agents" / "low_reach_ur5e", "ur5e"
ROUNDS = 1000
STARTS = 5
WAIT_S = 60.0


def _node_env() -> dict[str, str]:
    """A domain of this run's own (1-100, as tests/ros2_env.py), discovery on localhost only."""
    domain = random.SystemRandom().randrange(1, 101)
    return {"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


def _echo(namespace: str) -> None:
    """The baseline node: every JointState answered at once with its first six positions."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from agentpkg.runtime.ros2.agent_node import COMMAND_QOS, SENSOR_QOS

    stopped: list[int] = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda number, _frame: stopped.append(number))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("echo", namespace=namespace)
    commands = node.create_publisher(Float64MultiArray, "forward_velocity_controller/commands", COMMAND_QOS)
    node.create_subscription(JointState, "joint_states",
                             lambda msg: commands.publish(Float64MultiArray(data=list(msg.position[:6]))), SENSOR_QOS)
    while not stopped:
        rclpy.spin_once(node, timeout_sec=0.1)
    node.destroy_node()
    rclpy.try_shutdown()


class Peer:
    """This process's side of one node's topics: joint states and goals out, commands counted in."""

    def __init__(self, node, namespace: str):
        from geometry_msgs.msg import PointStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        from agentpkg.runtime.robots import get_robot
        from agentpkg.runtime.ros2.agent_node import COMMAND_QOS, GOAL_QOS, SENSOR_QOS

        self.node, self.namespace = node, namespace
        model = get_robot(ROBOT)
        # a driver's message: the fingers too, in another order than the agent's
        names = list(model.arm_joints) + list(model.finger_joints)
        self.state = JointState(name=names[::-1], velocity=[0.0] * len(names))
        self.ready, self.fingers = [float(v) for v in model.ready], [0.0] * len(model.finger_joints)
        self.goal = PointStamped()
        self.goal.header.frame_id = "base_link"
        self.goal.point.x, self.goal.point.y, self.goal.point.z = (float(v) for v in (*model.workspace.center[:2], 0.2))
        self.states = node.create_publisher(JointState, f"{namespace}/joint_states", SENSOR_QOS)
        self.goals = node.create_publisher(PointStamped, f"{namespace}/goal", GOAL_QOS)
        self.count, self.seq = 0, 0
        node.create_subscription(Float64MultiArray, f"{namespace}/forward_velocity_controller/commands",
                                 self._on_command, COMMAND_QOS)

    def _on_command(self, _msg) -> None:
        self.count += 1

    def send_state(self) -> None:
        """A new JointState (the arm near its ready pose, a little elsewhere each time), stamped now."""
        self.seq += 1
        wobble = 0.01 * ((self.seq % 7) - 3)
        self.state.position = ([q + wobble for q in self.ready] + self.fingers)[::-1]
        self.state.header.stamp = self.node.get_clock().now().to_msg()
        self.states.publish(self.state)

    def send_goal(self) -> None:
        self.goal.header.stamp = self.node.get_clock().now().to_msg()
        self.goals.publish(self.goal)


def _spin_until(executor, done, what: str, timeout_s: float = WAIT_S, between=None) -> None:
    end = time.monotonic() + timeout_s
    while not done():
        if time.monotonic() > end:
            raise RuntimeError(f"bench_ros2: never {what}")
        if between is not None:
            between()
        executor.spin_once(timeout_sec=0.01)


def _start(kind: str, namespace: str, env: dict[str, str]) -> subprocess.Popen:
    args = ([RUNTIME, "ros2", "node", str(AGENT), "--namespace", namespace, "--event-driven", "--stale-after", "60"]
            if kind == "agent" else [sys.executable, "-m", "bench.bench_ros2", namespace])
    return subprocess.Popen(args, cwd=ROOT, env={**os.environ, **env}, stdout=subprocess.DEVNULL)


def _stop(process: subprocess.Popen) -> None:
    process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout=WAIT_S)
    except subprocess.TimeoutExpired:
        process.kill()


def _answers(executor, peer: Peer) -> None:
    """One JointState out, until its command is back."""
    seen = peer.count
    peer.send_state()
    _spin_until(executor, lambda: peer.count > seen, f"an answer on {peer.namespace}")


def round_trips(executor, node, env) -> dict[str, list[float]]:
    peers = {"agent": Peer(node, "/agent"), "echo": Peer(node, "/echo")}
    processes = [_start(kind, peer.namespace, env) for kind, peer in peers.items()]
    try:
        for peer in peers.values():  # both alive and answering: the goal held, discovery done both ways
            _spin_until(executor, lambda p=peer: p.count > 0, f"a first command on {peer.namespace}",
                        between=lambda p=peer: (p.send_goal(), p.send_state()))
        return in_rounds({kind: (lambda p=peer: _answers(executor, p)) for kind, peer in peers.items()}, ROUNDS,
                         warmup=20)
    finally:
        for process in processes:
            _stop(process)


def start_ups(executor, node, env) -> dict[str, list[float]]:
    """Process start to the first command, with joint states and a goal published to it every 10 ms."""
    counter = iter(range(10**6))

    def start(kind: str) -> None:
        peer = Peer(node, f"/start{next(counter)}")
        process = _start(kind, peer.namespace, env)
        try:
            _spin_until(executor, lambda: peer.count > 0, f"a first command from {kind}",
                        between=lambda: (peer.send_goal(), peer.send_state()))
        finally:
            _stop(process)

    return in_rounds({"agent": lambda: start("agent"), "echo": lambda: start("echo")}, STARTS, warmup=1)


def run() -> list[Result]:
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    env = _node_env()
    os.environ.update(env)
    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node("bench_ros2", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        trips = round_trips(executor, node, env)
        starts = start_ups(executor, node, env)
    finally:
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()
    agent, echo = trips["agent"], trips["echo"]
    return [
        compare("ros2 node round trip (JointState in, command out)", agent, echo, "bare rclpy echo", scale=1e6,
                unit="us", goal="<= 1.2x",
                note=f"event-driven low_reach_ur5e; p99 {percentile(agent, 99) * 1e6:.0f} vs "
                     f"{percentile(echo, 99) * 1e6:.0f} us"),
        compare("ros2 node start to first command", starts["agent"], starts["echo"], "bare rclpy echo", scale=1.0,
                unit="s", note=f"runtime ros2 node {AGENT.name}, {STARTS} starts each"),
    ]


if __name__ == "__main__":
    _echo(sys.argv[1])
