"""Gymnasium spaces <-> agent ports: what `init` and `export` declare, and what `eval` checks.

`ports_for_spaces` turns an environment's observation and action spaces into the manifest's ports,
policy inputs and action transform; `check_spaces` lists every way an environment's spaces differ
from a manifest's ports. The mapping, one rule per space kind:

- Box (float) -> a `vector` port with the space's shape and dtype; `range` only where every bound
  is finite (an infinite or float-max bound means "unbounded", so no range is declared);
- Discrete(n) -> an `index` port (int64, shape [1], `n`) as an observation, a `discrete_action`
  port (`n`, transform `argmax`: the policy outputs n scores) as the action;
- MultiBinary(n) observation -> a float32 `vector` port with range [0, 1];
- MultiDiscrete(nvec) observation -> a float32 `vector` port with range [0, nvec - 1] per element
  (the policy one-hot encodes it, as Stable-Baselines3 does);
- a uint8 Box of 3 axes with 1, 3 or 4 channels first or last -> an `image` port (mono8, rgb8 or
  rgba8; layout HWC or CHW, channels last where both fit), fed to the policy as uint8;
- Dict (flat) -> one port and one ONNX input per key, keys sorted as Gymnasium / SB3 order them;
- MultiDiscrete(nvec) action -> a `multi_discrete_action` port (int64, range [0, nvec - 1]), and
  MultiBinary(n) -> a `multi_binary_action` port (int64, range [0, 1]): the graph chooses the
  whole numbers itself (transform `identity`).

Everything else (Tuple, Text, Graph, Sequence, nested Dict, integer Box) is refused with an `UnsupportedSpace` saying what is not supported. No torch here.
"""
from __future__ import annotations

import numpy as np
from gymnasium import spaces

from agentpkg.manifests.errors import ManifestError, did_you_mean
from agentpkg.manifests.manifest import AgentManifest
from agentpkg.manifests.numbers import parse_float, parse_int
from agentpkg.manifests.problems import Problem, Where

# Bounds this large are gymnasium's way of writing "unbounded" in float32 (np.finfo(float32).max).
UNBOUNDED = 1e30

OBSERVATION_PORT = "observation"
OBSERVATION_INPUT = "obs"
ACTION_PORT = "action"


class UnsupportedSpace(ManifestError):
    """A space (or a part of one) that agentpkg cannot declare as ports."""

    code = "unsupported_space"


def _refuse(where: str, space: object, why: str) -> UnsupportedSpace:
    return UnsupportedSpace(
        f"{where}: {space} is not supported: {why}",
        hint="Supported: Box (float, or uint8 images), Discrete, MultiBinary and MultiDiscrete observations, a flat "
             "Dict of those; Box, Discrete, MultiDiscrete or MultiBinary actions. Wrap the environment (e.g. gymnasium.wrappers.FlattenObservation) "
             "to bring it to one of these.",
    )


def finite_range(low: np.ndarray, high: np.ndarray, dtype=np.float64) -> list | None:
    """The port `range` for these bounds: scalars when uniform, per-element lists; None if any is unbounded."""
    low, high = np.asarray(low, dtype=np.float64).ravel(), np.asarray(high, dtype=np.float64).ravel()
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        return None
    if np.any(np.abs(low) >= UNBOUNDED) or np.any(np.abs(high) >= UNBOUNDED):
        return None
    if np.all(low == low[0]) and np.all(high == high[0]):
        return [_short(low[0], dtype), _short(high[0], dtype)]
    return [[_short(v, dtype) for v in low], [_short(v, dtype) for v in high]]


def _short(value: float, dtype) -> float:
    """-1.2 rather than -1.2000000476837158 for a float32 bound: the shortest text that rounds back."""
    return float(str(np.float32(value))) if np.dtype(dtype) == np.float32 else float(value)


def is_image_box(space: spaces.Box) -> bool:
    """As SB3 sees images: 3-D uint8 boxes."""
    return len(space.shape) == 3 and space.dtype == np.uint8


IMAGE_CHANNELS = {1: "mono8", 3: "rgb8", 4: "rgba8"}  # an 8-bit image's encoding by its channels


