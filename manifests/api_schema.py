"""The registry's wire: every request body and every answer of the REST API (`/api/v1`), as pydantic models.

One schema per wire, shared by both ends: `registry_server.service` builds its answers as these
models, the FastAPI routes declare them as their response models (so `/openapi.json` is this
module), and the client gets them from both of its backends (`client.backend.RegistryBackend`):
the embedded one receives them from the service, the HTTP one parses every JSON answer into them
(`client.answers.parse_answer`). A field is therefore declared once, for the server that sends it
and the client that reads it.

The answers are strict, because the client never trusts a registry (a server may be compromised,
a registry folder may come from anyone): names pass the manifest's name rules
(`manifests.semver.check_name`), versions the project's version rules (bounded, no build
metadata) written canonically (they become folder names), digests are 64 lowercase hex, sizes
bounded non-negative ints, booleans booleans, nothing coerced (`strict`: a "1" is not a 1),
signatures fixed-length text whose key id is their key's (at most 16), certificates field by
field (their signature is verified over exactly these values). Building an answer that breaks them
fails where it is built: the service cannot send what a client would refuse.

A field an older registry does not send has a default (a resolution without `kind` is an agent's);
a field a newer registry adds is ignored, except by `SearchHit` and `TokenInfo`, which the CLI shows
as sent. The OpenAPI document still lists every field as present (`json_schema_serialization_defaults_required`):
this registry always sends them.

Request bodies are validated by the server only (their patterns are documented here); the client
builds them from the same models without validating (`model_construct`), so the registry's own
error, with its hint, is what the user sees. The HTTP-only parts (path and query parameters, the
declared error statuses) are `registry_server.schemas`.
"""
from __future__ import annotations

import re
from typing import Annotated, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    StrictFloat,
    StrictInt,
    StrictStr,
    field_validator,
    model_validator,
)

from agentpkg.manifests import identifiers, semver
from agentpkg.manifests import signatures as sig
from agentpkg.manifests.errors import AgentpkgError, ManifestError
from agentpkg.manifests.kinds import DEFAULT_KIND, KIND_MAX, KIND_PATTERN

# search hits carry descriptions and info carries a manifest: a few MB is plenty for any of them
MAX_JSON_BYTES = 4 * 1024 * 1024
MAX_TEXT_CHARS = 64 * 1024
HEX = frozenset("0123456789abcdef")
# the registry keeps at most 16 per version (registry_server.signing); a list longer than that is a lie
MAX_SIGNATURES = 16
# a registry's package limit: what registry_server.config allows (1 KiB to 4 GiB)
MIN_PACKAGE_LIMIT = 1024
MAX_PACKAGE_LIMIT = 4 * 1024**3
ID_MAX = 2**63 - 1  # SQLite (and PostgreSQL bigint) ids are signed 64-bit


API_PREFIX = "/api/v1"
# install's one round trip (`GET /resolve?archive=true`): the archive as the body, the resolution in
# a header (a `SignedVersion` of these fields, compact JSON), the registry's package limit in another
RESOLVED_HEADER = "X-Agentpkg-Resolved"
RESOLVED_FIELDS = ("name", "version", "sha256", "size", "yanked", "yank_reason", "published_at", "signatures", "kind")
LIMIT_HEADER = "X-Agentpkg-Max-Package-Bytes"
# `publish --sign`: `KEY_ID:SIGNATURE` beside the archive, stored with the version in one transaction
SIGNATURE_HEADER = "X-Agentpkg-Signature"


def anchored(pattern: str) -> str:
    """The OpenAPI (ECMA-262) pattern for one of the project's full-match regexes (`...\\Z`)."""
    return "^" + pattern.removeprefix("^").removesuffix("\\Z").removesuffix("$") + "$"


