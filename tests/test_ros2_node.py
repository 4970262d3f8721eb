"""`runtime ros2 node`: an installed agent (or the IK module) as a ROS 2 node, tested across processes.

Each test starts the node with the real CLI as a subprocess in a ROS 2 domain of its own
(tests/ros2_env.py) and plays the robot driver and the user from this process with a real rclpy
node (`Driver`): JointState in, PointStamped goals in, Float64MultiArray commands and
DiagnosticArray out. The commands are compared with the project's runner (`PolicyRunner`, or
`IKController`) on the same observation. Nothing is mocked; every process started is stopped.
"""
from __future__ import annotations

import math
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PointStamped  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float32MultiArray, Float64MultiArray  # noqa: E402

from agentpkg.client.registry import open_registry  # noqa: E402
from agentpkg.manifests.errors import InterfaceMismatch  # noqa: E402
from agentpkg.manifests.manifest import load_manifest  # noqa: E402
from agentpkg.manifests.policy_runner import PolicyRunner  # noqa: E402
from agentpkg.runtime.robots import get_robot  # noqa: E402
from agentpkg.runtime.ros2 import messages  # noqa: E402
from tests.ros2_env import child_env, ros_domain  # noqa: E402,F401

ROOT = Path(__file__).resolve().parent.parent
AGENT = ROOT / "agents" / "low_reach_ur5e"
RUNTIME = str(Path(sys.executable).parent / "runtime")
DOC = ROOT / "docs" / "ros2.md"
DEADLINE_S = 90.0  # generous: two cores shared with other work, DDS discovery in 1-3 s
UR5E = get_robot("ur5e")
JOINTS = list(UR5E.arm_joints)
Q = np.array([0.1, -1.4, 1.6, -1.8, -1.5, 0.2])
QD = np.array([0.01, -0.02, 0.03, 0.0, 0.01, -0.01])
GOAL = np.array([0.5, 0.05, 0.2])
DT = 0.025
COMMANDS = "forward_velocity_controller/commands"
ZERO = np.zeros(len(JOINTS))


# ---- the node process and the test's side of the graph ----------------------------------------
class NodeProcess:
    """`runtime ros2 node ARGS` as a subprocess; its output read as it comes."""

    def __init__(self, args: list[str], env: dict[str, str]):
        self.args = args
        self.process = subprocess.Popen([RUNTIME, "ros2", "node", *args], env=env, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True)
        self.stdout: list[str] = []
        self.stderr: list[str] = []
        self._readers = [threading.Thread(target=self._read, args=(stream, lines), daemon=True)
                         for stream, lines in ((self.process.stdout, self.stdout), (self.process.stderr, self.stderr))]
        for reader in self._readers:
            reader.start()

    @staticmethod
    def _read(stream, lines: list[str]) -> None:
        for line in stream:
            lines.append(line.rstrip("\n"))

    def output(self) -> str:
        return "\n".join(["stdout:", *self.stdout, "stderr:", *self.stderr])

    def wait_ready(self) -> str:
        deadline = time.monotonic() + DEADLINE_S
        while time.monotonic() < deadline:
            ready = [line for line in self.stdout if " as ROS 2 node " in line]
            if ready:
                return ready[0]
            if self.process.poll() is not None:
                break
            time.sleep(0.05)
        pytest.fail(f"runtime ros2 node {' '.join(self.args)} did not start (rc={self.process.poll()})\n{self.output()}")

    def stop(self, how: int = signal.SIGTERM) -> int:
        self.process.send_signal(how)
        rc = self.process.wait(DEADLINE_S)
        for reader in self._readers:
            reader.join(10)
        return rc

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
        self.process.wait(30)


@pytest.fixture
def start_node(ros_domain):  # noqa: F811
    started: list[NodeProcess] = []

    def start(*args: str) -> NodeProcess:
        process = NodeProcess(list(args), child_env(ros_domain))
        started.append(process)
        return process

    yield start
    for process in started:
        process.close()


