"""`runtime reach`: evaluate a low-level reach node (an agent or the IK module) in PyBullet physics.

    runtime reach --robot NAME --low agents/low_reach_NAME --episodes 200 --report NAME.json
    runtime reach --robot path/to/robot.toml --low ik

ROBOT is a robot name (`runtime robot list`) or a robot.toml (docs/robots.md).

AGENT is an agent folder, an `.agent` archive, or a requirement (`name`, `name@version`,
`name@^1`) that is resolved and installed from the registry as `runtime run` resolves a stack's
agents (`--registry`, else AGENTPKG_REGISTRY, else the default; offline, the installed or cached
versions). The report is JSON: robot, low, episodes, within_5mm, within_10mm (fractions
of goals within that distance at the end of the episode), median_time_s (first time within 5 mm,
over the reached goals) and failures (goal and final distance of each miss).
"""
from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Optional

import typer

from agentpkg.client.cli.options import RegistryOption, RequireSignedOption, whole_number
from agentpkg.client.cli.output import safe_text
from agentpkg.client.cli.output_paths import check_outputs
from agentpkg.manifests.errors import AgentpkgError, ConfigError, InterfaceMismatch
from agentpkg.runtime.cli.app import app


def _registry_folder(spec: str, registry: str | None, require_signed: bool, option: str = "--low") -> Path:
    """The installed folder of the agent `spec` requires: resolved and installed as `runtime run` does
    (`runtime.lock.resolve_agents`), with the registry's own messages, prefixed by where it was asked."""
    from agentpkg.client.registry import open_registry

    if "/" in spec or "\\" in spec or spec.endswith((".agent", ".toml")):
        raise ConfigError(f"{option} '{safe_text(spec, markup=False)}': no such agent folder or .agent archive",
                          hint="Give an agent folder, an .agent archive, an agent name from the registry "
                               "(`agentpkg search`), or 'ik'.")
    try:
        with open_registry(registry=registry) as opened:
            return Path(opened.install(spec, require_signed=require_signed or None).path)
    except AgentpkgError as error:
        error.message = f"{option} '{safe_text(spec, markup=False)}': {error.message}"
        raise


def agent_folder(spec: str, workdir: Path, registry: str | None = None, require_signed: bool = False,
                 option: str = "--low") -> Path:
    """The folder of the agent `spec` names: an agent folder, an .agent archive (extracted into `workdir`)
    or a requirement installed from the registry (`_registry_folder`); `option` is how messages name it."""
    from agentpkg.client.package import extract_files, load_package

    path = Path(spec)
    if path.is_dir():
        return path
    if path.is_file():
        return extract_files(load_package(path).files, workdir / "agent")
    return _registry_folder(spec, registry, require_signed, option)


def load_reach_node(low: str, robot: str, workdir: Path, registry: str | None = None, require_signed: bool = False):
    """The node `--low` names, checked against `--robot`: (node, label)."""
    from agentpkg.runtime.robots import get_robot

    model = get_robot(robot)
    if low == "ik":
        from agentpkg.runtime.logic.ik import IKController

        return IKController(model), "ik"
    from agentpkg.manifests.manifest import load_manifest
    from agentpkg.runtime.robots.reach_policy import ReachPolicy

    folder = agent_folder(low, workdir, registry, require_signed)
    manifest = load_manifest(folder / "agent.toml")
    if manifest.level != "low" or manifest.embodiment is None:
        raise InterfaceMismatch(f"--low {low}: '{manifest.name}' is a {manifest.level}-level agent without an embodiment, not a reach agent.")
    if manifest.embodiment.robot != model.name:
        raise InterfaceMismatch(
            f"--low {low}: '{manifest.name}' drives a {manifest.embodiment.robot} "
            f"({manifest.embodiment.dof} joints), but --robot is {model.name} ({model.dof} joints).",
            hint=f"Use --robot {manifest.embodiment.robot}, or a reach agent built for the {model.name}.",
        )
    if list(manifest.embodiment.joints) != list(model.arm_joints):
        raise InterfaceMismatch(
            f"--low {low}: joints {manifest.embodiment.joints} differ from the {model.name} model's {list(model.arm_joints)}."
        )
    return ReachPolicy.from_manifest(folder, manifest, model), f"{manifest.name}@{manifest.version}"


@app.command()
def reach(
    robot: str = typer.Option(..., "--robot", help="a robot name (`runtime robot list`) or a robot.toml"),
    low: str = typer.Option(..., "--low", help="an agent folder, .agent archive, agent name[@version] from the "
                                               "registry (installed as `runtime run` does), or 'ik'"),
    episodes: int = typer.Option(200, "--episodes", parser=whole_number(), help="random goals in the stacking region"),
    seed: int = typer.Option(0, "--seed", parser=whole_number()),
    report: Optional[Path] = typer.Option(None, "--report", help="write the JSON report here (default: print it)"),
    registry: RegistryOption = None,
    require_signed: RequireSignedOption = False,
) -> None:
    """Run a reach node on random goals in PyBullet and report how many it reaches within 5 / 10 mm."""
    from agentpkg.runtime.robots import get_robot
    from agentpkg.runtime.robots.reach_eval import evaluate_reach

    outputs = check_outputs({"--report": report})
    if episodes < 1:
        raise AgentpkgError(f"--episodes must be at least 1, not {episodes}.")
    model = get_robot(robot)
    with tempfile.TemporaryDirectory(prefix="runtime-reach-") as tmp:
        node, label = load_reach_node(low, robot, Path(tmp), registry, require_signed)
        result = evaluate_reach(node, model, episodes=episodes, seed=seed)
    result = {"robot": model.name, "low": label, **{k: v for k, v in result.items() if k != "robot"}}
    give_report(result, report, outputs, f"{label} on {model.name}: {episodes} goals")


def give_report(result: dict, report: Path | None, outputs, what: str) -> None:
    """A reach report: printed as JSON, or written to `report` (atomically) with a one-line summary
    starting with `what` (`runtime reach` and `runtime ros2 reach` alike)."""
    text = json.dumps(result, indent=1)
    if report is None:
        typer.echo(text)
        return
    from agentpkg.manifests.package_io.files import write_atomic

    outputs.create_folders(lambda line: typer.echo(safe_text(line, markup=False), err=True))
    write_atomic(report, (text + "\n").encode())
    median = "n/a" if result["median_time_s"] is None else f"{result['median_time_s']:.3f} s"
    typer.echo(f"{safe_text(what, markup=False)}, within 5 mm {result['within_5mm']:.3f}, "
               f"within 10 mm {result['within_10mm']:.3f}, median time {median}; report: {report}")
