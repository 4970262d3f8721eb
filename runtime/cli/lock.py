"""`runtime lock stack.toml`: resolve and install every agent, write `stack.lock` beside the stack."""
from __future__ import annotations

from pathlib import Path

import typer

from client.cli.options import RegistryOption, RequireSignedOption
from client.cli.output import console, print_json, safe_text
from runtime.cli.app import app


@app.command()
def lock(
    stack: Path = typer.Argument(..., help="the stack file"),
    json_out: bool = typer.Option(False, "--json", help="print the lock as JSON"),
    registry: RegistryOption = None,
    require_signed: RequireSignedOption = False,
) -> None:
    """Pin the exact version, sha256 and signer of every agent the stack uses."""
    # imported here, not at the top: `runtime --help` imports every command module, and the
    # session brings the registry client, the worlds and onnxruntime
    from manifests.stack import load_stack
    from runtime import session
    from runtime.lock import lock_summary, write_lock

    parsed, text = load_stack(stack)
    # every missing agent named at once
    agents = session.resolve_all(parsed, text, stack, use_lock=False, registry=registry, require_signed=require_signed)
    path = write_lock(stack, text, agents)
    if json_out:
        print_json({"lock_file": str(path), "agents": lock_summary(agents)})
        return
    for node, agent in agents.items():
        console.print(safe_text(f"{node}: {agent.name} {agent.version}  sha256 {agent.sha256[:16]}...  "
                                f"signer {agent.signer}"))
    console.print(safe_text(f"wrote {path}"))
