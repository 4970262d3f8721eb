"""Port types <-> standard ROS 2 messages: the mapping table of docs/ros2.md, as a registry.

Each `Mapping` says, for a port type and the roles it applies to, which standard message carries
a port of that type and how: `encode(port, value, stamp_ns)` gives the message's fields as plain
nested dicts (numpy arrays for sequences: what an rclpy message is filled from and what the MCAP
writer serializes), and `decode(port, message)` turns a received message back into the port's
value, reading attributes only, so an rclpy message and one read back from a recording decode
alike. A message that cannot be the port's value (wrong length, NaN or infinite values, another
frame, a missing joint) is refused with `BadMessage(reason)`: a node drops it and counts it under
that reason, never raises.

Types without an entry of their own travel as the std_msgs multi-array of their dtype
(`Float32MultiArray` for float32, ...), with the shape in the layout. Units follow REP 103: a
port declared in mm, cm, deg, deg/s or ms is converted to m, rad, rad/s or s on the ROS side.
A new port type registers its message with `register_mapping`, like `register_port_type`.

Imports no rclpy: `message_class` imports a message's module only when a node needs the class.
"""
from __future__ import annotations

import array
import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from agentpkg.manifests.ports import Port

# REP 103: ROS speaks SI. A port in one of these units is scaled by the factor to reach it.
TO_SI = {"mm": 1e-3, "cm": 1e-2, "deg": math.pi / 180, "deg/s": math.pi / 180, "ms": 1e-3}
SI_UNIT = {"mm": "m", "cm": "m", "deg": "rad", "deg/s": "rad/s", "ms": "s"}


class BadMessage(ValueError):
    """A received message that is not a valid value of the port: `reason` is what a node counts."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class Mapping:
    """How ports of one type (in some roles) travel on ROS 2."""

    port_type: str | None  # None: the multi-array fallback for every type without an entry
    message: str  # the ROS 2 type, e.g. "geometry_msgs/msg/PointStamped"
    fields: str  # what carries the value, for the table in docs/ros2.md
    encode: Callable[[Port, np.ndarray, int], dict]
    decode: Callable[[Port, Any], np.ndarray]
    roles: tuple[str, ...] | None = None  # None: every role
    why: str = ""
    # the robot side's conventional topic (relative) for an observation or action port: the driver's or the
    # controller's; None, and for goals (the user's own), the port's name
    topic: str | None = None


# ---- small pieces every converter shares ------------------------------------------------------
def _scale(port: Port) -> float:
    return TO_SI.get(port.unit, 1.0)


def _header(port: Port, stamp_ns: int) -> dict:
    return {"stamp": {"sec": int(stamp_ns // 1_000_000_000), "nanosec": int(stamp_ns % 1_000_000_000)},
            "frame_id": port.frame or ""}


def _finite(port: Port, values: np.ndarray) -> np.ndarray:
    if values.dtype.kind == "f" and not np.isfinite(values).all():
        raise BadMessage("NaN or infinite values")
    return values


def _as_port(port: Port, values, what: str = "values") -> np.ndarray:
    """The received numbers as the port's value: as many as the port holds, finite, in its unit and dtype."""
    array = np.asarray(values, dtype=np.float64 if np.dtype(port.dtype).kind == "f" else None).reshape(-1)
    if array.size != port.size:
        raise BadMessage(f"{array.size} {what}, the port holds {port.size}")
    _finite(port, array)
    if array.dtype.kind == "f":
        array = array / _scale(port)
    return array.astype(port.dtype).reshape(port.shape)


def _si(port: Port, value: np.ndarray) -> np.ndarray:
    flat = np.asarray(value).reshape(-1)
    return flat.astype(np.float64) * _scale(port) if flat.dtype.kind == "f" else flat


def _check_frame(port: Port, message) -> None:
    frame = message.header.frame_id
    if port.frame is not None and frame != port.frame:
        raise BadMessage(f"frame '{frame}', the port's is '{port.frame}'")


# ---- the entries ----------------------------------------------------------------------------
def _joint_state_field(field: str) -> tuple[Callable, Callable]:
    def encode(port: Port, value: np.ndarray, stamp_ns: int) -> dict:
        fields = {"header": _header(port, stamp_ns), "name": list(port.joints or ()),
                  "position": np.zeros(0), "velocity": np.zeros(0), "effort": np.zeros(0)}
        fields[field] = _si(port, value)
        return fields

    def decode(port: Port, message) -> np.ndarray:
        names = list(message.name)
        values = np.asarray(getattr(message, field), dtype=np.float64)
        if values.size != len(names):
            raise BadMessage(f"{len(names)} joint names but {values.size} {field} values")
        index = {name: i for i, name in enumerate(names)}
        if len(index) != len(names):
            raise BadMessage("a joint named twice")
        missing = [joint for joint in port.joints or () if joint not in index]
        if missing:
            raise BadMessage(f"missing joint '{missing[0]}'")
        return _as_port(port, values[[index[joint] for joint in port.joints or ()]], f"{field} values")

    return encode, decode


