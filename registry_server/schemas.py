"""What the REST API takes and gives, as pydantic models and bounded parameter types.

These are the OpenAPI document's vocabulary: every JSON answer has a response model (so a client,
or schemathesis, can check it), every error is `ErrorResponse`, and every path and query parameter
carries the pattern and length limit the service enforces anyway (`manifests.semver` for names and
versions, `manifests.identifiers` for robot names, small fixed bounds for the rest). A request outside them is refused
with `400 error` before it reaches the service or the database.
"""
from __future__ import annotations

import re
from typing import Annotated

from fastapi import Path, Query
from pydantic import BaseModel, ConfigDict, Field, field_validator

from manifests import identifiers, semver
from manifests import signatures as sig
from manifests.ports import PORT_TYPES
from registry_server.auth import SCOPE_PATTERN
from registry_server.search import LIMIT_MAX, TEXT_MAX


def _anchored(pattern: str) -> str:
    """The OpenAPI (ECMA-262) pattern for one of the project's full-match regexes (`...\\Z`)."""
    return "^" + pattern.removeprefix("^").removesuffix("\\Z").removesuffix("$") + "$"


NAME_PATTERN = _anchored(semver.NAME_RE.pattern)
NAME_MAX = identifiers.AGENT_NAME_MAX
VERSION_PATTERN = _anchored(semver.VERSION_RE.pattern)
VERSION_MAX = semver.VERSION_MAX
# a requirement is `name@spec`; the spec's grammar (carets, ranges) is the service's to check
REQUIREMENT_MAX = NAME_MAX + 1 + semver.REQUIREMENT_MAX
# free text typed into a search box or a yank reason: printable, no control characters
CONTROL_CHARACTERS = r"[\x00-\x1f\x7f]"
TEXT_PATTERN = r"^[^\x00-\x1f\x7f]*$"
# at least one character that `str.strip()` keeps
_SPACES = r"\x00-\x20\x7f\x85\xa0\u1680\u2000-\u200a\u2028\u2029\u202f\u205f\u3000"
REASON_PATTERN = rf"^[^\x00-\x1f\x7f]*[^{_SPACES}][^\x00-\x1f\x7f]*$"
QUERY_MAX = TEXT_MAX  # the search's own bounds, so every way in has the same
ROBOT_PATTERN = _anchored(identifiers.IDENTIFIER_RE.pattern)
ROBOT_MAX = identifiers.IDENTIFIER_MAX
REASON_MAX = 1000
DESCRIPTION_MAX = 500
MAX_SCOPES = 32
SCOPE_MAX = 1 + len("publish:") + NAME_MAX + 1
# SQLite (and PostgreSQL bigint) ids are signed 64-bit: a larger one overflows the driver
ID_MAX = 2**63 - 1
GC_GRACE_MAX_S = 30 * 24 * 3600.0
SEARCH_LIMIT_MAX = LIMIT_MAX

Name = Annotated[str, Path(pattern=NAME_PATTERN, max_length=NAME_MAX, description="agent name",
                           examples=["reach_test", "low_reach_ur5e"])]
Version = Annotated[str, Path(pattern=VERSION_PATTERN, max_length=VERSION_MAX, description="exact semver",
                              examples=["1.1.0", "2.0.0-rc.1"])]
TokenId = Annotated[int, Path(ge=1, le=ID_MAX, description="a token's id (`GET /tokens`)")]
PUBLIC_KEY_PATTERN = _anchored(sig.PUBLIC_KEY_RE.pattern)
SIGNATURE_PATTERN = _anchored(sig.SIGNATURE_RE.pattern)
KEY_ID_PATTERN = _anchored(sig.KEY_ID_RE.pattern)
SIGNED_BY_PATTERN = "^" + KEY_ID_PATTERN[1:-1] + ":" + SIGNATURE_PATTERN[1:-1] + "$"
KeyId = Annotated[str, Path(pattern=KEY_ID_PATTERN, min_length=16, max_length=16,
                            description="a signing key's id: 16 hex digits of its sha256 (`GET /keys`)")]


