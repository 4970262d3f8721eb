"""High level: grid-world step rate, greedy decision latency (onnxruntime vs SB3), training time."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from bench.common import Result, median, time_calls
from runtime.worlds import grid

AGENT = Path(__file__).resolve().parents[1] / "agents" / "high_stacking"
STEPS = 20_000


def _steps_per_s(step, reset) -> float:
    rng = np.random.default_rng(0)
    actions = rng.integers(grid.N_ACTIONS, size=STEPS)
    reset()
    start = time.perf_counter()
    for a in actions:
        if step(int(a)):
            reset()
    return STEPS / (time.perf_counter() - start)


def _env_rate() -> Result:
    env = grid.GridStackEnv()
    env_rate = _steps_per_s(lambda a: any(env.step(a)[2:4]), lambda: env.reset(seed=0))
    holder = {}
    start_state = grid.state_from_options(grid.standard_starts()[0])

    def bare_reset():
        holder["s"], holder["n"] = start_state, 0

    def bare_step(a):
        # The bare loop: the pure rules only, with the env's 50-step limit, no observation.
        holder["s"], _, done, _ = grid.transition(holder["s"], a)
        holder["n"] += 1
        return done or holder["n"] >= grid.MAX_STEPS

    bare_rate = _steps_per_s(bare_step, bare_reset)
    return Result("grid env steps/s (gym env vs bare transition)", env_rate, "steps/s", bare_rate,
                  "bare transition", env_rate / bare_rate, note="observation building is the wrapper's cost")


def _latency() -> list[Result]:
    import torch

    torch.set_num_threads(1)
    from stable_baselines3 import DQN

    from agents.high_stacking.evaluate import onnx_q_function
    from agents.high_stacking.network import EECentredExtractor
    from manifests.manifest import load_manifest

    manifest = load_manifest(AGENT)
    hyper = manifest.training.hyperparameters
    obs = grid.observation_of(grid.state_from_options(grid.standard_starts()[0]))
    q_fn = onnx_q_function(str(AGENT / manifest.policy.file))
    batch = obs[None]
    onnx_s = median(time_calls(lambda: int(np.argmax(q_fn(batch)[0])), repeat=2000, warmup=50))
    # The same architecture in SB3 (weights do not change the latency of predict).
    model = DQN("MlpPolicy", grid.GridStackEnv(), device="cpu", learning_starts=10**9,
                policy_kwargs={"net_arch": list(hyper["net_arch"]), "features_extractor_class": EECentredExtractor})
    sb3_s = median(time_calls(lambda: model.predict(obs, deterministic=True), repeat=2000, warmup=50))
    # A runtime node owns its input buffer, so IO binding (no per-call input copy) is the fair figure
    # for a node; the plain session.run line is what a one-off caller gets.
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    session = ort.InferenceSession(str(AGENT / manifest.policy.file), options, providers=["CPUExecutionProvider"])
    binding = session.io_binding()
    binding.bind_cpu_input("obs", batch)
    binding.bind_output("q")

    def bound() -> int:
        session.run_with_iobinding(binding)
        return int(np.argmax(binding.copy_outputs_to_cpu()[0][0]))

    bound_s = median(time_calls(bound, repeat=2000, warmup=50))
    note = "single sample, one thread, argmax included"
    return [
        Result("greedy decision latency onnxruntime run", onnx_s * 1e6, "us", sb3_s * 1e6, "SB3 predict",
               onnx_s / sb3_s, goal="<= 0.1x", note=note),
        Result("greedy decision latency onnxruntime IO binding", bound_s * 1e6, "us", sb3_s * 1e6, "SB3 predict",
               bound_s / sb3_s, goal="<= 0.1x", note=note),
    ]


def _training_time() -> Result:
    from manifests.manifest import load_manifest

    training = load_manifest(AGENT).training
    return Result("high_stacking training wall time (manifest)", training.wall_time_s, "s", 300.0,
                  "5-min goal", training.wall_time_s / 300.0, goal="<= 1x",
                  note=f"read from agent.toml, not re-run: config {training.config}, {training.steps} DQN steps, "
                       f"{training.hardware}")


def run() -> list[Result]:
    return [_env_rate(), *_latency(), _training_time()]
