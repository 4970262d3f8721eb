"""Reading a Stable-Baselines3 model zip without running anything stored in it.

An SB3 zip holds `data` (JSON: hyperparameters, and cloudpickles of the spaces, schedules and
policy class, each next to its readable fields), `policy.pth` (the policy's state dict, written
with torch.save), `pytorch_variables.pth`, `_stable_baselines3_version` and `system_info.txt`.
SB3's own `load` unpickles every `:serialized:` entry of `data`, which runs whatever code a
crafted entry names. `load_rebuilt` decodes none of them:

- the algorithm comes from `policy_class`'s readable `__module__` and a few hyperparameters
  (client/export/sb3_algorithms.py); the policy class is that algorithm's own, its features
  extractor SB3's flatten, NatureCNN or combined one, as the zip's text or the weights' names say
  (a class of the user's own needs `--trust-pickles`);
- `policy_kwargs` from its readable values: plain JSON, and class names from an allowlist (torch's
  activations, SB3's extractors); net_arch from the weights' shapes where its text cannot be read;
- the spaces from their readable fields (client/export/space_text.py), exact bounds from the
  environment where the zip prints them rounded;
- the weights from `policy.pth` with `torch.load(weights_only=True)`, which refuses anything but
  tensors and plain containers, given to the rebuilt policy with a strict `load_state_dict`.

`load_trusting` is SB3's own `load`, run only with `--trust-pickles`.
"""
from __future__ import annotations

import inspect
import io
import json
import re
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agentpkg.client.export.base import ExportError, require
from agentpkg.client.export.sb3_algorithms import NAMES, Algorithm, identify, policy_class_name
from agentpkg.client.export.space_text import UnreadableSpace, space_from_fields

TRUST_FLAG = "--trust-pickles"
MAX_DATA_BYTES = 64 * 1024 * 1024  # the zip's JSON `data` member: hyperparameters, spaces, no weights
MAX_WEIGHTS_BYTES = 4 * 1024 ** 3
# hyperparameters worth a reader's time, when they are plain values
HYPERPARAMETERS = ("learning_rate", "gamma", "n_steps", "batch_size", "n_epochs", "gae_lambda", "clip_range",
                   "ent_coef", "vf_coef", "max_grad_norm", "buffer_size", "learning_starts", "tau",
                   "train_freq", "gradient_steps", "policy_delay", "target_policy_noise", "target_noise_clip",
                   "target_update_interval", "exploration_fraction", "exploration_final_eps", "use_sde", "n_envs")
_EXTRACTORS = ("FlattenExtractor", "CombinedExtractor", "NatureCNN")
_TRAINING_ONLY = ("optimizer_class", "optimizer_kwargs")  # the optimizer never acts
_CLASS = re.compile(r"<class '((?:\w+\.)*\w+)\.(\w+)'>")


@dataclass
class LoadedModel:
    """What an export needs of a model, however it was loaded."""

    policy: Any
    observation_space: Any
    action_space: Any
    num_timesteps: int
    seed: int | None
    policy_kwargs: dict
    hyperparameters: dict
    how: str  # for the manifest's notes
    warnings: list[str] = field(default_factory=list)

    def predict(self, observations):
        actions, _ = self.policy.predict(observations, deterministic=True)
        return np.asarray(actions)


def _refuse_pickle(path: Path, what: str) -> ExportError:
    return ExportError(f"{path}: {what}; export reads SB3 zips without unpickling them, and this needs it",
                       hint=f"Give --env ENV_ID (the environment the model acts in) where the spaces are the "
                            f"problem. For a zip you made yourself, {TRUST_FLAG} loads it with Stable-Baselines3, "
                            "which runs the pickled code stored in it.")