def _multi_array(message: str) -> tuple[Callable, Callable]:
    def encode(port: Port, value: np.ndarray, stamp_ns: int) -> dict:
        shape = list(np.shape(value)) or [1]
        strides = [int(np.prod(shape[i:])) for i in range(len(shape))]
        labels = ["joints"] if port.joints and len(shape) == 1 else [f"dim{i}" for i in range(len(shape))]
        return {"layout": {"dim": [{"label": label, "size": size, "stride": stride}
                                   for label, size, stride in zip(labels, shape, strides)],
                           "data_offset": 0},
                "data": _si(port, value).astype(_ARRAY_DTYPES[message])}

    def decode(port: Port, message_value) -> np.ndarray:
        if int(message_value.layout.data_offset) != 0:
            raise BadMessage("a layout with data_offset, which this port does not take")
        return _as_port(port, np.asarray(message_value.data))

    return encode, decode


_ARRAY_DTYPES = {"std_msgs/msg/Float32MultiArray": np.float32, "std_msgs/msg/Float64MultiArray": np.float64,
                 "std_msgs/msg/Int32MultiArray": np.int32, "std_msgs/msg/Int64MultiArray": np.int64,
                 "std_msgs/msg/UInt8MultiArray": np.uint8, "std_msgs/msg/UInt16MultiArray": np.uint16}
_ARRAY_FOR_DTYPE = {"float32": "std_msgs/msg/Float32MultiArray", "float64": "std_msgs/msg/Float64MultiArray",
                    "int32": "std_msgs/msg/Int32MultiArray", "int64": "std_msgs/msg/Int64MultiArray",
                    "bool": "std_msgs/msg/UInt8MultiArray", "uint8": "std_msgs/msg/UInt8MultiArray",
                    "uint16": "std_msgs/msg/UInt16MultiArray"}


def _stamped(message_field: str, axes: str) -> tuple[Callable, Callable]:
    def encode(port: Port, value: np.ndarray, stamp_ns: int) -> dict:
        si = _si(port, value)
        return {"header": _header(port, stamp_ns), message_field: {axis: float(v) for axis, v in zip(axes, si)}}

    def decode(port: Port, message) -> np.ndarray:
        _check_frame(port, message)
        inner = getattr(message, message_field)
        return _as_port(port, [getattr(inner, axis) for axis in axes])

    return encode, decode


def _scalar(kind: type) -> tuple[Callable, Callable]:
    def encode(port: Port, value: np.ndarray, stamp_ns: int) -> dict:
        return {"data": kind(_si(port, value)[0])}

    def decode(port: Port, message) -> np.ndarray:
        data = message.data
        if kind is int:
            if port.n is not None and not 0 <= int(data) < port.n:
                raise BadMessage(f"choice {int(data)}, the port's are 0 to {port.n - 1}")
            return np.full(port.shape, int(data), dtype=port.dtype)
        return _as_port(port, [float(data)])

    return encode, decode


def _image() -> tuple[Callable, Callable]:
    def encode(port: Port, value: np.ndarray, stamp_ns: int) -> dict:
        pixels = np.asarray(value)
        if port.layout == "CHW":
            pixels = np.moveaxis(pixels, 0, -1)
        height, width = pixels.shape[:2]
        pixels = np.ascontiguousarray(pixels.astype(pixels.dtype.newbyteorder("<")))
        return {"header": _header(port, stamp_ns), "height": height, "width": width, "encoding": port.encoding,
                "is_bigendian": 0, "step": pixels.strides[0], "data": pixels.reshape(-1).view(np.uint8)}

    def decode(port: Port, message) -> np.ndarray:
        _check_frame(port, message)
        if message.encoding != port.encoding:
            raise BadMessage(f"encoding '{message.encoding}', the port's is '{port.encoding}'")
        hwc = list(port.shape) if port.layout != "CHW" else [*port.shape[1:], port.shape[0]]
        if [int(message.height), int(message.width)] != hwc[:2]:
            raise BadMessage(f"{message.width}x{message.height} pixels, the port's are {hwc[1]}x{hwc[0]}")
        dtype = np.dtype(port.dtype).newbyteorder(">" if message.is_bigendian else "<")
        row = hwc[1] * (hwc[2] if len(hwc) > 2 else 1) * dtype.itemsize
        if int(message.step) != row or len(message.data) != row * hwc[0]:
            raise BadMessage(f"step {message.step} and {len(message.data)} bytes, the port's rows are {row} bytes")
        pixels = np.frombuffer(bytes(message.data), dtype).astype(port.dtype).reshape(hwc)
        _finite(port, pixels)
        return np.moveaxis(pixels, -1, 0).copy() if port.layout == "CHW" else pixels

    return encode, decode


