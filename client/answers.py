"""Checking what a registry answers: the client never trusts a registry.

The answers' models are the wire's own (`manifests.api_schema`), strict: names by the manifest's
rules, canonical versions, 64-lowercase-hex digests, bounded sizes, booleans that are booleans,
signatures whose key id is their key's. Here is what only the client does with them:
`parse_answer` reads untrusted data into one (the HTTP backend, every JSON answer; cache records),
`refusal` turns a model's validation error into `InvalidAnswer` (the embedded backend, whose
service builds the same models from a folder that may come from anyone), `check_resolved`
compares a resolved version with what was asked for (`check_kind`: and its kind), and
`package_limit` reads the registry's announced package limit. A registry that answers anything else gets `InvalidAnswer`, which is not
`RegistryUnavailable`: a lying registry is refused, never taken as "offline".
"""
from __future__ import annotations

from typing import Protocol, TypeVar

from pydantic import TypeAdapter, ValidationError

from agentpkg.manifests.api_schema import MAX_JSON_BYTES, RegistryLimits, SignedVersion  # noqa: F401 (MAX_JSON_BYTES: re-exported)
from agentpkg.manifests.errors import InvalidAnswer, NotFound
from agentpkg.manifests.semver import Requirement

# what a registry that announces no limit (older than /limits) is taken to accept: its old default
UNANNOUNCED_PACKAGE_LIMIT = 64 * 1024 * 1024
MAX_LIMIT_DIGITS = 16

Model = TypeVar("Model")


def refusal(error: ValidationError, what: str, where: str) -> InvalidAnswer:
    """The `InvalidAnswer` for an answer of the registry at `where` to `what` that failed its model."""
    problems = [f"{'.'.join(str(p) for p in e['loc']) or '(answer)'}: {e['msg']}" for e in error.errors()[:10]]
    return InvalidAnswer(f"the registry at {where} answered {what} with something agentpkg does not accept; refused",
                         problems=problems,
                         hint="Nothing was changed. Check that the registry is an agentpkg registry you trust "
                              "(--registry / AGENTPKG_REGISTRY).")


def parse_answer(model: type[Model], data: object, what: str, where: str) -> Model:
    """`data` as `model` (a model class or a `list[...]` type), or `InvalidAnswer` naming every problem."""
    try:
        return TypeAdapter(model).validate_python(data, strict=True)
    except ValidationError as error:
        raise refusal(error, what, where) from None


def announced_limit(text: str | None, where: str) -> RegistryLimits | None:
    """The package limit announced in a header (digits only, or it is not a limit); None: none announced."""
    if text is None:
        return None
    value: object = int(text) if text.isdigit() and len(text) <= MAX_LIMIT_DIGITS else text
    return parse_answer(RegistryLimits, {"max_package_bytes": value}, "its package limit", where)


def package_limit(announced: RegistryLimits | None) -> int:
    """The registry's package limit; a registry that announces none is taken to have the old default of 64 MiB."""
    return UNANNOUNCED_PACKAGE_LIMIT if announced is None else announced.max_package_bytes


def check_resolved(found: SignedVersion, wanted: Requirement, max_bytes: int, where: str,
                   registry_limit: int | None = None) -> SignedVersion:
    """Refuses a resolved version that is not what `wanted` asked for, or larger than the client's
    ceiling `max_bytes` (AGENTPKG_MAX_ARCHIVE_BYTES) or the registry's own `registry_limit` (when
    known: install reads it with the archive)."""
    problem = None
    if found.name != wanted.name:
        problem = f"it offered the agent '{found.name}'"
    elif wanted.exact is not None and found.version != wanted.exact:
        problem = f"it offered version {found.version} for the exact pin"
    elif not wanted.matches(found.version):
        problem = f"it offered version {found.version}, which does not match '{wanted.spec_text}'"
    elif found.yanked and wanted.exact is None:
        problem = f"it offered {found.version}, which is yanked, for a version range"
    elif not 0 < found.size <= max_bytes:
        problem = (f"it promised an archive of {found.size:,} bytes; the client takes 1 to {max_bytes:,} "
                   "(AGENTPKG_MAX_ARCHIVE_BYTES)" + ("" if registry_limit is None else
                                                    f", the registry up to {registry_limit:,}"))
    elif registry_limit is not None and found.size > registry_limit:
        problem = (f"it promised an archive of {found.size:,} bytes, over its own package limit of "
                   f"{registry_limit:,} bytes (the client takes up to {max_bytes:,}, AGENTPKG_MAX_ARCHIVE_BYTES)")
    if problem:
        raise InvalidAnswer(f"the registry at {where} was asked for {wanted}, but {problem}; refused",
                            hint="Nothing was installed. Check that the registry is one you trust "
                                 "(--registry / AGENTPKG_REGISTRY).")
    return found


class _Kinded(Protocol):
    @property
    def name(self) -> str: ...

    @property
    def kind(self) -> str: ...


Kinded = TypeVar("Kinded", bound=_Kinded)


def check_kind(found: Kinded, kind: str | tuple[str, ...], where: str) -> Kinded:
    """`NotFound` when the resolved package is of another kind than the one(s) asked for (a stack's
    agent node takes agents or composites): an honest answer for another kind of package, not a lie."""
    kinds = (kind,) if isinstance(kind, str) else kind
    if found.kind not in kinds:
        raise NotFound(f"{found.name} on the registry at {where} is a package of kind '{found.kind}', not "
                       f"{' or '.join(repr(k) for k in kinds)}; nothing was installed",
                       hint=f"`agentpkg search --kind {kinds[0]}` lists the packages of kind '{kinds[0]}'.")
    return found