def port_type_query(role: str):
    # the enum is documented; the service checks it and suggests the closest type itself
    return Query(max_length=64, pattern=r"^[a-z0-9_]+$", json_schema_extra={"enum": list(PORT_TYPES)},
                 description=f"only agents with a {role} port of this type")


SearchText = Annotated[str | None, Query(max_length=QUERY_MAX, pattern=TEXT_PATTERN,
                                         description="words in the name or description")]
Level = Annotated[str | None, Query(pattern="^(high|low)$", max_length=4)]
Robot = Annotated[str | None, Query(pattern=ROBOT_PATTERN, max_length=ROBOT_MAX, description="embodiment robot")]
Limit = Annotated[int, Query(ge=1, le=SEARCH_LIMIT_MAX)]
Newest = Annotated[int | None, Query(ge=1, le=SEARCH_LIMIT_MAX,
                                     description="only the newest this many versions, newest first (`count` has all)")]
RequirementText = Annotated[str, Query(min_length=1, max_length=REQUIREMENT_MAX, pattern=TEXT_PATTERN,
                                       description="name@spec", examples=["reach_test@^1", "reach_test@1.0.0"])]
ArchiveFlag = Annotated[bool, Query(description="answer with the archive itself (install's one round trip)")]
GraceSeconds = Annotated[float | None, Query(ge=0, le=GC_GRACE_MAX_S, allow_inf_nan=False,
                                             description="leave orphans younger than this (default gc_grace_s)")]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


# Requests ------------------------------------------------------------------------------------
class YankBody(Strict):
    # documented as "printable, not blank"; blank is refused by the service, which says how to
    # give a reason, control characters here
    reason: str = Field(max_length=REASON_MAX, json_schema_extra={"pattern": REASON_PATTERN})

    @field_validator("reason")
    @classmethod
    def _printable(cls, value: str) -> str:
        if re.search(CONTROL_CHARACTERS, value):
            raise ValueError("a yank reason is printable text, without control characters")
        return value


class TokenBody(Strict):
    # the pattern is documented here and enforced by `auth.check_scope` (the same regex), whose
    # message says which scopes there are
    scopes: list[Annotated[str, Field(max_length=SCOPE_MAX, json_schema_extra={"pattern": SCOPE_PATTERN})]] = \
        Field(min_length=1, max_length=MAX_SCOPES)
    description: str = Field("", max_length=DESCRIPTION_MAX, pattern=TEXT_PATTERN)


class KeyBody(Strict):
    public_key: str = Field(min_length=sig.PUBLIC_KEY_LEN, max_length=sig.PUBLIC_KEY_LEN, pattern=PUBLIC_KEY_PATTERN,
                            description="`ed25519:` and the base64 of the 32-byte key (`agentpkg key show`)")
    description: str = Field("", max_length=DESCRIPTION_MAX, pattern=TEXT_PATTERN)


class SignatureBody(Strict):
    key_id: str = Field(min_length=16, max_length=16, pattern=KEY_ID_PATTERN)
    signature: str = Field(min_length=sig.SIGNATURE_LEN, max_length=sig.SIGNATURE_LEN, pattern=SIGNATURE_PATTERN,
                           description="base64 ed25519 signature of the canonical {name, version, sha256} payload")


# Answers -------------------------------------------------------------------------------------
class ErrorBody(BaseModel):
    code: str = Field(description="stable machine-readable code, e.g. not_found, forbidden, internal_error")
    message: str
    hint: str | None = None
    problems: list[str] = Field(default_factory=list)


class ErrorResponse(BaseModel):
    error: ErrorBody


class Health(BaseModel):
    status: str
    versions: int


class RegistryLimits(BaseModel):
    max_package_bytes: int = Field(description="the largest package this registry accepts and serves, in bytes "
                                               "(clients install up to this, within their own ceiling)")


class SearchHit(BaseModel):
    name: str
    version: str
    level: str
    robot: str | None
    description: str
    sha256: str
    size: int
    training_method: str | None = Field(default=None, description="what the agent learned from (training.method: "
                                                                  "reward, demonstrations, computed-values); "
                                                                  "null where its manifest does not say")


