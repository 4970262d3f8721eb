"""`export_torch`: a plain `torch.nn.Module` (Python API) or a TorchScript file -> a verified agent folder.

The module's contract: one tensor per input, in `input_names` order, each `[batch, *shape]` of the
port's dtype (float32 for a Box, int64 `[batch, 1]` for a Discrete observation); it returns the
action in environment units `[batch, *action shape]` for a Box action space, or `[batch, n]` scores
for a Discrete one (the manifest then says `transform = "argmax"`). Spaces come from
`observation_space` / `action_space`, from `--input NAME:SHAPE[:LOW,HIGH]` / `--action SPACE`, or
from the Gymnasium env `env_id`. Parity is checked against the module itself.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from agentpkg.client.export.base import ExportError, ExportResult, require
from agentpkg.client.export.folder import DEFAULT_RATE_HZ, check_target, explicit_keys, exported_manifest, write_folder
from agentpkg.client.export.parity import MAX_SAMPLES, compare, onnx_feeds, sample_space
from agentpkg.client.spaces import OBSERVATION_INPUT, env_facts, parse_space, ports_for_spaces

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
                 level: str = "low", training: dict | None = None) -> ExportResult:
    """Exports a torch module into the agent folder `out_dir` (see the module docstring)."""
    from gymnasium import spaces

    torch = require("torch")
    from agentpkg.client.export.graph import example_input, onnx_ops, to_onnx
    from agentpkg.manifests.policy_runner import session_from_bytes

    if not 1 <= parity_samples <= MAX_SAMPLES:
        raise ExportError(f"parity samples must be 1..{MAX_SAMPLES:,}, not {parity_samples}")
    check_target(Path(out_dir), force, env_id=env_id, level=level)
    fps = None
    if input_specs:
        input_names, observation_space = _input_spaces(input_specs)
    if action is not None:
        action_space = parse_space(action)
    if (observation_space is None or action_space is None) and env_id:
        facts = env_facts(env_id)
        observation_space = observation_space or facts.observation_space
        action_space = action_space or facts.action_space
        fps = facts.render_fps
    if observation_space is None or action_space is None:
        raise ExportError("the module's spaces are unknown: give --input NAME:SHAPE ... and --action SPACE, "
                          "or --env ENV_ID to read them from the environment")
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
    description = "A torch policy" + (f" for {env_id}" if env_id else "") + ", exported with agentpkg export."
    data, comments = exported_manifest(Path(out_dir), name=name, level=level, description=description,
                                       env_id=env_id, rate_hz=rate_hz or fps or DEFAULT_RATE_HZ, ports=ports,
                                       inputs=inputs, output=output, transform=transform)
    if training:
        # facts only the author knows; the parity measured here goes with them
        hyper = {**training.get("hyperparameters", {}), "export.parity_samples": parity.samples,
                 "export.parity_max_abs_diff": parity.max_abs_diff}
        data["training"] = {**training, "hyperparameters": hyper,
                            "notes": (training.get("notes", "") + " " + parity.note() + ".").strip()}
    header = [f"agent.toml for {data['name']}, written by `agentpkg export` from {what}.",
              "Units and frames are yours to choose; docs/manifest.md explains every field."]
    card = {"Training": f"Exported from {what} with `agentpkg export`. {parity.note()}."}
    written = write_folder(Path(out_dir), data, onnx_bytes=onnx_bytes, header=header, comments=comments,
                           card_sections=card, force=force, explicit=explicit_keys(name, env_id, rate_hz))
    return ExportResult(folder=Path(out_dir), manifest_path=written.manifest_path, policy_path=written.policy_path,
                        card_path=written.card_path, name=written.manifest.name, version=written.manifest.version,
                        algorithm="torch", parity_samples=parity.samples, max_abs_diff=parity.max_abs_diff,
                        near_ties=parity.near_ties, onnx_ops=onnx_ops(onnx_bytes))
