"""The `runtime` console script: one typer app; each command lives in its own module here."""
from __future__ import annotations

import typer

from client.cli.errors import import_commands, run_app

app = typer.Typer(
    name="runtime",
    help="Check, lock and run stacks of agents and logic nodes; evaluate reach agents.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# Command modules register themselves on `app` when imported (one verb per file).
COMMANDS = ["reach", "check", "lock", "run", "node"]


def _register() -> None:
    import_commands("runtime.cli", COMMANDS)


def main() -> None:
    _register()
    run_app(app)
