"""`agentpkg publish STACK.toml`: a stack file with a `[package]` table packed as a composite.

The stack is loaded and checked exactly as `runtime check` does (every agent resolved and
installed, every node built, every wire, type, rate and embodiment checked), then its boundary:
each `[[expose]]` names real ports in the right direction, an exposed input's inner ports agree in
type and are what the world feeds when the stack runs alone, and every wire to or from the world
crosses through an exposed port (the world is the embedding stack's, so a wire to it that is not
exposed could never be made). Every node's package is pinned as `runtime lock` pins it, and the
three files of a stack package (manifests/composite.py) are packed into one reproducible archive.

Found by the client through the `agentpkg.packers` entry point (`stack`), so the client, which
may not import the runtime, publishes a stack file without knowing how one is checked.
"""
from __future__ import annotations

from pathlib import Path

import tomli_w

from agentpkg.manifests.composite import (
    COMPOSITE_FILE,
    LOCK_FILE,
    STACK_FILE,
    CompositeManifest,
    Dependency,
    ExposedPort,
)
from agentpkg.manifests.composite_verify import verify_composite
from agentpkg.manifests.errors import InterfaceMismatch, StackError
from agentpkg.manifests.package_io.archive import sha256_hex
from agentpkg.manifests.package_io.archive_stream import pack_files
from agentpkg.manifests.ports import Port, port_differences
from agentpkg.manifests.problems import Problem, Where, counted
from agentpkg.manifests.stack import WORLD, LockedAgent, LockFile, StackFile, load_stack

NOT_PUBLISHED = "Nothing was published. Fix the stack file and publish again."


def pack_stack(path: str | Path, registry: str | None = None, require_signed: bool = False) -> bytes:
    """The archive bytes of the composite declared by the stack file at `path`, checked and pinned;
    or the error listing every problem found."""
    from agentpkg.runtime import session

    path = Path(path)
    stack, text = load_stack(path)
    if stack.package is None or not stack.expose:
        raise StackError(f"{path}: a stack file is published as a composite when it declares itself one: a "
                         "[package] table (name, version, description, license) and the ports it exposes "
                         "([[expose]] entries)", hint="docs/composites.md shows a whole one.")
    loaded = session.load(path, registry=registry, require_signed=require_signed)
    try:
        session.check(loaded)
        exposes, ports, problems = _boundary(stack, loaded)
        pins = session.lock_pins(stack, path, loaded.agents)
        problems += pins.problems
        if problems:
            raise InterfaceMismatch(f"{path}: {counted(len(problems))} at the composite's boundary:",
                                    problems=problems, hint=NOT_PUBLISHED)
        embodiment = _embodiment(loaded)
        lock = LockFile(stack_sha256=sha256_hex(text.encode()),
                        agents={n: LockedAgent(requirement=a.requirement, version=a.version, sha256=a.sha256,
                                               signer=a.signer, kind=a.kind) for n, a in loaded.top_agents.items()},
                        # the digests only: where the description was found is this machine's, and a package's
                        # bytes must not depend on the folder it was packed in
                        robots={name: robot.model_copy(update={"file": ""}) for name, robot in pins.robots.items()})
        manifest = CompositeManifest(
            name=stack.package.name, version=stack.package.version, description=stack.package.description,
            license=stack.package.license, authors=stack.package.authors, task=stack.task,
            robot=embodiment.robot if embodiment is not None else loaded.stack.world.robot,
            embodiment=embodiment, stack_sha256=sha256_hex(text.encode()),
            dependencies=[Dependency(node=n, name=a.name, kind=a.kind, requirement=a.requirement, version=a.version,
                                     sha256=a.sha256) for n, a in loaded.top_agents.items()],
            exposes=exposes, ports=ports)
    finally:
        loaded.built.close()
    header = "# Written by `agentpkg publish`: the exact package of every node. Do not edit.\n"
    files = {COMPOSITE_FILE: manifest.to_toml().encode(), STACK_FILE: text.encode(),
             LOCK_FILE: (header + tomli_w.dumps(lock.model_dump())).encode()}
    verify_composite(files, str(path))  # what the registry will check, said here first
    return pack_files(files)


