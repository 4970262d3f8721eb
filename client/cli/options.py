"""Options shared by the commands that talk to a registry, defined once (like pip's `--index-url`)."""
from __future__ import annotations

from typing import Annotated, Callable, TypeVar

import typer

from agentpkg.manifests.numbers import parse_float, parse_int

RegistryOption = Annotated[str | None, typer.Option(
    "--registry", metavar="URL_OR_DIR",
    help="the registry for this command: an http(s):// URL or a registry folder (wins over "
         "AGENTPKG_REGISTRY and the default `agentpkg login` saved)")]

OfflineOption = Annotated[bool, typer.Option(
    "--offline", help="use only the local store and download cache, never a registry (or AGENTPKG_OFFLINE=1)")]

RequireSignedOption = Annotated[bool, typer.Option(
    "--require-signed",
    help="refuse agents that no key in trusted-keys.toml signed (or AGENTPKG_REQUIRE_SIGNED=1; docs/signing.md)")]


# Numbers: typer reads an `int` option with int() and a `float` one with float(), which take `1_0`,
# `nan` and `inf`; every number option parses with the one strict grammar of `manifests.numbers`
# instead (a usage error, exit 2, naming the option). `low`/`high` replace typer's min/max, which a
# parser turns off.
def whole_number(low: int | None = None, high: int | None = None) -> Callable[[str], int]:
    return _number_parser(parse_int, low, high)


def decimal_number(low: float | None = None, high: float | None = None) -> Callable[[str], float]:
    return _number_parser(parse_float, low, high)


Number = TypeVar("Number", int, float)


def _number_parser(parse: Callable[[object], Number], low: float | None, high: float | None) -> Callable[[str], Number]:
    def parsed(text: str | Number) -> Number:
        if isinstance(text, (int, float)) and not isinstance(text, bool):  # a default, already a number
            return text
        try:
            value = parse(text)
        except ValueError as error:
            raise typer.BadParameter(str(error)) from None
        if low is not None and value < low:
            raise typer.BadParameter(f"{text} is below the least allowed, {low:g}")
        if high is not None and value > high:
            raise typer.BadParameter(f"{text} is above the most allowed, {high:g}")
        return value
    return parsed
