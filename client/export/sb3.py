"""`export_sb3`: a Stable-Baselines3 or sb3-contrib model zip (every algorithm) -> a verified agent folder.

Nothing stored in the zip is run: the policy is rebuilt from the zip's readable text and its
weights (client/export/sb3_zip.py), the VecNormalize statistics read without unpickling
(client/export/vecnormalize.py). Only with `trust_pickles` (`--trust-pickles`) are both loaded
the way SB3 does, which runs the pickled code they hold: for files the exporter made itself (and
for a features extractor of the user's own, which needs its code). Then:

1. the ports: what the environment gives, one frame, channels where it has them
   (client/export/observed.py), for an image an `image` port of uint8; a frame stack becomes an
   `observation_history` state, an LSTM two `recurrent_state`s;
2. the graph: the deterministic action path of the algorithm (client/export/sb3_algorithms.py)
   with SB3's preprocessing, VecTransposeImage, VecFrameStack and VecNormalize folded in front and
   the action as `predict` returns it behind (client/export/sb3_graph.py);
3. parity: sampled observations for a feed-forward graph, whole sequences with episode starts for
   one with state (client/export/sequences.py), against SB3's own predict; discrete actions are
   counted (how many differ), continuous ones measured (max |difference|);
4. the folder: agent.toml with [training] (algorithm, library, parity), policy.onnx and README.md,
   verified in memory before anything is written (client/export/folder.py).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from agentpkg.client.environments import describe, env_options, make_env
from agentpkg.client.export.base import ExportError, ExportResult
from agentpkg.client.export.folder import (
    check_target,
    environment_facts,
    explicit_keys,
    export_environment,
    export_rate,
    exported_manifest,
    write_folder,
)
from agentpkg.client.export.observed import Observed, observed_ports
from agentpkg.client.export.parity import MAX_SAMPLES, Parity, compare, compare_choices, onnx_feeds, sample_space
from agentpkg.client.export.sb3_algorithms import Algorithm
from agentpkg.client.export.sb3_zip import LoadedModel, load_rebuilt, load_trusting, read_zip_facts
from agentpkg.client.export.vecnormalize import load_vecnormalize
from agentpkg.client.spaces import ports_for_spaces

SEQUENCE_ENVS = 8  # parallel sequences of a stateful parity check


def _check_bounds(model, algorithm: Algorithm, path: Path) -> None:
    from gymnasium import spaces

    policy = model.policy
    if isinstance(model.action_space, spaces.Box) and algorithm.name in ("PPO", "A2C", "TRPO", "RecurrentPPO") \
            and policy.squash_output and not np.all(np.isfinite(model.action_space.low)
                                                    & np.isfinite(model.action_space.high)):
        raise ExportError(f"{path}: a squashed policy needs finite action bounds, not {model.action_space}")


def _port_space(observed: list[Observed]):
    """The observation space the ports declare: one frame of each, as the environment gives it."""
    from gymnasium import spaces

    if observed[0].key is None:
        return observed[0].port_space
    return spaces.Dict({str(o.key): o.port_space for o in observed})


def _stateless_parity(model, graph_bytes: bytes, io, observed, vecnorm, inputs, ports, transform, samples: int,
                      seed: int, what: str) -> tuple[Parity, str]:
    from agentpkg.manifests.policy_runner import session_from_bytes

    port_space = _port_space(observed)
    observations = sample_space(port_space, samples, np.random.default_rng(seed))
    got = session_from_bytes(graph_bytes).run([io.output], onnx_feeds(observations, port_space, inputs, ports))[0]
    seen = _as_model_sees(observed, observations)
    if vecnorm is not None and vecnorm.norm_obs:
        seen = vecnorm.normalize_obs(seen)
    expected = model.predict(seen)
    return _compare(got, expected, transform, ports[-1], what), "sampled from the observation space, seeded"


def _as_model_sees(observed: list[Observed], observations):
    """Sampled port values (channels where the environment has them) -> the model's layout."""
    def one(o: Observed, x):
        return np.transpose(x, (0, 3, 1, 2)) if o.transpose else x

    if observed[0].key is None:
        return one(observed[0], observations)
    return {o.key: one(o, observations[o.key]) for o in observed}