class Driver:
    """The robot driver and the user: publishes messages every 20 ms, records commands and diagnostics."""

    def __init__(self, domain: int, namespace: str = "", joint_qos: ReliabilityPolicy = ReliabilityPolicy.RELIABLE):
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = Node("test_driver", context=self.context, namespace=namespace or None)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.commands: list[np.ndarray] = []
        self.status: dict[str, str] = {}
        self.state = ""
        self.joint_qos = joint_qos
        self.node.create_subscription(Float64MultiArray, COMMANDS, lambda m: self.commands.append(np.array(m.data)),
                                      QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._diagnostics, 10)
        self.publishers: dict[str, object] = {}
        self.outgoing: dict[str, object] = {}
        self.node.create_timer(0.02, self._publish)

    def _diagnostics(self, message) -> None:
        for status in message.status:
            self.status = {kv.key: kv.value for kv in status.values}
            self.state = status.message

    def send(self, topic: str, message) -> None:
        """Publish `message` on `topic` every 20 ms from now on (until `silence`)."""
        if topic not in self.publishers:
            qos = QoSProfile(depth=10, reliability=self.joint_qos if topic.endswith("joint_states")
                             else ReliabilityPolicy.RELIABLE)
            self.publishers[topic] = self.node.create_publisher(type(message), topic, qos)
        self.outgoing[topic] = message

    def silence(self, topic: str) -> None:
        self.outgoing.pop(topic, None)

    def _publish(self) -> None:
        stamp = self.node.get_clock().now().to_msg()
        for topic, message in self.outgoing.items():
            if hasattr(message, "header"):
                message.header.stamp = stamp
            self.publishers[topic].publish(message)

    def dropped(self, text: str) -> int:
        return sum(int(v) for k, v in self.status.items() if k.startswith("dropped ") and text in k)

    def spin_until(self, condition, what: str, process: NodeProcess | None = None) -> None:
        deadline = time.monotonic() + DEADLINE_S
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
            if condition():
                return
        pytest.fail(f"waited in vain for {what}; diagnostics {self.status}, {len(self.commands)} commands"
                    + (f"\n{process.output()}" if process else ""))

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture
def driver(ros_domain):  # noqa: F811
    made: list[Driver] = []

    def make(**options) -> Driver:
        made.append(Driver(ros_domain, **options))
        return made[-1]

    yield make
    for one in made:
        one.close()


def joint_state(names: list[str], q: np.ndarray, qd: np.ndarray) -> JointState:
    message = JointState(name=list(names), position=[float(v) for v in q], velocity=[float(v) for v in qd],
                         effort=[0.0] * len(names))
    return message


def ordered() -> JointState:
    return joint_state(JOINTS, Q, QD)


def shuffled_with_extras() -> JointState:
    """The arm's joints in another order, with a gripper's and another arm's joints among them."""
    extras = {"finger_joint": 0.3, "left_inner_knuckle_joint": -0.2, "other_arm_shoulder_pan_joint": 1.0}
    entries = [*zip(JOINTS, Q, QD), *((name, value, 0.5) for name, value in extras.items())]
    order = [4, 7, 0, 2, 6, 5, 1, 8, 3]
    names, q, qd = zip(*[entries[i] for i in order])
    return joint_state(list(names), np.array(q), np.array(qd))


def goal(frame: str = "base_link", point: np.ndarray = GOAL) -> PointStamped:
    message = PointStamped()
    message.header.frame_id = frame
    message.point.x, message.point.y, message.point.z = (float(v) for v in point)
    return message


def dt_message(value: float = DT) -> Float32MultiArray:
    return Float32MultiArray(data=[value])


def expected_command(q: np.ndarray = Q, qd: np.ndarray = QD, dt: float = DT) -> np.ndarray:
    """What the project's one runner computes from this observation (TCP by the robot file's FK)."""
    manifest = load_manifest(AGENT / "agent.toml")
    runner = PolicyRunner(manifest, (AGENT / manifest.policy.file).read_bytes())
    position, rotation = UR5E.fk(q.astype(np.float32).astype(np.float64))
    f32 = np.float32
    return runner.act({"joint_positions": q.astype(f32), "joint_velocities": qd.astype(f32),
                       "tcp_position": position.astype(f32), "tcp_z_axis": rotation[:, 2].astype(f32),
                       "dt": np.array([dt], f32), "goal": GOAL.astype(f32)}).astype(np.float64)