# Patterns and bounds of what is sent (requests) and named (paths, queries) -----------------------
NAME_PATTERN = anchored(semver.NAME_RE.pattern)
NAME_MAX = identifiers.AGENT_NAME_MAX
VERSION_PATTERN = anchored(semver.VERSION_RE.pattern)
VERSION_MAX = semver.VERSION_MAX
# free text typed into a search box or a yank reason: printable, no control characters
CONTROL_CHARACTERS = r"[\x00-\x1f\x7f]"
TEXT_PATTERN = r"^[^\x00-\x1f\x7f]*$"
# at least one character that `str.strip()` keeps
_SPACES = r"\x00-\x20\x7f\x85\xa0\u1680\u2000-\u200a\u2028\u2029\u202f\u205f\u3000"
REASON_PATTERN = rf"^[^\x00-\x1f\x7f]*[^{_SPACES}][^\x00-\x1f\x7f]*$"
REASON_MAX = 1000
DESCRIPTION_MAX = 500
PUBLIC_KEY_PATTERN = anchored(sig.PUBLIC_KEY_RE.pattern)
SIGNATURE_PATTERN = anchored(sig.SIGNATURE_RE.pattern)
KEY_ID_PATTERN = anchored(sig.KEY_ID_RE.pattern)
SIGNED_BY_PATTERN = "^" + KEY_ID_PATTERN[1:-1] + ":" + SIGNATURE_PATTERN[1:-1] + "$"
# token scopes: admin, or an action and a name, a prefix with one trailing `*`, or `*` alone
SCOPE_ACTIONS = ("publish", "yank")
SCOPE_PATTERN = rf"^(admin|({'|'.join(SCOPE_ACTIONS)}):(\*|{NAME_PATTERN[1:-1]}\*?))$"
MAX_SCOPES = 32
SCOPE_MAX = 1 + len("publish:") + NAME_MAX + 1


# Requests --------------------------------------------------------------------------------------
class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid")


class YankBody(_Request):
    # documented as "printable, not blank"; blank is refused by the service, which says how to
    # give a reason, control characters here
    reason: str = Field(max_length=REASON_MAX, json_schema_extra={"pattern": REASON_PATTERN})

    @field_validator("reason")
    @classmethod
    def _printable(cls, value: str) -> str:
        if re.search(CONTROL_CHARACTERS, value):
            raise ValueError("a yank reason is printable text, without control characters")
        return value


class TokenBody(_Request):
    # the pattern is documented here and enforced by `registry_server.auth.check_scope` (the same
    # regex), whose message says which scopes there are
    scopes: list[Annotated[str, Field(max_length=SCOPE_MAX, json_schema_extra={"pattern": SCOPE_PATTERN})]] = \
        Field(min_length=1, max_length=MAX_SCOPES)
    description: str = Field("", max_length=DESCRIPTION_MAX, pattern=TEXT_PATTERN)


class KeyBody(_Request):
    public_key: str = Field(min_length=sig.PUBLIC_KEY_LEN, max_length=sig.PUBLIC_KEY_LEN, pattern=PUBLIC_KEY_PATTERN,
                            description="`ed25519:` and the base64 of the 32-byte key (`agentpkg key show`)")
    description: str = Field("", max_length=DESCRIPTION_MAX, pattern=TEXT_PATTERN)


class SignatureBody(_Request):
    key_id: str = Field(min_length=16, max_length=16, pattern=KEY_ID_PATTERN)
    signature: str = Field(min_length=sig.SIGNATURE_LEN, max_length=sig.SIGNATURE_LEN, pattern=SIGNATURE_PATTERN,
                           description="base64 ed25519 signature of the canonical {name, version, sha256} payload")


# Field types of the answers --------------------------------------------------------------------
def _name(value: str) -> str:
    try:
        return semver.check_name(value, "name")
    except ManifestError as error:
        raise ValueError(error.message) from None


def _version(value: str) -> str:
    try:  # the project's rules: bounded length and numbers, no build metadata
        parsed = semver.parse_version(value, "version")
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
Stamp = Annotated[StrictStr, Field(max_length=64)]
Reason = Annotated[StrictStr, Field(max_length=1000)]
# a kind on the wire is only bounded: a newer registry may hold kinds this agentpkg does not know
# (manifests.kinds), and whoever asked for a kind compares it
Kind = Annotated[StrictStr, Field(max_length=KIND_MAX, pattern=KIND_PATTERN,
                                  description="the package kind (`agent`; manifests.kinds)")]
KeyId = Annotated[StrictStr, AfterValidator(sig.check_key_id)]
PublicKey = Annotated[StrictStr, AfterValidator(sig.check_public_key)]
SignatureText = Annotated[StrictStr, AfterValidator(sig.check_signature)]
JobId = Annotated[StrictInt, Field(ge=1, le=ID_MAX)]


