"""The Python API's calls on one sample: `act` against what it replaces, `predict` and `as_gymnasium_policy` against `act`.

Two tables of subjects, one entry per agent:

- `SHIPPED`, the agents in agents/: `act` against a raw onnxruntime `InferenceSession.run` on the
  same prepared input (ports concatenated, float32, batch of one), so all that is left is
  onnxruntime: the runner's input checks, concatenation and action transform are the difference
  (goal <= 1.5x). `strict=True` (the range checked too) and the checked path (float64 lists,
  converted and checked port by port) are shown for reference.
- `SB3`, Stable-Baselines3 models built in this run (untrained: timing needs weights, not good
  ones) and exported with `export_sb3` into a temporary folder: `act` against the model's own
  `predict(obs, deterministic=True)`, the call it replaces (torch and onnxruntime on one thread
  each); then `Agent.predict` (SB3's conventions, client/sb3_compat.py) and `as_gymnasium_policy`
  against `act`, for a Box observation (Pendulum, CartPole), a Discrete one (FrozenLake) and a
  Dict of a Box, a Discrete and a MultiBinary (`Cells`, below). `act` gets the observation as
  declared (the ports' dtypes and shapes: its fast path); SB3's `predict`, ours and the gymnasium
  policy get it as the env gives it (a Discrete observation an int, MultiBinary int8), which is
  what they exist to take. A recurrent entry's calls carry their state from call to call as an
  enjoy loop does. `act` against SB3 is timed in rounds of its own (torch's call leaves the caches
  cold for whatever follows it, and would tax the small calls unevenly), then `act`, `predict` and
  the gymnasium policy in rounds together.

Adding an agent is one entry: a `Case` in `SB3` (an algorithm, its policy, an env id, constructor
keyword arguments, export options) or a name in `SHIPPED`. The calls alternate one by one (`bench.common.in_rounds`: A B C D, then D C B A) and each is timed alone, so all see
the same moment of the machine's load; medians of the per-call times give the ratios, printed
with each side's p25-p75.
"""
from __future__ import annotations

import importlib
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import gymnasium
import numpy as np

from agentpkg.client.agent import Agent, load
from agentpkg.manifests.onnx_policy import sample_inputs
from bench.common import Result, compare, in_rounds

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ["low_reach_ur5e", "high_stacking"]
CALLS = 20000  # rounds for a shipped agent (each round: four calls of about 10 us)
SB3_ROUNDS = 4000  # rounds for an SB3 case (SB3's predict is about 0.1-0.3 ms)


class Cells(gymnasium.Env):
    """A Dict observation of the kinds SB3 takes (Box, Discrete, MultiBinary): the gymnasium policy's converters
    and predict's Discrete batching at work."""

    metadata = {"render_fps": 20, "render_modes": []}

    def __init__(self):
        self.observation_space = gymnasium.spaces.Dict({
            "pos": gymnasium.spaces.Box(-1.0, 1.0, (3,), np.float32), "cell": gymnasium.spaces.Discrete(9),
            "bits": gymnasium.spaces.MultiBinary(4)})
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, True, {}


gymnasium.register("agentpkg_bench/Cells-v0", entry_point=Cells)


@dataclass(frozen=True)
class Case:
    """One SB3 model to build, export and time: `algorithm` is a stable_baselines3 class name, or
    `module:Class` for another library's (sb3_contrib:RecurrentPPO); `env` a registered id (an env of
    the bench's own is registered above)."""

    label: str  # at most 28 characters: the result lines stay aligned
    algorithm: str
    policy: str
    env: str
    kwargs: dict = field(default_factory=dict)  # the algorithm's constructor's (n_steps=..., policy_kwargs=...)
    export: dict = field(default_factory=dict)  # export_sb3's (vecnormalize=..., frame_stack=...)


SB3 = [
    Case("PPO Pendulum-v1", "PPO", "MlpPolicy", "Pendulum-v1"),
    Case("DQN CartPole-v1", "DQN", "MlpPolicy", "CartPole-v1"),
    Case("A2C FrozenLake-v1", "A2C", "MlpPolicy", "FrozenLake-v1"),
    Case("PPO MultiInputPolicy Cells", "PPO", "MultiInputPolicy", "agentpkg_bench/Cells-v0",
         {"n_steps": 64, "batch_size": 64}),
]


def run() -> list[Result]:
    return [*shipped(), *sb3_cases()]


# --- the shipped agents against a raw session --------------------------------------------------------

def _inputs(agent: Agent):
    """(what a caller passes to act, the prepared ONNX feeds for the raw session)."""
    batch = sample_inputs(agent.manifest, 1, np.random.default_rng(0))
    values = {name: value[0] for name, value in batch.items()}
    feeds = agent._runner.inputs(batch)
    given = values if len(values) > 1 else next(iter(values.values()))
    return given, feeds