def publish_agent() -> None:
    with open_registry() as registry:
        registry.publish(AGENT)


def drive_valid(robot: Driver, joints: JointState | None = None) -> None:
    robot.send("joint_states", joints or ordered())
    robot.send("goal", goal())
    robot.send("dt", dt_message())


# ---- the mapping, checked before the node starts --------------------------------------------
def edited_agent(tmp_path: Path, edit) -> Path:
    folder = tmp_path / "agent"
    shutil.copytree(AGENT, folder)
    manifest = folder / "agent.toml"
    manifest.write_text(edit(manifest.read_text()))
    return folder


def test_a_mapping_that_cannot_work_is_refused_with_every_problem_before_the_node_starts(tmp_path, ros_domain):  # noqa: F811
    # the goal without a frame
    folder = edited_agent(tmp_path, lambda text: text.replace('frame = "base_link"\nrange = [\n    [\n        0.325',
                                                              'range = [\n    [\n        0.325'))
    result = subprocess.run([RUNTIME, "ros2", "node", str(folder), "--robot", "panda", "--remap", "gaol:=target",
                             "--remap", "goal=/x", "--remap", "joint_states:=/arm/joint states",
                             "--remap", "tcp_position:=goal", "--remap", "dt:=forward_velocity_controller/commands",
                             "--stale-after", "0.01"],
                            env=child_env(ros_domain), capture_output=True, text=True, timeout=DEADLINE_S)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr and result.stdout == ""
    assert "Traceback" not in result.stderr and result.stdout == ""
    assert result.stderr.splitlines() == [
        "error: low_reach_ur5e@1.1.1 cannot run as a ROS 2 node (8 problems):",
        "  - --remap gaol:=target: 'gaol' is not a port of this node (did you mean 'goal'?). Remappable: "
        "joint_positions, joint_velocities, tcp_position, tcp_z_axis, dt, goal, joint_velocity_targets, joint_states.",
        "  - --remap goal=/x: is not PORT:=TOPIC. Write it as --remap goal:=/x.",
        "  - --remap joint_states:=/arm/joint states: '/arm/joint states' is not a topic name: topic name must not "
        "contain characters other than alphanumerics, '_', '~', '{', or '}'. A topic is letters, digits, _ and / "
        "(relative, or absolute from /).",
        "  - --robot: low_reach_ur5e@1.1.1 drives a ur5e (6 joints), but the robot file is the panda's (7 joints). "
        "Use --robot ur5e (or its robot.toml), or an agent built for the panda.",
        "  - --stale-after: 0.01 s is shorter than one period of the node's 40 Hz (0.025 s). Give at least 0.025 s "
        "(the default is 3 periods: 0.075 s).",
        "  - goal: its messages (geometry_msgs/msg/PointStamped) carry a frame_id, but the port declares no frame to "
        "check it against. Declare the frame on the port in the agent's manifest (e.g. frame = \"base_link\") and "
        "pack it again.",
        "  - dt: is subscribed on 'forward_velocity_controller/commands', where the node publishes "
        "joint_velocity_targets. --remap one of them to another topic.",
        "  - topic 'goal': would give tcp_position and goal the same values (one geometry_msgs/msg/PointStamped "
        "each). --remap all but one of them to a topic of its own."]


def test_a_port_whose_message_is_not_installed_is_refused_naming_the_package():
    from agentpkg.runtime.ros2.plan import NodeSpec, plan_node

    manifest = load_manifest(AGENT / "agent.toml")
    spec = NodeSpec("low_reach_ur5e@1.1.1", "low_reach_ur5e", tuple(manifest.input_ports), manifest.action_port,
                    40.0, "ur5e", tuple(JOINTS), UR5E)
    table = list(messages.MAPPINGS)
    original = next(m for m in table if m.port_type == "position3d")
    messages.register_mapping(messages.Mapping("position3d", "no_such_msgs/msg/PointStamped", "point",
                                               original.encode, original.decode))
    try:
        with pytest.raises(InterfaceMismatch) as refused:
            plan_node(spec, [])
    finally:
        messages.MAPPINGS[:] = table
    assert [str(p) for p in refused.value.problems] == [
        "goal: its message no_such_msgs/msg/PointStamped is not installed (no Python package 'no_such_msgs'). "
        "Install ROS 2's no_such_msgs (ros-jazzy-no-such-msgs, or your ROS 2's)."]
    assert plan_node(spec, []).subscribed[1].message == "geometry_msgs/msg/PointStamped"


