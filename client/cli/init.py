"""`agentpkg init DIR`: a new agent folder (agent.toml and a card skeleton) from a Gymnasium env or spaces.

    agentpkg init my_pendulum --env Pendulum-v1
    agentpkg init my_agent --observation box:3 --action box:1 --range -2,2 --env MyEnv-v0
    agentpkg init my_corridor --env my_envs:Corridor-v0          # import my_envs (it registers Corridor-v0)
    agentpkg init my_corridor --env-entry-point my_envs:Corridor  # an env registered nowhere
    agentpkg init my_dict --observation pos=box:3 --observation cell=discrete:9 --action discrete:4 --env Grid-v0

The ports are inferred from the spaces (client/spaces.py); what only the author knows (units,
frames, description, license, the rate where the env gives none) is written with a `# TODO`
comment. An agent for a Gymnasium environment declares `[environment]`; `[embodiment]` only with
`--robot NAME --joints ...`.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

from agentpkg.client.cli.app import app
from agentpkg.client.cli.options import decimal_number
from agentpkg.client.cli.output import console, print_json
from agentpkg.manifests.errors import ConfigError, ManifestError

if TYPE_CHECKING:
    from gymnasium.spaces import Space

    from agentpkg.manifests.manifest import AgentManifest

# gymnasium, the space rules and the manifest models are imported inside the functions below, not
# here: `--help` and every other command import this module, and they would slow each start-up.
# client.spaces.SPACE_GRAMMAR for the help text (tests/test_cli_startup.py checks that they agree)
SPACE_GRAMMAR = ("box:SHAPE[:LOW,HIGH] (SHAPE = 3 or 2x3; e.g. box:3, box:1:-2,2), discrete:N, "
                 "multibinary:N, multidiscrete:N1,N2")

DEFAULT_RATE_HZ = 10.0
CARD_FILE = "README.md"
UNIT_TODO = ('TODO: choose the unit (m, rad, rad/s, N, ...; "1" = dimensionless); '
             'add frame = "..." if these are coordinates')
TYPE_TODO = "TODO: or a specific type (position3d, joint_velocities, ...): see docs/manifest.md"


def _observation_space(specs: list[str]) -> Space:
    """One `--observation SPACE`, or several `--observation NAME=SPACE` making a Dict."""
    from gymnasium import spaces as gym_spaces

    from agentpkg.client.spaces import parse_space

    named = [s.partition("=") for s in specs]
    if len(specs) == 1 and not named[0][1]:
        return parse_space(specs[0])
    if not all(sep and key for key, sep, _ in named):
        raise ManifestError("several --observation options make a Dict observation: name each one "
                            "(--observation pos=box:3 --observation cell=discrete:9)")
    keys = [key for key, _, _ in named]
    if len(set(keys)) != len(keys):
        raise ManifestError(f"--observation names repeat: {', '.join(sorted({k for k in keys if keys.count(k) > 1}))}")
    return gym_spaces.Dict({key: parse_space(value) for key, _, value in named})


def _check_robot_name(robot: str) -> None:
    from agentpkg.manifests.identifiers import check_reference, show

    try:
        check_reference(robot, "robot name")
    except ValueError as error:
        raise ConfigError(f"--robot '{show(robot)}': an agent names the robot it drives, never a file ({error})",
                          hint="Give the robot's name as `runtime robot list` shows it; a robot of your own is a "
                               "folder <name>/robot.toml in ~/.agentpkg/robots (docs/robots.md).") from None


def build_manifest(folder: Path, *, env: str | None, observation: list[str], action: str | None,
                   action_range: str | None, name: str | None, level: str, rate: float | None,
                   robot: str | None, joints: str | None, env_entry_point: str | None = None
                   ) -> tuple[str, AgentManifest]:
    """(agent.toml text, manifest) for `init`; nothing is written here."""
    from agentpkg.client.environments import as_table, describe, env_facts, environment_option
    from agentpkg.client.export.scaffold import Comments, chosen_name, default_author, manifest_text
    from agentpkg.client.spaces import parse_space, ports_for_spaces
    from agentpkg.manifests.kinds import DEFAULT_KIND
    from agentpkg.manifests.manifest import MANIFEST_FILE

    explicit = bool(observation) or action is not None
    if explicit and not (observation and action):
        raise ManifestError("give both --observation and --action (or --env alone to read them from the environment)",
                            hint=f"Spaces are written {SPACE_GRAMMAR}.")
    environment = environment_option(env, env_entry_point)
    if not explicit and environment is None:
        raise ManifestError("give --env ENV_ID (e.g. Pendulum-v1) or the spaces (--observation box:3 --action box:1)",
                            hint=f"Spaces are written {SPACE_GRAMMAR}.")
    if action_range is not None and not explicit:
        raise ManifestError("--range bounds an explicit --action box: with --env the environment gives the bounds")
    if (robot is None) != (joints is None):
        raise ManifestError("--robot and --joints go together: the robot's name and its joints in order "
                            "(--robot ur5e --joints shoulder_pan_joint,shoulder_lift_joint,...)")
    if robot is not None:
        _check_robot_name(robot)
    if level == "low" and environment is None and robot is None:
        raise ManifestError("a low-level agent acts in an environment or drives a robot: give --env ENV_ID "
                            "or --robot NAME --joints ...")
    fps: float | None = None
    if action is not None:  # explicit: --observation too (checked above)
        obs_space, act_space = _observation_space(observation), parse_space(action, action_range)
        env_note = "recorded as given (the environment was not made: the spaces come from the command line)"
    elif environment is not None:  # read from the environment (the one case left)
        facts = env_facts(environment)
        obs_space, act_space, environment, fps = (facts.observation_space, facts.action_space, facts.environment,
                                                  facts.render_fps)
        env_note = "made with gymnasium.make to read its spaces"
    env_id = describe(environment) if environment is not None else None
    ports, inputs, transform = ports_for_spaces(obs_space, act_space)
    action_port = ports[-1]
    name = chosen_name(folder, name)
    where = f"the environment {env_id}" if env_id else f"the robot {robot}"
    data: dict = {
        "kind": DEFAULT_KIND, "name": name, "version": "0.1.0", "level": level,
        "description": f"An agent for {where}.", "license": "UNLICENSED", "authors": [default_author()],
        "tags": [], "files": [CARD_FILE],
        "rate": {"hz": rate or fps or DEFAULT_RATE_HZ, "tolerance": 0.05, "mode": "periodic"},
    }
    if environment is not None:
        data["environment"] = as_table(environment)
    if robot and joints is not None:  # they go together (checked above)
        joint_list = [j.strip() for j in joints.split(",") if j.strip()]
        data["embodiment"] = {"robot": robot, "joints": joint_list, "dof": len(joint_list)}
    data["policy"] = {"file": "policy.onnx", "output": "logits" if transform == "argmax" else "action",
                      "action": action_port["name"], "transform": transform, "inputs": inputs}
    data["ports"] = ports
    comments: Comments = {
        ("kind",): "an agent: a policy with typed ports (docs/manifest.md)",
        ("name",): "from the folder name",
        ("description",): "TODO: one sentence: what the agent does, how well",
        ("license",): "TODO: choose a license (an SPDX id, e.g. Apache-2.0 or MIT)",
        ("authors",): "TODO: who made it",
        ("tags",): "TODO: words to find it by (agentpkg search)",
        ("rate", "hz"): (f"{data['rate']['hz']:g} Hz as given" if rate else
                         "the environment's metadata['render_fps']" if fps else
                         f"TODO: the rate the agent acts at (the environment gives no render_fps; "
                         f"{DEFAULT_RATE_HZ:g} is a placeholder)"),
        ("policy", "file"): "written by `agentpkg export MODEL DIR`",
        ("policy", "transform"): ("argmax over the policy's n scores gives the action" if transform == "argmax"
                                  else "the graph outputs the action in environment units"),
    }
    if env_id:
        comments[("environment", "id")] = env_note
    for i, port in enumerate(ports):
        if port["type"] == "vector":  # index / discrete_action ports are counts: dimensionless by type
            comments[("ports", i, "unit")] = UNIT_TODO
            comments[("ports", i, "type")] = TYPE_TODO
            if "range" in port:
                comments[("ports", i, "range")] = "the space's bounds"
            else:
                comments[("ports", i)] = "unbounded in the environment: add range = [low, high] where you know it"
    header = [f"agent.toml for {name}, written by `agentpkg init` from "
              + (f"{env_id}" if not explicit else "the spaces on the command line") + ".",
              "Lines marked TODO are yours to choose; docs/manifest.md explains every field.",
              "Next: train, then `agentpkg export MODEL.zip DIR` writes policy.onnx and fills [training];",
              "`agentpkg verify DIR` checks the folder."]
    return manifest_text(data, comments, header, f"{folder}/{MANIFEST_FILE}")


def card_skeleton(manifest) -> str:
    from agentpkg.client.environments import env_options
    from agentpkg.client.export.scaffold import card_text

    env = manifest.environment
    return card_text(manifest, sections={
        "What it does": "TODO: the task, what the agent was trained for, how well it does it.",
        "Training": "TODO: algorithm, steps, hardware. `agentpkg export` writes these facts into agent.toml "
                    "(`[training]`).",
        "Evaluation": (f"TODO: `agentpkg eval DIR {env_options(env)} --episodes 20 --write` records the mean return "
                       "as an `[[evaluation]]` entry." if env else "TODO: how it was evaluated, and the results."),
        "Limitations": "TODO: where it fails, what it was not trained for.",
    })


@app.command()
def init(
    folder: Path = typer.Argument(..., help="the new agent folder (created if missing)"),
    env: str | None = typer.Option(None, "--env", help="a Gymnasium id (e.g. Pendulum-v1, or MODULE:EnvId to "
                                   "import MODULE first): its spaces and rate"),
    env_entry_point: str | None = typer.Option(None, "--env-entry-point", help="MODULE:Class, an environment "
                                               "registered nowhere: its spaces and rate"),
    observation: list[str] = typer.Option(
        [], "--observation", help=f"the observation space ({SPACE_GRAMMAR}); repeat as NAME=SPACE for a Dict"),
    action: str | None = typer.Option(None, "--action", help="the action space: box:N[:LOW,HIGH] or discrete:N"),
    action_range: str | None = typer.Option(None, "--range", help="the action's bounds LOW,HIGH (e.g. -2,2)"),
    name: str | None = typer.Option(None, "--name", help="the agent's name (default: from the folder name)"),
    level: str = typer.Option("low", "--level", help="low (acts on the environment) or high (gives goals)"),
    rate: float | None = typer.Option(None, "--rate", parser=decimal_number(), help="the control rate in Hz (default: the env's render_fps)"),
    robot: str | None = typer.Option(None, "--robot", help="the robot it drives ([embodiment]); with --joints"),
    joints: str | None = typer.Option(None, "--joints", help="the robot's joints in order, comma-separated"),
    force: bool = typer.Option(False, "--force", help="overwrite an existing agent.toml and README.md"),
    json_out: bool = typer.Option(False, "--json", help="print the result as JSON"),
) -> None:
    """Start an agent folder: agent.toml with ports from the spaces, and a card skeleton."""
    from agentpkg.manifests.manifest import MANIFEST_FILE
    from agentpkg.manifests.package_io.files import write_atomic

    if level not in ("low", "high"):
        raise ConfigError(f"--level {level}: choose low or high")
    if rate is not None and not rate > 0:
        raise ConfigError(f"--rate {rate}: a rate is a positive number of Hz")
    target = folder / MANIFEST_FILE
    if target.exists() and not force:
        raise ConfigError(f"{target} already exists; init does not overwrite it",
                          hint="Pass --force to replace it (and README.md), or init another folder.")
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"{folder} exists and is not a folder")
    text, manifest = build_manifest(folder, env=env, observation=observation, action=action,
                                    action_range=action_range, name=name, level=level, rate=rate,
                                    robot=robot, joints=joints, env_entry_point=env_entry_point)
    write_atomic(target, text.encode())
    card = folder / CARD_FILE
    wrote_card = force or not card.exists()
    if wrote_card:
        write_atomic(card, card_skeleton(manifest).encode())
    if json_out:
        print_json({"folder": str(folder), "manifest": str(target), "card": str(card) if wrote_card else None,
                    "name": manifest.name, "ports": [p.model_dump(mode="json", exclude_none=True)
                                                      for p in manifest.ports]})
        return
    console.print(f"wrote {target} ({manifest.name}, {len(manifest.ports)} ports)"
                  + (f" and {card}" if wrote_card else f"; kept the existing {card}"))
    console.print("next: fill in the TODO lines, train, then `agentpkg export MODEL.zip "
                  f"{folder}` writes policy.onnx; `agentpkg verify {folder}` checks it", soft_wrap=True)
