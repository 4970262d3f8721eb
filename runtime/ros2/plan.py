"""Which of an agent's ports a ROS 2 node subscribes, computes or publishes, and on which topics.

`plan_node(spec, remaps)` makes the plan and checks it before any ROS 2 node exists: every port
has a usable message (`messages.mapping_for`, the message package importable), the embodiment is
the robot file's arm (that joint ports name the embodiment's joints, in order, the manifest's own
checks say), a stamped input declares the frame its messages must carry, every
`--remap PORT:=TOPIC` names a port (or `joint_states`) and a valid topic, no topic carries two
message types or gives two ports the same values, the node's name, namespace and `--stale-after`
are valid. Each check is a small function returning `Problem`s; `plan_node` raises one
`InterfaceMismatch` listing all of them (`runtime ros2 node` prints it and exits 2).

Topics: a port whose message has a conventional robot-side topic (`Mapping.topic`: the driver's
`joint_states`, ros2_control's `forward_velocity_controller/commands`) uses it, any other port the
port's name; all are relative, so the node's namespace prefixes them. An input the robot file
determines (`computed.py`) is computed unless a remap names it, which subscribes it instead.
"""
from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass
from typing import TYPE_CHECKING

from agentpkg.manifests.errors import InterfaceMismatch, did_you_mean
from agentpkg.manifests.problems import Problem, Where
from agentpkg.runtime.ros2.computed import ComputedInput, computed_for
from agentpkg.runtime.ros2.messages import Mapping, mapping_for, message_class

if TYPE_CHECKING:
    from agentpkg.manifests.ports import Port
    from agentpkg.runtime.robots.models import RobotModel

JOINT_STATES = "joint_states"  # the remap name of the JointState topic, whichever ports it carries
REMAP = ":="
STALE_PERIODS = 3  # an observation older than this many periods of the agent's rate is stale
# Messages whose header carries a frame that `decode` checks against the port's (messages.py)
STAMPED = {"geometry_msgs/msg/PointStamped", "geometry_msgs/msg/Vector3Stamped",
           "geometry_msgs/msg/QuaternionStamped", "sensor_msgs/msg/Image"}


@dataclass(frozen=True)
class NodeSpec:
    """What a node runs, whatever it is (an agent's policy, the IK module): its ports, rate and robot."""

    label: str  # "low_reach_ur5e@1.1.1", "ik (ur5e)"
    name: str  # the default ROS 2 node name
    inputs: tuple[Port, ...]
    action: Port
    rate_hz: float
    robot: str | None = None  # the embodiment's robot name
    joints: tuple[str, ...] | None = None  # the embodiment's joints, in order
    model: RobotModel | None = None  # the robot file's model (the embodiment's robot, or --robot)


@dataclass(frozen=True)
class Subscribed:
    """One subscription: a topic, its message, and the input ports it fills."""

    topic: str
    message: str
    ports: tuple[Port, ...]
    mappings: tuple[Mapping, ...]

    @property
    def sensor(self) -> bool:
        """Measurements (observations) go stale and take sensor-data QoS; goals are held (node docstring)."""
        return all(port.role == "observation" for port in self.ports)


@dataclass(frozen=True)
class Published:
    topic: str
    message: str
    port: Port
    mapping: Mapping


@dataclass(frozen=True)
class TopicPlan:
    spec: NodeSpec
    subscribed: list[Subscribed]
    computed: list[tuple[Port, ComputedInput]]
    published: Published
    stale_after_s: float


# ---- the checks -------------------------------------------------------------------------------
def parse_remaps(remaps: list[str], names: list[str]) -> tuple[dict[str, str], list[Problem]]:
    """{name: topic} from `PORT:=TOPIC` strings; every malformed one, unknown name or bad topic a problem."""
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.validate_topic_name import validate_topic_name  # rclpy's own rules, without a node

    found: dict[str, str] = {}
    problems: list[Problem] = []
    for text in remaps:
        where = Where(field=("--remap",), label=f"--remap {text}")
        name, sep, topic = text.partition(REMAP)
        if not sep or not name or not topic:
            example = text.replace("=", ":=", 1) if "=" in text and not sep else f"{names[0]}:=/my/{names[0]}"
            problems.append(Problem(where, "is not PORT:=TOPIC.", f"Write it as --remap {example}."))
            continue
        if name not in names:
            problems.append(Problem(Where(port=name, label=where.label), f"'{name}' is not a port of this node"
                                    f"{did_you_mean(name, names)}.", f"Remappable: {', '.join(names)}."))
            continue
        if name in found:
            problems.append(Problem(Where(port=name, label=where.label),
                                    f"'{name}' is remapped twice (also to '{found[name]}').", "Give one --remap per port."))
            continue
        try:
            validate_topic_name(topic)
        except InvalidTopicNameException as error:
            reason = str(error).splitlines()[0].removeprefix("Invalid topic name: ").rstrip(":")
            problems.append(Problem(Where(port=name, label=where.label), f"'{topic}' is not a topic name: {reason}.",
                                    "A topic is letters, digits, _ and / (relative, or absolute from /)."))
            continue
        found[name] = topic
    return found, problems


