"""The spaces a Stable-Baselines3 model zip writes as text, read back without unpickling them.

SB3's JSON `data` stores each space as a cloudpickle (`:serialized:`, never decoded here) next to
the readable first-level attributes of the object: a Box's `dtype`, `_shape`, `low` and `high`
(numpy's `str` of the arrays), a Discrete's `n` and `start`, a MultiDiscrete's `nvec` and `start`,
a MultiBinary's `n`, a Dict's `spaces` (the `repr` of its dict: `{'pos': Box(-1.0, 1.0, (2,),
float32), 'cell': Discrete(4)}`). `space_from_fields` rebuilds the space from these.

numpy prints an array's floats with at most 8 fractional digits (its default print precision), so
a bound printed with 8 may have been rounded: `ReadSpace.rounded` names them, for the caller to
take the exact bounds from the environment where it agrees. A scalar (a Box's uniform bound in a
Dict's repr) is printed in full. An array numpy abbreviated (`...`, over 1,000 elements) cannot be
read: `UnreadableSpace` says so.
"""
from __future__ import annotations

import ast
import re
from dataclasses import dataclass, field

import numpy as np
from gymnasium import spaces

PRINT_PRECISION = 8  # numpy's default: fractional digits of a printed float
MAX_ELEMENTS = 1_000_000
_NUMBER = re.compile(r"[-+]?(?:(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?|inf|nan)", re.IGNORECASE)
_INT = re.compile(r"[-+]?\d+")
_DTYPE = re.compile(r"(?:float|int|uint)(?:8|16|32|64)|bool")
_TYPES = {"<class 'gymnasium.spaces.box.Box'>": "Box", "<class 'gymnasium.spaces.discrete.Discrete'>": "Discrete",
          "<class 'gymnasium.spaces.multi_binary.MultiBinary'>": "MultiBinary",
          "<class 'gymnasium.spaces.multi_discrete.MultiDiscrete'>": "MultiDiscrete",
          "<class 'gymnasium.spaces.dict.Dict'>": "Dict"}


class UnreadableSpace(Exception):
    """The text does not say the space exactly enough to rebuild it (the reason is the message)."""


@dataclass
class ReadSpace:
    space: spaces.Space
    rounded: list[str] = field(default_factory=list)  # "low of 'pos'": bounds that may be rounded


def _numbers(text: str, shape: tuple[int, ...], what: str) -> tuple[np.ndarray, bool]:
    """numpy's `str` of an array (or of a scalar) -> (float64 array of `shape`, maybe rounded)."""
    tokens = text.replace("[", " ").replace("]", " ").split()
    if "..." in text:
        # numpy elides a big array's middle: an image's bounds (0 and 255 everywhere) print as [[[0 0 0 ... 0 0 0] ...
        # Whole numbers that all agree are read as that one value; anything else cannot be read
        shown = [t for t in tokens if t != "..."]
        if not shown or len(set(shown)) != 1 or not re.fullmatch(r"-?\d+", shown[0]):
            raise UnreadableSpace(f"its {what} is abbreviated in the zip ({len(text)} characters with '...')")
        return np.full(shape, float(shown[0])), False
    if not tokens or not all(_NUMBER.fullmatch(t) for t in tokens):
        raise UnreadableSpace(f"its {what} is not a list of numbers: {text[:80]!r}")
    size = int(np.prod(shape))
    if len(tokens) not in (1, size):
        raise UnreadableSpace(f"its {what} has {len(tokens)} numbers for the shape {shape}")
    values = np.array([float(t) for t in tokens], dtype=np.float64)
    array = np.broadcast_to(values, shape).copy() if len(tokens) == 1 else values.reshape(shape)
    bracketed = text.strip().startswith("[")  # a numpy scalar's str is its shortest exact repr
    rounded = bracketed and any(len(t.lower().split("e")[0].partition(".")[2]) >= PRINT_PRECISION for t in tokens)
    return array, rounded


def _ints(text: object, what: str) -> list[int]:
    tokens = str(text).replace("[", " ").replace("]", " ").replace("(", " ").replace(")", " ").replace(",", " ").split()
    if not all(_INT.fullmatch(t) for t in tokens):
        raise UnreadableSpace(f"its {what} is not whole numbers: {str(text)[:80]!r}")
    return [int(t) for t in tokens]


def _shape(value: object, what: str = "shape") -> tuple[int, ...]:
    shape = tuple(_ints(value, what))
    if any(d < 0 for d in shape) or int(np.prod(shape)) > MAX_ELEMENTS:
        raise UnreadableSpace(f"its {what} {shape} is negative or over {MAX_ELEMENTS:,} elements")
    return shape


def _dtype(text: object) -> np.dtype:
    if not isinstance(text, str) or not _DTYPE.fullmatch(text):
        raise UnreadableSpace(f"its dtype {text!r} is not a plain numeric dtype")
    return np.dtype(text)


def _box(low_text: str, high_text: str, shape: tuple[int, ...], dtype: np.dtype, where: str) -> ReadSpace:
    low, low_rounded = _numbers(low_text, shape, "low bound")
    high, high_rounded = _numbers(high_text, shape, "high bound")
    if np.any(np.isnan(low)) or np.any(np.isnan(high)) or np.any(low > high):
        raise UnreadableSpace("its bounds are not low <= high")
    rounded = [f"{which} of {where}" for which, flag in (("low", low_rounded), ("high", high_rounded)) if flag]
    # float64 text of a float32 bound casts back to the same float32 (numpy prints the shortest repr)
    return ReadSpace(spaces.Box(low=low.astype(dtype), high=high.astype(dtype), shape=shape, dtype=dtype), rounded)


