"""`Agent.act` of exported image, frame-stack and recurrent agents vs. the SB3 `predict` it replaces, one sample a call.

Each case trains a tiny model (a few hundred steps: the cost of a call does not depend on how
well it learned), exports it with `export_sb3`, loads the folder and times, call by call in
alternating rounds (`bench.common.in_rounds`), `model.predict(obs, deterministic=True)` on the
model's own observation (SB3 transposes and stacks in its VecEnv wrappers, which the baseline
leaves out: it is handed the stacked, channels-first observation) against `agent.act(raw)` on the
environment's own single observation, which stacks, transposes and carries state in the graph.
Recurrent: `predict(obs, state, episode_start)` with the state passed back, against `act` with the
state carried by the agent. Ratio = act / predict (below 1: faster).
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from bench.common import Result, compare, in_rounds

CALLS = 2000


def _cases(folder: Path):
    import gymnasium
    import torch
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack

    import tests.byo_envs  # noqa: F401  (registers Pixels-v0, PixelsMono-v0)

    torch.set_num_threads(1)
    specs = [("image (CnnPolicy, 36x36 RGB)", PPO, "CnnPolicy", "Pixels-v0", None, {}),
             ("image frame stack (CnnPolicy, 3 x 36x36 mono)", PPO, "CnnPolicy", "PixelsMono-v0", 3, {}),
             ("recurrent (RecurrentPPO, LSTM 64)", RecurrentPPO, "MlpLstmPolicy", "CartPole-v1", None,
              {"policy_kwargs": {"lstm_hidden_size": 64}})]
    for label, cls, policy, env_id, frames, kwargs in specs:
        venv = DummyVecEnv([lambda env_id=env_id: gymnasium.make(env_id)])
        venv = VecFrameStack(venv, frames) if frames else venv
        model = cls(policy, venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu", **kwargs)
        model.learn(64)
        yield label, model, venv, env_id, folder / f"{len(label)}.zip"


def run() -> list[Result]:
    from agentpkg.client.agent import load
    from agentpkg.client.export import export_sb3

    results = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for label, model, venv, env_id, path in _cases(folder):
            model.save(path)
            export_sb3(path, folder / path.stem, env_id=f"tests.byo_envs:{env_id}" if "Pixels" in env_id else env_id,
                       rate_hz=20, parity_samples=200)
            agent = load(folder / path.stem)
            stacked = venv.reset()
            inner = venv.venv if hasattr(venv, "venv") else venv
            raw = inner.buf_obs[None][0].copy()
            state, start = None, np.zeros(1, dtype=bool)
            recurrent = hasattr(model.policy, "lstm_actor")

            def predict(stacked=stacked, model=model, recurrent=recurrent):
                nonlocal state
                if recurrent:
                    _, state = model.predict(stacked, state=state, episode_start=start, deterministic=True)
                else:
                    model.predict(stacked, deterministic=True)

            samples = in_rounds({"predict": predict, "act": lambda agent=agent, raw=raw: agent.act(raw)}, CALLS,
                                warmup=50)
            results.append(compare(f"act {label}", samples["act"], samples["predict"], "SB3 predict", scale=1e6,
                                   unit="us/call"))
    return results