def check_embodiment(spec: NodeSpec) -> list[Problem]:
    """The robot file is the embodiment's arm: the same robot, the same joints in the same order."""
    model = spec.model
    if model is None or spec.robot is None:
        return []
    where = Where(field=("--robot",), label="--robot")
    if spec.robot != model.name:
        return [Problem(where, f"{spec.label} drives a {spec.robot} ({len(spec.joints or ())} joints), but the robot "
                               f"file is the {model.name}'s ({model.dof} joints).",
                        f"Use --robot {spec.robot} (or its robot.toml), or an agent built for the {model.name}.")]
    if spec.joints is not None and list(spec.joints) != list(model.arm_joints):
        return [Problem(where, f"{spec.label}'s embodiment joints {list(spec.joints)} differ from the {model.name} "
                               f"robot file's {list(model.arm_joints)}.",
                        "Give the robot file the agent was trained on.")]
    return []


def _mapping(port: Port) -> Mapping | Problem:
    try:
        mapping = mapping_for(port)
    except KeyError:
        return Problem(Where(port=port.name, label=port.name),
                             f"no ROS 2 message carries a {port.type} port of dtype {port.dtype}.",
                             "Register one (runtime.ros2.messages.register_mapping), or run the agent in a stack.")
    try:
        message_class(mapping.message)
    except (ImportError, AttributeError):
        package = mapping.message.split("/")[0]
        return Problem(Where(port=port.name, label=port.name),
                             f"its message {mapping.message} is not installed (no Python package '{package}').",
                             f"Install ROS 2's {package} (ros-jazzy-{package.replace('_', '-')}, or your ROS 2's).")
    return mapping


def check_frames(subscribed: list[Subscribed]) -> list[Problem]:
    """A stamped input declares its frame: without one, a message in any frame would pass for it."""
    return [Problem(Where(port=port.name, label=port.name),
                    f"its messages ({sub.message}) carry a frame_id, but the port declares no frame to check it "
                    "against.", "Declare the frame on the port in the agent's manifest (e.g. frame = \"base_link\") "
                    "and pack it again.")
            for sub in subscribed for port in sub.ports if sub.message in STAMPED and port.frame is None]


def check_topics(subscribed: list[Subscribed], published: Published | None) -> list[Problem]:
    """One message type per topic, one port per message field, and the node does not listen to what it publishes."""
    problems = []
    for sub in subscribed:
        if published is not None and sub.topic == published.topic:
            problems.append(Problem(Where(port=sub.ports[0].name, label=sub.ports[0].name),
                                    f"is subscribed on '{sub.topic}', where the node publishes "
                                    f"{published.port.name}.", "--remap one of them to another topic."))
    for sub in subscribed:
        for i, mapping in enumerate(sub.mappings):
            twins = [port.name for port, other in zip(sub.ports, sub.mappings) if other is mapping]
            if len(twins) > 1 and sub.mappings.index(mapping) == i:
                problems.append(Problem(Where(port=twins[0], label=f"topic '{sub.topic}'"),
                                        f"would give {' and '.join(twins)} the same values (one {sub.message} "
                                        "each).", "--remap all but one of them to a topic of its own."))
    by_topic = defaultdict(list)
    for sub in subscribed:
        by_topic[sub.topic].append(sub)
    for topic, subs in by_topic.items():
        if len(subs) > 1:
            shown = ", ".join(f"{'+'.join(p.name for p in s.ports)} ({s.message})" for s in subs)
            problems.append(Problem(Where(label=f"topic '{topic}'"), f"would carry two message types: {shown}.",
                                    "--remap one of these ports to a topic of its own."))
    return problems


def check_names(node_name: str, namespace: str) -> list[Problem]:
    """The node's name and namespace by rclpy's own rules (checked without a node)."""
    from rclpy.exceptions import InvalidNamespaceException, InvalidNodeNameException
    from rclpy.validate_namespace import validate_namespace
    from rclpy.validate_node_name import validate_node_name

    problems = []
    for option, value, validate, error in (("--name", node_name, validate_node_name, InvalidNodeNameException),
                                           ("--namespace", namespace, validate_namespace, InvalidNamespaceException)):
        if option == "--namespace" and value in ("", "/"):
            continue
        try:
            validate(value)
        except error as bad:
            reason = str(bad).splitlines()[0].partition(": ")[2].rstrip(":")
            problems.append(Problem(Where(field=(option,), label=option), f"'{value}' is not valid: {reason}.",
                                    "Use letters, digits and _ (and / between a namespace's parts)."))
    return problems