def _discrete(n: object, start: object) -> ReadSpace:
    (count,), (first,) = _ints(n, "n"), _ints(start, "start")
    if count < 1:
        raise UnreadableSpace(f"its n is {count}")
    return ReadSpace(spaces.Discrete(count, start=first))


def _multi_binary(n: object) -> ReadSpace:
    shape = list(_shape(n, "n"))
    if not shape or min(shape) < 1:
        raise UnreadableSpace(f"its n is {n!r}")
    return ReadSpace(spaces.MultiBinary(shape[0] if len(shape) == 1 else shape))


def _multi_discrete(nvec: object, start: object, dtype: np.dtype) -> ReadSpace:
    sizes = _ints(nvec, "nvec")
    firsts = _ints(start, "start") if start is not None else [0] * len(sizes)
    if not sizes or len(firsts) != len(sizes) or min(sizes) < 1 or len(sizes) > MAX_ELEMENTS:
        raise UnreadableSpace(f"its nvec {nvec!r} / start {start!r} are not one size per element")
    return ReadSpace(spaces.MultiDiscrete(sizes, dtype=dtype, start=firsts))


def space_from_fields(fields: object, where: str) -> ReadSpace:
    """A space from the readable fields SB3 wrote next to its pickle (`data["observation_space"]`)."""
    if not isinstance(fields, dict):
        raise UnreadableSpace("it is not an object with readable fields")
    kind = _TYPES.get(str(fields.get(":type:")))
    try:
        if kind == "Box":
            return _box(str(fields["low"]), str(fields["high"]), _shape(fields["_shape"]), _dtype(fields["dtype"]),
                        where)
        if kind == "Discrete":
            return _discrete(fields["n"], fields.get("start", 0))
        if kind == "MultiBinary":
            return _multi_binary(fields["n"])
        if kind == "MultiDiscrete":
            return _multi_discrete(fields["nvec"], fields.get("start"), _dtype(fields.get("dtype", "int64")))
        if kind == "Dict":
            return _dict_from_repr(str(fields["spaces"]), where)
    except KeyError as missing:
        raise UnreadableSpace(f"its readable fields lack {missing}") from None
    raise UnreadableSpace(f"its type {fields.get(':type:')} is not one the exporter reads")


# --- reprs: Box(-1.0, 1.0, (2,), float32), Discrete(4, start=1), MultiDiscrete([3 2]), {'k': ...} -------

def _split_top(text: str) -> list[str]:
    """`a, (b, c), 'd, e'` -> ['a', '(b, c)', "'d, e'"]: commas outside brackets and quotes."""
    parts, depth, quote, start, i = [], 0, "", 0, 0
    while i < len(text):
        char = text[i]
        if quote:
            if char == "\\":
                i += 1
            elif char == quote:
                quote = ""
        elif char in "'\"":
            quote = char
        elif char in "([{":
            depth += 1
        elif char in ")]}":
            depth -= 1
            if depth < 0:
                raise UnreadableSpace("its text has unbalanced brackets")
        elif char == "," and depth == 0:
            parts.append(text[start:i].strip())
            start = i + 1
        i += 1
    if depth or quote:
        raise UnreadableSpace("its text has unbalanced brackets or quotes")
    tail = text[start:].strip()
    return parts + [tail] if tail else parts


def _keyword(args: list[str], name: str) -> tuple[list[str], str | None]:
    plain = [a for a in args if not a.startswith(f"{name}=")]
    given = [a.partition("=")[2] for a in args if a.startswith(f"{name}=")]
    return plain, (given[0] if given else None)


def _space_from_repr(text: str, where: str) -> ReadSpace:
    match = re.fullmatch(r"(\w+)\((.*)\)", text.strip(), re.DOTALL)
    if match is None:
        raise UnreadableSpace(f"{where} is written {text[:80]!r}, not as a space")
    kind, args = match.group(1), _split_top(match.group(2))
    if kind == "Box" and len(args) == 4:
        return _box(args[0], args[1], _shape(args[2]), _dtype(args[3]), where)
    if kind == "Discrete":
        args, start = _keyword(args, "start")
        if len(args) == 1:
            return _discrete(args[0], start or 0)
    if kind == "MultiBinary" and len(args) == 1:
        return _multi_binary(args[0])
    if kind == "MultiDiscrete":
        args, start = _keyword(args, "start")
        if len(args) == 1:
            return _multi_discrete(args[0], start, np.dtype(np.int64))
    raise UnreadableSpace(f"{where} is a {kind}({', '.join(args)[:60]}), which the exporter does not read")


def _dict_from_repr(text: str, where: str) -> ReadSpace:
    text = text.strip()
    if not (text.startswith("{") and text.endswith("}")):
        raise UnreadableSpace(f"its spaces are written {text[:80]!r}, not as a dict")
    members: dict[str, spaces.Space] = {}
    rounded: list[str] = []
    for entry in _split_top(text[1:-1]):
        match = re.fullmatch(r"""('(?:[^'\\]|\\.)*'|"(?:[^"\\]|\\.)*")\s*:\s*(.*)""", entry, re.DOTALL)
        if match is None:
            raise UnreadableSpace(f"its spaces have an entry {entry[:80]!r} that is not 'key': space")
        key = ast.literal_eval(match.group(1))  # a string literal only (the pattern above)
        read = _space_from_repr(match.group(2), f"{where}['{key}']")
        members[key], rounded = read.space, rounded + read.rounded
    if not members:
        raise UnreadableSpace("its Dict has no spaces")
    return ReadSpace(spaces.Dict(members), rounded)
