"""What the policy runner needs of a manifest, as plain data: `RunnerPlan`, made from a validated manifest.

`PolicyRunner` (`manifests/policy_runner.py`) runs from a plan: its ports (name, shape, dtype,
range and the one-line summary its messages show), per ONNX input the ports that feed it and their
normalisation, the action transform and the recurrent states. `RunnerPlan.of(manifest)` is the only
place a plan is made from a manifest. Verifying an installed package in full also writes its plan
into the package's verification record (`client.package`), and a later load of the same files
reads it back with `RunnerPlan.from_record`, which needs neither pydantic nor the manifest models:
a new process gets to its first action with numpy, onnxruntime and this module (`bench/bench_cold_start.py`).

The record is the store's own file, written after every check passed, but it is still read as
untrusted data: `from_record` checks every name, shape, dtype and number (finite, bounded) and
raises `ManifestError` at the first thing out of place, and the caller then verifies in full.
Standard library only (numpy where bounds become arrays), so importing it costs nothing.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

from agentpkg.manifests.errors import ManifestError
from agentpkg.manifests.identifiers import IDENTIFIER_RE
from agentpkg.manifests.port_types import DTYPES, MAX_ACTIONS, MAX_DIM, MAX_NDIM, PORT_TYPES

if TYPE_CHECKING:
    import numpy as np

    from agentpkg.manifests.manifest import AgentManifest
    from agentpkg.manifests.ports import Port

PLAN_FORMAT = 1
TRANSFORMS = ("argmax", "identity", "clip", "tanh")  # the policy's action transforms (`apply_transform`)
_NAME = IDENTIFIER_RE  # a port's, an input's or an output's name, as the manifest allows it
# list lengths and number magnitudes a record may hold: the manifest's bounds (manifests.base.MAX_ABS) or looser
_MAX_PORTS, _MAX_BOUND = 256, 1e9
_MAX_ELEMENTS = max(t.max_elements for t in PORT_TYPES.values())


def flat_bounds(value_range: tuple | None, size: int) -> tuple[np.ndarray, np.ndarray] | None:
    """A declared (low, high) range, each a number or one per element, as flat float arrays of `size`."""
    if value_range is None:
        return None
    import numpy as np

    low, high = (np.broadcast_to(np.asarray(b, dtype=float), (size,)).copy() for b in value_range)
    return low, high


def flat_initial(initial: float | list[float] | None, size: int) -> np.ndarray:
    """A recurrent state's starting value as a flat float array of `size` (0 where none is declared)."""
    import numpy as np

    return np.broadcast_to(np.asarray(0.0 if initial is None else initial, dtype=float), (size,)).copy()


@dataclass(frozen=True)
class PortPlan:
    """One port as the runner sees it; `summary` is the manifest's `Port.summary()`, for messages."""

    name: str
    shape: tuple[int, ...]
    dtype: str
    range: tuple[Any, ...] | None  # (low, high), each a number or one per element
    summary_text: str
    n: int | None = None
    initial: float | list[float] | None = None
    resets_each_episode: bool = True

    @classmethod
    def of(cls, port: Port) -> PortPlan:
        return cls(port.name, tuple(port.shape), port.dtype, None if port.range is None else tuple(port.range),
                   port.summary(), port.n, port.initial, port.resets_each_episode)

    @property
    def size(self) -> int:
        return math.prod(self.shape)

    def summary(self) -> str:
        return self.summary_text

    def bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        return flat_bounds(self.range, self.size)

    def initial_values(self) -> np.ndarray:
        return flat_initial(self.initial, self.size)


@dataclass(frozen=True)
class InputPlan:
    """One ONNX input: the ports that feed it, in order, and its normalisation."""

    name: str
    ports: tuple[str, ...]
    mean: tuple[float, ...] | None = None
    std: tuple[float, ...] | None = None


@dataclass(frozen=True)
class StatePlan:
    """A recurrent state: its port and the ONNX input and output that carry it."""

    port: str
    input: str
    output: str


@dataclass(frozen=True)
class RunnerPlan:
    name: str
    version: str
    ports: tuple[PortPlan, ...]  # every port of the manifest, in its order
    inputs: tuple[InputPlan, ...]
    output: str
    action: str
    transform: str
    scale: tuple[float, ...] | None
    states: tuple[StatePlan, ...]

    @classmethod
    def of(cls, manifest: AgentManifest) -> RunnerPlan:
        policy = manifest.policy
        return cls(manifest.name, manifest.version, tuple(PortPlan.of(p) for p in manifest.ports),
                   tuple(InputPlan(i.name, tuple(i.ports), _tuple(i.mean), _tuple(i.std)) for i in policy.inputs),
                   policy.output, policy.action, policy.transform, _tuple(policy.scale),
                   tuple(StatePlan(s.port, s.input, s.output) for s in policy.state or []))

    def port(self, name: str) -> PortPlan:
        for port in self.ports:
            if port.name == name:
                return port
        raise KeyError(name)

    @property
    def action_port(self) -> PortPlan:
        return self.port(self.action)

    @property
    def input_ports(self) -> list[PortPlan]:
        """The observations and goals, what a caller passes (not the action, not the recurrent states)."""
        held = {self.action, *(s.port for s in self.states)}
        return [p for p in self.ports if p.name not in held]

    # The verification record ---------------------------------------------------------------------
    def to_record(self) -> dict[str, Any]:
        return {"format": PLAN_FORMAT, **asdict(self)}

    @classmethod
    def from_record(cls, data: object) -> RunnerPlan:
        """The plan a verification record holds, every field checked; ManifestError when anything is off."""
        record = _mapping(data, "plan")
        if record.get("format") != PLAN_FORMAT:
            raise ManifestError("the plan's format is not this version's")
        ports = tuple(_port(p) for p in _items(record.get("ports"), "ports"))
        names = [p.name for p in ports]
        if len(set(names)) != len(names):
            raise ManifestError("the plan names a port twice")
        inputs = tuple(_input(i, {p.name: p.size for p in ports}) for i in _items(record.get("inputs"), "inputs"))
        states = tuple(_state(s, names) for s in _items(record.get("states"), "states", allow_empty=True))
        action = _name(record.get("action"), "action")
        transform = record.get("transform")
        if action not in names or transform not in TRANSFORMS or not inputs:
            raise ManifestError("the plan's action or transform is not one it can run")
        return cls(_text(record.get("name"), "name"), _text(record.get("version"), "version"), ports, inputs,
                   _name(record.get("output"), "output"), action, str(transform),
                   _numbers(record.get("scale"), "scale"), states)