# ---- joint states matched by name --------------------------------------------------------------
def test_a_shuffled_joint_state_with_extra_joints_gives_the_command_of_the_ordered_one(start_node, driver):
    publish_agent()  # the node installs it from this test's registry, as `runtime reach --low` does
    node = start_node("low_reach_ur5e@1.1.1", "--remap", "dt:=dt", "--stale-after", "10")
    assert " as ROS 2 node /low_reach_ur5e: " in node.wait_ready()
    robot = driver()
    expected = expected_command()
    drive_valid(robot)
    robot.spin_until(lambda: len(robot.commands) >= 5, "commands from the ordered joint state", node)
    np.testing.assert_allclose(robot.commands[-1], expected, atol=1e-6)

    robot.send("joint_states", shuffled_with_extras())
    robot.commands.clear()
    messages_in = int(robot.status.get("messages in", 0))
    robot.spin_until(lambda: len(robot.commands) >= 20 and int(robot.status.get("messages in", 0)) > messages_in + 20,
                     "commands from the shuffled joint state", node)
    for command in robot.commands:
        np.testing.assert_allclose(command, expected, atol=1e-6)
    assert robot.status["dropped"] == "0", robot.status


def test_a_joint_state_missing_a_joint_is_dropped_and_counted_under_the_joint_s_name(start_node, driver):
    node = start_node(str(AGENT), "--remap", "dt:=dt")
    node.wait_ready()
    robot = driver()
    drive_valid(robot, joint_state([j for j in JOINTS if j != "elbow_joint"], np.delete(Q, 2), np.delete(QD, 2)))
    reason = "/joint_states: missing joint 'elbow_joint'"
    robot.spin_until(lambda: robot.dropped(reason) >= 5, "the missing joint counted on /diagnostics", node)
    robot.spin_until(lambda: any(reason in line for line in node.stderr), "the missing joint in the node's log", node)
    assert robot.commands == [] and robot.state.startswith("waiting for joint_positions, joint_velocities")
    assert node.process.poll() is None


def test_a_goal_in_another_frame_is_dropped_and_counted_and_the_node_keeps_running(start_node, driver):
    node = start_node(str(AGENT), "--remap", "dt:=dt", "--stale-after", "10")
    node.wait_ready()
    robot = driver()
    drive_valid(robot)
    robot.send("goal", goal(frame="world"))
    reason = "/goal: frame 'world', the port's is 'base_link'"
    robot.spin_until(lambda: robot.dropped(reason) >= 5, "the goal in the wrong frame counted", node)
    assert robot.commands == []
    robot.send("goal", goal())
    robot.spin_until(lambda: len(robot.commands) >= 3, "commands once the goal is in base_link", node)
    np.testing.assert_allclose(robot.commands[-1], expected_command(), atol=1e-6)


def test_nan_joint_positions_are_dropped_and_nothing_is_computed_from_them(start_node, driver):
    node = start_node(str(AGENT), "--remap", "dt:=dt")
    node.wait_ready()
    robot = driver()
    drive_valid(robot)
    robot.spin_until(lambda: len(robot.commands) >= 3, "commands from a valid joint state", node)
    valid = robot.commands[-1]
    robot.commands.clear()
    bad = Q.copy()
    bad[3] = math.nan
    robot.send("joint_states", joint_state(JOINTS, bad, QD))
    robot.spin_until(lambda: robot.dropped("/joint_states: NaN or infinite values") >= 10
                     and robot.state.startswith("stale"), "the NaN joint states dropped", node)
    # what the node sent after the switch: the last valid observation's command, then the safe stop
    assert robot.commands and all(np.allclose(c, valid, atol=1e-6) or not c.any() for c in robot.commands)
    assert not robot.commands[-1].any()


