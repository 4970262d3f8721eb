"""A package with what it pins: installing a composite's closure, its tree, and what an uninstall keeps.

A composite (a stack package, `manifests/composite.py`) pins the exact version and archive sha256
of every node's package. `install_closure` installs it and then, recursively, each pinned package
exactly (`name@version`, its digest compared with the pin; signatures and yank state checked by
`Registry.install` as for any install, and the same from the store and the cache offline). There is
no version solving to do: every pin is exact, and two composites pinning two versions of one agent
install both side by side. A dependency that cannot be had is named with who needs it, and what
this install had added is removed again, so a closure is installed whole or not at all.

`dependency_tree` reads the same closure from the registry without installing it; `dependents`
lists the installed composites that pin a version, which `uninstall` keeps unless told otherwise.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from agentpkg.client import store
from agentpkg.client.settings import Settings, get_settings
from agentpkg.manifests.composite import (
    COMPOSITE_FILE,
    MAX_NESTING,
    STACK_KIND,
    CompositeManifest,
    installed_files,
    parse_any_manifest,
    parse_composite,
)
from agentpkg.manifests.errors import AgentpkgError, ConfigError, IntegrityError, NotFound


@dataclass
class Added:
    """One package of an installed closure."""

    installed: store.InstalledAgent
    needed_by: str | None  # "panda_stacker 1.0.0 (node low)"; None for what was asked for
    fresh: bool  # installed now (False: it was in the store already)
    depth: int = 0

    def to_dict(self) -> dict:
        return {**self.installed.to_dict(), "needed_by": self.needed_by, "fresh": self.fresh}


@dataclass
class Closure:
    added: list[Added] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # yanked pins, with who needs them

    @property
    def root(self) -> store.InstalledAgent:
        return self.added[0].installed


def installed_composite(path: Path, source: str) -> CompositeManifest:
    """The manifest of an installed composite (read bounded, validated)."""
    text = installed_files(path, source, (COMPOSITE_FILE,))[COMPOSITE_FILE]
    return parse_composite(text.decode("utf-8", errors="replace"), f"{source}/{COMPOSITE_FILE}")


def install_closure(registry, requirement: str, progress=None, *, require_signed: bool | None = None) -> Closure:
    """Installs `requirement` (an agent or a composite) and everything a composite pins, recursively."""
    settings = registry.settings
    closure = Closure()
    before = {(a.name, a.version) for a in store.list_installed(settings)}
    root = registry.install(requirement, progress, require_signed=require_signed, kinds=("agent", STACK_KIND))
    closure.added.append(Added(root, None, fresh=(root.name, root.version) not in before))
    if root.kind != STACK_KIND:
        return closure
    before.add((root.name, root.version))
    try:
        _pinned(registry, root, (root.name,), closure, before, progress, require_signed)
    except AgentpkgError:
        for added in closure.added:
            if added.fresh:
                remove(added.installed)  # a closure is installed whole or not at all
        raise
    return closure


def _pinned(registry, parent: store.InstalledAgent, chain: tuple[str, ...], closure: Closure, before: set,
            progress, require_signed) -> None:
    manifest = installed_composite(parent.path, f"{parent.name} {parent.version}")
    for dependency in manifest.dependencies:
        who = f"{parent.name} {parent.version} (node {dependency.node})"
        if dependency.name in chain:
            raise ConfigError(f"{dependency.name} is pinned by {who}, which it contains itself: "
                              f"{' -> '.join([*chain, dependency.name])}", hint="A composite cannot nest itself.")
        if len(chain) >= MAX_NESTING:
            raise ConfigError(f"composites nested more than {MAX_NESTING} deep: {' -> '.join(chain)}")
        try:
            got = registry.install(f"{dependency.name}@{dependency.version}", progress,
                                   require_signed=require_signed, kinds=(dependency.kind,))
        except AgentpkgError as error:
            raise type(error)(f"{dependency.name} {dependency.version}, needed by {who}: {error.message}",
                              problems=error.problems, hint=error.hint) from None
        if got.sha256 != dependency.sha256:
            raise IntegrityError(f"{dependency.name} {dependency.version}, needed by {who}, has sha256 "
                                 f"{got.sha256[:12]}... but {parent.name} pins {dependency.sha256[:12]}...; refused",
                                 hint="The registry holds other bytes than the composite was published with.")
        if got.yanked:
            closure.notes.append(f"warning: {got.name} {got.version}, needed by {who}, is yanked: "
                                 f"{got.yank_reason or 'no reason given'}")
        closure.added.append(Added(got, who, fresh=(got.name, got.version) not in before, depth=len(chain)))
        before.add((got.name, got.version))
        if got.kind == STACK_KIND:
            _pinned(registry, got, (*chain, got.name), closure, before, progress, require_signed)


@dataclass
class TreeNode:
    name: str
    version: str
    kind: str
    sha256: str
    node: str | None = None  # the parent's node it is for
    yanked: bool = False
    children: list["TreeNode"] = field(default_factory=list)


def dependency_tree(registry, requirement: str) -> TreeNode:
    """The closure of `requirement` as the registry describes it, nothing installed."""
    from agentpkg.manifests.kinds import KINDS

    found = registry.resolve(requirement, tuple(KINDS))
    return _tree(registry, found.name, found.version, None, ())


def _tree(registry, name: str, version: str, node: str | None, chain: tuple[str, ...]) -> TreeNode:
    backend = registry._online("tree")
    found = backend.version(name, version)
    if (found.name, found.version) != (name, version):
        from agentpkg.client.answers import InvalidAnswer

        raise InvalidAnswer(f"the registry at {registry.location} answered {found.name} {found.version} when asked "
                            f"for {name} {version}; refused")
    tree = TreeNode(found.name, found.version, found.kind, found.sha256, node, found.yanked)
    if found.kind != STACK_KIND:
        return tree
    if name in chain or len(chain) >= MAX_NESTING:
        raise ConfigError(f"{name} nests itself or too deep: {' -> '.join([*chain, name])}")
    manifest = parse_any_manifest(found.manifest, f"{name}@{version}")
    for dependency in manifest.dependencies:
        try:
            child = _tree(registry, dependency.name, dependency.version, dependency.node, (*chain, name))
        except NotFound as error:
            raise NotFound(f"{dependency.name} {dependency.version}, needed by {name} {version} (node "
                           f"{dependency.node}): {error.message}", hint=error.hint) from None
        if child.sha256 != dependency.sha256:
            raise IntegrityError(f"{dependency.name} {dependency.version}, needed by {name} {version}, has sha256 "
                                 f"{child.sha256[:12]}... on the registry, but {name} pins {dependency.sha256[:12]}...")
        tree.children.append(child)
    return tree


def installed_tree(installed: store.InstalledAgent, settings: Settings | None = None, node: str | None = None,
                   chain: tuple[str, ...] = ()) -> TreeNode:
    """The closure of an installed package as the store holds it (offline)."""
    tree = TreeNode(installed.name, installed.version, installed.kind, installed.sha256, node, installed.yanked)
    if installed.kind != STACK_KIND or installed.name in chain or len(chain) >= MAX_NESTING:
        return tree
    for dependency in installed_composite(installed.path, f"{installed.name} {installed.version}").dependencies:
        present = store.installed(dependency.name, dependency.version, settings)
        if present is None:
            tree.children.append(TreeNode(dependency.name, dependency.version, dependency.kind, dependency.sha256,
                                          dependency.node, children=[]))
            continue
        tree.children.append(installed_tree(present, settings, dependency.node, (*chain, installed.name)))
    return tree


def dependents(name: str, version: str, settings: Settings | None = None) -> list[str]:
    """The installed composites that pin `name` `version` ("panda_stacker 1.0.0")."""
    found = []
    for package in store.list_installed(settings):
        if package.kind != STACK_KIND or (package.name, package.version) == (name, version):
            continue
        try:
            manifest = installed_composite(package.path, f"{package.name} {package.version}")
        except AgentpkgError:
            continue
        if any((d.name, d.version) == (name, version) for d in manifest.dependencies):
            found.append(f"{package.name} {package.version}")
    return found


def remove(installed: store.InstalledAgent) -> None:
    """Removes an installed version atomically: renamed out of the store first, then deleted."""
    folder = Path(installed.path)
    if folder.is_symlink() or not folder.is_dir():
        return
    trash = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.removing."))
    os.replace(folder, trash / folder.name)
    shutil.rmtree(trash, ignore_errors=True)
    try:
        folder.parent.rmdir()  # the name's folder, once its last version is gone
    except OSError:
        pass


@dataclass
class Uninstalled:
    removed: list[str]
    kept: list[tuple[str, list[str]]]  # (package, who still needs it)


def uninstall(name: str, version: str | None, *, with_dependencies: bool = False, force: bool = False,
              settings: Settings | None = None) -> Uninstalled:
    """Removes `name` (one version, or every installed one). Refused while an installed composite pins
    it, unless `force`. `with_dependencies`: also what a removed composite pinned, except what
    another installed composite still needs."""
    settings = settings or get_settings()
    targets = [a for a in store.list_installed(settings) if a.name == name and version in (None, a.version)]
    if not targets:
        raise NotFound(f"{name}{' ' + version if version else ''} is not installed",
                       hint="`agentpkg list` shows what is installed.")
    result = Uninstalled([], [])
    for target in targets:
        needed = dependents(target.name, target.version, settings)
        if needed and not force:
            raise ConfigError(f"{target.name} {target.version} is needed by the installed {', '.join(needed)}; "
                              "nothing was removed", hint="Uninstall those first, or pass --force.")
        pinned = installed_composite(target.path, f"{target.name} {target.version}").dependencies \
            if target.kind == STACK_KIND and with_dependencies else []
        remove(target)
        result.removed.append(f"{target.name} {target.version}")
        for dependency in pinned:
            present = store.installed(dependency.name, dependency.version, settings)
            if present is None:
                continue
            still = dependents(present.name, present.version, settings)
            if still:
                result.kept.append((f"{present.name} {present.version}", still))
                continue
            inner = uninstall(present.name, present.version, with_dependencies=True, settings=settings)
            result.removed += inner.removed
            result.kept += inner.kept
    return result