class Answer(BaseModel):
    """An answer of the registry: strict, immutable, tolerant of fields a newer registry adds."""

    model_config = ConfigDict(extra="ignore", frozen=True, strict=True, json_schema_serialization_defaults_required=True)


# Errors ----------------------------------------------------------------------------------------
class ErrorBody(BaseModel):
    code: str = Field(description="stable machine-readable code, e.g. not_found, forbidden, internal_error")
    message: str
    hint: str | None = None
    problems: list[str] = Field(default_factory=list)


class ErrorResponse(BaseModel):
    error: ErrorBody


# The registry ----------------------------------------------------------------------------------
class Health(Answer):
    status: Text
    versions: Annotated[StrictInt, Field(ge=0)]


class RegistryLimits(Answer):
    """`/limits` (and the `X-Agentpkg-Max-Package-Bytes` of install's answer): the registry's package limit.

    Bounded like the registry's own setting; the client still applies its own ceiling
    (AGENTPKG_MAX_ARCHIVE_BYTES) on top, so a registry announcing a huge limit gains nothing.
    """

    max_package_bytes: Annotated[StrictInt, Field(ge=MIN_PACKAGE_LIMIT, le=MAX_PACKAGE_LIMIT)] = Field(
        description="the largest package this registry accepts and serves, in bytes (clients install up to this, "
                    "within their own ceiling)")


# Agents and versions ---------------------------------------------------------------------------
class SearchHit(Answer):
    """One agent of a search, at its highest matching release; shown as the registry sent it."""

    model_config = ConfigDict(extra="allow", frozen=True, strict=True, json_schema_serialization_defaults_required=True)

    name: Name
    version: Version
    level: Text
    robot: Text | None = None
    description: Text = ""
    sha256: Sha256
    size: Size
    training_method: Text | None = Field(default=None, description="what the agent learned from (training.method: "
                                                                    "reward, demonstrations, computed-values); "
                                                                    "null where its manifest does not say")
    kind: Kind = DEFAULT_KIND


class VersionSummary(Answer):
    """A version (a yank's answer, and each of `AgentInfo.versions`)."""

    name: Name
    version: Version
    sha256: Sha256
    size: Size
    level: Text = ""
    robot: Text | None = None
    description: Text = ""
    published_at: Text | None = None
    yanked: StrictBool
    yank_reason: Text | None = None
    kind: Kind = DEFAULT_KIND


class SignatureInfo(Answer):
    """A signature as served: its fixed-length text forms, and a key id that is its key's.

    Whether it verifies, and whether its key is trusted, the client decides itself (`client.trust`).
    """

    key_id: KeyId
    public_key: PublicKey
    signature: SignatureText
    signed_at: Stamp | None = None

    @model_validator(mode="after")
    def _key_id_is_the_keys(self) -> "SignatureInfo":
        try:
            actual = sig.key_id(self.public_key)
        except AgentpkgError as error:
            raise ValueError(error.message) from None
        if actual != self.key_id:
            raise ValueError(f"key id {self.key_id} is not the id of its public key ({actual})")
        return self


Signatures = Annotated[list[SignatureInfo], Field(max_length=MAX_SIGNATURES)]


class SignedVersion(VersionSummary):
    """A version with its signatures: what `/resolve` answers (and install's resolution header)."""

    # none from a registry without signing: unsigned
    signatures: Signatures = Field(default_factory=list, description="verified by the registry when stored; verify "
                                                                     "them yourself against the keys you trust")


class VersionDetail(SignedVersion):
    manifest: Annotated[StrictStr, Field(max_length=MAX_JSON_BYTES)] = Field(description="the version's agent.toml")


class PublishResult(VersionSummary):
    created: StrictBool = Field(description="false when these exact bytes were already published (a no-op)")
    signatures: Signatures = Field(default_factory=list, description="verified by the registry when stored; verify "
                                                                     "them yourself against the keys you trust")


class AgentInfo(Answer):
    name: Name
    latest: Version | None = None
    count: StrictInt | None = None  # how many versions it has (a registry before `newest`: absent)
    versions: list[VersionSummary]


