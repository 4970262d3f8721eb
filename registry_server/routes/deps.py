"""What the routes share: the app's `RegistryService` and the calling token.

The service lives on the app (`app.state.service`, set by `create_app`), so a route module holds
no state of its own and the same routers serve every app (a test's, each worker's).
"""
# no `from __future__ import annotations`: FastAPI must see the Depends() objects in the annotations

from typing import Annotated

from fastapi import Depends, Request, Security
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from agentpkg.manifests.errors import Unauthorized
from agentpkg.registry_server.auth import Principal, missing_token
from agentpkg.registry_server.service import RegistryService


def registry_service(request: Request) -> RegistryService:
    return request.app.state.service


Service = Annotated[RegistryService, Depends(registry_service)]

# declared for the docs and for schemathesis; the header itself is parsed in `principal`
bearer = HTTPBearer(auto_error=False, description="a registry token: `Authorization: Bearer apk_...`")
Credentials = Annotated[HTTPAuthorizationCredentials | None, Security(bearer)]


def principal(request: Request, service: Service, _declared: Credentials) -> Principal | None:
    """The token's principal, None without a token; a malformed header or an unknown token is refused."""
    header = request.headers.get("authorization")
    if not header:
        return None
    scheme, _, token = header.partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        raise Unauthorized("the Authorization header is not `Bearer <token>`",
                           hint="Send `Authorization: Bearer apk_...` (agentpkg login does this for you).")
    return service.authenticate(token.strip())


def required(what: str):
    """A dependency giving the caller's principal, or `401` naming `what` needs a token."""
    def dependency(found: Annotated[Principal | None, Depends(principal)]) -> Principal:
        if found is None:
            raise missing_token(what)
        return found
    return dependency
