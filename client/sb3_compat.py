"""`Agent.predict`: Stable-Baselines3's `predict(obs, state, episode_start, deterministic) -> (action, state)`.

A packaged agent stands in wherever an SB3 model's `predict` is called: SB3's own `evaluate_policy`
on a VecEnv, RL-Zoo-style enjoy loops, code written for huggingface_sb3 models. What differs from
`Agent.act` is only SB3's conventions, taken here and nowhere else:

- **Observations**: one, or a batch with a leading env axis, as `act` takes them, except that a
  `Discrete` observation (an `index` port) is SB3's: an int or a 0-d array is one, an array `[n]`
  is a batch of n (where `act` reads `[1]` as one sample).
- **Actions**: shaped as SB3's `predict` returns them for the env's action space: a `Discrete`
  action is a 0-d int64 array for one observation and `[n_envs]` for a batch (the runner's `[1]` /
  `[B, 1]` squeezed); a `Box` action is `[*shape]` or `[n_envs, *shape]`, as the runner gives it.
- **Recurrent state**, passed in and out explicitly as SB3 does: `state` is None (the declared
  initial value for every env) or what the last call returned, a tuple with one array per
  `[[policy.state]]`, each `[n_envs, *state shape]`; rows whose `episode_start` flag is set go back
  to their initial value first (a state declared `reset = "never"` keeps it). The given state is
  fed to the graph's state inputs and the graph's next state returned, so `predict` is stateless:
  it neither reads nor moves the state `act` carries, and one call serves n envs at once. A
  feed-forward agent returns None.
- **deterministic**: a package holds the deterministic action path only (the mean, the argmax);
  `deterministic=False` warns once and gives the same actions.

The policy runner (`manifests/policy_runner.py`) does the work: `act` for a feed-forward agent, its
`check` / `inputs` / `transform` around one onnxruntime call for a recurrent one, so inputs are
converted, checked and refused exactly as for `act`. Before that, each port's value is prepared as
SB3 envs give it (a Discrete index to int64 `[1]` / `[n, 1]`; MultiBinary and MultiDiscrete whole
numbers cast to the float port, as the checked path would cast them), which puts the observations of
a DummyVecEnv on the runner's fast path (`bench/bench_api.py` measures `predict` against `act`).
"""
from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from agentpkg.manifests.errors import InterfaceMismatch
from agentpkg.manifests.policy_runner import PolicyRunner, StateSlot
from agentpkg.manifests.port_check import refuse

State = tuple[np.ndarray, ...]