def _compare(got, expected, transform: str, action: dict, what: str) -> Parity:
    if transform == "argmax":
        return compare(got, expected, True, what)
    if action["type"] in ("multi_discrete_action", "multi_binary_action"):
        return compare_choices(got, expected, what)
    return compare(got, expected, False, what)


def _sequence_parity(model, algorithm, graph_bytes, io, observed, vecnorm, early, inputs, ports, transform,
                     samples: int, seed: int, environment, what: str) -> tuple[Parity, str]:
    import agentpkg.client.export.sequences as sequences
    from agentpkg.manifests.policy_runner import InputLayout, session_from_bytes
    from agentpkg.manifests.ports import Port

    steps = max(2, -(-samples // SEQUENCE_ENVS))
    seqs = None
    if environment is not None:
        try:
            seqs = sequences.rollouts(lambda: make_env(environment), describe(environment), observed, steps,
                                      SEQUENCE_ENVS, seed)
        except Exception:  # an env made once for its facts may still fail to step: sampled sequences then
            seqs = None
    if seqs is None:
        seqs = sequences.sampled(observed, steps, SEQUENCE_ENVS, np.random.default_rng(seed))
    by_name = {p["name"]: Port.model_validate(p) for p in ports}
    layouts = [InputLayout.of(i["name"], [by_name[p] for p in i["ports"]]) for i in inputs]

    def feeds(step: dict) -> dict:
        return {layout.name: layout.feed(step, SEQUENCE_ENVS) for layout in layouts}

    got = sequences.onnx_sequence(session_from_bytes(graph_bytes), io, feeds, seqs)
    expected = sequences.reference(model, algorithm.recurrent, observed, vecnorm, early, seqs)
    parity = _compare(got, expected, transform, ports[-1], what)
    starts = int(seqs.starts.sum())
    return parity, f"{SEQUENCE_ENVS} sequences of {steps} steps ({seqs.source}; {starts} episode starts)"


def export_graph(model, algorithm: Algorithm, vecnorm, observed: list[Observed], ports, inputs, transform):
    """(ONNX bytes, GraphIO, the state ports, the ports whose statistics normalise single frames)."""
    from agentpkg.client.export.graph import example_input, to_onnx
    from agentpkg.client.export.sb3_graph import PolicyGraph, early_normalised, graph_io

    early = early_normalised(vecnorm, observed)
    output = "logits" if transform == "argmax" else "action"
    io = graph_io(observed, inputs, output, model, algorithm, early)
    module = PolicyGraph(model, algorithm, algorithm.actor(model.policy), observed, vecnorm, early)
    by_name = {p["name"]: p for p in ports}
    examples = [(i["name"], example_input(by_name[i["ports"][0]])) for i in inputs]
    examples += [(s.input, example_input(s.port)) for s in io.states]
    out_shape = [ports[-1]["n"]] if transform == "argmax" else ports[-1]["shape"]
    graph = to_onnx(module, examples, io.outputs, [out_shape, *(s.port["shape"] for s in io.states)])
    return graph, io, early


def training_facts(model: LoadedModel, algorithm: Algorithm, system: dict[str, str], parity: Parity,
                   vecnorm_path) -> dict:
    import importlib

    hyper = dict(model.hyperparameters)
    arch = model.policy_kwargs.get("net_arch")
    if arch is not None:
        hyper["net_arch"] = arch if isinstance(arch, (list, dict)) else str(arch)
    activation = model.policy_kwargs.get("activation_fn")
    if activation is not None:
        hyper["activation_fn"] = getattr(activation, "__name__", str(activation))
    hyper["policy"] = type(model.policy).__name__
    hyper["export.parity_samples"] = parity.samples
    if parity.discrete:
        hyper["export.parity_differing_actions"] = parity.mismatches
    else:
        hyper["export.parity_max_abs_diff"] = parity.max_abs_diff
    versions = {k: system[name] for k, name in (("python", "Python"), ("torch", "PyTorch"), ("numpy", "Numpy"),
                                                 ("gymnasium", "Gymnasium"), ("stable-baselines3", "Stable-Baselines3"))
                if name in system}
    if algorithm.library != "stable-baselines3":
        versions["sb3-contrib"] = importlib.import_module("sb3_contrib").__version__
    notes = (f"Exported with agentpkg export from a {algorithm.display} {algorithm.name} model"
             + (f" with VecNormalize statistics ({Path(vecnorm_path).name})" if vecnorm_path else "")
             + f" ({model.how}). {parity.note()}. Wall time unknown (not saved in the model zip).")
    return {
        "algorithm": algorithm.name, "library": algorithm.library,
        "library_version": (system.get("Stable-Baselines3", importlib.import_module("stable_baselines3").__version__)
                            if algorithm.library == "stable-baselines3" else versions["sb3-contrib"]),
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
               level: str = "low", trust_pickles: bool = False, env_entry_point: str | None = None,
               frame_stack: int | None = None, image_layout: str | None = None) -> ExportResult:
    """Exports a Stable-Baselines3 / sb3-contrib model zip into the agent folder `out_dir` (module docstring).

    `env_id` is a registered id or `module:EnvId`, `env_entry_point` a `module:Class` registered nowhere
    (client/environments.py). `trust_pickles` loads the zip and the VecNormalize file the way SB3 does,
    running the pickled code they hold; without it nothing stored in either is run. `frame_stack` is
    VecFrameStack's n_stack where no environment shows it; `image_layout` ("HWC" or "CHW") how the
    environment gives images where no environment shows it (default HWC: SB3 transposed them).
    """
    from agentpkg.client.export.graph import onnx_ops

    path, out_dir = Path(model_path), Path(out_dir)
    if not path.is_file():
        raise ExportError(f"{path}: no such model file", hint="Give the .zip that model.save() wrote.")
    if not 1 <= parity_samples <= MAX_SAMPLES:
        raise ExportError(f"parity samples must be 1..{MAX_SAMPLES:,}, not {parity_samples}")
    if image_layout not in (None, "HWC", "CHW"):
        raise ExportError(f"--image-layout is HWC or CHW, not {image_layout!r}")
    environment, named = export_environment(out_dir, env_id, env_entry_point)
    env_text = describe(environment) if environment is not None and named else None
    check_target(out_dir, force, env_id=env_text, level=level)
    algorithm, zip_data, system = read_zip_facts(path)
    env, warnings = environment_facts(environment, quiet=not named)
    rate, notes = export_rate(out_dir, rate_hz, env, environment)
    warnings += notes
    if trust_pickles:
        model = load_trusting(path, algorithm)
    else:
        model = load_rebuilt(path, algorithm, zip_data, _model_shaped(env, zip_data) if env is not None else None,
                             env.id if env is not None else None)
    warnings += model.warnings
    vecnorm = load_vecnormalize(Path(vecnormalize), model.observation_space,
                                trust_pickles=trust_pickles) if vecnormalize else None
    _check_bounds(model, algorithm, path)
    observed, notes = observed_ports(model.observation_space, env.observation_space if env is not None else None,
                                     frames=frame_stack, layout=image_layout)
    warnings += notes
    ports, inputs, transform = ports_for_spaces(_port_space(observed), model.action_space)
    graph, io, early = export_graph(model, algorithm, vecnorm, observed, ports, inputs, transform)
    what = str(path)
    if io.states:
        parity, source = _sequence_parity(model, algorithm, graph, io, observed, vecnorm, early, inputs, ports,
                                          transform, parity_samples, seed, environment if env is not None else None,
                                          what)
    else:
        parity, source = _stateless_parity(model, graph, io, observed, vecnorm, inputs, ports, transform,
                                           parity_samples, seed, what)
    parity.source = source

    warnings += _space_differences(env, model, observed) if named else []
    label = algorithm.name
    description = f"{label} agent" + (f" for {env_text}" if env_text else "") + f", exported from {algorithm.display}."
    data, comments = exported_manifest(out_dir, name=name, level=level, description=description,
                                       environment=environment if named else None, rate_hz=rate,
                                       ports=[*ports[:-1], *(s.port for s in io.states), ports[-1]], inputs=inputs,
                                       output=io.output, transform=transform)
    if io.states:
        data["policy"]["state"] = [{"port": s.port["name"], "input": s.input, "output": s.output} for s in io.states]
    data["training"] = training_facts(model, algorithm, system, parity, vecnormalize)
    comments[("training", "notes")] = "measured by agentpkg export"
    header = [f"agent.toml for {data['name']}, written by `agentpkg export` from {path.name}"
              + (f" and {Path(vecnormalize).name}" if vecnormalize else "") + ".",
              "[policy], [[ports]] and [training] come from the model; units and frames are yours to choose."]
    card = {
        "What it does": f"A {label} policy" + (f" for `{env_text}`" if env_text else "") + ", exported from a "
                        f"{algorithm.display} model with `agentpkg export`.",
        "Training": _card_training(algorithm, model, parity, path, vecnormalize, transform, io),
        "Evaluation": "Not evaluated yet" + (f": `agentpkg eval {out_dir.name} {env_options(environment)} --episodes "
                                             "20 --write` records the result as an `[[evaluation]]` entry in "
                                             "agent.toml." if environment else "."),
    }
    written = write_folder(out_dir, data, onnx_bytes=graph, header=header, comments=comments,
                           card_sections=card, force=force, explicit=explicit_keys(name, env_text, rate))
    return ExportResult(folder=out_dir, manifest_path=written.manifest_path, policy_path=written.policy_path,
                        card_path=written.card_path, name=written.manifest.name, version=written.manifest.version,
                        algorithm=label, parity_samples=parity.samples, max_abs_diff=parity.max_abs_diff,
                        near_ties=parity.near_ties, mismatches=parity.mismatches, discrete=parity.discrete,
                        onnx_ops=onnx_ops(graph), warnings=warnings)


def _model_shaped(env, data: dict) -> tuple:
    """The environment's spaces where they are the model's (the zip's text is then read with exact bounds);
    a frame-stacked or transposed model's observation space differs, and the zip's own is used."""
    from agentpkg.client.export.space_text import UnreadableSpace, space_from_fields

    try:
        read = space_from_fields(data.get("observation_space"), "observation_space").space
    except UnreadableSpace:
        return env.observation_space, env.action_space
    same = getattr(read, "shape", None) == getattr(env.observation_space, "shape", None)
    return (env.observation_space if same else None), env.action_space


def _space_differences(env, model: LoadedModel, observed: list[Observed]) -> list[str]:
    """Warnings where the named environment's spaces differ from the model's beyond what the ports explain
    (a transposed image, a frame stack): the manifest follows the model."""
    if env is None:
        return []

    def one_line(space) -> str:
        return " ".join(str(space).split())

    explained = any(o.transpose or o.frames > 1 for o in observed)
    pairs = [("action", env.action_space, model.action_space)]
    if not explained:
        pairs.insert(0, ("observation", env.observation_space, model.observation_space))
    return [f"{env.id}'s {what} space {one_line(theirs)} differs from the model's {one_line(ours)}: was it "
            "trained on a wrapped environment? The manifest follows the model."
            for what, theirs, ours in pairs if theirs != ours]


def _card_training(algorithm: Algorithm, model, parity: Parity, path: Path, vecnormalize, transform: str, io) -> str:
    how = ("The graph outputs the n action scores; `transform = \"argmax\"` picks the action." if transform == "argmax"
           else "The graph outputs the action in environment units (squashing, rescaling or clipping to the "
                "bounds, or choosing whole-number actions, folded in): `transform = \"identity\"`.")
    state = ""
    if io.states:
        state = (" It carries " + ", ".join(f"`{s.port['name']}` ({s.port['type']}, {s.port['shape']})" for s in io.states)
                 + " from one call to the next, back to zeros at the start of each episode (`reset()`).")
    return (f"{algorithm.name} ({algorithm.display}), {int(model.num_timesteps):,} environment steps; exported from "
            f"`{path.name}`" + (f" with the VecNormalize statistics in `{Path(vecnormalize).name}` folded into the "
                                "graph" if vecnormalize else "")
            + f". {how}{state}\n\n{_card_parity(parity)}")


def _card_parity(parity: Parity) -> str:
    head = f"Parity: on {parity.samples} observations ({parity.source}), the ONNX policy's actions "
    if parity.discrete:
        return head + (f"equal `model.predict(obs, deterministic=True)`'s in all but {parity.mismatches}."
                       if parity.mismatches else "equal `model.predict(obs, deterministic=True)`'s, every one.")
    return head + f"differ from `model.predict(obs, deterministic=True)`'s by at most {parity.max_abs_diff:.3g}."
