"""No import cycles between the project's modules, counting imports inside functions.

A cycle hidden in a function-level import still ties two modules into one: neither can be read,
tested or moved alone, and which one finishes importing first depends on who imports first. The
graph is built from the source with `ast` (nothing is imported): every `import` and `from ...
import` anywhere in a module, except those under `if TYPE_CHECKING:` (annotations only, never run),
resolved to the project module it names (`from pkg import sub` names `pkg.sub`).

`KNOWN` lists the cycles still left, each for the restructuring that removes it; a new cycle fails,
and so does a known one that is gone (so the list only shrinks).
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("manifests", "registry_server", "client", "runtime", "agents", "agentpkg")

# cycles still left, each with the restructuring that removes it (none today)
KNOWN: set[frozenset[str]] = set()


def project_modules() -> dict[str, Path]:
    modules = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            if package != "agentpkg":  # installed as agentpkg.<folder> (pyproject's package-dir)
                parts.insert(0, "agentpkg")
            modules[".".join(parts)] = path
    return modules


def _type_checking_only(node: ast.AST) -> bool:
    test = getattr(node, "test", None)
    return isinstance(node, ast.If) and (
        (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING")
        or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"))


def imported_names(tree: ast.AST, package: str) -> list[str]:
    """Every dotted name the module imports, outside `if TYPE_CHECKING:` blocks."""
    names, stack = [], [tree]
    while stack:
        node = stack.pop()
        if _type_checking_only(node):
            stack.extend(node.orelse)
            continue
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([node.module] if node.module else []))
            names += [base] + [f"{base}.{alias.name}" for alias in node.names]
        stack.extend(ast.iter_child_nodes(node))
    return names


def import_graph() -> dict[str, set[str]]:
    modules = project_modules()

    def resolve(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for module, path in modules.items():
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        targets = {resolve(name) for name in imported_names(ast.parse(path.read_text()), package)}
        graph[module] = {target for target in targets if target and target != module}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected components of more than one module (Tarjan's, iteratively)."""
    index, low, on_stack, stack, found, counter = {}, {}, set(), [], [], 0
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(frozenset(component))
    return found


def test_the_cycle_finder_sees_a_function_level_import_and_skips_type_checking_blocks():
    module = ast.parse("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import a.hidden\n"
                       "def f():\n    from b import c\n")
    assert set(imported_names(module, "pkg")) == {"typing", "typing.TYPE_CHECKING", "b", "b.c"}
    assert cycles({"x": {"y"}, "y": {"x"}, "z": {"x"}}) == [frozenset({"x", "y"})]


def test_no_import_cycles_but_the_known_ones():
    found = set(cycles(import_graph()))
    new = [sorted(cycle) for cycle in found - KNOWN]
    gone = [sorted(cycle) for cycle in KNOWN - found]
    assert not new, f"import cycles (each a set of modules that import each other): {new}"
    assert not gone, f"known cycles no longer there (remove them from KNOWN): {gone}"
