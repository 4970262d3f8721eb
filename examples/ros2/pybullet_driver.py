"""A simulated arm behind the topics of a ros2_control arm: PyBullet in real time, plain rclpy.

This program stands in for a robot driver that is not ours. It imports nothing of agentpkg (only
rclpy, the standard messages, pybullet and numpy), and offers what a ros2_control arm with a
`joint_state_broadcaster` and a `forward_velocity_controller` offers:

- `joint_states` (sensor_msgs/JointState): every movable joint of the URDF, fingers included, in
  the URDF's own order (PyBullet's joint indices), with positions, velocities, efforts and a header
  stamp, at `--rate` Hz (default 100);
- `forward_velocity_controller/commands` (std_msgs/Float64MultiArray): one velocity target (rad/s
  or m/s) per controller joint, in the order `--joints` gives, which need not be the URDF's. A
  command of the wrong length, or with a NaN or infinite value, is refused with a log line and
  changes nothing. Targets are clipped to the URDF's velocity limits; each joint's motor force is
  its URDF effort limit.

Physics runs at 240 Hz, paced to the wall clock; the base is fixed, gravity is on. Joints that are
not commanded (grippers) hold their initial positions. The watchdog: when no valid command has
arrived for `--watchdog` seconds (default 0.5), the controller joints' velocity targets are set to
zero and a log line says so, as a real driver stops an arm whose controller went silent; the next
valid command moves it again.

Topic names are relative: `--namespace NS` (or rclpy's `--ros-args -r __ns:=/NS`) prefixes both,
and `--ros-args -r joint_states:=...` remaps one. QoS is ros2_control's: reliable, volatile, keep
the last 10. SIGINT or SIGTERM zero the targets and exit cleanly.

The project's arms are data files (`runtime robot list`); `runtime robot check NAME --json` gives
the URDF path (`urdf`), the controller's joints in order (`joints`) and the ready pose (`ready`).
For the UR5e, from the repository root:

    python examples/ros2/pybullet_driver.py \\
        --urdf runtime/robots/descriptions/ur5e/ur5e_2f85.urdf \\
        --joints shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,wrist_3_joint \\
        --initial shoulder_lift_joint=-1.5708,elbow_joint=1.5708,wrist_1_joint=-1.5708,wrist_2_joint=-1.5708

`--urdf pybullet_data:franka_panda/panda.urdf` names a file of the pybullet_data package (the
Panda's and the xArm6's URDFs), as the robot files do. `--gui` opens PyBullet's window.
"""
from __future__ import annotations

import argparse
import math
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

PHYSICS_HZ = 240.0
MAX_CATCH_UP_S = 0.1  # behind the wall clock by more than this, physics skips ahead instead of bursting
QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)  # ros2_control's SystemDefaultsQoS


class DriverError(Exception):
    """A bad argument: the message says which and how to fix it."""


def urdf_path(text: str) -> Path:
    """`PATH`, or `pybullet_data:RELATIVE` for a file of the pybullet_data package."""
    prefix = "pybullet_data:"
    path = Path(pybullet_data.getDataPath()) / text[len(prefix):] if text.startswith(prefix) else Path(text)
    if not path.is_file():
        raise DriverError(f"--urdf {text}: no such file")
    return path


def parse_initial(text: str) -> dict[str, float]:
    """`NAME=VALUE,NAME=VALUE` -> {name: value}."""
    found = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        name, sep, value = item.partition("=")
        try:
            number = float(value)
        except ValueError:
            number = math.nan
        if not sep or not name or not math.isfinite(number):
            raise DriverError(f"--initial: '{item}' is not NAME=NUMBER")
        found[name.strip()] = number
    return found