def _boundary(stack: StackFile, loaded) -> tuple[list[ExposedPort], list[Port], list[Problem]]:
    """Each exposed port's place, rate and full type, and every problem at the boundary."""
    built, spec = loaded.built, loaded.stack
    mapping = loaded.expanded.ports if loaded.expanded is not None else {}
    fed_by_world = {w.to for w in stack.wires if w.src[0] == WORLD}
    exposed_in = {t for e in stack.expose if e.to for t in e.to}
    exposed_out = {str(e.from_) for e in stack.expose if e.from_}
    problems: list[Problem] = []
    for i, wire in enumerate(stack.wires):
        where = Where(field=("wires", i), label=f"wires[{i}] ({wire.from_} -> {wire.to})")
        if wire.src[0] == WORLD and wire.to not in exposed_in:
            problems.append(Problem(where, f"crosses the boundary (the world is not part of a composite), but "
                                           f"{wire.to} is not exposed", f"Add [[expose]] name = \"{wire.src[1]}\", "
                                           f"to = [\"{wire.to}\"] (or add {wire.to} to the input that feeds it)."))
        if wire.dst[0] == WORLD and wire.from_ not in exposed_out:
            problems.append(Problem(where, f"crosses the boundary (the world is not part of a composite), but "
                                           f"{wire.from_} is not exposed", f"Add [[expose]] name = "
                                           f"\"{wire.dst[1]}\", from = \"{wire.from_}\"."))
    exposes, ports = [], []
    fed: dict[str, str] = {}  # inner input -> the exposed input that feeds it
    for i, entry in enumerate(stack.expose):
        where = Where(field=("expose", i), label=f"expose[{i}] ({entry.name})")
        for inner in entry.to or []:
            if inner in fed:
                problems.append(Problem(where, f"{inner} is fed by the exposed input '{fed[inner]}' already; an "
                                               "input takes one wire, so one exposed input feeds it"))
            fed.setdefault(inner, entry.name)
        direction = "inputs" if entry.to is not None else "outputs"
        found: list[tuple[str, Port]] = []
        for inner in entry.inner:
            if entry.to is not None and inner not in fed_by_world:
                problems.append(Problem(where, f"{inner} is wired inside the composite; an exposed input is one "
                                               "the world feeds when the stack runs alone (the embedding stack "
                                               "feeds it instead)", f"Wire world.{entry.name} -> {inner}, or "
                                                                    "expose another port."))
            for flat in mapping.get(inner, [inner]):
                node, _, port = flat.partition(".")
                ports_of = getattr(built.nodes[node], direction) if node in built.nodes else {}
                if port not in ports_of:
                    problems.append(Problem(where, f"{inner} is not an {direction[:-1]} port of its node "
                                                   f"({direction}: {', '.join(ports_of) or 'none'})"))
                    continue
                found.append((flat, ports_of[port]))
        if not found:
            continue
        first_name, first = found[0]
        for other_name, other in found[1:]:
            problems += [Problem(where, line) for line in port_differences(other, first, other_name, first_name)]
        node_spec = spec.nodes[first_name.partition(".")[0]]
        exposes.append(ExposedPort(name=entry.name, direction=entry.direction, inner=entry.inner,
                                   rate_hz=node_spec.rate_hz, trigger=node_spec.trigger, description=entry.description))
        ports.append(Port(**{**first.model_dump(exclude_none=True), "name": entry.name}))
    return exposes, ports, problems


def _embodiment(loaded):
    """The embodiment of the composite's first agent bound to a robot (its low level), or None."""
    for agent in loaded.agents.values():
        if agent.manifest.embodiment is not None:
            return agent.manifest.embodiment
    return None
