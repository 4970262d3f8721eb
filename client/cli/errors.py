"""Turns exceptions into what a user sees: one clear paragraph and a non-zero exit, no traceback.

The traceback is shown only with `AGENTPKG_DEBUG=1`. Both console scripts (`agentpkg`, `runtime`)
are made by `new_app` (`-h`/`--help` everywhere, `--version`) and run through `run_app`.
"""
from __future__ import annotations

import importlib
import sys
from typing import Any, Callable

import typer
from rich.console import Console

from agentpkg.client.cli.output import safe_text
from agentpkg.manifests.errors import AgentpkgError

err_console = Console(stderr=True, highlight=False, soft_wrap=True)

DISTRIBUTION = "agentpkg"
HELP_OPTIONS = ["-h", "--help"]


def debug_enabled() -> bool:
    # pydantic-settings is imported only when there is an error to report: `--help` and `--version`
    # never read the settings
    from agentpkg.client.settings import debug_enabled as enabled

    return enabled()


def report_error(error: AgentpkgError) -> None:
    # an error message can echo package or server text (a description, a name): shown as text
    err_console.print(f"[bold red]error:[/bold red] {safe_text(str(error), multiline=True)}")


def import_commands(package: str, names: list[str], argv: list[str] | None = None) -> None:
    """Imports `package.<name>` for each command module that exists; each registers itself on the app.

    With `argv` (the command line after the program name) naming one of the commands first, only
    that command's module is imported: typer builds every registered command's parameters when it
    runs, so a start-up (`agentpkg list`) pays for the commands it runs, not for all of them.
    Anything else (`--help`, no command, a misspelt one for click's did-you-mean) imports them all.
    """
    import importlib.util

    if argv and argv[0] in names:
        names = [argv[0]]
    for name in names:
        if importlib.util.find_spec(f"{package}.{name}") is not None:
            importlib.import_module(f"{package}.{name}")


def package_version() -> str:
    from importlib.metadata import PackageNotFoundError  # only for --version
    from importlib.metadata import version as dist_version

    try:
        return dist_version(DISTRIBUTION)
    except PackageNotFoundError:  # running from a source tree that was never installed
        return "unknown"


def new_app(name: str, help: str) -> typer.Typer:
    """A typer app with the options every console script shares: `-h`/`--help` and `--version`."""
    app = typer.Typer(name=name, help=help, no_args_is_help=True, add_completion=False,
                      pretty_exceptions_enable=False, context_settings={"help_option_names": HELP_OPTIONS})

    def show_version(value: bool) -> None:
        if value:
            typer.echo(f"{name} {package_version()}")
            raise typer.Exit()

    @app.callback()
    def _options(version: bool = typer.Option(False, "--version", is_eager=True, callback=show_version,
                                              help="print the version and exit")) -> None:
        pass

    return app


def _click_exception_classes() -> tuple[tuple[type[Any], ...], tuple[type[Any], ...], tuple[type[Any], ...]]:
    """(ClickException, Exit, Abort) classes of every click the installed typer can raise.

    typer >= 0.2x bundles its own copy of click (`typer._click`, exits and aborts in
    `typer.exceptions`) whose classes are not standalone click's; older typer raises click's own.
    Checking only one of them turned every usage error into an "internal error".
    """
    shown: list[type[Any]] = []  # found by name: exceptions with click's attributes (show, exit_code)
    exits: list[type[Any]] = [typer.Exit]
    aborts: list[type[Any]] = [typer.Abort]
    for module_name in ("typer._click.exceptions", "click.exceptions"):
        try:
            module = importlib.import_module(module_name)
        except ImportError:
            continue
        for found, attribute in ((shown, "ClickException"), (exits, "Exit"), (aborts, "Abort")):
            if isinstance(getattr(module, attribute, None), type):
                found.append(getattr(module, attribute))
    return tuple(shown), tuple(exits), tuple(aborts)


def run_app(app: Callable[..., object]) -> None:
    """Runs a typer app; user errors become one paragraph and exit status 1, usage errors status 2."""
    shown, exits, aborts = _click_exception_classes()
    try:
        status = app(standalone_mode=False)
    except AgentpkgError as error:
        if debug_enabled():  # never raises, even when other settings are bad
            raise
        report_error(error)
        sys.exit(1)
    except KeyboardInterrupt:
        err_console.print("interrupted")
        sys.exit(130)
    except SystemExit:
        raise
    except exits as error:
        sys.exit(error.exit_code)
    except shown as error:  # usage errors: the usage line, "Error: ...", click's did-you-mean; status 2
        error.show()
        sys.exit(error.exit_code)
    except aborts:
        err_console.print("aborted")
        sys.exit(1)
    except Exception as error:
        if debug_enabled():  # never raises, even when other settings are bad
            raise
        err_console.print(
            f"[bold red]internal error:[/bold red] {safe_text(type(error).__name__)}: {safe_text(str(error))}\n"
            "This is a bug in agentpkg. Run again with AGENTPKG_DEBUG=1 for the traceback and report it."
        )
        sys.exit(2)
    # without standalone mode click returns an `Exit`'s code (e.g. `typer.Exit(1)` from a command)
    if isinstance(status, int) and not isinstance(status, bool) and status != 0:
        sys.exit(status)