def test_stale_joint_states_stop_the_commands_after_one_zero_command(start_node, driver):
    node = start_node(str(AGENT), "--remap", "dt:=dt")
    ready = node.wait_ready()
    assert ready.endswith("at 40 Hz")
    robot = driver()
    drive_valid(robot)
    robot.spin_until(lambda: len(robot.commands) >= 3 and np.abs(robot.commands[-1]).max() > 0,
                     "commands from fresh joint states", node)
    robot.silence("joint_states")
    robot.spin_for(0.5)  # past the last joint state's 75 ms, and past a report from before the silence
    robot.spin_until(lambda: robot.state.startswith("stale: /joint_states") and robot.dropped("older than 75 ms") >= 1,
                     "the node to find the joint states stale", node)
    sent = len(robot.commands)
    robot.spin_for(1.0)  # a second of goals and dt with no joint states: nothing more may come
    assert len(robot.commands) == sent and not robot.commands[-1].any() and robot.commands[-2].any()
    robot.send("joint_states", ordered())
    robot.spin_until(lambda: len(robot.commands) > sent and robot.commands[-1].any(), "commands again", node)


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_stops_the_node_after_a_zero_command_and_it_exits_0(start_node, driver, how):
    node = start_node(str(AGENT), "--remap", "dt:=dt", "--stale-after", "10")
    node.wait_ready()
    robot = driver()
    drive_valid(robot)
    robot.spin_until(lambda: len(robot.commands) >= 3, "commands", node)
    assert robot.commands[-1].any()
    assert node.stop(how) == 0, node.output()
    robot.spin_until(lambda: not robot.commands[-1].any(), "the zero command", node)
    robot.spin_for(0.5)
    assert not robot.commands[-1].any() and "Traceback" not in node.output()


# ---- the IK module, a namespace, remaps, the event-driven step ----------------------------------
def test_the_ik_module_runs_as_a_node_behind_a_best_effort_driver_on_a_remapped_topic(start_node, driver):
    from agentpkg.runtime.logic.ik import IKController

    robot_file = ROOT / "runtime" / "robots" / "descriptions" / "ur5e" / "robot.toml"
    node = start_node("ik", "--robot", str(robot_file), "--remap", "joint_states:=/ur/joint_states",
                      "--stale-after", "10")
    assert node.wait_ready().startswith("ik (ur5e) as ROS 2 node /ik: joint_positions + joint_velocities <- "
                                        "/ur/joint_states (sensor_msgs/msg/JointState), goal <- /goal")
    robot = driver(joint_qos=ReliabilityPolicy.BEST_EFFORT)
    robot.send("/ur/joint_states", shuffled_with_extras())
    robot.send("goal", goal())
    robot.spin_until(lambda: len(robot.commands) >= 3, "the IK node's commands", node)
    expected = IKController(UR5E).act({"joint_positions": Q.astype(np.float32), "goal": GOAL.astype(np.float32)})
    np.testing.assert_allclose(robot.commands[-1], expected, atol=1e-5)


def test_an_event_driven_node_in_a_namespace_answers_each_joint_state_on_its_remapped_topics(start_node, driver):
    node = start_node(str(AGENT), "--namespace", "arm1", "--remap", "goal:=target", "--remap", "dt:=/shared/dt",
                      "--event-driven", "--stale-after", "10")
    assert node.wait_ready() == (
        "low_reach_ur5e@1.1.1 as ROS 2 node /arm1/low_reach_ur5e: joint_positions + joint_velocities <- "
        "/arm1/joint_states (sensor_msgs/msg/JointState), dt <- /shared/dt (std_msgs/msg/Float32MultiArray), "
        "goal <- /arm1/target (geometry_msgs/msg/PointStamped), tcp_position + tcp_z_axis = forward kinematics of the "
        "ur5e; joint_velocity_targets -> /arm1/forward_velocity_controller/commands (std_msgs/msg/Float64MultiArray) "
        "on each message on /arm1/joint_states")
    robot = driver(namespace="/arm1")
    robot.send("target", goal())
    robot.send("/shared/dt", dt_message())
    robot.send("joint_states", ordered())
    robot.spin_until(lambda: len(robot.commands) >= 10, "commands", node)
    np.testing.assert_allclose(robot.commands[-1], expected_command(), atol=1e-6)
    robot.silence("joint_states")
    robot.spin_for(0.5)
    sent = len(robot.commands)
    robot.spin_for(0.5)
    assert len(robot.commands) == sent  # no joint states, no commands: the timer does not step
    for i in range(1, 6):
        robot.publishers["joint_states"].publish(ordered())
        robot.spin_until(lambda: len(robot.commands) >= sent + i, f"the answer to joint state {i}", node)
    robot.spin_for(0.5)
    assert len(robot.commands) == sent + 5