def shipped() -> list[Result]:
    results = []
    for name in SHIPPED:
        agent = load(ROOT / "agents" / name)
        given, feeds = _inputs(agent)
        session, outputs = agent._runner.session, [agent.manifest.policy.output]
        slow = {k: np.asarray(v, dtype=np.float64).tolist() for k, v in (given.items() if isinstance(given, dict)
                                                                          else [(next(iter(agent.ports)), given)])}
        raw = lambda: session.run(outputs, feeds)  # noqa: E731
        fast = lambda: agent.act(given)  # noqa: E731
        checked = lambda: agent.act(slow)  # noqa: E731
        strict_agent = load(ROOT / "agents" / name, strict=True)
        strict = lambda: strict_agent.act(given)  # noqa: E731
        samples = in_rounds({"raw": raw, "act": fast, "checked": checked, "strict": strict}, CALLS, warmup=500)
        shape = "dict of " + str(len(agent.ports)) + " ports" if isinstance(given, dict) else "one array"
        results.append(compare(f"act {name} ({shape})", samples["act"], samples["raw"], "session.run",
                               scale=1e6, unit="us/call", goal="<= 1.5x"))
        results.append(compare(f"act {name} (strict=True: range checked)", samples["strict"], samples["raw"],
                               "session.run", scale=1e6, unit="us/call"))
        results.append(compare(f"act {name} (float64 lists: checked path)", samples["checked"], samples["raw"],
                               "session.run", scale=1e6, unit="us/call"))
    return results


# --- SB3 models: act against predict, and the other ways in against act ------------------------------

def sb3_cases() -> list[Result]:
    import torch

    from agentpkg.client.gym_policy import as_gymnasium_policy

    torch.set_num_threads(1)  # as onnxruntime runs the agent: one thread each
    results = []
    with tempfile.TemporaryDirectory(prefix="bench_api_") as folder:
        for case in SB3:
            model, agent, env = _built(case, Path(folder))
            obs, _ = env.reset(seed=0)
            declared = _as_declared(agent, obs)
            policy = as_gymnasium_policy(agent, env)
            theirs, ours = _stateful(model.predict), _stateful(agent.predict)
            agent.reset()
            act = lambda: agent.act(declared)  # noqa: E731
            # two sets of rounds: torch's call evicts the caches the small calls would find warm after each other
            replaced = in_rounds({"sb3": lambda: theirs(obs), "act": act}, SB3_ROUNDS, warmup=200)
            samples = in_rounds({"act": act, "predict": lambda: ours(obs), "gym": lambda: policy(obs)}, SB3_ROUNDS,
                                warmup=200)
            results += [
                compare(f"act {case.label}", replaced["act"], replaced["sb3"], "SB3 predict", scale=1e6,
                        unit="us/call"),
                compare(f"predict {case.label}", samples["predict"], samples["act"], "act", scale=1e6,
                        unit="us/call", goal="<= 1.3x"),
                compare(f"as_gymnasium_policy {case.label}", samples["gym"], samples["act"], "act", scale=1e6,
                        unit="us/call", goal="<= 1.3x"),
            ]
            env.close()
    return results


def _built(case: Case, folder: Path):
    """(the SB3 model, the agent exported from it, a fresh env)."""
    from agentpkg.client.export import export_sb3

    module, _, name = case.algorithm.rpartition(":")
    algorithm = getattr(importlib.import_module(module or "stable_baselines3"), name)
    model = algorithm(case.policy, gymnasium.make(case.env), seed=0, device="cpu", **case.kwargs)
    out = folder / f"case{SB3.index(case)}"
    out.mkdir()
    model.save(out / "model.zip")
    export_sb3(out / "model.zip", out / "agent", env_id=case.env, rate_hz=20.0, **case.export)
    return model, load(out / "agent"), gymnasium.make(case.env)


def _stateful(predict: Callable[..., tuple]) -> Callable[[Any], Any]:
    """`predict` called as an enjoy loop calls it: the state it returned passed back (None for a feed-forward one)."""
    state: list[Any] = [None]
    starts = np.zeros(1, dtype=bool)

    def call(obs: Any) -> Any:
        action, state[0] = predict(obs, state=state[0], episode_start=starts, deterministic=True)
        return action
    return call


def _as_declared(agent: Agent, obs: Any) -> Any:
    """The env's observation as `act`'s fast path takes it: each port's dtype and shape."""
    def port_value(name: str, value: Any) -> np.ndarray:
        port = agent.ports[name]
        return np.asarray(value, dtype=port.dtype).reshape(port.shape)

    if isinstance(obs, dict):
        return {name: port_value(name, value) for name, value in obs.items()}
    return port_value(next(iter(agent.ports)), obs)
