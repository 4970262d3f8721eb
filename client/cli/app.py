"""The `agentpkg` console script: one typer app; each command lives in its own module here."""
from __future__ import annotations

import sys

from agentpkg.client.cli.errors import import_commands, new_app, run_app

app = new_app("agentpkg", "Package, publish, install and inspect reinforcement-learning agents.")

# Command modules register themselves on `app` when imported (one verb per file).
COMMANDS = [
    "pack", "verify", "info", "publish", "install", "search", "list", "yank", "login",
    "token", "serve", "gc", "eval", "init", "export", "key", "certify", "tree", "uninstall",
]


def _register(argv: list[str] | None = None) -> None:
    """All commands; with `argv`, only the one it runs (see `import_commands`)."""
    import_commands("agentpkg.client.cli", COMMANDS, argv)


def main() -> None:
    _register(sys.argv[1:])
    run_app(app)
