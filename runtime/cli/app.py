"""The `runtime` console script: one typer app; each command lives in its own module here."""
from __future__ import annotations

import sys

from agentpkg.client.cli.errors import import_commands, new_app, run_app

app = new_app("runtime", "Check, lock and run stacks of agents and logic nodes; evaluate reach agents.")

# Command modules register themselves on `app` when imported (one verb per file).
COMMANDS = ["reach", "check", "lock", "run", "perturb", "calibrate", "node", "robot", "ros2"]


def _register(argv: list[str] | None = None) -> None:
    """All commands; with `argv`, only the one it runs (see `import_commands`)."""
    import_commands("agentpkg.runtime.cli", COMMANDS, argv)


def main() -> None:
    _register(sys.argv[1:])
    run_app(app)