def image_layout(shape: tuple[int, ...]) -> str | None:
    """"HWC" or "CHW" for a 3-D image shape, by where its 1, 3 or 4 channels are (channels last when both fit,
    as Gymnasium's image environments give them); None when neither axis holds an image's channels."""
    if shape[-1] in IMAGE_CHANNELS:
        return "HWC"
    return "CHW" if shape[0] in IMAGE_CHANNELS else None


def image_port(name: str, space: spaces.Box, where: str, layout: str | None = None) -> dict:
    """An `image` port for a uint8 image Box: its encoding from its channels (1 mono8, 3 rgb8, 4 rgba8)."""
    shape = [int(d) for d in space.shape]
    layout = layout or image_layout(space.shape)
    if layout is None:
        raise _refuse(where, space, f"an 8-bit image has 1, 3 or 4 channels in its first or last axis, not {shape}; "
                                    "stacked frames are declared with --frame-stack N on the single frame")
    channels = shape[-1] if layout == "HWC" else shape[0]
    port = {"name": name, "role": "observation", "type": "image", "shape": shape, "dtype": "uint8", "unit": "1",
            "encoding": IMAGE_CHANNELS[channels], "layout": layout}
    bounds = finite_range(space.low, space.high, np.float64)
    if bounds is not None and bounds != [0.0, 255.0]:
        port["range"] = bounds
    return port


def _observation_port(name: str, space: object, where: str) -> dict:
    if isinstance(space, spaces.Box):
        if is_image_box(space):
            return image_port(name, space, where)
        if space.dtype not in (np.float32, np.float64):
            raise _refuse(where, space, f"a Box of {space.dtype}: only float32 / float64 boxes map to ports")
        port = {"name": name, "role": "observation", "type": "vector", "shape": [int(d) for d in space.shape],
                "dtype": str(space.dtype), "unit": "1"}
        bounds = finite_range(space.low, space.high, space.dtype)
        if bounds is not None:
            port["range"] = bounds
        return port
    if isinstance(space, spaces.Discrete):
        if int(space.start) != 0:
            raise _refuse(where, space, f"a Discrete space starting at {space.start} (only start = 0)")
        n = int(space.n)
        return {"name": name, "role": "observation", "type": "index", "shape": [1], "dtype": "int64",
                "unit": "1", "n": n, "range": [0.0, float(n - 1)]}
    if isinstance(space, spaces.MultiBinary):
        shape = [int(d) for d in np.atleast_1d(space.shape)]
        if len(shape) != 1:
            raise _refuse(where, space, "a multi-dimensional MultiBinary (only MultiBinary(n))")
        return {"name": name, "role": "observation", "type": "vector", "shape": shape, "dtype": "float32",
                "unit": "1", "range": [0.0, 1.0], "description": "MultiBinary: each value 0 or 1"}
    if isinstance(space, spaces.MultiDiscrete):
        nvec = np.asarray(space.nvec)
        if nvec.ndim != 1 or np.any(np.asarray(space.start) != 0):
            raise _refuse(where, space, "a multi-dimensional MultiDiscrete or one with start != 0")
        high = [float(n - 1) for n in nvec]
        return {"name": name, "role": "observation", "type": "vector", "shape": [len(nvec)], "dtype": "float32",
                "unit": "1", "range": finite_range(np.zeros(len(nvec)), np.array(high)),
                "description": f"MultiDiscrete nvec={[int(n) for n in nvec]}: integers, one-hot encoded by the policy"}
    if isinstance(space, spaces.Dict):
        raise _refuse(where, space, "a Dict inside a Dict (flatten the nested keys)")
    raise _refuse(where, space, "no port type for this space")


def observation_ports(observation_space: object) -> list[dict]:
    """One port per observation (one per Dict key, in the space's sorted key order)."""
    if isinstance(observation_space, spaces.Dict):
        if not observation_space.spaces:
            raise _refuse("observation space", observation_space, "an empty Dict")
        return [_observation_port(str(key), sub, f"observation space['{key}']")
                for key, sub in sorted(observation_space.spaces.items())]
    return [_observation_port(OBSERVATION_PORT, observation_space, "observation space")]


