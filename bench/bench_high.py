"""High level: grid-world step cost (gym env vs bare rules), greedy decision latency (onnxruntime vs SB3).

Subject and baseline are measured the same way, interleaved (the order reversed every other
round), and printed with their medians and p25-p75. The agent's training time is printed as what
the training run recorded in agent.toml: it is not re-measured here, so it has no baseline and
no ratio (`docs/` and the card cite it from the manifest).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from agentpkg.runtime.tasks.stacking import grid
from bench.common import Result, compare, in_rounds, interleaved

AGENT = Path(__file__).resolve().parents[1] / "agents" / "high_stacking"
CHUNK = 2_000  # steps per timed sample
ROUNDS = 10


def _chunk(step, reset, actions):
    def run() -> None:
        reset()
        for a in actions:
            if step(int(a)):
                reset()
    return run


def _env_rate() -> Result:
    actions = np.random.default_rng(0).integers(grid.N_ACTIONS, size=CHUNK)
    env = grid.GridStackEnv()
    holder = {}
    start_state = grid.state_from_options(grid.standard_starts()[0])

    def bare_reset():
        holder["s"], holder["n"] = start_state, 0

    def bare_step(a):
        # The bare loop: the pure rules only, with the env's 50-step limit, no observation.
        holder["s"], _, done, _ = grid.transition(holder["s"], a)
        holder["n"] += 1
        return done or holder["n"] >= grid.MAX_STEPS

    env_s, bare_s = interleaved(_chunk(lambda a: any(env.step(a)[2:4]), lambda: env.reset(seed=0), actions),
                                _chunk(bare_step, bare_reset, actions), ROUNDS, warmup=1)
    return compare("grid env step (gym env vs bare transition)", env_s, bare_s, "bare transition",
                   scale=1e6 / CHUNK, unit="us/step", note="observation building is the wrapper's cost")


def _latency() -> list[Result]:
    import torch

    torch.set_num_threads(1)
    from stable_baselines3 import DQN

    from agentpkg.agents.grid_package import onnx_q_function
    from agentpkg.agents.high_stacking.network import EECentredExtractor
    from agentpkg.manifests.manifest import load_manifest

    manifest = load_manifest(AGENT)
    hyper = manifest.training.hyperparameters
    obs = grid.observation_of(grid.state_from_options(grid.standard_starts()[0]))
    q_fn = onnx_q_function(str(AGENT / manifest.policy.file))
    batch = obs[None]
    # The same architecture in SB3 (weights do not change the latency of predict).
    model = DQN("MlpPolicy", grid.GridStackEnv(), device="cpu", learning_starts=10**9,
                policy_kwargs={"net_arch": list(hyper["net_arch"]), "features_extractor_class": EECentredExtractor})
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

    samples = in_rounds({"onnx": lambda: int(np.argmax(q_fn(batch)[0])), "bound": bound,
                         "sb3": lambda: model.predict(obs, deterministic=True)}, 2000, warmup=50)
    note = "single sample, one thread, argmax included"
    return [
        compare("greedy decision latency onnxruntime run", samples["onnx"], samples["sb3"], "SB3 predict",
                scale=1e6, unit="us", goal="<= 0.1x", note=note),
        compare("greedy decision latency onnxruntime IO binding", samples["bound"], samples["sb3"], "SB3 predict",
                scale=1e6, unit="us", goal="<= 0.1x", note=note),
    ]


def _print_training_facts() -> None:
    from agentpkg.manifests.manifest import load_manifest

    training = load_manifest(AGENT).training
    print(f"# high_stacking training, as recorded in agent.toml (not measured here, no baseline): "
          f"{training.wall_time_s:.0f} s wall, {training.steps} DQN steps, config {training.config}, "
          f"{training.hardware}", flush=True)


def run() -> list[Result]:
    _print_training_facts()
    return [_env_rate(), *_latency()]