# Tokens, keys, maintenance ---------------------------------------------------------------------
class WhoAmI(Answer):
    token_id: StrictInt | None = None
    scopes: list[Text]


class TokenInfo(Answer):
    model_config = ConfigDict(extra="allow", frozen=True, strict=True, json_schema_serialization_defaults_required=True)

    id: StrictInt
    scopes: list[Text]
    description: Text = ""
    created_at: Text | None = None
    revoked: StrictBool = False


class NewToken(TokenInfo):
    token: Text = Field(description="shown only in this answer; the registry keeps its hash")


class KeyInfo(Answer):
    key_id: KeyId
    public_key: PublicKey
    owner: Stamp = Field("", description="`token N` that registered it, or `local`")
    description: Text = ""
    created_at: Text | None = None
    revoked: StrictBool = False


class GcResult(Answer):
    removed: list[Text]


# Behaviour certificates (docs/certificates.md) -------------------------------------------------
# what the registry signed is checked field by field, strictly (a 1 is not a 1.0): the signature is
# verified over exactly these fields, so nothing may be coerced on the way
MAX_EVALUATIONS = 8
MAX_METRICS = 8


def _evaluator(value: str) -> str:
    from agentpkg.manifests.manifest import EVALUATORS

    if value not in EVALUATORS:
        raise ValueError(f"'{value[:64]}' is not an evaluator agentpkg knows ({', '.join(EVALUATORS)})")
    return value


def _metrics(values: dict[str, float]) -> dict[str, float]:
    import math

    from agentpkg.manifests.evaluators import measured_range

    for name, value in values.items():
        low, high = measured_range(name)
        if not math.isfinite(value) or not low <= value <= high:
            raise ValueError(f"metric {name[:64]} = {value} is not a finite number in {low:g}..{high:g}")
    return values


class RegistryKeyAnswer(Answer):
    public_key: PublicKey = Field(description="`ed25519:<base64>`: the key every certificate of this registry is "
                                              "signed with")
    key_id: KeyId


class CertifyJob(Answer):
    id: JobId
    name: Name
    version: Version
    sha256: Sha256
    state: Literal["queued", "running", "done"] = Field(description="queued, running or done")
    requested_by: Stamp = ""
    queued_at: Stamp | None = None
    started_at: Stamp | None = None
    finished_at: Stamp | None = None


class _Signed(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class CertifiedEvaluation(_Signed):
    evaluator: Annotated[StrictStr, AfterValidator(_evaluator)]
    revision: Annotated[StrictInt, Field(ge=1, le=10**6)] | None = Field(
        description="the evaluator's revision (runtime.certify_eval.REVISION)")
    status: Literal["measured", "failed"] = Field(description="measured or failed")
    reason: Reason | None = Field(description="why it failed (limits exceeded, crashed, ...)")
    robot: Annotated[StrictStr, Field(max_length=64, pattern=r"^[a-z][a-z0-9_]*$")] | None
    episodes: Annotated[StrictInt, Field(ge=0, le=10**6)]
    seed: Annotated[StrictInt, Field(ge=0, lt=2**63)] | None = Field(
        description="the registry's seed for the goals (reach_pybullet)")
    metrics: Annotated[dict[Annotated[StrictStr, Field(pattern=r"^[a-z][a-z0-9_]{0,63}$")], StrictFloat],
                       Field(max_length=MAX_METRICS), AfterValidator(_metrics)]


class CertificateFields(_Signed):
    name: Name
    version: Version
    sha256: Sha256 = Field(description="the archive digest the evaluations ran on")
    job: JobId = Field(description="the certification job that measured it")
    status: Literal["measured", "failed"] = Field(description="measured (every claimed evaluation ran) or failed")
    reason: Reason | None
    evaluations: Annotated[list[CertifiedEvaluation], Field(max_length=MAX_EVALUATIONS)]
    agentpkg_version: Stamp
    issued_at: Stamp
    key_id: KeyId = Field(description="the registry key that signed it (`GET /registry-key`)")


class Certificate(Answer):
    certificate: CertificateFields
    signature: SignatureText = Field(description="ed25519 over canonical_payload(\"certificate\", certificate), "
                                                 "base64")
