"""Turns exceptions into what a user sees: one clear paragraph and a non-zero exit, no traceback.

The traceback is shown only with `AGENTPKG_DEBUG=1`. Both console scripts (`agentpkg`, `runtime`)
run their typer apps through `run_app`.
"""
from __future__ import annotations

import sys
from typing import Callable

from rich.console import Console
from rich.markup import escape

from client.settings import get_settings
from manifests.errors import AgentpkgError

err_console = Console(stderr=True, highlight=False, soft_wrap=True)


def report_error(error: AgentpkgError) -> None:
    err_console.print(f"[bold red]error:[/bold red] {escape(str(error))}")


def import_commands(package: str, names: list[str]) -> None:
    """Imports `package.<name>` for each command module that exists; each registers itself on the app."""
    import importlib
    import importlib.util

    for name in names:
        if importlib.util.find_spec(f"{package}.{name}") is not None:
            importlib.import_module(f"{package}.{name}")


def run_app(app: Callable[..., object]) -> None:
    """Runs a typer app; user errors become one paragraph and exit status 1."""
    try:
        app(standalone_mode=False)
    except AgentpkgError as error:
        if get_settings().debug:
            raise
        report_error(error)
        sys.exit(1)
    except KeyboardInterrupt:
        err_console.print("interrupted")
        sys.exit(130)
    except SystemExit:
        raise
    except Exception as error:  # click's own usage errors arrive here
        import click

        if isinstance(error, click.exceptions.Exit):
            sys.exit(error.exit_code)
        if isinstance(error, click.ClickException):
            error.show()
            sys.exit(error.exit_code)
        if isinstance(error, click.exceptions.Abort):
            err_console.print("aborted")
            sys.exit(1)
        if get_settings().debug:
            raise
        err_console.print(
            f"[bold red]internal error:[/bold red] {escape(type(error).__name__)}: {escape(str(error))}\n"
            "This is a bug in agentpkg. Run again with AGENTPKG_DEBUG=1 for the traceback and report it."
        )
        sys.exit(2)
