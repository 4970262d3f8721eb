"""The REST API's HTTP-only vocabulary: bounded path and query parameters, and the declared error answers.

The request bodies and answers are `manifests.api_schema` (one schema for the server and the
client); this module adds what only HTTP has: every path and query parameter carries the pattern
and length limit the service enforces anyway (`manifests.semver` for names and versions,
`manifests.identifiers` for robot names, small fixed bounds for the rest), so a request outside
them is refused with `400 error` before it reaches the service or the database, and `errors()`
declares each route's error statuses as `ErrorResponse` for the OpenAPI document.
"""
from __future__ import annotations

from typing import Annotated

from fastapi import Header, Path, Query

from agentpkg.manifests import identifiers, semver
from agentpkg.manifests.api_schema import (
    ID_MAX,
    KEY_ID_PATTERN,
    NAME_MAX,
    NAME_PATTERN,
    SIGNATURE_HEADER,
    SIGNED_BY_PATTERN,
    TEXT_PATTERN,
    VERSION_MAX,
    VERSION_PATTERN,
    ErrorResponse,
    anchored,
)
from agentpkg.manifests.kinds import KIND_MAX, KIND_PATTERN, KINDS
from agentpkg.manifests.ports import PORT_TYPES
from agentpkg.registry_server.search import LIMIT_MAX, TEXT_MAX

# a requirement is `name@spec`; the spec's grammar (carets, ranges) is the service's to check
REQUIREMENT_MAX = NAME_MAX + 1 + semver.REQUIREMENT_MAX
QUERY_MAX = TEXT_MAX  # the search's own bounds, so every way in has the same
ROBOT_PATTERN = anchored(identifiers.IDENTIFIER_RE.pattern)
ROBOT_MAX = identifiers.IDENTIFIER_MAX
GC_GRACE_MAX_S = 30 * 24 * 3600.0
SEARCH_LIMIT_MAX = LIMIT_MAX

Name = Annotated[str, Path(pattern=NAME_PATTERN, max_length=NAME_MAX, description="agent name",
                           examples=["reach_test", "low_reach_ur5e"])]
Version = Annotated[str, Path(pattern=VERSION_PATTERN, max_length=VERSION_MAX, description="exact semver",
                              examples=["1.1.0", "2.0.0-rc.1"])]
# SQLite (and PostgreSQL bigint) ids are signed 64-bit: a larger one overflows the driver
TokenId = Annotated[int, Path(ge=1, le=ID_MAX, description="a token's id (`GET /tokens`)")]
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
# the enum documents the kinds this registry knows; the service checks it and suggests the closest
KindQuery = Annotated[str | None, Query(pattern=KIND_PATTERN, max_length=KIND_MAX,
                                        json_schema_extra={"enum": list(KINDS)},
                                        description="only packages of this kind (agent)")]
Limit = Annotated[int, Query(ge=1, le=SEARCH_LIMIT_MAX)]
Newest = Annotated[int | None, Query(ge=1, le=SEARCH_LIMIT_MAX,
                                     description="only the newest this many versions, newest first (`count` has all)")]
RequirementText = Annotated[str, Query(min_length=1, max_length=REQUIREMENT_MAX, pattern=TEXT_PATTERN,
                                       description="name@spec", examples=["reach_test@^1", "reach_test@1.0.0"])]
# `publish --sign`: the signature travels with the archive, so the version and its signature are
# stored in one transaction (or neither is)
SignedBy = Annotated[str | None, Header(
    alias=SIGNATURE_HEADER, pattern=SIGNED_BY_PATTERN, min_length=105, max_length=105,
    description="`KEY_ID:SIGNATURE`: the signing key's id and its signature of {name, version, sha256}")]
ArchiveFlag = Annotated[bool, Query(description="answer with the archive itself (install's one round trip)")]
GraceSeconds = Annotated[float | None, Query(ge=0, le=GC_GRACE_MAX_S, allow_inf_nan=False,
                                             description="leave orphans younger than this (default gc_grace_s)")]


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