def _tuple(values: list[float] | None) -> tuple[float, ...] | None:
    return None if values is None else tuple(values)


def _mapping(value: object, what: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ManifestError(f"the plan's {what} is not a table")
    return value


def _items(value: object, what: str, allow_empty: bool = False) -> list[Any]:
    if not isinstance(value, list) or len(value) > _MAX_PORTS or (not value and not allow_empty):
        raise ManifestError(f"the plan's {what} is not a list of 1 to {_MAX_PORTS}")
    return value


def _name(value: object, what: str) -> str:
    if not isinstance(value, str) or not _NAME.fullmatch(value):
        raise ManifestError(f"the plan's {what} is not a name")
    return value


def _text(value: object, what: str) -> str:
    if not isinstance(value, str) or not 0 < len(value) <= 20_000 or not value.isprintable():
        raise ManifestError(f"the plan's {what} is not one line of text")
    return value


def _number(value: object, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or abs(value) > _MAX_BOUND:
        raise ManifestError(f"the plan's {what} is not a finite number within 1e9")
    return float(value) if isinstance(value, float) else value


def _numbers(value: object, what: str) -> tuple[float, ...] | None:
    if value is None:
        return None
    if not isinstance(value, list) or len(value) > _MAX_ELEMENTS:
        raise ManifestError(f"the plan's {what} is not a list of numbers")
    return tuple(_number(v, what) for v in value)


def _bound(value: object, size: int) -> float | list[float]:
    if isinstance(value, list):
        if len(value) != size:
            raise ManifestError("a bound of the plan has the wrong length")
        return [_number(v, "bound") for v in value]
    return _number(value, "bound")


def _port(value: object) -> PortPlan:
    port = _mapping(value, "port")
    name = _name(port.get("name"), "port name")
    shape = port.get("shape")
    if (not isinstance(shape, list) or not 1 <= len(shape) <= MAX_NDIM
            or not all(type(d) is int and 1 <= d <= MAX_DIM for d in shape) or math.prod(shape) > _MAX_ELEMENTS):
        raise ManifestError(f"the plan's port {name} has no valid shape")
    size = math.prod(shape)
    if port.get("dtype") not in DTYPES:
        raise ManifestError(f"the plan's port {name} has no known dtype")
    value_range = port.get("range")
    if value_range is not None:
        if not isinstance(value_range, list) or len(value_range) != 2:
            raise ManifestError(f"the plan's port {name} has no valid range")
        value_range = (_bound(value_range[0], size), _bound(value_range[1], size))
    n = port.get("n")
    if n is not None and (type(n) is not int or not 1 <= n <= MAX_ACTIONS):
        raise ManifestError(f"the plan's port {name} has no valid n")
    initial = port.get("initial")
    if initial is not None:
        initial = _bound(initial, size)
    resets = port.get("resets_each_episode")
    if not isinstance(resets, bool):
        raise ManifestError(f"the plan's port {name} does not say when it resets")
    return PortPlan(name, tuple(shape), str(port["dtype"]), value_range, _text(port.get("summary_text"), "summary"),
                    n, initial, resets)


def _input(value: object, sizes: dict[str, int]) -> InputPlan:
    entry = _mapping(value, "input")
    ports = tuple(_name(p, "input port") for p in _items(entry.get("ports"), "input ports"))
    if not set(ports) <= set(sizes):
        raise ManifestError("an input of the plan names a port it does not have")
    mean, std = _numbers(entry.get("mean"), "mean"), _numbers(entry.get("std"), "std")
    size = sum(sizes[p] for p in ports)
    if (mean is None) != (std is None) or (mean is not None and std is not None and (
            len(mean) != size or len(std) != size or min(std) <= 0)):
        raise ManifestError("an input of the plan has a normalisation that does not fit it")
    return InputPlan(_name(entry.get("name"), "input name"), ports, mean, std)


def _state(value: object, names: list[str]) -> StatePlan:
    entry = _mapping(value, "state")
    plan = StatePlan(_name(entry.get("port"), "state port"), _name(entry.get("input"), "state input"),
                     _name(entry.get("output"), "state output"))
    if plan.port not in names:
        raise ManifestError("a state of the plan names a port it does not have")
    return plan
