"""Package kinds: what a registry holds and installs, as an open registry with metadata.

Every manifest names its kind (`kind = "agent"`; absent means agent, so manifests written before
kinds existed stay valid). A kind is registered here once, with what a user needs to know about
it, like Gymnasium's `register(id, entry_point)`: the registry's rows carry it (a `kind` column,
filterable in search), resolution is keyed on it (`install` takes agents; a name keeps its kind
for all its versions), and a new kind is a new `register_kind` call and the model
of its manifest, not a new branch in the registry or the client. docs/architecture.md
says where a kind plugs in.

Two kinds are registered: `agent` and `stack` (a composite, `manifests/composite.py`). A registry may answer a kind this agentpkg does not know (a newer
registry's stack): its wire form is only bounded (`KIND_PATTERN`), and what to do with it is the
caller's to decide (install refuses what is not the kind it asked for).
"""
from __future__ import annotations

import re
from dataclasses import dataclass

from agentpkg.manifests.errors import ManifestError, did_you_mean
from agentpkg.manifests.identifiers import show

DEFAULT_KIND = "agent"  # what a manifest without `kind` is, and what a registry row without one holds
KIND_MAX = 32
KIND_PATTERN = r"^[a-z][a-z0-9_]{0,31}$"
KIND_RE = re.compile(KIND_PATTERN)


@dataclass(frozen=True)
class PackageKind:
    """One kind of package: its name on the wire and in manifests, and what it is."""

    name: str
    summary: str  # one line, shown in errors and docs
    manifest_file: str  # the manifest at the root of a package of this kind
    runs_policy: bool  # whether the runtime runs it as a node with a policy (an agent does; a stack wires nodes)


KINDS: dict[str, PackageKind] = {}


def register_kind(kind: PackageKind) -> PackageKind:
    """Makes `kind` known; registering the same name again with other metadata is refused."""
    if not KIND_RE.match(kind.name):
        raise ValueError(f"package kind '{show(kind.name)}' is not lowercase letters, digits and _ (at most "
                         f"{KIND_MAX}, starting with a letter)")
    known = KINDS.get(kind.name)
    if known is not None and known != kind:
        raise ValueError(f"package kind '{kind.name}' is registered already, as {known}")
    KINDS[kind.name] = kind
    return kind


def unregister_kind(name: str) -> None:
    """Forgets a kind (tests that register one of their own); the default kind stays."""
    if name != DEFAULT_KIND:
        KINDS.pop(name, None)


def unknown_kind_message(value: str) -> str:
    return (f"'{show(str(value))}' is not a package kind agentpkg knows{did_you_mean(str(value)[:64], KINDS)}; "
            f"known kinds: {', '.join(KINDS)}")


def check_kind(value: str) -> str:
    """`value` if it is a registered kind; else a ValueError (for validators) with a did-you-mean."""
    if not isinstance(value, str) or value not in KINDS:
        raise ValueError(unknown_kind_message(value))
    return value


def get_kind(name: str, where: str = "kind") -> PackageKind:
    """The registered kind `name`, or a `ManifestError` naming the kinds there are."""
    try:
        return KINDS[check_kind(name)]
    except ValueError as error:
        raise ManifestError(f"{where}: {error}",
                            hint="A manifest's kind is one of the kinds above; leave `kind` out for an agent.") from None


register_kind(PackageKind(
    name=DEFAULT_KIND,
    summary="a trained policy (ONNX) with typed ports, a rate and the robot or environment it acts in",
    manifest_file="agent.toml",
    runs_policy=True,
))
register_kind(PackageKind(
    name="stack",
    summary="a composed, interface-checked stack of agents and logic nodes, with its agents pinned and "
            "the ports it exposes to whoever embeds it (manifests/composite.py)",
    manifest_file="composite.toml",
    runs_policy=False,
))