def check_stale_after(seconds: float, rate_hz: float) -> list[Problem]:
    period = 1.0 / rate_hz
    if not math.isfinite(seconds) or seconds < period:
        return [Problem(Where(field=("--stale-after",), label="--stale-after"),
                        f"{seconds:g} s is shorter than one period of the node's {rate_hz:g} Hz ({period:g} s).",
                        f"Give at least {period:g} s (the default is {STALE_PERIODS} periods: "
                        f"{STALE_PERIODS * period:g} s).")]
    return []


# ---- the plan -----------------------------------------------------------------------------------
def _topic_of(port: Port, mapping: Mapping, remaps: dict[str, str]) -> str:
    if port.name in remaps:
        return remaps[port.name]
    if mapping.message == "sensor_msgs/msg/JointState" and JOINT_STATES in remaps:
        return remaps[JOINT_STATES]
    return mapping.topic if mapping.topic is not None and port.role != "goal" else port.name


def plan_node(spec: NodeSpec, remaps: list[str], stale_after_s: float | None = None, node_name: str | None = None,
              namespace: str = "") -> TopicPlan:
    """The checked plan, or `InterfaceMismatch` with every problem found (the node's name and namespace too)."""
    inputs = {port.name: port for port in spec.inputs}
    names = [*inputs, spec.action.name]
    if any(_message_of(port) == "sensor_msgs/msg/JointState" for port in spec.inputs):
        names.append(JOINT_STATES)
    topics, problems = parse_remaps(remaps, names)
    problems += check_names(node_name or spec.name, namespace) + check_embodiment(spec)
    stale = STALE_PERIODS / spec.rate_hz if stale_after_s is None else stale_after_s
    problems += check_stale_after(stale, spec.rate_hz)
    computed: list[tuple[Port, ComputedInput]] = []
    grouped: dict[tuple[str, str], list[tuple[Port, Mapping]]] = defaultdict(list)
    for port in spec.inputs:
        entry = None if port.name in topics else computed_for(port, inputs, spec.model)
        if entry is not None:
            computed.append((port, entry))
            continue
        found = _mapping(port)
        if isinstance(found, Problem):
            problems.append(found)
            continue
        grouped[(_topic_of(port, found, topics), found.message)].append((port, found))
    subscribed = [Subscribed(topic, message, tuple(p for p, _ in entries), tuple(m for _, m in entries))
                  for (topic, message), entries in grouped.items()]
    found = _mapping(spec.action)
    published = None
    if isinstance(found, Problem):
        problems.append(found)
    else:
        published = Published(_topic_of(spec.action, found, topics), found.message, spec.action, found)
    problems += check_frames(subscribed) + check_topics(subscribed, published)
    if problems or published is None:
        raise InterfaceMismatch(f"{spec.label} cannot run as a ROS 2 node ({len(problems)} "
                                f"problem{'s' if len(problems) != 1 else ''}):", problems=problems)
    return TopicPlan(spec, subscribed, computed, published, stale)


def _message_of(port: Port) -> str | None:
    """The port's message type, or None where it has none (reported by `_mapping`)."""
    try:
        return mapping_for(port).message
    except KeyError:
        return None


def startup_line(plan: TopicPlan, node: str, resolved: dict[str, str], trigger: str | None = None) -> str:
    """What the node prints on stdout once it is ready: its whole mapping, with the topics as resolved
    (`resolved`: plan topic -> full name, the namespace applied); `trigger`: the topic whose messages
    each start a step, when the node is event-driven rather than on its timer."""
    parts = [f"{' + '.join(p.name for p in sub.ports)} <- {resolved.get(sub.topic, sub.topic)} ({sub.message})"
             for sub in plan.subscribed]
    by_source: dict[str, list[str]] = defaultdict(list)
    for port, entry in plan.computed:
        by_source[entry.source].append(port.name)
    model = plan.spec.model
    for source, names in by_source.items():
        of = f" of the {model.name}" if source == "forward kinematics" and model is not None else ""
        parts.append(f"{' + '.join(names)} = {source}{of}")
    out = plan.published
    when = f"on each message on {resolved.get(trigger, trigger)}" if trigger else f"at {plan.spec.rate_hz:g} Hz"
    return (f"{plan.spec.label} as ROS 2 node {node}: {', '.join(parts)}; "
            f"{out.port.name} -> {resolved.get(out.topic, out.topic)} ({out.message}) {when}")
