"""Composite packages: a stack that is itself a package (`kind = "stack"`), and what it exposes.

A stack file becomes a package by declaring it (`[package]`: name, version, description, license)
and the ports it leaves open for whoever embeds it (`[[expose]]`: an input feeding one or more of
its nodes' inputs, or one node's output). The world is not part of a composite: the wires between
its nodes and `world` are how it runs alone (`runtime run`), and each of them must cross the
boundary through an exposed port, so that an embedding stack can take the world's place.

`agentpkg publish STACK.toml` (runtime/composite/pack.py) checks the stack as `runtime check`
does, pins every agent, and packs a data-only archive of three files:

    composite.toml   this module's `CompositeManifest`: identity, the pinned dependencies, the
                     exposed ports with their full types, rates and embodiment
    stack.toml       the stack file as written (its digest is in the manifest)
    stack.lock       its lock: the exact version and archive sha256 of every node's package

`manifests/composite_verify.py` checks that the three agree, on both ends (the client before
uploading, the registry on every upload). Nothing here imports the runtime or starts anything.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Final, Literal

import tomli_w
from pydantic import AfterValidator, Field, field_validator, model_validator

from agentpkg.manifests.base import StrictModel, validate_or_raise
from agentpkg.manifests.errors import IntegrityError, ManifestError, did_you_mean
from agentpkg.manifests.identifiers import (
    Identifier,
    NodeName,
    ShortText,
    Text,
    check_agent_name,
    check_identifier,
    check_node_name,
)
from agentpkg.manifests.manifest import Embodiment, check_sha256_hex
from agentpkg.manifests.ports import Port
from agentpkg.manifests.problems import Problem, Where
from agentpkg.manifests.semver import version_problem
from agentpkg.manifests.toml_safe import load_toml

STACK_KIND: Final = "stack"
COMPOSITE_FILE = "composite.toml"
STACK_FILE = "stack.toml"
LOCK_FILE = "stack.lock"
PACKED_FILES = (COMPOSITE_FILE, STACK_FILE, LOCK_FILE)
MAX_EXPOSED = 64
MAX_TARGETS = 64  # inner inputs one exposed input may feed
MAX_DEPENDENCIES = 256  # one per node (manifests.stack.MAX_NODES)
MAX_NESTING = 8  # composites inside composites: deeper is refused, at install and at expansion
MAX_FILE_BYTES = 1 << 20  # each of an installed composite's three files, read back from the store


def _version(value: str) -> str:
    problem = version_problem(value)
    if problem is not None:
        raise ValueError(problem)
    return value


def node_port(value: str) -> str:
    """`node.port`: a node name and a port name (the stack file's wire ends, manifests/stack.py)."""
    node, dot, port = value.partition(".")
    if not dot or not node or not port:
        raise ValueError(f"'{value}' must be 'node.port'")
    check_node_name(node, "node name")
    check_identifier(port, "port name")
    return value


Version = Annotated[str, AfterValidator(_version)]
PackageName = Annotated[str, AfterValidator(lambda v: check_agent_name(v, "name"))]
NodePort = Annotated[str, AfterValidator(node_port)]
Sha256 = Annotated[str, AfterValidator(check_sha256_hex)]


class PackageSpec(StrictModel):
    """A stack file's `[package]` table: the stack is publishable as a composite under this name."""

    name: PackageName
    version: Version
    description: Text = ""
    license: ShortText = "unlicensed"
    authors: list[ShortText] = Field(default_factory=list, max_length=32)


class Expose(StrictModel):
    """One `[[expose]]` entry: an input (`to`: the inner inputs it feeds) or an output (`from`)."""

    name: Identifier
    to: list[NodePort] | None = Field(default=None, min_length=1, max_length=MAX_TARGETS)
    from_: NodePort | None = Field(default=None, alias="from")
    description: Text = ""

    @field_validator("to", mode="before")
    @classmethod
    def _bounded(cls, value: object) -> object:
        # before the entries are validated: 5,000 targets were 5,000 validations before the limit was said
        if isinstance(value, list) and len(value) > MAX_TARGETS:
            raise ValueError(f"{len(value):,} inner ports, over the limit of {MAX_TARGETS} an exposed input may feed")
        return value

    @model_validator(mode="after")
    def _one_direction(self) -> "Expose":
        if (self.to is None) == (self.from_ is None):
            raise ValueError(f"expose '{self.name}': give exactly one of to = [\"node.port\", ...] (an input the "
                             "embedding stack feeds) or from = \"node.port\" (an output it reads)")
        if self.to is not None and len(set(self.to)) != len(self.to):
            raise ValueError(f"expose '{self.name}': to names an inner port twice")
        return self

    @property
    def direction(self) -> Literal["in", "out"]:
        return "in" if self.to is not None else "out"

    @property
    def inner(self) -> list[str]:
        """The inner `node.port`s behind it: the inputs it feeds, or the one output it is."""
        return list(self.to) if self.to is not None else [str(self.from_)]


def expose_problems(exposed: list[Expose], nodes: Mapping[str, object]) -> list[Problem]:
    """Names the stack file's `[[expose]]` entries get wrong: repeated names, unknown nodes, the world."""
    problems, seen = [], set()
    for i, entry in enumerate(exposed):
        where = Where(field=("expose", i), label=f"expose[{i}] ({entry.name})")
        if entry.name in seen:
            problems.append(Problem(where, f"the name '{entry.name}' is exposed twice; each exposed port has its own"))
        seen.add(entry.name)
        for inner in entry.inner:
            node = inner.partition(".")[0]
            if node == "world":
                problems.append(Problem(where, f"'{inner}' is the world's; a composite exposes its nodes' ports "
                                               "(the world is the embedding stack's)"))
            elif node not in nodes:
                problems.append(Problem(where, f"no node named '{node}'{did_you_mean(node, list(nodes))}"))
    return problems


class Dependency(StrictModel):
    """A package a composite's node uses, pinned as its lock pinned it."""

    node: NodeName
    name: PackageName
    kind: Identifier = "agent"
    requirement: ShortText  # as the stack file writes it
    version: Version
    sha256: Sha256


class ExposedPort(StrictModel):
    """An exposed port's place and timing: which inner ports it is, at what rate they run."""

    name: Identifier
    direction: Literal["in", "out"]
    inner: list[NodePort] = Field(min_length=1, max_length=MAX_TARGETS)
    rate_hz: float | None = Field(default=None, gt=0, le=1e6, allow_inf_nan=False,
                                  description="the rate of the inner node (an output's), None if event-driven")
    trigger: ShortText | None = None  # an event-driven inner node's trigger, as the stack file writes it
    description: Text = ""


class CompositeManifest(StrictModel):
    """`composite.toml`: what a stack package is, needs and exposes."""

    kind: Literal["stack"] = STACK_KIND
    name: PackageName
    version: Version
    description: Text = ""
    license: ShortText = "unlicensed"
    authors: list[ShortText] = Field(default_factory=list, max_length=32)
    task: Identifier
    robot: Identifier | None = Field(default=None, description="the robot its agents are bound to (else its world's)")
    embodiment: Embodiment | None = Field(default=None, description="its first embodied agent's: robot, joints, DOF")
    stack_sha256: Sha256  # of stack.toml as packed
    dependencies: list[Dependency] = Field(default_factory=list, max_length=MAX_DEPENDENCIES)
    exposes: list[ExposedPort] = Field(min_length=1, max_length=MAX_EXPOSED)
    # the exposed ports' full types, named by their exposed names: search's facets and semver's diff
    ports: list[Port] = Field(min_length=1, max_length=MAX_EXPOSED)

    @field_validator("dependencies")
    @classmethod
    def _one_per_node(cls, value: list[Dependency]) -> list[Dependency]:
        nodes = [d.node for d in value]
        if len(set(nodes)) != len(nodes):
            raise ValueError("a node has two dependencies; each node uses one package")
        return value

    @model_validator(mode="after")
    def _ports_match(self) -> "CompositeManifest":
        if [p.name for p in self.ports] != [e.name for e in self.exposes]:
            raise ValueError("ports and exposes must name the same exposed ports in the same order")
        return self

    @property
    def level(self) -> str:
        return ""  # a composite spans levels; the registry's `level` column is an agent's

    def packed_files(self) -> list[str]:
        return list(PACKED_FILES)

    def to_toml(self) -> str:
        return tomli_w.dumps(self.model_dump(mode="json", exclude_none=True, by_alias=True))


def parse_composite(text: str, source: str = COMPOSITE_FILE) -> CompositeManifest:
    data = load_toml(text, source, "composite manifest")
    return validate_or_raise(CompositeManifest, data, source, "composite manifest")


def declared_kind(text: str) -> str:
    """The `kind` a manifest's TOML text declares ("agent" when it says none), parsing nothing else."""
    from agentpkg.manifests.kinds import DEFAULT_KIND

    try:
        kind = load_toml(text, "manifest", "manifest").get("kind", DEFAULT_KIND)
    except ManifestError:
        return DEFAULT_KIND  # the agent model reports what is wrong with it
    return kind if isinstance(kind, str) else DEFAULT_KIND


def parse_any_manifest(text: str, source: str):
    """An agent's or a composite's manifest, by the kind it declares (what the registry stores)."""
    if declared_kind(text) == STACK_KIND:
        return parse_composite(text, source)
    from agentpkg.manifests.manifest import parse_manifest

    return parse_manifest(text, source)


def installed_files(folder, source: str, names: tuple[str, ...] = PACKED_FILES) -> dict[str, bytes]:
    """An installed composite's files, each a plain file of at most `MAX_FILE_BYTES`, read from its store
    folder (the client's closure and uninstall read the manifest; the runtime's expansion all three)."""
    from pathlib import Path

    files = {}
    for name in names:
        file = Path(folder) / name
        if not file.is_file() or file.is_symlink() or file.stat().st_size > MAX_FILE_BYTES:
            raise IntegrityError(f"{source}: the installed composite lacks {name} (or it is not a plain file)",
                                 hint="Install it again: `agentpkg install` replaces a damaged install.")
        files[name] = file.read_bytes()
    return files