def action_port(action_space: object, name: str = ACTION_PORT) -> tuple[dict, str]:
    """(the action port, the policy transform): Box -> identity (the graph outputs the action), Discrete -> argmax."""
    if isinstance(action_space, spaces.Box):
        if action_space.dtype not in (np.float32, np.float64):
            raise _refuse("action space", action_space, f"a Box of {action_space.dtype} (only float actions)")
        port = {"name": name, "role": "action", "type": "vector", "shape": [int(d) for d in action_space.shape],
                "dtype": "float32", "unit": "1"}
        bounds = finite_range(action_space.low, action_space.high, action_space.dtype)
        if bounds is not None:
            port["range"] = bounds
        return port, "identity"
    if isinstance(action_space, spaces.Discrete):
        if int(action_space.start) != 0:
            raise _refuse("action space", action_space, f"a Discrete space starting at {action_space.start}")
        return {"name": name, "role": "action", "type": "discrete_action", "shape": [1], "dtype": "int64",
                "unit": "1", "n": int(action_space.n)}, "argmax"
    if isinstance(action_space, spaces.MultiDiscrete):
        nvec = np.asarray(action_space.nvec)
        if nvec.ndim != 1 or np.any(np.asarray(action_space.start) != 0):
            raise _refuse("action space", action_space, "a multi-dimensional MultiDiscrete or one with start != 0")
        return {"name": name, "role": "action", "type": "multi_discrete_action", "shape": [len(nvec)],
                "dtype": "int64", "unit": "1", "range": [0.0, [float(n - 1) for n in nvec]]}, "identity"
    if isinstance(action_space, spaces.MultiBinary):
        shape = [int(d) for d in np.atleast_1d(action_space.shape)]
        if len(shape) != 1:
            raise _refuse("action space", action_space, "a multi-dimensional MultiBinary (only MultiBinary(n))")
        return {"name": name, "role": "action", "type": "multi_binary_action", "shape": shape, "dtype": "int64",
                "unit": "1", "range": [0.0, 1.0]}, "identity"
    raise _refuse("action space", action_space, "no action port type for this space")


def ports_for_spaces(observation_space: object, action_space: object) -> tuple[list[dict], list[dict], str]:
    """(ports, policy inputs, transform) for an agent acting in an environment with these spaces.

    The dicts are manifest TOML tables (`[[ports]]`, `[[policy.inputs]]`). A single observation is
    the port `observation` fed to the ONNX input `obs`; a Dict feeds one ONNX input per key, named
    after the key.
    """
    obs = observation_ports(observation_space)
    names = {p["name"] for p in obs}
    act, transform = action_port(action_space, ACTION_PORT if ACTION_PORT not in names else "policy_action")
    if isinstance(observation_space, spaces.Dict):
        inputs = [{"name": p["name"], "ports": [p["name"]]} for p in obs]
    else:
        inputs = [{"name": OBSERVATION_INPUT, "ports": [obs[0]["name"]]}]
    return [*obs, act], inputs, transform


# --- checking an environment against a manifest ---------------------------------------------------

def _ranges_equal(a: list | None, b: list | None, size: int) -> bool:
    if a is None or b is None:
        return a is None and b is None
    a_low, a_high = (np.broadcast_to(np.asarray(v, dtype=float), (size,)) for v in a)
    b_low, b_high = (np.broadcast_to(np.asarray(v, dtype=float), (size,)) for v in b)
    # float32 spaces round their bounds; compare at float32 precision
    return bool(np.allclose(a_low, b_low, rtol=1e-6, atol=1e-6) and np.allclose(a_high, b_high, rtol=1e-6, atol=1e-6))


def _show_range(value: list | None) -> str:
    return "none (unbounded)" if value is None else str(value)


_FLOATS = ("float32", "float64")
_DISCRETE = ("index", "discrete_action")
_CHOICES = ("multi_discrete_action", "multi_binary_action")  # whole-number actions with a range


