"""What a registry may answer, as strict pydantic models: the client never trusts a registry.

Every answer (embedded or HTTP) is parsed here before anything uses it: names pass the project's
name rules (`manifests.semver.check_name`), versions pass `parse_version` (bounded, no build
metadata) and are written canonically, digests are 64 lowercase hex, sizes are bounded non-negative
ints, booleans are booleans, signatures are fixed-length text whose key id is their key's (at most
16; whether they verify and are trusted is `client.trust`'s to decide). `check_resolved` then compares a resolved version with what was asked for. A
registry that answers anything else gets `InvalidAnswer`, which is not `RegistryUnavailable`: a
lying registry is refused, never taken as "offline".
"""
from __future__ import annotations

from typing import Annotated, Literal, TypeVar

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, StrictBool, StrictFloat, StrictInt, StrictStr, \
    TypeAdapter, ValidationError, model_validator

from manifests.errors import AgentpkgError, InvalidAnswer, ManifestError  # noqa: F401 (InvalidAnswer: re-exported)
from manifests import signatures as sig
from manifests.semver import Requirement, check_name, parse_version

# search hits carry descriptions and info carries a manifest: a few MB is plenty for any of them
MAX_JSON_BYTES = 4 * 1024 * 1024
MAX_TEXT_CHARS = 64 * 1024
HEX = frozenset("0123456789abcdef")
# the registry keeps at most 16 per version (registry_server.signing); a list longer than that is a lie
MAX_SIGNATURES = 16
# a registry's package limit: what registry_server.config allows (1 KiB to 4 GiB)
MIN_PACKAGE_LIMIT = 1024
MAX_PACKAGE_LIMIT = 4 * 1024**3
# what a registry that announces no limit (older than /limits) is taken to accept: its old default
UNANNOUNCED_PACKAGE_LIMIT = 64 * 1024 * 1024


def _name(value: str) -> str:
    try:
        return check_name(value, "name")
    except ManifestError as error:
        raise ValueError(error.message) from None


def _version(value: str) -> str:
    try:  # the project's rules: bounded length and numbers, no build metadata
        parsed = parse_version(value, "version")
    except ManifestError as error:
        raise ValueError(error.message) from None
    if str(parsed) != value:  # only the canonical spelling: it becomes a folder name
        raise ValueError(f"'{value}' is not written canonically (expected '{parsed}')")
    return value


def _sha256(value: str) -> str:
    if len(value) != 64 or not set(value) <= HEX:
        raise ValueError("a sha256 is 64 lowercase hex digits")
    return value


Name = Annotated[StrictStr, AfterValidator(_name)]
Version = Annotated[StrictStr, AfterValidator(_version)]
Sha256 = Annotated[StrictStr, AfterValidator(_sha256)]
Size = Annotated[StrictInt, Field(ge=0, le=2**40)]
Text = Annotated[StrictStr, Field(max_length=MAX_TEXT_CHARS)]


class _Answer(BaseModel):
    model_config = ConfigDict(extra="ignore", frozen=True)


class SignatureAnswer(_Answer):
    """A signature as served: its fixed-length text forms, and a key id that is its key's.

    Whether it verifies, and whether its key is trusted, the client decides itself (`client.trust`).
    """

    key_id: Annotated[StrictStr, AfterValidator(sig.check_key_id)]
    public_key: Annotated[StrictStr, AfterValidator(sig.check_public_key)]
    signature: Annotated[StrictStr, AfterValidator(sig.check_signature)]
    signed_at: Annotated[StrictStr, Field(max_length=64)] | None = None

    @model_validator(mode="after")
    def _key_id_is_the_keys(self) -> "SignatureAnswer":
        try:
            actual = sig.key_id(self.public_key)
        except AgentpkgError as error:
            raise ValueError(error.message) from None
        if actual != self.key_id:
            raise ValueError(f"key id {self.key_id} is not the id of its public key ({actual})")
        return self


Signatures = Annotated[list[SignatureAnswer], Field(max_length=MAX_SIGNATURES)]


class VersionAnswer(_Answer):
    """A version summary (`/resolve`, a version, a yank)."""

    name: Name
    version: Version
    sha256: Sha256
    size: Size
    yanked: StrictBool
    yank_reason: Text | None = None
    published_at: Text | None = None
    signatures: Signatures = Field(default_factory=list)  # none from a registry without signing: unsigned


class VersionDetail(VersionAnswer):
    manifest: Annotated[StrictStr, Field(max_length=MAX_JSON_BYTES)]


class AgentAnswer(_Answer):
    name: Name
    versions: list[VersionAnswer]
    count: StrictInt | None = None  # all its versions (a registry before `newest` existed: absent)


class PublishAnswer(_Answer):
    name: Name
    version: Version
    sha256: Sha256
    size: Size
    created: StrictBool
    signatures: Signatures = Field(default_factory=list)


class SearchHit(_Answer):
    model_config = ConfigDict(extra="allow", frozen=True)  # shown as JSON as the registry sent it

    name: Name
    version: Version
    level: Text
    robot: Text | None = None
    description: Text = ""


