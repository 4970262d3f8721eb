"""`agentpkg tree NAME[@REQ]`: a package and, for a composite, everything it pins, as a tree."""
from __future__ import annotations

import typer

from agentpkg.client.cli.app import app
from agentpkg.client.cli.options import RegistryOption
from agentpkg.client.cli.output import console, print_json, safe_text


def tree_lines(tree, depth: int = 0) -> list[str]:
    """The tree as indented lines: `name version (kind)  [for node N]  [yanked]`."""
    kind = "" if tree.kind == "agent" else f" ({tree.kind})"
    node = f"  for node {tree.node}" if tree.node else ""
    yanked = "  YANKED" if tree.yanked else ""
    lines = [f"{'    ' * depth}{'└── ' if depth else ''}{tree.name} {tree.version}{kind}  "
             f"sha256 {tree.sha256[:12]}...{node}{yanked}"]
    for child in tree.children:
        lines += tree_lines(child, depth + 1)
    return lines


def tree_dict(tree) -> dict:
    return {"name": tree.name, "version": tree.version, "kind": tree.kind, "sha256": tree.sha256, "node": tree.node,
            "yanked": tree.yanked, "dependencies": [tree_dict(child) for child in tree.children]}


def print_tree(tree) -> None:
    for line in tree_lines(tree):
        console.print(safe_text(line, markup=False), markup=False, highlight=False, soft_wrap=True)


@app.command()
def tree(
    ref: str = typer.Argument(..., help="NAME or NAME@REQ: an agent or a composite"),
    installed: bool = typer.Option(False, "--installed", help="read the tree from the local store, not the registry"),
    json_out: bool = typer.Option(False, "--json", help="print the tree as JSON"),
    registry: RegistryOption = None,
) -> None:
    """Show a package's dependency tree: a composite's pinned agents and composites, recursively."""
    from agentpkg.client import dependencies, store
    from agentpkg.manifests.errors import NotFound
    from agentpkg.manifests.semver import Requirement

    if installed:
        wanted = Requirement.parse(ref)
        present = store.best_installed(wanted)
        if present is None:
            raise NotFound(f"no installed version of {wanted.name} matches '{wanted.spec_text}'",
                           hint="`agentpkg list` shows what is installed.")
        found = dependencies.installed_tree(present)
    else:
        from agentpkg.client.registry import open_registry

        with open_registry(registry=registry) as opened:
            found = dependencies.dependency_tree(opened, ref)
    if json_out:
        print_json(tree_dict(found))
        return
    print_tree(found)
