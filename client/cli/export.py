"""`agentpkg export MODEL DIR`: a trained model -> an agent folder that passes `verify`.

    agentpkg export ppo_pendulum.zip my_pendulum --env Pendulum-v1 --vecnormalize vecnormalize.pkl
    agentpkg export ppo_corridor.zip my_corridor --env my_envs:Corridor-v0        # import my_envs, make Corridor-v0
    agentpkg export ppo_corridor.zip my_corridor --env-entry-point my_envs:Corridor --rate 20
    agentpkg export policy.pt my_agent --torchscript --input obs:3 --action box:1:-2,2 --env Pendulum-v1

A Stable-Baselines3 or sb3-contrib zip (every algorithm; MlpPolicy, CnnPolicy, MultiInputPolicy,
MlpLstmPolicy; frame stacks with --frame-stack or found with --env) or, with
`--torchscript`, a TorchScript file whose inputs are named by `--input NAME:SHAPE[:LOW,HIGH]`.
An SB3 zip and its VecNormalize file are read without unpickling them (client/export/sb3.py);
`--trust-pickles` loads them with Stable-Baselines3 and pickle instead, which runs the code they
hold. Loading TorchScript runs its code. Both say so on stderr.
"""
from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape

from agentpkg.client.cli.app import app
from agentpkg.client.cli.errors import err_console
from agentpkg.client.cli.options import decimal_number, whole_number
from agentpkg.client.cli.output import console, print_json
from agentpkg.client.cli.output_paths import check_outputs
from agentpkg.manifests.errors import ConfigError

# client.export.parity's limit, for the help text; not imported from there because it loads numpy
# and gymnasium (tests/test_cli_startup.py checks that the two agree)
MAX_SAMPLES = 100_000


@app.command()
def export(
    model: Path = typer.Argument(..., help="the model: a Stable-Baselines3 .zip, or a TorchScript file"),
    folder: Path = typer.Argument(..., help="the agent folder to write (an `agentpkg init` folder keeps its choices)"),
    env: str | None = typer.Option(None, "--env", help="the Gymnasium id it acts in (e.g. Pendulum-v1), or "
                                   "MODULE:EnvId for an id that importing MODULE registers"),
    env_entry_point: str | None = typer.Option(None, "--env-entry-point", help="MODULE:Class, an environment "
                                               "registered nowhere (made by calling the class)"),
    vecnormalize: Path | None = typer.Option(None, "--vecnormalize", help="VecNormalize statistics (VecNormalize.save)"),
    name: str | None = typer.Option(None, "--name", help="the agent's name (default: from the folder name)"),
    samples: int = typer.Option(1000, "--parity-samples", parser=whole_number(),
                                help=f"observations for the parity check (1..{MAX_SAMPLES})"),
    seed: int = typer.Option(0, "--seed", parser=whole_number(), help="seed of the sampled parity observations"),
    rate: float | None = typer.Option(None, "--rate", parser=decimal_number(),
                                      help="the control rate in Hz (default: agent.toml's, else the env's "
                                           "render_fps)"),
    trust_pickles: bool = typer.Option(False, "--trust-pickles", help="load the zip (and --vecnormalize) with "
                                       "Stable-Baselines3 and pickle: this executes code stored in the files; only "
                                       "for files you made yourself. Without it nothing in them is run"),
    torchscript: bool = typer.Option(False, "--torchscript", help="MODEL is a TorchScript file (torch.jit.save)"),
    inputs: list[str] = typer.Option([], "--input", help="with --torchscript: an input NAME:SHAPE[:LOW,HIGH], in order"),
    action: str | None = typer.Option(None, "--action", help="with --torchscript: the action space (box:N[:LOW,HIGH] "
                                                             "or discrete:N)"),
    frame_stack: int | None = typer.Option(None, "--frame-stack", parser=whole_number(),
                                           help="the model was trained under VecFrameStack(env, N): declare N frames "
                                                "(found by itself with --env)"),
    image_layout: str | None = typer.Option(None, "--image-layout", help="HWC or CHW: how the environment gives "
                                            "images (found by itself with --env; default HWC)"),
    force: bool = typer.Option(False, "--force", help="replace an existing policy.onnx and README.md (agent.toml keeps your choices)"),
    json_out: bool = typer.Option(False, "--json", help="print the result as JSON"),
) -> None:
    """Export a trained model to ONNX with its manifest and card, checked against the model."""
    # imported here, not at the top: `--help` and the other commands import this module, and this
    # one's dependencies (torch, onnx, stable-baselines3) would make every one of them slow to start
    from agentpkg.client.export import export_sb3, export_torch

    # refused before any model is loaded; the folder itself is made only once the model has loaded
    # (client/export/folder.py), so a refused model leaves nothing behind
    check_outputs({}, folders={"FOLDER": folder})
    if torchscript and vecnormalize is not None:
        raise ConfigError("--vecnormalize is for Stable-Baselines3 models; fold a TorchScript model's "
                          "normalisation into the model itself")
    if not torchscript and (inputs or action):
        raise ConfigError("--input and --action describe a TorchScript model; a Stable-Baselines3 zip "
                          "knows its spaces", hint="Add --torchscript, or drop --input/--action.")
    if torchscript and (frame_stack is not None or image_layout is not None):
        raise ConfigError("--frame-stack and --image-layout describe a Stable-Baselines3 model; a TorchScript "
                          "model's inputs are what --input declares")
    if torchscript and trust_pickles:
        raise ConfigError("--trust-pickles is for Stable-Baselines3 zips; a TorchScript file holds no pickles")
    files = escape(str(model)) + (f" and {escape(str(vecnormalize))}" if vecnormalize else "")
    if torchscript or trust_pickles:
        err_console.print(f"loading {files} runs {'TorchScript' if torchscript else 'pickled'} code from "
                          f"{'them' if vecnormalize else 'it'}: only export models you made yourself")
    if torchscript:
        result = export_torch(model, folder, input_specs=inputs, action=action, env_id=env, name=name,
                              parity_samples=samples, seed=seed, force=force, rate_hz=rate,
                              env_entry_point=env_entry_point)
    else:
        result = export_sb3(model, folder, vecnormalize=vecnormalize, env_id=env, name=name,
                            parity_samples=samples, seed=seed, force=force, rate_hz=rate, trust_pickles=trust_pickles,
                            env_entry_point=env_entry_point, frame_stack=frame_stack, image_layout=image_layout)
    for warning in result.warnings:
        err_console.print(f"[yellow]warning:[/yellow] {escape(warning)}")
    if json_out:
        print_json(result.to_dict())
        return
    console.print(f"exported {result.algorithm} -> {escape(str(result.folder))}: {result.name} {result.version} "
                  f"(agent.toml, policy.onnx, README.md)", soft_wrap=True)
    measured = (f"{result.mismatches} differing actions" if result.discrete
                else f"max |Δ| = {result.max_abs_diff:.3g}")
    console.print(f"parity: {result.parity_samples} observations, {measured}"
                  + (f" ({result.near_ties} near-ties)" if result.near_ties else ""))
    console.print(f"verify passed; next: fill in the TODO lines (license, units), then "
                  f"`agentpkg publish {escape(str(result.folder))}`", soft_wrap=True)
