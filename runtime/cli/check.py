"""`runtime check stack.toml`: every check before anything moves; every problem printed at once."""
from __future__ import annotations

from pathlib import Path

import typer

from client.cli.options import RegistryOption, RequireSignedOption
from client.cli.errors import err_console
from client.cli.output import console, print_json, safe_text
from runtime.cli.app import app


@app.command()
def check(
    stack: Path = typer.Argument(..., help="the stack file"),
    json_out: bool = typer.Option(False, "--json", help="print the result as JSON"),
    registry: RegistryOption = None,
    require_signed: RequireSignedOption = False,
    require_certified: bool = typer.Option(False, "--require-certified",
                                           help="refuse agents without a valid registry certificate that supports "
                                                "their claims (docs/certificates.md)"),
) -> None:
    """Check wiring, port types, embodiment, rates and the installed agents."""
    # imported here, not at the top: `runtime --help` imports every command module, and the
    # session brings the registry client, the worlds and onnxruntime
    from runtime import session

    loaded = session.load(stack, registry=registry, require_certified=require_certified,
                          require_signed=require_signed)
    session.check(loaded)
    if json_out:
        print_json({"ok": True, "stack": loaded.stack.name, "lock": loaded.lock, "used_lock": loaded.used_lock,
                    "notes": loaded.notes})
        return
    for note in loaded.notes:
        err_console.print(safe_text(note))
    nodes = ", ".join(f"{n} ({a.name} {a.version}, {a.signer if a.signer == 'unsigned' else 'signed by ' + a.signer})"
                      for n, a in loaded.agents.items())
    console.print("[green]ok[/green] " + safe_text(f"{loaded.stack.name}: {len(loaded.stack.wires)} wires, "
                  f"{len(loaded.built.nodes) + 1} nodes fit together{'; agents: ' + nodes if nodes else ''}"))