class VersionSummary(BaseModel):
    name: str
    version: str
    sha256: str
    size: int
    level: str
    robot: str | None
    description: str
    published_at: str
    yanked: bool
    yank_reason: str | None


class SignatureInfo(BaseModel):
    key_id: str
    public_key: str
    signature: str
    signed_at: str


class SignedVersion(VersionSummary):
    signatures: list[SignatureInfo] = Field(description="verified by the registry when stored; verify them "
                                                        "yourself against the keys you trust")


class VersionDetail(SignedVersion):
    manifest: str = Field(description="the version's agent.toml")


class PublishResult(SignedVersion):
    created: bool = Field(description="false when these exact bytes were already published (a no-op)")


class KeyInfo(BaseModel):
    key_id: str
    public_key: str
    owner: str = Field(description="`token N` that registered it, or `local`")
    description: str
    created_at: str
    revoked: bool


class AgentInfo(BaseModel):
    name: str
    latest: str | None
    count: int | None = None  # how many versions it has (a registry before 0.1.x: absent)
    versions: list[VersionSummary]


class WhoAmI(BaseModel):
    token_id: int | None
    scopes: list[str]


class TokenInfo(BaseModel):
    id: int
    scopes: list[str]
    description: str
    created_at: str
    revoked: bool


class NewToken(TokenInfo):
    token: str = Field(description="shown only in this answer; the registry keeps its hash")


class GcResult(BaseModel):
    removed: list[str]


class RegistryKeyAnswer(BaseModel):
    public_key: str = Field(description="`ed25519:<base64>`: the key every certificate of this registry is signed with")
    key_id: str


class CertifyJob(BaseModel):
    id: int
    name: str
    version: str
    sha256: str
    state: str = Field(description="queued, running or done")
    requested_by: str
    queued_at: str
    started_at: str | None
    finished_at: str | None


class CertifiedEvaluation(BaseModel):
    evaluator: str
    revision: int | None = Field(description="the evaluator's revision (runtime.certify_eval.REVISION)")
    status: str = Field(description="measured or failed")
    reason: str | None = Field(description="why it failed (limits exceeded, crashed, ...)")
    robot: str | None
    episodes: int
    seed: int | None = Field(description="the registry's seed for the goals (reach_pybullet)")
    metrics: dict[str, float]


class CertificateFields(BaseModel):
    name: str
    version: str
    sha256: str = Field(description="the archive digest the evaluations ran on")
    job: int = Field(description="the certification job that measured it")
    status: str = Field(description="measured (every claimed evaluation ran) or failed")
    reason: str | None
    evaluations: list[CertifiedEvaluation]
    agentpkg_version: str
    issued_at: str
    key_id: str = Field(description="the registry key that signed it (`GET /registry-key`)")


class Certificate(BaseModel):
    certificate: CertificateFields
    signature: str = Field(description="ed25519 over canonical_payload(\"certificate\", certificate), base64")


# Declared error answers ----------------------------------------------------------------------
_WHEN = {
    400: "the request is not valid (a parameter, the body, a bad scope or requirement)",
    401: "no token, or one the registry does not know (or revoked)",
    403: "the token's scopes do not cover this (or the signing key is revoked)",
    404: "no such agent, version, token, signing key or endpoint",
    408: "the upload stalled",
    409: "the version is published with other bytes, or breaks its interface without a major bump (or a key or "
         "signature limit, or a key registered by another token)",
    413: "the body is over the limit",
    429: "over a queue's limit (certification jobs per token, or in all); `Retry-After` says when to ask again",
    422: "the upload is not a valid, verifiable agent archive, a signature does not verify (or the requirement "
         "does not parse)",
    500: "an unexpected error (logged on the server)",
    503: "the registry is busy (verifying other uploads) or its database is busy or unreachable; try again after "
         "the `Retry-After` header's seconds",
}
ALWAYS = (400, 500, 503)


def errors(*statuses: int) -> dict[int | str, dict]:
    """The `responses=` of a route: these statuses (and 400, 500, 503, possible anywhere) as `ErrorResponse`."""
    return {status: {"model": ErrorResponse, "description": _WHEN[status]}
            for status in sorted(set(statuses) | set(ALWAYS))}
