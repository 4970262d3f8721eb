"""`runtime check stack.toml`: every check before anything moves; every problem printed at once."""
from __future__ import annotations

from pathlib import Path

import typer

from agentpkg.client.cli.errors import err_console
from agentpkg.client.cli.options import RegistryOption, RequireSignedOption
from agentpkg.client.cli.output import console, print_json, safe_text
from agentpkg.manifests.errors import ConfigError
from agentpkg.runtime.cli.app import app


@app.command()
def check(
    stack: Path = typer.Argument(..., help="the stack file, or a composite: NAME[@REQ] (installed with what it pins)"),
    json_out: bool = typer.Option(False, "--json", help="print the result as JSON"),
    registry: RegistryOption = None,
    require_signed: RequireSignedOption = False,
    require_certified: bool = typer.Option(False, "--require-certified",
                                           help="refuse agents without a valid registry certificate that supports "
                                                "their claims (docs/certificates.md)"),
    trials_file: Path | None = typer.Option(None, "--trials", help="also check these trials against the goal kinds "
                                                                   "the stack's high level solves"),
    from_report: Path | None = typer.Option(None, "--from-report", help="also check a run report's trials"),
) -> None:
    """Check wiring, port types, embodiment, rates and the installed agents (and trials, if given)."""
    # imported here, not at the top: `runtime --help` imports every command module, and the
    # session brings the registry client, the worlds and onnxruntime
    from agentpkg.runtime import goal_kinds, session
    from agentpkg.runtime.composite import stack_path

    stack = stack_path(stack, registry, require_signed)

    trials, source = None, str(trials_file or from_report)
    if trials_file and from_report:
        raise ConfigError("give --trials FILE or --from-report REPORT, not both")
    if trials_file:
        from agentpkg.runtime.trials import trials_from_file

        trials = trials_from_file(trials_file)
    elif from_report:
        from agentpkg.runtime.report import read_report_run

        trials = read_report_run(from_report, stack)[0]
    loaded = session.load(stack, registry=registry, require_certified=require_certified,
                          require_signed=require_signed)
    try:
        session.check(loaded)
        if trials is not None:
            goal_kinds.check_trials(trials, loaded.agents, source)
    finally:
        loaded.built.close()
    kinds = goal_kinds.solvable(goal_kinds.declarations(loaded.agents))
    if json_out:
        print_json({"ok": True, "stack": loaded.stack.name, "lock": loaded.lock, "used_lock": loaded.used_lock,
                    "notes": loaded.notes, "goal_kinds": list(kinds),
                    **({"trials": len(trials)} if trials is not None else {})})
        return
    for note in loaded.notes:
        err_console.print(safe_text(note))
    nodes = ", ".join(f"{n} ({a.name} {a.version}, {a.signer if a.signer == 'unsigned' else 'signed by ' + a.signer})"
                      for n, a in loaded.agents.items())
    console.print("[green]ok[/green] " + safe_text(f"{loaded.stack.name}: {len(loaded.stack.wires)} wires, "
                  f"{len(loaded.built.nodes) + 1} nodes fit together{'; agents: ' + nodes if nodes else ''}"))
    if trials is not None:
        console.print(safe_text(f"{len(trials)} trial{'s' if len(trials) != 1 else ''} in {source}: every goal "
                                f"of a kind the stack solves ({', '.join(kinds)})"))
