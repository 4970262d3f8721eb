"""`runtime lock stack.toml`: resolve and install every agent, write `stack.lock` beside the stack."""
from __future__ import annotations

from pathlib import Path

import typer

from agentpkg.client.cli.errors import err_console
from agentpkg.client.cli.options import RegistryOption, RequireSignedOption
from agentpkg.client.cli.output import console, print_json, safe_text
from agentpkg.manifests.errors import StackError
from agentpkg.runtime.cli.app import app


@app.command()
def lock(
    stack: Path = typer.Argument(..., help="the stack file"),
    json_out: bool = typer.Option(False, "--json", help="print the lock as JSON"),
    registry: RegistryOption = None,
    require_signed: RequireSignedOption = False,
    repin: bool = typer.Option(False, "--repin", help="accept the world's robot description for this stack although "
                                                      "it changed since an agent was trained on it (at your own "
                                                      "risk: docs/robots.md, 'Pinned descriptions')"),
) -> None:
    """Pin the exact version, sha256 and signer of every agent the stack uses, and the robot's description."""
    # imported here, not at the top: `runtime --help` imports every command module, and the
    # session brings the registry client, the worlds and onnxruntime
    from agentpkg.manifests.stack import load_stack
    from agentpkg.runtime import session
    from agentpkg.runtime.lock import lock_path, lock_summary, write_lock

    parsed, text = load_stack(stack)
    # every missing agent named at once
    agents = session.resolve_all(parsed, text, stack, use_lock=False, registry=registry, require_signed=require_signed)
    pins = session.lock_pins(parsed, stack, session.pin_agents(parsed, agents, registry, require_signed), repin=repin)
    if pins.problems:
        raise StackError(f"{stack}: the robot description differs from what the agents were trained on; "
                         f"{lock_path(stack).name} was not written:", problems=pins.problems,
                         hint="Retrain the agents on this description or restore the one they were trained on; "
                              f"`runtime lock {stack} --repin` accepts the change for this stack (docs/robots.md, "
                              "'Pinned descriptions').")
    path = write_lock(stack, text, agents, pins.robots)
    if json_out:
        print_json({"lock_file": str(path), "agents": lock_summary(agents),
                    "robots": {name: robot.model_dump() for name, robot in pins.robots.items()}, "notes": pins.notes})
        return
    for note in pins.notes:
        err_console.print(safe_text(note))
    for node, agent in agents.items():
        console.print(safe_text(f"{node}: {agent.name} {agent.version}  sha256 {agent.sha256[:16]}...  "
                                f"signer {agent.signer}"))
    for name, robot in pins.robots.items():
        console.print(safe_text(f"robot {name}: description sha256 {robot.sha256[:16]}..."
                                + (" (re-pinned)" if robot.accepted else "")))
    console.print(safe_text(f"wrote {path}"))
