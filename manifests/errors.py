"""The error hierarchy shared by every agentpkg part.

One root, `AgentpkgError`, and narrow subclasses. Each carries a stable machine-readable `code`
(used by the REST API) and an HTTP `status`; the server maps errors to responses in one place and
the client turns them back into these same types in one place. Messages say what was wrong, where,
and how to fix it: they are shown to users as they are, without a traceback.
"""
from __future__ import annotations

import difflib
from typing import Iterable

from agentpkg.manifests.problems import NOWHERE, Problem, Where, problems_of


class AgentpkgError(Exception):
    """Root of every user-facing error."""

    code = "error"
    status = 400

    def __init__(self, message: str, *, hint: str | None = None, problems: Iterable[str] | None = None,
                 where: Where | None = None):
        super().__init__(message)
        self.message = message
        self.hint = hint
        # Problems (manifests/problems.py); a plain string is a problem with no known place
        self.problems: list[Problem] = problems_of(problems)
        self.where = where or NOWHERE  # what the message is about, when it names it (a node, a field)

    def as_problems(self) -> list[Problem]:
        """Its problems, or its message as the one problem: what a stage gathering errors lists."""
        return self.problems or [Problem(self.where, self.message)]

    def __str__(self) -> str:
        text = self.message
        if self.problems:
            text += "\n" + "\n".join(f"  - {p}" for p in self.problems)
        if self.hint:
            text += f"\n{self.hint}"
        return text

    def to_dict(self) -> dict:
        # rendered at the edge: the wire carries each problem's line, as it always has
        return {"code": self.code, "message": self.message, "hint": self.hint,
                "problems": [str(p) for p in self.problems]}


class ConfigError(AgentpkgError):
    code = "config_error"


class ManifestError(AgentpkgError):
    """An `agent.toml` (or stack file) that does not parse or does not validate."""

    code = "invalid_manifest"
    status = 422


class StackError(ManifestError):
    code = "invalid_stack"


class InterfaceMismatch(AgentpkgError):
    """Wired ports, embodiments or rates that do not fit together."""

    code = "interface_mismatch"
    status = 422


class ArchiveError(AgentpkgError):
    """An archive that is malformed or unsafe to read (traversal, links, oversize, pickles...)."""

    code = "invalid_archive"
    status = 422


class IntegrityError(AgentpkgError):
    """Bytes whose sha256 does not match what was promised."""

    code = "integrity_error"
    status = 422


class VerificationError(AgentpkgError):
    """A package that fails `verify`: `problems` lists every check that failed."""

    code = "verification_failed"
    status = 422


class NotFound(AgentpkgError):
    code = "not_found"
    status = 404


class Unauthorized(AgentpkgError):
    code = "unauthorized"
    status = 401


class Forbidden(AgentpkgError):
    code = "forbidden"
    status = 403


class Conflict(AgentpkgError):
    """An immutable thing would be changed (name@version already published with other bytes)."""

    code = "conflict"
    status = 409


class BreakingChange(AgentpkgError):
    """A new version changes an interface incompatibly without a major-version bump."""

    code = "breaking_change"
    status = 409


class PayloadTooLarge(AgentpkgError):
    code = "payload_too_large"
    status = 413


class RegistryUnavailable(AgentpkgError):
    code = "registry_unavailable"
    status = 503

    def __init__(self, message: str, *, hint: str | None = None, problems: Iterable[str] | None = None,
                 retry_after: float | None = None):
        super().__init__(message, hint=hint, problems=problems)
        # seconds to wait before asking again: the server sends it as `Retry-After`, the client
        # reads it back from that header (`client.remote.raise_for_status`)
        self.retry_after = retry_after


class RegistryBusy(RegistryUnavailable):
    """The registry is at its limit of concurrent heavy work (verifying uploads): come back later."""

    code = "registry_busy"


class TooManyRequests(AgentpkgError):
    """Over a bounded share (certification jobs queued per token, or in all): ask again later."""

    code = "too_many_requests"
    status = 429

    def __init__(self, message: str, *, hint: str | None = None, problems: Iterable[str] | None = None,
                 retry_after: float | None = None):
        super().__init__(message, hint=hint, problems=problems)
        self.retry_after = retry_after  # sent as `Retry-After`, read back by the client like a 503's


class InvalidAnswer(AgentpkgError):
    """A registry answer that is not what agentpkg expects (wrong shape, lies about what was asked)."""

    code = "invalid_answer"
    status = 502


class ServerError(RegistryUnavailable):
    """The registry hit an unexpected error (logged there); like an unreachable registry to a client."""

    code = "internal_error"
    status = 500


class RequestTimeout(AgentpkgError):
    """A request whose body arrived too slowly (an upload that stalls or drips)."""

    code = "request_timeout"
    status = 408


class RuntimeFailure(AgentpkgError):
    """Something went wrong while running a stack (a node died, a transport failed)."""

    code = "runtime_failure"
    status = 500


_ERROR_TYPES: list[type[AgentpkgError]] = [
    AgentpkgError, ConfigError, ManifestError, StackError, InterfaceMismatch, ArchiveError,
    IntegrityError, VerificationError, NotFound, Unauthorized, Forbidden, Conflict,
    BreakingChange, PayloadTooLarge, RegistryUnavailable, RegistryBusy, TooManyRequests, InvalidAnswer,
    ServerError, RequestTimeout, RuntimeFailure,
]
ERRORS_BY_CODE = {cls.code: cls for cls in _ERROR_TYPES}


def did_you_mean(word: str, candidates: Iterable[str]) -> str:
    """` (did you mean 'x'?)` for the closest candidate, or an empty string."""
    matches = difflib.get_close_matches(word, list(candidates), n=1, cutoff=0.6)
    return f" (did you mean '{matches[0]}'?)" if matches else ""