MAPPINGS: list[Mapping] = []


def register_mapping(mapping: Mapping) -> None:
    """Adds (or, for the same type and roles, replaces) an entry of the table."""
    MAPPINGS[:] = [m for m in MAPPINGS if (m.port_type, m.roles) != (mapping.port_type, mapping.roles)]
    MAPPINGS.append(mapping)


def mapping_for(port: Port) -> Mapping:
    """The entry for `port`: its type's entry for its role, else its dtype's multi-array."""
    for mapping in MAPPINGS:
        if mapping.port_type == port.type and (mapping.roles is None or port.role in mapping.roles):
            return mapping
    message = _ARRAY_FOR_DTYPE[port.dtype]
    return Mapping(None, message, "data (row-major), shape in layout.dim", *_multi_array(message))


def message_class(type_name: str):
    """The rclpy message class of "pkg/msg/Name" (imports the package's `msg` module)."""
    package, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def to_ros(type_name: str, fields: dict):
    """An rclpy message of `type_name` filled from `encode`'s fields."""
    return _fill(message_class(type_name)(), fields)


def _fill(message, fields: dict):
    types = message.get_fields_and_field_types()
    for key, value in fields.items():
        kind = types[key]
        if isinstance(value, dict):
            _fill(getattr(message, key), value)
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            element = message_class(kind[len("sequence<"):-1].replace("/", "/msg/", 1))
            setattr(message, key, [_fill(element(), item) for item in value])
        elif isinstance(value, np.ndarray):
            # rclpy takes array.array (or bytes for uint8) for numeric sequences without a per-element check
            setattr(message, key, value.tobytes() if kind == "sequence<uint8>" else array.array(_TYPECODES[kind], value))
        else:
            setattr(message, key, value)
    return message


_TYPECODES = {"sequence<float>": "f", "sequence<double>": "d", "sequence<int32>": "i", "sequence<int64>": "q",
              "sequence<uint16>": "H", "sequence<uint8>": "B"}


def table() -> list[tuple[str, str, str, str]]:
    """(port type, roles, message, fields) for every entry, then the fallback: docs/ros2.md's table."""
    rows = [(m.port_type or "", ", ".join(m.roles) if m.roles else "any", m.message, m.fields) for m in MAPPINGS]
    return [*rows, ("any other", "any", "std_msgs/msg/<dtype>MultiArray", "data (row-major), shape in layout.dim")]


for _entry in [
    Mapping("joint_positions", "sensor_msgs/msg/JointState", "position, matched by joint name",
            *_joint_state_field("position"), roles=("observation",),
            why="what every ROS 2 driver publishes (joint_state_broadcaster)", topic="joint_states"),
    Mapping("joint_velocities", "sensor_msgs/msg/JointState", "velocity, matched by joint name",
            *_joint_state_field("velocity"), roles=("observation",), topic="joint_states"),
    Mapping("joint_velocities", "std_msgs/msg/Float64MultiArray", "data, in the embodiment's joint order",
            *_multi_array("std_msgs/msg/Float64MultiArray"), roles=("action", "goal"),
            why="ros2_control's forward_velocity_controller/commands", topic="forward_velocity_controller/commands"),
    Mapping("joint_positions", "std_msgs/msg/Float64MultiArray", "data, in the embodiment's joint order",
            *_multi_array("std_msgs/msg/Float64MultiArray"), roles=("action", "goal"),
            why="ros2_control's forward_position_controller/commands", topic="forward_position_controller/commands"),
    Mapping("position3d", "geometry_msgs/msg/PointStamped", "point.x/y/z; header.frame_id is the port's frame",
            *_stamped("point", "xyz")),
    Mapping("direction3d", "geometry_msgs/msg/Vector3Stamped", "vector.x/y/z; header.frame_id is the port's frame",
            *_stamped("vector", "xyz")),
    Mapping("quaternion", "geometry_msgs/msg/QuaternionStamped",
            "quaternion.x/y/z/w; header.frame_id is the port's frame", *_stamped("quaternion", "xyzw")),
    Mapping("discrete_action", "std_msgs/msg/Int32", "data, 0 to n - 1", *_scalar(int)),
    Mapping("index", "std_msgs/msg/Int32", "data", *_scalar(int)),
    Mapping("gripper_command", "std_msgs/msg/Float64", "data: 0 open, 1 closed", *_scalar(float)),
    Mapping("image", "sensor_msgs/msg/Image", "the pixels, encoding as the port's (rgb8, mono8, depth32f, ...)",
            *_image()),
]:
    register_mapping(_entry)
