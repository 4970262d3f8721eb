"""`export_torch`: a plain `torch.nn.Module` (Python API) or a TorchScript file -> a verified agent folder.

The module's contract: one tensor per input, in `input_names` order, each `[batch, *shape]` of the
port's dtype (float32 for a Box, int64 `[batch, 1]` for a Discrete observation); it returns the
action in environment units `[batch, *action shape]` for a Box action space, or `[batch, n]` scores
for a Discrete one (the manifest then says `transform = "argmax"`). Spaces come from
`observation_space` / `action_space`, from `--input NAME:SHAPE[:LOW,HIGH]` / `--action SPACE`, or
from the Gymnasium env `env_id` (or `env_entry_point`, client/environments.py). Parity is checked
against the module itself.

A module or a TorchScript file says nothing about how it was trained, so `[training]` holds what
export knows: the library (torch, and the version that exported it), the parity measured, and a
note saying the rest is unknown; the algorithm and hardware read "unknown" and the steps are left
out. Facts the author passes as `training` (the Python API) take their place.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from agentpkg.client.environments import EnvFacts, describe, env_facts
from agentpkg.client.export.base import ExportError, ExportResult, require
from agentpkg.client.export.folder import (
    check_target,
    environment_facts,
    explicit_keys,
    export_environment,
    export_rate,
    exported_manifest,
    write_folder,
)
from agentpkg.client.export.parity import MAX_SAMPLES, Parity, compare, onnx_feeds, sample_space
from agentpkg.client.spaces import OBSERVATION_INPUT, parse_space, ports_for_spaces

NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_")


def _input_spaces(specs: list[str]) -> tuple[list[str], object]:
    """`obs:3`, `goal:3:-1,1` -> (names in order, a Box or a Dict of Boxes)."""
    from gymnasium import spaces

    names, boxes = [], {}
    for spec in specs:
        name, _, rest = spec.partition(":")
        if not name or not set(name) <= NAME_CHARS or not rest:
            raise ExportError(f"--input {spec}: write NAME:SHAPE[:LOW,HIGH] (e.g. obs:3 or goal:3:-1,1)")
        if name in boxes:
            raise ExportError(f"--input {spec}: the name '{name}' repeats")
        names.append(name)
        boxes[name] = parse_space(f"box:{rest}")
    if not names:
        raise ExportError("a TorchScript model needs its inputs: --input NAME:SHAPE (one per input, in order)")
    return names, (boxes[names[0]] if len(names) == 1 else spaces.Dict(boxes))


def _load(module_or_path: Any):
    torch = require("torch")
    torch.set_num_threads(1)
    if isinstance(module_or_path, torch.nn.Module):
        return module_or_path, "a torch.nn.Module"
    path = Path(module_or_path)
    if not path.is_file():
        raise ExportError(f"{path}: no such TorchScript file")
    try:
        return torch.jit.load(str(path), map_location="cpu"), f"the TorchScript file {path.name}"
    except Exception as error:  # torch.jit raises RuntimeError and friends; the message is the diagnosis
        raise ExportError(f"{path}: torch.jit.load could not read it ({type(error).__name__}: "
                          f"{str(error).splitlines()[0] if str(error) else ''})",
                          hint="Save it with torch.jit.save(torch.jit.script(module) or torch.jit.trace(...)).") from None


def export_torch(module_or_torchscript_path, out_dir, *, input_names: list[str] | None = None,
                 observation_space=None, action_space=None, input_specs: list[str] | None = None,
                 action: str | None = None, env_id: str | None = None, name: str | None = None,
                 parity_samples: int = 1000, seed: int = 0, force: bool = False, rate_hz: float | None = None,
                 level: str = "low", training: dict | None = None, env_entry_point: str | None = None) -> ExportResult:
    """Exports a torch module into the agent folder `out_dir` (see the module docstring)."""
    from gymnasium import spaces

    torch = require("torch")
    from agentpkg.client.export.graph import example_input, onnx_ops, to_onnx
    from agentpkg.manifests.policy_runner import session_from_bytes

    if not 1 <= parity_samples <= MAX_SAMPLES:
        raise ExportError(f"parity samples must be 1..{MAX_SAMPLES:,}, not {parity_samples}")
    environment, named = export_environment(Path(out_dir), env_id, env_entry_point)
    env_text = describe(environment) if environment is not None and named else None
    check_target(Path(out_dir), force, env_id=env_text, level=level)
    if input_specs:
        input_names, observation_space = _input_spaces(input_specs)
    if action is not None:
        action_space = parse_space(action)
    if environment is not None and named and (observation_space is None or action_space is None):
        facts: EnvFacts | None = env_facts(environment)  # the spaces come from it: its own error if it cannot be made
        warnings: list[str] = []
    else:
        facts, warnings = environment_facts(environment if named else None, quiet=False)
    if facts is not None:
        observation_space = observation_space or facts.observation_space
        action_space = action_space or facts.action_space
    if observation_space is None or action_space is None:
        raise ExportError("the module's spaces are unknown: give --input NAME:SHAPE ... and --action SPACE, "
                          "or --env ENV_ID to read them from the environment")
    rate, notes = export_rate(Path(out_dir), rate_hz, facts, environment)
    warnings += notes
    ports, inputs, transform = ports_for_spaces(observation_space, action_space)
    is_dict = isinstance(observation_space, spaces.Dict)
    if input_names is None:
        input_names = [i["name"] for i in inputs]
    if is_dict and sorted(input_names) != sorted(observation_space.spaces):
        raise ExportError(f"input_names {input_names} do not name the Dict keys {sorted(observation_space.spaces)}")
    if not is_dict:
        if len(input_names) != 1:
            raise ExportError(f"{len(input_names)} input names for one (non-Dict) observation")
        inputs[0]["name"] = input_names[0] or OBSERVATION_INPUT
    module, what = _load(module_or_torchscript_path)
    by_port = {p["name"]: p for p in ports}
    port_of = {i["name"]: i["ports"][0] for i in inputs}

    # the graph's inputs in the module's own argument order; the manifest finds them by name
    if isinstance(module, torch.nn.Module):
        module.eval()
    output = "logits" if transform == "argmax" else "action"
    try:
        onnx_bytes = to_onnx(module, [(n, example_input(by_port[port_of[n]])) for n in input_names], output,
                             [ports[-1]["n"]] if transform == "argmax" else ports[-1]["shape"])
    except Exception as error:  # the tracer's errors are as varied as the modules it traces
        raise ExportError(f"torch.onnx.export could not export {what}: {type(error).__name__}: "
                          f"{str(error).splitlines()[0] if str(error) else ''}") from None
    observations = sample_space(observation_space, parity_samples, np.random.default_rng(seed))
    feeds = onnx_feeds(observations, observation_space, inputs, ports)
    got = session_from_bytes(onnx_bytes).run([output], feeds)[0]
    with torch.no_grad():
        ref = module(*[torch.from_numpy(feeds[n]) for n in input_names]).numpy()
    if transform == "argmax":
        ref = ref.reshape(len(ref), -1).argmax(axis=1)
    parity = compare(got, ref, transform == "argmax", what)
    description = "A torch policy" + (f" for {env_text}" if env_text else "") + ", exported with agentpkg export."
    data, comments = exported_manifest(Path(out_dir), name=name, level=level, description=description,
                                       environment=environment if named else None, rate_hz=rate, ports=ports,
                                       inputs=inputs, output=output, transform=transform)
    data["training"] = training_facts(training or {}, parity, what, torch.__version__)
    comments[("training", "notes")] = "measured by agentpkg export" if not training else "yours, and the parity measured"
    header = [f"agent.toml for {data['name']}, written by `agentpkg export` from {what}.",
              "Units and frames are yours to choose; docs/manifest.md explains every field."]
    card = {"Training": f"Exported from {what} with `agentpkg export`. {parity.note()}."}
    written = write_folder(Path(out_dir), data, onnx_bytes=onnx_bytes, header=header, comments=comments,
                           card_sections=card, force=force, explicit=explicit_keys(name, env_text, rate))
    return ExportResult(folder=Path(out_dir), manifest_path=written.manifest_path, policy_path=written.policy_path,
                        card_path=written.card_path, name=written.manifest.name, version=written.manifest.version,
                        algorithm="torch", parity_samples=parity.samples, max_abs_diff=parity.max_abs_diff,
                        near_ties=parity.near_ties, onnx_ops=onnx_ops(onnx_bytes), warnings=warnings)


def training_facts(given: dict, parity: Parity, what: str, torch_version: str) -> dict:
    """`[training]`: the author's facts where given (the Python API's `training=`), else what export knows;
    the parity measured here either way. Nothing is guessed: unknown facts say "unknown" or are left out."""
    known = {"algorithm": "unknown", "library": "torch", "library_version": torch_version, "hardware": "unknown"}
    hyper = {**given.get("hyperparameters", {}), "export.parity_samples": parity.samples,
             "export.parity_max_abs_diff": parity.max_abs_diff}
    notes = given.get("notes") or (f"Exported with agentpkg export from {what}, which records nothing of its "
                                   f"training: the algorithm, steps, wall time and hardware are unknown, and "
                                   f"library_version is the torch that exported it.")
    return {**known, **given, "hyperparameters": hyper, "notes": f"{notes.strip()} {parity.note()}."}
