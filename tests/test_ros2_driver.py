"""The external driver (examples/ros2/pybullet_driver.py) and reach measured through its topics.

Real rclpy everywhere: the driver and the reach nodes are their own processes, in a ROS_DOMAIN_ID
of this test's own with localhost discovery (tests/ros2_env.py). Nothing waits on a fixed sleep:
each step waits for a condition with a generous deadline, so a loaded machine is slower, not red.
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from agentpkg.runtime.robots import get_robot
from tests.ros2_env import child_env, ros_domain  # noqa: F401  (the fixture)

rclpy = pytest.importorskip("rclpy")
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
DRIVER = ROOT / "examples" / "ros2" / "pybullet_driver.py"
RUNTIME = str(Path(sys.executable).parent / "runtime")
DEADLINE_S = 60.0  # what "eventually" means here: minutes of slack on a loaded two-core machine


def driver_args(robot: str, joints: list[str] | None = None) -> list[str]:
    """The driver's command line for a shipped robot: its URDF, controller joints and ready pose."""
    model = get_robot(robot)
    joints = list(model.arm_joints) if joints is None else joints
    initial = ",".join(f"{n}={v}" for n, v in zip(model.arm_joints, model.ready.tolist()))
    return [sys.executable, str(DRIVER), "--urdf", str(model.urdf), "--joints", ",".join(joints), "--initial", initial]


def urdf_movable_joints(urdf: Path) -> list[str]:
    client = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(urdf), useFixedBase=True, physicsClientId=client)
        infos = [p.getJointInfo(body, j, physicsClientId=client) for j in range(p.getNumJoints(body, physicsClientId=client))]
        return [i[1].decode() for i in infos if i[2] in (p.JOINT_REVOLUTE, p.JOINT_PRISMATIC)]
    finally:
        p.disconnect(client)


class Process:
    """A child process whose output goes to a file the test can wait on."""

    def __init__(self, args: list[str], domain: int, log: Path):
        self.log = log
        env = {**child_env(domain), "PYTHONUNBUFFERED": "1", "RCUTILS_LOGGING_BUFFERED_STREAM": "0"}
        with open(log, "wb") as out:
            self.popen = subprocess.Popen(args, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT)

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def wait_for_line(self, words: str, deadline_s: float = DEADLINE_S) -> None:
        end = time.monotonic() + deadline_s
        while words not in self.text():
            assert self.popen.poll() is None or words in self.text(), f"exited {self.popen.returncode}:\n{self.text()}"
            assert time.monotonic() < end, f"no '{words}' in:\n{self.text()}"
            time.sleep(0.05)

    def stop(self) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
        try:
            return self.popen.wait(timeout=DEADLINE_S)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            raise


class Arm:
    """The test's side of the driver's topics: the latest JointState, and commands to send."""

    def __init__(self):
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("test_arm", context=self.context)
        self.states: list[JointState] = []
        self.node.create_subscription(JointState, "/joint_states", self.states.append, 10)
        self.commands = self.node.create_publisher(Float64MultiArray, "/forward_velocity_controller/commands", 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()

    def spin_until(self, done, what: str, deadline_s: float = DEADLINE_S, command: list[float] | None = None):
        """Spins (sending `command` on every pass, as a controller would) until `done()`."""
        end = time.monotonic() + deadline_s
        while not done():
            assert time.monotonic() < end, f"never: {what}"
            if command is not None:
                self.commands.publish(Float64MultiArray(data=command))
            self.executor.spin_once(timeout_sec=0.02)

    def position(self, joint: str) -> float:
        msg = self.states[-1]
        return msg.position[list(msg.name).index(joint)]

    def velocity(self, joint: str) -> float:
        msg = self.states[-1]
        return msg.velocity[list(msg.name).index(joint)]


@pytest.fixture
def arm(ros_domain):
    probe = Arm()
    yield probe
    probe.close()


def test_driver_publishes_every_joint_in_its_urdf_order_and_follows_commands_in_the_controllers(arm, ros_domain, tmp_path):
    model = get_robot("ur5e")
    controller = list(reversed(model.arm_joints))  # another order than the URDF's
    driver = Process(driver_args("ur5e", controller), ros_domain, tmp_path / "driver.log")
    try:
        arm.spin_until(lambda: arm.states, "a JointState on /joint_states")
        assert list(arm.states[-1].name) == urdf_movable_joints(model.urdf)
        assert set(model.finger_joints) <= set(arm.states[-1].name)
        assert np.allclose([arm.position(n) for n in model.arm_joints], model.ready, atol=0.01)
        start = {n: arm.position(n) for n in model.arm_joints}
        command = [0.0] * len(controller)
        command[controller.index("shoulder_pan_joint")] = 0.5  # the last of the controller's, the URDF's first
        arm.spin_until(lambda: arm.position("shoulder_pan_joint") > start["shoulder_pan_joint"] + 0.2,
                       "shoulder_pan_joint turning", command=command)
        assert arm.velocity("shoulder_pan_joint") == pytest.approx(0.5, abs=0.05)
        for name in model.arm_joints[1:]:
            assert arm.position(name) == pytest.approx(start[name], abs=0.02), name
        stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in arm.states]
        assert stamps[0] > 0 and all(b >= a for a, b in zip(stamps, stamps[1:]))
    finally:
        assert driver.stop() == 0, driver.text()
    assert "stopped; 0 commands refused" in driver.text()


