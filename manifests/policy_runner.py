"""Running an agent's ONNX policy as its manifest declares: the one implementation every caller uses.

`PolicyRunner(plan, model_bytes)` is built once per agent with everything precomputed from its plan
(`manifests/runner_plan.py`: the manifest's ports and policy table as plain data; a manifest is
turned into one with `RunnerPlan.of`, which every function here does when given a manifest): per
ONNX input an `InputLayout` (its ports, shape, dtype, flat bounds, normalisation), the action
transform, and the recurrent states it carries (`StateSlot`). Its parts:

- `inputs(values, rows)`: port values -> the ONNX feeds: each port cast to its input's dtype, the
  ports of one input concatenated flat in order, reshaped to `[rows, *shape]`, normalised
  `(x - mean) / std` where the manifest says. A uint8 image stays uint8.
- `check(observation, strict)`: what a caller passed -> arrays of the ports' dtypes, the batch and
  every problem (`manifests/port_check.py`: one message per port, naming what it expects).
- `run(feeds)`: the ONNX call. Recurrent states (`[policy] state`) are fed from what the last call
  returned and replaced by the graph's next state; `reset()` puts them back to their `initial`
  value (those declared `reset = "never"` stay).
- `act(observation, strict=...)`: check, inputs, run, transform; one sample gives one action, a
  leading batch axis a batch, and wrong inputs raise InterfaceMismatch listing every problem. One
  sample given exactly as declared (arrays of the ports' dtype and shape) takes `_fast_inputs`:
  a dtype/shape test and one finiteness (or, strict, range) test per input, then the same
  concatenation and normalisation as `inputs`; anything else takes the checked path.
- `act_batch(values)` / `act_one(values)`: the same without the checks, for values checked already
  (the runtime's bus checks every message, verify samples inside the ranges).
- `bind(first_values)`: the runtime's one-sample path on preallocated buffers (onnxruntime IO
  binding, `manifests/policy_binding.py`), which paid in the whole-stack benchmark (111 -> 92 us
  per call in the loop, bench/bench_runtime.py); tests check it against `act_one` call by call
  (tests/test_policy_runner.py, tests/test_runtime_speed.py).

Callers: `client.agent.Agent` (the Python API, and `client.gym_policy` through it), the runtime's
`AgentNode`, `agentpkg export`'s parity check, and verify's sampled run, whose feeds come from
`inputs` while the run itself happens in `manifests/package_io/sandbox.py`'s child (the policy is untrusted
there). No torch and no `onnx` on this path.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from operator import itemgetter
from typing import TYPE_CHECKING

import numpy as np
import onnxruntime as ort

from agentpkg.manifests.errors import InterfaceMismatch
from agentpkg.manifests.port_check import check_keys, check_range, convert, refuse
from agentpkg.manifests.problems import NOWHERE, Problem
from agentpkg.manifests.runner_plan import InputPlan, PortPlan, RunnerPlan, StatePlan

if TYPE_CHECKING:
    from agentpkg.manifests.manifest import AgentManifest
    from agentpkg.manifests.policy_binding import BoundRunner
    from agentpkg.manifests.ports import Port

    Spec = AgentManifest | RunnerPlan

# A port without a range still refuses inf: the bounds are the largest finite float32.
_FINITE = float(np.finfo(np.float32).max)

def session_from_bytes(model_bytes: bytes) -> ort.InferenceSession:
    options = ort.SessionOptions()
    # One thread: a single-sample policy is latency-bound, and the other core runs the simulation.
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    return ort.InferenceSession(model_bytes, sess_options=options, providers=["CPUExecutionProvider"])


def as_plan(spec: Spec) -> RunnerPlan:
    """The runner's plan of a manifest (or the plan itself)."""
    return spec if isinstance(spec, RunnerPlan) else RunnerPlan.of(spec)


def input_layout(spec: Spec, name: str) -> tuple[list[int], str]:
    """The shape without batch and the dtype ONNX input `name` must have."""
    plan = as_plan(spec)
    policy_input = next(i for i in plan.inputs if i.name == name)
    return _layout_of([plan.port(p) for p in policy_input.ports])