# ---- the page and the tables it shows ---------------------------------------------------------------
def console_blocks(page: str) -> list[tuple[str, list[str]]]:
    """(command, the lines shown after it) for each console block of `page` not marked illustrative."""
    blocks, lines = [], page.splitlines()
    for i, line in enumerate(lines):
        if line.strip() == "```console" and not (i and "illustrative:" in lines[i - 1]):
            end = lines.index("```", i + 1)
            body = lines[i + 1:end]
            blocks.append((body[0].removeprefix("$ "), body[1:]))
    return blocks


def test_the_commands_docs_ros2_node_md_shows_print_what_it_shows(start_node, ros_domain):  # noqa: F811
    publish_agent()
    # the page's `runtime ros2 node AGENT` commands (the others are run by the tests of their own parts)
    blocks = [(command, shown) for command, shown in console_blocks(DOC.read_text(encoding="utf-8"))
              if command.startswith("runtime ros2 node ") and "--stack" not in command]
    assert [command for command, _ in blocks] == [
        "runtime ros2 node low_reach_ur5e@1.1.1", "runtime ros2 node ik --robot ur5e --remap jointstates:=/x "
                                                  "--stale-after 0.01"]
    for command, shown in blocks:
        args = command.split()[3:]
        if shown[0].startswith("error:"):
            result = subprocess.run([RUNTIME, "ros2", "node", *args], env=child_env(ros_domain),
                                    capture_output=True, text=True, timeout=DEADLINE_S)
            assert (result.returncode, result.stderr.splitlines()) == (2, shown)
        else:
            node = start_node(*args)
            assert [node.wait_ready()] == shown
            assert node.stop(signal.SIGINT) == 0


def test_the_mapping_table_docs_ros2_node_md_shows_is_the_message_table():
    page = DOC.read_text(encoding="utf-8")
    start = page.index("<!-- mapping table: generated from runtime.ros2.messages.table() -->")
    shown = page[start:page.index("<!-- end of the mapping table -->")].splitlines()[3:]
    assert shown == [f"| {' | '.join(row)} |" for row in messages.table()]


def test_every_computed_input_is_one_the_physics_world_publishes_for_a_robot():
    from agentpkg.runtime.robots.reach_policy import reach_ports
    from agentpkg.runtime.ros2.computed import COMPUTED
    from agentpkg.runtime.worlds.pybullet_world import ROBOT_STATE

    published = {port["name"]: port for port in reach_ports(UR5E) if port["name"] in ROBOT_STATE}
    assert COMPUTED and set(COMPUTED) <= set(published)
    for name, entry in COMPUTED.items():
        assert entry.port_type == published[name]["type"] and entry.frame == published[name].get("frame")


@pytest.mark.parametrize("robot", ["ur5e", "panda", "xarm6"])
def test_the_node_s_one_pose_fk_is_the_robot_file_s_fk(robot):
    from agentpkg.runtime.ros2.computed import tcp_pose

    model = get_robot(robot)
    for q in np.random.default_rng(0).uniform(model.lower, model.upper, (50, model.dof)):
        position, rotation = model.fk(q)
        fast_position, fast_rotation = tcp_pose(model, q)
        np.testing.assert_allclose(fast_position, position, atol=1e-12)
        np.testing.assert_allclose(fast_rotation, rotation, atol=1e-12)