def test_driver_refuses_a_command_of_the_wrong_length_and_its_watchdog_stops_a_silent_controller(arm, ros_domain, tmp_path):
    driver = Process(driver_args("ur5e"), ros_domain, tmp_path / "driver.log")
    try:
        arm.spin_until(lambda: arm.states, "a JointState on /joint_states")
        start = arm.position("wrist_3_joint")
        # moving proves the driver matched this publisher too (discovery is per side): a single
        # message sent after this arrives
        arm.spin_until(lambda: arm.velocity("wrist_3_joint") > 0.4, "wrist_3_joint moving",
                       command=[0.0, 0.0, 0.0, 0.0, 0.0, 0.5])
        arm.commands.publish(Float64MultiArray(data=[1.0, 1.0]))
        driver.wait_for_line("command refused: 2 values for 6 joints (shoulder_pan_joint, shoulder_lift_joint")
        assert arm.position("wrist_3_joint") > start
        # no more commands: only the watchdog can bring the arm to rest
        arm.spin_until(lambda: abs(arm.velocity("wrist_3_joint")) < 1e-3, "wrist_3_joint at rest")
        driver.wait_for_line("no command for 0.5 s: velocities zeroed")
        resting = arm.position("wrist_3_joint")
        count = len(arm.states)
        arm.spin_until(lambda: len(arm.states) > count + 20, "20 more joint states")
        assert arm.position("wrist_3_joint") == pytest.approx(resting, abs=1e-3)
    finally:
        assert driver.stop() == 0, driver.text()
    assert "stopped; 1 commands refused" in driver.text()


def test_driver_refuses_a_joint_its_urdf_lacks_naming_the_ones_it_has(tmp_path, ros_domain):
    args = driver_args("ur5e", ["shoulder_pan_joint", "elbow"])
    out = subprocess.run(args, capture_output=True, text=True, env=child_env(ros_domain), timeout=DEADLINE_S)
    assert out.returncode == 2
    assert "--joints: elbow not a movable joint of ur5e_2f85.urdf; its joints: shoulder_pan_joint," in out.stderr


def test_reach_without_a_driver_says_what_it_waited_for(ros_domain):
    from agentpkg.manifests.errors import RuntimeFailure
    from agentpkg.runtime.ros2.reach import measure_reach

    model = get_robot("ur5e")
    with pytest.raises(RuntimeFailure) as error:
        measure_reach(model, np.zeros((1, 3)), namespace="nobody", first_state_s=0.5)
    assert str(error.value) == ("no sensor_msgs/JointState on /nobody/joint_states within 0.5 s: "
                                "is the driver running, in this ROS_DOMAIN_ID?")


def test_reach_refuses_joint_states_without_the_robots_joints(ros_domain, tmp_path):
    from agentpkg.manifests.errors import RuntimeFailure
    from agentpkg.runtime.ros2.reach import measure_reach

    driver = Process(driver_args("ur5e"), ros_domain, tmp_path / "driver.log")
    try:
        with pytest.raises(RuntimeFailure) as error:
            measure_reach(get_robot("panda"), np.zeros((1, 3)), first_state_s=DEADLINE_S)
    finally:
        assert driver.stop() == 0, driver.text()
    assert str(error.value).startswith("panda: the JointState on joint_states has no panda_joint1, panda_joint2")
    assert "(it names shoulder_pan_joint, shoulder_lift_joint," in str(error.value)
    assert "Joints are matched by name." in str(error.value)


@pytest.mark.parametrize("low, robot, namespace", [("agents/low_reach_ur5e", "ur5e", ""), ("ik", "panda", "/arm1")])
def test_ros2_reach_measures_a_reach_node_in_front_of_the_driver(low, robot, namespace, ros_domain, tmp_path):
    from agentpkg.runtime.robots.reach_eval import stacking_goals

    ns = ["--namespace", namespace] if namespace else []
    driver = Process(driver_args(robot) + ns, ros_domain, tmp_path / "driver.log")
    node = Process([RUNTIME, "ros2", "node", low, "--robot", robot, *ns], ros_domain, tmp_path / "node.log")
    report = tmp_path / "reach.json"
    try:
        out = subprocess.run([RUNTIME, "ros2", "reach", "--robot", robot, "--goals", "3", "--seed", "4", *ns,
                              "--wait", str(DEADLINE_S), "--report", str(report)],
                             capture_output=True, text=True, env=child_env(ros_domain), timeout=5 * DEADLINE_S)
        assert out.returncode == 0, out.stderr + node.text()
    finally:
        stopped = node.stop(), driver.stop()
    assert stopped == (0, 0), node.text() + driver.text()
    name = f"{namespace}/{'ik' if low == 'ik' else 'low_reach_ur5e'}"
    assert out.stdout.startswith(f"{name} on {robot} through ROS 2: 3 goals, within 5 mm ")
    result = json.loads(report.read_text())
    assert (result["robot"], result["episodes"], result["node"]) == (robot, 3, name)
    assert result["where"] == f"ROS 2 topics {namespace}/goal, {namespace}/joint_states; 3 s an episode"
    goals = stacking_goals(get_robot(robot), 3, 4).round(4).tolist()
    assert [f["goal"] for f in result["failures"]] == [goals[f["episode"]] for f in result["failures"]]
    # the arm went to each goal (from 0.2-0.5 m away); how close it got, over 100 goals, is docs/ros2.md's
    assert result["median_final_distance_m"] < 0.02
    assert "goal 3/3;" in out.stderr