def _port_differences(port, expected: dict, what: str, *, action: bool) -> list[Problem]:
    head = f"{what} ({port.summary()}) vs the environment's {expected['space']}"
    diffs = []
    if expected["type"] in _DISCRETE:
        if port.type != expected["type"]:
            diffs.append(f"type differs: {port.type} vs {expected['type']}")
        elif port.n != expected["n"]:
            diffs.append(f"n differs: {port.n} vs {expected['n']}")
    elif port.type in _DISCRETE:
        diffs.append(f"type differs: {port.type} (integers in [0, {port.n})) vs a continuous {expected['type']}")
    elif (port.type in _CHOICES or expected["type"] in _CHOICES) and port.type != expected["type"]:
        diffs.append(f"type differs: {port.type} vs {expected['type']}")
    if list(port.shape) != expected["shape"]:
        diffs.append(f"shape differs: {list(port.shape)} vs {expected['shape']}")
    same_kind = (port.dtype in _FLOATS) == (expected["dtype"] in _FLOATS)
    if not same_kind and not any(d.startswith("type differs") for d in diffs):
        diffs.append(f"dtype differs: {port.dtype} vs {expected['dtype']}")
    if not diffs and port.type not in _DISCRETE:
        declared = None if port.range is None else [v for v in port.range]
        env = expected.get("range")
        if declared is None and env is not None and not action:
            pass  # an observation port that promises nothing about its range accepts any values
        elif not _ranges_equal(declared, env, port.size):
            diffs.append(f"range differs: {_show_range(declared)} vs {_show_range(env)}")
    return [Problem(Where(port=port.name, label=head), d) for d in diffs]


def _expected(port_dict: dict, space: object) -> dict:
    return {**port_dict, "space": str(space)}


def check_spaces(manifest: AgentManifest, observation_space: object, action_space: object) -> list[Problem]:
    """Every mismatch between an environment's spaces and the manifest's ports ([] if they fit).

    Shapes, dtypes (float vs integer), bounds, `n` and Dict keys are compared. Raises
    UnsupportedSpace for a space agentpkg cannot represent at all.
    """
    problems: list[Problem] = []
    inputs = {p.name: p for p in manifest.input_ports}
    env_obs = observation_ports(observation_space)
    if isinstance(observation_space, spaces.Dict):
        keys = {p["name"] for p in env_obs}
        for key in sorted(keys - set(inputs)):
            problems.append(Problem(Where(port=key, label=f"observation['{key}']"), f"the environment observes it, "
                                    f"but {manifest.name} has no port '{key}' (its input ports: {', '.join(inputs)})"))
        for name in sorted(set(inputs) - keys):
            problems.append(Problem(Where(port=name, label=f"port '{name}'"), f"{manifest.name} needs it, but the "
                                    f"environment's Dict observation has no key '{name}' (keys: {', '.join(sorted(keys))})"))
        for expected in env_obs:
            if expected["name"] in inputs:
                sub = observation_space.spaces[expected["name"]]
                problems += _port_differences(inputs[expected["name"]], _expected(expected, sub),
                                              f"port '{expected['name']}'", action=False)
    elif len(inputs) != 1:
        problems.append(Problem(Where(label="observation"), f"the environment gives one "
                                f"{type(observation_space).__name__} observation, but {manifest.name} has {len(inputs)} "
                                f"input ports ({', '.join(inputs)}): a Dict observation with these keys would feed them"))
    else:
        port = next(iter(inputs.values()))
        problems += _port_differences(port, _expected(env_obs[0], observation_space), f"port '{port.name}'",
                                      action=False)
    act, _ = action_port(action_space, manifest.action_port.name)
    problems += _port_differences(manifest.action_port, _expected(act, action_space),
                                  f"action port '{manifest.action_port.name}'", action=True)
    return problems


# --- moving values between an environment and ports -------------------------------------------------

def observation_to_ports(manifest: AgentManifest, observation_space: object, observation) -> dict[str, np.ndarray]:
    """One environment observation -> {port name: array of the port's shape and dtype}."""
    if isinstance(observation_space, spaces.Dict):
        values = {key: observation[key] for key in observation_space.spaces}
    else:
        values = {manifest.input_ports[0].name: observation}
    return {name: np.asarray(value).astype(manifest.port(name).dtype, copy=False).reshape(manifest.port(name).shape)
            for name, value in values.items()}


