"""A stack package's three files hold together (`verify_composite`): the manifest, the stack file
it describes and the lock that pins it (manifests/composite.py). The client runs it before
uploading, the registry on every upload, the runtime on every installed composite it expands."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from agentpkg.manifests.base import validate_or_raise
from agentpkg.manifests.composite import (
    COMPOSITE_FILE,
    LOCK_FILE,
    PACKED_FILES,
    STACK_FILE,
    CompositeManifest,
    parse_composite,
)
from agentpkg.manifests.errors import ManifestError, VerificationError
from agentpkg.manifests.package_io.archive import sha256_hex
from agentpkg.manifests.problems import Problem, Where
from agentpkg.manifests.stack import LockFile, StackFile
from agentpkg.manifests.toml_safe import load_toml


@dataclass
class VerifiedComposite:
    manifest: CompositeManifest
    files: Mapping[str, bytes]
    warnings: list[str]
    stack: StackFile  # stack.toml as parsed here: whoever expands the composite reads it from this


def verify_composite(files: Mapping[str, bytes], source: str) -> VerifiedComposite:
    """The three files agree: the manifest parses, the stack file is the one it describes (digest,
    name, version, exposed names, its agent nodes), the lock is that stack's and pins exactly the
    manifest's dependencies; nothing else is packed. Raises `VerificationError` listing every problem."""
    def text(name: str) -> str:
        return files[name].decode("utf-8", errors="replace")

    missing = [name for name in PACKED_FILES if name not in files]
    if missing:
        raise VerificationError(f"{source}: a stack package holds {', '.join(PACKED_FILES)}; missing: "
                                f"{', '.join(missing)}", hint="Publish the stack file with `agentpkg publish "
                                                              "STACK.toml`, which packs all three.")
    try:
        manifest = parse_composite(text(COMPOSITE_FILE), f"{source}/{COMPOSITE_FILE}")
        stack = validate_or_raise(StackFile, load_toml(text(STACK_FILE), f"{source}/{STACK_FILE}", "stack file"),
                                  f"{source}/{STACK_FILE}", "stack file")
        lock = validate_or_raise(LockFile, load_toml(text(LOCK_FILE), f"{source}/{LOCK_FILE}", "lock file"),
                                 f"{source}/{LOCK_FILE}", "lock file")
    except ManifestError as error:
        raise VerificationError(error.message, problems=error.problems, hint=error.hint) from None
    problems: list[Problem] = []

    def problem(file: str, message: str) -> None:
        problems.append(Problem(Where(file=file, label=f"{source}/{file}"), message))

    extra = sorted(set(files) - set(PACKED_FILES))
    if extra:
        problem(COMPOSITE_FILE, f"files a stack package does not hold: {', '.join(extra)}")
    if sha256_hex(files[STACK_FILE]) != manifest.stack_sha256:
        problem(STACK_FILE, "is not the stack file the manifest describes (its sha256 differs)")
    if lock.stack_sha256 != manifest.stack_sha256:
        problem(LOCK_FILE, "locks another stack file than the one packed (stack_sha256 differs)")
    package = stack.package
    if package is None:
        problem(STACK_FILE, "has no [package] table")
    elif (package.name, package.version) != (manifest.name, manifest.version):
        problem(STACK_FILE, f"[package] says {package.name} {package.version}, the manifest "
                            f"{manifest.name} {manifest.version}")
    if [e.name for e in stack.expose] != [e.name for e in manifest.exposes]:
        problem(STACK_FILE, "exposes other ports than the manifest lists")
    wanted = {node: spec.agent for node, spec in stack.agent_nodes().items()}
    pinned = {d.node: d for d in manifest.dependencies}
    if set(wanted) != set(pinned):
        problem(COMPOSITE_FILE, f"dependencies are for nodes {sorted(pinned)}, the stack's agent nodes are "
                                f"{sorted(wanted)}")
    for node, dependency in pinned.items():
        locked = lock.agents.get(node)
        if wanted.get(node) not in (None, dependency.requirement):
            problem(COMPOSITE_FILE, f"dependency of node {node} says '{dependency.requirement}', the stack "
                                    f"'{wanted.get(node)}'")
        if locked is None or (locked.version, locked.sha256) != (dependency.version, dependency.sha256):
            problem(LOCK_FILE, f"does not pin node {node} to {dependency.name} {dependency.version} as the "
                               "manifest does")
    if problems:
        raise VerificationError(f"{source}: the stack package does not hold together:", problems=problems,
                                hint="Publish the stack file itself with `agentpkg publish STACK.toml`.")
    return VerifiedComposite(manifest=manifest, files=files, warnings=[], stack=stack)
