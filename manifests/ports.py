"""Port types, units and the port-compatibility rules.

A port is typed like a ROS message: a type from the small standard library below, a shape, a
dtype, a unit, a frame and a value range (and for joint ports the ordered joint names). Wiring an
output port to an input port is allowed only when they agree on all of these; `port_differences`
lists every disagreement with a message that names both ends.

The types are an open registry (`manifests/port_types.py`): each says which units, shapes, dtypes
and roles its ports may have, whether a range applies, and its own rules; `Port` checks a port
against its type's entry.

Declared sizes are bounded before anything allocates them (one upload declared 2^31 floats): a
shape has 1 to `MAX_NDIM` (8) dimensions, each 1 to `MAX_DIM` (2^20), at most its type's
`max_elements` (`MAX_PORT_ELEMENTS`, 2^20, for all but images) elements in all; a port lists at
most `MAX_JOINTS` (64) joints and channels, `n` is at most `MAX_ACTIONS` (65536); range bounds are
finite numbers within +-1e9.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Literal

from pydantic import Field, ValidationInfo, field_validator, model_validator

from agentpkg.manifests.base import Finite, StrictModel, one_of
from agentpkg.manifests.identifiers import Identifier, Label, Text
from agentpkg.manifests.port_types import (
    DTYPES,
    MAX_ACTIONS,
    MAX_DIM,
    MAX_FRAMES,
    MAX_NDIM,
    MAX_PORT_ELEMENTS,
    PORT_TYPES,
    ROLES,
    TYPE_FIELDS,
    UNITS,
    PortType,
    article,
    register_port_type,
)
from agentpkg.manifests.runner_plan import flat_bounds, flat_initial

if TYPE_CHECKING:  # numpy is imported where ranges are checked: `agentpkg search` and `list` never load it
    import numpy as np

__all__ = ["DTYPES", "MAX_PORT_ELEMENTS", "PORT_TYPES", "ROLES", "UNITS", "Port", "PortType", "port_differences",
           "register_port_type"]

MAX_JOINTS = 64

Bound = Finite | list[Finite]


class Port(StrictModel):
    """One input or output of an agent or a node (or, role `state`, a recurrent policy's memory)."""

    name: Identifier
    role: Literal["observation", "goal", "action", "state"] = "observation"
    type: str
    shape: list[int] = Field(max_length=MAX_NDIM)
    dtype: str = "float32"
    unit: str = "1"
    frame: Identifier | None = None
    range: tuple[Bound, Bound] | None = None
    joints: list[Identifier] | None = Field(default=None, max_length=MAX_JOINTS)
    n: int | None = Field(default=None, le=MAX_ACTIONS)
    labels: list[Label] | None = Field(default=None, max_length=MAX_ACTIONS)
    channels: list[Identifier] | None = Field(default=None, max_length=MAX_JOINTS)
    # the fields of some types only (`PortType.fields`): images, recurrent states
    encoding: str | None = Field(default=None, max_length=32, description="image: the pixel encoding (rgb8, ...)")
    layout: str | None = Field(default=None, max_length=8, description="image: HWC or CHW")
    initial: Bound | None = Field(default=None, description="recurrent_state: the value it starts from (0)")
    reset: Literal["episode", "never"] | None = Field(default=None, description="recurrent_state: when it goes "
                                                                                 "back to initial (episode)")
    stacks: Identifier | None = Field(default=None, description="observation_history: the input port it keeps")
    frames: int | None = Field(default=None, ge=1, le=MAX_FRAMES, description="observation_history: how many values")
    axis: int | None = Field(default=None, ge=0, lt=MAX_NDIM, description="observation_history: the stacking axis")
    description: Text = ""

    @field_validator("type")
    @classmethod
    def _known_type(cls, value: str) -> str:
        return one_of(value, PORT_TYPES, "port type")

    @field_validator("unit")
    @classmethod
    def _known_unit(cls, value: str) -> str:
        return one_of(value, UNITS, "unit")

    @field_validator("dtype")
    @classmethod
    def _known_dtype(cls, value: str) -> str:
        return one_of(value, DTYPES, "dtype")

    @field_validator("shape")
    @classmethod
    def _positive_shape(cls, value: list[int], info: ValidationInfo) -> list[int]:
        if not value or any(d <= 0 for d in value):
            raise ValueError(f"shape must be a non-empty list of positive sizes, got {value}")
        kind = PORT_TYPES.get(info.data.get("type", ""))
        limit = kind.max_elements if kind is not None else MAX_PORT_ELEMENTS
        if any(d > MAX_DIM for d in value) or math.prod(value) > limit:
            raise ValueError(f"shape {value} declares {math.prod(value)} elements, over the limit of "
                             f"{limit} per {kind.name + ' ' if kind is not None and limit != MAX_PORT_ELEMENTS else ''}port "
                             f"(each size at most {MAX_DIM})")
        return value

    @model_validator(mode="after")
    def _fits_its_type(self) -> "Port":
        kind = PORT_TYPES[self.type]
        a_type = article(self.type)
        if self.role not in kind.roles:
            if self.role == "state":
                raise ValueError(f"role 'state' is for recurrent_state and observation_history ports, not {self.type}")
            raise ValueError(f"{a_type} port has role {' or '.join(kind.roles)}, not {self.role}")
        for field in TYPE_FIELDS:
            if getattr(self, field) is not None and field not in kind.fields:
                takes = [t.name for t in PORT_TYPES.values() if field in t.fields]
                raise ValueError(f"'{field}' applies to {' and '.join(takes)} ports only, not {self.type}")
        if kind.dimension is not None and UNITS[self.unit] != kind.dimension:
            units = [u for u, d in UNITS.items() if d == kind.dimension]
            raise ValueError(
                f"unit '{self.unit}' is a {UNITS[self.unit]}, but {a_type} port needs a "
                f"{kind.dimension} ({', '.join(units)})"
            )
        if kind.shape is not None and tuple(self.shape) != kind.shape:
            raise ValueError(f"{a_type} port has shape {list(kind.shape)}, not {self.shape}")
        if self.dtype not in kind.dtypes:
            raise ValueError(f"{a_type} port has dtype {' or '.join(kind.dtypes)}, not {self.dtype}")
        if kind.needs_joints:
            if not self.joints:
                raise ValueError(f"{a_type} port must list its joints in order (joints = [...])")
            if self.shape != [len(self.joints)]:
                raise ValueError(f"shape {self.shape} does not match its {len(self.joints)} joints")
            if len(set(self.joints)) != len(self.joints):
                raise ValueError("joint names repeat")
        if kind.needs_n:
            if not self.n or self.n < 1:
                raise ValueError(f"{a_type} port needs n (the number of "
                                 f"{'values' if self.type == 'index' else 'actions'}) >= 1")
            if self.labels is not None and len(self.labels) != self.n:
                raise ValueError(f"{len(self.labels)} labels for n = {self.n} actions")
        if self.range is not None:
            if not kind.ranged:
                raise ValueError(f"{a_type} port takes no range: its values are whatever the policy carries")
            import numpy as np

            low, high = (np.broadcast_to(np.asarray(b, dtype=float), (self.size,)) if _fits(b, self.size)
                         else None for b in self.range)
            if low is None or high is None:
                raise ValueError(f"range bounds must be numbers or lists of {self.size} numbers")
            if np.any(low > high):
                raise ValueError(f"range low {self.range[0]} is above high {self.range[1]}")
        if kind.check is not None:
            kind.check(self)
        return self

    @property
    def size(self) -> int:
        return math.prod(self.shape)

    def bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(low, high) as flat float arrays of `size`, or None when the port declares no range."""
        return flat_bounds(self.range, self.size)

    def summary(self) -> str:
        """`position3d [3] float32 m @ base_link`: the short form used in messages."""
        shape = "x".join(str(d) for d in self.shape)
        frame = f" @ {self.frame}" if self.frame else ""
        own = "".join(f" {f}={_show(getattr(self, f))}" for f in PORT_TYPES[self.type].fields
                      if getattr(self, f) is not None)
        return f"{self.type} [{shape}] {self.dtype} {self.unit}{frame}{own}"

    def initial_values(self) -> np.ndarray:
        """A recurrent state's starting value as a flat float array of `size` (0 where none is declared)."""
        return flat_initial(self.initial, self.size)

    @property
    def resets_each_episode(self) -> bool:
        """A recurrent state goes back to `initial` at the start of each episode unless `reset = "never"`."""
        return self.reset != "never"


def _fits(bound: Bound, size: int) -> bool:
    return not isinstance(bound, list) or len(bound) == size


def port_differences(dst: Port, src: Port, dst_name: str | None = None, src_name: str | None = None) -> list[str]:
    """Every way `src` (an output) does not fit `dst` (the input it is wired to).

    Messages read `low.goal (position3d [3] float32 m @ base_link) <- middle.target (...): unit
    differs: m vs mm`. An empty list means the wire is sound.
    """
    head = f"{dst_name or dst.name} ({dst.summary()}) <- {src_name or src.name} ({src.summary()})"
    diffs: list[str] = []
    own = PORT_TYPES[dst.type].fields if dst.type in PORT_TYPES else ()
    for field in ("type", "shape", "dtype", "unit", "frame", *own):
        want, got = getattr(dst, field), getattr(src, field)
        if want != got:
            diffs.append(f"{field} differs: {_show(want)} vs {_show(got)}")
    if dst.joints != src.joints and (dst.joints or src.joints):
        if dst.joints and src.joints and sorted(dst.joints) == sorted(src.joints):
            diffs.append(f"joint order differs: {dst.joints} vs {src.joints}")
        else:
            diffs.append(f"joint names differ: {dst.joints} vs {src.joints}")
    if dst.n != src.n:
        diffs.append(f"number of actions differs: {dst.n} vs {src.n}")
    dst_bounds, src_bounds = dst.bounds(), src.bounds()
    if dst_bounds is not None and src_bounds is not None and dst.size == src.size:
        if (src_bounds[0] < dst_bounds[0] - 1e-9).any() or (src_bounds[1] > dst_bounds[1] + 1e-9).any():
            diffs.append(
                f"range differs: the output may produce {_show_range(src_bounds)}, "
                f"outside the accepted {_show_range(dst_bounds)}"
            )
    return [f"{head}: {d}" for d in diffs]


def _show(value: object) -> str:
    return "none" if value is None else str(value)


def _show_range(bounds: tuple[np.ndarray, np.ndarray]) -> str:
    low, high = bounds
    if (low == low[0]).all() and (high == high[0]).all():
        return f"[{low[0]:g}, {high[0]:g}]"
    return "[" + ", ".join(f"{lo:g}..{hi:g}" for lo, hi in zip(low, high)) + "]"