class TokenAnswer(_Answer):
    model_config = ConfigDict(extra="allow", frozen=True)

    id: StrictInt
    scopes: list[Text]
    description: Text = ""
    created_at: Text | None = None
    revoked: StrictBool = False
    token: Text | None = None


class KeyAnswer(_Answer):
    key_id: Annotated[StrictStr, AfterValidator(sig.check_key_id)]
    public_key: Annotated[StrictStr, AfterValidator(sig.check_public_key)]
    owner: Annotated[StrictStr, Field(max_length=64)] = ""
    description: Text = ""
    created_at: Text | None = None
    revoked: StrictBool = False


class LimitsAnswer(_Answer):
    """`/limits` (and the `X-Agentpkg-Max-Package-Bytes` of install's answer): the registry's package limit.

    Bounded like the registry's own setting; the client still applies its own ceiling
    (AGENTPKG_MAX_ARCHIVE_BYTES) on top, so a registry announcing a huge limit gains nothing.
    """

    max_package_bytes: Annotated[StrictInt, Field(ge=MIN_PACKAGE_LIMIT, le=MAX_PACKAGE_LIMIT)]


class WhoAmI(_Answer):
    scopes: list[Text]


class GcAnswer(_Answer):
    removed: list[Text]


# Behaviour certificates (docs/certificates.md) -------------------------------------------------
# what the registry signed is checked field by field, strictly (a 1 is not a 1.0): the signature is
# verified over exactly these fields, so nothing may be coerced on the way
MAX_EVALUATIONS = 8
MAX_METRICS = 8
Stamp = Annotated[StrictStr, Field(max_length=64)]
Reason = Annotated[StrictStr, Field(max_length=1000)]


def _evaluator(value: str) -> str:
    from manifests.manifest import EVALUATORS

    if value not in EVALUATORS:
        raise ValueError(f"'{value[:64]}' is not an evaluator agentpkg knows ({', '.join(EVALUATORS)})")
    return value


def _metrics(values: dict[str, float]) -> dict[str, float]:
    import math

    from manifests.manifest import FRACTION_METRICS

    for name, value in values.items():
        high = 1.0 if name in FRACTION_METRICS else 1e6
        if not math.isfinite(value) or not 0.0 <= value <= high:
            raise ValueError(f"metric {name[:64]} = {value} is not a finite number in 0..{high:g}")
    return values


class RegistryKeyAnswer(_Answer):
    public_key: Annotated[StrictStr, AfterValidator(sig.check_public_key)]
    key_id: Annotated[StrictStr, AfterValidator(sig.check_key_id)]


class CertifyJobAnswer(_Answer):
    id: Annotated[StrictInt, Field(ge=1, le=2**63 - 1)]
    name: Name
    version: Version
    sha256: Sha256
    state: Literal["queued", "running", "done"]
    queued_at: Stamp | None = None
    finished_at: Stamp | None = None


class CertifiedEvaluation(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    evaluator: Annotated[StrictStr, AfterValidator(_evaluator)]
    revision: Annotated[StrictInt, Field(ge=1, le=10**6)] | None
    status: Literal["measured", "failed"]
    reason: Reason | None
    robot: Annotated[StrictStr, Field(max_length=64, pattern=r"^[a-z][a-z0-9_]*$")] | None
    episodes: Annotated[StrictInt, Field(ge=0, le=10**6)]
    seed: Annotated[StrictInt, Field(ge=0, lt=2**63)] | None
    metrics: Annotated[dict[Annotated[StrictStr, Field(pattern=r"^[a-z][a-z0-9_]{0,63}$")], StrictFloat],
                       Field(max_length=MAX_METRICS), AfterValidator(_metrics)]


class CertificateFields(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    name: Name
    version: Version
    sha256: Sha256
    job: Annotated[StrictInt, Field(ge=1, le=2**63 - 1)]
    status: Literal["measured", "failed"]
    reason: Reason | None
    evaluations: Annotated[list[CertifiedEvaluation], Field(max_length=MAX_EVALUATIONS)]
    agentpkg_version: Stamp
    issued_at: Stamp
    key_id: Annotated[StrictStr, AfterValidator(sig.check_key_id)]


class CertificateAnswer(_Answer):
    certificate: CertificateFields
    signature: Annotated[StrictStr, AfterValidator(sig.check_signature)]


Model = TypeVar("Model")


def parse_answer(model: type[Model] | object, data: object, what: str, where: str) -> Model:
    """`data` as `model` (a model class or a `list[...]` type), or `InvalidAnswer` naming every problem."""
    try:
        return TypeAdapter(model).validate_python(data, strict=True)
    except ValidationError as error:
        problems = [f"{'.'.join(str(p) for p in e['loc']) or '(answer)'}: {e['msg']}" for e in error.errors()[:10]]
        raise InvalidAnswer(f"the registry at {where} answered {what} with something agentpkg does not accept; "
                            "refused", problems=problems,
                            hint="Nothing was changed. Check that the registry is an agentpkg registry you trust "
                                 "(--registry / AGENTPKG_REGISTRY).") from None


def check_resolved(found: VersionAnswer, wanted: Requirement, max_bytes: int, where: str,
                   registry_limit: int | None = None) -> VersionAnswer:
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