def _layout_of(ports: list[Port] | list[PortPlan]) -> tuple[list[int], str]:
    if len(ports) == 1:
        return list(ports[0].shape), ports[0].dtype
    return [sum(p.size for p in ports)], ports[0].dtype


def output_layout(spec: Spec) -> list[int]:
    plan = as_plan(spec)
    action = plan.action_port
    return [action.n or 0] if plan.transform == "argmax" else list(action.shape)


def output_dtype(spec: Spec) -> str:
    """The ONNX output's dtype: float32 (scores for argmax, continuous actions), or a whole-number action
    port's own dtype (the graph chose the action itself: MultiDiscrete, MultiBinary)."""
    plan = as_plan(spec)
    dtype = plan.action_port.dtype
    return dtype if plan.transform != "argmax" and dtype.startswith("int") else "float32"


def action_bounds(spec: Spec) -> tuple[np.ndarray, np.ndarray] | None:
    """The action port's declared (low, high) as float32 arrays of its shape; None without a range."""
    plan = as_plan(spec)
    action = plan.action_port
    bounds = action.bounds() if plan.transform != "argmax" else None
    if bounds is None:
        return None
    low, high = (np.asarray(b, dtype=np.float32).reshape(action.shape) for b in bounds)
    return low, high


def apply_transform(out: np.ndarray, transform: str, scale: np.ndarray | None,
                    bounds: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """A batch of raw policy outputs -> actions, as the manifest's `policy.transform` and `scale` say.

    `tanh` squashes then scales; `clip` scales then clips to the action port's declared range
    (`bounds`), so its actions are always inside that range: clip with scale 2 and range [-2, 2]
    maps a raw 0.7 to 1.4 and a raw 1.5 to 2.0.
    """
    if transform == "argmax":
        return out.argmax(axis=-1).astype(np.int64)[:, None]
    if transform == "tanh":
        out = np.tanh(out)
    if scale is not None:
        out = out * scale
    if transform == "clip":
        if bounds is None:
            raise ValueError("transform 'clip' clips to the action port's range: pass its bounds (action_bounds)")
        out = np.clip(out, bounds[0], bounds[1])
    return out


@dataclass
class InputLayout:
    """One ONNX input: the ports that feed it and everything a call needs, precomputed."""

    name: str
    ports: list[Port] | list[PortPlan]
    shape: tuple[int, ...]  # without the batch axis
    dtype: np.dtype
    low: np.ndarray  # flat, one value per element of the concatenated ports
    high: np.ndarray
    mean: np.ndarray | None
    std: np.ndarray | None
    integral: bool = False  # integer or bool values: always finite
    unbounded: bool = False  # integral and no port declares a range: every value is in range
    all_true: bytes = b""  # the bytes of an all-True mask of one sample

    def __post_init__(self) -> None:
        self.all_true = b"\x01" * self.low.size

    @classmethod
    def build(cls, plan: RunnerPlan, policy_input: InputPlan) -> InputLayout:
        return cls.of(policy_input.name, [plan.port(p) for p in policy_input.ports], policy_input.mean,
                      policy_input.std)

    @classmethod
    def of(cls, name: str, ports: list[Port] | list[PortPlan], mean: tuple[float, ...] | list[float] | None = None,
           std: tuple[float, ...] | list[float] | None = None) -> InputLayout:
        """The layout of ONNX input `name` fed by `ports` (a manifest's, or an export's before its manifest exists)."""
        shape, dtype = _layout_of(ports)
        lows, highs = [], []
        for port in ports:
            bounds = port.bounds()
            low, high = bounds if bounds is not None else (np.full(port.size, -_FINITE), np.full(port.size, _FINITE))
            lows.append(low)
            highs.append(high)
        dt = np.dtype(dtype)
        flat = (-1,) if len(ports) > 1 else tuple(shape)
        centre = spread = None
        if mean is not None:
            centre = np.asarray(mean, dtype=dt).reshape(flat)
            spread = np.asarray(std, dtype=dt).reshape(flat)
        # bounds shaped like one sample, so a batch broadcasts against them; in the input's dtype for floats
        # (no upcast on the hot path), float64 for integer and bool ports (a float32 max has no int64 value)
        bound = dt if dt.kind == "f" else np.dtype(np.float64)
        integral = dt.kind != "f"
        return cls(name, ports, tuple(shape), dt,
                   np.concatenate(lows).astype(bound).reshape(flat), np.concatenate(highs).astype(bound).reshape(flat),
                   centre, spread, integral=integral, unbounded=integral and all(p.range is None for p in ports))

    def finite(self, x: np.ndarray) -> bool:
        """True when every value of one sample is finite. Comparing the bytes of the mask is twice as
        fast as `.all()` (a reduction) on a vector this small."""
        return self.integral or np.isfinite(x).tobytes() == self.all_true

    def in_range(self, x: np.ndarray) -> bool:
        """True when every value of one sample is finite and inside the declared range (NaN fails every
        comparison, and the bounds of a port without a range are finite)."""
        return self.unbounded or ((self.low <= x) & (x <= self.high)).tobytes() == self.all_true

    def feed(self, values: Mapping[str, object], rows: int) -> np.ndarray:
        """This input for `rows` samples of the ports' values (each cast to the input's dtype first)."""
        parts = [np.asarray(values[p.name], dtype=self.dtype) for p in self.ports]
        x = parts[0] if len(parts) == 1 else np.concatenate([a.reshape(rows, -1) for a in parts], axis=1)
        return self.normalised(x.reshape(rows, *self.shape))

    def normalised(self, x: np.ndarray) -> np.ndarray:
        """`(x - mean) / std` where the manifest normalises this input, else x."""
        return x if self.mean is None else (x - self.mean) / self.std


@dataclass
class StateSlot:
    """A recurrent state: its port, the ONNX input and output that carry it, its initial value [1, *shape]."""

    port: PortPlan
    input: str
    output: str
    initial: np.ndarray

    @classmethod
    def build(cls, plan: RunnerPlan, binding: StatePlan) -> StateSlot:
        port = plan.port(binding.port)
        initial = port.initial_values().astype(port.dtype).reshape(1, *port.shape)
        return cls(port, binding.input, binding.output, initial)

    def start(self, rows: int) -> np.ndarray:
        return np.repeat(self.initial, rows, axis=0)


def feeds_for(spec: Spec, values: Mapping[str, object], rows: int) -> dict[str, np.ndarray]:
    """Every ONNX input for `rows` samples of port values, recurrent states at their initial value, built
    without a session: verify's sampled run feeds these to the untrusted model in its sandbox."""
    plan = as_plan(spec)
    feeds = {i.name: InputLayout.build(plan, i).feed(values, rows) for i in plan.inputs}
    feeds.update({b.input: StateSlot.build(plan, b).start(rows) for b in plan.states})
    return feeds


class PolicyRunner:
    """An agent's policy as its manifest declares it: `act` for callers, `act_one` / `act_batch` for the runtime."""

    def __init__(self, spec: Spec, model_bytes: bytes):
        plan = self.plan = as_plan(spec)
        self.session = session_from_bytes(model_bytes)
        self.who = f"{plan.name} {plan.version}"
        self.ports = plan.input_ports
        self.layouts = [InputLayout.build(plan, i) for i in plan.inputs]
        self._dtype_of = {p.name: layout.dtype for layout in self.layouts for p in layout.ports}
        self._transform = plan.transform
        self._scale = None if plan.scale is None else np.asarray(plan.scale, dtype=np.float32)
        self._bounds = action_bounds(plan)  # float32, once: `clip` runs on the hot path
        # identity without scale changes nothing: skip the call (a tenth of the budget on a small policy)
        self._plain = plan.transform == "identity" and plan.scale is None
        self.states = [StateSlot.build(plan, b) for b in plan.states]
        self.outputs = [plan.output, *(s.output for s in self.states)]
        self._carried: list[np.ndarray] | None = None  # per state [rows, *shape]; None: start from initial
        # the fast path, per ONNX input: (layout, a getter for its ports or None for one port, the first
        # port's name, the ports' shapes, the one-sample ONNX shape); several ports concatenate flat, so
        # only ports of one axis take it
        self._fast = [(layout, itemgetter(*[p.name for p in layout.ports]) if len(layout.ports) > 1 else None,
                       layout.ports[0].name, [tuple(p.shape) for p in layout.ports], (1, *layout.shape))
                      for layout in self.layouts
                      if len(layout.ports) == 1 or all(len(p.shape) == 1 for p in layout.ports)]
        if len(self._fast) != len(self.layouts):
            self._fast = []  # a multi-axis port concatenated with others: always the checked path
        self._port_count = len(self.ports)
        self._only_port = self.ports[0].name

    # The parts ---------------------------------------------------------------------------------
    def inputs(self, values: Mapping[str, object], rows: int | None = None) -> dict[str, np.ndarray]:
        """The ONNX inputs (recurrent states aside) for `rows` samples of port values; `rows` defaults to the
        leading axis of the first port's value (a batch)."""
        if rows is None:
            rows = len(values[self.layouts[0].ports[0].name])  # type: ignore[arg-type]
        return {layout.name: layout.feed(values, rows) for layout in self.layouts}

    def check(self, observation: object, *, strict: bool = False
              ) -> tuple[dict[str, np.ndarray], int | None, list[Problem]]:
        """(the values as arrays of their ports' dtypes, the batch size or None for one sample, every problem).

        `observation` is a dict {input port: value} or, for an agent with one input port, the value;
        with `strict`, values outside a port's declared range are problems too.
        """
        ports, names = self.ports, [p.name for p in self.ports]
        problems: list[Problem] = []
        if isinstance(observation, Mapping):
            problems = check_keys(names, observation.keys())
            values = {str(k): v for k, v in observation.items()}
        elif len(ports) == 1:
            values = {names[0]: observation}
        else:
            return {}, None, [Problem(NOWHERE, f"got {type(observation).__name__}, but this agent has {len(ports)} "
                                      f"input ports ({', '.join(names)}): pass a dict {{port name: array}}")]
        arrays: dict[str, np.ndarray] = {}
        batches: dict[str, int | None] = {}
        for port in ports:
            if port.name not in values:
                continue
            converted = convert(port, values[port.name], self._dtype_of[port.name], problems)
            if converted is not None:
                arrays[port.name], batches[port.name] = converted
                if strict:
                    check_range(port, arrays[port.name], problems)
        if len(set(batches.values())) > 1:
            shown = ", ".join(f"{n}: {'one sample' if b is None else f'a batch of {b}'}" for n, b in batches.items())
            problems.append(Problem(NOWHERE, f"the ports disagree on the batch ({shown}); give every port the same "
                                    "leading axis"))
        return arrays, next(iter(batches.values()), None), problems

    def run(self, feeds: dict[str, np.ndarray]) -> np.ndarray:
        """The ONNX output (before the action transform) for these inputs; recurrent states carried."""
        if not self.states:
            return self.session.run(self.outputs, feeds)[0]
        rows = next(iter(feeds.values())).shape[0]
        feeds = {**feeds, **{slot.input: value for slot, value in zip(self.states, self._state(rows))}}
        out = self.session.run(self.outputs, feeds)
        self._carried = [np.asarray(value).reshape(rows, *slot.port.shape)
                         for slot, value in zip(self.states, out[1:])]
        return out[0]

    def transform(self, out: np.ndarray) -> np.ndarray:
        """A batch of raw ONNX outputs -> actions (for callers that run the session themselves)."""
        return apply_transform(out, self._transform, self._scale, self._bounds)

    def reset(self) -> None:
        """Start of an episode: recurrent states back to their initial value (those with reset = "never" stay)."""
        if self._carried is None:
            return
        if all(slot.port.resets_each_episode for slot in self.states):
            self._carried = None
            return
        rows = self._carried[0].shape[0]
        self._carried = [slot.start(rows) if slot.port.resets_each_episode else value
                         for slot, value in zip(self.states, self._carried)]

    def _state(self, rows: int) -> list[np.ndarray]:
        if self._carried is None:
            self._carried = [slot.start(rows) for slot in self.states]
        elif self._carried[0].shape[0] != rows:
            raise InterfaceMismatch(
                f"{self.who}: the recurrent state is carried for a batch of {self._carried[0].shape[0]}, and this "
                f"call has {rows}", hint="Call reset() before changing the batch size.")
        return self._carried

    # Acting ------------------------------------------------------------------------------------
    def act(self, observation: object, *, strict: bool = False) -> np.ndarray:
        """The action for one sample (the action port's shape) or for a batch ([B, *action shape]), checked."""
        feeds = self._fast_inputs(observation, strict)
        batch = None
        if feeds is None:
            values, batch, problems = self.check(observation, strict=strict)
            if problems:
                raise refuse(self.who, problems, self.ports)
            feeds = self.inputs(values, 1 if batch is None else batch)
        action = self.run(feeds)
        if not self._plain:
            action = self.transform(action)
        return action[0] if batch is None else action

    def act_batch(self, values: Mapping[str, object]) -> np.ndarray:
        """Actions for a batch of port values already checked (each [B, *port shape] or [B, size])."""
        return self.transform(self.run(self.inputs(values)))

    def act_one(self, values: Mapping[str, object]) -> np.ndarray:
        """The action for one sample of port values already checked (the runtime's path without IO binding)."""
        return self.transform(self.run(self.inputs(values, 1)))[0]

    def act_input(self, x: object) -> np.ndarray:
        """Actions for a batch given as the policy's one ONNX input, already laid out ([B, *input shape]: a
        vectorised simulation's observation matrix), normalised as the manifest says; values checked already."""
        if len(self.layouts) != 1 or self.states:
            raise InterfaceMismatch(f"{self.who}: act_input takes a policy fed by one ONNX input and no "
                                    "recurrent state", hint="Use act() with a dict of port values.")
        layout = self.layouts[0]
        feeds = {layout.name: layout.normalised(np.asarray(x, dtype=layout.dtype).reshape(-1, *layout.shape))}
        return self.transform(self.run(feeds))

    def raw_batch(self, values: Mapping[str, object]) -> np.ndarray:
        """The ONNX output before the action transform (q-values, or the unscaled action) for a batch."""
        return self.run(self.inputs(values))

    def bind(self, first_values: Mapping[str, np.ndarray]) -> BoundRunner:
        """`act_one` on preallocated buffers (IO binding), set up from a first sample (`manifests/policy_binding.py`)."""
        from agentpkg.manifests.policy_binding import BoundRunner

        return BoundRunner(self, first_values)

    def _fast_inputs(self, observation: object, strict: bool) -> dict[str, np.ndarray] | None:
        """Feeds for one sample given exactly as declared (arrays of the ports' dtype and shape), or None
        to take the checked path, which converts what it can and says what is wrong."""
        if type(observation) is dict:
            if len(observation) != self._port_count:
                return None
            values = observation
        elif type(observation) is np.ndarray and self._port_count == 1:
            values = {self._only_port: observation}
        else:
            return None
        feeds = {}
        for layout, getter, first, shapes, one in self._fast:
            try:
                if getter is None:
                    x = values[first]
                    if x.shape != shapes[0] or type(x) is not np.ndarray:
                        return None
                else:
                    parts = getter(values)
                    if [p.shape for p in parts] != shapes:
                        return None
                    x = np.concatenate(parts)
            except (KeyError, AttributeError, ValueError):  # a missing port, a list, a multi-axis port
                return None
            # builtin dtypes are singletons: `is` is the cheap exact test (float64 or '>f4' take the checked path)
            if x.dtype is not layout.dtype or not (layout.in_range(x) if strict else layout.finite(x)):
                return None
            x = x.reshape(one)
            feeds[layout.name] = x if layout.mean is None else (x - layout.mean) / layout.std
        return feeds or None
