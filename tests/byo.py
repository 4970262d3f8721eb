"""What the bring-your-own-policy tests share: the real CLI as a function, and models trained once per module."""
from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from typer.testing import CliRunner

from agentpkg.client.cli import app as cli_app

cli_app._register()
RUNNER = CliRunner()
T = TypeVar("T")


def cli(*args) -> str:
    """`agentpkg ARGS...` through typer's runner; its stdout, or a failed assertion with what it said."""
    result = RUNNER.invoke(cli_app.app, [str(a) for a in args])
    assert result.exit_code == 0, f"agentpkg {' '.join(map(str, args))}: {result.output} {result.exception!r}"
    return result.stdout


def trained_once(tmp_path_factory, make: Callable[[str, object], T]) -> Callable[[str], T]:
    """`get(case)`: `make(case, folder)` on first use, then the same object (torch on one thread: the
    machine is shared)."""
    import torch

    torch.set_num_threads(1)
    folder = tmp_path_factory.mktemp("models")
    cache: dict[str, T] = {}

    def get(case: str) -> T:
        if case not in cache:
            cache[case] = make(case, folder)
        return cache[case]

    return get
