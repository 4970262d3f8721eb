"""Composites at run time: a stack package packed from a stack file (`pack`) and expanded back into
its nodes inside an embedding stack (`expand`), with every wire across the boundary checked.

The data model (the `[package]` and `[[expose]]` tables, `composite.toml`, the verification of a
stack package) is `manifests/composite.py`; installing a composite with everything it pins is
`client/dependencies.py`. docs/composites.md is the user's guide.
"""
from __future__ import annotations

from pathlib import Path


def stack_path(given: Path, registry: str | None = None, require_signed: bool = False) -> Path:
    """A stack file as given; or, for `NAME[@REQ]` that names no file, the installed composite's stack
    file (`runtime run panda_stacker@^1`): installed with everything it pins, run with its own lock."""
    if given.exists() or given.suffix == ".toml" or "/" in str(given):
        return given  # a path (a missing one is said by the stack loader)
    from agentpkg.client.dependencies import install_closure
    from agentpkg.client.registry import open_registry
    from agentpkg.manifests.composite import STACK_FILE, STACK_KIND
    from agentpkg.manifests.errors import ManifestError, StackError
    from agentpkg.manifests.semver import Requirement

    try:
        Requirement.parse(str(given))
    except ManifestError:
        raise StackError(f"{given}: no such stack file, nor a package requirement (NAME or NAME@REQ)",
                         hint="Give a stack.toml, or a composite's name: runtime run panda_stacker@^1.") from None
    with open_registry(registry=registry) as opened:
        root = install_closure(opened, str(given), require_signed=require_signed or None).root
    if root.kind != STACK_KIND:
        raise StackError(f"{root.name} {root.version} is an agent, not a stack: runtime runs a stack file or a "
                         "composite", hint="Write a stack file that uses the agent (docs/runtime.md).")
    return Path(root.path) / STACK_FILE