def action_to_env(action_space: spaces.Space, action: np.ndarray):
    """An action port value -> what `env.step` takes (an int for Discrete, the space's shape for Box)."""
    if isinstance(action_space, spaces.Discrete):
        return int(np.asarray(action).reshape(-1)[0])
    return np.asarray(action, dtype=action_space.dtype).reshape(action_space.shape)


# --- spaces written on a command line -------------------------------------------------------------

SPACE_GRAMMAR = ("box:SHAPE[:LOW,HIGH] (SHAPE = 3 or 2x3; e.g. box:3, box:1:-2,2), discrete:N, "
                 "multibinary:N, multidiscrete:N1,N2")
MAX_SPACE_SIZE = 1_000_000  # elements: a bigger port is a typo, not an agent


def _positive_ints(text: str, sep: str, what: str, spec: str) -> list[int]:
    try:
        values = [parse_int(v) for v in text.split(sep)]
    except ValueError as error:
        raise ManifestError(f"'{spec}': {what} must be whole numbers separated by '{sep}', not '{text}': {error}",
                            hint=f"Spaces are written {SPACE_GRAMMAR}.") from None
    if not values or any(v < 1 for v in values):
        raise ManifestError(f"'{spec}': {what} must be >= 1, not '{text}'", hint=f"Spaces are written {SPACE_GRAMMAR}.")
    if int(np.prod(values)) > MAX_SPACE_SIZE:
        raise ManifestError(f"'{spec}': {int(np.prod(values)):,} elements is over the limit of {MAX_SPACE_SIZE:,}")
    return values


def parse_bounds(text: str, spec: str) -> tuple[float, float]:
    """`-2,2` -> (-2.0, 2.0); `-inf,inf` is allowed (unbounded)."""
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError("give two numbers")
        low, high = (_bound(p) for p in parts)
    except ValueError as error:
        raise ManifestError(f"'{spec}': bounds are LOW,HIGH (e.g. -2,2), not '{text}': {error}") from None
    if low > high:
        raise ManifestError(f"'{spec}': bounds {text} are not LOW,HIGH with LOW <= HIGH")
    return low, high


def _bound(text: str) -> float:
    """A plain ASCII decimal (`manifests.numbers`), or inf written as `inf`, `+inf` or `-inf`."""
    if text in ("inf", "+inf", "-inf"):
        return float(text)
    return parse_float(text)


def parse_space(spec: str, bounds: str | None = None) -> spaces.Space:
    """A Gymnasium space from its command-line form (`box:3`, `box:1:-2,2`, `discrete:5`, ...)."""
    kind, _, rest = spec.strip().partition(":")
    kind = kind.lower()
    known = ("box", "discrete", "multibinary", "multidiscrete")
    if kind not in known:
        raise ManifestError(f"'{spec}' is not a space{did_you_mean(kind, known)}",
                            hint=f"Spaces are written {SPACE_GRAMMAR}.")
    if not rest:
        raise ManifestError(f"'{spec}': give the {kind} space its size (e.g. {kind}:3)",
                            hint=f"Spaces are written {SPACE_GRAMMAR}.")
    if kind != "box" and bounds is not None:
        raise ManifestError(f"'{spec}': a range applies to box spaces only")
    if kind == "box":
        shape_text, _, bounds_text = rest.partition(":")
        shape = _positive_ints(shape_text, "x", "the shape", spec)
        if bounds_text and bounds is not None:
            raise ManifestError(f"'{spec}' has bounds and --range gives others: give them once")
        given = bounds_text or bounds
        low, high = parse_bounds(given, spec) if given else (-np.inf, np.inf)
        return spaces.Box(low=low, high=high, shape=tuple(shape), dtype=np.float32)
    if kind == "discrete":
        (n,) = _one(_positive_ints(rest, ",", "n", spec), spec)
        return spaces.Discrete(n)
    if kind == "multibinary":
        (n,) = _one(_positive_ints(rest, ",", "n", spec), spec)
        return spaces.MultiBinary(n)
    return spaces.MultiDiscrete(_positive_ints(rest, ",", "the sizes", spec))


def _one(values: list[int], spec: str) -> list[int]:
    if len(values) != 1:
        raise ManifestError(f"'{spec}': give one number")
    return values
