"""Checking values against their ports: the one place a caller's inputs are converted and diagnosed.

`convert` turns what a caller passed for a port into an array of the port's dtype, shaped like
one sample or a batch, or says what is wrong: not numbers, a fraction for an integer port, an
integer that does not fit the port's dtype (300 for a uint8 image), a wrong shape, NaN or inf.
`check_keys` lists missing and unknown port names (with a did-you-mean), `check_range` values
outside a declared range. Every problem is one message that starts with the port's description
(`describe`: type, shape, dtype, unit, frame, range); `refuse` gathers them into one
InterfaceMismatch. The policy runner (`manifests/policy_runner.py`) calls these for every caller
of an agent's policy; the fast path there only decides whether they are needed.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from agentpkg.manifests.errors import InterfaceMismatch, did_you_mean
from agentpkg.manifests.problems import Problem, Where
from agentpkg.manifests.runner_plan import PortPlan

if TYPE_CHECKING:
    from agentpkg.manifests.ports import Port

    AnyPort = Port | PortPlan  # a manifest's port, or the runner's plain copy of it


def describe(port: AnyPort) -> str:
    """`goal (position3d [3] float32 m @ base_link, range [0.2..0.9, ...])`: what a port expects."""
    bounds = port.bounds()
    if bounds is None:
        return f"'{port.name}' ({port.summary()}, no declared range)"
    low, high = bounds
    if np.all(low == low[0]) and np.all(high == high[0]):
        shown = f"[{low[0]:g}, {high[0]:g}]"
    else:
        shown = "[" + ", ".join(f"{lo:g}..{hi:g}" for lo, hi in zip(low, high)) + "]"
    return f"'{port.name}' ({port.summary()}, range {shown})"


def _shown(value: object) -> str:
    if isinstance(value, np.ndarray):
        return f"an array of shape {list(value.shape)} and dtype {value.dtype}"
    text = repr(value)
    return f"{type(value).__name__} {text[:60] + '...' if len(text) > 60 else text}"


def convert(port: AnyPort, value: object, dtype: np.dtype, problems: list[Problem]) -> tuple[np.ndarray, int | None] | None:
    """`value` as an array of `dtype` shaped (batch, *port.shape) or port.shape, with its batch size (None: one sample).

    Accepted: the port's shape, the flat `[size]`, a scalar for a size-1 port, and the same with a
    leading batch axis. On a problem it is appended to `problems` and None returned.
    """
    try:
        array = np.asarray(value)
    except (ValueError, TypeError) as error:  # ragged nested lists
        problems.append(Problem(Where(port=port.name), f"{describe(port)}: got {_shown(value)}, which is not an array of numbers ({error})"))
        return None
    # check the kind before casting: np.asarray("1.5", dtype=float32) would parse the string
    if array.dtype.kind not in "biuf":
        problems.append(Problem(Where(port=port.name), f"{describe(port)}: got {_shown(value)}; expected numbers ({port.dtype})"))
        return None
    shape, size = tuple(port.shape), port.size
    batch: int | None
    if array.shape == shape or (array.shape == (size,)) or (array.ndim == 0 and size == 1):
        batch, array = None, array.reshape(shape)
    elif array.ndim >= 2 and (array.shape[1:] == shape or array.shape[1:] == (size,)):
        batch = array.shape[0]
        array = array.reshape(batch, *shape)
    else:
        problems.append(Problem(Where(port=port.name), f"{describe(port)}: got shape {list(array.shape)}; expected {list(shape)} for one "
                        f"sample or [B, {', '.join(map(str, shape))}] for a batch of B"))
        return None
    if batch == 0:
        problems.append(Problem(Where(port=port.name), f"{describe(port)}: got an empty batch (shape {list(array.shape)})"))
        return None
    if dtype.kind in "iu" and array.dtype.kind in "fc" and not np.all(np.isfinite(array) & (array == np.round(array))):
        problems.append(Problem(Where(port=port.name), f"{describe(port)}: got {_shown(value)}; expected integers ({port.dtype})"))
        return None
    if dtype.kind in "iu" and array.dtype != dtype and array.size and not _fits_integers(array, dtype):
        info = np.iinfo(dtype)
        bad = np.argwhere((array < info.min) | (array > info.max))[0].tolist()
        problems.append(Problem(Where(port=port.name), f"{describe(port)}: value {array[tuple(bad)]:g} at index {bad} does not fit {dtype} "
                        f"({info.min}..{info.max})"))
        return None
    if array.dtype.kind == "f" and array.dtype.itemsize > dtype.itemsize:
        with np.errstate(over="ignore"):  # float64 beyond float32's range becomes inf, refused just below
            array = array.astype(dtype)
    else:
        array = array.astype(dtype, copy=False)
    if dtype.kind != "f":  # integers and booleans are finite
        return array, batch
    bad = ~np.isfinite(array)
    if bad.any():
        where = np.argwhere(bad)[0].tolist()
        problems.append(Problem(Where(port=port.name), f"{describe(port)}: value at index {where} is {array[tuple(where)]}; inputs must be finite "
                        f"numbers"))
        return None
    return array, batch


def _fits_integers(array: np.ndarray, dtype: np.dtype) -> bool:
    """Whether every value of `array` (integers, or floats holding integers) is one `dtype` can hold."""
    if array.dtype.kind == "b" or np.can_cast(array.dtype, dtype, casting="safe"):
        return True
    info = np.iinfo(dtype)
    return bool(array.min() >= info.min and array.max() <= info.max)


def check_keys(names: list[str], keys: Iterable[object]) -> list[Problem]:
    """A missing port and a name that is not a port, each with a did-you-mean."""
    problems = []
    given = [str(k) for k in keys]
    for name in names:
        if name not in given:
            extra = [k for k in given if k not in names]
            problems.append(Problem(Where(port=name), f"input port '{name}' is missing{did_you_mean(name, extra)}"))
    for key in given:
        if key not in names:
            problems.append(Problem(Where(port=str(key)), f"'{key}' is not an input port of this agent{did_you_mean(key, names)}"))
    return problems


def check_range(port: AnyPort, array: np.ndarray, problems: list[Problem]) -> None:
    """With `strict`: a value outside the port's declared range is a problem."""
    bounds = port.bounds()
    if bounds is None:
        return
    outside = (array < bounds[0].reshape(port.shape)) | (array > bounds[1].reshape(port.shape))
    if outside.any():
        where = np.argwhere(outside)[0].tolist()
        count = int(outside.sum())
        problems.append(Problem(Where(port=port.name), f"{describe(port)}: value {array[tuple(where)]:g} at index {where} is outside the declared "
                        f"range ({count} value{'s' if count != 1 else ''} outside; strict=True refuses them)"))


def refuse(who: str, problems: list[Problem], ports: Sequence[AnyPort]) -> InterfaceMismatch:
    expected = ", ".join(f"{p.name} {list(p.shape)}" for p in ports)
    return InterfaceMismatch(
        f"{who}: act() got {len(problems)} wrong input{'s' if len(problems) != 1 else ''}:", problems=problems,
        hint=f"Pass {'a dict {port: array}' if len(ports) > 1 else 'an array (or a dict)'} with: {expected} "
             "(a leading batch axis is accepted). `agentpkg info` lists the ports.")
