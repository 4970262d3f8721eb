"""The runtime's one-sample path of a policy runner: its inputs, outputs and states in preallocated buffers.

`PolicyRunner.bind(first_values)` builds a `BoundRunner`: every ONNX input is one buffer that the
ports' values are written into and onnxruntime reads in place (IO binding), and the output lands in
a preallocated buffer too. A reach policy runs at 40 Hz between physics steps, where every small
allocation and copy shows: this paid in the whole-stack benchmark (bench/bench_runtime.py). The
numbers are `PolicyRunner.act_one`'s, checked call by call by tests/test_policy_runner.py and
tests/test_runtime_speed.py.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from agentpkg.manifests.policy_runner import PolicyRunner, StateSlot

# onnxruntime's type strings -> numpy, for the buffers the bound path allocates
_ORT_DTYPES = {"tensor(float)": np.float32, "tensor(double)": np.float64, "tensor(int64)": np.int64,
               "tensor(int32)": np.int32, "tensor(uint8)": np.uint8, "tensor(uint16)": np.uint16,
               "tensor(bool)": np.bool_}


class BoundRunner:
    """`PolicyRunner.act_one` on preallocated buffers (onnxruntime IO binding), for the runtime's loop.

    Each ONNX input is one buffer [1, *shape]; each of its ports writes into its slice, then the
    manifest's normalisation runs in place ((x - mean) / std, as `InputLayout.feed` computes it).
    Recurrent states live in buffers too: the graph writes the next state into an output buffer,
    copied into the input buffer after the call; `reset()` writes the initial values back. The
    outputs' shapes and dtypes are taken from a first ordinary run, so a graph whose output differs
    from what the manifest says fails the way it always did, never by writing past a buffer.
    """

    def __init__(self, runner: PolicyRunner, first_values: Mapping[str, np.ndarray]):
        self.runner = runner
        session = runner.session
        self.binding = session.io_binding()
        self.writes: list[tuple[tuple[str, ...], np.ndarray]] = []  # (ports, their input's flat buffer)
        self.normalise: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []  # raw, x, mean, std
        for layout in runner.layouts:
            x = np.zeros((1, *layout.shape), dtype=layout.dtype)
            mean, std = layout.mean, layout.std
            raw = x if mean is None or std is None else np.zeros_like(x)
            self.writes.append((tuple(p.name for p in layout.ports), raw.reshape(-1)))
            if mean is not None and std is not None:
                self.normalise.append((raw, x, mean.reshape(layout.shape), std.reshape(layout.shape)))
            self.binding.bind_cpu_input(layout.name, x)
        probe = runner.inputs({k: np.asarray(v)[None] for k, v in first_values.items()}, 1)
        probe.update({slot.input: slot.initial for slot in runner.states})
        first = session.run(runner.outputs, probe)
        kinds = {o.name: o.type for o in session.get_outputs()}
        buffers = [np.zeros(f.shape, dtype=_ORT_DTYPES.get(kinds.get(name, ""), f.dtype))
                   for name, f in zip(runner.outputs, first)]
        for name, buffer in zip(runner.outputs, buffers):
            self.binding.bind_output(name, "cpu", 0, buffer.dtype, list(buffer.shape), buffer.ctypes.data)
        self.out = buffers[0]
        self.states: list[tuple[StateSlot, np.ndarray, np.ndarray]] = []  # (slot, input buffer, output buffer)
        for slot, next_state in zip(runner.states, buffers[1:]):
            state = slot.initial.copy()
            self.binding.bind_cpu_input(slot.input, state)
            self.states.append((slot, state, next_state.reshape(state.shape)))

    def act(self, values: Mapping[str, np.ndarray]) -> np.ndarray:
        for ports, flat in self.writes:
            # one C call lays every port end to end in the buffer, cast as np.asarray(dtype) casts
            np.concatenate([values[name] for name in ports], axis=None, out=flat, casting="unsafe")
        for raw, x, mean, std in self.normalise:
            np.subtract(raw, mean, out=x)
            np.divide(x, std, out=x)
        self.runner.session.run_with_iobinding(self.binding)
        for _slot, state, next_state in self.states:
            np.copyto(state, next_state)
        return self.runner.transform(self.out)[0]

    def reset(self) -> None:
        for slot, state, _next in self.states:
            if slot.port.resets_each_episode:
                np.copyto(state, slot.initial)
