"""The registry of port types: what each type fixes, as metadata, and `register_port_type` for new ones.

A port type says which unit dimension, shape, dtypes and roles a port of that type may have,
whether a declared range applies to it, how many elements one port may hold, which optional port
fields only it takes (an image's `encoding` and `layout`, a recurrent state's `initial` and
`reset`), the further rules it checks and how `verify` samples its values. `Port`
(`manifests/ports.py`) validates every port against its type's entry; nothing elsewhere branches
on a type's name. A new type is one `register_port_type(PortType(...))` call
(docs/architecture.md).

Two kinds of types beyond plain numbers are declared here:

- `image`: a camera image as the camera gives it, `uint8` (or `uint16`, or `float32` depth) with
  its `encoding` (rgb8, bgr8, rgba8, bgra8, mono8, mono16, depth16, depth32f: channels, dtype and
  value range of each in `IMAGE_ENCODINGS`) and `layout` (HWC or CHW). It reaches the policy in its
  own dtype, never cast to float.
- `observation_history`: a frame stack, role `state`: the last `frames` values of an input port
  stacked along `axis`, carried like a recurrent state (the graph shifts the newest value in and
  returns the stack), zeros at the start of each episode, so callers pass single observations.
- `recurrent_state`: a recurrent policy's memory, role `state`: the policy runner feeds it to the
  graph and keeps the graph's next state for the next call (`[policy] state` names the ONNX input
  and output), starting from `initial` (0 unless declared) and set back to it by `reset()` at the
  start of each episode (`reset = "episode"`, the default) or never (`reset = "never"`).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # numpy is imported where values are sampled: `agentpkg search` and `list` never load it
    import numpy as np

    from agentpkg.manifests.ports import Port

MAX_PORT_ELEMENTS = 2**20
# a port's shape: 1 to MAX_NDIM dimensions of 1 to MAX_DIM each; a discrete port: at most MAX_ACTIONS choices
MAX_NDIM = 8
MAX_DIM = 2**20
MAX_ACTIONS = 65536
MAX_IMAGE_ELEMENTS = 3 * 2**20  # 1024 x 1024 RGB; a manifest's ports hold at most 2^22 elements in all

# unit -> physical dimension. SI names are preferred; a few common non-SI units are known so that a
# mismatch can be named ("unit differs: m vs mm") instead of failing as "unknown".
UNITS: dict[str, str] = {
    "m": "length", "mm": "length", "cm": "length",
    "rad": "angle", "deg": "angle",
    "rad/s": "angular_velocity", "deg/s": "angular_velocity",
    "m/s": "velocity",
    "s": "time", "ms": "time",
    "N": "force", "Nm": "torque", "kg": "mass",
    "1": "dimensionless",
}

DTYPES = ("float32", "float64", "int32", "int64", "bool", "uint8", "uint16")

ROLES = ("observation", "goal", "action", "state")
PLAIN_ROLES = ("observation", "goal", "action")  # what a type takes unless it says otherwise

# Optional port fields that belong to some types only: a port of another type may not set them.
TYPE_FIELDS = ("encoding", "layout", "initial", "reset", "stacks", "frames", "axis")

Sampler = Callable[["Port", int, "np.random.Generator"], "np.ndarray"]


@dataclass(frozen=True)
class PortType:
    """What a port type fixes: its dimension, allowed shapes, dtypes and roles and the fields it needs.

    `ranged`: whether a declared `range` applies (a recurrent state's values have none).
    `max_elements`: the most elements one port of the type may declare.
    `fields`: the optional port fields (of `TYPE_FIELDS`) this type takes.
    `check(port)`: further rules, raising ValueError with the message.
    `sample(port, batch, rng)`: values for verify's sampled run, float64 `[batch, size]`; None:
    uniform inside the declared range, or [-1, 1] without one.
    """

    name: str
    dimension: str | None  # None: any unit
    shape: tuple[int, ...] | None  # None: the port declares it
    description: str
    needs_joints: bool = False
    needs_n: bool = False
    dtypes: tuple[str, ...] = ("float32", "float64")
    roles: tuple[str, ...] = PLAIN_ROLES
    ranged: bool = True
    max_elements: int = MAX_PORT_ELEMENTS
    fields: tuple[str, ...] = ()
    check: Callable[[Port], None] | None = None
    sample: Sampler | None = None


PORT_TYPES: dict[str, PortType] = {}


def register_port_type(kind: PortType) -> PortType:
    """Makes `kind` known to every port; registering a name again with other metadata is refused."""
    known = PORT_TYPES.get(kind.name)
    if known is not None and known != kind:
        raise ValueError(f"port type '{kind.name}' is registered already, as {known}")
    unknown = [f for f in kind.fields if f not in TYPE_FIELDS]
    if unknown or not set(kind.roles) <= set(ROLES) or not set(kind.dtypes) <= set(DTYPES):
        raise ValueError(f"port type '{kind.name}': fields must be of {TYPE_FIELDS}, roles of {ROLES}, dtypes "
                         f"of {DTYPES}")
    PORT_TYPES[kind.name] = kind
    return kind


def article(word: str) -> str:
    """`an image`, `a vector`: the article for a type name in a message."""
    return f"{'an' if word[:1] in 'aeiou' else 'a'} {word}"


# Values for verify's sampled run -------------------------------------------------------------------
def sample_binary(port: Port, batch: int, rng: np.random.Generator) -> np.ndarray:
    """0 / 1 values (grids, flags)."""
    import numpy as np

    return rng.integers(0, 2, size=(batch, port.size)).astype(np.float64)


# occupancy_grid ------------------------------------------------------------------------------------
MAX_GRID_SIDE = 256  # cells along one of a grid's r, c, h axes


def _check_grid(port: Port) -> None:
    """The grid's dims are the port's to declare (the stacking task's are [3, 3, 3]): the last three
    of its shape, each 1 to `MAX_GRID_SIDE`."""
    grid = port.shape[-3:]
    if len(grid) != 3 or not all(1 <= side <= MAX_GRID_SIDE for side in grid):
        raise ValueError(f"an occupancy_grid port's shape ends in its grid's [r, c, h] dims, each 1 to "
                         f"{MAX_GRID_SIDE}, not {port.shape}")
    if port.channels is not None and len(port.shape) == 4 and len(port.channels) != port.shape[0]:
        raise ValueError(f"{len(port.channels)} channel names for {port.shape[0]} channels")


# image -----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ImageEncoding:
    """A pixel format (the names of ROS's sensor_msgs/Image where it has them)."""

    name: str
    channels: int
    dtype: str
    dimension: str  # of the values: dimensionless intensities, or a length for depth
    values: tuple[float, float] | None  # every value an integer pixel can take; None for float depth
    description: str


IMAGE_ENCODINGS: dict[str, ImageEncoding] = {e.name: e for e in [
    ImageEncoding("rgb8", 3, "uint8", "dimensionless", (0, 255), "red, green, blue"),
    ImageEncoding("bgr8", 3, "uint8", "dimensionless", (0, 255), "blue, green, red (OpenCV's order)"),
    ImageEncoding("rgba8", 4, "uint8", "dimensionless", (0, 255), "red, green, blue, alpha"),
    ImageEncoding("bgra8", 4, "uint8", "dimensionless", (0, 255), "blue, green, red, alpha"),
    ImageEncoding("mono8", 1, "uint8", "dimensionless", (0, 255), "grey levels"),
    ImageEncoding("mono16", 1, "uint16", "dimensionless", (0, 65535), "grey levels, 16 bits"),
    ImageEncoding("depth16", 1, "uint16", "length", (0, 65535), "depth in mm (ROS 16UC1)"),
    ImageEncoding("depth32f", 1, "float32", "length", None, "depth in m (ROS 32FC1)"),
]}
IMAGE_LAYOUTS = {"HWC": 2, "CHW": 0}  # layout -> the channel axis
_LAYOUT_AXES = {"HWC": "height, width, channels", "CHW": "channels, height, width"}
DEPTH_SAMPLE_M = (0.0, 10.0)  # a float depth image without a declared range is sampled in this span


def _check_image(port: Port) -> None:
    from agentpkg.manifests.base import one_of

    if port.encoding is None or port.layout is None:
        raise ValueError(f"an image port declares its encoding ({', '.join(IMAGE_ENCODINGS)}) and its layout "
                         f"({' or '.join(IMAGE_LAYOUTS)})")
    encoding = IMAGE_ENCODINGS[one_of(port.encoding, IMAGE_ENCODINGS, "image encoding")]
    axis = IMAGE_LAYOUTS[one_of(port.layout, IMAGE_LAYOUTS, "image layout")]
    if len(port.shape) != 3:
        raise ValueError(f"an image port with layout {port.layout} has shape [{_LAYOUT_AXES[port.layout]}], "
                         f"not {port.shape}")
    if port.shape[axis] != encoding.channels:
        raise ValueError(f"encoding {encoding.name} has {encoding.channels} channel"
                         f"{'s' if encoding.channels != 1 else ''}, but shape {port.shape} has {port.shape[axis]} "
                         f"in its channel axis ({port.layout}: {_LAYOUT_AXES[port.layout]})")
    if port.dtype != encoding.dtype:
        raise ValueError(f"encoding {encoding.name} is {encoding.dtype}, not {port.dtype}")
    if UNITS[port.unit] != encoding.dimension:
        units = [u for u, d in UNITS.items() if d == encoding.dimension]
        raise ValueError(f"encoding {encoding.name} holds {encoding.dimension} values: unit "
                         f"{' or '.join(repr(u) for u in units)}, not '{port.unit}'")
    bounds = port.bounds()
    if bounds is not None and encoding.values is not None:
        low, high = encoding.values
        if (bounds[0] < low).any() or (bounds[1] > high).any():
            raise ValueError(f"range {list(port.range or ())} reaches outside the values of {encoding.name} "
                             f"({low:g}..{high:g})")


def pixel_bounds(port: Port) -> tuple[np.ndarray, np.ndarray]:
    """An image port's value range: the declared one, else every value of its encoding."""
    import numpy as np

    bounds = port.bounds()
    if bounds is not None:
        return bounds
    low, high = IMAGE_ENCODINGS[str(port.encoding)].values or DEPTH_SAMPLE_M
    return np.full(port.size, float(low)), np.full(port.size, float(high))


def _sample_image(port: Port, batch: int, rng: np.random.Generator) -> np.ndarray:
    import numpy as np

    low, high = pixel_bounds(port)
    if IMAGE_ENCODINGS[str(port.encoding)].values is None:
        return rng.uniform(low, high, size=(batch, port.size))
    return rng.integers(np.ceil(low), np.floor(high) + 1, size=(batch, port.size)).astype(np.float64)


# recurrent_state ------------------------------------------------------------------------------------
def _check_state(port: Port) -> None:
    if isinstance(port.initial, list) and len(port.initial) != port.size:
        raise ValueError(f"initial holds {len(port.initial)} values for a state of {port.size}: give one number "
                         f"or {port.size}")


# observation_history ---------------------------------------------------------------------------------
MAX_FRAMES = 64  # frames one history keeps


def _check_history(port: Port) -> None:
    """What a history keeps: `frames` (2..MAX_FRAMES) values of input port `stacks` along its `axis`;
    the manifest checks that the shapes agree (`manifests/manifest.py`)."""
    if port.stacks is None or port.frames is None or port.axis is None:
        raise ValueError("an observation_history port names the input port it keeps (stacks), how many of its values "
                         f"(frames, 2 to {MAX_FRAMES}) and the axis they are stacked along (axis)")
    if not 2 <= port.frames <= MAX_FRAMES:
        raise ValueError(f"frames is 2 to {MAX_FRAMES}, not {port.frames}")
    if not 0 <= port.axis < len(port.shape):
        raise ValueError(f"axis {port.axis} is not an axis of shape {port.shape} (0 to {len(port.shape) - 1})")
    if port.shape[port.axis] % port.frames:
        raise ValueError(f"shape {port.shape} does not hold {port.frames} equal frames along axis {port.axis}")


# multi_discrete_action, multi_binary_action ----------------------------------------------------------
def _check_choices(port: Port) -> None:
    """One choice per element: element i is a whole number in [0, high_i], its `range` (required)."""
    if len(port.shape) != 1:
        raise ValueError(f"a {port.type} port is one axis of choices, not shape {port.shape}")
    bounds = port.bounds()
    if bounds is None:
        raise ValueError(f"a {port.type} port declares range = [0, [n_1 - 1, n_2 - 1, ...]]: the choices of each element")
    low, high = bounds
    if (low != 0).any() or (high < 0).any() or (high != high.round()).any():
        raise ValueError(f"a {port.type} port's range starts at 0 and ends at whole numbers, not {list(port.range or ())}")
    if port.type == "multi_binary_action" and (high != 1).any():
        raise ValueError(f"a multi_binary_action port's range is [0, 1], not {list(port.range or ())}")


for _kind in [
    PortType("occupancy_grid", "dimensionless", None,
             "boolean grids, one per channel, indexed [channel, r, c, h]; the shape declares the grid's dims",
             check=_check_grid,
             sample=sample_binary),
    PortType("discrete_action", "dimensionless", (1,),
             "one integer in [0, n) with named actions", needs_n=True, dtypes=("int64", "int32")),
    PortType("multi_discrete_action", "dimensionless", None,
             "one whole number per element, element i in [0, n_i) (a Gymnasium MultiDiscrete action); `range` = "
             "[0, [n_1 - 1, ...]]", dtypes=("int64", "int32"), roles=("action",), check=_check_choices),
    PortType("multi_binary_action", "dimensionless", None,
             "0 or 1 per element (a Gymnasium MultiBinary action); `range` = [0, 1]", dtypes=("int64", "int32"),
             roles=("action",), check=_check_choices),
    PortType("index", "dimensionless", (1,),
             "one integer in [0, n): a discrete observation (e.g. a Gymnasium Discrete space)",
             needs_n=True, dtypes=("int64", "int32")),
    PortType("position3d", "length", (3,), "a 3D point (x, y, z) in `frame`"),
    PortType("direction3d", "dimensionless", (3,), "a unit vector in `frame`"),
    PortType("quaternion", "dimensionless", (4,), "an orientation (x, y, z, w) in `frame`"),
    PortType("joint_positions", "angle", None, "positions of the named joints", needs_joints=True),
    PortType("joint_velocities", "angular_velocity", None,
             "velocities (or velocity targets) of the named joints", needs_joints=True),
    PortType("gripper_command", "dimensionless", (1,), "0 = open, 1 = closed"),
    PortType("duration", "time", (1,), "a time span, e.g. the time since the last observation"),
    PortType("flag", "dimensionless", (1,), "a boolean as 0 / 1", dtypes=("float32", "float64", "bool"),
             sample=sample_binary),
    PortType("scalar", None, (1,), "one number with a unit"),
    PortType("vector", None, None, "a vector with a unit"),
    PortType("image", None, None,
             "a camera image: `encoding` (rgb8, bgr8, mono8, depth32f, ...) and `layout` (HWC or CHW), "
             "passed to the policy in its own dtype", dtypes=("uint8", "uint16", "float32"),
             roles=("observation", "goal"), max_elements=MAX_IMAGE_ELEMENTS, fields=("encoding", "layout"),
             check=_check_image, sample=_sample_image),
    PortType("observation_history", "dimensionless", None,
             "the last `frames` values of the input port `stacks`, stacked along `axis` (a frame stack), newest "
             "last; kept by the policy runner, all zeros at the start of each episode",
             dtypes=("float32", "float64", "uint8", "uint16", "int32", "int64"), roles=("state",), ranged=False,
             fields=("stacks", "frames", "axis", "reset"), check=_check_history),
    PortType("recurrent_state", "dimensionless", None,
             "a recurrent policy's memory, carried from one call to the next: `initial` value, `reset` on "
             "episode start", dtypes=("float32",), roles=("state",), ranged=False, fields=("initial", "reset"),
             check=_check_state),
]:
    register_port_type(_kind)