class Predictor:
    """SB3's `predict` over an agent's policy runner; built once per agent, on its first `predict`."""

    def __init__(self, runner: PolicyRunner, strict: bool):
        self.runner, self.strict, self.who = runner, strict, runner.who
        plan = runner.plan
        # per input port, how an SB3 observation becomes what the runner's fast path takes (None: as it is):
        # a Discrete one (an index port) in SB3's batch convention, whole numbers for a float port cast to it
        self.prepare: dict[str, Any] = {p.name: _index_value if p.n is not None else
                                        _float_value(np.dtype(p.dtype)) if np.dtype(p.dtype).kind == "f" else None
                                        for p in plan.input_ports}
        self.only_port = plan.input_ports[0].name if len(plan.input_ports) == 1 else None
        self.discrete_action = plan.action_port.n is not None
        self.action_ndim = len(plan.action_port.shape)
        self.states: list[StateSlot] = runner.states
        self.warned = False

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, State | None]:
        if not deterministic and not self.warned:
            self.warned = True
            warnings.warn(f"{self.who}: predict(deterministic=False) gives the deterministic action: a package holds "
                          "the policy's deterministic action path only (the mean, or the argmax)", stacklevel=3)
        observation = self._prepared(observation)
        if not self.states:
            try:
                action = self.runner.act(observation, strict=self.strict)
            except InterfaceMismatch as error:
                raise _told_as_predict(error, self.who) from None
            return self._sb3_action(action, batched=action.ndim > self.action_ndim), None
        return self._recurrent(observation, state, episode_start)

    # SB3's conventions ------------------------------------------------------------------------------
    def _prepared(self, observation: Any) -> Any:
        """The observation with each port's value prepared (`self.prepare`); anything else left for the runner."""
        if type(observation) is dict or isinstance(observation, Mapping):
            prepare = self.prepare
            return {key: prepare[key](value) if prepare.get(key) is not None else value
                    for key, value in observation.items()}
        convert = self.prepare[self.only_port] if self.only_port is not None else None
        return observation if convert is None else convert(observation)

    def _sb3_action(self, action: np.ndarray, *, batched: bool) -> np.ndarray:
        if not self.discrete_action:
            return action
        return action.reshape(-1) if batched else action.reshape(())

    # Recurrent policies: the given state in, the next state out ------------------------------------
    def _recurrent(self, observation: Any, state: Any, episode_start: Any) -> tuple[np.ndarray, State]:
        runner = self.runner
        values, batch, problems = runner.check(observation, strict=self.strict)
        if problems:
            raise _told_as_predict(refuse(self.who, problems, runner.ports), self.who)
        rows = 1 if batch is None else batch
        feeds = runner.inputs(values, rows)
        given = self._state_in(state, rows)
        self._reset_rows(given, episode_start, rows)
        feeds.update({slot.input: value for slot, value in zip(self.states, given)})
        out = runner.session.run(runner.outputs, feeds)
        following = tuple(np.asarray(value).reshape(rows, *slot.port.shape)
                          for slot, value in zip(self.states, out[1:]))
        action = runner.transform(out[0])
        return self._sb3_action(action if batch is not None else action[0], batched=batch is not None), following

    def _state_in(self, state: Any, rows: int) -> list[np.ndarray]:
        """The state to feed, one array per slot [rows, *shape], copied (the caller's arrays are never changed)."""
        if state is None:
            return [slot.start(rows) for slot in self.states]
        parts = [state] if isinstance(state, np.ndarray) and len(self.states) == 1 else state
        if not isinstance(parts, (tuple, list)) or len(parts) != len(self.states):
            raise InterfaceMismatch(
                f"{self.who}: predict() got a state of type {type(state).__name__}"
                + (f" with {len(parts)} parts" if isinstance(parts, (tuple, list)) else "")
                + f"; this agent carries {len(self.states)} ({self._slots()})",
                hint="Pass None at the start, then the state the previous predict() returned.")
        given = []
        for slot, part in zip(self.states, parts):
            try:
                array = np.array(part, dtype=slot.port.dtype)
            except (TypeError, ValueError):
                array = np.zeros(0)
            expected = (rows, *slot.port.shape)
            if array.shape != expected:
                raise InterfaceMismatch(
                    f"{self.who}: predict() got state '{slot.port.name}' of shape {list(array.shape)}, and this call "
                    f"needs {list(expected)}: one row per env of the observation ({rows})",
                    hint="Pass the state the previous predict() returned for the same envs, or None to start "
                         "every env from its initial state.")
            if not np.all(np.isfinite(array)):
                raise InterfaceMismatch(f"{self.who}: predict() got state '{slot.port.name}' with values that are "
                                        "not finite", hint="Pass the state predict() returned, or None to start over.")
            given.append(array)
        return given

    def _reset_rows(self, given: list[np.ndarray], episode_start: Any, rows: int) -> None:
        """Rows whose episode starts now back to the initial state (SB3's `episode_start`, e.g. the last dones)."""
        if episode_start is None:
            return
        starts = np.asarray(episode_start).reshape(-1)
        if starts.size != rows or starts.dtype.kind not in "biuf":
            raise InterfaceMismatch(
                f"{self.who}: predict() got episode_start of shape {list(np.shape(episode_start))}; this call has "
                f"{rows} env{'s' if rows != 1 else ''}", hint=f"Pass one flag per env ([{rows}]), True where its "
                                                              "episode starts with this observation.")
        mask = starts.astype(bool)
        if not mask.any():
            return
        for slot, array in zip(self.states, given):
            if slot.port.resets_each_episode:
                array[mask] = slot.initial[0]

    def _slots(self) -> str:
        return ", ".join(f"{s.port.name} {list(s.port.shape)}" for s in self.states)


def _told_as_predict(error: InterfaceMismatch, who: str) -> InterfaceMismatch:
    """The runner's refusal, naming predict() where it names act()."""
    lead = f"{who}: act() got"
    if error.message.startswith(lead):
        error.message = f"{who}: predict() got" + error.message[len(lead):]
        error.args = (error.message,)
    return error


def _index_value(value: Any) -> Any:
    """A Discrete observation as SB3 takes it -> the index port's int64 `[1]` (one) or `[n, 1]` (n envs): an int
    or a 0-d array is one, `[n]` is n envs. Anything else (not numbers, more axes, an int past int64) is left as
    it is for the runner to judge; fractions are only reshaped, for the runner to refuse them."""
    if type(value) is int:
        return np.array([value], dtype=np.int64) if -2**63 <= value < 2**63 else value
    try:
        array = value if type(value) is np.ndarray else np.asarray(value)
    except (TypeError, ValueError):  # a ragged list: the runner says what is wrong
        return value
    if array.ndim > 1:
        return value
    if array.dtype.kind == "f":  # SB3's batch axis only: the runner refuses fractions, naming the value given
        return array.reshape(-1, 1) if array.ndim == 1 else value
    if array.dtype.kind not in "biu" or not np.can_cast(array.dtype, np.int64, "safe"):
        return value
    array = array.astype(np.int64, copy=False)
    return array.reshape(1) if array.ndim == 0 else array.reshape(-1, 1)


def _float_value(dtype: np.dtype) -> Any:
    """Whole numbers (MultiBinary int8, MultiDiscrete int64) for a float port, cast as the checked path casts
    them; floats and anything else left as they are (a float64 past float32's range is the runner's to refuse)."""
    def cast(value: Any) -> Any:
        if type(value) is np.ndarray and value.dtype.kind in "biu":
            return value.astype(dtype)
        return value
    return cast