class Arm:
    """The PyBullet side: one fixed-base URDF, velocity-controlled controller joints, the others held."""

    def __init__(self, urdf: Path, joints: list[str], initial: dict[str, float], gui: bool = False):
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        c = self.client
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(1.0 / PHYSICS_HZ, physicsClientId=c)
        self.body = p.loadURDF(str(urdf), useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
        index, effort, speed = {}, {}, {}
        for j in range(p.getNumJoints(self.body, physicsClientId=c)):
            info = p.getJointInfo(self.body, j, physicsClientId=c)
            if info[2] in (p.JOINT_REVOLUTE, p.JOINT_PRISMATIC):
                name = info[1].decode()
                index[name], effort[name], speed[name] = j, float(info[10]), float(info[11])
        self.names = list(index)  # every movable joint, in the URDF's order: what joint_states carries
        self.indices = [index[n] for n in self.names]
        for what, names in (("--joints", joints), ("--initial", list(initial))):
            unknown = [n for n in names if n not in index]
            if unknown:
                raise DriverError(f"{what}: {', '.join(unknown)} not a movable joint of {urdf.name}; "
                                  f"its joints: {', '.join(self.names)}")
        if len(set(joints)) != len(joints) or not joints:
            raise DriverError(f"--joints: give each controller joint once, not {','.join(joints)}")
        self.controlled = [index[n] for n in joints]
        self.limits = np.array([speed[n] if speed[n] > 0 else np.inf for n in joints])
        self.forces = [effort[n] if effort[n] > 0 else 1000.0 for n in joints]
        for name in self.names:
            p.resetJointState(self.body, index[name], initial.get(name, 0.0), 0.0, physicsClientId=c)
        held = [n for n in self.names if n not in joints]
        if held:
            p.setJointMotorControlArray(self.body, [index[n] for n in held], p.POSITION_CONTROL,
                                        targetPositions=[initial.get(n, 0.0) for n in held],
                                        forces=[effort[n] if effort[n] > 0 else 100.0 for n in held], physicsClientId=c)
        self.command(np.zeros(len(joints)))

    def command(self, velocities: np.ndarray) -> None:
        targets = np.clip(velocities, -self.limits, self.limits).tolist()
        p.setJointMotorControlArray(self.body, self.controlled, p.VELOCITY_CONTROL, targetVelocities=targets,
                                    forces=self.forces, physicsClientId=self.client)

    def step(self) -> None:
        p.stepSimulation(physicsClientId=self.client)

    def read(self) -> tuple[list[float], list[float], list[float]]:
        states = p.getJointStates(self.body, self.indices, physicsClientId=self.client)
        return [s[0] for s in states], [s[1] for s in states], [s[3] for s in states]

    def close(self) -> None:
        if p.isConnected(self.client):
            p.disconnect(self.client)


class Driver(Node):
    """The ROS side: joint_states out, velocity commands in, the watchdog."""

    def __init__(self, arm: Arm, joints: list[str], rate_hz: float, watchdog_s: float, namespace: str = ""):
        super().__init__("pybullet_driver", namespace=namespace)
        self.arm, self.joints, self.watchdog_s = arm, joints, watchdog_s
        self.publish_every = 1.0 / rate_hz
        self.states = self.create_publisher(JointState, "joint_states", QOS)
        self.create_subscription(Float64MultiArray, "forward_velocity_controller/commands", self.on_command, QOS)
        self.last_command = -math.inf  # monotonic seconds of the last valid command
        self.moving = False  # a non-stale command is in force
        self.refused = 0

    def on_command(self, msg: Float64MultiArray) -> None:
        values = np.asarray(msg.data, dtype=np.float64)
        if values.shape != (len(self.joints),) or not np.all(np.isfinite(values)):
            self.refused += 1
            why = (f"{values.size} values for {len(self.joints)} joints ({', '.join(self.joints)})"
                   if values.shape != (len(self.joints),) else "a NaN or infinite value")
            self.get_logger().warning(f"command refused: {why} ({self.refused} refused so far)")
            return
        self.arm.command(values)
        self.last_command = time.monotonic()
        if not self.moving:
            self.get_logger().info("commands arriving: following them")
        self.moving = True

    def check_watchdog(self, now: float) -> None:
        if self.moving and now - self.last_command > self.watchdog_s:
            self.arm.command(np.zeros(len(self.joints)))
            self.moving = False
            self.get_logger().warning(f"no command for {self.watchdog_s:g} s: velocities zeroed")

    def publish_state(self) -> None:
        positions, velocities, efforts = self.arm.read()
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name, msg.position, msg.velocity, msg.effort = self.arm.names, positions, velocities, efforts
        self.states.publish(msg)


def run(driver: Driver, stopping: list[bool]) -> None:
    """Physics steps on the wall clock's 240 Hz ticks; between them, ROS callbacks."""
    executor = SingleThreadedExecutor(context=driver.context)
    executor.add_node(driver)
    dt = 1.0 / PHYSICS_HZ
    next_step = next_publish = time.monotonic()
    skipped = 0
    while not stopping:
        now = time.monotonic()
        if now < next_step:
            executor.spin_once(timeout_sec=next_step - now)
            continue
        if now - next_step > MAX_CATCH_UP_S:
            missed = int((now - next_step) / dt)
            next_step += missed * dt
            next_publish = max(next_publish, next_step)
            skipped += missed
            driver.get_logger().warning(f"physics fell behind the wall clock: {missed} steps skipped "
                                        f"({skipped} in all)", throttle_duration_sec=5.0)
        driver.check_watchdog(now)
        driver.arm.step()
        next_step += dt
        if next_step >= next_publish:
            driver.publish_state()
            next_publish += driver.publish_every
    executor.remove_node(driver)


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog="See the module docstring.")
    parser.add_argument("--urdf", required=True, help="the arm's URDF: a path, or pybullet_data:RELATIVE_PATH")
    parser.add_argument("--joints", required=True, help="the velocity controller's joints, comma-separated, in its order")
    parser.add_argument("--initial", default="", help="start positions, NAME=VALUE,... (others start at 0)")
    parser.add_argument("--rate", type=float, default=100.0, help="joint_states rate in Hz (default 100)")
    parser.add_argument("--watchdog", type=float, default=0.5,
                        help="seconds without a command before velocities are zeroed (default 0.5)")
    parser.add_argument("--namespace", default="", help="a namespace for both topics")
    parser.add_argument("--gui", action="store_true", help="open PyBullet's window")
    args = parser.parse_args(argv)
    if not (0 < args.rate <= PHYSICS_HZ):
        parser.error(f"--rate must be in (0, {PHYSICS_HZ:g}] Hz")
    if not args.watchdog > 0:
        parser.error("--watchdog must be positive")
    return args


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    args = parse_args(remove_ros_args(argv)[1:])
    joints = [n.strip() for n in args.joints.split(",") if n.strip()]
    try:
        arm = Arm(urdf_path(args.urdf), joints, parse_initial(args.initial), gui=args.gui)
    except DriverError as error:
        print(f"pybullet_driver: {error}", file=sys.stderr)
        return 2
    stopping: list[bool] = []
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.append(True))
    driver = Driver(arm, joints, args.rate, args.watchdog, args.namespace)
    driver.get_logger().info(
        f"{len(arm.names)} joints on {driver.states.topic_name} at {args.rate:g} Hz ({', '.join(arm.names)}); "
        f"commands for {', '.join(joints)} on {driver.resolve_topic_name('forward_velocity_controller/commands')}; "
        f"physics {PHYSICS_HZ:g} Hz in real time; watchdog {args.watchdog:g} s")
    try:
        run(driver, stopping)
    finally:
        arm.command(np.zeros(len(joints)))
        driver.get_logger().info(f"stopped; {driver.refused} commands refused")
        driver.destroy_node()
        rclpy.try_shutdown()
        arm.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
