"""`export_sb3`: a Stable-Baselines3 model zip (PPO, A2C, SAC, TD3, DDPG, DQN) -> a verified agent folder.

Nothing stored in the zip is run: the policy is rebuilt from the zip's readable text and its
weights (client/export/sb3_zip.py), the VecNormalize statistics read without unpickling
(client/export/vecnormalize.py). Only with `trust_pickles` (`--trust-pickles`) are both loaded
the way SB3 does, which runs the pickled code they hold: for files the exporter made itself. The
deterministic action path is traced:

- PPO / A2C: features -> mlp_extractor.forward_actor -> action_net (the Gaussian mean, or the
  Categorical logits), a gSDE-squashed mean through tanh;
- SAC: features -> latent_pi -> mu -> tanh;  TD3 / DDPG: features -> mu (ends in tanh);
- DQN: features -> q_net (the q-values);

then, for Box actions, rescaled from [-1, 1] to [low, high] (squashed policies) or clipped to the
bounds (PPO / A2C), exactly as `model.predict` does; discrete actions leave the graph as n scores
with `transform = "argmax"`. A VecNormalize's observation statistics are folded in front.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from agentpkg.client.export.base import ExportError, ExportResult
from agentpkg.client.export.folder import (
    DEFAULT_RATE_HZ,
    check_target,
    existing_manifest,
    explicit_keys,
    exported_manifest,
    write_folder,
)
from agentpkg.client.export.parity import MAX_SAMPLES, compare, onnx_feeds, sample_space
from agentpkg.client.export.sb3_zip import LoadedModel, load_rebuilt, load_trusting, read_zip_facts
from agentpkg.client.export.vecnormalize import load_vecnormalize
from agentpkg.client.spaces import ports_for_spaces


def _normalisers(vecnorm, observation_space) -> dict[str | None, Any]:
    from gymnasium import spaces

    from agentpkg.client.export.graph import Normalise

    if vecnorm is None or not vecnorm.norm_obs:
        return {}
    if isinstance(observation_space, spaces.Dict):
        return {key: Normalise(vecnorm.obs_rms[key].mean, vecnorm.obs_rms[key].var, vecnorm.epsilon,
                               vecnorm.clip_obs) for key in (vecnorm.norm_obs_keys or [])}
    return {None: Normalise(vecnorm.obs_rms.mean, vecnorm.obs_rms.var, vecnorm.epsilon, vecnorm.clip_obs)}


def _refuse_unsupported(model, algorithm: str, path: Path) -> None:
    from gymnasium import spaces
    from stable_baselines3.common.torch_layers import CombinedExtractor, FlattenExtractor

    policy = model.policy
    extractors = [getattr(policy, name, None) for name in ("pi_features_extractor", "features_extractor")]
    if algorithm in ("SAC", "TD3", "DDPG"):
        extractors = [policy.actor.features_extractor]
    elif algorithm == "DQN":
        extractors = [policy.q_net.features_extractor]
    for extractor in filter(None, extractors):
        if not isinstance(extractor, (FlattenExtractor, CombinedExtractor)):
            raise ExportError(f"{path}: {type(policy).__name__} uses the features extractor "
                              f"{type(extractor).__name__}; only MlpPolicy (flatten) and MultiInputPolicy (combined) "
                              "extractors are exported", hint="CnnPolicy and custom extractors are not supported yet.")
    if isinstance(model.action_space, spaces.Box) and algorithm in ("PPO", "A2C") and policy.squash_output \
            and not np.all(np.isfinite(model.action_space.low) & np.isfinite(model.action_space.high)):
        raise ExportError(f"{path}: a squashed policy needs finite action bounds, not {model.action_space}")


def build_module(model, algorithm: str, vecnorm, keys: list[str] | None):
    """The deterministic action path of `model` as one torch module taking one tensor per ONNX input."""
    from gymnasium import spaces
    from torch import nn

    from agentpkg.client.export.graph import ActionBounds, Preprocess

    policy = model.policy
    obs_space, act_space = model.observation_space, model.action_space
    normalise = _normalisers(vecnorm, obs_space)
    if keys is None:
        pre = nn.ModuleDict({"obs": Preprocess(obs_space, normalise.get(None))})
    else:
        pre = nn.ModuleDict({k: Preprocess(obs_space.spaces[k], normalise.get(k)) for k in keys})
    if algorithm in ("PPO", "A2C"):
        extractor, squashed = policy.pi_features_extractor, bool(policy.squash_output)

        def head(features):
            mean = policy.action_net(policy.mlp_extractor.forward_actor(features))
            return mean.tanh() if squashed else mean
    elif algorithm == "SAC":
        actor, squashed = policy.actor, True
        extractor = actor.features_extractor

        def head(features):
            return actor.mu(actor.latent_pi(features)).tanh()
    elif algorithm in ("TD3", "DDPG"):
        actor, squashed = policy.actor, True
        extractor = actor.features_extractor

        def head(features):
            return actor.mu(features)
    else:
        q_net, squashed = policy.q_net, False
        extractor = q_net.features_extractor

        def head(features):
            return q_net.q_net(features)
    bounds = ActionBounds(act_space, squashed) if isinstance(act_space, spaces.Box) else None

    class Exported(nn.Module):
        def __init__(self):
            super().__init__()
            # registered so that .eval() reaches every layer the path uses
            self.pre, self.policy, self.bounds = pre, policy, bounds

        def forward(self, *inputs):
            if keys is None:
                obs = self.pre["obs"](inputs[0])
            else:
                obs = {k: self.pre[k](x) for k, x in zip(keys, inputs)}
            out = head(extractor(obs))
            return out if self.bounds is None else self.bounds(out)

    return Exported()


def reference_actions(model: LoadedModel, vecnorm, observations) -> np.ndarray:
    obs = vecnorm.normalize_obs(observations) if vecnorm is not None and vecnorm.norm_obs else observations
    return model.predict(obs)


def training_facts(model: LoadedModel, algorithm: str, system: dict[str, str], parity, vecnorm_path) -> dict:
    import stable_baselines3

    hyper = dict(model.hyperparameters)
    arch = model.policy_kwargs.get("net_arch")
    if arch is not None:
        hyper["net_arch"] = arch if isinstance(arch, (list, dict)) else str(arch)
    activation = model.policy_kwargs.get("activation_fn")
    if activation is not None:
        hyper["activation_fn"] = getattr(activation, "__name__", str(activation))
    hyper["policy"] = type(model.policy).__name__
    hyper["export.parity_samples"] = parity.samples
    hyper["export.parity_max_abs_diff"] = parity.max_abs_diff
    versions = {k: system[name] for k, name in (("python", "Python"), ("torch", "PyTorch"), ("numpy", "Numpy"),
                                                 ("gymnasium", "Gymnasium"), ("stable-baselines3", "Stable-Baselines3"))
                if name in system}
    notes = (f"Exported with agentpkg export from a Stable-Baselines3 {algorithm} model"
             + (f" with VecNormalize statistics ({Path(vecnorm_path).name})" if vecnorm_path else "")
             + f" ({model.how}). {parity.note()}. Wall time unknown (not saved in the model zip).")
    return {
        "algorithm": algorithm, "library": "stable-baselines3",
        "library_version": system.get("Stable-Baselines3", stable_baselines3.__version__),
        "steps": model.num_timesteps, "hardware": _hardware(system),
        **({"seed": model.seed} if model.seed is not None else {}),
        "hyperparameters": hyper, "versions": versions, "notes": notes,
    }


def _hardware(system: dict[str, str]) -> str:
    if "OS" not in system:
        return "unknown"
    gpu = system.get("GPU Enabled")
    return f"unknown (the model zip says: {system['OS'].split(' #')[0]}" + (f", GPU enabled {gpu})" if gpu else ")")


def export_sb3(model_path, out_dir, *, vecnormalize=None, env_id: str | None = None, name: str | None = None,
               parity_samples: int = 1000, seed: int = 0, force: bool = False, rate_hz: float | None = None,
               level: str = "low", trust_pickles: bool = False) -> ExportResult:
    """Exports a Stable-Baselines3 model zip into the agent folder `out_dir` (see the module docstring).

    `trust_pickles` loads the zip and the VecNormalize file the way SB3 does, running the pickled
    code they hold; without it nothing stored in either is run.
    """
    from gymnasium import spaces

    from agentpkg.client.export.graph import example_input, onnx_ops, to_onnx
    from agentpkg.manifests.policy_runner import session_from_bytes

    path, out_dir = Path(model_path), Path(out_dir)
    if not path.is_file():
        raise ExportError(f"{path}: no such model file", hint="Give the .zip that model.save() wrote.")
    if not 1 <= parity_samples <= MAX_SAMPLES:
        raise ExportError(f"parity samples must be 1..{MAX_SAMPLES:,}, not {parity_samples}")
    check_target(out_dir, force, env_id=env_id, level=level)
    algorithm, zip_data, system = read_zip_facts(path)
    env, warnings = _environment(env_id or _manifest_env_id(out_dir), quiet=env_id is None)
    if trust_pickles:
        model = load_trusting(path, algorithm)
    else:
        model = load_rebuilt(path, algorithm, zip_data, env and (env.observation_space, env.action_space),
                             env and env.id)
    warnings += model.warnings
    vecnorm = load_vecnormalize(Path(vecnormalize), model.observation_space,
                                trust_pickles=trust_pickles) if vecnormalize else None
    _refuse_unsupported(model, algorithm, path)
    ports, inputs, transform = ports_for_spaces(model.observation_space, model.action_space)
    keys = [i["name"] for i in inputs] if isinstance(model.observation_space, spaces.Dict) else None
    module = build_module(model, algorithm, vecnorm, keys)
    by_name = {p["name"]: p for p in ports}
    output = "logits" if transform == "argmax" else "action"
    out_shape = [ports[-1]["n"]] if transform == "argmax" else ports[-1]["shape"]
    onnx_bytes = to_onnx(module, [(i["name"], example_input(by_name[i["ports"][0]])) for i in inputs], output,
                         out_shape)

    rng = np.random.default_rng(seed)
    observations = sample_space(model.observation_space, parity_samples, rng)
    got = session_from_bytes(onnx_bytes).run([output], onnx_feeds(observations, model.observation_space, inputs,
                                                                 ports))[0]
    parity = compare(got, reference_actions(model, vecnorm, observations), transform == "argmax", str(path))

    fps = env.render_fps if env is not None and env_id else None
    warnings += _space_differences(env, model) if env_id else []
    description = f"{algorithm} agent" + (f" for {env_id}" if env_id else "") + ", exported from Stable-Baselines3."
    data, comments = exported_manifest(out_dir, name=name, level=level, description=description, env_id=env_id,
                                       rate_hz=rate_hz or fps or DEFAULT_RATE_HZ, ports=ports, inputs=inputs,
                                       output=output, transform=transform)
    data["training"] = training_facts(model, algorithm, system, parity, vecnormalize)
    comments[("training", "notes")] = "measured by agentpkg export"
    header = [f"agent.toml for {data['name']}, written by `agentpkg export` from {path.name}"
              + (f" and {Path(vecnormalize).name}" if vecnormalize else "") + ".",
              "[policy], [[ports]] and [training] come from the model; units and frames are yours to choose."]
    card = {
        "What it does": f"A {algorithm} policy" + (f" for `{env_id}`" if env_id else "") + ", exported from a "
                        "Stable-Baselines3 model with `agentpkg export`.",
        "Training": _card_training(algorithm, model, parity, path, vecnormalize, transform),
        "Evaluation": "Not evaluated yet" + (f": `agentpkg eval {out_dir.name} --env {env_id} --episodes 20 --write` "
                                             "records the result as an `[[evaluation]]` entry in agent.toml." if env_id else "."),
    }
    written = write_folder(out_dir, data, onnx_bytes=onnx_bytes, header=header, comments=comments,
                           card_sections=card, force=force, explicit=explicit_keys(name, env_id, rate_hz))
    return ExportResult(folder=out_dir, manifest_path=written.manifest_path, policy_path=written.policy_path,
                        card_path=written.card_path, name=written.manifest.name, version=written.manifest.version,
                        algorithm=algorithm, parity_samples=parity.samples, max_abs_diff=parity.max_abs_diff,
                        near_ties=parity.near_ties, onnx_ops=onnx_ops(onnx_bytes), warnings=warnings)


def _manifest_env_id(folder: Path) -> str | None:
    """The [environment] id of the agent.toml an export into an `agentpkg init` folder keeps."""
    old = existing_manifest(folder) or {}
    environment = old.get("environment")
    env_id = environment.get("id") if isinstance(environment, dict) else None
    return env_id if isinstance(env_id, str) and env_id else None


def _environment(env_id: str | None, *, quiet: bool = False):
    """(the env's facts, warnings) where it can be made here; its spaces give exact bounds, its render_fps the rate."""
    if not env_id:
        return None, []
    from agentpkg.client.spaces import env_facts
    from agentpkg.manifests.errors import AgentpkgError

    try:
        return env_facts(env_id), []
    except AgentpkgError as error:
        # the env need not be installed where the export runs: the rate is then a placeholder
        return None, [] if quiet else [f"could not make {env_id} to read its rate and check its spaces "
                                       f"({error.message}); the rate is a placeholder (--rate sets it)"]


def _space_differences(env, model: LoadedModel) -> list[str]:
    """Warnings where the named environment's spaces differ from the model's (the manifest follows the model)."""
    if env is None:
        return []

    def one_line(space) -> str:
        return " ".join(str(space).split())

    return [f"{env.id}'s {what} space {one_line(theirs)} differs from the model's {one_line(ours)}: was it "
            "trained on a wrapped environment? The manifest follows the model."
            for what, theirs, ours in (("observation", env.observation_space, model.observation_space),
                                       ("action", env.action_space, model.action_space)) if theirs != ours]


def _card_training(algorithm: str, model, parity, path: Path, vecnormalize, transform: str) -> str:
    how = ("The graph outputs the n action scores; `transform = \"argmax\"` picks the action." if transform == "argmax"
           else "The graph outputs the action in environment units (squashing, rescaling or clipping to the "
                "bounds folded in): `transform = \"identity\"`.")
    return (f"{algorithm} (Stable-Baselines3), {int(model.num_timesteps):,} environment steps; exported from "
            f"`{path.name}`" + (f" with the VecNormalize statistics in `{Path(vecnormalize).name}` folded into the "
                                "graph" if vecnormalize else "")
            + f". {how}\n\n"
            f"Parity: on {parity.samples} observations sampled from the observation space (seed fixed), the ONNX "
            f"policy's actions differ from `model.predict(obs, deterministic=True)` by at most {parity.max_abs_diff:.3g}.")