def read_zip_facts(path: Path) -> tuple[Algorithm, dict, dict[str, str]]:
    """(algorithm, the JSON `data`, system_info) from a model zip, without unpickling anything."""
    try:
        with zipfile.ZipFile(path) as archive:
            info = archive.getinfo("data")
            if info.file_size > MAX_DATA_BYTES:
                raise ExportError(f"{path}: its 'data' member is {info.file_size:,} bytes, over {MAX_DATA_BYTES:,}")
            data = json.loads(archive.read("data"))
            system = {}
            if "system_info.txt" in archive.namelist():
                for line in archive.read("system_info.txt").decode("utf-8", "replace").splitlines()[:50]:
                    key, sep, value = line.lstrip("- ").partition(":")
                    if sep:
                        system[key.strip()] = value.strip()
    except (zipfile.BadZipFile, zlib.error, EOFError, KeyError, json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ExportError(f"{path}: not a Stable-Baselines3 model zip ({type(error).__name__}: {error})",
                          hint="Give the .zip that model.save() wrote.") from None
    return _algorithm(path, data), data, system


def _algorithm(path: Path, data: object) -> Algorithm:
    algorithm = identify(data) if isinstance(data, dict) else None
    if algorithm is None:
        policy_class = data.get("policy_class") if isinstance(data, dict) else None
        module = str(policy_class.get("__module__", "")) if isinstance(policy_class, dict) else ""
        origin = module.split(".")[0] or "an unknown library"
        raise ExportError(f"{path}: the policy comes from {origin} ({module or 'no policy class'}); the "
                          f"Stable-Baselines3 and sb3-contrib algorithms exported from a zip are {', '.join(NAMES)}",
                          hint="Any other policy exports as a torch module or TorchScript file whose forward takes "
                               "the observations and returns the action: `agentpkg export policy.pt DIR --torchscript "
                               "--input obs:SHAPE --action SPACE` (docs/tutorial-publish-your-agent.md, "
                               "\"Any other policy\").")
    return algorithm


# --- weights ------------------------------------------------------------------------------------

def load_weights(path: Path) -> dict:
    """`policy.pth` through torch's weights-only loader: tensors in a dict, or a refusal."""
    torch = require("torch")
    try:
        with zipfile.ZipFile(path) as archive:
            info = archive.getinfo("policy.pth")
            if info.file_size > MAX_WEIGHTS_BYTES:
                raise ExportError(f"{path}: its policy.pth is {info.file_size:,} bytes, over {MAX_WEIGHTS_BYTES:,}")
            raw = archive.read(info)
    except KeyError:
        raise ExportError(f"{path}: it has no policy.pth (the policy's weights)",
                          hint="Give the .zip that model.save() wrote.") from None
    except (zipfile.BadZipFile, zlib.error, EOFError) as error:
        raise ExportError(f"{path}: its policy.pth cannot be read ({type(error).__name__}: {error})",
                          hint="The zip may be truncated or damaged; save the model again.") from None
    try:
        state = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as error:  # torch's UnpicklingError, or whatever a malformed file raises
        lines = [line.strip() for line in str(error).splitlines() if line.strip()]
        reason = next((line for line in lines if "GLOBAL" in line or "Unsupported" in line), lines[0] if lines else "")
        raise ExportError(f"{path}: its policy.pth is not plain weights: torch's weights-only loader refused it "
                          f"({type(error).__name__}: {reason}); nothing in it was run",
                          hint="A zip that model.save() wrote holds only tensors there: this one was altered, or "
                               "is not a Stable-Baselines3 model.") from None
    if not isinstance(state, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                              for k, v in state.items()):
        raise ExportError(f"{path}: its policy.pth is not a state dict (names -> tensors)",
                          hint="Give the .zip that model.save() wrote.")
    return state


# --- the policy's class and arguments -----------------------------------------------------------

def _named_class(path: Path, key: str, text: object, allowed_module: str, base: type) -> type:
    match = _CLASS.fullmatch(str(text))
    if match is None:
        raise _refuse_pickle(path, f"its policy_kwargs['{key}'] is {str(text)[:80]!r}, not a class")
    module, name = match.groups()
    import importlib

    candidate = getattr(importlib.import_module(allowed_module), name, None) if module == allowed_module else None
    if not (isinstance(candidate, type) and issubclass(candidate, base)):
        raise _refuse_pickle(path, f"its policy_kwargs['{key}'] is {module}.{name}, which is not one of the "
                                   f"classes read without unpickling ({allowed_module}.*)")
    return candidate


def _refuse_extractor(path: Path, name: str) -> ExportError:
    return ExportError(f"{path}: the policy uses the features extractor {name}, a class of your own: rebuilding it "
                       "needs its code, and export reads SB3 zips without running code stored in them",
                       hint=f"For a zip you made yourself, {TRUST_FLAG} loads it with Stable-Baselines3 (your "
                            "extractor's module must be importable) and traces your extractor into the graph.")


_CNN = re.compile(r"(?:^|\.)features_extractor\.cnn\.")
_COMBINED = re.compile(r"(?:^|\.)features_extractor\.extractors\.")


def _extractor(path: Path, raw: object, state: dict) -> type:
    """SB3's features extractor class: the zip's where it names one of SB3's, else what the weights hold."""
    from stable_baselines3.common import torch_layers

    if raw is not None:
        match = _CLASS.fullmatch(str(raw))
        name = match.group(2) if match else str(raw)[:80]
        if not (match and match.group(1) == "stable_baselines3.common.torch_layers" and name in _EXTRACTORS):
            raise _refuse_extractor(path, name)
        return getattr(torch_layers, name)
    if any(_COMBINED.search(k) for k in state):
        return torch_layers.CombinedExtractor
    return torch_layers.NatureCNN if any(_CNN.search(k) for k in state) else torch_layers.FlattenExtractor


def policy_kwargs(path: Path, algorithm: Algorithm, data: dict, state: dict, observation_space) -> dict:
    """The policy's keyword arguments from their readable text (no unpickling), checked against the weights."""
    from gymnasium import spaces
    from stable_baselines3.common.torch_layers import CombinedExtractor
    from torch import nn

    raw = data.get("policy_kwargs") or {}
    serialized = isinstance(raw, dict) and ":serialized:" in raw
    if not isinstance(raw, dict):
        raise _refuse_pickle(path, f"its policy_kwargs are {str(raw)[:80]!r}, not a dict")
    kwargs: dict[str, Any] = {}
    for key, value in raw.items():
        if key.startswith(":") or key in _TRAINING_ONLY or key == "features_extractor_class":
            continue
        if key == "activation_fn":
            kwargs[key] = _named_class(path, key, value, "torch.nn.modules.activation", nn.Module)
        elif key == "net_arch" and isinstance(value, str):
            kwargs[key] = algorithm.net_arch(state)  # its text (e.g. numpy ints) is not JSON
        elif serialized and isinstance(value, str) and value.startswith("<"):
            raise _refuse_pickle(path, f"its policy_kwargs['{key}'] is {value[:80]}")
        else:
            kwargs[key] = value
    extractor = _extractor(path, raw.get("features_extractor_class"), state)
    if isinstance(observation_space, spaces.Dict):
        extractor = CombinedExtractor
    kwargs["features_extractor_class"] = extractor
    if "use_sde" in inspect.signature(policy_class(algorithm, data)).parameters and "use_sde" in data:
        kwargs["use_sde"] = bool(data.get("use_sde", False))
    return kwargs


def policy_class(algorithm: Algorithm, data: dict) -> type:
    import importlib

    return getattr(importlib.import_module(algorithm.module), policy_class_name(algorithm, data))


# --- spaces -------------------------------------------------------------------------------------

def model_space(path: Path, data: dict, key: str, env_space, env_id: str | None) -> tuple[object, list[str]]:
    """The model's `key` space from the zip's text; the environment's where the zip's is rounded or unreadable."""
    try:
        read = space_from_fields(data.get(key), key)
    except UnreadableSpace as why:
        if env_space is None:
            raise _refuse_pickle(path, f"its {key} cannot be read from the zip's text ({why})") from None
        return env_space, [f"{path.name}'s {key} cannot be read without unpickling ({why}); {env_id}'s is used"]
    if not read.rounded:
        return read.space, []
    if env_space is not None and env_space == read.space:
        return env_space, []  # the same space, with its exact bounds
    return read.space, [f"the {' and '.join(read.rounded)} are printed with 8 decimals in {path.name} and may be "
                        "rounded there; give --env with the model's environment for its exact bounds"]


def load_rebuilt(path: Path, algorithm: Algorithm, data: dict, env_spaces: tuple | None = None,
                 env_id: str | None = None) -> LoadedModel:
    """The model's policy rebuilt from the zip's text and weights; nothing stored in the zip is run."""
    require(algorithm.package)
    torch = require("torch")
    torch.set_num_threads(1)
    state = load_weights(path)
    env_obs, env_act = env_spaces or (None, None)
    obs, obs_notes = model_space(path, data, "observation_space", env_obs, env_id)
    act, act_notes = model_space(path, data, "action_space", env_act, env_id)
    kwargs = policy_kwargs(path, algorithm, data, state, obs)
    cls = policy_class(algorithm, data)
    accepted = inspect.signature(cls).parameters
    if "features_extractor_class" not in accepted:  # ARS: always the flatten extractor
        if kwargs.pop("features_extractor_class").__name__ != "FlattenExtractor":
            raise ExportError(f"{path}: {cls.__name__} takes flat observations only")
    try:
        policy = cls(obs, act, *([lambda _: 0.0] if "lr_schedule" in accepted else []), **kwargs)
    except Exception as error:  # SB3 validates its arguments with assorted exceptions
        raise ExportError(f"{path}: {algorithm.display}'s {cls.__name__} does not build from the zip's policy_kwargs "
                          f"{sorted(kwargs)}: {type(error).__name__}: {error}") from None
    try:
        policy.load_state_dict(state, strict=True)
    except RuntimeError as error:
        detail = " ".join(str(error).split())[:400]
        raise ExportError(f"{path}: the weights in policy.pth do not fit {cls.__name__} for {obs} -> {act} with "
                          f"{kwargs.get('net_arch', 'the default net_arch')}: {detail}",
                          hint="Give --env with the environment the model was trained in, or, for a zip you made "
                               f"yourself, {TRUST_FLAG}.") from None
    policy.set_training_mode(False)
    seed = data.get("seed")
    return LoadedModel(policy=policy, observation_space=obs, action_space=act,
                       num_timesteps=int(data.get("num_timesteps") or 0), seed=seed if isinstance(seed, int) else None,
                       policy_kwargs=kwargs, hyperparameters=readable_hyperparameters(data),
                       how="weights read with torch's weights-only loader; nothing in the zip was unpickled",
                       warnings=obs_notes + act_notes)


def load_trusting(path: Path, algorithm: Algorithm) -> LoadedModel:
    """Stable-Baselines3's own `load`: it unpickles the zip's objects (runs their code). `--trust-pickles` only."""
    library = require(algorithm.package)
    torch = require("torch")
    torch.set_num_threads(1)
    try:
        model = getattr(library, algorithm.name).load(str(path), device="cpu")
    except Exception as error:  # unpickling a stranger's objects can raise anything; the message is the diagnosis
        raise ExportError(f"{path}: {algorithm.display} could not load it as {algorithm.name}: "
                          f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}") from None
    hyper = {k: v for k in HYPERPARAMETERS if (v := _plain(getattr(model, k, None))) is not None}
    seed = getattr(model, "seed", None)
    return LoadedModel(policy=model.policy, observation_space=model.observation_space, action_space=model.action_space,
                       num_timesteps=int(model.num_timesteps), seed=int(seed) if isinstance(seed, (int, np.integer))
                       else None, policy_kwargs=dict(model.policy_kwargs or {}), hyperparameters=hyper,
                       how=f"loaded with Stable-Baselines3's load ({TRUST_FLAG}: the zip's pickles were run)")


# --- hyperparameters ----------------------------------------------------------------------------

def _plain(value: Any) -> Any:
    if callable(value):  # a schedule: its value at the start of training
        try:
            value = value(1.0)
        except Exception:  # a user's schedule may want other arguments; then it is left out
            return None
    if isinstance(value, (np.floating, np.integer)):
        value = value.item()
    if isinstance(value, tuple):
        value = list(value)
    if isinstance(value, (bool, int, str)) or (isinstance(value, float) and np.isfinite(value)):
        return value
    if isinstance(value, list) and all(isinstance(v, (bool, int, float, str)) for v in value):
        return value
    if isinstance(value, dict) and all(isinstance(k, str) and _plain(v) is not None for k, v in value.items()):
        return {k: _plain(v) for k, v in value.items()}  # e.g. net_arch = {pi = [64, 64], vf = [64, 64]}
    if hasattr(value, "frequency") and hasattr(value, "unit"):  # TrainFreq(frequency, unit)
        return f"{value.frequency} {getattr(value.unit, 'value', value.unit)}"
    return None


def readable_hyperparameters(data: dict) -> dict:
    """HYPERPARAMETERS from the zip's JSON: plain values, and constant schedules by their readable text."""
    found = {}
    for key in HYPERPARAMETERS:
        value = data.get(key)
        if isinstance(value, dict) and ":serialized:" in value:  # only a constant schedule says its value
            match = re.fullmatch(r"ConstantSchedule\(val=([^()]+)\)", str(value.get("value_schedule", "")))
            try:
                value = float(match.group(1)) if match else None
            except ValueError:
                value = None
        if (plain := _plain(value)) is not None:
            found[key] = plain
    return found
