"""Tokens and scopes.

A token is `secrets.token_urlsafe(32)` prefixed `apk_`; the database keeps only its sha256. Scopes:

    publish:<pattern>   publish versions of agents whose name matches <pattern>
    yank:<pattern>      yank / unyank them
    admin               everything, including managing tokens and gc

A pattern is a name or a prefix with `*` (`low_reach_*`); `*` alone matches every name.
The embedded registry acts as `LOCAL`: the folder is the user's own, so no token is needed.
"""
from __future__ import annotations

import fnmatch
import hashlib
import re
import secrets
from dataclasses import dataclass

from agentpkg.manifests.api_schema import SCOPE_PATTERN  # admin, or an action and a name, a prefix* or `*`
from agentpkg.manifests.errors import AgentpkgError, Forbidden, Unauthorized

TOKEN_PREFIX = "apk_"
# `secrets.token_urlsafe(32)` is 43 characters; anything much longer is not one of ours, and is
# refused before it is hashed or looked up
TOKEN_MAX_LENGTH = 128
SCOPE_RE = re.compile(SCOPE_PATTERN)


def new_token() -> str:
    return TOKEN_PREFIX + secrets.token_urlsafe(32)


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def check_scope(scope: str) -> str:
    if not isinstance(scope, str) or not SCOPE_RE.fullmatch(scope):
        raise AgentpkgError(f"'{str(scope)[:80]}' is not a token scope",
                            hint="Use admin, publish:<name or prefix*> or yank:<name or prefix*>, "
                                 "e.g. publish:low_reach_*.")
    return scope


@dataclass(frozen=True)
class Principal:
    """Who is calling: a token's id and scopes (or the local user)."""

    token_id: int | None
    scopes: tuple[str, ...]

    @property
    def label(self) -> str:
        return "local" if self.token_id is None else f"token {self.token_id}"

    @property
    def is_admin(self) -> bool:
        return "admin" in self.scopes

    def allows(self, action: str, name: str) -> bool:
        if self.is_admin:
            return True
        for scope in self.scopes:
            scope_action, _, pattern = scope.partition(":")
            if scope_action == action and fnmatch.fnmatchcase(name, pattern):
                return True
        return False

    def require(self, action: str, name: str) -> None:
        if not self.allows(action, name):
            raise Forbidden(f"{self.label} may not {action} '{name}' (its scopes: {' '.join(self.scopes) or 'none'})",
                            hint=f"Ask a registry admin for a token with the scope {action}:{name} "
                                 f"(or a prefix such as {action}:{name.split('_')[0]}_*).")

    def require_admin(self, what: str) -> None:
        if not self.is_admin:
            raise Forbidden(f"{self.label} may not {what}: that needs the admin scope "
                            f"(its scopes: {' '.join(self.scopes) or 'none'})")


LOCAL = Principal(token_id=None, scopes=("admin",))


def missing_token(what: str) -> Unauthorized:
    return Unauthorized(f"{what} needs a token, and none was given",
                        hint="Run `agentpkg login URL` with a token from your registry admin, "
                             "or set AGENTPKG_TOKEN.")
